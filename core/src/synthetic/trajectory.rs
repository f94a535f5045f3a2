//! A hand-held camera path around the panel: a smooth sideways arc with changes of distance
//! and height (parallax from the first frames on), the gaze wandering over the panel, and
//! seeded hand shake.
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::Pcg32;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrajectoryOptions {
    /// Seed of the shake and the gaze's wandering.
    pub seed: u64,
    /// Scales the sideways sweep: 1.0 sweeps about 60° around the panel over the sequence.
    pub speed: f64,
    /// Scales the hand shake: 1.0 is about 2 mm and 0.3° of tremor.
    pub shake: f64,
}

impl Default for TrajectoryOptions {
    fn default() -> Self {
        TrajectoryOptions {
            seed: 1,
            speed: 1.0,
            shake: 1.0,
        }
    }
}

/// Smooth random motion: a sum of sines of random phase at hand-tremor frequencies.
struct Tremor {
    terms: Vec<(f64, f64, f64)>,
}

impl Tremor {
    fn new(rng: &mut Pcg32) -> Self {
        Tremor {
            terms: (0..4)
                .map(|_| {
                    (
                        rng.range(1.5, 5.0),
                        rng.range(0.0, std::f64::consts::TAU),
                        rng.range(0.5, 1.0),
                    )
                })
                .collect(),
        }
    }
    fn at(&self, t: f64) -> f64 {
        let norm: f64 = self.terms.iter().map(|(_, _, a)| a).sum();
        self.terms
            .iter()
            .map(|(f, p, a)| a * (std::f64::consts::TAU * f * t + p).sin())
            .sum::<f64>()
            / norm
    }
}

/// The camera looking from `eye` at `target`, world up +z, with `roll` radians about the
/// optical axis. Camera frame: x right, y down, z forward.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, roll: f64) -> Isometry3<f64> {
    let forward = (target - eye).normalize();
    let right = forward.cross(&Vector3::z()).normalize();
    let down = forward.cross(&right);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
    let rolled = rotation * Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rolled),
    )
}

/// world_from_camera for each of `frames` frames at `fps`.
pub fn hand_held(
    frames: usize,
    fps: f64,
    centre: [f64; 3],
    options: &TrajectoryOptions,
) -> Vec<Isometry3<f64>> {
    let mut rng = Pcg32::new(options.seed, 0x7a11);
    let shake: Vec<Tremor> = (0..6).map(|_| Tremor::new(&mut rng)).collect();
    let centre = Point3::from(centre);
    let duration = frames.max(2) as f64 / fps;
    (0..frames)
        .map(|i| {
            let t = i as f64 / fps;
            let s = t / duration;
            let tau = std::f64::consts::TAU;
            let azimuth = options.speed * (-0.5 + 1.0 * s + 0.08 * (tau * 1.3 * s).sin());
            let elevation = 0.55 + 0.12 * (tau * 1.1 * s + 0.8).sin();
            let distance = 0.72 + 0.08 * (tau * 0.9 * s + 0.3).sin();
            let direction = Vector3::new(
                azimuth.sin() * elevation.cos(),
                -azimuth.cos() * elevation.cos(),
                elevation.sin(),
            );
            let tremor = |k: usize| shake[k].at(t) * options.shake;
            let eye = centre
                + direction * distance
                + Vector3::new(tremor(0), tremor(1), tremor(2)) * 0.002;
            let gaze = Vector3::new(
                0.06 * (tau * 0.7 * s).sin(),
                0.0,
                0.03 * (tau * 1.7 * s + 1.0).sin(),
            );
            let target = centre + gaze + Vector3::new(tremor(3), 0.0, tremor(4)) * 0.004;
            let roll = 0.03 * (tau * 0.6 * s).sin() + tremor(5) * 0.005;
            look_at(eye, target, roll)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_looks_at_its_target() {
        let pose = look_at(Point3::new(0.0, -1.0, 0.0), Point3::origin(), 0.0);
        let target_in_camera = pose.inverse() * Point3::origin();
        assert!((target_in_camera.coords - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
        // World up is image up: camera y (down) points to world −z.
        assert!((pose.rotation * Vector3::y() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn path_is_smooth_deterministic_and_moves_from_the_start() {
        let options = TrajectoryOptions::default();
        let a = hand_held(300, 30.0, [0.0, 0.05, 0.15], &options);
        assert_eq!(a, hand_held(300, 30.0, [0.0, 0.05, 0.15], &options));
        let step = |i: usize| (a[i + 1].translation.vector - a[i].translation.vector).norm();
        assert!(
            (0..299).all(|i| step(i) < 0.01),
            "jumps of a centimetre per frame"
        );
        // Enough baseline in the first 20 frames to initialise a monocular map.
        assert!((a[20].translation.vector - a[0].translation.vector).norm() > 0.03);
    }
}
