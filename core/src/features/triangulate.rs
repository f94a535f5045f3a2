//! Two-view triangulation by the midpoint of the closest approach of the two rays.
use nalgebra::{Point3, Vector3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangulated {
    pub point: Point3<f64>,
    /// Angle between the rays at the point, degrees.
    pub parallax_deg: f64,
}

/// The point nearest both rays `centre + t · direction` (world frame), in front of both
/// cameras; `None` for near-parallel rays or a point behind either camera.
pub fn midpoint(
    centre_a: &Point3<f64>,
    direction_a: &Vector3<f64>,
    centre_b: &Point3<f64>,
    direction_b: &Vector3<f64>,
) -> Option<Triangulated> {
    let (da, db) = (direction_a.normalize(), direction_b.normalize());
    let w = centre_a - centre_b;
    let (a, b, c) = (da.dot(&da), da.dot(&db), db.dot(&db));
    let (d, e) = (da.dot(&w), db.dot(&w));
    let denominator = a * c - b * b;
    if denominator < 1e-12 {
        return None;
    }
    let ta = (b * e - c * d) / denominator;
    let tb = (a * e - b * d) / denominator;
    if ta <= 0.0 || tb <= 0.0 {
        return None;
    }
    let point = Point3::from(((centre_a + da * ta).coords + (centre_b + db * tb).coords) / 2.0);
    let (ra, rb) = (
        (point - centre_a).normalize(),
        (point - centre_b).normalize(),
    );
    let parallax_deg = ra.dot(&rb).clamp(-1.0, 1.0).acos().to_degrees();
    Some(Triangulated {
        point,
        parallax_deg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_through_a_point_meet_there() {
        let target = Point3::new(0.3, -0.2, 2.0);
        let (a, b) = (Point3::origin(), Point3::new(0.5, 0.0, 0.0));
        let t = midpoint(&a, &(target - a), &b, &(target - b)).unwrap();
        assert!((t.point - target).norm() < 1e-12);
        assert!((t.parallax_deg - 14.0).abs() < 1.0, "{}", t.parallax_deg);
    }

    #[test]
    fn parallel_rays_and_points_behind_are_refused() {
        let d = Vector3::new(0.0, 0.0, 1.0);
        assert!(midpoint(&Point3::origin(), &d, &Point3::new(1.0, 0.0, 0.0), &d).is_none());
        // Diverging rays come closest behind both cameras.
        assert!(midpoint(
            &Point3::origin(),
            &Vector3::new(-0.2, 0.0, 1.0),
            &Point3::new(1.0, 0.0, 0.0),
            &Vector3::new(0.2, 0.0, 1.0)
        )
        .is_none());
    }
}
