//! Middlebury multi-view stereo layout (Seitz et al. 2006): PNG images and one `*_par.txt`
//! whose first line counts the images and each next line reads
//! `name.png k11 … k33 r11 … r33 t1 t2 t3`, the projection being `K [R | t]`
//! (camera_from_world = [R | t]). The path is the folder or the `_par.txt` file itself.
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3};

use super::{image_size, read_text, DatasetError, DatasetKind, FileEntry, FileListing};
use crate::camera::{Camera, Pinhole};

/// The `_par.txt` file a path names, or the one file of that name in a folder.
fn parameter_file(path: &Path) -> Result<PathBuf, DatasetError> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| DatasetError::Malformed {
            path: path.display().to_string(),
            message: e.to_string(),
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with("_par.txt"))
        })
        .collect();
    found.sort();
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(DatasetError::Malformed {
            path: path.display().to_string(),
            message: "holds no *_par.txt camera file".into(),
        }),
        n => Err(DatasetError::Malformed {
            path: path.display().to_string(),
            message: format!("holds {n} *_par.txt files; name one as the dataset path"),
        }),
    }
}

/// One line: the image's name, its K, and camera_from_world.
fn parse_line(
    line: &str,
    file: &Path,
    line_number: usize,
) -> Result<(String, Matrix3<f64>, Isometry3<f64>), DatasetError> {
    let bad = |message: String| DatasetError::BadLine {
        path: file.display().to_string(),
        line: line_number,
        message,
    };
    let mut fields = line.split_whitespace();
    let name = fields
        .next()
        .ok_or_else(|| bad("empty line where an image was expected".into()))?
        .to_string();
    let values = fields
        .map(|v| {
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("`{v}` is not a finite number")))
        })
        .collect::<Result<Vec<f64>, _>>()?;
    if values.len() != 21 {
        return Err(bad(format!(
            "expected the image name and 21 numbers (K, R, t), found {} numbers",
            values.len()
        )));
    }
    let k = Matrix3::from_row_slice(&values[0..9]);
    let r = Matrix3::from_row_slice(&values[9..18]);
    let orthonormality = (r.transpose() * r - Matrix3::identity()).abs().max();
    if orthonormality > 1e-3 || r.determinant() <= 0.0 {
        return Err(bad(format!(
            "R is not a rotation (‖RᵀR − I‖ = {orthonormality:.2e}, det = {:.4})",
            r.determinant()
        )));
    }
    let camera_from_world = Isometry3::from_parts(
        Translation3::new(values[18], values[19], values[20]),
        crate::geometry::nearest_rotation(&r),
    );
    Ok((name, k, camera_from_world))
}

pub(super) fn list(
    path: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
    fps: Option<f64>,
) -> Result<FileListing, DatasetError> {
    if let Some(other) = ground_truth {
        return Err(DatasetError::Malformed {
            path: other.display().to_string(),
            message: "a Middlebury set carries its poses in its _par.txt; dataset.ground_truth does not apply".into(),
        });
    }
    let file = parameter_file(path)?;
    let folder = file.parent().unwrap_or(Path::new(".")).to_path_buf();
    let text = read_text(&file)?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty());
    let (first, count_line) = lines.next().ok_or_else(|| DatasetError::Malformed {
        path: file.display().to_string(),
        message: "is empty".into(),
    })?;
    let count: usize = count_line
        .trim()
        .parse()
        .map_err(|_| DatasetError::BadLine {
            path: file.display().to_string(),
            line: first,
            message: format!(
                "expected the number of images, found `{}`",
                count_line.trim()
            ),
        })?;
    let views = lines
        .map(|(n, l)| parse_line(l, &file, n).map(|v| (n, v)))
        .collect::<Result<Vec<_>, _>>()?;
    if views.len() != count {
        return Err(DatasetError::Malformed {
            path: file.display().to_string(),
            message: format!(
                "line {first} announces {count} images, {} follow",
                views.len()
            ),
        });
    }
    let Some((_, (first_name, k0, _))) = views.first() else {
        return Err(DatasetError::Malformed {
            path: file.display().to_string(),
            message: "lists no images".into(),
        });
    };
    // One camera for the sequence: every K must be the first one, without skew.
    for (n, (_, k, _)) in &views {
        if (k - k0).abs().max() > 1e-6 * k0.abs().max() || k[(0, 1)].abs() > 1e-9 {
            return Err(DatasetError::BadLine {
                path: file.display().to_string(),
                line: *n,
                message: "its K differs from the first image's or has skew; one pinhole per set is supported".into(),
            });
        }
    }
    let camera = match camera {
        Some(camera) => camera,
        None => {
            let (width, height) = image_size(&folder.join(first_name))?;
            Camera::pinhole(
                width,
                height,
                Pinhole::ideal(k0[(0, 0)], k0[(1, 1)], k0[(0, 2)], k0[(1, 2)]),
            )
        }
    };
    let fps = fps.unwrap_or(30.0);
    let entries = views
        .iter()
        .enumerate()
        .map(|(i, (_, (name, _, _)))| FileEntry {
            timestamp: i as f64 / fps,
            image: folder.join(name),
            depth: None,
        })
        .collect();
    let ground_truth = views
        .iter()
        .map(|(_, (_, _, camera_from_world))| Some(camera_from_world.inverse()))
        .collect();
    Ok(FileListing {
        kind: DatasetKind::Middlebury,
        path: folder,
        camera,
        entries,
        ground_truth,
    })
}
