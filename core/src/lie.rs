//! Lie groups for motion estimation: the exponential and logarithm of SE(3) twists
//! `[translation; rotation]`, and similarity transforms Sim(3) with a local chart, for
//! monocular maps whose scale drifts.
use nalgebra::{
    Isometry3, Matrix2x3, Matrix2x6, Matrix3, Matrix3x6, Point2, Point3, Translation3,
    UnitQuaternion, Vector3, Vector6,
};

use crate::Camera;

/// The skew-symmetric matrix of `w`: `hat(w) * v = w × v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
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

/// A similarity `x ↦ s·R·x + t`, named like a rigid transform by its frames
/// (`world_from_keyframe`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
    pub scale: f64,
}

impl Default for Sim3 {
    fn default() -> Self {
        Sim3::identity()
    }
}

impl Sim3 {
    pub fn identity() -> Self {
        Sim3 {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    pub fn from_isometry(rigid: &Isometry3<f64>) -> Self {
        Sim3 {
            rotation: rigid.rotation,
            translation: rigid.translation.vector,
            scale: 1.0,
        }
    }

    /// The rigid part: rotation and translation, the scale dropped. For a camera's
    /// `world_from_camera` this is the camera's pose in the world's units.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.translation), self.rotation)
    }

    pub fn transform_point(&self, point: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.transform_vector(&point.coords))
    }

    pub fn transform_vector(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point * self.scale + self.translation
    }

    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        let scale = 1.0 / self.scale;
        Sim3 {
            rotation,
            translation: -(rotation * self.translation) * scale,
            scale,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.scale.is_finite()
            && self.scale > 0.0
            && self.translation.iter().all(|v| v.is_finite())
            && self.rotation.coords.iter().all(|v| v.is_finite())
    }

    /// The retraction used for small updates: `[translation; rotation vector; ln scale]`
    /// made into a similarity. Not the group exponential, but a smooth chart around the
    /// identity, which is all Gauss-Newton needs.
    pub fn from_chart(delta: &[f64; 7]) -> Self {
        Sim3 {
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(delta[3], delta[4], delta[5])),
            translation: Vector3::new(delta[0], delta[1], delta[2]),
            scale: delta[6].exp(),
        }
    }

    /// The inverse of [`Sim3::from_chart`].
    pub fn to_chart(&self) -> [f64; 7] {
        let w = self.rotation.scaled_axis();
        let t = self.translation;
        [t.x, t.y, t.z, w.x, w.y, w.z, self.scale.ln()]
    }
}

impl std::ops::Mul for Sim3 {
    type Output = Sim3;

    fn mul(self, other: Sim3) -> Sim3 {
        // Renormalised: chains of compositions (pose graphs, motion models) would otherwise
        // let the quaternion's norm drift.
        let mut rotation = self.rotation * other.rotation;
        rotation.renormalize();
        Sim3 {
            rotation,
            translation: self.rotation * other.translation * self.scale + self.translation,
            scale: self.scale * other.scale,
        }
    }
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
    use crate::camera::Pinhole;

    #[test]
    fn se3_log_inverts_exp() {
        let twist = Vector6::new(0.1, -0.2, 0.3, 0.4, -0.1, 0.25);
        assert!((log(&exp(&twist)) - twist).norm() < 1e-10);
    }

    #[test]
    fn sim3_composes_inverts_and_charts() {
        let a = Sim3::from_chart(&[0.1, -0.2, 0.3, 0.2, -0.1, 0.3, 0.4]);
        let b = Sim3::from_chart(&[-0.3, 0.1, 0.05, -0.2, 0.4, 0.1, -0.2]);
        let x = Vector3::new(0.3, -0.7, 2.0);
        let composed = (a * b).transform_vector(&x);
        let stepwise = a.transform_vector(&b.transform_vector(&x));
        assert!((composed - stepwise).norm() < 1e-12);
        let back = (a.inverse() * a).transform_vector(&x);
        assert!((back - x).norm() < 1e-12);
        let chart = a.to_chart();
        let again = Sim3::from_chart(&chart).to_chart();
        assert!(chart.iter().zip(again).all(|(p, q)| (p - q).abs() < 1e-12));
    }

    /// A motion model composes each pose with the last two; without renormalising, the
    /// quaternion's rounding error grows geometrically and the pose stops being a rotation.
    #[test]
    fn long_chains_of_compositions_stay_rotations() {
        let step = Sim3::from_chart(&[0.01, -0.02, 0.005, 0.031, -0.017, 0.023, 0.001]);
        let (mut older, mut old) = (Sim3::identity(), step);
        for _ in 0..200 {
            let next = old * older.inverse() * old * step;
            (older, old) = (old, next);
            let norm = old.rotation.quaternion().norm();
            assert!((norm - 1.0).abs() < 1e-12, "norm {norm}");
        }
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
