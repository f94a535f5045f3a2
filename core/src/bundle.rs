//! Bundle adjustment: Levenberg–Marquardt over keyframe poses and point positions with a
//! Huber kernel, the point blocks eliminated by the Schur complement so that only the
//! (small, dense) reduced camera system is factorised — the sparse structure PTAM's and
//! every later BA exploit. Fixed keyframes hold the gauge.
use crate::{
    lie,
    nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Matrix6x3, Point2, Vector3, Vector6},
    Camera,
};

/// One measurement of a point in a keyframe.
#[derive(Clone, Copy, Debug)]
pub struct Measurement {
    pub keyframe: usize,
    pub point: usize,
    pub pixel: Point2<f64>,
    /// Standard deviation in pixels (2^level for a pyramid level).
    pub sigma: f64,
}

pub struct Problem<'a> {
    pub camera: &'a Camera,
    pub camera_from_world: Vec<Isometry3<f64>>,
    pub fixed: Vec<bool>,
    pub points: Vec<Vector3<f64>>,
    pub measurements: Vec<Measurement>,
}

#[derive(Clone, Copy, Debug, Default)]
pub struct Summary {
    pub iterations: usize,
    pub initial_cost: f64,
    pub final_cost: f64,
}

/// Huber threshold on the normalised residual (σ units).
const HUBER: f64 = 2.0;

/// The weight of a residual `normalised` σ long under the kernel.
pub fn huber_weight(normalised: f64) -> f64 {
    if normalised <= HUBER {
        1.0
    } else {
        HUBER / normalised
    }
}

fn huber_cost(normalised: f64) -> f64 {
    if normalised <= HUBER {
        0.5 * normalised * normalised
    } else {
        HUBER * (normalised - 0.5 * HUBER)
    }
}

impl Problem<'_> {
    fn cost(&self, poses: &[Isometry3<f64>], points: &[Vector3<f64>]) -> f64 {
        self.measurements
            .iter()
            .map(|m| {
                match lie::project(self.camera, &poses[m.keyframe], &points[m.point]) {
                    Some(p) => huber_cost((m.pixel - p.pixel).norm() / m.sigma),
                    // Behind the camera: as bad as a far outlier.
                    None => huber_cost(1e3),
                }
            })
            .sum()
    }

    /// Runs up to `iterations` LM steps; poses and points are updated in place.
    pub fn solve(&mut self, iterations: usize) -> Summary {
        let free: Vec<Option<usize>> = {
            let mut next = 0;
            self.fixed
                .iter()
                .map(|&fixed| {
                    (!fixed).then(|| {
                        next += 1;
                        next - 1
                    })
                })
                .collect()
        };
        let free_count = free.iter().flatten().count();
        let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); self.points.len()];
        for (k, m) in self.measurements.iter().enumerate() {
            by_point[m.point].push(k);
        }
        let mut lambda = 1e-3;
        let mut cost = self.cost(&self.camera_from_world, &self.points);
        let mut summary = Summary {
            initial_cost: cost,
            final_cost: cost,
            iterations: 0,
        };
        for _ in 0..iterations {
            summary.iterations += 1;
            // Blocks of the normal equations.
            let mut u = vec![crate::nalgebra::Matrix6::<f64>::zeros(); free_count];
            let mut g_c = vec![Vector6::<f64>::zeros(); free_count];
            let mut v = vec![Matrix3::<f64>::zeros(); self.points.len()];
            let mut g_p = vec![Vector3::<f64>::zeros(); self.points.len()];
            let mut w = vec![Matrix6x3::<f64>::zeros(); self.measurements.len()];
            for (k, m) in self.measurements.iter().enumerate() {
                let Some(p) = lie::project(
                    self.camera,
                    &self.camera_from_world[m.keyframe],
                    &self.points[m.point],
                ) else {
                    continue;
                };
                let residual = m.pixel - p.pixel;
                let weight = huber_weight(residual.norm() / m.sigma) / (m.sigma * m.sigma);
                let jp = p.d_pixel_d_point;
                v[m.point] += jp.transpose() * jp * weight;
                g_p[m.point] += jp.transpose() * residual * weight;
                if let Some(c) = free[m.keyframe] {
                    let jc = p.d_pixel_d_pose;
                    u[c] += jc.transpose() * jc * weight;
                    g_c[c] += jc.transpose() * residual * weight;
                    w[k] = jc.transpose() * jp * weight;
                }
            }
            // Damped point blocks, inverted once.
            let v_inverse: Vec<Matrix3<f64>> = v
                .iter()
                .map(|block| {
                    let mut damped = *block;
                    for d in 0..3 {
                        damped[(d, d)] += lambda * block[(d, d)].max(1e-9);
                    }
                    damped.try_inverse().unwrap_or_else(Matrix3::zeros)
                })
                .collect();
            let n = 6 * free_count;
            let mut s = DMatrix::<f64>::zeros(n, n);
            let mut b = DVector::<f64>::zeros(n);
            for (c, block) in u.iter().enumerate() {
                let mut damped = *block;
                for d in 0..6 {
                    damped[(d, d)] += lambda * block[(d, d)].max(1e-9);
                }
                s.view_mut((6 * c, 6 * c), (6, 6)).add_assign(&damped);
                b.rows_mut(6 * c, 6).add_assign(&g_c[c]);
            }
            for (point, list) in by_point.iter().enumerate() {
                let vi = v_inverse[point];
                for &k1 in list {
                    let Some(c1) = free[self.measurements[k1].keyframe] else {
                        continue;
                    };
                    let w1_vi = w[k1] * vi;
                    b.rows_mut(6 * c1, 6).add_assign(&(-(w1_vi * g_p[point])));
                    for &k2 in list {
                        let Some(c2) = free[self.measurements[k2].keyframe] else {
                            continue;
                        };
                        s.view_mut((6 * c1, 6 * c2), (6, 6))
                            .add_assign(&(-(w1_vi * w[k2].transpose())));
                    }
                }
            }
            let delta_c = if n == 0 {
                DVector::zeros(0)
            } else {
                match s.cholesky() {
                    Some(ch) => ch.solve(&b),
                    None => {
                        lambda *= 10.0;
                        continue;
                    }
                }
            };
            let mut poses = self.camera_from_world.clone();
            for (keyframe, slot) in free.iter().enumerate() {
                if let Some(c) = slot {
                    let step = Vector6::from_iterator(delta_c.rows(6 * c, 6).iter().copied());
                    poses[keyframe] = lie::exp(&step) * poses[keyframe];
                }
            }
            let mut points = self.points.clone();
            for (point, list) in by_point.iter().enumerate() {
                let mut rhs = g_p[point];
                for &k in list {
                    if let Some(c) = free[self.measurements[k].keyframe] {
                        let step = Vector6::from_iterator(delta_c.rows(6 * c, 6).iter().copied());
                        rhs -= w[k].transpose() * step;
                    }
                }
                points[point] += v_inverse[point] * rhs;
            }
            let new_cost = self.cost(&poses, &points);
            if new_cost.is_finite() && new_cost < cost {
                let converged = (cost - new_cost) < 1e-6 * cost;
                self.camera_from_world = poses;
                self.points = points;
                cost = new_cost;
                lambda = (lambda * 0.3).max(1e-7);
                if converged {
                    break;
                }
            } else {
                lambda *= 10.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
        summary.final_cost = cost;
        summary
    }

    /// RMS reprojection error of the measurements in front of their camera (pixels).
    pub fn rms_px(&self) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for m in &self.measurements {
            if let Some(p) = lie::project(
                self.camera,
                &self.camera_from_world[m.keyframe],
                &self.points[m.point],
            ) {
                sum += (m.pixel - p.pixel).norm_squared();
                n += 1;
            }
        }
        if n == 0 {
            0.0
        } else {
            (sum / n as f64).sqrt()
        }
    }

    /// Measurements whose residual exceeds `max_sigmas` standard deviations (or that fall
    /// behind their camera) after solving.
    pub fn outliers(&self, max_sigmas: f64) -> Vec<usize> {
        self.measurements
            .iter()
            .enumerate()
            .filter(|(_, m)| {
                lie::project(
                    self.camera,
                    &self.camera_from_world[m.keyframe],
                    &self.points[m.point],
                )
                .is_none_or(|p| (m.pixel - p.pixel).norm() / m.sigma > max_sigmas)
            })
            .map(|(k, _)| k)
            .collect()
    }
}

trait AddAssign<T> {
    fn add_assign(&mut self, other: &T);
}

impl<R, C, S, T> AddAssign<T> for crate::nalgebra::Matrix<f64, R, C, S>
where
    R: crate::nalgebra::Dim,
    C: crate::nalgebra::Dim,
    S: crate::nalgebra::StorageMut<f64, R, C>,
    T: std::ops::Index<(usize, usize), Output = f64>,
{
    fn add_assign(&mut self, other: &T) {
        let (rows, cols) = self.shape();
        for r in 0..rows {
            for c in 0..cols {
                self[(r, c)] += other[(r, c)];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{camera::Pinhole, rng::Pcg32};

    #[test]
    fn recovers_perturbed_poses_and_points_of_a_synthetic_scene() {
        let camera = Camera::pinhole(640, 480, Pinhole::ideal(500.0, 500.0, 319.5, 239.5));
        let mut rng = Pcg32::new(7, 0);
        let truth_points: Vec<Vector3<f64>> = (0..150)
            .map(|_| {
                Vector3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-0.7, 0.7),
                    rng.range(3.0, 5.0),
                )
            })
            .collect();
        let truth_poses: Vec<Isometry3<f64>> = (0..5)
            .map(|k| {
                Isometry3::new(
                    Vector3::new(-0.1 * k as f64, 0.02 * k as f64, 0.0),
                    Vector3::new(0.0, 0.02 * k as f64, 0.0),
                )
            })
            .collect();
        let mut measurements = Vec::new();
        for (c, pose) in truth_poses.iter().enumerate() {
            for (p, point) in truth_points.iter().enumerate() {
                let pixel = camera
                    .project(&(pose * crate::nalgebra::Point3::from(*point)).coords)
                    .unwrap();
                measurements.push(Measurement {
                    keyframe: c,
                    point: p,
                    pixel,
                    sigma: 1.0,
                });
            }
        }
        // One gross outlier the kernel must absorb.
        measurements[10].pixel.x += 40.0;
        let mut problem = Problem {
            camera: &camera,
            camera_from_world: truth_poses
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    if k < 2 {
                        *p
                    } else {
                        lie::exp(&Vector6::new(0.01, -0.01, 0.02, 0.005, 0.003, -0.004)) * p
                    }
                })
                .collect(),
            fixed: vec![true, true, false, false, false],
            points: truth_points
                .iter()
                .map(|p| {
                    p + Vector3::new(
                        rng.range(-0.02, 0.02),
                        rng.range(-0.02, 0.02),
                        rng.range(-0.05, 0.05),
                    )
                })
                .collect(),
            measurements,
        };
        let summary = problem.solve(30);
        assert!(
            summary.final_cost < summary.initial_cost * 0.05,
            "{summary:?}"
        );
        // As the mapper does: the outlier found, dropped, and the problem solved again.
        let outliers = problem.outliers(3.0);
        assert_eq!(outliers, vec![10]);
        problem.measurements.remove(10);
        let summary = problem.solve(30);
        assert!(summary.final_cost < 1e-6, "{summary:?}");
        for (estimate, truth) in problem.camera_from_world.iter().zip(&truth_poses) {
            let error = (estimate.translation.vector - truth.translation.vector).norm();
            assert!(error < 1e-6, "{error} {summary:?}");
        }
    }
}
