//! TUM RGB-D layout: `rgb.txt` (and optional `depth.txt`) listing `timestamp file`,
//! `groundtruth.txt` in TUM trajectory format, associated by nearest timestamp.
use std::path::{Path, PathBuf};

use super::{
    associate_ground_truth, image_size, read_text, CameraSpec, DatasetError, DatasetKind,
    FileEntry, FileListing,
};
use crate::{
    camera::{Camera, Pinhole},
    formats::tum::read_tum,
};

/// The published calibrations of the three Freiburg RGB cameras (pinhole, OpenCV distortion).
fn freiburg_camera(path: &Path) -> Option<Camera> {
    let name = path
        .canonicalize()
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
        .to_lowercase();
    let pinhole = if name.contains("freiburg1") || name.contains("fr1") {
        Pinhole {
            fx: 517.306408,
            fy: 516.469215,
            cx: 318.643040,
            cy: 255.313989,
            k1: 0.262383,
            k2: -0.953104,
            p1: -0.005358,
            p2: 0.002628,
            k3: 1.163314,
        }
    } else if name.contains("freiburg2") || name.contains("fr2") {
        Pinhole {
            fx: 520.908620,
            fy: 521.007327,
            cx: 325.141442,
            cy: 249.701764,
            k1: 0.231222,
            k2: -0.784899,
            p1: -0.003257,
            p2: -0.000105,
            k3: 0.917205,
        }
    } else if name.contains("freiburg3") || name.contains("fr3") {
        Pinhole::ideal(535.4, 539.2, 320.1, 247.6)
    } else {
        return None;
    };
    Some(Camera::pinhole(640, 480, pinhole))
}

/// Parses a `timestamp file` list (rgb.txt, depth.txt).
fn read_list(folder: &Path, file: &str) -> Result<Vec<(f64, PathBuf)>, DatasetError> {
    let list_path = folder.join(file);
    let text = read_text(&list_path)?;
    let mut entries = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fail = |message: String| DatasetError::BadLine {
            path: list_path.display().to_string(),
            line: index + 1,
            message,
        };
        let mut parts = line.split_whitespace();
        let (Some(stamp), Some(name)) = (parts.next(), parts.next()) else {
            return Err(fail("expected `timestamp filename`".into()));
        };
        let timestamp: f64 = stamp
            .parse()
            .map_err(|_| fail(format!("timestamp `{stamp}` is not a number")))?;
        if !timestamp.is_finite() {
            return Err(fail(format!("timestamp `{stamp}` is not finite")));
        }
        entries.push((timestamp, folder.join(name)));
    }
    Ok(entries)
}

pub(super) fn list(
    folder: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
) -> Result<FileListing, DatasetError> {
    let rgb = read_list(folder, "rgb.txt")?;
    if rgb.is_empty() {
        return Err(DatasetError::Malformed {
            path: folder.join("rgb.txt").display().to_string(),
            message: "lists no frames".into(),
        });
    }
    // Depth frames are matched to colour frames by nearest timestamp, as TUM's associate.py.
    let depth = if folder.join("depth.txt").exists() {
        read_list(folder, "depth.txt")?
    } else {
        Vec::new()
    };
    let depth_for = |t: f64| {
        depth
            .iter()
            .map(|(dt, p)| ((dt - t).abs(), p))
            .filter(|(d, _)| *d <= super::MAX_ASSOCIATION_S)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, p)| p.clone())
    };
    let entries: Vec<FileEntry> = rgb
        .iter()
        .map(|(t, p)| FileEntry {
            timestamp: *t,
            image: p.clone(),
            depth: depth_for(*t),
        })
        .collect();

    let camera = match camera {
        Some(camera) => camera,
        None => {
            let file = folder.join("camera.toml");
            if file.exists() {
                let text = read_text(&file)?;
                let spec: CameraSpec =
                    toml::from_str(&text).map_err(|e| DatasetError::Malformed {
                        path: file.display().to_string(),
                        message: e.to_string(),
                    })?;
                spec.to_camera()
                    .map_err(|message| DatasetError::Malformed {
                        path: file.display().to_string(),
                        message,
                    })?
            } else {
                freiburg_camera(folder).ok_or_else(|| {
                    DatasetError::Camera(format!(
                        "{} is not a Freiburg sequence and has no camera.toml: give [dataset.camera]",
                        folder.display()
                    ))
                })?
            }
        }
    };
    let (width, height) = image_size(&entries[0].image)?;
    let camera = Camera {
        width,
        height,
        ..camera
    };

    let gt_path = ground_truth
        .map(Path::to_path_buf)
        .unwrap_or_else(|| folder.join("groundtruth.txt"));
    let times: Vec<f64> = entries.iter().map(|e| e.timestamp).collect();
    let ground_truth = if gt_path.exists() {
        associate_ground_truth(&times, &read_tum(&gt_path)?)
    } else if ground_truth.is_some() {
        return Err(DatasetError::Missing(gt_path.display().to_string()));
    } else {
        vec![None; times.len()]
    };
    Ok(FileListing {
        kind: DatasetKind::Tum,
        path: folder.to_path_buf(),
        camera,
        entries,
        ground_truth,
    })
}
