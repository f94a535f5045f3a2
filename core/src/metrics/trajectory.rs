//! Trajectory accuracy: Umeyama alignment (Sim(3), or SE(3) where the scale is known), the
//! absolute trajectory error beside what a motionless estimate scores, the orientation
//! error after the best single world rotation, and the relative pose error per frame.
use nalgebra::{Isometry3, Matrix3, Rotation3, Similarity3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use super::MetricError;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    Sim3,
    Se3,
}

impl Alignment {
    pub fn parse(text: &str) -> Option<Alignment> {
        match text {
            "sim3" => Some(Alignment::Sim3),
            "se3" => Some(Alignment::Se3),
            _ => None,
        }
    }
}

/// The `trajectory` section of `report.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrajectoryErrors {
    pub alignment: Alignment,
    /// Scale applied to the estimate to match the ground truth (1 for SE(3)).
    pub scale: f64,
    pub ate_rmse_m: f64,
    /// The ATE an estimate that never moves would score on the same frames.
    pub ate_static_m: f64,
    pub rot_rmse_deg: f64,
    /// RMSE of the relative translation error between consecutive frames (metres).
    pub rpe_trans: f64,
    pub rpe_rot_deg: f64,
    pub evaluated_frames: usize,
}

/// `target ≈ s · R · source + t` in the least-squares sense (Umeyama 1991).
pub fn umeyama(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity3<f64>, MetricError> {
    if source.len() != target.len() {
        return Err(MetricError::SizeMismatch {
            what: "alignment",
            a: source.len().to_string(),
            b: target.len().to_string(),
        });
    }
    if source.len() < 3 {
        return Err(MetricError::TooFew {
            what: "trajectory alignment",
            needed: 3,
            got: source.len(),
        });
    }
    let n = source.len() as f64;
    let mean_s = source.iter().sum::<Vector3<f64>>() / n;
    let mean_t = target.iter().sum::<Vector3<f64>>() / n;
    let mut covariance = Matrix3::zeros();
    let mut variance_s = 0.0;
    for (s, t) in source.iter().zip(target) {
        covariance += (t - mean_t) * (s - mean_s).transpose();
        variance_s += (s - mean_s).norm_squared();
    }
    covariance /= n;
    variance_s /= n;
    let svd = covariance.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(MetricError::Degenerate(
            "alignment: the SVD did not converge".into(),
        ));
    };
    let singular = svd.singular_values;
    let spread_s: Vec<f64> = {
        let mut c = Matrix3::zeros();
        for s in source {
            c += (s - mean_s) * (s - mean_s).transpose();
        }
        let mut e: Vec<f64> = c.symmetric_eigenvalues().iter().copied().collect();
        e.sort_by(|a, b| b.total_cmp(a));
        e
    };
    if spread_s[0] <= 1e-18 {
        return Err(MetricError::Degenerate(
            "alignment: the estimated positions do not move (all equal)".into(),
        ));
    }
    if spread_s[1] <= 1e-12 * spread_s[0] {
        return Err(MetricError::Degenerate("alignment: the estimated positions are collinear; the rotation about their line is undetermined".into()));
    }
    let mut s = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale {
        (singular[0] * s[(0, 0)] + singular[1] * s[(1, 1)] + singular[2] * s[(2, 2)]) / variance_s
    } else {
        1.0
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(MetricError::Degenerate(format!(
            "alignment: scale {scale} is not positive"
        )));
    }
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    let translation = mean_t - scale * (rotation * mean_s);
    Ok(Similarity3::from_parts(
        Translation3::from(translation),
        rotation,
        scale,
    ))
}

/// The rotation `R` minimising Σ ‖R·Aᵢ − Bᵢ‖² (chordal mean of `Bᵢ·Aᵢᵀ`).
fn best_world_rotation(
    estimated: &[UnitQuaternion<f64>],
    truth: &[UnitQuaternion<f64>],
) -> UnitQuaternion<f64> {
    let mut sum = Matrix3::zeros();
    for (e, t) in estimated.iter().zip(truth) {
        sum += t.to_rotation_matrix().matrix() * e.to_rotation_matrix().matrix().transpose();
    }
    crate::geometry::nearest_rotation(&sum)
}

/// Errors of an estimated trajectory against ground truth, the pairs already associated
/// (same frames, in time order).
pub fn evaluate(
    estimated: &[Isometry3<f64>],
    truth: &[Isometry3<f64>],
    alignment: Alignment,
) -> Result<TrajectoryErrors, MetricError> {
    evaluate_per_frame(estimated, truth, alignment).map(|(errors, _)| errors)
}

/// [`evaluate`], with the position alignment `truth_from_estimate` and each frame's errors
/// it was computed from (see [`per_frame_errors`]).
pub fn evaluate_per_frame(
    estimated: &[Isometry3<f64>],
    truth: &[Isometry3<f64>],
    alignment: Alignment,
) -> Result<(TrajectoryErrors, PerFrame), MetricError> {
    if estimated.len() != truth.len() {
        return Err(MetricError::SizeMismatch {
            what: "trajectory",
            a: estimated.len().to_string(),
            b: truth.len().to_string(),
        });
    }
    let (truth_from_estimate, frames) = per_frame_errors(estimated, truth, alignment)?;
    let positions_t: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let n = estimated.len() as f64;
    let rms = |value: fn(&FrameErrors) -> f64| {
        (frames.iter().map(|f| value(f).powi(2)).sum::<f64>() / n).sqrt()
    };
    let ate = rms(|f| f.position_m);
    let mean_t = positions_t.iter().sum::<Vector3<f64>>() / n;
    let ate_static = (positions_t
        .iter()
        .map(|t| (t - mean_t).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();

    let rot = rms(|f| f.rotation_deg);
    let per_frame = (truth_from_estimate, frames);

    let scale = truth_from_estimate.scaling();
    let (mut rpe_t, mut rpe_r) = (0.0, 0.0);
    for i in 0..estimated.len() - 1 {
        let mut delta_e = estimated[i].inverse() * estimated[i + 1];
        delta_e.translation.vector *= scale;
        let delta_t = truth[i].inverse() * truth[i + 1];
        let error = delta_t.inverse() * delta_e;
        rpe_t += error.translation.vector.norm_squared();
        rpe_r += error.rotation.angle().powi(2);
    }
    let pairs = (estimated.len() - 1) as f64;
    let errors = TrajectoryErrors {
        alignment,
        scale,
        ate_rmse_m: ate,
        ate_static_m: ate_static,
        rot_rmse_deg: rot,
        rpe_trans: (rpe_t / pairs).sqrt(),
        rpe_rot_deg: (rpe_r / pairs).sqrt().to_degrees(),
        evaluated_frames: estimated.len(),
    };
    Ok((errors, per_frame))
}

/// One frame's errors, after the alignments [`evaluate`] makes: their root mean squares over
/// the frames are its `ate_rmse_m` and `rot_rmse_deg`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FrameErrors {
    /// Distance of the camera centre from the true one after `truth_from_estimate` (truth
    /// units).
    pub position_m: f64,
    /// Angle between the orientation and the true one after the best single world rotation
    /// (fitted to the orientations, so a trajectory that is nearly a line still fixes it).
    pub rotation_deg: f64,
}

/// The position alignment `truth_from_estimate` and each frame's errors after it.
pub type PerFrame = (Similarity3<f64>, Vec<FrameErrors>);

/// The position alignment `truth_from_estimate` and each frame's errors, the pairs already
/// associated: where along the sequence a trajectory goes wrong.
pub fn per_frame_errors(
    estimated: &[Isometry3<f64>],
    truth: &[Isometry3<f64>],
    alignment: Alignment,
) -> Result<PerFrame, MetricError> {
    let (truth_from_estimate, positions) = aligned_position_errors(estimated, truth, alignment)?;
    let rotations_e: Vec<UnitQuaternion<f64>> = estimated.iter().map(|p| p.rotation).collect();
    let rotations_t: Vec<UnitQuaternion<f64>> = truth.iter().map(|p| p.rotation).collect();
    let world = best_world_rotation(&rotations_e, &rotations_t);
    let frames = positions
        .into_iter()
        .zip(rotations_e.iter().zip(&rotations_t))
        .map(|(position_m, (e, t))| FrameErrors {
            position_m,
            rotation_deg: (world * e).angle_to(t).to_degrees(),
        })
        .collect();
    Ok((truth_from_estimate, frames))
}

/// The alignment `truth_from_estimate` and each frame's position error after it (for plots).
pub fn aligned_position_errors(
    estimated: &[Isometry3<f64>],
    truth: &[Isometry3<f64>],
    alignment: Alignment,
) -> Result<(Similarity3<f64>, Vec<f64>), MetricError> {
    let positions_e: Vec<Vector3<f64>> = estimated.iter().map(|p| p.translation.vector).collect();
    let positions_t: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let truth_from_estimate = umeyama(&positions_e, &positions_t, alignment == Alignment::Sim3)?;
    let errors = positions_e
        .iter()
        .zip(&positions_t)
        .map(|(e, t)| {
            (truth_from_estimate * nalgebra::Point3::from(*e) - nalgebra::Point3::from(*t)).norm()
        })
        .collect();
    Ok((truth_from_estimate, errors))
}

/// `truth_from_estimate` fitted to where the cameras are *and* where they look: Umeyama on
/// each camera centre and the point `depth_m` (truth units) along its optical axis. A
/// trajectory that is nearly a line leaves the rotation of the position-only fit about that
/// line free; content at scene depth (an overlay's anchors) sees every degree of it.
pub fn align_poses(
    estimated: &[Isometry3<f64>],
    truth: &[Isometry3<f64>],
    depth_m: f64,
) -> Result<Similarity3<f64>, MetricError> {
    let positions_e: Vec<Vector3<f64>> = estimated.iter().map(|p| p.translation.vector).collect();
    let positions_t: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let first = umeyama(&positions_e, &positions_t, true)?;
    let depth_e = depth_m / first.scaling();
    let ahead = |poses: &[Isometry3<f64>], depth: f64| -> Vec<Vector3<f64>> {
        poses
            .iter()
            .map(|p| p.translation.vector + p.rotation * Vector3::z() * depth)
            .collect()
    };
    let mut from = positions_e.clone();
    from.extend(ahead(estimated, depth_e));
    let mut to = positions_t.clone();
    to.extend(ahead(truth, depth_m));
    umeyama(&from, &to, true)
}

/// Applies a similarity to every pose (the world moves; cameras keep their own units).
pub fn transform_trajectory(
    target_from_world: &Similarity3<f64>,
    poses: &[Isometry3<f64>],
) -> Vec<Isometry3<f64>> {
    poses
        .iter()
        .map(|p| crate::geometry::transform_pose(target_from_world, p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    fn circle(n: usize) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|i| {
                let a = i as f64 * 0.1;
                Isometry3::new(
                    Vector3::new(a.cos(), a.sin(), 0.1 * a),
                    Vector3::new(0.1 * a, -0.05 * a, 0.02 * a),
                )
            })
            .collect()
    }

    #[test]
    fn pose_alignment_fixes_the_rotation_a_straight_path_leaves_free() {
        // A camera sliding along x, looking along +y at a wall 1 m away.
        let look = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let truth: Vec<Isometry3<f64>> = (0..60)
            .map(|i| {
                let x = i as f64 * 0.01;
                Isometry3::from_parts(Vector3::new(x, 0.0, 0.0).into(), look)
            })
            .collect();
        let truth_from_estimate = similarity();
        let estimate_from_truth = truth_from_estimate.inverse();
        let mut rng = Pcg32::new(5, 1);
        // Positions with 1 mm of noise (in truth units), orientations exact.
        let estimated: Vec<Isometry3<f64>> = truth
            .iter()
            .map(|p| {
                let mut e = crate::geometry::transform_pose(&estimate_from_truth, p);
                let noise = Vector3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                e.translation.vector += noise * 0.001 / truth_from_estimate.scaling();
                e
            })
            .collect();
        let positions_e: Vec<Vector3<f64>> =
            estimated.iter().map(|p| p.translation.vector).collect();
        let positions_t: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
        let by_positions = umeyama(&positions_e, &positions_t, true).unwrap();
        let by_poses = align_poses(&estimated, &truth, 1.0).unwrap();
        let error = |s: &Similarity3<f64>| {
            s.isometry
                .rotation
                .angle_to(&truth_from_estimate.isometry.rotation)
                .to_degrees()
        };
        assert!(error(&by_poses) < 0.1, "{}°", error(&by_poses));
        assert!(
            error(&by_positions) > 1.0,
            "the straight path should leave it free: {}°",
            error(&by_positions)
        );
    }

    fn similarity() -> Similarity3<f64> {
        Similarity3::new(
            Vector3::new(0.3, -1.2, 2.0),
            Vector3::new(0.4, -0.2, 1.1),
            0.37,
        )
    }

    #[test]
    fn a_frame_turned_on_its_own_shows_in_its_own_errors() {
        let truth = circle(40);
        let mut estimate = transform_trajectory(&similarity(), &truth);
        // Frame 17 looks 3° away; its centre stays where it was.
        let turn = UnitQuaternion::from_euler_angles(0.0, 3f64.to_radians(), 0.0);
        estimate[17].rotation *= turn;
        let (truth_from_estimate, frames) =
            per_frame_errors(&estimate, &truth, Alignment::Sim3).unwrap();
        assert!((truth_from_estimate.scaling() - 1.0 / 0.37).abs() < 1e-9);
        assert_eq!(frames.len(), 40);
        assert!(frames.iter().all(|f| f.position_m < 1e-9));
        // The world rotation is fitted to all 40 orientations, so it leans a fortieth of
        // the way towards the turned frame.
        for (k, f) in frames.iter().enumerate() {
            if k == 17 {
                assert!((2.8..=3.0).contains(&f.rotation_deg), "{}", f.rotation_deg);
            } else {
                assert!(f.rotation_deg < 0.1, "frame {k}: {}", f.rotation_deg);
            }
        }
        let errors = evaluate(&estimate, &truth, Alignment::Sim3).unwrap();
        let rms = (frames.iter().map(|f| f.rotation_deg.powi(2)).sum::<f64>() / 40.0).sqrt();
        assert!((errors.rot_rmse_deg - rms).abs() < 1e-12);
        assert!(errors.rot_rmse_deg > 0.4, "{}", errors.rot_rmse_deg);
    }

    #[test]
    fn recovers_a_known_similarity_exactly() {
        let truth = circle(50);
        let estimate = transform_trajectory(&similarity(), &truth);
        let errors = evaluate(&estimate, &truth, Alignment::Sim3).unwrap();
        assert!(errors.ate_rmse_m < 1e-9, "{}", errors.ate_rmse_m);
        assert!((errors.scale - 1.0 / 0.37).abs() < 1e-9);
        assert!(errors.rot_rmse_deg < 1e-6 && errors.rpe_trans < 1e-9 && errors.rpe_rot_deg < 1e-6);
    }

    #[test]
    fn noise_of_one_centimetre_per_axis_gives_an_ate_of_1_73_cm() {
        let truth = circle(2000);
        let mut rng = Pcg32::new(5, 0);
        let noisy: Vec<Isometry3<f64>> = truth
            .iter()
            .map(|p| {
                let mut q = *p;
                q.translation.vector +=
                    Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.01;
                q
            })
            .collect();
        let estimate = transform_trajectory(&similarity(), &noisy);
        let errors = evaluate(&estimate, &truth, Alignment::Sim3).unwrap();
        assert!(
            (errors.ate_rmse_m - 0.0173).abs() < 0.0173 * 0.1,
            "{}",
            errors.ate_rmse_m
        );
        assert!(
            errors.rot_rmse_deg < 1e-6,
            "noise in positions only: {}",
            errors.rot_rmse_deg
        );
    }

    #[test]
    fn se3_alignment_keeps_the_scale() {
        let truth = circle(30);
        let estimate = transform_trajectory(&similarity(), &truth);
        let errors = evaluate(&estimate, &truth, Alignment::Se3).unwrap();
        assert_eq!(errors.scale, 1.0);
        assert!(errors.ate_rmse_m > 0.1);
    }

    #[test]
    fn static_ate_is_the_spread_of_the_truth() {
        // Positions ±1 on x: a motionless estimate sits at their mean, 1 from each.
        let truth: Vec<Isometry3<f64>> = [
            [-1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [1.0, 1e-3, 1e-3],
        ]
        .iter()
        .map(|p| Isometry3::translation(p[0], p[1], p[2]))
        .collect();
        let errors = evaluate(&truth, &truth, Alignment::Sim3).unwrap();
        assert!((errors.ate_static_m - 1.0).abs() < 1e-3);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let two = circle(2);
        assert!(matches!(
            evaluate(&two, &two, Alignment::Sim3),
            Err(MetricError::TooFew { .. })
        ));
        let line: Vec<Isometry3<f64>> = (0..5)
            .map(|i| Isometry3::translation(f64::from(i), 0.0, 0.0))
            .collect();
        assert!(matches!(
            evaluate(&line, &line, Alignment::Sim3),
            Err(MetricError::Degenerate(_))
        ));
        let still = vec![Isometry3::identity(); 5];
        let error = evaluate(&still, &circle(5), Alignment::Sim3)
            .unwrap_err()
            .to_string();
        assert!(error.contains("do not move"), "{error}");
    }
}
