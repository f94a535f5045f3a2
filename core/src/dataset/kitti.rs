//! KITTI odometry layout: `image_0/NNNNNN.png`, `times.txt`, `calib.txt` (P0…P3), and
//! ground truth `poses.txt` (3×4 world_from_camera per line) in the sequence folder or as
//! `../../poses/<sequence>.txt` in the official tree.
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3};

use super::{image_size, read_text, DatasetError, DatasetKind, FileEntry, FileListing};
use crate::camera::{Camera, Pinhole};

fn numbers(line: &str, file: &Path, index: usize) -> Result<Vec<f64>, DatasetError> {
    line.split_whitespace()
        .map(|v| {
            v.parse::<f64>().map_err(|_| DatasetError::BadLine {
                path: file.display().to_string(),
                line: index + 1,
                message: format!("`{v}` is not a number"),
            })
        })
        .collect()
}

fn read_poses(file: &Path) -> Result<Vec<Isometry3<f64>>, DatasetError> {
    let text = read_text(file)?;
    let mut poses = Vec::new();
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let m = numbers(line, file, index)?;
        if m.len() != 12 || !m.iter().all(|v| v.is_finite()) {
            return Err(DatasetError::BadLine {
                path: file.display().to_string(),
                line: index + 1,
                message: format!(
                    "expected 12 finite numbers (a 3×4 matrix), found {}",
                    m.len()
                ),
            });
        }
        let rotation = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        poses.push(Isometry3::from_parts(
            Translation3::new(m[3], m[7], m[11]),
            crate::geometry::nearest_rotation(&rotation),
        ));
    }
    Ok(poses)
}

pub(super) fn list(
    folder: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
    images: Option<&str>,
) -> Result<FileListing, DatasetError> {
    let image_folder_name = images.unwrap_or("image_0");
    let image_folder = folder.join(image_folder_name);
    if !image_folder.is_dir() {
        return Err(DatasetError::Missing(image_folder.display().to_string()));
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(&image_folder)
        .map_err(|e| DatasetError::Malformed {
            path: image_folder.display().to_string(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::Malformed {
            path: image_folder.display().to_string(),
            message: "holds no .png images".into(),
        });
    }
    let times_file = folder.join("times.txt");
    let times: Vec<f64> = read_text(&times_file)?
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| numbers(l, &times_file, i).map(|v| v.first().copied().unwrap_or(f64::NAN)))
        .collect::<Result<_, _>>()?;
    if times.len() != files.len() {
        return Err(DatasetError::Malformed {
            path: times_file.display().to_string(),
            message: format!(
                "{} timestamps for {} images in {image_folder_name}",
                times.len(),
                files.len()
            ),
        });
    }
    let camera = match camera {
        Some(camera) => camera,
        None => {
            let calib = folder.join("calib.txt");
            let text = read_text(&calib)?;
            let key = format!("P{}:", image_folder_name.trim_start_matches("image_"));
            let (index, line) = text
                .lines()
                .enumerate()
                .find(|(_, l)| l.starts_with(&key))
                .ok_or_else(|| DatasetError::Malformed {
                    path: calib.display().to_string(),
                    message: format!("no `{key}` line"),
                })?;
            let p = numbers(&line[key.len()..], &calib, index)?;
            if p.len() != 12 {
                return Err(DatasetError::BadLine {
                    path: calib.display().to_string(),
                    line: index + 1,
                    message: "expected 12 numbers".into(),
                });
            }
            let (width, height) = image_size(&files[0])?;
            Camera::pinhole(width, height, Pinhole::ideal(p[0], p[5], p[2], p[6]))
        }
    };
    let sequence = folder
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let official = folder
        .parent()
        .and_then(Path::parent)
        .map(|root| root.join("poses").join(format!("{sequence}.txt")));
    let pose_file = match ground_truth {
        Some(file) => Some(file.to_path_buf()),
        None => [Some(folder.join("poses.txt")), official]
            .into_iter()
            .flatten()
            .find(|p| p.exists()),
    };
    let ground_truth = match pose_file {
        Some(file) => {
            let poses = read_poses(&file)?;
            if poses.len() != files.len() {
                return Err(DatasetError::Malformed {
                    path: file.display().to_string(),
                    message: format!("{} poses for {} images", poses.len(), files.len()),
                });
            }
            poses.into_iter().map(Some).collect()
        }
        None => vec![None; files.len()],
    };
    let entries = files
        .into_iter()
        .zip(&times)
        .map(|(image, &timestamp)| FileEntry {
            timestamp,
            image,
            depth: None,
        })
        .collect();
    Ok(FileListing {
        kind: DatasetKind::Kitti,
        path: folder.to_path_buf(),
        camera,
        entries,
        ground_truth,
    })
}
