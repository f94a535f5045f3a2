//! Rigid and similarity transforms, named by the frames they map between.
//!
//! `Se3` is the stable-ABI form of a rigid transform (it crosses the plugin boundary); code
//! works with nalgebra's `Isometry3<f64>` and converts at the edges. A field or variable
//! holding one is named `<to>_from_<from>`, so `world_from_camera * point_in_camera` reads
//! correctly.
use abi_stable::StableAbi;
use nalgebra::{Isometry3, Point3, Quaternion, Similarity3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform: rotation as a unit quaternion (x, y, z, w) and a translation.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Se3 {
    pub rotation_xyzw: [f64; 4],
    pub translation: [f64; 3],
}

impl Default for Se3 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Se3 {
    pub const IDENTITY: Se3 = Se3 {
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        translation: [0.0; 3],
    };

    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        Se3 {
            rotation_xyzw: [q.i, q.j, q.k, q.w],
            translation: [iso.translation.x, iso.translation.y, iso.translation.z],
        }
    }

    /// The isometry; the quaternion is renormalised, so a slightly drifted one is accepted.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.rotation_xyzw;
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let [tx, ty, tz] = self.translation;
        Isometry3::from_parts(Translation3::new(tx, ty, tz), rotation)
    }

    pub fn inverse(&self) -> Self {
        Self::from_isometry(&self.to_isometry().inverse())
    }

    /// True when every number is finite and the quaternion has a usable norm.
    pub fn is_valid(&self) -> bool {
        let finite = self
            .rotation_xyzw
            .iter()
            .chain(self.translation.iter())
            .all(|v| v.is_finite());
        let norm2: f64 = self.rotation_xyzw.iter().map(|v| v * v).sum();
        finite && (norm2 - 1.0).abs() < 1e-3
    }

    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.translation)
    }

    pub fn transform_point(&self, point: &Point3<f64>) -> Point3<f64> {
        self.to_isometry() * point
    }
}

impl From<Isometry3<f64>> for Se3 {
    fn from(iso: Isometry3<f64>) -> Self {
        Se3::from_isometry(&iso)
    }
}

impl From<Se3> for Isometry3<f64> {
    fn from(se3: Se3) -> Self {
        se3.to_isometry()
    }
}

/// Applies a similarity to a rigid `world_from_camera`, giving the camera in the target world.
/// The rotation and scaled translation move; the camera frame keeps metric units of its own.
pub fn transform_pose(
    target_from_world: &Similarity3<f64>,
    world_from_camera: &Isometry3<f64>,
) -> Isometry3<f64> {
    let rotation = target_from_world.isometry.rotation * world_from_camera.rotation;
    let centre = target_from_world * Point3::from(world_from_camera.translation.vector);
    Isometry3::from_parts(Translation3::from(centre.coords), rotation)
}

/// Iterations after which [`bounded_svd`] gives up. A finite matrix of the sizes we
/// decompose (up to a few hundred rows, nine columns) settles in a few per singular value.
const SVD_MAX_ITERATIONS: usize = 10_000;

/// nalgebra's SVD, with its tolerance and descending singular values, that always ends:
/// `None` for a matrix holding a non-finite entry, or one whose iteration does not settle.
/// `Matrix::svd` iterates without a bound, and on a matrix holding a NaN beyond 3×3 it
/// never returns. Where it does settle, the result is bit for bit that of `Matrix::svd`.
pub fn bounded_svd<R, C>(
    m: nalgebra::OMatrix<f64, R, C>,
    compute_u: bool,
    compute_v: bool,
) -> Option<nalgebra::SVD<f64, R, C>>
where
    R: nalgebra::DimMin<C>,
    C: nalgebra::Dim,
    nalgebra::DimMinimum<R, C>: nalgebra::DimSub<nalgebra::U1>,
    nalgebra::DefaultAllocator: nalgebra::allocator::Allocator<R, C>
        + nalgebra::allocator::Allocator<C>
        + nalgebra::allocator::Allocator<R>
        + nalgebra::allocator::Allocator<nalgebra::DimDiff<nalgebra::DimMinimum<R, C>, nalgebra::U1>>
        + nalgebra::allocator::Allocator<nalgebra::DimMinimum<R, C>, C>
        + nalgebra::allocator::Allocator<R, nalgebra::DimMinimum<R, C>>
        + nalgebra::allocator::Allocator<nalgebra::DimMinimum<R, C>>,
{
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    // `SVD::new`'s own tolerance, so that the two agree wherever `new` ends.
    nalgebra::SVD::try_new(
        m,
        compute_u,
        compute_v,
        f64::EPSILON * 5.0,
        SVD_MAX_ITERATIONS,
    )
}

/// The rotation closest to `m` in the Frobenius norm (by SVD, the determinant forced to
/// +1). Unlike nalgebra's iterative `from_matrix`, it always ends, whatever `m` is.
pub fn nearest_rotation(m: &nalgebra::Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return UnitQuaternion::identity();
    };
    let mut correction = nalgebra::Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        correction[(2, 2)] = -1.0;
    }
    let rotation = u * correction * v_t;
    if rotation.iter().all(|v| v.is_finite()) {
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(rotation))
    } else {
        UnitQuaternion::identity()
    }
}

/// The rotation taking unit vector `from` to unit vector `to` (the shortest arc); for
/// opposite vectors a half turn about any perpendicular axis.
pub fn rotation_between(from: &Vector3<f64>, to: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(from, to).unwrap_or_else(|| {
        let perpendicular = if from.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let axis = nalgebra::Unit::new_normalize(from.cross(&perpendicular));
        UnitQuaternion::from_axis_angle(&axis, std::f64::consts::PI)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn nearest_rotation_recovers_a_scaled_noisy_rotation_and_ends_on_a_degenerate_one() {
        let truth = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let mut m = truth.to_rotation_matrix().into_inner() * 2.5;
        m[(0, 1)] += 1e-3;
        assert!(nearest_rotation(&m).angle_to(&truth) < 1e-3);
        // A reflection and a rank-one matrix still give a rotation.
        let reflected = nearest_rotation(&-nalgebra::Matrix3::identity());
        assert!((reflected.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
        let rank_one = nalgebra::Matrix3::from_element(1.0);
        assert!(nearest_rotation(&rank_one).quaternion().norm() > 0.99);
    }

    #[test]
    fn bounded_svd_matches_nalgebras_and_ends_on_a_nan() {
        let m = nalgebra::DMatrix::from_fn(7, 5, |r, c| ((r * 5 + c) as f64 * 0.37).sin());
        let ours = bounded_svd(m.clone(), true, true).unwrap();
        let theirs = m.clone().svd(true, true);
        assert_eq!(ours.singular_values, theirs.singular_values);
        assert_eq!(ours.u, theirs.u);
        assert_eq!(ours.v_t, theirs.v_t);
        // `svd` on this one never returns (checked under `timeout`).
        let mut poisoned = m;
        poisoned[(2, 3)] = f64::NAN;
        assert!(bounded_svd(poisoned.clone(), false, true).is_none());
        poisoned[(2, 3)] = f64::INFINITY;
        assert!(bounded_svd(poisoned, false, true).is_none());
        let fixed = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|r, c| (r as f64 - c as f64).cos());
        assert_eq!(
            bounded_svd(fixed, false, true).unwrap().singular_values,
            fixed.svd(false, true).singular_values
        );
    }

    #[test]
    fn se3_round_trips_through_isometry() {
        let iso = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.1, 0.2, -0.3));
        let back = Se3::from_isometry(&iso).to_isometry();
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn inverse_composes_to_identity() {
        let world_from_camera = Se3::from_isometry(&Isometry3::new(
            Vector3::new(0.3, 0.1, -1.0),
            Vector3::new(0.0, 0.7, 0.1),
        ));
        let camera_from_world = world_from_camera.inverse();
        let identity = world_from_camera.to_isometry() * camera_from_world.to_isometry();
        assert!((identity.to_homogeneous() - nalgebra::Matrix4::identity()).norm() < 1e-12);
    }

    #[test]
    fn nan_pose_is_invalid() {
        let mut pose = Se3::IDENTITY;
        assert!(pose.is_valid());
        pose.translation[1] = f64::NAN;
        assert!(!pose.is_valid());
        let unnormalised = Se3 {
            rotation_xyzw: [0.0, 0.0, 0.0, 2.0],
            translation: [0.0; 3],
        };
        assert!(!unnormalised.is_valid());
    }

    #[test]
    fn similarity_moves_camera_centre_and_rotation() {
        let target_from_world = Similarity3::new(
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 0.5),
            2.0,
        );
        let world_from_camera = Isometry3::translation(0.0, 1.0, 0.0);
        let moved = transform_pose(&target_from_world, &world_from_camera);
        let expected_centre = target_from_world * Point3::new(0.0, 1.0, 0.0);
        assert!((moved.translation.vector - expected_centre.coords).norm() < 1e-12);
        assert!(
            moved
                .rotation
                .angle_to(&target_from_world.isometry.rotation)
                < 1e-12
        );
    }

    #[test]
    fn rotation_between_opposite_vectors_is_half_turn() {
        let q = rotation_between(&Vector3::z(), &-Vector3::z());
        assert!((q * Vector3::z() + Vector3::z()).norm() < 1e-12);
    }
}
