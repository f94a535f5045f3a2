//! A folder of images in name order, with intrinsics from the config and timestamps from a
//! frame rate; optional ground truth from a TUM file on the same clock.
use std::path::{Path, PathBuf};

use super::{associate_ground_truth, DatasetError, DatasetKind, FileEntry, FileListing};
use crate::{camera::Camera, formats::tum::read_tum};

pub(super) fn list(
    folder: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
    fps: Option<f64>,
) -> Result<FileListing, DatasetError> {
    let camera = camera.ok_or_else(|| {
        DatasetError::Camera("an image folder needs [dataset.camera] with its intrinsics".into())
    })?;
    let fps = fps.unwrap_or(30.0);
    if !(fps.is_finite() && fps > 0.0) {
        return Err(DatasetError::Malformed {
            path: "dataset.fps".into(),
            message: format!("{fps} must be a positive number"),
        });
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(folder)
        .map_err(|e| DatasetError::Malformed {
            path: folder.display().to_string(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::Malformed {
            path: folder.display().to_string(),
            message: "holds no .png or .jpg images".into(),
        });
    }
    let entries: Vec<FileEntry> = files
        .into_iter()
        .enumerate()
        .map(|(i, image)| FileEntry {
            timestamp: i as f64 / fps,
            image,
            depth: None,
        })
        .collect();
    let times: Vec<f64> = entries.iter().map(|e| e.timestamp).collect();
    let ground_truth = match ground_truth {
        Some(file) => associate_ground_truth(&times, &read_tum(file)?),
        None => vec![None; entries.len()],
    };
    Ok(FileListing {
        kind: DatasetKind::Images,
        path: folder.to_path_buf(),
        camera,
        entries,
        ground_truth,
    })
}
