//! Saving and loading the map: a folder with a versioned manifest (`manifest.json`: camera,
//! keyframe poses and measurements, points with their source patch and PTAM's counts) and
//! each keyframe's colour image (PNG), from which the pyramid and corners are rebuilt. A
//! loaded map is tracked into by relocalisation.
use std::{collections::BTreeMap, path::Path};

use remar_core::{
    abi_stable::std_types::RArc,
    nalgebra::{Point2, Vector3},
    Camera, PluginError, Se3,
};
use serde::{Deserialize, Serialize};

use crate::{
    frame::TrackingFrame,
    map::{KeyframeData, Map, Measurement, PointData},
};

pub const FORMAT: &str = "remar-ptam-map/1";

/// Levels of the tracking pyramid a measurement or source patch may name.
const LEVELS: usize = 4;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedKeyframe {
    id: u64,
    timestamp: f64,
    camera_from_world: Se3,
    image: String,
    /// `[point, x, y, level]`: the point's index in `points`, the level-0 pixel, the level.
    measurements: Vec<(usize, f64, f64, usize)>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedPoint {
    position: [f64; 3],
    /// Index in `keyframes` of the keyframe whose patch tracking searches for.
    source: usize,
    source_level: usize,
    source_pixel: [f64; 2],
    colour: [u8; 3],
    inliers: u32,
    outliers: u32,
    created_at: f64,
    revision: u64,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format: String,
    /// The camera the images and measurements are in.
    camera: Camera,
    revision: u64,
    keyframes: Vec<SavedKeyframe>,
    points: Vec<SavedPoint>,
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> PluginError {
    PluginError::input(format!("{}: {e}", path.display()))
}

/// Writes the map under `dir`, replacing what was there only once all of it is written.
/// Retired points are left out and the rest renumbered (a point's id is its index).
pub fn save(dir: &Path, camera: &Camera, map: &Map) -> Result<(), PluginError> {
    remar_core::formats::write_dir_atomically(
        dir,
        |staging| write_into(staging, camera, map),
        io_error,
    )
}

fn write_into(staging: &Path, camera: &Camera, map: &Map) -> Result<(), PluginError> {
    let mut renumbered = vec![None; map.points.len()];
    let mut points = Vec::new();
    for (index, point) in map.points.iter().enumerate() {
        if point.bad {
            continue;
        }
        renumbered[index] = Some(points.len());
        points.push(SavedPoint {
            position: point.position.into(),
            source: point.source,
            source_level: point.source_level,
            source_pixel: [point.source_pixel.x, point.source_pixel.y],
            colour: point.colour,
            inliers: point.inliers,
            outliers: point.outliers,
            created_at: point.created_at,
            revision: point.revision,
        });
    }
    let mut keyframes = Vec::with_capacity(map.keyframes.len());
    for keyframe in &map.keyframes {
        let image = format!("keyframe-{:06}.png", keyframe.id);
        keyframe
            .image
            .write_png(&staging.join(&image))
            .map_err(|e| PluginError::input(e.to_string()))?;
        keyframes.push(SavedKeyframe {
            id: keyframe.id,
            timestamp: keyframe.timestamp,
            camera_from_world: Se3::from_isometry(&keyframe.camera_from_world),
            image,
            measurements: keyframe
                .measurements
                .iter()
                .filter_map(|(&p, m)| Some((renumbered[p]?, m.pixel.x, m.pixel.y, m.level)))
                .collect(),
        });
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        camera: *camera,
        revision: map.revision,
        keyframes,
        points,
    };
    let text =
        serde_json::to_string(&manifest).map_err(|e| PluginError::internal(e.to_string()))?;
    let path = staging.join("manifest.json");
    std::fs::write(&path, text).map_err(|e| io_error(&path, e))
}

/// Reads a map written by [`save`]. `camera` is this session's, which must be the saved
/// one; the keyframes' pyramids are rebuilt with `fast_thresholds`.
pub fn load(dir: &Path, camera: &Camera, fast_thresholds: &[u8; 4]) -> Result<Map, PluginError> {
    let path = dir.join("manifest.json");
    let manifest: Manifest =
        remar_core::formats::read_manifest(&path, FORMAT).map_err(PluginError::input)?;
    remar_core::formats::check_saved_camera(&path, &manifest.camera, camera)
        .map_err(PluginError::input)?;
    if manifest.keyframes.is_empty() {
        return Err(io_error(&path, "the map has no keyframes"));
    }
    let keyframe_count = manifest.keyframes.len();
    let point_count = manifest.points.len();
    let level_ok = |level: usize| level < LEVELS;
    let inside = |x: f64, y: f64| {
        x.is_finite()
            && y.is_finite()
            && (0.0..f64::from(camera.width)).contains(&x)
            && (0.0..f64::from(camera.height)).contains(&y)
    };
    let mut points = Vec::with_capacity(point_count);
    for (index, saved) in manifest.points.iter().enumerate() {
        let what = || format!("{}: point {index}", path.display());
        let position = Vector3::from(saved.position);
        if !position.iter().all(|v| v.is_finite()) {
            return Err(PluginError::input(format!(
                "{}: position {:?} is not finite",
                what(),
                saved.position
            )));
        }
        if saved.source >= keyframe_count
            || !level_ok(saved.source_level)
            || !inside(saved.source_pixel[0], saved.source_pixel[1])
        {
            return Err(PluginError::input(format!(
                "{}: source keyframe {} of {keyframe_count}, level {} of {LEVELS}, pixel {:?} \
                 (expected a saved keyframe, a pyramid level and a pixel inside the {}×{} image)",
                what(),
                saved.source,
                saved.source_level,
                saved.source_pixel,
                camera.width,
                camera.height
            )));
        }
        points.push(PointData {
            // A point's id is its index in the map, as for points made in this session.
            id: index as u64,
            position,
            source: saved.source,
            source_level: saved.source_level,
            source_pixel: Point2::from(saved.source_pixel),
            colour: saved.colour,
            inliers: saved.inliers,
            outliers: saved.outliers,
            created_at: saved.created_at,
            revision: saved.revision,
            bad: false,
        });
    }
    let mut keyframes = Vec::with_capacity(keyframe_count);
    let mut previous_id = None;
    for saved in &manifest.keyframes {
        let what = format!("{}: keyframe {}", path.display(), saved.id);
        if previous_id.is_some_and(|p| p >= saved.id) {
            return Err(PluginError::input(format!(
                "{what}: keyframe ids must increase"
            )));
        }
        previous_id = Some(saved.id);
        if !saved.camera_from_world.is_valid() {
            return Err(PluginError::input(format!(
                "{what}: camera_from_world is not a finite rigid transform"
            )));
        }
        let mut measurements = BTreeMap::new();
        for &(point, x, y, level) in &saved.measurements {
            if point >= point_count || !level_ok(level) || !inside(x, y) {
                return Err(PluginError::input(format!(
                    "{what}: measurement [{point}, {x}, {y}, {level}]: expected one of the \
                     {point_count} points, a level below {LEVELS} and a pixel inside the image"
                )));
            }
            measurements.insert(
                point,
                Measurement {
                    pixel: Point2::new(x, y),
                    level,
                },
            );
        }
        let image = remar_core::formats::read_image_for(&dir.join(&saved.image), camera)
            .map_err(PluginError::input)?;
        keyframes.push(KeyframeData {
            id: saved.id,
            timestamp: saved.timestamp,
            camera_from_world: saved.camera_from_world.to_isometry(),
            frame: std::sync::Arc::new(TrackingFrame::new(&image, fast_thresholds)),
            image: RArc::new(image),
            revision: manifest.revision,
            measurements,
        });
    }
    Ok(Map {
        keyframes,
        points,
        revision: manifest.revision,
        removed: Vec::new(),
    })
}
