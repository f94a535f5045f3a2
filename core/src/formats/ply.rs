//! PLY, binary little endian: point clouds with colour and observation count, and meshes.
use std::{
    io::{BufRead, BufReader, Read, Write},
    path::Path,
};

use crate::{map::MapPoint, mesh::Mesh};

#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
    #[error("cannot read {path}: {message}")]
    Read { path: String, message: String },
}

/// A point as stored in a point-cloud PLY.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyPoint {
    pub position: [f32; 3],
    pub colour: [u8; 3],
    pub observations: u32,
}

fn write_error(path: &Path) -> impl Fn(std::io::Error) -> PlyError + '_ {
    move |e| PlyError::Write {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Writes map points: x y z (float), red green blue (uchar), observations (uint).
pub fn write_points(path: &Path, points: &[MapPoint]) -> Result<(), PlyError> {
    super::write_atomically(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment remar map points\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\n\
             property uint observations\nend_header\n",
            points.len()
        )?;
        for point in points {
            for v in point.position {
                w.write_all(&(v as f32).to_le_bytes())?;
            }
            w.write_all(&point.colour)?;
            w.write_all(&(point.observations.len() as u32).to_le_bytes())?;
        }
        Ok(())
    })
    .map_err(write_error(path))
}

/// Reads a point cloud written by `write_points`.
pub fn read_points(path: &Path) -> Result<Vec<PlyPoint>, PlyError> {
    let fail = |message: String| PlyError::Read {
        path: path.display().to_string(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| fail(e.to_string()))?;
    let mut reader = BufReader::new(file);
    let mut count = None;
    let mut properties = Vec::new();
    loop {
        let mut line = String::new();
        if reader
            .read_line(&mut line)
            .map_err(|e| fail(e.to_string()))?
            == 0
        {
            return Err(fail("header ends before end_header".into()));
        }
        let line = line.trim();
        if let Some(n) = line.strip_prefix("element vertex ") {
            count = Some(
                n.trim()
                    .parse::<usize>()
                    .map_err(|_| fail(format!("bad vertex count `{n}`")))?,
            );
        } else if let Some(p) = line.strip_prefix("property ") {
            properties.push(p.to_string());
        } else if line.starts_with("format") && line != "format binary_little_endian 1.0" {
            return Err(fail(format!(
                "unsupported `{line}`; expected binary_little_endian 1.0"
            )));
        } else if line == "end_header" {
            break;
        }
    }
    let expected = [
        "float x",
        "float y",
        "float z",
        "uchar red",
        "uchar green",
        "uchar blue",
        "uint observations",
    ];
    if properties != expected {
        return Err(fail(format!(
            "vertex properties {properties:?} are not {expected:?}"
        )));
    }
    let count = count.ok_or_else(|| fail("no `element vertex` line".into()))?;
    let mut points = Vec::with_capacity(count);
    let mut record = [0u8; 19];
    for i in 0..count {
        reader
            .read_exact(&mut record)
            .map_err(|e| fail(format!("vertex {i}: {e}")))?;
        let f =
            |o: usize| f32::from_le_bytes([record[o], record[o + 1], record[o + 2], record[o + 3]]);
        points.push(PlyPoint {
            position: [f(0), f(4), f(8)],
            colour: [record[12], record[13], record[14]],
            observations: u32::from_le_bytes([record[15], record[16], record[17], record[18]]),
        });
    }
    Ok(points)
}

/// Writes a mesh: vertices with colour (white where the mesh has none), triangles.
pub fn write_mesh(path: &Path, mesh: &Mesh) -> Result<(), PlyError> {
    super::write_atomically(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment remar mesh\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\n\
             element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
            mesh.positions.len(),
            mesh.triangles.len()
        )?;
        for (i, position) in mesh.positions.iter().enumerate() {
            for v in position {
                w.write_all(&v.to_le_bytes())?;
            }
            w.write_all(mesh.colours.get(i).unwrap_or(&[255, 255, 255]))?;
        }
        for triangle in mesh.triangles.iter() {
            w.write_all(&[3u8])?;
            for v in triangle {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        Ok(())
    })
    .map_err(write_error(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Observation;

    #[test]
    fn points_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("points.ply");
        let point = MapPoint {
            id: 3,
            position: [1.0, -2.0, 0.25],
            colour: [9, 8, 7],
            observations: vec![
                Observation {
                    keyframe_id: 0,
                    pixel: [0.0, 0.0]
                };
                4
            ]
            .into(),
            inliers: 0,
            outliers: 0,
            created_at: 0.0,
            revision: 0,
        };
        write_points(&path, &[point.clone(), point]).unwrap();
        let back = read_points(&path).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            back[1],
            PlyPoint {
                position: [1.0, -2.0, 0.25],
                colour: [9, 8, 7],
                observations: 4
            }
        );
    }

    #[test]
    fn truncated_file_is_an_error_naming_the_vertex() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("points.ply");
        write_points(&path, &[]).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes).replace("element vertex 0", "element vertex 2");
        bytes = text.into_bytes();
        std::fs::write(&path, bytes).unwrap();
        let error = read_points(&path).unwrap_err().to_string();
        assert!(error.contains("vertex 0"), "{error}");
    }
}
