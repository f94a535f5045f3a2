//! Mesh accuracy and completeness (Seitz et al. 2006): samples of the reconstructed surface
//! measured against the true surface, and samples of the true surface that the
//! reconstruction comes within τ of; distances are to the surfaces, not to sample points.
use nalgebra::{Point3, Similarity3, Vector3};
use serde::Serialize;

use super::{MetricError, Summary};
use crate::{mesh::Mesh, rng::Pcg32};

/// The `mesh` metrics of `report.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeshErrors {
    pub accuracy_median_m: f64,
    pub accuracy_p90_m: f64,
    pub completeness: f64,
    pub tau_m: f64,
    pub samples: usize,
}

fn triangles(mesh: &Mesh, transform: &Similarity3<f64>) -> Vec<[Point3<f64>; 3]> {
    let p = |i: u32| transform * Point3::from(mesh.positions[i as usize].map(f64::from));
    mesh.triangles
        .iter()
        .map(|t| [p(t[0]), p(t[1]), p(t[2])])
        .collect()
}

/// `count` points spread uniformly by area over the surface (seeded).
pub fn sample_surface(tris: &[[Point3<f64>; 3]], count: usize, seed: u64) -> Vec<Point3<f64>> {
    let areas: Vec<f64> = tris
        .iter()
        .map(|[a, b, c]| (b - a).cross(&(c - a)).norm() / 2.0)
        .collect();
    let total: f64 = areas.iter().sum();
    if total <= 0.0 {
        return Vec::new();
    }
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut running = 0.0;
    for a in &areas {
        running += a;
        cumulative.push(running / total);
    }
    let mut rng = Pcg32::new(seed, 0x5a3f);
    (0..count)
        .map(|_| {
            let pick = rng.uniform();
            let i = cumulative
                .partition_point(|c| *c < pick)
                .min(tris.len() - 1);
            let (mut u, mut v) = (rng.uniform(), rng.uniform());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            let [a, b, c] = tris[i];
            a + (b - a) * u + (c - a) * v
        })
        .collect()
}

/// The point of triangle abc nearest p (Ericson, Real-Time Collision Detection, 5.1.5).
fn closest_on_triangle(p: &Point3<f64>, [a, b, c]: &[Point3<f64>; 3]) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denominator = 1.0 / (va + vb + vc);
    a + ab * (vb * denominator) + ac * (vc * denominator)
}

/// Distance queries to a triangle soup through a uniform grid of triangle lists.
pub struct SurfaceDistance {
    tris: Vec<[Point3<f64>; 3]>,
    origin: Vector3<f64>,
    cell: f64,
    dims: [usize; 3],
    cells: Vec<Vec<u32>>,
}

impl SurfaceDistance {
    pub fn new(tris: Vec<[Point3<f64>; 3]>) -> Result<Self, MetricError> {
        if tris.is_empty() {
            return Err(MetricError::TooFew {
                what: "surface triangles",
                needed: 1,
                got: 0,
            });
        }
        let mut min = Vector3::repeat(f64::INFINITY);
        let mut max = Vector3::repeat(f64::NEG_INFINITY);
        for t in &tris {
            for p in t {
                min = min.inf(&p.coords);
                max = max.sup(&p.coords);
            }
        }
        let extent = (max - min).max().max(1e-9);
        let cell = extent / 64.0;
        let dims = [0, 1, 2].map(|k| (((max[k] - min[k]) / cell).floor() as usize + 1).max(1));
        let mut cells = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        let index_of =
            |v: f64, k: usize| (((v - min[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1);
        for (i, t) in tris.iter().enumerate() {
            let lo = [0, 1, 2]
                .map(|k| index_of(t.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min), k));
            let hi = [0, 1, 2]
                .map(|k| index_of(t.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max), k));
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        cells[(z * dims[1] + y) * dims[0] + x].push(i as u32);
                    }
                }
            }
        }
        Ok(SurfaceDistance {
            tris,
            origin: min,
            cell,
            dims,
            cells,
        })
    }

    /// Distance from `p` to the nearest point of the surface. Cells are visited nearest
    /// first (best-first over the grid), so far queries stop as soon as nothing nearer is left.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        use std::{cmp::Reverse, collections::BinaryHeap};
        let cell_distance = |c: [usize; 3]| {
            let mut d2 = 0.0;
            for k in 0..3 {
                let lo = self.origin[k] + c[k] as f64 * self.cell;
                let hi = lo + self.cell;
                let gap = if p[k] < lo {
                    lo - p[k]
                } else if p[k] > hi {
                    p[k] - hi
                } else {
                    0.0
                };
                d2 += gap * gap;
            }
            d2.sqrt()
        };
        let start = [0, 1, 2].map(|k| {
            ((((p[k] - self.origin[k]) / self.cell).floor()).max(0.0) as usize)
                .min(self.dims[k] - 1)
        });
        let index = |c: [usize; 3]| (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0];
        let mut queued = std::collections::HashSet::from([index(start)]);
        let mut heap = BinaryHeap::from([Reverse((OrderedDistance(cell_distance(start)), start))]);
        let mut best = f64::INFINITY;
        let mut seen = std::collections::HashSet::new();
        while let Some(Reverse((OrderedDistance(d), c))) = heap.pop() {
            if d >= best {
                break;
            }
            for &t in &self.cells[index(c)] {
                if seen.insert(t) {
                    best = best.min((closest_on_triangle(p, &self.tris[t as usize]) - p).norm());
                }
            }
            for k in 0..3 {
                for step in [-1i64, 1] {
                    let v = c[k] as i64 + step;
                    if v < 0 || v >= self.dims[k] as i64 {
                        continue;
                    }
                    let mut n = c;
                    n[k] = v as usize;
                    if queued.insert(index(n)) {
                        heap.push(Reverse((OrderedDistance(cell_distance(n)), n)));
                    }
                }
            }
        }
        best
    }
}

/// A distance that sorts (never NaN here: built from finite coordinates).
#[derive(Clone, Copy, PartialEq)]
struct OrderedDistance(f64);

impl Eq for OrderedDistance {}

impl PartialOrd for OrderedDistance {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrderedDistance {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// Accuracy of `estimate` (moved by `truth_from_estimate`) against `truth`, and completeness
/// at `tau_m`, from `samples` points on each surface.
pub fn evaluate(
    estimate: &Mesh,
    truth: &Mesh,
    truth_from_estimate: &Similarity3<f64>,
    tau_m: f64,
    samples: usize,
) -> Result<MeshErrors, MetricError> {
    evaluate_where(
        estimate,
        truth,
        truth_from_estimate,
        tau_m,
        samples,
        &|_| true,
    )
}

/// As `evaluate`, with completeness only over the true surface where `counts` holds (the
/// part the cameras saw, say).
pub fn evaluate_where(
    estimate: &Mesh,
    truth: &Mesh,
    truth_from_estimate: &Similarity3<f64>,
    tau_m: f64,
    samples: usize,
    counts: &dyn Fn(&Point3<f64>) -> bool,
) -> Result<MeshErrors, MetricError> {
    if !(tau_m.is_finite() && tau_m > 0.0) {
        return Err(MetricError::Degenerate(format!(
            "tau = {tau_m} must be a positive distance"
        )));
    }
    let estimate_tris = triangles(estimate, truth_from_estimate);
    let truth_tris = triangles(truth, &Similarity3::identity());
    let estimate_samples = sample_surface(&estimate_tris, samples, 1);
    let truth_samples: Vec<Point3<f64>> = sample_surface(&truth_tris, samples, 2)
        .into_iter()
        .filter(|p| counts(p))
        .collect();
    if estimate_samples.is_empty() || truth_samples.is_empty() {
        return Err(MetricError::Degenerate(
            "a mesh has no area to sample (or none of the true surface counts)".into(),
        ));
    }
    let to_truth = SurfaceDistance::new(truth_tris)?;
    let to_estimate = SurfaceDistance::new(estimate_tris)?;
    let accuracy: Vec<f64> = estimate_samples
        .iter()
        .map(|p| to_truth.distance(p))
        .collect();
    let mut sorted = accuracy.clone();
    sorted.sort_by(f64::total_cmp);
    let p90 = sorted[((sorted.len() - 1) as f64 * 0.9).round() as usize];
    let median = Summary::of(&accuracy).map(|s| s.median).unwrap_or(f64::NAN);
    let within = truth_samples
        .iter()
        .filter(|p| to_estimate.distance(p) <= tau_m)
        .count();
    Ok(MeshErrors {
        accuracy_median_m: median,
        accuracy_p90_m: p90,
        completeness: within as f64 / truth_samples.len() as f64,
        tau_m,
        samples,
    })
}

/// How far points (moved by `truth_from_estimate`) lie from the true surface: the median and
/// 90th percentile of their distances, and the share within `tau_m`. Measured on the points a
/// reconstruction is given, it tells the map's error apart from the meshing's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PointErrors {
    pub median_m: f64,
    pub p90_m: f64,
    pub within_tau: f64,
    pub points: usize,
}

pub fn point_errors(
    points: &[[f64; 3]],
    truth: &Mesh,
    truth_from_estimate: &Similarity3<f64>,
    tau_m: f64,
) -> Result<PointErrors, MetricError> {
    if points.is_empty() {
        return Err(MetricError::TooFew {
            what: "points",
            needed: 1,
            got: 0,
        });
    }
    let to_truth = SurfaceDistance::new(triangles(truth, &Similarity3::identity()))?;
    let mut distances: Vec<f64> = points
        .iter()
        .map(|p| to_truth.distance(&(truth_from_estimate * Point3::from(*p))))
        .collect();
    distances.sort_by(f64::total_cmp);
    let at = |q: f64| distances[((distances.len() - 1) as f64 * q).round() as usize];
    Ok(PointErrors {
        median_m: at(0.5),
        p90_m: at(0.9),
        within_tau: distances.iter().filter(|d| **d <= tau_m).count() as f64
            / distances.len() as f64,
        points: distances.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(z: f32) -> Mesh {
        Mesh {
            positions: vec![[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]].into(),
            triangles: vec![[0, 1, 2], [0, 2, 3]].into(),
            ..Default::default()
        }
    }

    #[test]
    fn a_mesh_against_itself_is_exact_and_complete() {
        let errors = evaluate(
            &square(0.0),
            &square(0.0),
            &Similarity3::identity(),
            0.001,
            2000,
        )
        .unwrap();
        assert!(errors.accuracy_p90_m < 1e-12);
        assert_eq!(errors.completeness, 1.0);
    }

    #[test]
    fn points_off_the_surface_are_measured_by_their_distance_to_it() {
        let points = [[0.5, 0.5, 0.002], [0.25, 0.75, -0.004], [0.5, 0.5, 0.03]];
        let errors = point_errors(&points, &square(0.0), &Similarity3::identity(), 0.01).unwrap();
        assert!((errors.median_m - 0.004).abs() < 1e-12);
        assert!((errors.p90_m - 0.03).abs() < 1e-12);
        assert!((errors.within_tau - 2.0 / 3.0).abs() < 1e-12);
        let moved = Similarity3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, -0.002),
            nalgebra::UnitQuaternion::identity(),
            1.0,
        );
        let errors = point_errors(&points[..1], &square(0.0), &moved, 0.01).unwrap();
        assert!(errors.median_m < 1e-12);
        assert!(point_errors(&[], &square(0.0), &moved, 0.01).is_err());
    }

    #[test]
    fn an_offset_copy_is_off_by_the_offset() {
        let errors = evaluate(
            &square(0.005),
            &square(0.0),
            &Similarity3::identity(),
            0.004,
            2000,
        )
        .unwrap();
        assert!((errors.accuracy_median_m - 0.005).abs() < 1e-6);
        assert_eq!(errors.completeness, 0.0);
    }

    #[test]
    fn closest_point_handles_every_region() {
        let t = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        assert_eq!(closest_on_triangle(&Point3::new(-1.0, -1.0, 0.0), &t), t[0]);
        assert!(
            (closest_on_triangle(&Point3::new(0.2, 0.2, 3.0), &t) - Point3::new(0.2, 0.2, 0.0))
                .norm()
                < 1e-12
        );
        let edge = closest_on_triangle(&Point3::new(1.0, 1.0, 0.0), &t);
        assert!((edge - Point3::new(0.5, 0.5, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn grid_distance_equals_brute_force() {
        let mut rng = Pcg32::new(4, 4);
        let tris: Vec<[Point3<f64>; 3]> = (0..200)
            .map(|_| {
                let c = Point3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                );
                [
                    c,
                    c + Vector3::new(rng.range(0.0, 0.2), 0.0, 0.0),
                    c + Vector3::new(0.0, rng.range(0.0, 0.2), rng.range(0.0, 0.2)),
                ]
            })
            .collect();
        let index = SurfaceDistance::new(tris.clone()).unwrap();
        for _ in 0..200 {
            let p = Point3::new(
                rng.range(-2.0, 2.0),
                rng.range(-2.0, 2.0),
                rng.range(-2.0, 2.0),
            );
            let brute = tris
                .iter()
                .map(|t| (closest_on_triangle(&p, t) - p).norm())
                .fold(f64::INFINITY, f64::min);
            assert!((index.distance(&p) - brute).abs() < 1e-12);
        }
    }

    #[test]
    fn empty_mesh_is_an_error() {
        assert!(evaluate(
            &Mesh::default(),
            &square(0.0),
            &Similarity3::identity(),
            0.01,
            100
        )
        .is_err());
    }
}
