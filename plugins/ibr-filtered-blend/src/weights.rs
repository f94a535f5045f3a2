//! Blending weights after unstructured lumigraph rendering (Buehler et al. 2001): each
//! view that sees a point gets a penalty from the angle between its ray and the virtual
//! one and from its loss of resolution; the k best views are blended with weights that fall
//! to zero at the (k+1)-th penalty.
use remar_core::nalgebra::{Point3, Vector3};

/// A view that sees the point a pixel shows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Index of the view in the scene.
    pub view: usize,
    pub penalty: f64,
    /// 0 to 1: how far the sample lies inside the view's border fade.
    pub fade: f64,
    /// Where the point falls in the view's image (distorted pixel coordinates).
    pub pixel: [f64; 2],
    /// The point's depth along the view's optical axis.
    pub depth: f64,
}

/// The penalty of seeing `point` from `view_centre` instead of `virtual_centre`: the angle
/// between the two rays (radians) mixed with the relative loss of resolution when the view
/// is farther away.
pub fn penalty(
    point: &Point3<f64>,
    virtual_centre: &Point3<f64>,
    view_centre: &Point3<f64>,
    resolution_weight: f64,
) -> f64 {
    Penalties::at(point, virtual_centre, resolution_weight).of(view_centre)
}

/// [`penalty`] of many views at one point: the virtual ray, the same for all of them, is
/// measured once.
pub struct Penalties {
    point: Point3<f64>,
    to_virtual: Vector3<f64>,
    dv: f64,
    resolution_weight: f64,
}

impl Penalties {
    pub fn at(point: &Point3<f64>, virtual_centre: &Point3<f64>, resolution_weight: f64) -> Self {
        let to_virtual = virtual_centre - point;
        Penalties {
            point: *point,
            to_virtual,
            dv: to_virtual.norm(),
            resolution_weight,
        }
    }

    pub fn of(&self, view_centre: &Point3<f64>) -> f64 {
        self.of_centre(view_centre.x, view_centre.y, view_centre.z)
    }

    /// [`Self::of`] of `N` views at once, centres given coordinate by coordinate.
    #[inline(always)]
    pub fn of_lanes<const N: usize>(&self, x: &[f64; N], y: &[f64; N], z: &[f64; N]) -> [f64; N] {
        std::array::from_fn(|i| self.of_centre(x[i], y[i], z[i]))
    }

    /// Without branches, so that [`Self::of_lanes`] runs in vector registers.
    #[inline(always)]
    fn of_centre(&self, x: f64, y: f64, z: f64) -> f64 {
        let (to_virtual, dv, resolution_weight) =
            (&self.to_virtual, self.dv, self.resolution_weight);
        let (tx, ty, tz) = (x - self.point.x, y - self.point.y, z - self.point.z);
        let di = (tx * tx + ty * ty + tz * tz).sqrt();
        let cosine = (to_virtual.x * tx + to_virtual.y * ty + to_virtual.z * tz) / (dv * di);
        let angle = fast_acos(cosine.clamp(-1.0, 1.0));
        let resolution = (di / dv - 1.0).max(0.0);
        let penalty = (1.0 - resolution_weight) * angle + resolution_weight * resolution;
        if dv <= 0.0 || di <= 0.0 {
            0.0
        } else {
            penalty
        }
    }
}

/// acos within 7e-5 rad (Abramowitz & Stegun 4.4.45), exact at 1: the penalty is computed
/// for every view at every pixel, and libm's acos was a tenth of the rendering time.
#[inline(always)]
pub fn fast_acos(x: f64) -> f64 {
    let a = x.abs().min(1.0);
    let r = (1.0 - a).sqrt()
        * (1.570_728_8 + a * (-0.212_114_4 + a * (0.074_261_0 + a * -0.018_729_3)));
    if x >= 0.0 {
        r
    } else {
        std::f64::consts::PI - r
    }
}

/// Writes the k best of `candidates`, which come best first (by penalty, then view index,
/// as the executor tests them), with normalised weights to `out`:
/// `w = fade · (1 − p / p_{k+1}) / (p + ε)`. Buehler's weight is divided by the penalty so
/// an input view seen from its own pose takes nearly all the weight; with k or fewer
/// candidates there is no (k+1)-th penalty and the weights are inverse penalties. When
/// every weight is zero (ties, border fades) the best candidate alone is used.
#[inline(always)]
pub fn choose(candidates: &[Candidate], k: usize, epsilon: f64, out: &mut Vec<(Candidate, f64)>) {
    out.clear();
    if candidates.is_empty() {
        return;
    }
    debug_assert!(candidates.is_sorted_by(|a, b| best_first(a, b).is_le()));
    let threshold = candidates.get(k).map_or(f64::INFINITY, |c| c.penalty);
    let mut total = 0.0;
    for candidate in candidates.iter().take(k) {
        let falloff = if threshold.is_finite() && threshold > 0.0 {
            (1.0 - candidate.penalty / threshold).max(0.0)
        } else {
            1.0
        };
        let weight = candidate.fade * falloff / (candidate.penalty + epsilon);
        if weight > 0.0 {
            out.push((*candidate, weight));
            total += weight;
        }
    }
    if total <= 0.0 {
        out.clear();
        out.push((candidates[0], 1.0));
        return;
    }
    for (_, weight) in out.iter_mut() {
        *weight /= total;
    }
}

/// The order [`choose`] expects.
pub fn best_first(a: &Candidate, b: &Candidate) -> std::cmp::Ordering {
    a.penalty.total_cmp(&b.penalty).then(a.view.cmp(&b.view))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(view: usize, penalty: f64) -> Candidate {
        Candidate {
            view,
            penalty,
            fade: 1.0,
            pixel: [0.0; 2],
            depth: 1.0,
        }
    }

    #[test]
    fn penalty_is_the_angle_and_grows_with_distance() {
        let point = Point3::origin();
        let virtual_centre = Point3::new(0.0, 0.0, -1.0);
        let same = penalty(&point, &virtual_centre, &virtual_centre, 0.5);
        assert!(same.abs() < 1e-12);
        let side = penalty(&point, &virtual_centre, &Point3::new(1.0, 0.0, -1.0), 0.0);
        assert!((side - std::f64::consts::FRAC_PI_4).abs() < 1e-4);
        let farther = penalty(&point, &virtual_centre, &Point3::new(0.0, 0.0, -2.0), 1.0);
        assert!((farther - 1.0).abs() < 1e-12);
        let nearer = penalty(&point, &virtual_centre, &Point3::new(0.0, 0.0, -0.5), 1.0);
        assert_eq!(nearer, 0.0);
    }

    #[test]
    fn fast_acos_is_close_everywhere_and_exact_at_one() {
        assert_eq!(fast_acos(1.0), 0.0);
        for i in 0..=2000 {
            let x = -1.0 + i as f64 / 1000.0;
            assert!((fast_acos(x) - x.acos()).abs() < 1e-4, "{x}");
        }
    }

    #[test]
    fn k_best_are_kept_and_the_next_one_sets_the_falloff() {
        let mut candidates = vec![
            candidate(3, 0.4),
            candidate(1, 0.1),
            candidate(2, 0.2),
            candidate(0, 0.3),
        ];
        candidates.sort_by(best_first);
        assert_eq!(candidates[0].view, 1);
        let mut out = Vec::new();
        choose(&candidates, 2, 0.0, &mut out);
        let views: Vec<_> = out.iter().map(|(c, _)| c.view).collect();
        assert_eq!(views, vec![1, 2]);
        // (1 − 0.1/0.3)/0.1 = 6.67 against (1 − 0.2/0.3)/0.2 = 1.67.
        assert!((out[0].1 - 0.8).abs() < 1e-9, "{out:?}");
        assert!((out.iter().map(|(_, w)| w).sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn own_view_takes_nearly_all_weight_and_ties_fall_back_to_the_best() {
        let candidates = vec![candidate(0, 0.0), candidate(1, 0.05), candidate(2, 0.5)];
        let mut out = Vec::new();
        choose(&candidates, 2, 1e-3, &mut out);
        assert!(out[0].1 > 0.97, "{out:?}");
        let tied = vec![candidate(4, 0.2), candidate(5, 0.2)];
        choose(&tied, 1, 1e-3, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].0.view, out[0].1), (4, 1.0));
    }
}
