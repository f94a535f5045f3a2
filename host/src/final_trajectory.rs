//! The final trajectory: every tracked frame moved as the map's later adjustments moved the
//! keyframes around it, the per-frame output that ORB-SLAM and DSO give TUM's benchmark.
//!
//! A frame is tracked against the map as it stood then; bundle adjustment and pose-graph
//! optimisation move the keyframes afterwards. Each keyframe made during the run knows both
//! its pose as tracked and its pose as the map ends, so `world_from_world_then =
//! final · tracked⁻¹` is how far the map moved it. A frame takes that correction from the
//! keyframes made just before and just after it, interpolated in time (translation linearly,
//! rotation by slerp); frames before the first or after the last such keyframe take the
//! nearest one's. ORB-SLAM composes each frame with its one reference keyframe instead; the
//! interpolation keeps a frame between two keyframes from jumping to either's correction.
use remar_core::nalgebra::{Isometry3, Translation3};
use remar_core::{formats::tum::StampedPose, Keyframe};

/// Keyframes are frames: a keyframe and the frame it was made from share the timestamp.
const SAME_TIME_S: f64 = 1e-6;

/// `tracked` moved by its keyframes' corrections. `made_here` holds, for each frame at which
/// the SLAM added a keyframe, that frame's tracked pose; `keyframes` is the final map's.
/// `None` when no keyframe made here is in the final map (nothing says how the map moved).
pub fn refine(
    tracked: &[StampedPose],
    made_here: &[StampedPose],
    keyframes: &[Keyframe],
) -> Option<Vec<StampedPose>> {
    let mut corrections: Vec<(f64, Isometry3<f64>)> = made_here
        .iter()
        .filter_map(|then| {
            let now = keyframes
                .iter()
                .find(|k| (k.timestamp - then.timestamp).abs() <= SAME_TIME_S)?;
            let world_from_world_then =
                now.world_from_camera.to_isometry() * then.world_from_camera.inverse();
            Some((then.timestamp, world_from_world_then))
        })
        .collect();
    if corrections.is_empty() {
        return None;
    }
    corrections.sort_by(|a, b| a.0.total_cmp(&b.0));
    Some(
        tracked
            .iter()
            .map(|pose| StampedPose {
                timestamp: pose.timestamp,
                world_from_camera: correction_at(&corrections, pose.timestamp)
                    * pose.world_from_camera,
            })
            .collect(),
    )
}

/// The correction at `time` from time-sorted, non-empty `corrections`.
fn correction_at(corrections: &[(f64, Isometry3<f64>)], time: f64) -> Isometry3<f64> {
    let after = corrections.partition_point(|(t, _)| *t < time);
    let (Some(&(t0, before)), Some(&(t1, next))) = (
        corrections.get(after.wrapping_sub(1)),
        corrections.get(after),
    ) else {
        let nearest = corrections.get(after).or(corrections.last());
        return nearest.map_or_else(Isometry3::identity, |(_, c)| *c);
    };
    if t1 - t0 <= SAME_TIME_S {
        return next;
    }
    let share = (time - t0) / (t1 - t0);
    let translation = before
        .translation
        .vector
        .lerp(&next.translation.vector, share);
    let rotation = before
        .rotation
        .try_slerp(&next.rotation, share, 1e-12)
        .unwrap_or(if share < 0.5 {
            before.rotation
        } else {
            next.rotation
        });
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::nalgebra::{UnitQuaternion, Vector3};
    use remar_core::{Camera, Pinhole, RgbImage, Se3};

    fn keyframe(timestamp: f64, world_from_camera: Isometry3<f64>) -> Keyframe {
        Keyframe {
            id: (timestamp * 10.0) as u64,
            timestamp,
            world_from_camera: Se3::from_isometry(&world_from_camera),
            camera: Camera::pinhole(4, 4, Pinhole::ideal(4.0, 4.0, 1.5, 1.5)),
            image: abi_stable::std_types::RArc::new(RgbImage::filled(4, 4, [0, 0, 0])),
            revision: 0,
        }
    }

    fn stamped(timestamp: f64, world_from_camera: Isometry3<f64>) -> StampedPose {
        StampedPose {
            timestamp,
            world_from_camera,
        }
    }

    fn along(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.0)
    }

    #[test]
    fn frames_take_their_keyframes_corrections_interpolated_in_time() {
        // Tracked at x = t; the map later moved the keyframe at t = 1 by +0.2 in y and the
        // one at t = 3 by a quarter turn about z.
        let tracked: Vec<_> = (0..=8)
            .map(|i| stamped(i as f64 * 0.5, along(i as f64 * 0.5)))
            .collect();
        let made_here = vec![tracked[2], tracked[6]];
        let quarter =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let keyframes = vec![
            keyframe(1.0, Isometry3::translation(0.0, 0.2, 0.0) * along(1.0)),
            keyframe(
                3.0,
                Isometry3::from_parts(Translation3::identity(), quarter) * along(3.0),
            ),
        ];
        let refined = refine(&tracked, &made_here, &keyframes).unwrap();
        assert_eq!(refined.len(), tracked.len());
        // The keyframes land on their final poses.
        let at = |i: usize| refined[i].world_from_camera;
        assert!((at(2).translation.vector - Vector3::new(1.0, 0.2, 0.0)).norm() < 1e-12);
        assert!((at(6).translation.vector - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-12);
        // Before the first and after the last: the nearest correction, unchanged.
        assert!((at(0).translation.vector - Vector3::new(0.0, 0.2, 0.0)).norm() < 1e-12);
        assert!((at(8).translation.vector - Vector3::new(0.0, 4.0, 0.0)).norm() < 1e-12);
        // Half way (t = 2): half the shift and an eighth of a turn.
        let half = at(4);
        let eighth = std::f64::consts::FRAC_PI_4;
        assert!((half.rotation.angle() - eighth).abs() < 1e-12);
        let expected = Vector3::new(2.0 * eighth.cos(), 2.0 * eighth.sin() + 0.1, 0.0);
        assert!((half.translation.vector - expected).norm() < 1e-12);
    }

    #[test]
    fn keyframes_not_made_in_this_run_say_nothing() {
        let tracked = vec![stamped(0.0, along(0.0)), stamped(1.0, along(1.0))];
        // A loaded map's keyframe at another time, and none made here.
        let keyframes = vec![keyframe(5.0, along(2.0))];
        assert!(refine(&tracked, &[], &keyframes).is_none());
        assert!(refine(&tracked, &[tracked[1]], &keyframes).is_none());
        // A keyframe the map never moved leaves every frame where it was.
        let unmoved = vec![keyframe(1.0, along(1.0))];
        let refined = refine(&tracked, &[tracked[1]], &unmoved).unwrap();
        for (a, b) in refined.iter().zip(&tracked) {
            assert!(
                (a.world_from_camera.translation.vector - b.world_from_camera.translation.vector)
                    .norm()
                    < 1e-12
            );
        }
    }
}
