//! COLMAP's text model (`cameras.txt`, `images.txt`, `points3D.txt`, and the images), in and
//! out, so maps from COLMAP or any SfM tool can be meshed and textured here and ours opened
//! in COLMAP or OpenMVS. COLMAP puts pixel centres at +0.5 and stores camera_from_world.
use std::{
    collections::BTreeMap,
    fmt::Write as _,
    path::{Path, PathBuf},
};

use abi_stable::std_types::{RArc, RVec};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::{
    camera::{Camera, CameraModel, Fov, Pinhole},
    geometry::Se3,
    image::RgbImage,
    map::{Keyframe, MapPoint, Observation, SceneMap},
};

#[derive(Debug, thiserror::Error)]
pub enum ColmapError {
    #[error("{path}: line {line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    File { path: String, message: String },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> ColmapError + '_ {
    move |e| ColmapError::File {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn camera_line(id: usize, camera: &Camera) -> String {
    let (w, h) = (camera.width, camera.height);
    match camera.model {
        CameraModel::Pinhole(p) if [p.k1, p.k2, p.p1, p.p2, p.k3].iter().all(|v| *v == 0.0) => {
            format!(
                "{id} PINHOLE {w} {h} {} {} {} {}",
                p.fx,
                p.fy,
                p.cx + 0.5,
                p.cy + 0.5
            )
        }
        CameraModel::Pinhole(p) if p.k3 == 0.0 => {
            format!(
                "{id} OPENCV {w} {h} {} {} {} {} {} {} {} {}",
                p.fx,
                p.fy,
                p.cx + 0.5,
                p.cy + 0.5,
                p.k1,
                p.k2,
                p.p1,
                p.p2
            )
        }
        CameraModel::Pinhole(p) => format!(
            "{id} FULL_OPENCV {w} {h} {} {} {} {} {} {} {} {} {} 0 0 0",
            p.fx,
            p.fy,
            p.cx + 0.5,
            p.cy + 0.5,
            p.k1,
            p.k2,
            p.p1,
            p.p2,
            p.k3
        ),
        CameraModel::Fov(f) => format!(
            "{id} FOV {w} {h} {} {} {} {} {}",
            f.fx,
            f.fy,
            f.cx + 0.5,
            f.cy + 0.5,
            f.omega
        ),
    }
}

/// Writes the map as a COLMAP text model into `dir`, keyframe images under `dir/images/`.
pub fn write_model(map: &SceneMap, dir: &Path) -> Result<(), ColmapError> {
    std::fs::create_dir_all(dir.join("images")).map_err(io(dir))?;
    let mut cameras: Vec<Camera> = Vec::new();
    let mut camera_of = BTreeMap::new();
    for keyframe in map.keyframes.iter() {
        let index = cameras
            .iter()
            .position(|c| *c == keyframe.camera)
            .unwrap_or_else(|| {
                cameras.push(keyframe.camera);
                cameras.len() - 1
            });
        camera_of.insert(keyframe.id, index + 1);
    }
    let mut text = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    for (i, camera) in cameras.iter().enumerate() {
        text += &camera_line(i + 1, camera);
        text.push('\n');
    }
    super::write_text(&dir.join("cameras.txt"), &text).map_err(io(&dir.join("cameras.txt")))?;

    // Each keyframe's observations, in point order, become its POINTS2D.
    let mut points2d: BTreeMap<u64, Vec<([f64; 2], u64)>> = BTreeMap::new();
    let mut tracks: Vec<Vec<(usize, usize)>> = Vec::new();
    let image_id: BTreeMap<u64, usize> = map
        .keyframes
        .iter()
        .enumerate()
        .map(|(i, k)| (k.id, i + 1))
        .collect();
    for point in map.points.iter() {
        let mut track = Vec::new();
        for observation in point.observations.iter() {
            let list = points2d.entry(observation.keyframe_id).or_default();
            track.push((
                image_id.get(&observation.keyframe_id).copied().unwrap_or(0),
                list.len(),
            ));
            list.push((observation.pixel, point.id + 1));
        }
        tracks.push(track);
    }
    let mut text = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    for (i, keyframe) in map.keyframes.iter().enumerate() {
        let camera_from_world = keyframe.world_from_camera.to_isometry().inverse();
        let q = camera_from_world.rotation.quaternion();
        let t = camera_from_world.translation.vector;
        let name = format!("keyframe-{:06}.png", keyframe.id);
        let _ = writeln!(
            text,
            "{} {} {} {} {} {} {} {} {} {name}",
            i + 1,
            q.w,
            q.i,
            q.j,
            q.k,
            t.x,
            t.y,
            t.z,
            camera_of[&keyframe.id]
        );
        let observations = points2d.get(&keyframe.id).map(Vec::as_slice).unwrap_or(&[]);
        let cells: Vec<String> = observations
            .iter()
            .map(|(p, id)| format!("{} {} {id}", p[0] + 0.5, p[1] + 0.5))
            .collect();
        text += &cells.join(" ");
        text.push('\n');
        keyframe
            .image
            .write_png(&dir.join("images").join(&name))
            .map_err(|e| ColmapError::File {
                path: name.clone(),
                message: e.to_string(),
            })?;
    }
    super::write_text(&dir.join("images.txt"), &text).map_err(io(&dir.join("images.txt")))?;

    let mut text = String::from("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    for (point, track) in map.points.iter().zip(&tracks) {
        let [x, y, z] = point.position;
        let [r, g, b] = point.colour;
        let cells: Vec<String> = track
            .iter()
            .map(|(image, index)| format!("{image} {index}"))
            .collect();
        let _ = writeln!(
            text,
            "{} {x} {y} {z} {r} {g} {b} 0 {}",
            point.id + 1,
            cells.join(" ")
        );
    }
    super::write_text(&dir.join("points3D.txt"), &text).map_err(io(&dir.join("points3D.txt")))
}

fn data_lines(path: &Path) -> Result<Vec<(usize, String)>, ColmapError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    Ok(text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .filter(|(_, l)| !l.starts_with('#'))
        .collect())
}

fn numbers(path: &Path, line: usize, words: &[&str]) -> Result<Vec<f64>, ColmapError> {
    words
        .iter()
        .map(|w| {
            w.parse::<f64>().map_err(|_| ColmapError::Line {
                path: path.display().to_string(),
                line,
                message: format!("`{w}` is not a number"),
            })
        })
        .collect()
}

fn parse_camera(path: &Path, line: usize, words: &[&str]) -> Result<(u64, Camera), ColmapError> {
    let fail = |message: String| ColmapError::Line {
        path: path.display().to_string(),
        line,
        message,
    };
    if words.len() < 5 {
        return Err(fail("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS".into()));
    }
    let v = numbers(
        path,
        line,
        &[&[words[0], words[2], words[3]][..], &words[4..]].concat(),
    )?;
    let (id, width, height, p) = (v[0] as u64, v[1] as u32, v[2] as u32, &v[3..]);
    let need = |n: usize| {
        if p.len() == n {
            Ok(())
        } else {
            Err(fail(format!(
                "model {} needs {n} parameters, found {}",
                words[1],
                p.len()
            )))
        }
    };
    let pinhole = |fx: f64, fy: f64, cx: f64, cy: f64| Pinhole::ideal(fx, fy, cx - 0.5, cy - 0.5);
    let model = match words[1] {
        "SIMPLE_PINHOLE" => { need(3)?; CameraModel::Pinhole(pinhole(p[0], p[0], p[1], p[2])) }
        "PINHOLE" => { need(4)?; CameraModel::Pinhole(pinhole(p[0], p[1], p[2], p[3])) }
        "SIMPLE_RADIAL" => { need(4)?; CameraModel::Pinhole(Pinhole { k1: p[3], ..pinhole(p[0], p[0], p[1], p[2]) }) }
        "RADIAL" => { need(5)?; CameraModel::Pinhole(Pinhole { k1: p[3], k2: p[4], ..pinhole(p[0], p[0], p[1], p[2]) }) }
        "OPENCV" => { need(8)?; CameraModel::Pinhole(Pinhole { k1: p[4], k2: p[5], p1: p[6], p2: p[7], ..pinhole(p[0], p[1], p[2], p[3]) }) }
        "FULL_OPENCV" => {
            need(12)?;
            if p[9..].iter().any(|v| *v != 0.0) {
                return Err(fail("FULL_OPENCV with k4, k5 or k6 is not supported (the rational model); only k1 k2 p1 p2 k3".into()));
            }
            CameraModel::Pinhole(Pinhole { k1: p[4], k2: p[5], p1: p[6], p2: p[7], k3: p[8], ..pinhole(p[0], p[1], p[2], p[3]) })
        }
        "FOV" => { need(5)?; CameraModel::Fov(Fov { fx: p[0], fy: p[1], cx: p[2] - 0.5, cy: p[3] - 0.5, omega: p[4] }) }
        other => return Err(fail(format!("camera model {other} is not supported; expected SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV or FOV"))),
    };
    let camera = Camera {
        width,
        height,
        model,
    };
    camera.validate().map_err(|e| fail(e.to_string()))?;
    Ok((id, camera))
}

/// Reads a COLMAP text model; images from `image_dir` (default `dir/images`).
pub fn read_model(dir: &Path, image_dir: Option<&Path>) -> Result<SceneMap, ColmapError> {
    let image_dir: PathBuf = image_dir
        .map(Path::to_path_buf)
        .unwrap_or_else(|| dir.join("images"));
    let cameras_path = dir.join("cameras.txt");
    let mut cameras = BTreeMap::new();
    for (line, text) in data_lines(&cameras_path)? {
        if text.is_empty() {
            continue;
        }
        let words: Vec<&str> = text.split_whitespace().collect();
        let (id, camera) = parse_camera(&cameras_path, line, &words)?;
        cameras.insert(id, camera);
    }
    let images_path = dir.join("images.txt");
    let lines = data_lines(&images_path)?;
    let mut keyframes = Vec::new();
    let mut observations_by_image: BTreeMap<u64, (u64, Vec<[f64; 2]>)> = BTreeMap::new();
    let mut k = 0;
    while k < lines.len() {
        let (line, text) = &lines[k];
        if text.is_empty() {
            k += 1;
            continue;
        }
        let fail = |message: String| ColmapError::Line {
            path: images_path.display().to_string(),
            line: *line,
            message,
        };
        let words: Vec<&str> = text.split_whitespace().collect();
        if words.len() < 10 {
            return Err(fail(
                "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME".into(),
            ));
        }
        let v = numbers(&images_path, *line, &words[..9])?;
        let camera = *cameras
            .get(&(v[8] as u64))
            .ok_or_else(|| fail(format!("camera {} is not in cameras.txt", v[8])))?;
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(v[1], v[2], v[3], v[4]));
        let camera_from_world =
            Isometry3::from_parts(Translation3::new(v[5], v[6], v[7]), rotation);
        let name = words[9..].join(" ");
        let image_path = image_dir.join(&name);
        let image = RgbImage::read(&image_path).map_err(|e| fail(e.to_string()))?;
        if (image.width(), image.height()) != (camera.width, camera.height) {
            return Err(fail(format!(
                "{name} is {}×{}, its camera {}×{}",
                image.width(),
                image.height(),
                camera.width,
                camera.height
            )));
        }
        let id = v[0] as u64;
        // The POINTS2D line; its point ids are redundant with the tracks of points3D.txt.
        let points_line = lines.get(k + 1).map(|(_, t)| t.clone()).unwrap_or_default();
        let values = numbers(
            &images_path,
            line + 1,
            &points_line.split_whitespace().collect::<Vec<_>>(),
        )?;
        let pixels = values
            .chunks(3)
            .filter(|c| c.len() == 3)
            .map(|c| [c[0] - 0.5, c[1] - 0.5])
            .collect();
        observations_by_image.insert(id, (id, pixels));
        keyframes.push(Keyframe {
            id,
            timestamp: keyframes.len() as f64,
            world_from_camera: Se3::from_isometry(&camera_from_world.inverse()),
            camera,
            image: RArc::new(image),
            revision: 1,
        });
        k += 2;
    }
    let points_path = dir.join("points3D.txt");
    let mut points = Vec::new();
    for (line, text) in data_lines(&points_path)? {
        if text.is_empty() {
            continue;
        }
        let fail = |message: String| ColmapError::Line {
            path: points_path.display().to_string(),
            line,
            message,
        };
        let words: Vec<&str> = text.split_whitespace().collect();
        if words.len() < 8 || !(words.len() - 8).is_multiple_of(2) {
            return Err(fail(
                "expected POINT3D_ID X Y Z R G B ERROR then (IMAGE_ID, POINT2D_IDX) pairs".into(),
            ));
        }
        let v = numbers(&points_path, line, &words)?;
        let mut observations = Vec::new();
        for pair in v[8..].chunks(2) {
            let (image, index) = (pair[0] as u64, pair[1] as usize);
            let pixel = observations_by_image
                .get(&image)
                .and_then(|(_, pixels)| pixels.get(index))
                .ok_or_else(|| {
                    fail(format!(
                        "track names image {image} point {index}, which images.txt does not have"
                    ))
                })?;
            observations.push(Observation {
                keyframe_id: image,
                pixel: *pixel,
            });
        }
        points.push(MapPoint {
            id: v[0] as u64,
            position: [v[1], v[2], v[3]],
            colour: [v[4] as u8, v[5] as u8, v[6] as u8],
            inliers: observations.len() as u32,
            observations: RVec::from(observations),
            outliers: 0,
            created_at: 0.0,
            revision: 1,
        });
    }
    let map = SceneMap {
        revision: 1,
        keyframes: keyframes.into(),
        points: points.into(),
        removed: RVec::new(),
    };
    map.validate().map_err(|e| ColmapError::File {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(map)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> SceneMap {
        let camera = Camera::pinhole(
            8,
            6,
            Pinhole {
                fx: 5.0,
                fy: 5.5,
                cx: 3.5,
                cy: 2.5,
                k1: 0.1,
                k2: -0.01,
                p1: 0.001,
                p2: 0.002,
                k3: 0.0003,
            },
        );
        let keyframe = |id: u64, x: f64| Keyframe {
            id,
            timestamp: 0.0,
            world_from_camera: Se3::from_isometry(&Isometry3::new(
                nalgebra::Vector3::new(x, 0.1, 0.0),
                nalgebra::Vector3::new(0.0, 0.1, 0.0),
            )),
            camera,
            image: RArc::new(RgbImage::filled(8, 6, [id as u8, 2, 3])),
            revision: 1,
        };
        let point = MapPoint {
            id: 4,
            position: [0.1, 0.2, 2.0],
            colour: [9, 8, 7],
            observations: vec![
                Observation {
                    keyframe_id: 10,
                    pixel: [3.25, 2.5],
                },
                Observation {
                    keyframe_id: 20,
                    pixel: [1.0, 2.75],
                },
            ]
            .into(),
            inliers: 2,
            outliers: 0,
            created_at: 0.0,
            revision: 1,
        };
        SceneMap {
            revision: 1,
            keyframes: vec![keyframe(10, 0.0), keyframe(20, 0.2)].into(),
            points: vec![point].into(),
            removed: RVec::new(),
        }
    }

    #[test]
    fn round_trip_keeps_cameras_poses_points_and_tracks() {
        let dir = tempfile::tempdir().unwrap();
        let original = map();
        write_model(&original, dir.path()).unwrap();
        let back = read_model(dir.path(), None).unwrap();
        assert_eq!(back.keyframes.len(), 2);
        assert_eq!(back.keyframes[0].camera, original.keyframes[0].camera);
        let (a, b) = (
            back.keyframes[1].world_from_camera.to_isometry(),
            original.keyframes[1].world_from_camera.to_isometry(),
        );
        assert!((a.to_homogeneous() - b.to_homogeneous()).norm() < 1e-9);
        assert_eq!(*back.keyframes[1].image, *original.keyframes[1].image);
        let (p, q) = (&back.points[0], &original.points[0]);
        assert_eq!((p.position, p.colour), (q.position, q.colour));
        // Image ids are renumbered from 1; pixels survive the +0.5 convention exactly.
        let pixels: Vec<[f64; 2]> = p.observations.iter().map(|o| o.pixel).collect();
        assert_eq!(pixels, vec![[3.25, 2.5], [1.0, 2.75]]);
    }

    #[test]
    fn unknown_camera_model_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        write_model(&map(), dir.path()).unwrap();
        std::fs::write(
            dir.path().join("cameras.txt"),
            "# c\n1 THIN_PRISM_FISHEYE 8 6 1 2 3 4 5 6 7 8 9 10 11 12\n",
        )
        .unwrap();
        let error = read_model(dir.path(), None).unwrap_err().to_string();
        assert!(
            error.contains("cameras.txt: line 2") && error.contains("THIN_PRISM_FISHEYE"),
            "{error}"
        );
    }
}
