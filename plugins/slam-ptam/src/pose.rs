//! Camera pose from 2D–3D matches: iteratively re-weighted Gauss–Newton on SE(3) with
//! Tukey's biweight, its scale from the median absolute residual (PTAM's tracker).
use remar_core::{
    nalgebra::{Isometry3, Matrix6, Point2, Vector3, Vector6},
    Camera,
};

use crate::lie;

#[derive(Clone, Copy, Debug)]
pub struct Match {
    pub point: Vector3<f64>,
    /// Level-0 pixel where it was found.
    pub pixel: Point2<f64>,
    /// Measurement standard deviation in pixels (2^level).
    pub sigma: f64,
}

/// A Gaussian prior on the pose: where the motion model expects the camera, and how far it
/// may be from there, per axis of the twist (translation m, rotation rad; 0: unconstrained).
#[derive(Clone, Copy, Debug)]
pub struct Prior {
    pub camera_from_world: Isometry3<f64>,
    pub sigmas: Vector6<f64>,
}

impl Prior {
    /// The information (inverse variance) per axis; 0 where the axis has no prior.
    fn information(&self) -> Vector6<f64> {
        self.sigmas
            .map(|s| if s > 0.0 { 1.0 / (s * s) } else { 0.0 })
    }
}

/// Tukey's constant for 95 % efficiency under Gaussian noise.
const TUKEY: f64 = 4.6851;
/// PTAM's floor on the robust scale, in pixels.
const MIN_SIGMA: f64 = 0.4;

fn tukey_weight(error: f64, c: f64) -> f64 {
    if error >= c {
        0.0
    } else {
        let r = 1.0 - (error / c).powi(2);
        r * r
    }
}

/// Refines `camera_from_world`; returns the pose and which matches ended as inliers.
/// With a prior, the pose also pays its squared distance from it (measurements in pixels
/// of unit noise at their level), which holds the directions the matches hardly see.
pub fn refine(
    camera: &Camera,
    camera_from_world: Isometry3<f64>,
    matches: &[Match],
    iterations: usize,
    prior: Option<&Prior>,
) -> (Isometry3<f64>, Vec<bool>) {
    let mut pose = camera_from_world;
    let mut c = f64::INFINITY;
    let prior = prior.map(|p| {
        (
            p.camera_from_world.inverse(),
            Matrix6::from_diagonal(&p.information()),
        )
    });
    for _ in 0..iterations {
        let projections: Vec<_> = matches
            .iter()
            .map(|m| lie::project(camera, &pose, &m.point))
            .collect();
        let mut errors: Vec<f64> = matches
            .iter()
            .zip(&projections)
            .filter_map(|(m, p)| p.as_ref().map(|p| (m.pixel - p.pixel).norm() / m.sigma))
            .collect();
        if errors.len() < 6 {
            break;
        }
        errors.sort_by(f64::total_cmp);
        let sigma = (1.4826 * errors[errors.len() / 2]).max(MIN_SIGMA);
        c = TUKEY * sigma;
        let mut h = Matrix6::<f64>::zeros();
        let mut b = Vector6::<f64>::zeros();
        for (m, p) in matches.iter().zip(&projections) {
            let Some(p) = p else { continue };
            let residual = (m.pixel - p.pixel) / m.sigma;
            let w = tukey_weight(residual.norm(), c);
            if w == 0.0 {
                continue;
            }
            let j = p.d_pixel_d_pose / m.sigma;
            h += j.transpose() * j * w;
            b += j.transpose() * residual * w;
        }
        if let Some((world_from_prior, information)) = &prior {
            // exp(step)·pose lies `step + log(pose · prior⁻¹)` from the prior, to first order.
            let offset = remar_core::lie::log(&(pose * world_from_prior));
            h += information;
            b -= information * offset;
        }
        let Some(step) = h.cholesky().map(|ch| ch.solve(&b)) else {
            break;
        };
        pose = lie::exp(&step) * pose;
        if step.norm() < 1e-7 {
            break;
        }
    }
    let inliers = matches
        .iter()
        .map(|m| {
            lie::project(camera, &pose, &m.point)
                .is_some_and(|p| (m.pixel - p.pixel).norm() / m.sigma < c.max(TUKEY * MIN_SIGMA))
        })
        .collect();
    (pose, inliers)
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::{camera::Pinhole, rng::Pcg32};

    #[test]
    fn recovers_the_pose_despite_a_fifth_of_outliers() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 319.5, 239.5));
        let truth = Isometry3::new(
            Vector3::new(0.05, -0.02, 0.1),
            Vector3::new(0.02, -0.03, 0.01),
        );
        let mut rng = Pcg32::new(11, 0);
        let matches: Vec<Match> = (0..200)
            .map(|k| {
                let point = Vector3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-0.7, 0.7),
                    rng.range(2.0, 4.0),
                );
                let mut pixel = camera
                    .project(&(truth * remar_core::nalgebra::Point3::from(point)).coords)
                    .unwrap();
                pixel.x += 0.3 * rng.gaussian();
                pixel.y += 0.3 * rng.gaussian();
                if k % 5 == 0 {
                    pixel.x += rng.range(15.0, 40.0);
                }
                Match {
                    point,
                    pixel,
                    sigma: 1.0,
                }
            })
            .collect();
        let (pose, inliers) = refine(&camera, Isometry3::identity(), &matches, 20, None);
        assert!((pose.translation.vector - truth.translation.vector).norm() < 2e-3);
        assert!(pose.rotation.angle_to(&truth.rotation) < 1e-3);
        assert!(inliers
            .iter()
            .enumerate()
            .all(|(k, &inlier)| inlier == (k % 5 != 0)));
    }

    /// A narrow view of a shallow scene: a turn and a sideways move look alike to the
    /// matches, so pixel noise moves the pose along that valley. A prior on translation
    /// alone, at the truth, holds the pose there, and the rotation coupled to it with it.
    #[test]
    fn a_motion_prior_holds_the_direction_a_narrow_view_hardly_sees() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 319.5, 239.5));
        let truth = Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::new(0.0, 0.01, 0.0));
        let mut rng = Pcg32::new(5, 2);
        let matches: Vec<Match> = (0..150)
            .map(|_| {
                let point = Vector3::new(
                    rng.range(-0.15, 0.15),
                    rng.range(-0.1, 0.1),
                    rng.range(1.9, 2.1),
                );
                let mut pixel = camera
                    .project(&(truth * remar_core::nalgebra::Point3::from(point)).coords)
                    .unwrap();
                pixel.x += rng.gaussian();
                pixel.y += rng.gaussian();
                Match {
                    point,
                    pixel,
                    sigma: 1.0,
                }
            })
            .collect();
        let error = |pose: &Isometry3<f64>| {
            let offset = remar_core::lie::log(&(pose * truth.inverse()));
            (
                offset.fixed_rows::<3>(0).norm(),
                offset.fixed_rows::<3>(3).norm(),
            )
        };
        let (free, _) = refine(&camera, Isometry3::identity(), &matches, 20, None);
        let prior = Prior {
            camera_from_world: truth,
            sigmas: Vector6::new(1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0),
        };
        let (held, _) = refine(&camera, Isometry3::identity(), &matches, 20, Some(&prior));
        let ((free_t, free_r), (held_t, held_r)) = (error(&free), error(&held));
        assert!(
            free_t > 3e-3,
            "without the prior {free_t} m off: no valley to hold"
        );
        assert!(
            held_t < free_t / 3.0,
            "{held_t} m off with the prior, {free_t} m without"
        );
        assert!(
            held_r < free_r,
            "{held_r} rad off with the prior, {free_r} rad without"
        );
    }
}
