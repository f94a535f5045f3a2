//! Triangle meshes, plain and textured, as they cross the plugin boundary (arrays, no
//! per-element conversion).
use abi_stable::{std_types::RVec, StableAbi};

use crate::image::RgbImage;

/// An indexed triangle mesh; `normals` and `colours` are empty or one per vertex.
#[repr(C)]
#[derive(StableAbi, Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub positions: RVec<[f32; 3]>,
    pub normals: RVec<[f32; 3]>,
    pub colours: RVec<[u8; 3]>,
    /// Counter-clockwise seen from outside (from free space).
    pub triangles: RVec<[u32; 3]>,
}

/// A mesh with one texture and per-vertex texture coordinates (origin top-left, v down).
#[repr(C)]
#[derive(StableAbi, Clone, Debug, PartialEq)]
pub struct TexturedMesh {
    pub mesh: Mesh,
    pub uvs: RVec<[f32; 2]>,
    pub texture: RgbImage,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    #[error("mesh has {positions} vertices but {what} has {len} entries")]
    AttributeLength {
        what: &'static str,
        positions: usize,
        len: usize,
    },
    #[error("triangle {triangle} names vertex {vertex}, but the mesh has {count} vertices")]
    IndexOutOfRange {
        triangle: usize,
        vertex: u32,
        count: usize,
    },
    #[error("vertex {0} has a non-finite coordinate")]
    NotFinite(usize),
}

impl Mesh {
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    pub fn validate(&self) -> Result<(), MeshError> {
        let count = self.positions.len();
        for (what, len) in [
            ("normals", self.normals.len()),
            ("colours", self.colours.len()),
        ] {
            if len != 0 && len != count {
                return Err(MeshError::AttributeLength {
                    what,
                    positions: count,
                    len,
                });
            }
        }
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(MeshError::NotFinite(i));
        }
        for (triangle, indices) in self.triangles.iter().enumerate() {
            if let Some(&vertex) = indices.iter().find(|&&v| v as usize >= count) {
                return Err(MeshError::IndexOutOfRange {
                    triangle,
                    vertex,
                    count,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_index_is_reported() {
        let mesh = Mesh {
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]].into(),
            triangles: vec![[0, 1, 3]].into(),
            ..Default::default()
        };
        assert_eq!(
            mesh.validate(),
            Err(MeshError::IndexOutOfRange {
                triangle: 0,
                vertex: 3,
                count: 3
            })
        );
    }

    #[test]
    fn attribute_length_must_match() {
        let mesh = Mesh {
            positions: vec![[0.0; 3]].into(),
            colours: vec![[0; 3], [0; 3]].into(),
            ..Default::default()
        };
        assert!(mesh.validate().unwrap_err().to_string().contains("colours"));
    }
}
