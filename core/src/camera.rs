//! Camera models: pinhole with radial-tangential distortion (OpenCV's k1 k2 p1 p2 k3) and
//! the FOV/ATAN model of Devernay & Faugeras that PTAM uses.
//!
//! Camera frame: x right, y down, z forward. Pixel centres sit at integer coordinates.
//! "Normalised" coordinates are the undistorted `(x/z, y/z)`; "distorted" ones are what the
//! lens makes of them before the intrinsics.
use abi_stable::StableAbi;
use nalgebra::{Matrix2, Matrix2x3, Point2, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics (pixels) with OpenCV's radial-tangential distortion.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

/// The FOV (ATAN) model: `r_d = atan(2 r_u tan(ω/2)) / ω`, ω in radians.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fov {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub omega: f64,
}

#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum CameraModel {
    Pinhole(Pinhole),
    Fov(Fov),
}

/// A calibrated camera: image size in pixels and its projection model.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub model: CameraModel,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    #[error("camera: image size {width}×{height} must be positive")]
    EmptyImage { width: u32, height: u32 },
    #[error("camera: {name} = {value} must be a finite number")]
    NotFinite { name: &'static str, value: f64 },
    #[error("camera: focal length {name} = {value} must be positive")]
    BadFocal { name: &'static str, value: f64 },
    #[error("camera: FOV omega = {0} rad must lie in (0, π)")]
    BadOmega(f64),
}

const UNDISTORT_ITERATIONS: usize = 30;

impl Pinhole {
    pub fn ideal(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Pinhole {
            fx,
            fy,
            cx,
            cy,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    fn has_distortion(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .any(|v| *v != 0.0)
    }

    /// Distorted normalised coordinates and their Jacobian with respect to the undistorted ones.
    fn distort(&self, n: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let d_radial_d_r2 = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        let j = Matrix2::new(
            radial + 2.0 * x * x * d_radial_d_r2 + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            2.0 * x * y * d_radial_d_r2 + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            2.0 * x * y * d_radial_d_r2 + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            radial + 2.0 * y * y * d_radial_d_r2 + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        );
        (Vector2::new(xd, yd), j)
    }
}

impl Fov {
    fn tan_half(&self) -> f64 {
        (self.omega / 2.0).tan()
    }

    /// Radial factor `r_d / r_u` and its derivative with respect to `r_u`.
    fn factor(&self, r_u: f64) -> (f64, f64) {
        let t2 = 2.0 * self.tan_half();
        if r_u < 1e-8 {
            // Limit of atan(t2 r)/(ω r) as r → 0; the derivative vanishes there by symmetry.
            return (t2 / self.omega, 0.0);
        }
        let r_d = (t2 * r_u).atan() / self.omega;
        let d_rd = t2 / (self.omega * (1.0 + (t2 * r_u).powi(2)));
        (r_d / r_u, (d_rd * r_u - r_d) / (r_u * r_u))
    }

    fn distort(&self, n: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let r_u = n.norm();
        let (f, df) = self.factor(r_u);
        let mut j = Matrix2::identity() * f;
        if r_u >= 1e-8 {
            j += n * n.transpose() * (df / r_u);
        }
        (n * f, j)
    }

    fn undistort(&self, d: Vector2<f64>) -> Option<Vector2<f64>> {
        let r_d = d.norm();
        if r_d < 1e-8 {
            return Some(d * self.omega / (2.0 * self.tan_half()));
        }
        let angle = r_d * self.omega;
        if angle >= std::f64::consts::FRAC_PI_2 {
            return None;
        }
        let r_u = angle.tan() / (2.0 * self.tan_half());
        Some(d * (r_u / r_d))
    }
}

impl CameraModel {
    fn intrinsics(&self) -> (f64, f64, f64, f64) {
        match self {
            CameraModel::Pinhole(p) => (p.fx, p.fy, p.cx, p.cy),
            CameraModel::Fov(f) => (f.fx, f.fy, f.cx, f.cy),
        }
    }

    fn distort(&self, n: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        match self {
            CameraModel::Pinhole(p) => p.distort(n),
            CameraModel::Fov(f) => f.distort(n),
        }
    }
}

impl Camera {
    pub fn pinhole(width: u32, height: u32, pinhole: Pinhole) -> Self {
        Camera {
            width,
            height,
            model: CameraModel::Pinhole(pinhole),
        }
    }

    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        let (fx, fy, cx, cy) = self.model.intrinsics();
        let mut named = vec![("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)];
        match &self.model {
            CameraModel::Pinhole(p) => named.extend([
                ("k1", p.k1),
                ("k2", p.k2),
                ("p1", p.p1),
                ("p2", p.p2),
                ("k3", p.k3),
            ]),
            CameraModel::Fov(f) => named.push(("omega", f.omega)),
        }
        for (name, value) in named {
            if !value.is_finite() {
                return Err(CameraError::NotFinite { name, value });
            }
        }
        for (name, value) in [("fx", fx), ("fy", fy)] {
            if value <= 0.0 {
                return Err(CameraError::BadFocal { name, value });
            }
        }
        if let CameraModel::Fov(f) = &self.model {
            if !(f.omega > 0.0 && f.omega < std::f64::consts::PI) {
                return Err(CameraError::BadOmega(f.omega));
            }
        }
        Ok(())
    }

    /// Focal lengths and principal point in pixels.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        self.model.intrinsics()
    }

    pub fn has_distortion(&self) -> bool {
        match &self.model {
            CameraModel::Pinhole(p) => p.has_distortion(),
            CameraModel::Fov(_) => true,
        }
    }

    /// Pixel of a point in the camera frame; `None` behind or on the camera plane.
    pub fn project(&self, point_in_camera: &Vector3<f64>) -> Option<Point2<f64>> {
        self.project_with_jacobian(point_in_camera)
            .map(|(pixel, _)| pixel)
    }

    /// Pixel and the 2×3 Jacobian of the pixel with respect to the point in the camera frame.
    pub fn project_with_jacobian(
        &self,
        point_in_camera: &Vector3<f64>,
    ) -> Option<(Point2<f64>, Matrix2x3<f64>)> {
        let z = point_in_camera.z;
        if z.is_nan() || z <= 1e-12 {
            return None;
        }
        let n = Vector2::new(point_in_camera.x / z, point_in_camera.y / z);
        let (d, d_d_n) = self.model.distort(n);
        let (fx, fy, cx, cy) = self.intrinsics();
        let pixel = Point2::new(fx * d.x + cx, fy * d.y + cy);
        let d_n_d_p = Matrix2x3::new(1.0 / z, 0.0, -n.x / z, 0.0, 1.0 / z, -n.y / z);
        let d_pixel_d_d = Matrix2::new(fx, 0.0, 0.0, fy);
        Some((pixel, d_pixel_d_d * d_d_n * d_n_d_p))
    }

    /// Undistorted normalised coordinates `(x/z, y/z)` of a pixel; `None` where the model
    /// cannot be inverted (outside the FOV model's range, or a diverging iteration).
    pub fn pixel_to_normalised(&self, pixel: &Point2<f64>) -> Option<Vector2<f64>> {
        let (fx, fy, cx, cy) = self.intrinsics();
        let d = Vector2::new((pixel.x - cx) / fx, (pixel.y - cy) / fy);
        match &self.model {
            CameraModel::Fov(f) => f.undistort(d),
            CameraModel::Pinhole(p) if !p.has_distortion() => Some(d),
            CameraModel::Pinhole(p) => {
                // Newton on distort(n) = d; the Jacobian is well conditioned inside the image.
                let mut n = d;
                for _ in 0..UNDISTORT_ITERATIONS {
                    let (current, j) = p.distort(n);
                    let residual = current - d;
                    if residual.norm() < 1e-14 {
                        break;
                    }
                    let step = j.try_inverse()? * residual;
                    n -= step;
                    if !n.x.is_finite() || !n.y.is_finite() {
                        return None;
                    }
                }
                let (check, _) = p.distort(n);
                ((check - d).norm() < 1e-9).then_some(n)
            }
        }
    }

    /// The ray through a pixel, as a point in the camera frame at depth z = 1.
    pub fn unproject(&self, pixel: &Point2<f64>) -> Option<Vector3<f64>> {
        self.pixel_to_normalised(pixel)
            .map(|n| Vector3::new(n.x, n.y, 1.0))
    }

    /// The pixel an ideal pinhole with the same intrinsics would have seen.
    pub fn undistort_pixel(&self, pixel: &Point2<f64>) -> Option<Point2<f64>> {
        let (fx, fy, cx, cy) = self.intrinsics();
        self.pixel_to_normalised(pixel)
            .map(|n| Point2::new(fx * n.x + cx, fy * n.y + cy))
    }

    /// The same intrinsics without distortion, for undistorted images.
    pub fn without_distortion(&self) -> Camera {
        let (fx, fy, cx, cy) = self.intrinsics();
        Camera::pinhole(self.width, self.height, Pinhole::ideal(fx, fy, cx, cy))
    }

    /// True when the pixel lies inside the image, pixel centres at integers.
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x < self.width as f64 - 0.5
            && pixel.y < self.height as f64 - 0.5
    }

    /// The camera for an image scaled by `factor` (pyramid levels), keeping pixel centres at
    /// integers: `c' = (c + 0.5) · factor − 0.5`.
    pub fn scaled(&self, factor: f64) -> Camera {
        let scale = |fx: f64, fy: f64, cx: f64, cy: f64| {
            (
                fx * factor,
                fy * factor,
                (cx + 0.5) * factor - 0.5,
                (cy + 0.5) * factor - 0.5,
            )
        };
        let width = ((self.width as f64 * factor).round() as u32).max(1);
        let height = ((self.height as f64 * factor).round() as u32).max(1);
        let model = match self.model {
            CameraModel::Pinhole(p) => {
                let (fx, fy, cx, cy) = scale(p.fx, p.fy, p.cx, p.cy);
                CameraModel::Pinhole(Pinhole {
                    fx,
                    fy,
                    cx,
                    cy,
                    ..p
                })
            }
            CameraModel::Fov(f) => {
                let (fx, fy, cx, cy) = scale(f.fx, f.fy, f.cx, f.cy);
                CameraModel::Fov(Fov {
                    fx,
                    fy,
                    cx,
                    cy,
                    ..f
                })
            }
        };
        Camera {
            width,
            height,
            model,
        }
    }
}

/// Where pixel `pixel` of camera `from` lands in camera `to` when the two differ only by
/// the turn `to_from_from` about a shared centre (or the scene is at infinity).
pub fn turned_pixel(
    from: &Camera,
    to: &Camera,
    to_from_from: &UnitQuaternion<f64>,
    pixel: &Point2<f64>,
) -> Option<Point2<f64>> {
    to.project(&(to_from_from * from.unproject(pixel)?))
}

/// The local linear map of [`turned_pixel`] at `pixel`: pixels of `to` per unit step in
/// `from` (by central differences), the warp of a patch under a pure turn.
pub fn turn_jacobian(
    from: &Camera,
    to: &Camera,
    to_from_from: &UnitQuaternion<f64>,
    pixel: &Point2<f64>,
) -> Option<Matrix2<f64>> {
    let at = |dx: f64, dy: f64| {
        turned_pixel(
            from,
            to,
            to_from_from,
            &Point2::new(pixel.x + dx, pixel.y + dy),
        )
    };
    let (right, left) = (at(1.0, 0.0)?, at(-1.0, 0.0)?);
    let (down, up) = (at(0.0, 1.0)?, at(0.0, -1.0)?);
    Some(Matrix2::from_columns(&[
        (right - left) / 2.0,
        (down - up) / 2.0,
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// TUM freiburg1 RGB camera, strongly distorted.
    fn tum_fr1() -> Camera {
        Camera::pinhole(
            640,
            480,
            Pinhole {
                fx: 517.306408,
                fy: 516.469215,
                cx: 318.643040,
                cy: 255.313989,
                k1: 0.262383,
                k2: -0.953104,
                p1: -0.005358,
                p2: 0.002628,
                k3: 1.163314,
            },
        )
    }

    fn ptam_fov() -> Camera {
        Camera {
            width: 640,
            height: 480,
            model: CameraModel::Fov(Fov {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                omega: 0.9,
            }),
        }
    }

    fn grid(camera: &Camera) -> Vec<Point2<f64>> {
        let mut pixels = Vec::new();
        for y in (0..camera.height).step_by(40) {
            for x in (0..camera.width).step_by(40) {
                pixels.push(Point2::new(x as f64, y as f64));
            }
        }
        pixels
    }

    #[test]
    fn unproject_then_project_returns_the_pixel() {
        for camera in [tum_fr1(), ptam_fov(), tum_fr1().without_distortion()] {
            for pixel in grid(&camera) {
                let ray = camera
                    .unproject(&pixel)
                    .expect("invertible inside the image");
                let back = camera.project(&(ray * 2.5)).expect("in front");
                assert!((back - pixel).norm() < 1e-6, "{camera:?} {pixel} -> {back}");
            }
        }
    }

    #[test]
    fn opencv_reference_value_for_radial_tangential() {
        // x = 0.2, y = -0.1: r² = 0.05, radial = 1 + 0.05 k1 + 0.0025 k2 + 0.000125 k3.
        let camera = tum_fr1();
        let CameraModel::Pinhole(p) = camera.model else {
            unreachable!()
        };
        let (x, y) = (0.2f64, -0.1f64);
        let r2 = 0.05;
        let radial = 1.0 + p.k1 * r2 + p.k2 * r2 * r2 + p.k3 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * p.p1 * x * y + p.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p.p1 * (r2 + 2.0 * y * y) + 2.0 * p.p2 * x * y;
        let pixel = camera.project(&Vector3::new(x, y, 1.0)).unwrap();
        assert!((pixel.x - (p.fx * xd + p.cx)).abs() < 1e-9);
        assert!((pixel.y - (p.fy * yd + p.cy)).abs() < 1e-9);
    }

    #[test]
    fn projection_jacobian_matches_finite_differences() {
        for camera in [tum_fr1(), ptam_fov()] {
            let point = Vector3::new(0.3, -0.2, 1.7);
            let (_, jacobian) = camera.project_with_jacobian(&point).unwrap();
            let h = 1e-6;
            for axis in 0..3 {
                let mut plus = point;
                let mut minus = point;
                plus[axis] += h;
                minus[axis] -= h;
                let numeric =
                    (camera.project(&plus).unwrap() - camera.project(&minus).unwrap()) / (2.0 * h);
                let analytic = jacobian.column(axis);
                assert!(
                    (numeric - analytic).norm() < 1e-4,
                    "axis {axis}: {numeric} vs {analytic}"
                );
            }
        }
    }

    #[test]
    fn point_behind_camera_does_not_project() {
        assert!(tum_fr1().project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(tum_fr1().project(&Vector3::new(1.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn fov_outside_range_is_not_invertible() {
        let camera = ptam_fov();
        // r_d · ω ≥ π/2 has no undistorted radius.
        let far = Point2::new(320.0 + 500.0 * 2.0, 240.0);
        assert!(camera.unproject(&far).is_none());
    }

    #[test]
    fn validate_names_the_bad_parameter() {
        let mut camera = tum_fr1();
        if let CameraModel::Pinhole(p) = &mut camera.model {
            p.k2 = f64::NAN;
        }
        let error = camera.validate().unwrap_err();
        assert!(error.to_string().contains("k2"), "{error}");
        let zero = Camera::pinhole(0, 480, Pinhole::ideal(1.0, 1.0, 0.0, 0.0));
        assert!(matches!(
            zero.validate(),
            Err(CameraError::EmptyImage { .. })
        ));
    }

    #[test]
    fn scaling_keeps_pixel_centres_consistent() {
        let camera = tum_fr1().without_distortion();
        let half = camera.scaled(0.5);
        let point = Vector3::new(0.1, 0.05, 1.0);
        let full = camera.project(&point).unwrap();
        let small = half.project(&point).unwrap();
        assert!(((full.x + 0.5) * 0.5 - 0.5 - small.x).abs() < 1e-9);
        assert_eq!((half.width, half.height), (320, 240));
    }
}
