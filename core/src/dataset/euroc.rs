//! EuRoC/ASL layout: `mav0/cam0/data.csv` (ns, file), `sensor.yaml` (intrinsics,
//! radial-tangential distortion, T_BS), ground truth from the state estimate CSV (body
//! poses, moved to the camera by T_BS), or a camera trajectory file.
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4, Quaternion, Translation3, UnitQuaternion};

use super::{associate_ground_truth, read_text, DatasetError, DatasetKind, FileEntry, FileListing};
use crate::{
    camera::{Camera, Pinhole},
    formats::tum::{parse_tum, StampedPose},
};

/// The numbers of a YAML flow list `key: [a, b, …]`, which may run over several lines.
fn yaml_list(text: &str, key: &str, file: &Path) -> Result<Vec<f64>, DatasetError> {
    let fail = |message: String| DatasetError::Malformed {
        path: file.display().to_string(),
        message,
    };
    let pattern = format!("{key}:");
    let start = text
        .lines()
        .scan(0usize, |offset, line| {
            let here = *offset;
            *offset += line.len() + 1;
            Some((here, line))
        })
        .find(|(_, line)| line.trim_start().starts_with(&pattern))
        .map(|(offset, line)| offset + line.find(&pattern).unwrap_or(0) + pattern.len())
        .ok_or_else(|| fail(format!("no `{key}`")))?;
    let rest = &text[start..];
    let open = rest
        .find('[')
        .ok_or_else(|| fail(format!("`{key}` is not a [list]")))?;
    let close = rest[open..]
        .find(']')
        .ok_or_else(|| fail(format!("`{key}`: unclosed [")))?
        + open;
    rest[open + 1..close]
        .split(',')
        .map(|v| v.split('#').next().unwrap_or("").trim())
        .filter(|v| !v.is_empty())
        .map(|v| {
            v.parse::<f64>()
                .map_err(|_| fail(format!("`{key}`: `{v}` is not a number")))
        })
        .collect()
}

struct Sensor {
    camera: Camera,
    body_from_camera: Isometry3<f64>,
}

fn read_sensor(file: &Path) -> Result<Sensor, DatasetError> {
    let text = read_text(file)?;
    let fail = |message: String| DatasetError::Malformed {
        path: file.display().to_string(),
        message,
    };
    let intrinsics = yaml_list(&text, "intrinsics", file)?;
    let resolution = yaml_list(&text, "resolution", file)?;
    if intrinsics.len() != 4 || resolution.len() != 2 {
        return Err(fail(format!(
            "expected 4 intrinsics and 2 resolution values, found {} and {}",
            intrinsics.len(),
            resolution.len()
        )));
    }
    if let Some(model) = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("distortion_model:"))
    {
        let model = model.split('#').next().unwrap_or("").trim();
        if model != "radial-tangential" {
            return Err(fail(format!(
                "distortion_model `{model}` is not supported; expected radial-tangential"
            )));
        }
    }
    let d = yaml_list(&text, "distortion_coefficients", file)?;
    if d.len() != 4 && d.len() != 5 {
        return Err(fail(format!(
            "expected 4 or 5 distortion coefficients, found {}",
            d.len()
        )));
    }
    let pinhole = Pinhole {
        fx: intrinsics[0],
        fy: intrinsics[1],
        cx: intrinsics[2],
        cy: intrinsics[3],
        k1: d[0],
        k2: d[1],
        p1: d[2],
        p2: d[3],
        k3: d.get(4).copied().unwrap_or(0.0),
    };
    let camera = Camera::pinhole(resolution[0] as u32, resolution[1] as u32, pinhole);
    camera.validate().map_err(|e| fail(e.to_string()))?;
    let t_bs = yaml_list(&text, "data", file)?;
    if t_bs.len() != 16 {
        return Err(fail(format!(
            "T_BS: expected 16 numbers, found {}",
            t_bs.len()
        )));
    }
    let m = Matrix4::from_row_slice(&t_bs);
    let rotation = crate::geometry::nearest_rotation(&m.fixed_view::<3, 3>(0, 0).into_owned());
    let translation = Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Sensor {
        camera,
        body_from_camera: Isometry3::from_parts(translation, rotation),
    })
}

/// EuRoC CSV poses: `ns, px, py, pz, qw, qx, qy, qz[, …]`.
fn parse_euroc_csv(text: &str, file: &Path) -> Result<Vec<StampedPose>, DatasetError> {
    let mut poses = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fail = |message: String| DatasetError::BadLine {
            path: file.display().to_string(),
            line: index + 1,
            message,
        };
        let values: Vec<f64> = line
            .split(',')
            .take(8)
            .map(|v| {
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| fail(format!("`{}` is not a number", v.trim())))
            })
            .collect::<Result<_, _>>()?;
        if values.len() < 8 {
            return Err(fail(format!(
                "expected ns, p xyz, q wxyz (8 values), found {}",
                values.len()
            )));
        }
        let q = Quaternion::new(values[4], values[5], values[6], values[7]);
        if !values.iter().all(|v| v.is_finite()) || (q.norm() - 1.0).abs() > 1e-2 {
            return Err(fail(
                "pose is not finite or its quaternion is not unit".into(),
            ));
        }
        poses.push(StampedPose {
            timestamp: values[0] * 1e-9,
            world_from_camera: Isometry3::from_parts(
                Translation3::new(values[1], values[2], values[3]),
                UnitQuaternion::from_quaternion(q),
            ),
        });
    }
    Ok(poses)
}

/// A trajectory file of either format: commas mean EuRoC CSV (ns), otherwise TUM (seconds).
fn read_trajectory(file: &Path) -> Result<Vec<StampedPose>, DatasetError> {
    let text = read_text(file)?;
    let first = text
        .lines()
        .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .unwrap_or("");
    if first.contains(',') {
        parse_euroc_csv(&text, file)
    } else {
        Ok(parse_tum(&text, &file.display().to_string())?)
    }
}

fn single_file_in(folder: &Path) -> Option<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    (files.len() == 1).then(|| files.remove(0))
}

pub(super) fn list(
    root: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
) -> Result<FileListing, DatasetError> {
    let cam0 = root.join("mav0").join("cam0");
    let csv = cam0.join("data.csv");
    let text = read_text(&csv)?;
    let mut entries = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fail = |message: String| DatasetError::BadLine {
            path: csv.display().to_string(),
            line: index + 1,
            message,
        };
        let (stamp, name) = line
            .split_once(',')
            .ok_or_else(|| fail("expected `timestamp [ns],filename`".into()))?;
        let ns: u64 = stamp
            .trim()
            .parse()
            .map_err(|_| fail(format!("timestamp `{}` is not an integer", stamp.trim())))?;
        entries.push(FileEntry {
            timestamp: ns as f64 * 1e-9,
            image: cam0.join("data").join(name.trim()),
            depth: None,
        });
    }
    if entries.is_empty() {
        return Err(DatasetError::Malformed {
            path: csv.display().to_string(),
            message: "lists no frames".into(),
        });
    }
    let sensor = read_sensor(&cam0.join("sensor.yaml"))?;
    let camera = camera.unwrap_or(sensor.camera);

    let times: Vec<f64> = entries.iter().map(|e| e.timestamp).collect();
    let state = root
        .join("mav0")
        .join("state_groundtruth_estimate0")
        .join("data.csv");
    let poses = if let Some(file) = ground_truth {
        Some(read_trajectory(file)?)
    } else if state.exists() {
        // The state estimate gives world_from_body; the camera sits at body_from_camera.
        let body = parse_euroc_csv(&read_text(&state)?, &state)?;
        Some(
            body.into_iter()
                .map(|p| StampedPose {
                    timestamp: p.timestamp,
                    world_from_camera: p.world_from_camera * sensor.body_from_camera,
                })
                .collect(),
        )
    } else {
        single_file_in(&root.join("ground_truth_cam0"))
            .map(|f| read_trajectory(&f))
            .transpose()?
    };
    let ground_truth = match poses {
        Some(poses) => associate_ground_truth(&times, &poses),
        None => vec![None; times.len()],
    };
    Ok(FileListing {
        kind: DatasetKind::Euroc,
        path: root.to_path_buf(),
        camera,
        entries,
        ground_truth,
    })
}
