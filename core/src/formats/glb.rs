//! glTF 2.0 binary (`.glb`) of a textured mesh: one triangle primitive with positions,
//! texture coordinates and indices, and its texture as an embedded JPEG under an unlit
//! material (the colours are photographs; lighting them again would shade twice); and the
//! control elements on it as animated nodes (DESIGN §6).
use std::{io::Write, path::Path};

use serde_json::json;

use nalgebra::Vector3;

use crate::{
    element_texture,
    instructions::{ControlElement, Motion},
    mesh::TexturedMesh,
    motion, shapes,
};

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

/// JPEG quality of the model's texture: the atlas is photographs, where JPEG at 90 keeps
/// what the eye sees at a fraction of PNG's size (the element textures, which need alpha,
/// stay PNG).
pub const ATLAS_JPEG_QUALITY: u8 = 90;

fn atlas_jpeg(mesh: &TexturedMesh) -> Result<Vec<u8>, GlbError> {
    let (w, h) = (mesh.texture.width(), mesh.texture.height());
    let raw: Vec<u8> = mesh.texture.data().iter().flatten().copied().collect();
    let buffer = ::image::RgbImage::from_raw(w, h, raw).ok_or_else(|| {
        GlbError::Texture(format!("a {w}×{h} texture with the wrong pixel count"))
    })?;
    let mut out = Vec::new();
    ::image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, ATLAS_JPEG_QUALITY)
        .encode_image(&buffer)
        .map_err(|e| GlbError::Texture(e.to_string()))?;
    Ok(out)
}

/// The binary chunk and the JSON arrays that point into it, grown element by element.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    buffer_views: Vec<serde_json::Value>,
    accessors: Vec<serde_json::Value>,
}

impl Builder {
    /// Appends bytes as a buffer view (four-byte aligned); returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        pad(&mut self.bin, 0);
        let mut view =
            json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.bin.extend_from_slice(bytes);
        self.buffer_views.push(view);
        self.buffer_views.len() - 1
    }

    /// Float vectors of `N` components as an accessor; with bounds where glTF wants them.
    fn floats<const N: usize>(
        &mut self,
        values: &[[f32; N]],
        target: Option<u32>,
        bounds: bool,
    ) -> usize {
        let bytes: Vec<u8> = values
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = self.view(&bytes, target);
        let kind = match N {
            1 => "SCALAR",
            2 => "VEC2",
            3 => "VEC3",
            _ => "VEC4",
        };
        let mut accessor =
            json!({"bufferView": view, "componentType": 5126, "count": values.len(), "type": kind});
        if bounds {
            let mut low = [f32::INFINITY; N];
            let mut high = [f32::NEG_INFINITY; N];
            for v in values {
                for c in 0..N {
                    low[c] = low[c].min(v[c]);
                    high[c] = high[c].max(v[c]);
                }
            }
            accessor["min"] = json!(low.to_vec());
            accessor["max"] = json!(high.to_vec());
        }
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    fn indices(&mut self, triangles: &[[u32; 3]]) -> usize {
        let bytes: Vec<u8> = triangles
            .iter()
            .flatten()
            .flat_map(|i| i.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(34963));
        self.accessors
            .push(json!({"bufferView": view, "componentType": 5125,
            "count": triangles.len() * 3, "type": "SCALAR"}));
        self.accessors.len() - 1
    }
}

fn unlit_material(texture: Option<usize>, colour: [f64; 4], blend: bool) -> serde_json::Value {
    let mut pbr = json!({"baseColorFactor": colour, "metallicFactor": 0.0, "roughnessFactor": 1.0});
    if let Some(texture) = texture {
        pbr["baseColorTexture"] = json!({"index": texture});
    }
    let mut material = json!({
        "pbrMetallicRoughness": pbr,
        "doubleSided": true,
        "extensions": {"KHR_materials_unlit": {}}
    });
    if blend {
        material["alphaMode"] = json!("BLEND");
    }
    material
}

/// The `.glb` file's bytes.
pub fn encode(mesh: &TexturedMesh) -> Result<Vec<u8>, GlbError> {
    encode_with_elements(mesh, &[])
}

/// The model with the control elements as nodes of their own: each element's rest frame a
/// node on the model, its shape a textured mesh on a child node that one animation,
/// `instructions`, moves as the element's motion says (sampled at 30 Hz, linear), so any
/// glTF viewer plays the instructions on the model.
pub fn encode_with_elements(
    mesh: &TexturedMesh,
    elements: &[ControlElement],
) -> Result<Vec<u8>, GlbError> {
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
    let mut b = Builder::default();
    let positions = b.floats(&geometry.positions, Some(34962), true);
    let uvs = b.floats(&mesh.uvs, Some(34962), false);
    let indices = b.indices(&geometry.triangles);
    let model_image = b.view(&atlas_jpeg(mesh)?, None);
    let mut nodes = vec![json!({"mesh": 0, "name": "model"})];
    let mut meshes = vec![json!({"primitives": [{
        "attributes": {"POSITION": positions, "TEXCOORD_0": uvs},
        "indices": indices, "material": 0, "mode": 4
    }]})];
    let mut materials = vec![unlit_material(Some(0), [1.0; 4], false)];
    let mut textures = vec![json!({"sampler": 0, "source": 0})];
    let mut images = vec![json!({"bufferView": model_image, "mimeType": "image/jpeg"})];
    let mut scene_nodes = vec![0];
    let (mut channels, mut samplers) = (Vec::new(), Vec::new());
    let length_s = animation_length_s(elements);
    for element in elements {
        let outline = shapes::outline(&element.shape, element.width, element.height);
        let corners: Vec<[f32; 3]> = outline
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, 0.0])
            .collect();
        let texcoords: Vec<[f32; 2]> = outline
            .iter()
            .map(|p| {
                [
                    (p[0] / element.width + 0.5) as f32,
                    (0.5 - p[1] / element.height) as f32,
                ]
            })
            .collect();
        let shape_positions = b.floats(&corners, Some(34962), true);
        let shape_uvs = b.floats(&texcoords, Some(34962), false);
        let shape_indices = b.indices(&shapes::triangulate(&outline));
        let material = match &element.texture {
            Some(texture) => {
                let png = element_texture::png_bytes(element, texture)
                    .map_err(|e| GlbError::Texture(e.to_string()))?;
                let view = b.view(&png, None);
                images.push(json!({"bufferView": view, "mimeType": "image/png"}));
                textures.push(json!({"sampler": 0, "source": images.len() - 1}));
                unlit_material(Some(textures.len() - 1), [1.0, 1.0, 1.0, 0.9], true)
            }
            None => unlit_material(None, [1.0, 0.35, 0.35, 0.85], true),
        };
        materials.push(material);
        meshes.push(json!({"primitives": [{
            "attributes": {"POSITION": shape_positions, "TEXCOORD_0": shape_uvs},
            "indices": shape_indices, "material": materials.len() - 1, "mode": 4
        }]}));
        // Lifted off the surface by 2 % of its size, so the model does not cover it.
        let rest = motion::world_from_anchor(&element.anchor);
        let lift = rest.rotation * Vector3::z() * (0.02 * element.width.max(element.height));
        let at_rest = rest.translation.vector + lift;
        let q = rest.rotation.coords;
        let moving = nodes.len() + 1;
        nodes.push(json!({
            "name": element.id,
            "translation": [at_rest.x, at_rest.y, at_rest.z],
            "rotation": [q.x, q.y, q.z, q.w],
            "children": [moving]
        }));
        scene_nodes.push(nodes.len() - 1);
        let start = trs(&motion::anchor_from_moved(element, 0.0));
        nodes.push(json!({
            "name": format!("{}-motion", element.id),
            "mesh": meshes.len() - 1,
            "translation": start.0, "rotation": start.1, "scale": start.2
        }));
        if matches!(element.motion, Motion::None) || length_s <= 0.0 {
            continue;
        }
        let samples = (length_s * SAMPLES_PER_S).ceil().max(1.0) as usize;
        let times: Vec<[f32; 1]> = (0..=samples)
            .map(|i| [(length_s * i as f64 / samples as f64) as f32])
            .collect();
        let (mut translations, mut rotations, mut scales) = (Vec::new(), Vec::new(), Vec::new());
        for t in &times {
            let (translation, mut rotation, scale) =
                trs(&motion::anchor_from_moved(element, f64::from(t[0])));
            // Neighbouring quaternions on the same side, so linear interpolation takes the
            // short way between samples.
            if let Some(previous) = rotations.last() {
                let previous: [f32; 4] = *previous;
                let dot: f32 = (0..4).map(|c| rotation[c] * previous[c]).sum();
                if dot < 0.0 {
                    rotation = rotation.map(|v| -v);
                }
            }
            translations.push(translation);
            rotations.push(rotation);
            scales.push(scale);
        }
        let input = b.floats(&times, None, true);
        for (path, output) in [
            ("translation", b.floats(&translations, None, false)),
            ("rotation", b.floats(&rotations, None, false)),
            ("scale", b.floats(&scales, None, false)),
        ] {
            samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
            channels.push(
                json!({"sampler": samplers.len() - 1, "target": {"node": moving, "path": path}}),
            );
        }
    }
    pad(&mut b.bin, 0);
    let mut document = json!({
        "asset": {"version": "2.0", "generator": "remar"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{"nodes": scene_nodes}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "textures": textures,
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": images,
        "accessors": b.accessors,
        "bufferViews": b.buffer_views,
        "buffers": [{"byteLength": b.bin.len()}]
    });
    if !channels.is_empty() {
        document["animations"] =
            json!([{"name": "instructions", "channels": channels, "samplers": samplers}]);
    }
    let bin = b.bin;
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

/// Animation samples per second.
const SAMPLES_PER_S: f64 = 30.0;

/// One length for the animation in which every element's cycle ends: the shortest common
/// multiple of the periods (to a tenth of a second) up to 30 s, else the longest period.
fn animation_length_s(elements: &[ControlElement]) -> f64 {
    let periods: Vec<u64> = elements
        .iter()
        .map(|e| motion::period_s(&e.motion))
        .filter(|p| *p > 0.0)
        .map(|p| (p * 10.0).round().max(1.0) as u64)
        .collect();
    let Some(longest) = periods.iter().max() else {
        return 0.0;
    };
    let gcd = |mut a: u64, mut b: u64| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    let common = periods.iter().try_fold(1u64, |l, p| {
        let next = l / gcd(l, *p) * p;
        (next <= 300).then_some(next)
    });
    common.unwrap_or(*longest) as f64 / 10.0
}

type Trs = ([f32; 3], [f32; 4], [f32; 3]);

fn trs(moved: &nalgebra::Similarity3<f64>) -> Trs {
    let t = moved.isometry.translation.vector;
    let q = moved.isometry.rotation.coords;
    let s = moved.scaling() as f32;
    (
        [t.x as f32, t.y as f32, t.z as f32],
        [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
        [s, s, s],
    )
}

/// Writes the `.glb` atomically, with the control elements where there are any.
pub fn write(
    path: &Path,
    mesh: &TexturedMesh,
    elements: &[ControlElement],
) -> Result<(), GlbError> {
    let bytes = encode_with_elements(mesh, elements)?;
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
        // The embedded image is a JPEG.
        let view = &document["bufferViews"][3];
        let start = bin_header + 8 + view["byteOffset"].as_u64().unwrap() as usize;
        assert_eq!(&bytes[start..start + 3], &[0xff, 0xd8, 0xff]);
        assert_eq!(document["images"][0]["mimeType"], "image/jpeg");
    }

    #[test]
    fn the_jpeg_atlas_keeps_a_photograph_close() {
        let mut model = square();
        let (w, h) = (128u32, 96u32);
        // Smooth shading with fine texture, like a photographed surface.
        model.texture = RgbImage::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| {
                    let (x, y) = (f64::from(i % w), f64::from(i / w));
                    let v = 120.0
                        + 60.0 * (x / 9.0).sin() * (y / 7.0).cos()
                        + 20.0 * ((x * y) / 50.0).sin();
                    [v as u8, (v * 0.8) as u8, (255.0 - v) as u8]
                })
                .collect(),
        )
        .unwrap();
        let jpeg = atlas_jpeg(&model).unwrap();
        let decoded = ::image::load_from_memory(&jpeg).unwrap().to_rgb8();
        let error: f64 = decoded
            .pixels()
            .zip(model.texture.data())
            .map(|(a, b)| {
                (0..3)
                    .map(|c| (f64::from(a[c]) - f64::from(b[c])).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / f64::from(w * h * 3);
        let psnr = 10.0 * (255.0f64.powi(2) / error).log10();
        assert!(psnr > 35.0, "JPEG atlas PSNR {psnr:.1} dB");
        assert!(
            jpeg.len() < (w * h * 3) as usize / 4,
            "{} bytes",
            jpeg.len()
        );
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
