//! Reading triangle meshes from PLY files, ASCII or binary little endian, with any extra
//! vertex properties (the Stanford scans carry confidence and intensity).
use std::{io::Read, path::Path};

use super::ply::PlyError;
use crate::mesh::Mesh;

#[derive(Clone, Copy, Debug)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read(self, bytes: &[u8]) -> f64 {
        let b = |n: usize| -> [u8; 8] {
            let mut a = [0u8; 8];
            a[..n].copy_from_slice(&bytes[..n]);
            a
        };
        match self {
            Scalar::I8 => f64::from(bytes[0] as i8),
            Scalar::U8 => f64::from(bytes[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([bytes[0], bytes[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([bytes[0], bytes[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]])),
            Scalar::F64 => f64::from_le_bytes(b(8)),
        }
    }
}

enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Reads the vertices (x, y, z; red, green, blue where present) and the faces (fans
/// triangulated) of a PLY mesh.
pub fn read_mesh(path: &Path) -> Result<Mesh, PlyError> {
    let fail = |message: String| PlyError::Read {
        path: path.display().to_string(),
        message,
    };
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| fail(e.to_string()))?;
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or_else(|| fail("no end_header line".into()))?
        + 11;
    let header = String::from_utf8_lossy(&bytes[..end]).to_string();
    let mut lines = header.lines();
    if lines.next().map(str::trim) != Some("ply") {
        return Err(fail("does not start with `ply`".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", f, _] => format = Some(f.to_string()),
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| fail(format!("element {name}: bad count `{count}`")))?,
                properties: Vec::new(),
            }),
            ["property", "list", count, item, name] => {
                let (c, i) = (Scalar::parse(count), Scalar::parse(item));
                let (Some(c), Some(i)) = (c, i) else {
                    return Err(fail(format!("unknown list types in `{line}`")));
                };
                elements
                    .last_mut()
                    .ok_or_else(|| fail("property before element".into()))?
                    .properties
                    .push(Property::List(name.to_string(), c, i));
            }
            ["property", kind, name] => {
                let scalar =
                    Scalar::parse(kind).ok_or_else(|| fail(format!("unknown type in `{line}`")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| fail("property before element".into()))?
                    .properties
                    .push(Property::Scalar(name.to_string(), scalar));
            }
            _ => {}
        }
    }
    let ascii = match format.as_deref() {
        Some("ascii") => true,
        Some("binary_little_endian") => false,
        other => {
            return Err(fail(format!(
                "format {other:?} is not supported; expected ascii or binary_little_endian"
            )))
        }
    };
    let body = &bytes[end..];
    let mut mesh = Mesh::default();
    let text = if ascii {
        String::from_utf8_lossy(body).to_string()
    } else {
        String::new()
    };
    let mut tokens = text.split_ascii_whitespace();
    let mut offset = 0usize;
    let mut next = |scalar: Scalar, what: &str| -> Result<f64, PlyError> {
        if ascii {
            tokens
                .next()
                .and_then(|t| t.parse::<f64>().ok())
                .ok_or_else(|| fail(format!("{what}: missing or bad number")))
        } else {
            let size = scalar.size();
            let slice = body
                .get(offset..offset + size)
                .ok_or_else(|| fail(format!("{what}: file ends early")))?;
            offset += size;
            Ok(scalar.read(slice))
        }
    };
    for element in &elements {
        for i in 0..element.count {
            let mut position = [0.0f32; 3];
            let mut colour = None::<[u8; 3]>;
            for property in &element.properties {
                match property {
                    Property::Scalar(name, scalar) => {
                        let value = next(*scalar, &format!("{} {i}", element.name))?;
                        match name.as_str() {
                            "x" => position[0] = value as f32,
                            "y" => position[1] = value as f32,
                            "z" => position[2] = value as f32,
                            "red" => colour.get_or_insert([0; 3])[0] = value as u8,
                            "green" => colour.get_or_insert([0; 3])[1] = value as u8,
                            "blue" => colour.get_or_insert([0; 3])[2] = value as u8,
                            _ => {}
                        }
                    }
                    Property::List(name, count, item) => {
                        let n = next(*count, &format!("{} {i}", element.name))? as usize;
                        let indices: Vec<u32> = (0..n)
                            .map(|_| {
                                next(*item, &format!("{} {i}", element.name)).map(|v| v as u32)
                            })
                            .collect::<Result<_, _>>()?;
                        if element.name == "face"
                            && (name == "vertex_indices" || name == "vertex_index")
                        {
                            for k in 1..indices.len().saturating_sub(1) {
                                mesh.triangles
                                    .push([indices[0], indices[k], indices[k + 1]]);
                            }
                        }
                    }
                }
            }
            if element.name == "vertex" {
                mesh.positions.push(position);
                if let Some(c) = colour {
                    mesh.colours.push(c);
                }
            }
        }
    }
    mesh.validate().map_err(|e| fail(e.to_string()))?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_with_extra_properties_and_quads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("quad.ply");
        std::fs::write(&path, "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float confidence\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n4 0 1 2 3\n").unwrap();
        let mesh = read_mesh(&path).unwrap();
        assert_eq!(mesh.positions.len(), 4);
        assert_eq!(mesh.triangles.to_vec(), vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn binary_written_by_remar_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        let mesh = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]].into(),
            colours: vec![[1, 2, 3], [4, 5, 6], [7, 8, 9]].into(),
            triangles: vec![[0, 1, 2]].into(),
            ..Default::default()
        };
        super::super::ply::write_mesh(&path, &mesh).unwrap();
        assert_eq!(read_mesh(&path).unwrap(), mesh);
    }

    #[test]
    fn index_out_of_range_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.ply");
        std::fs::write(&path, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n").unwrap();
        let error = read_mesh(&path).unwrap_err().to_string();
        assert!(
            error.contains("bad.ply") && error.contains("names vertex 1"),
            "{error}"
        );
    }
}
