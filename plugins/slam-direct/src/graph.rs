//! The pose graph: keyframe poses as similarities, constraints between them from
//! keyframe-to-keyframe Sim(3) alignment, optimised by Gauss-Newton with the first keyframe
//! held fixed (it fixes the map's frame and scale).
use remar_core::{
    lie::Sim3,
    nalgebra::{DMatrix, DVector, SMatrix},
};

/// A measured `a_from_b` with its information (in the chart of a left perturbation).
#[derive(Clone, Debug)]
pub struct Constraint {
    pub a: usize,
    pub b: usize,
    pub a_from_b: Sim3,
    pub information: SMatrix<f64, 7, 7>,
    /// True for a loop closure found by mutual alignment, false for a parent link.
    pub loop_closure: bool,
}

/// The chart of `estimate · measured⁻¹`: zero when the poses agree with the constraint.
fn residual(poses: &[Sim3], c: &Constraint) -> [f64; 7] {
    let estimate = poses[c.a].inverse() * poses[c.b];
    (estimate * c.a_from_b.inverse()).to_chart()
}

fn cost(poses: &[Sim3], constraints: &[Constraint]) -> f64 {
    constraints
        .iter()
        .map(|c| {
            let r = SMatrix::<f64, 7, 1>::from_column_slice(&residual(poses, c));
            (r.transpose() * c.information * r)[(0, 0)]
        })
        .sum()
}

/// Optimises `world_from_keyframe` for every keyframe but the first; returns the cost
/// before and after.
pub fn optimise(poses: &mut [Sim3], constraints: &[Constraint], iterations: usize) -> (f64, f64) {
    let start = cost(poses, constraints);
    let n = poses.len();
    if n < 2 || constraints.is_empty() {
        return (start, start);
    }
    let unknowns = 7 * (n - 1);
    let mut current = start;
    let mut lambda = 1e-6;
    for _ in 0..iterations {
        let mut h = DMatrix::<f64>::zeros(unknowns, unknowns);
        let mut g = DVector::<f64>::zeros(unknowns);
        for c in constraints {
            let r0 = SMatrix::<f64, 7, 1>::from_column_slice(&residual(poses, c));
            let mut jacobians: Vec<(usize, SMatrix<f64, 7, 7>)> = Vec::new();
            for node in [c.a, c.b] {
                if node == 0 {
                    continue;
                }
                let mut j = SMatrix::<f64, 7, 7>::zeros();
                for d in 0..7 {
                    let mut delta = [0.0; 7];
                    let eps = 1e-6;
                    delta[d] = eps;
                    let mut moved = poses.to_vec();
                    moved[node] = Sim3::from_chart(&delta) * poses[node];
                    let plus = residual(&moved, c);
                    delta[d] = -eps;
                    moved[node] = Sim3::from_chart(&delta) * poses[node];
                    let minus = residual(&moved, c);
                    for row in 0..7 {
                        j[(row, d)] = (plus[row] - minus[row]) / (2.0 * eps);
                    }
                }
                jacobians.push((node, j));
            }
            for (node_a, ja) in &jacobians {
                let oa = 7 * (node_a - 1);
                let ga = ja.transpose() * c.information * r0;
                for row in 0..7 {
                    g[oa + row] += ga[row];
                }
                for (node_b, jb) in &jacobians {
                    let ob = 7 * (node_b - 1);
                    let block = ja.transpose() * c.information * jb;
                    for row in 0..7 {
                        for col in 0..7 {
                            h[(oa + row, ob + col)] += block[(row, col)];
                        }
                    }
                }
            }
        }
        let mut improved = false;
        for _ in 0..5 {
            let mut damped = h.clone();
            for d in 0..unknowns {
                damped[(d, d)] += lambda * (1.0 + h[(d, d)]);
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let mut candidate = poses.to_vec();
            for node in 1..n {
                let delta: [f64; 7] = std::array::from_fn(|d| step[7 * (node - 1) + d]);
                candidate[node] = Sim3::from_chart(&delta) * poses[node];
            }
            let next = cost(&candidate, constraints);
            if next < current {
                poses.copy_from_slice(&candidate);
                let relative = (current - next) / current.max(1e-300);
                current = next;
                lambda = (lambda * 0.3).max(1e-9);
                improved = relative > 1e-6;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (start, current)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(a: usize, b: usize, a_from_b: Sim3) -> Constraint {
        Constraint {
            a,
            b,
            a_from_b,
            information: SMatrix::identity(),
            loop_closure: false,
        }
    }

    #[test]
    fn a_loop_closure_spreads_the_drift_over_the_chain() {
        // Four keyframes on a square; the links say "move 1 and turn 90°" but the chain
        // was integrated with scale drift; the loop edge 3→0 pulls it back.
        let step = Sim3::from_chart(&[1.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2, 0.0]);
        let mut truth = vec![Sim3::identity()];
        for i in 1..4 {
            truth.push(truth[i - 1] * step);
        }
        let drifted_step = Sim3 { scale: 1.1, ..step };
        let mut poses = vec![Sim3::identity()];
        for i in 1..4 {
            poses.push(poses[i - 1] * drifted_step);
        }
        let mut constraints: Vec<Constraint> = (1..4).map(|i| link(i - 1, i, step)).collect();
        constraints.push(link(3, 0, step));
        let (before, after) = optimise(&mut poses, &constraints, 20);
        assert!(after < 1e-10 * before.max(1.0), "{before} → {after}");
        for (p, t) in poses.iter().zip(&truth) {
            assert!((p.translation - t.translation).norm() < 1e-5);
            assert!((p.scale - t.scale).abs() < 1e-5);
        }
    }
}
