//! Small-motion updates on SE(3): the exponential and logarithm of a twist
//! `[translation; rotation]`, and the Jacobian of a projected point with respect to one.
use remar_core::{
    nalgebra::{
        Isometry3, Matrix2x3, Matrix2x6, Matrix3, Matrix3x6, Point2, Translation3, UnitQuaternion,
        Vector3, Vector6,
    },
    Camera,
};

fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// `exp` of a twist; updates are applied on the left: `exp(δ) * camera_from_world`.
pub fn exp(twist: &Vector6<f64>) -> Isometry3<f64> {
    let v = twist.fixed_rows::<3>(0).into_owned();
    let w = twist.fixed_rows::<3>(3).into_owned();
    let theta = w.norm();
    let omega = hat(&w);
    let (a, b) = if theta < 1e-8 {
        (0.5, 1.0 / 6.0)
    } else {
        (
            (1.0 - theta.cos()) / (theta * theta),
            (theta - theta.sin()) / (theta * theta * theta),
        )
    };
    let left_jacobian = Matrix3::identity() + omega * a + omega * omega * b;
    Isometry3::from_parts(
        Translation3::from(left_jacobian * v),
        UnitQuaternion::from_scaled_axis(w),
    )
}

/// `log` of a rigid motion, the inverse of [`exp`].
pub fn log(motion: &Isometry3<f64>) -> Vector6<f64> {
    let w = motion.rotation.scaled_axis();
    let theta = w.norm();
    let omega = hat(&w);
    let inverse_left_jacobian = if theta < 1e-8 {
        Matrix3::identity() - omega * 0.5
    } else {
        let half = 0.5 * theta;
        let coefficient = (1.0 - half * half.cos() / half.sin()) / (theta * theta);
        Matrix3::identity() - omega * 0.5 + omega * omega * coefficient
    };
    let v = inverse_left_jacobian * motion.translation.vector;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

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
    use remar_core::camera::Pinhole;

    #[test]
    fn log_inverts_exp() {
        let twist = Vector6::new(0.1, -0.2, 0.3, 0.4, -0.1, 0.25);
        assert!((log(&exp(&twist)) - twist).norm() < 1e-10);
    }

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
