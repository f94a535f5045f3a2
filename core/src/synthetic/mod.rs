//! The synthetic sequence with ground truth: the control-panel scene rendered along a
//! hand-held path, with depth, the scene mesh and reference control elements. It is the
//! built-in default of `remar run`.
pub mod raster;
pub mod scene;
pub mod texture;
pub mod trajectory;

use abi_stable::std_types::{RArc, ROption};
use nalgebra::{Isometry3, Point3, Similarity3};
use serde::{Deserialize, Serialize};

pub use trajectory::TrajectoryOptions;

use crate::{
    camera::{Camera, Pinhole},
    geometry::Se3,
    image::RgbImage,
    map::{Frame, Keyframe, MapPoint},
    rng::Pcg32,
};

/// The `[dataset.synthetic]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyntheticOptions {
    /// Seed of the textures, the path's shake and the sensor noise.
    pub seed: u64,
    pub frames: usize,
    /// Pixels.
    pub width: u32,
    pub height: u32,
    /// Frames per second.
    pub fps: f64,
    /// Focal length in pixels at 640 pixels of width (scaled with the width).
    pub focal_px: f64,
    /// Standard deviation of the Gaussian sensor noise, in grey levels (0 for none).
    pub noise_sigma: f64,
    pub trajectory: TrajectoryOptions,
}

impl Default for SyntheticOptions {
    fn default() -> Self {
        SyntheticOptions {
            seed: 1,
            frames: 300,
            width: 640,
            height: 480,
            fps: 30.0,
            focal_px: 525.0,
            noise_sigma: 2.0,
            trajectory: TrajectoryOptions::default(),
        }
    }
}

/// A rendered sequence: the scene, the camera, the poses; frames render on demand.
pub struct SyntheticSequence {
    pub options: SyntheticOptions,
    pub scene: scene::Scene,
    pub camera: Camera,
    pub world_from_camera: Vec<Isometry3<f64>>,
}

impl SyntheticSequence {
    pub fn new(options: SyntheticOptions) -> Result<Self, String> {
        if options.width < 16 || options.height < 16 {
            return Err(format!(
                "synthetic image size {}×{} must be at least 16×16",
                options.width, options.height
            ));
        }
        if options.frames == 0 {
            return Err("synthetic.frames must be at least 1".into());
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(options.fps) && positive(options.focal_px)) {
            return Err(format!(
                "synthetic.fps = {} and synthetic.focal_px = {} must be positive",
                options.fps, options.focal_px
            ));
        }
        if !(options.noise_sigma.is_finite() && options.noise_sigma >= 0.0) {
            return Err(format!(
                "synthetic.noise_sigma = {} must be zero or more",
                options.noise_sigma
            ));
        }
        let focal = options.focal_px * f64::from(options.width) / 640.0;
        let camera = Camera::pinhole(
            options.width,
            options.height,
            Pinhole::ideal(
                focal,
                focal,
                (f64::from(options.width) - 1.0) / 2.0,
                (f64::from(options.height) - 1.0) / 2.0,
            ),
        );
        let scene = scene::control_panel(options.seed);
        let world_from_camera = trajectory::hand_held(
            options.frames,
            options.fps,
            scene::PANEL_CENTRE,
            &options.trajectory,
        );
        Ok(SyntheticSequence {
            options,
            scene,
            camera,
            world_from_camera,
        })
    }

    pub fn timestamp(&self, index: usize) -> f64 {
        index as f64 / self.options.fps
    }

    /// Renders frame `index` with its depth and sensor noise.
    pub fn render(&self, index: usize) -> Frame {
        let pinhole = raster::Pinhole::of(&self.camera);
        let camera_from_world = self.world_from_camera[index].inverse();
        let (mut image, depth) = raster::render(
            &self.scene.geometry,
            &pinhole,
            &camera_from_world,
            [30, 30, 30],
        );
        if self.options.noise_sigma > 0.0 {
            add_noise(
                &mut image,
                self.options.noise_sigma,
                Pcg32::new(self.options.seed, 1000 + index as u64),
            );
        }
        let ground_truth = ROption::RSome(Se3::from_isometry(&self.world_from_camera[index]));
        Frame {
            index: index as u64,
            timestamp: self.timestamp(index),
            image,
            depth: ROption::RSome(depth),
            ground_truth,
        }
    }

    /// Frame `index` rendered as a keyframe at its true pose (its id the frame's index), as
    /// the views of a scene whose poses are known.
    pub fn keyframe(&self, index: usize) -> Keyframe {
        let frame = self.render(index);
        Keyframe {
            id: frame.index,
            timestamp: frame.timestamp,
            world_from_camera: Se3::from_isometry(&self.world_from_camera[index]),
            camera: self.camera,
            image: RArc::new(frame.image),
            revision: 0,
        }
    }

    /// The signed relative depth error (positive: too far) of every `every`-th point of a
    /// map made from this sequence: carried into the true world by `truth_from_estimate`,
    /// its depth along its first camera's ray against the true depth at the pixel it lands
    /// on. Points whose first camera is no frame of the sequence, or that land off the
    /// scene, are skipped.
    pub fn point_depth_errors(
        &self,
        points: &[MapPoint],
        truth_from_estimate: &Similarity3<f64>,
        every: usize,
    ) -> Vec<f64> {
        let mut depths = std::collections::BTreeMap::new();
        let mut errors = Vec::new();
        for point in points.iter().step_by(every.max(1)) {
            let Some(first) = point.observations.first() else {
                continue;
            };
            let index = first.keyframe_id as usize;
            let Some(world_from_camera) = self.world_from_camera.get(index) else {
                continue;
            };
            let in_camera =
                world_from_camera.inverse() * (truth_from_estimate * Point3::from(point.position));
            let Some(pixel) = self.camera.project(&in_camera.coords) else {
                continue;
            };
            let depth = depths
                .entry(index)
                .or_insert_with(|| self.render(index).depth.into_option());
            let true_depth = depth
                .as_ref()
                .and_then(|d| d.get(pixel.x.round() as u32, pixel.y.round() as u32))
                .copied()
                .filter(|&z| z > 0.0);
            if let Some(z) = true_depth {
                errors.push(in_camera.z / f64::from(z) - 1.0);
            }
        }
        errors
    }
}

fn add_noise(image: &mut RgbImage, sigma: f64, mut rng: Pcg32) {
    for pixel in image.data_mut() {
        for c in pixel.iter_mut() {
            *c = (f64::from(*c) + sigma * rng.gaussian())
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn small() -> SyntheticSequence {
        SyntheticSequence::new(SyntheticOptions {
            frames: 10,
            width: 160,
            height: 120,
            noise_sigma: 0.0,
            ..Default::default()
        })
        .unwrap()
    }

    #[test]
    fn a_keyframe_is_its_frame_at_the_true_pose() {
        let sequence = small();
        let frame = sequence.render(7);
        let keyframe = sequence.keyframe(7);
        assert_eq!(keyframe.id, 7);
        assert_eq!(keyframe.timestamp, frame.timestamp);
        assert_eq!(
            ROption::RSome(keyframe.world_from_camera),
            frame.ground_truth
        );
        assert_eq!(*keyframe.image, frame.image);
        assert_eq!(keyframe.camera, sequence.camera);
    }

    #[test]
    fn depth_agrees_with_the_pose() {
        let sequence = small();
        let frame = sequence.render(3);
        let depth = frame.depth.into_option().unwrap();
        // Back-project a pixel with its depth; it must land on the scene's surface, which
        // seen from another frame is at the depth rendered there.
        let (x, y) = (80u32, 60u32);
        let z = f64::from(*depth.get(x, y).unwrap());
        assert!(z > 0.3 && z < 2.0, "{z}");
        let ray = sequence
            .camera
            .unproject(&nalgebra::Point2::new(f64::from(x), f64::from(y)))
            .unwrap();
        let world = sequence.world_from_camera[3] * Point3::from(ray * z);
        let other = sequence.render(8);
        let in_other = sequence.world_from_camera[8].inverse() * world;
        let pixel = sequence.camera.project(&in_other.coords).unwrap();
        let seen = other.depth.into_option().unwrap();
        let z_other = f64::from(
            *seen
                .get(pixel.x.round() as u32, pixel.y.round() as u32)
                .unwrap(),
        );
        assert!(
            (z_other - in_other.z).abs() < 0.01,
            "{z_other} vs {}",
            in_other.z
        );
    }

    #[test]
    fn frames_are_deterministic_and_noise_is_seeded() {
        let options = SyntheticOptions {
            frames: 3,
            width: 64,
            height: 48,
            ..Default::default()
        };
        let a = SyntheticSequence::new(options.clone()).unwrap().render(2);
        let b = SyntheticSequence::new(options).unwrap().render(2);
        assert_eq!(a.image, b.image);
    }

    #[test]
    fn the_panel_fills_the_middle_of_the_view() {
        let sequence = small();
        let frame = sequence.render(0);
        let depth = frame.depth.into_option().unwrap();
        let covered = depth.data().iter().filter(|d| **d > 0.0).count();
        assert_eq!(
            covered,
            depth.data().len(),
            "the room must enclose the camera"
        );
        assert!(f64::from(*depth.get(80, 60).unwrap()) < 1.0);
    }

    #[test]
    fn bad_options_are_refused() {
        let error = SyntheticSequence::new(SyntheticOptions {
            frames: 0,
            ..Default::default()
        })
        .err()
        .unwrap();
        assert!(error.contains("frames"));
    }
}
