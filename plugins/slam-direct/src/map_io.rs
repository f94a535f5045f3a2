//! Saving and loading the map: a folder with a versioned manifest (`manifest.json`), each
//! keyframe's undistorted colour image (PNG) and its depth map (raw little-endian), and the
//! pose graph's constraints. A loaded map is tracked into by relocalisation.
use std::{
    io::{Read, Write},
    path::Path,
};

use remar_core::{
    lie::Sim3,
    nalgebra::{Isometry3, Quaternion, SMatrix, Translation3, UnitQuaternion, Vector3},
    Camera, PluginError, RgbImage,
};
use serde::{Deserialize, Serialize};

use crate::{
    depth::{DepthMap, DepthPixel},
    frame::DirectFrame,
    graph::Constraint,
    keyframe::{Keyframe, Observer},
};

pub const FORMAT: &str = "remar-direct-map/1";

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedSim3 {
    /// Quaternion `[x, y, z, w]`.
    rotation: [f64; 4],
    translation: [f64; 3],
    scale: f64,
}

impl From<&Sim3> for SavedSim3 {
    fn from(s: &Sim3) -> Self {
        let q = s.rotation.coords;
        SavedSim3 {
            rotation: [q.x, q.y, q.z, q.w],
            translation: [s.translation.x, s.translation.y, s.translation.z],
            scale: s.scale,
        }
    }
}

impl SavedSim3 {
    fn to_sim3(&self, what: &str) -> Result<Sim3, PluginError> {
        let [x, y, z, w] = self.rotation;
        let sim3 = Sim3 {
            rotation: UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            translation: Vector3::from(self.translation),
            scale: self.scale,
        };
        if !sim3.is_finite() {
            return Err(PluginError::input(format!(
                "{what}: the pose is not finite or its scale is not positive"
            )));
        }
        Ok(sim3)
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedObserver {
    id: u64,
    timestamp: f64,
    image: String,
    keyframe_from_frame: SavedSim3,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedKeyframe {
    id: u64,
    timestamp: f64,
    world_from_keyframe: SavedSim3,
    parent: Option<usize>,
    image: String,
    depth: String,
    observers: Vec<SavedObserver>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedConstraint {
    a: usize,
    b: usize,
    a_from_b: SavedSim3,
    /// Row-major 7×7.
    information: Vec<f64>,
    loop_closure: bool,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format: String,
    /// The ideal (undistorted) camera the images are in.
    camera: Camera,
    keyframes: Vec<SavedKeyframe>,
    constraints: Vec<SavedConstraint>,
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> PluginError {
    PluginError::input(format!("{}: {e}", path.display()))
}

const DEPTH_MAGIC: &[u8; 8] = b"RDDEPTH1";

fn write_depth(path: &Path, depth: &DepthMap) -> Result<(), PluginError> {
    let mut bytes = Vec::with_capacity(16 + depth.pixels.len() * 19);
    bytes.extend_from_slice(DEPTH_MAGIC);
    bytes.extend_from_slice(&(depth.width as u32).to_le_bytes());
    bytes.extend_from_slice(&(depth.height as u32).to_le_bytes());
    for p in &depth.pixels {
        for v in [p.idepth, p.var, p.smoothed, p.validity] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&p.observations.to_le_bytes());
        bytes.push(u8::from(p.valid));
    }
    let mut file = std::fs::File::create(path).map_err(|e| io_error(path, e))?;
    file.write_all(&bytes).map_err(|e| io_error(path, e))
}

fn read_depth(path: &Path, width: usize, height: usize) -> Result<DepthMap, PluginError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| io_error(path, e))?;
    let expected = 16 + width * height * 19;
    if bytes.len() != expected || &bytes[..8] != DEPTH_MAGIC {
        return Err(io_error(
            path,
            format!(
                "not a {width}×{height} depth map ({} bytes, {expected} expected)",
                bytes.len()
            ),
        ));
    }
    let u32_at =
        |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    if (u32_at(8) as usize, u32_at(12) as usize) != (width, height) {
        return Err(io_error(
            path,
            format!(
                "size {}×{}, the image is {width}×{height}",
                u32_at(8),
                u32_at(12)
            ),
        ));
    }
    let f32_at = |i: usize| f32::from_bits(u32_at(i));
    let mut depth = DepthMap::empty(width, height);
    for (k, p) in depth.pixels.iter_mut().enumerate() {
        let o = 16 + k * 19;
        *p = DepthPixel {
            idepth: f32_at(o),
            var: f32_at(o + 4),
            smoothed: f32_at(o + 8),
            validity: f32_at(o + 12),
            observations: u16::from_le_bytes([bytes[o + 16], bytes[o + 17]]),
            valid: bytes[o + 18] != 0,
        };
        if p.valid
            && !(p.idepth.is_finite() && p.var.is_finite() && p.var > 0.0 && p.smoothed.is_finite())
        {
            return Err(io_error(
                path,
                format!("pixel {k} holds a non-finite estimate"),
            ));
        }
    }
    Ok(depth)
}

/// Writes the map under `dir`: into a sibling temporary folder first, renamed when done,
/// so a failed save never leaves half a map over a good one.
pub fn save(
    dir: &Path,
    camera: &Camera,
    keyframes: &[Keyframe],
    constraints: &[Constraint],
    observers: usize,
) -> Result<(), PluginError> {
    remar_core::formats::write_dir_atomically(
        dir,
        |staging| write_into(staging, camera, keyframes, constraints, observers),
        io_error,
    )
}

fn write_into(
    staging: &Path,
    camera: &Camera,
    keyframes: &[Keyframe],
    constraints: &[Constraint],
    observers: usize,
) -> Result<(), PluginError> {
    let mut saved = Vec::with_capacity(keyframes.len());
    for keyframe in keyframes {
        let id = keyframe.id();
        let image = format!("keyframe-{id:06}.png");
        keyframe
            .frame
            .colour
            .write_png(&staging.join(&image))
            .map_err(|e| PluginError::input(e.to_string()))?;
        let depth = format!("keyframe-{id:06}.depth");
        write_depth(&staging.join(&depth), &keyframe.depth)?;
        let mut saved_observers = Vec::new();
        for observer in crate::snapshot::kept_observers(keyframe, observers) {
            let name = format!("frame-{:06}.png", observer.frame.index);
            observer
                .frame
                .colour
                .write_png(&staging.join(&name))
                .map_err(|e| PluginError::input(e.to_string()))?;
            saved_observers.push(SavedObserver {
                id: observer.frame.index,
                timestamp: observer.frame.timestamp,
                image: name,
                keyframe_from_frame: (&Sim3::from_isometry(&observer.keyframe_from_frame)).into(),
            });
        }
        saved.push(SavedKeyframe {
            id,
            timestamp: keyframe.frame.timestamp,
            world_from_keyframe: (&keyframe.world_from_keyframe).into(),
            parent: keyframe.parent,
            image,
            depth,
            observers: saved_observers,
        });
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        camera: *camera,
        keyframes: saved,
        constraints: constraints
            .iter()
            .map(|c| SavedConstraint {
                a: c.a,
                b: c.b,
                a_from_b: (&c.a_from_b).into(),
                information: c.information.transpose().iter().copied().collect(),
                loop_closure: c.loop_closure,
            })
            .collect(),
    };
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| PluginError::internal(e.to_string()))?;
    let path = staging.join("manifest.json");
    std::fs::write(&path, text).map_err(|e| io_error(&path, e))
}

/// Reads a map written by [`save`]; `camera` is the ideal camera of the current session,
/// which must match the saved one.
pub fn load(dir: &Path, camera: &Camera) -> Result<(Vec<Keyframe>, Vec<Constraint>), PluginError> {
    let path = dir.join("manifest.json");
    let manifest: Manifest =
        remar_core::formats::read_manifest(&path, FORMAT).map_err(PluginError::input)?;
    remar_core::formats::check_saved_camera(&path, &manifest.camera, camera)
        .map_err(PluginError::input)?;
    let read_image = |name: &str| -> Result<RgbImage, PluginError> {
        remar_core::formats::read_image_for(&dir.join(name), camera).map_err(PluginError::input)
    };
    let count = manifest.keyframes.len();
    let mut keyframes = Vec::with_capacity(count);
    for (i, saved) in manifest.keyframes.iter().enumerate() {
        let what = format!("{}: keyframe {}", path.display(), saved.id);
        if saved.parent.is_some_and(|p| p >= i) {
            return Err(PluginError::input(format!(
                "{what}: its parent must be an earlier keyframe"
            )));
        }
        let frame = DirectFrame::new(saved.id, saved.timestamp, read_image(&saved.image)?, camera);
        let depth = read_depth(
            &dir.join(&saved.depth),
            camera.width as usize,
            camera.height as usize,
        )?;
        let mut keyframe = Keyframe::new(
            frame,
            depth,
            saved.world_from_keyframe.to_sim3(&what)?,
            saved.parent,
            0,
        );
        for observer in &saved.observers {
            let pose = observer.keyframe_from_frame.to_sim3(&what)?;
            keyframe.observers.push(Observer {
                frame: DirectFrame {
                    index: observer.id,
                    timestamp: observer.timestamp,
                    colour: remar_core::abi_stable::std_types::RArc::new(read_image(
                        &observer.image,
                    )?),
                    levels: Vec::new(),
                },
                keyframe_from_frame: Isometry3::from_parts(
                    Translation3::from(pose.translation),
                    pose.rotation,
                ),
            });
        }
        keyframe.finished = true;
        keyframes.push(keyframe);
    }
    let mut constraints = Vec::with_capacity(manifest.constraints.len());
    for (i, c) in manifest.constraints.iter().enumerate() {
        let what = format!("{}: constraint {i}", path.display());
        if c.a >= count || c.b >= count || c.information.len() != 49 {
            return Err(PluginError::input(format!(
                "{what}: keyframes {} and {} of {count}, {} information entries (49 expected)",
                c.a,
                c.b,
                c.information.len()
            )));
        }
        constraints.push(Constraint {
            a: c.a,
            b: c.b,
            a_from_b: c.a_from_b.to_sim3(&what)?,
            information: SMatrix::<f64, 7, 7>::from_row_slice(&c.information),
            loop_closure: c.loop_closure,
        });
    }
    Ok((keyframes, constraints))
}
