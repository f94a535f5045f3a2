//! glTF 2.0 binary (`.glb`) of a textured mesh: one node, one triangle primitive with
//! positions, texture coordinates and indices, and its texture as an embedded PNG under an
//! unlit material (the colours are photographs; lighting them again would shade twice).
use std::{io::Write, path::Path};

use serde_json::json;

use crate::mesh::TexturedMesh;

#[derive(Debug, thiserror::Error)]
pub enum GlbError {
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
    #[error("the textured mesh is not usable: {0}")]
    Mesh(String),
    #[error("encoding the texture as PNG: {0}")]
    Texture(String),
}

/// Pads a chunk to a multiple of four bytes, as GLB requires.
fn pad(bytes: &mut Vec<u8>, with: u8) {
    while !bytes.len().is_multiple_of(4) {
        bytes.push(with);
    }
}

fn png_bytes(mesh: &TexturedMesh) -> Result<Vec<u8>, GlbError> {
    let (w, h) = (mesh.texture.width(), mesh.texture.height());
    let raw: Vec<u8> = mesh.texture.data().iter().flatten().copied().collect();
    let buffer = ::image::RgbImage::from_raw(w, h, raw).ok_or_else(|| {
        GlbError::Texture(format!("a {w}×{h} texture with the wrong pixel count"))
    })?;
    let mut out = std::io::Cursor::new(Vec::new());
    buffer
        .write_to(&mut out, ::image::ImageFormat::Png)
        .map_err(|e| GlbError::Texture(e.to_string()))?;
    Ok(out.into_inner())
}

/// The `.glb` file's bytes.
pub fn encode(mesh: &TexturedMesh) -> Result<Vec<u8>, GlbError> {
    let geometry = &mesh.mesh;
    geometry
        .validate()
        .map_err(|e| GlbError::Mesh(e.to_string()))?;
    if geometry.triangles.is_empty() {
        return Err(GlbError::Mesh("it has no triangles".into()));
    }
    if mesh.uvs.len() != geometry.positions.len() {
        return Err(GlbError::Mesh(format!(
            "{} texture coordinates for {} vertices",
            mesh.uvs.len(),
            geometry.positions.len()
        )));
    }
    if mesh.uvs.iter().flatten().any(|v| !v.is_finite()) {
        return Err(GlbError::Mesh("a texture coordinate is not finite".into()));
    }
    let mut bin: Vec<u8> = Vec::new();
    let positions_offset = bin.len();
    let (mut low, mut high) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in geometry.positions.iter() {
        for c in 0..3 {
            low[c] = low[c].min(p[c]);
            high[c] = high[c].max(p[c]);
            bin.extend_from_slice(&p[c].to_le_bytes());
        }
    }
    let positions_length = bin.len() - positions_offset;
    let uvs_offset = bin.len();
    for uv in mesh.uvs.iter() {
        bin.extend_from_slice(&uv[0].to_le_bytes());
        bin.extend_from_slice(&uv[1].to_le_bytes());
    }
    let uvs_length = bin.len() - uvs_offset;
    let indices_offset = bin.len();
    for t in geometry.triangles.iter() {
        for i in t {
            bin.extend_from_slice(&i.to_le_bytes());
        }
    }
    let indices_length = bin.len() - indices_offset;
    let image_offset = bin.len();
    bin.extend(png_bytes(mesh)?);
    let image_length = bin.len() - image_offset;
    pad(&mut bin, 0);

    let document = json!({
        "asset": {"version": "2.0", "generator": "remar"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "model"}],
        "meshes": [{"primitives": [{
            "attributes": {"POSITION": 0, "TEXCOORD_0": 1},
            "indices": 2,
            "material": 0,
            "mode": 4
        }]}],
        "materials": [{
            "pbrMetallicRoughness": {
                "baseColorTexture": {"index": 0},
                "metallicFactor": 0.0,
                "roughnessFactor": 1.0
            },
            "doubleSided": true,
            "extensions": {"KHR_materials_unlit": {}}
        }],
        "textures": [{"sampler": 0, "source": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"bufferView": 3, "mimeType": "image/png"}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": geometry.positions.len(),
             "type": "VEC3", "min": low, "max": high},
            {"bufferView": 1, "componentType": 5126, "count": mesh.uvs.len(), "type": "VEC2"},
            {"bufferView": 2, "componentType": 5125, "count": geometry.triangles.len() * 3,
             "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": positions_offset, "byteLength": positions_length, "target": 34962},
            {"buffer": 0, "byteOffset": uvs_offset, "byteLength": uvs_length, "target": 34962},
            {"buffer": 0, "byteOffset": indices_offset, "byteLength": indices_length, "target": 34963},
            {"buffer": 0, "byteOffset": image_offset, "byteLength": image_length}
        ],
        "buffers": [{"byteLength": bin.len()}]
    });
    let mut json_chunk = document.to_string().into_bytes();
    pad(&mut json_chunk, b' ');
    let total = 12 + 8 + json_chunk.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_chunk.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend(json_chunk);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend(bin);
    Ok(out)
}

/// Writes the `.glb` atomically.
pub fn write(path: &Path, mesh: &TexturedMesh) -> Result<(), GlbError> {
    let bytes = encode(mesh)?;
    super::write_atomically(path, |w| w.write_all(&bytes)).map_err(|e| GlbError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{mesh::Mesh, RgbImage};

    fn square() -> TexturedMesh {
        TexturedMesh {
            mesh: Mesh {
                positions: vec![
                    [0.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [1.0, 1.0, 0.0],
                    [0.0, 1.0, 0.0],
                ]
                .into(),
                triangles: vec![[0, 1, 2], [0, 2, 3]].into(),
                ..Mesh::default()
            },
            uvs: vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]].into(),
            texture: RgbImage::filled(3, 2, [10, 20, 30]),
        }
    }

    #[test]
    fn chunks_are_aligned_and_the_json_describes_the_buffer() {
        let bytes = encode(&square()).unwrap();
        assert_eq!(&bytes[0..4], b"glTF");
        let total = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
        assert_eq!(total, bytes.len());
        let json_length = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        assert_eq!(json_length % 4, 0);
        let document: serde_json::Value =
            serde_json::from_slice(&bytes[20..20 + json_length]).unwrap();
        let bin_header = 20 + json_length;
        let bin_length =
            u32::from_le_bytes(bytes[bin_header..bin_header + 4].try_into().unwrap()) as usize;
        assert_eq!(&bytes[bin_header + 4..bin_header + 8], b"BIN\0");
        assert_eq!(document["buffers"][0]["byteLength"], bin_length);
        assert_eq!(document["accessors"][0]["max"], json!([1.0, 1.0, 0.0]));
        // The embedded image is a PNG.
        let view = &document["bufferViews"][3];
        let start = bin_header + 8 + view["byteOffset"].as_u64().unwrap() as usize;
        assert_eq!(&bytes[start + 1..start + 4], b"PNG");
    }

    #[test]
    fn a_mesh_without_triangles_or_with_missing_uvs_is_refused() {
        let mut empty = square();
        empty.mesh.triangles = Vec::new().into();
        assert!(encode(&empty)
            .unwrap_err()
            .to_string()
            .contains("no triangles"));
        let mut short = square();
        short.uvs = vec![[0.0, 0.0]].into();
        let error = encode(&short).unwrap_err().to_string();
        assert!(
            error.contains("1 texture coordinates for 4 vertices"),
            "{error}"
        );
    }
}
