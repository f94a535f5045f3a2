//! The Jacobian of a projected point with respect to a small motion of the camera; the
//! exponential and logarithm of SE(3) live in `remar_core::lie`.
pub use remar_core::lie::{exp, log};
use remar_core::{
    lie::hat,
    nalgebra::{Isometry3, Matrix2x3, Matrix2x6, Matrix3, Matrix3x6, Point2, Vector3},
    Camera,
};

/// A point seen through `camera` from `camera_from_world`: its pixel, the Jacobian of the
/// pixel with respect to a left twist of the pose, and with respect to the world point.
pub struct Projection {
    pub pixel: Point2<f64>,
    pub depth: f64,
    pub d_pixel_d_pose: Matrix2x6<f64>,
    pub d_pixel_d_point: Matrix2x3<f64>,
}

pub fn project(
    camera: &Camera,
    camera_from_world: &Isometry3<f64>,
    point_in_world: &Vector3<f64>,
) -> Option<Projection> {
    let in_camera =
        camera_from_world.rotation * point_in_world + camera_from_world.translation.vector;
    let (pixel, d_pixel_d_camera) = camera.project_with_jacobian(&in_camera)?;
    let mut d_camera_d_pose = Matrix3x6::zeros();
    d_camera_d_pose
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    d_camera_d_pose
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-hat(&in_camera)));
    Some(Projection {
        pixel,
        depth: in_camera.z,
        d_pixel_d_pose: d_pixel_d_camera * d_camera_d_pose,
        d_pixel_d_point: d_pixel_d_camera
            * camera_from_world.rotation.to_rotation_matrix().matrix(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::{camera::Pinhole, nalgebra::Vector6};

    #[test]
    fn pose_jacobian_matches_finite_differences() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 320.0, 240.0));
        let pose = exp(&Vector6::new(0.1, 0.0, 0.2, 0.05, -0.1, 0.02));
        let point = Vector3::new(0.2, -0.1, 2.0);
        let p = project(&camera, &pose, &point).unwrap();
        for k in 0..6 {
            let mut delta = Vector6::zeros();
            delta[k] = 1e-6;
            let moved = project(&camera, &(exp(&delta) * pose), &point).unwrap();
            let numeric = (moved.pixel - p.pixel) / 1e-6;
            assert!((numeric - p.d_pixel_d_pose.column(k)).norm() < 1e-3, "{k}");
        }
        for k in 0..3 {
            let mut moved_point = point;
            moved_point[k] += 1e-6;
            let moved = project(&camera, &pose, &moved_point).unwrap();
            let numeric = (moved.pixel - p.pixel) / 1e-6;
            assert!((numeric - p.d_pixel_d_point.column(k)).norm() < 1e-3, "{k}");
        }
    }
}
