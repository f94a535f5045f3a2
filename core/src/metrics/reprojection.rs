//! How well a map's points reproject into the keyframes that observe them, and how far 3D
//! anchors drawn with one pose land from where another pose puts them.
use nalgebra::{Isometry3, Point2, Point3};

use super::{MetricError, Summary};
use crate::{camera::Camera, map::SceneMap};

/// Reprojection error in pixels of every observation of every point.
pub fn map_reprojection(map: &SceneMap) -> Result<Summary, MetricError> {
    let mut errors = Vec::new();
    for point in map.points.iter() {
        for observation in point.observations.iter() {
            let Some(keyframe) = map.keyframe(observation.keyframe_id) else {
                continue;
            };
            let in_camera =
                keyframe.world_from_camera.to_isometry().inverse() * Point3::from(point.position);
            if let Some(pixel) = keyframe.camera.project(&in_camera.coords) {
                errors.push((pixel - Point2::from(observation.pixel)).norm());
            }
        }
    }
    Summary::of(&errors).ok_or(MetricError::TooFew {
        what: "map reprojection",
        needed: 1,
        got: 0,
    })
}

/// Pixel distance between each anchor drawn with `world_from_camera` and with `reference`.
/// Anchors behind either camera are skipped.
pub fn anchor_reprojection(
    camera: &Camera,
    anchors_in_world: &[[f64; 3]],
    world_from_camera: &Isometry3<f64>,
    reference_world_from_camera: &Isometry3<f64>,
) -> Vec<f64> {
    let (a, b) = (
        world_from_camera.inverse(),
        reference_world_from_camera.inverse(),
    );
    anchors_in_world
        .iter()
        .filter_map(|p| {
            let point = Point3::from(*p);
            let pa = camera.project(&(a * point).coords)?;
            let pb = camera.project(&(b * point).coords)?;
            Some((pa - pb).norm())
        })
        .collect()
}

/// Per anchor, where it is drawn with `world_from_camera` minus where `reference` puts it
/// (pixels); `None` for an anchor behind either camera, or outside the image where
/// `reference` puts it (out of view there is nothing to be off from, and a lens model far
/// outside its image is no measure).
pub fn anchor_offsets(
    camera: &Camera,
    anchors_in_world: &[[f64; 3]],
    world_from_camera: &Isometry3<f64>,
    reference_world_from_camera: &Isometry3<f64>,
) -> Vec<Option<nalgebra::Vector2<f64>>> {
    let (a, b) = (
        world_from_camera.inverse(),
        reference_world_from_camera.inverse(),
    );
    anchors_in_world
        .iter()
        .map(|p| {
            let point = Point3::from(*p);
            let truth = camera
                .project(&(b * point).coords)
                .filter(|pixel| camera.contains(pixel))?;
            Some(camera.project(&(a * point).coords)? - truth)
        })
        .collect()
}

/// Frame-to-frame jitter of the overlay: per anchor and pair of consecutive frames, how far
/// its offset from the reference moved (pixels); a steady error does not count, a shaking
/// one does.
pub fn anchor_jitter(offsets_by_frame: &[Vec<Option<nalgebra::Vector2<f64>>>]) -> Vec<f64> {
    offsets_by_frame
        .windows(2)
        .flat_map(|pair| {
            pair[0]
                .iter()
                .zip(&pair[1])
                .filter_map(|(a, b)| Some((b.as_ref()? - a.as_ref()?).norm()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Pinhole;

    #[test]
    fn a_steady_offset_has_no_jitter_a_shaking_one_has() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 319.5, 239.5));
        let anchors = [[0.0, 0.0, 2.0]];
        let offsets = |shifts: &[f64]| -> Vec<_> {
            shifts
                .iter()
                .map(|&x| {
                    anchor_offsets(
                        &camera,
                        &anchors,
                        &Isometry3::translation(x, 0.0, 0.0),
                        &Isometry3::identity(),
                    )
                })
                .collect()
        };
        let steady = anchor_jitter(&offsets(&[0.01, 0.01, 0.01]));
        assert!(steady.iter().all(|j| j.abs() < 1e-9), "{steady:?}");
        let shaking = anchor_jitter(&offsets(&[0.01, -0.01, 0.01]));
        assert!(
            shaking.iter().all(|j| (j - 5.0).abs() < 1e-9),
            "{shaking:?}"
        );
    }

    #[test]
    fn shifted_pose_moves_anchors_by_focal_times_shift_over_depth() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 319.5, 239.5));
        let anchors = [[0.0, 0.0, 2.0], [0.0, 0.0, -1.0]];
        let errors = anchor_reprojection(
            &camera,
            &anchors,
            &Isometry3::translation(0.01, 0.0, 0.0),
            &Isometry3::identity(),
        );
        assert_eq!(errors.len(), 1, "the anchor behind is skipped");
        assert!((errors[0] - 2.5).abs() < 1e-9);
    }
}
