//! Direct image alignment: a keyframe's semi-dense points warped into another image and
//! the pose found that minimises the variance-normalised photometric error with Huber
//! weights, coarse to fine (Levenberg-Marquardt on a left perturbation). On SE(3) it
//! tracks frames; on Sim(3), with the depth residual added, it aligns keyframe to
//! keyframe so that scale drift shows.
use remar_core::{
    lie::Sim3,
    nalgebra::{SMatrix, SVector, Vector3},
};

use crate::{
    frame::{DirectFrame, Level},
    keyframe::{LevelDepth, RefPoint},
    options::Options,
};

type Matrix7 = SMatrix<f64, 7, 7>;
type Vector7 = SVector<f64, 7>;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Rotation and translation: frames against their keyframe.
    Rigid,
    /// Rotation, translation and scale, with the depth residual: keyframe to keyframe.
    Similarity,
}

#[derive(Clone, Debug)]
pub struct Alignment {
    pub target_from_source: Sim3,
    /// Gauss-Newton Hessian at the solution on the finest level (information of the
    /// estimate, in the chart `[t; w; ln s]`).
    pub hessian: Matrix7,
    /// Share of the points inside the target image whose residual fits (inside Huber).
    pub good_share: f64,
    /// Share of the source points that land inside the target image.
    pub usage: f64,
    /// Mean absolute photometric residual of the fitting points (grey levels).
    pub residual: f64,
}

/// The normal equations' upper triangle, row by row, added to per residual: a 7×7 outer
/// product per point would be most of the tracker's time.
#[derive(Clone, Copy)]
struct Normal {
    upper: [f64; 28],
}

impl Default for Normal {
    fn default() -> Self {
        Normal { upper: [0.0; 28] }
    }
}

impl Normal {
    /// Adds `w · j jᵀ` over the first `DOF` parameters (the rest stay zero): rigid tracking
    /// leaves out the scale's row, a quarter of the work.
    #[inline]
    fn add<const DOF: usize>(&mut self, j: &[f64; 7], w: f64) {
        // Index loops: with constant bounds they unroll into straight-line code.
        let mut k = 0;
        #[allow(clippy::needless_range_loop)]
        for r in 0..7 {
            let jr = j[r] * w;
            for c in r..7 {
                if r < DOF && c < DOF {
                    self.upper[k] += jr * j[c];
                }
                k += 1;
            }
        }
    }

    fn matrix(&self) -> Matrix7 {
        let mut m = Matrix7::zeros();
        let mut k = 0;
        for r in 0..7 {
            for c in r..7 {
                m[(r, c)] = self.upper[k];
                m[(c, r)] = self.upper[k];
                k += 1;
            }
        }
        m
    }
}

/// One residual's linearisation: its derivative by the warped point (`a`), the warped point
/// `y`, its weight and its value. Kept from the evaluation of a step, so that the normal
/// equations are formed only for a step that is accepted (LSD-SLAM buffers its warped points
/// alike): on the synthetic default a third of the steps on the finer levels are not.
#[derive(Clone, Copy)]
struct Term {
    a: Vector3<f64>,
    y: Vector3<f64>,
    weight: f64,
    residual: f64,
}

/// The residuals of the points at one pose.
#[derive(Default)]
struct Evaluated {
    terms: Vec<Term>,
    error: f64,
    good: usize,
    inside: usize,
    residual_sum: f64,
}

impl Evaluated {
    fn mean_error(&self) -> f64 {
        if self.terms.is_empty() {
            f64::INFINITY
        } else {
            self.error / self.terms.len() as f64
        }
    }

    /// The Gauss-Newton normal equations over the first `DOF` parameters: matrix and
    /// gradient.
    fn normal_equations<const DOF: usize>(&self) -> (Normal, Vector7) {
        let mut normal = Normal::default();
        let mut gradient = Vector7::zeros();
        for term in &self.terms {
            let j = chain(&term.a, &term.y);
            normal.add::<DOF>(&j, term.weight);
            for (g, jk) in gradient.iter_mut().zip(j).take(DOF) {
                *g += jk * term.weight * term.residual;
            }
        }
        (normal, gradient)
    }
}

/// A residual `r` of variance `var` under a Huber threshold `k` on `r/σ`: its weight, and
/// its contribution `weight · (r/σ)²` to the error. Inside the threshold (most residuals)
/// this takes one division and no square root.
#[inline]
fn huber(r: f64, var: f64, k: f64) -> (f64, f64, bool) {
    let squared = r * r / var;
    if squared <= k * k {
        (1.0, squared, true)
    } else {
        let weight = k / squared.sqrt();
        (weight, weight * squared, false)
    }
}

/// `a · ∂Y/∂δ` for a left perturbation `δ = [v; w; σ]` of the similarity: `[a, Y × a, a·Y]`.
#[inline]
fn chain(a: &Vector3<f64>, y: &Vector3<f64>) -> [f64; 7] {
    let r = y.cross(a);
    [a.x, a.y, a.z, r.x, r.y, r.z, a.dot(y)]
}

/// Warps `points` by `pose` into `target` (and its depth, for the depth residual), writing
/// their residuals to `out` (its buffer reused).
fn evaluate(
    points: &[RefPoint],
    target: &Level,
    target_depth: Option<&LevelDepth>,
    pose: &Sim3,
    options: &Options,
    out: &mut Evaluated,
) {
    let mut terms = std::mem::take(&mut out.terms);
    terms.clear();
    *out = Evaluated {
        terms,
        ..Evaluated::default()
    };
    let k = target.intrinsics;
    let noise = 2.0 * options.image_noise_var;
    let rotation = pose.rotation.to_rotation_matrix();
    let scale = pose.scale;
    for point in points {
        let y = rotation * point.position * scale + pose.translation;
        if y.z <= 1e-6 {
            continue;
        }
        let inv_z = 1.0 / y.z;
        let (u, v) = (k.fx * y.x * inv_z + k.cx, k.fy * y.y * inv_z + k.cy);
        let Some([intensity, gx, gy]) = target.sample(u, v) else {
            continue;
        };
        out.inside += 1;
        let (gx, gy) = (f64::from(gx), f64::from(gy));
        // ∂I/∂Y through the projection.
        let d_intensity = Vector3::new(
            gx * k.fx * inv_z,
            gy * k.fy * inv_z,
            -(gx * k.fx * y.x + gy * k.fy * y.y) * inv_z * inv_z,
        );
        let residual = f64::from(intensity - point.intensity);
        // ∂Y/∂d for the source inverse depth d: −(Y − t)/d.
        let d_y_d_idepth = (pose.translation - y) * (1.0 / f64::from(point.idepth));
        let d_residual_d_idepth = d_intensity.dot(&d_y_d_idepth);
        let var = noise + d_residual_d_idepth * d_residual_d_idepth * f64::from(point.var);
        let (weight, error, fits) = huber(residual, var, options.huber);
        if fits {
            out.good += 1;
            out.residual_sum += residual.abs();
        }
        out.terms.push(Term {
            a: d_intensity,
            y,
            weight: weight / var,
            residual,
        });
        out.error += error;
        let Some(depth) = target_depth else {
            continue;
        };
        let (ix, iy) = (u.round() as usize, v.round() as usize);
        let index = iy * depth.width + ix;
        let target_idepth = depth.idepth.get(index).copied().unwrap_or(0.0);
        if target_idepth <= 0.0 {
            continue;
        }
        let depth_residual = inv_z - f64::from(target_idepth);
        let d_inv_z_d_y = Vector3::new(0.0, 0.0, -inv_z * inv_z);
        let d_inv_z_d_idepth = d_inv_z_d_y.dot(&d_y_d_idepth);
        let depth_var = f64::from(depth.var[index])
            + d_inv_z_d_idepth * d_inv_z_d_idepth * f64::from(point.var);
        let (depth_weight, depth_error, _) = huber(depth_residual, depth_var, options.huber);
        out.terms.push(Term {
            a: d_inv_z_d_y,
            y,
            weight: depth_weight / depth_var,
            residual: depth_residual,
        });
        out.error += depth_error;
    }
}

/// Aligns `source` points (per level) into `target`, starting from `initial`
/// (`target_from_source`). `target_depth` is needed for [`Mode::Similarity`].
pub fn align(
    source: &[LevelDepth],
    target: &DirectFrame,
    target_depth: Option<&[LevelDepth]>,
    initial: Sim3,
    mode: Mode,
    finest: usize,
    options: &Options,
) -> Option<Alignment> {
    let coarsest = options
        .track_coarsest_level
        .min(source.len().saturating_sub(1))
        .min(target.levels.len().saturating_sub(1));
    let mut pose = initial;
    let normal_equations = |evaluated: &Evaluated| match mode {
        // No scale: its row, column and gradient entry stay zero.
        Mode::Rigid => evaluated.normal_equations::<6>(),
        Mode::Similarity => evaluated.normal_equations::<7>(),
    };
    let (mut current, mut next) = (Evaluated::default(), Evaluated::default());
    // The points of the last level aligned.
    let mut total = None;
    for level in (finest..=coarsest).rev() {
        let points = &source[level].points;
        if points.len() < 10 {
            continue;
        }
        let image = &target.levels[level];
        let depth = match mode {
            Mode::Rigid => None,
            Mode::Similarity => target_depth.and_then(|d| d.get(level)),
        };
        evaluate(points, image, depth, &pose, options, &mut current);
        let mut error = current.mean_error();
        let mut lambda = 0.0f64;
        // The normal equations at `current`, formed when a step is to be taken from it.
        let mut system: Option<(Normal, Vector7)> = None;
        for _ in 0..options.track_iterations {
            if current.terms.len() < 6 {
                break;
            }
            let (normal, g) = *system.get_or_insert_with(|| normal_equations(&current));
            let mut h = normal.matrix();
            for d in 0..7 {
                h[(d, d)] *= 1.0 + lambda;
            }
            if mode == Mode::Rigid {
                // Its zero scale row and column would make the matrix singular; the step
                // solves to zero there.
                h[(6, 6)] = 1.0;
            }
            let Some(step) = h.cholesky().map(|c| c.solve(&(-g))) else {
                break;
            };
            let delta: [f64; 7] = std::array::from_fn(|i| step[i]);
            let candidate = Sim3::from_chart(&delta) * pose;
            evaluate(points, image, depth, &candidate, options, &mut next);
            let next_error = next.mean_error();
            if next_error < error {
                let improvement = next_error / error;
                pose = candidate;
                std::mem::swap(&mut current, &mut next);
                system = None;
                error = next_error;
                lambda = if lambda <= 0.0 { 0.0 } else { lambda * 0.5 };
                if improvement > options.track_convergence || step.norm() < 1e-8 {
                    break;
                }
            } else {
                if step.norm_squared() <= options.track_min_step_sq {
                    break;
                }
                lambda = if lambda <= 0.0 { 0.2 } else { lambda * 2.0 };
            }
        }
        total = Some(points.len());
    }
    let total = total?;
    if current.inside == 0 || !pose.is_finite() {
        return None;
    }
    let (normal, _) = normal_equations(&current);
    Some(Alignment {
        target_from_source: pose,
        hessian: normal.matrix(),
        good_share: current.good as f64 / current.inside as f64,
        usage: current.inside as f64 / total as f64,
        residual: if current.good > 0 {
            current.residual_sum / current.good as f64
        } else {
            f64::INFINITY
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        depth::{DepthMap, DepthPixel},
        keyframe::Keyframe,
    };
    use remar_core::{
        nalgebra::Isometry3,
        synthetic::{SyntheticOptions, SyntheticSequence},
    };

    /// A keyframe with the true inverse depth (σ 1 %) on its gradient pixels.
    fn true_keyframe(sequence: &SyntheticSequence, index: usize, options: &Options) -> Keyframe {
        let frame = sequence.render(index);
        let truth = frame.depth.clone().into_option().unwrap();
        let direct = DirectFrame::new(index as u64, 0.0, frame.image, &sequence.camera);
        let mut depth = DepthMap::random(direct.finest(), options);
        for (p, &z) in depth.pixels.iter_mut().zip(truth.data()) {
            if p.valid && z > 0.0 {
                let d = 1.0 / z;
                *p = DepthPixel {
                    idepth: d,
                    smoothed: d,
                    var: (0.01 * d) * (0.01 * d),
                    observations: 5,
                    ..*p
                };
            } else {
                *p = DepthPixel::default();
            }
        }
        Keyframe::new(
            direct,
            depth,
            Sim3::from_isometry(&sequence.world_from_camera[index]),
            None,
            0,
        )
    }

    #[test]
    fn tracking_against_true_depth_finds_the_true_motion() {
        let sequence = SyntheticSequence::new(SyntheticOptions {
            frames: 31,
            ..Default::default()
        })
        .unwrap();
        let options = Options::default();
        let keyframe = true_keyframe(&sequence, 0, &options);
        let mut frame_from_keyframe = Isometry3::identity();
        for i in [3, 6, 9, 12, 15] {
            let frame = DirectFrame::new(i as u64, 0.0, sequence.render(i).image, &sequence.camera);
            let a = align(
                &keyframe.levels,
                &frame,
                None,
                Sim3::from_isometry(&frame_from_keyframe),
                Mode::Rigid,
                1,
                &options,
            )
            .unwrap();
            frame_from_keyframe = a.target_from_source.to_isometry();
            let truth = sequence.world_from_camera[i].inverse() * sequence.world_from_camera[0];
            let error = truth.inverse() * frame_from_keyframe;
            let (dt, dr) = (
                error.translation.vector.norm(),
                error.rotation.angle().to_degrees(),
            );
            eprintln!("frame {i}: fits {:.2}, translation error {dt:.4} m, rotation error {dr:.3}°, true motion {:.3} m", a.good_share, truth.translation.vector.norm());
            assert!(dt < 0.003 && dr < 0.1, "frame {i}: {dt} m, {dr}°");
        }
    }
}
