//! TUM trajectory files: `timestamp tx ty tz qx qy qz qw` per line, world_from_camera.
use std::{io::Write, path::Path};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    pub timestamp: f64,
    pub world_from_camera: Isometry3<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrajectoryError {
    #[error("cannot read trajectory {path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: line {line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    #[error("cannot write trajectory {path}: {message}")]
    Write { path: String, message: String },
}

/// Parses TUM text; `origin` names the source in errors. Lines starting with `#` and blank
/// lines are skipped; commas are accepted as separators too.
pub fn parse_tum(text: &str, origin: &str) -> Result<Vec<StampedPose>, TrajectoryError> {
    let mut poses = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fail = |message: String| TrajectoryError::Line {
            path: origin.to_string(),
            line: index + 1,
            message,
        };
        let values: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<f64>()
                    .map_err(|_| fail(format!("`{s}` is not a number")))
            })
            .collect::<Result<_, _>>()?;
        if values.len() != 8 {
            return Err(fail(format!(
                "expected 8 numbers (timestamp tx ty tz qx qy qz qw), found {}",
                values.len()
            )));
        }
        if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
            return Err(fail(format!("{bad} is not a finite number")));
        }
        let q = Quaternion::new(values[7], values[4], values[5], values[6]);
        if (q.norm() - 1.0).abs() > 1e-2 {
            return Err(fail(format!("quaternion norm {:.4} is not 1", q.norm())));
        }
        poses.push(StampedPose {
            timestamp: values[0],
            world_from_camera: Isometry3::from_parts(
                Translation3::new(values[1], values[2], values[3]),
                UnitQuaternion::from_quaternion(q),
            ),
        });
    }
    Ok(poses)
}

pub fn read_tum(path: &Path) -> Result<Vec<StampedPose>, TrajectoryError> {
    let text = std::fs::read_to_string(path).map_err(|e| TrajectoryError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    parse_tum(&text, &path.display().to_string())
}

pub fn format_tum(poses: &[StampedPose]) -> String {
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for pose in poses {
        let t = pose.world_from_camera.translation.vector;
        let q = pose.world_from_camera.rotation.quaternion();
        text.push_str(&format!(
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            pose.timestamp, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        ));
    }
    text
}

pub fn write_tum(path: &Path, poses: &[StampedPose]) -> Result<(), TrajectoryError> {
    let text = format_tum(poses);
    super::write_atomically(path, |w| w.write_all(text.as_bytes())).map_err(|e| {
        TrajectoryError::Write {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    })
}

/// For each query time, the index of the nearest pose within `max_difference` seconds
/// (`poses` sorted by time), as the TUM tools associate.
pub fn associate(
    query_times: &[f64],
    poses: &[StampedPose],
    max_difference: f64,
) -> Vec<Option<usize>> {
    query_times
        .iter()
        .map(|&t| {
            let after = poses.partition_point(|p| p.timestamp < t);
            let candidates = [after.checked_sub(1), (after < poses.len()).then_some(after)];
            candidates
                .into_iter()
                .flatten()
                .map(|i| (i, (poses[i].timestamp - t).abs()))
                .filter(|(_, d)| *d <= max_difference)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let poses = vec![StampedPose {
            timestamp: 1305031240.529672,
            world_from_camera: Isometry3::new(
                nalgebra::Vector3::new(1.0, 2.0, 3.0),
                nalgebra::Vector3::new(0.1, 0.2, 0.3),
            ),
        }];
        let back = parse_tum(&format_tum(&poses), "mem").unwrap();
        assert!((back[0].timestamp - poses[0].timestamp).abs() < 1e-6);
        assert!(
            (back[0].world_from_camera.to_homogeneous()
                - poses[0].world_from_camera.to_homogeneous())
            .norm()
                < 1e-8
        );
    }

    #[test]
    fn bad_line_is_named() {
        let error = parse_tum("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", "gt.txt")
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("gt.txt: line 3") && error.contains("found 7"),
            "{error}"
        );
        let nan = parse_tum("1 nan 0 0 0 0 0 1\n", "gt.txt")
            .unwrap_err()
            .to_string();
        assert!(nan.contains("line 1"), "{nan}");
    }

    #[test]
    fn association_takes_nearest_within_limit() {
        let pose = |t| StampedPose {
            timestamp: t,
            world_from_camera: Isometry3::identity(),
        };
        let poses = vec![pose(1.0), pose(1.01), pose(1.5)];
        let matched = associate(&[0.99, 1.006, 1.2, 1.49, 2.0], &poses, 0.02);
        assert_eq!(matched, vec![Some(0), Some(1), None, Some(2), None]);
    }
}
