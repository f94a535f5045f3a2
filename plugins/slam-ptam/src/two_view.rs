//! Relative pose of two views from matched normalised coordinates: a homography (DLT,
//! decomposed after Faugeras & Lustman 1988) and an essential matrix (five-point), each
//! by RANSAC and refined on its inliers (LO-RANSAC); the model that
//! explains the matches better gives the pose, and the pose with the most points
//! triangulated in front of both cameras at a small reprojection error wins.
use remar_core::{
    nalgebra::{
        DMatrix, Isometry3, Matrix3, Matrix5, Point3, Rotation3, Translation3, Vector2, Vector3,
        Vector5,
    },
    rng::Pcg32,
};

use crate::five_point;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Model {
    Homography,
    Essential,
}

/// A relative pose chosen from two views.
#[derive(Clone, Debug)]
pub struct TwoViewPose {
    pub model: Model,
    /// Camera 2 from camera 1, translation of unit length.
    pub camera2_from_camera1: Isometry3<f64>,
    /// Triangulated points in camera 1, for the matches that passed, by match index.
    pub points: Vec<(usize, Point3<f64>)>,
    pub median_parallax_deg: f64,
    /// Inlier counts of the two models, for the report.
    pub homography_inliers: usize,
    pub essential_inliers: usize,
}

pub struct TwoViewOptions {
    /// Inlier threshold in normalised units (pixels / focal length).
    pub threshold: f64,
    pub iterations: usize,
    pub seed: u64,
}

fn homogeneous(q: &Vector2<f64>) -> Vector3<f64> {
    Vector3::new(q.x, q.y, 1.0)
}

/// Squared Sampson distance of a match to the epipolar constraint `q2ᵀ E q1 = 0`.
fn sampson(e: &Matrix3<f64>, q1: &Vector2<f64>, q2: &Vector2<f64>) -> f64 {
    let (a, b) = (homogeneous(q1), homogeneous(q2));
    let e_a = e * a;
    let et_b = e.transpose() * b;
    let value = b.dot(&e_a);
    let denominator = e_a.x.powi(2) + e_a.y.powi(2) + et_b.x.powi(2) + et_b.y.powi(2);
    if denominator <= 0.0 {
        return f64::INFINITY;
    }
    value * value / denominator
}

/// Squared transfer error of `q_from` mapped by `H` against `q_to`.
fn transfer_one(h: &Matrix3<f64>, q_from: &Vector2<f64>, q_to: &Vector2<f64>) -> f64 {
    let p = h * homogeneous(q_from);
    if p.z.abs() < 1e-12 {
        return f64::INFINITY;
    }
    (Vector2::new(p.x / p.z, p.y / p.z) - q_to).norm_squared()
}

/// The DLT homography through four or more matches (least squares above four).
pub fn homography(q1: &[Vector2<f64>], q2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = q1.len();
    let mut a = DMatrix::<f64>::zeros((2 * n).max(9), 9);
    for k in 0..n {
        let (x, y) = (q1[k].x, q1[k].y);
        let (u, v) = (q2[k].x, q2[k].y);
        let rows = [
            [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u],
            [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v],
        ];
        for (r, row) in rows.iter().enumerate() {
            for (c, value) in row.iter().enumerate() {
                a[(2 * k + r, c)] = *value;
            }
        }
    }
    let svd = remar_core::geometry::bounded_svd(a, false, true)?;
    let v_t = svd.v_t?;
    let smallest = (0..svd.singular_values.len())
        .min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]))?;
    let h = Matrix3::from_fn(|r, c| v_t[(smallest, 3 * r + c)]);
    (h.norm() > 0.0 && h.iter().all(|v| v.is_finite())).then_some(h)
}

/// The up-to-eight motions `(R, t)` with `x2 = R x1 + t` a homography of a plane allows.
pub fn decompose_homography(h: &Matrix3<f64>) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Vec::new();
    };
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let u = Matrix3::from_columns(&[u.column(order[0]), u.column(order[1]), u.column(order[2])]);
    let v = Matrix3::from_columns(&[
        v_t.row(order[0]).transpose(),
        v_t.row(order[1]).transpose(),
        v_t.row(order[2]).transpose(),
    ]);
    let d1 = svd.singular_values[order[0]];
    let d2 = svd.singular_values[order[1]];
    let d3 = svd.singular_values[order[2]];
    if d1 / d2 < 1.00001 || d2 / d3 < 1.00001 {
        return Vec::new();
    }
    let s = u.determinant() * v.determinant();
    let aux1 = ((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3)).sqrt();
    let aux3 = ((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3)).sqrt();
    let x1 = [aux1, aux1, -aux1, -aux1];
    let x3 = [aux3, -aux3, aux3, -aux3];
    let mut motions = Vec::new();
    // d' = +d2.
    let sin_theta = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt() / ((d1 + d3) * d2);
    let cos_theta = (d2 * d2 + d1 * d3) / ((d1 + d3) * d2);
    let signs = [1.0, -1.0, -1.0, 1.0];
    for i in 0..4 {
        let st = sin_theta * signs[i];
        let rp = Matrix3::new(cos_theta, 0.0, -st, 0.0, 1.0, 0.0, st, 0.0, cos_theta);
        let r = u * rp * v.transpose() * s;
        let tp = Vector3::new(x1[i], 0.0, -x3[i]) * (d1 - d3);
        motions.push((r, u * tp));
    }
    // d' = −d2.
    let sin_phi = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt() / ((d1 - d3) * d2);
    let cos_phi = (d1 * d3 - d2 * d2) / ((d1 - d3) * d2);
    for i in 0..4 {
        let sp = sin_phi * signs[i];
        let rp = Matrix3::new(cos_phi, 0.0, sp, 0.0, -1.0, 0.0, sp, 0.0, -cos_phi);
        let r = u * rp * v.transpose() * s;
        let tp = Vector3::new(x1[i], 0.0, x3[i]) * (d1 + d3);
        motions.push((r, u * tp));
    }
    motions
}

/// Signed Sampson distance of a match to `q2ᵀ E q1 = 0` (its square is [`sampson`]).
fn signed_sampson(e: &Matrix3<f64>, q1: &Vector2<f64>, q2: &Vector2<f64>) -> f64 {
    let (a, b) = (homogeneous(q1), homogeneous(q2));
    let e_a = e * a;
    let et_b = e.transpose() * b;
    let denominator = e_a.x.powi(2) + e_a.y.powi(2) + et_b.x.powi(2) + et_b.y.powi(2);
    if denominator <= 0.0 {
        return 0.0;
    }
    b.dot(&e_a) / denominator.sqrt()
}

/// The essential matrix of motion (`r`, `t`) moved by `delta`: a turn of `delta[0..3]`
/// (radians, applied after `r`) and a step of `t` on the unit sphere along `basis`.
fn moved_essential(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    basis: &[Vector3<f64>; 2],
    delta: &Vector5<f64>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let turn = Rotation3::new(Vector3::new(delta[0], delta[1], delta[2]));
    let r = turn.matrix() * r;
    let t = (t + basis[0] * delta[3] + basis[1] * delta[4]).normalize();
    (r, t)
}

/// Refines an essential matrix on its inliers: Levenberg–Marquardt over the five degrees
/// of freedom of the motion (rotation, direction of translation) on their Sampson
/// distances, Huber-weighted at `threshold`. A RANSAC minimal sample fits five matches
/// exactly and the rest only roughly; fitted to all inliers, the motion triangulates them
/// consistently, which is what the choice between the four motions then tests (local
/// optimisation, as LO-RANSAC and COLMAP's two-view geometry do).
fn refine_essential(
    e: &Matrix3<f64>,
    q1: &[Vector2<f64>],
    q2: &[Vector2<f64>],
    inliers: &[usize],
    threshold: f64,
) -> Matrix3<f64> {
    let Some(&(mut r, mut t)) = decompose_essential(e).first() else {
        return *e;
    };
    let cost = |e: &Matrix3<f64>| -> f64 {
        inliers
            .iter()
            .map(|&i| {
                let d = signed_sampson(e, &q1[i], &q2[i]).abs();
                if d <= threshold {
                    0.5 * d * d
                } else {
                    threshold * (d - 0.5 * threshold)
                }
            })
            .sum()
    };
    let essential = |r: &Matrix3<f64>, t: &Vector3<f64>| remar_core::lie::hat(t) * r;
    let mut current = cost(&essential(&r, &t));
    let mut damping = 1e-3;
    const STEP: f64 = 1e-7;
    for _ in 0..20 {
        // A basis of the tangent plane of the unit sphere at t.
        let helper = if t.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let b0 = t.cross(&helper).normalize();
        let basis = [b0, t.cross(&b0)];
        // The matrix and its ten neighbours along the five directions, for central
        // differences.
        let at = essential(&r, &t);
        let neighbours: [(Matrix3<f64>, Matrix3<f64>); 5] = std::array::from_fn(|k| {
            let mut delta = Vector5::zeros();
            delta[k] = STEP;
            let (rp, tp) = moved_essential(&r, &t, &basis, &delta);
            delta[k] = -STEP;
            let (rm, tm) = moved_essential(&r, &t, &basis, &delta);
            (essential(&rp, &tp), essential(&rm, &tm))
        });
        let mut normal = Matrix5::zeros();
        let mut gradient = Vector5::zeros();
        for &i in inliers {
            let residual = signed_sampson(&at, &q1[i], &q2[i]);
            let jacobian = Vector5::from_fn(|k, _| {
                let (plus, minus) = &neighbours[k];
                (signed_sampson(plus, &q1[i], &q2[i]) - signed_sampson(minus, &q1[i], &q2[i]))
                    / (2.0 * STEP)
            });
            let weight = if residual.abs() <= threshold {
                1.0
            } else {
                threshold / residual.abs()
            };
            normal += jacobian * jacobian.transpose() * weight;
            gradient += jacobian * (residual * weight);
        }
        let mut improved = false;
        while damping < 1e6 {
            let mut damped = normal;
            for k in 0..5 {
                damped[(k, k)] += damping * normal[(k, k)].max(1e-12);
            }
            let Some(step) = damped.lu().solve(&(-gradient)) else {
                damping *= 10.0;
                continue;
            };
            let (r_new, t_new) = moved_essential(&r, &t, &basis, &step);
            let trial = cost(&essential(&r_new, &t_new));
            if trial < current {
                let gain = current - trial;
                (r, t, current) = (r_new, t_new, trial);
                damping = (damping * 0.1).max(1e-9);
                improved = gain > 1e-12 * current.max(f64::MIN_POSITIVE);
                break;
            }
            damping *= 10.0;
        }
        if !improved {
            break;
        }
    }
    essential(&r, &t)
}

/// The four motions an essential matrix allows.
fn decompose_essential(e: &Matrix3<f64>) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let svd = e.svd(true, true);
    let (Some(mut u), Some(mut v_t)) = (svd.u, svd.v_t) else {
        return Vec::new();
    };
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    u = Matrix3::from_columns(&[u.column(order[0]), u.column(order[1]), u.column(order[2])]);
    v_t = Matrix3::from_rows(&[v_t.row(order[0]), v_t.row(order[1]), v_t.row(order[2])]);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let t = u.column(2).into_owned();
    let r1 = u * w * v_t;
    let r2 = u * w.transpose() * v_t;
    vec![(r1, t), (r1, -t), (r2, t), (r2, -t)]
}

/// Midpoint triangulation in camera 1; `None` behind either camera.
fn triangulate(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    q1: &Vector2<f64>,
    q2: &Vector2<f64>,
) -> Option<(Point3<f64>, f64)> {
    // Camera 2's centre in camera 1 is −Rᵀt, its ray Rᵀ q2.
    let d1 = homogeneous(q1).normalize();
    let d2 = (r.transpose() * homogeneous(q2)).normalize();
    let c2 = -(r.transpose() * t);
    let b = d1.dot(&d2);
    let denominator = 1.0 - b * b;
    if denominator < 1e-12 {
        return None;
    }
    let (e, f) = (d1.dot(&c2), d2.dot(&c2));
    let s1 = (e - b * f) / denominator;
    let s2 = (b * e - f) / denominator;
    if s1 <= 0.0 || s2 <= 0.0 {
        return None;
    }
    let point = (d1 * s1 + (c2 + d2 * s2)) * 0.5;
    let parallax = b.clamp(-1.0, 1.0).acos().to_degrees();
    Some((Point3::from(point), parallax))
}

/// Triangulates the inliers under one motion; returns the points that lie in front of
/// both cameras and reproject within the threshold.
fn score_motion(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    q1: &[Vector2<f64>],
    q2: &[Vector2<f64>],
    inliers: &[usize],
    threshold: f64,
) -> (Vec<(usize, Point3<f64>)>, Vec<f64>) {
    let mut good = Vec::new();
    let mut parallax = Vec::new();
    for &i in inliers {
        let Some((p, angle)) = triangulate(r, t, &q1[i], &q2[i]) else {
            continue;
        };
        let p2 = r * p.coords + t;
        if p.z <= 0.0 || p2.z <= 0.0 {
            continue;
        }
        let e1 = (Vector2::new(p.x / p.z, p.y / p.z) - q1[i]).norm();
        let e2 = (Vector2::new(p2.x / p2.z, p2.y / p2.z) - q2[i]).norm();
        if e1 > threshold * 2.0 || e2 > threshold * 2.0 {
            continue;
        }
        good.push((i, p));
        parallax.push(angle);
    }
    (good, parallax)
}

/// A motion, the points it triangulates in front of both cameras, and their parallax.
type ScoredMotion = (
    Matrix3<f64>,
    Vector3<f64>,
    Vec<(usize, Point3<f64>)>,
    Vec<f64>,
);

fn sample_distinct(rng: &mut Pcg32, n: usize, k: usize) -> Vec<usize> {
    let mut chosen: Vec<usize> = Vec::with_capacity(k);
    while chosen.len() < k {
        let i = rng.below(n as u32) as usize;
        if !chosen.contains(&i) {
            chosen.push(i);
        }
    }
    chosen
}

/// Samples whose essential matrix scores at least this share of the best so far are refined.
const LOCAL_OPTIMISATION_SHARE: f64 = 0.8;

/// Both models by RANSAC (MSAC scores), the better one decomposed; `None` when neither
/// gives a pose that triangulates most of its inliers unambiguously.
pub fn estimate(
    q1: &[Vector2<f64>],
    q2: &[Vector2<f64>],
    options: &TwoViewOptions,
) -> Option<TwoViewPose> {
    let n = q1.len();
    if n < 8 {
        return None;
    }
    // Scores as ORB-SLAM's model selection (Hartley & Zisserman's χ² bounds, σ half the
    // threshold): a homography error has two degrees of freedom per image and is counted in
    // both images; the Sampson error has one, counted twice to weigh alike.
    let sigma2 = (options.threshold / 2.0).powi(2);
    let (chi2_one, chi2_two) = (3.841, 5.991);
    let e_score = |e: &Matrix3<f64>, i: usize| {
        let d = sampson(e, &q1[i], &q2[i]) / sigma2;
        if d < chi2_one {
            2.0 * (chi2_two - d)
        } else {
            0.0
        }
    };
    let h_score = |h: &Matrix3<f64>, h_inverse: &Matrix3<f64>, i: usize| {
        let forward = transfer_one(h, &q1[i], &q2[i]) / sigma2;
        let backward = transfer_one(h_inverse, &q2[i], &q1[i]) / sigma2;
        if forward < chi2_two && backward < chi2_two {
            2.0 * chi2_two - forward - backward
        } else {
            0.0
        }
    };
    let inliers_of =
        |e: &Matrix3<f64>| -> Vec<usize> { (0..n).filter(|&i| e_score(e, i) > 0.0).collect() };
    let score_of = |e: &Matrix3<f64>| -> f64 { (0..n).map(|i| e_score(e, i)).sum() };
    // Local optimisation (LO-RANSAC): a sample's matrix refitted to all its inliers, and to
    // those of the refit, while its score rises. Under a rotation-dominated motion the
    // matches barely fix the translation; samples then land in several basins of the score,
    // and the best raw sample is often not in the best basin. Refining every sample within
    // `LOCAL_OPTIMISATION_SHARE` of the best score finds it whatever the seed: on fr1_rpy
    // every seed from 1 to 16 then initialises at the same frame with the same motion.
    let optimised = |mut score: f64, mut e: Matrix3<f64>| -> (f64, Matrix3<f64>) {
        for _ in 0..3 {
            let refined = refine_essential(&e, q1, q2, &inliers_of(&e), options.threshold);
            let refined_score = score_of(&refined);
            if refined_score <= score {
                break;
            }
            (score, e) = (refined_score, refined);
        }
        (score, e)
    };
    // A homography without an inverse explains nothing.
    let homography_inliers = |h: &Matrix3<f64>| -> Vec<usize> {
        h.try_inverse().map_or_else(Vec::new, |h_inverse| {
            (0..n)
                .filter(|&i| h_score(h, &h_inverse, i) > 0.0)
                .collect()
        })
    };
    let homography_score = |h: &Matrix3<f64>| -> f64 {
        h.try_inverse().map_or(0.0, |h_inverse| {
            (0..n).map(|i| h_score(h, &h_inverse, i)).sum()
        })
    };
    // The homography's sample lands in several basins as well (its four matches fix it no
    // better than the essential matrix's five), so it is refitted to its inliers alike:
    // otherwise the model chosen, and whether the parallax suffices, change with the seed.
    let optimised_homography = |mut score: f64, mut h: Matrix3<f64>| -> (f64, Matrix3<f64>) {
        for _ in 0..3 {
            let inliers = homography_inliers(&h);
            if inliers.len() <= 4 {
                break;
            }
            let Some(refined) = homography(
                &inliers.iter().map(|&i| q1[i]).collect::<Vec<_>>(),
                &inliers.iter().map(|&i| q2[i]).collect::<Vec<_>>(),
            ) else {
                break;
            };
            let refined_score = homography_score(&refined);
            if refined_score <= score {
                break;
            }
            (score, h) = (refined_score, refined);
        }
        (score, h)
    };
    let mut rng = Pcg32::new(options.seed, 0x2f1e);
    let mut best_e: Option<(f64, Matrix3<f64>)> = None;
    let mut best_h: Option<(f64, Matrix3<f64>)> = None;
    for _ in 0..options.iterations {
        let sample = sample_distinct(&mut rng, n, 5);
        let a: [Vector2<f64>; 5] = std::array::from_fn(|k| q1[sample[k]]);
        let b: [Vector2<f64>; 5] = std::array::from_fn(|k| q2[sample[k]]);
        for e in five_point::essential_matrices(&a, &b) {
            let score = score_of(&e);
            if best_e
                .as_ref()
                .is_none_or(|(s, _)| score > LOCAL_OPTIMISATION_SHARE * *s)
            {
                let (score, e) = optimised(score, e);
                if best_e.as_ref().is_none_or(|(s, _)| score > *s) {
                    best_e = Some((score, e));
                }
            }
        }
        if let Some(h) = homography(&a[..4], &b[..4]) {
            let score = homography_score(&h);
            if best_h
                .as_ref()
                .is_none_or(|(s, _)| score > LOCAL_OPTIMISATION_SHARE * *s)
            {
                let (score, h) = optimised_homography(score, h);
                if best_h.as_ref().is_none_or(|(s, _)| score > *s) {
                    best_h = Some((score, h));
                }
            }
        }
    }
    let e_inliers: Vec<usize> = best_e
        .as_ref()
        .map(|(_, e)| inliers_of(e))
        .unwrap_or_default();
    let h_inliers: Vec<usize> = best_h
        .as_ref()
        .map(|(_, h)| homography_inliers(h))
        .unwrap_or_default();
    let (s_h, s_e) = (
        best_h.as_ref().map_or(0.0, |b| b.0),
        best_e.as_ref().map_or(0.0, |b| b.0),
    );
    let prefer_h = s_h + s_e > 0.0 && s_h / (s_h + s_e) > 0.40;
    let (model, motions, inliers) = if prefer_h {
        let h = best_h.as_ref()?.1;
        let refined = homography(
            &h_inliers.iter().map(|&i| q1[i]).collect::<Vec<_>>(),
            &h_inliers.iter().map(|&i| q2[i]).collect::<Vec<_>>(),
        )
        .unwrap_or(h);
        (
            Model::Homography,
            decompose_homography(&refined),
            &h_inliers,
        )
    } else {
        (
            Model::Essential,
            decompose_essential(&best_e.as_ref()?.1),
            &e_inliers,
        )
    };
    let mut scored: Vec<ScoredMotion> = motions
        .into_iter()
        .filter(|(r, t)| r.iter().all(|v| v.is_finite()) && t.norm() > 1e-9)
        .map(|(r, t)| {
            let t = t.normalize();
            let (good, parallax) = score_motion(&r, &t, q1, q2, inliers, options.threshold);
            (r, t, good, parallax)
        })
        .collect();
    scored.sort_by_key(|s| std::cmp::Reverse(s.2.len()));
    let best = scored.first()?;
    let second = scored.get(1).map_or(0, |s| s.2.len());
    // Unambiguous: most inliers triangulate, and clearly more than under any other motion.
    if (best.2.len() as f64) < 0.75 * inliers.len() as f64
        || second as f64 > 0.75 * best.2.len() as f64
    {
        return None;
    }
    let mut parallax = best.3.clone();
    parallax.sort_by(f64::total_cmp);
    let rotation = remar_core::geometry::nearest_rotation(&best.0);
    Some(TwoViewPose {
        model,
        camera2_from_camera1: Isometry3::from_parts(Translation3::from(best.1), rotation),
        points: best.2.clone(),
        median_parallax_deg: parallax[parallax.len() / 2],
        homography_inliers: h_inliers.len(),
        essential_inliers: e_inliers.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn views(
        points: &[Point3<f64>],
        motion: &Isometry3<f64>,
        noise: f64,
    ) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let mut rng = Pcg32::new(3, 0);
        let project = |p: &Point3<f64>, rng: &mut Pcg32| {
            Vector2::new(
                p.x / p.z + noise * rng.gaussian(),
                p.y / p.z + noise * rng.gaussian(),
            )
        };
        let q1 = points.iter().map(|p| project(p, &mut rng)).collect();
        let q2 = points
            .iter()
            .map(|p| project(&(motion * p), &mut rng))
            .collect();
        (q1, q2)
    }

    fn motion() -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(-0.1, 0.02, 0.01),
            Vector3::new(0.01, 0.05, -0.02),
        )
    }

    /// The angle between the estimated and the true direction of translation.
    fn direction_error_deg(pose: &TwoViewPose, truth: &Isometry3<f64>) -> f64 {
        pose.camera2_from_camera1
            .translation
            .vector
            .angle(&truth.translation.vector.normalize())
            .to_degrees()
    }

    fn check(points: Vec<Point3<f64>>, expected: Model) {
        let truth = motion();
        let (q1, q2) = views(&points, &truth, 0.5 / 500.0);
        let pose = estimate(
            &q1,
            &q2,
            &TwoViewOptions {
                threshold: 2.0 / 500.0,
                iterations: 200,
                seed: 1,
            },
        )
        .expect("a pose");
        assert_eq!(pose.model, expected);
        let angle = pose
            .camera2_from_camera1
            .rotation
            .angle_to(&truth.rotation)
            .to_degrees();
        let direction = direction_error_deg(&pose, &truth);
        assert!(
            angle < 0.5 && direction < 5.0,
            "rotation {angle}°, translation direction {direction}°"
        );
        assert!(pose.points.len() > points.len() * 8 / 10);
    }

    #[test]
    fn a_general_scene_selects_the_essential_matrix() {
        let mut rng = Pcg32::new(5, 1);
        let points = (0..200)
            .map(|_| {
                Point3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-0.8, 0.8),
                    rng.range(1.5, 4.0),
                )
            })
            .collect();
        check(points, Model::Essential);
    }

    #[test]
    fn a_plane_selects_the_homography_and_decomposes_it() {
        let mut rng = Pcg32::new(5, 2);
        let points = (0..200)
            .map(|_| {
                let (x, y) = (rng.range(-1.0, 1.0), rng.range(-0.8, 0.8));
                Point3::new(x, y, 2.0 + 0.3 * x - 0.2 * y)
            })
            .collect();
        check(points, Model::Homography);
    }

    #[test]
    fn an_exact_plane_homography_decomposes_into_the_true_motion() {
        // H = R + t nᵀ / d for the plane nᵀ x = d in camera 1.
        let truth = motion();
        let r = *truth.rotation.to_rotation_matrix().matrix();
        let t = truth.translation.vector;
        let (n, d) = (Vector3::new(-0.3, 0.2, 1.0).normalize(), 2.0);
        let h = r + t * n.transpose() / d;
        let found = decompose_homography(&(h * 3.7));
        assert!(
            found
                .iter()
                .any(|(rr, tt)| (rr - r).norm() < 1e-6
                    && tt.normalize().angle(&t.normalize()) < 1e-6),
            "{found:?}"
        );
    }

    /// A hand-held turn like fr1_rpy's: 6° of rotation and 10 cm of translation at 1.5–4 m.
    fn turn() -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(0.09, -0.04, 0.02),
            Vector3::new(0.03, 0.09, -0.02),
        )
    }

    fn scene(seed: u64, n: usize) -> Vec<Point3<f64>> {
        let mut rng = Pcg32::new(seed, 1);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-0.8, 0.8),
                    rng.range(1.5, 4.0),
                )
            })
            .collect()
    }

    fn sampson_cost(e: &Matrix3<f64>, q1: &[Vector2<f64>], q2: &[Vector2<f64>]) -> f64 {
        q1.iter().zip(q2).map(|(a, b)| sampson(e, a, b)).sum()
    }

    #[test]
    fn refining_a_sample_essential_matrix_fits_all_its_inliers_better() {
        let truth = turn();
        let (q1, q2) = views(&scene(7, 150), &truth, 1.0 / 500.0);
        let threshold = 2.0 / 500.0;
        let sample: [usize; 5] = [0, 1, 2, 3, 4];
        let (a, b) = (sample.map(|i| q1[i]), sample.map(|i| q2[i]));
        let all: Vec<usize> = (0..q1.len()).collect();
        let Some(e) = five_point::essential_matrices(&a, &b)
            .into_iter()
            .min_by(|x, y| sampson_cost(x, &q1, &q2).total_cmp(&sampson_cost(y, &q1, &q2)))
        else {
            panic!("no essential matrix from the sample")
        };
        let refined = refine_essential(&e, &q1, &q2, &all, threshold);
        let (before, after) = (sampson_cost(&e, &q1, &q2), sampson_cost(&refined, &q1, &q2));
        // The least-squares fit to noisy matches is at least as close to them as the true
        // matrix; a sample's, fitted to five of them, is not.
        let e_true = remar_core::lie::hat(&truth.translation.vector.normalize())
            * truth.rotation.to_rotation_matrix().matrix();
        let at_truth = sampson_cost(&e_true, &q1, &q2);
        assert!(before > at_truth, "sample {before}, truth {at_truth}");
        assert!(after <= at_truth, "refined {after}, truth {at_truth}");
    }

    /// The two-view fit of the matches under RANSAC seeds 1 to 8.
    fn poses_for_seeds_1_to_8(q1: &[Vector2<f64>], q2: &[Vector2<f64>]) -> Vec<TwoViewPose> {
        (1..=8)
            .map(|seed| {
                let options = TwoViewOptions {
                    threshold: 2.0 / 500.0,
                    iterations: 300,
                    seed,
                };
                estimate(q1, q2, &options).expect("a pose")
            })
            .collect()
    }

    /// Every pose the first's, up to rounding.
    fn assert_one_motion(poses: &[TwoViewPose]) {
        for pose in &poses[1..] {
            let (a, b) = (&poses[0].camera2_from_camera1, &pose.camera2_from_camera1);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-6, "{a} vs {b}");
            assert!(
                a.translation.vector.angle(&b.translation.vector) < 1e-4,
                "{a} vs {b}"
            );
        }
    }

    #[test]
    fn a_turn_with_outliers_gives_one_motion_whatever_the_seed() {
        let truth = turn();
        let (mut q1, q2) = views(&scene(9, 60), &truth, 0.5 / 500.0);
        // A third of the matches wrong.
        let mut rng = Pcg32::new(11, 4);
        for q in q1.iter_mut().step_by(3) {
            *q += Vector2::new(rng.range(-0.05, 0.05), rng.range(-0.05, 0.05));
        }
        let poses = poses_for_seeds_1_to_8(&q1, &q2);
        assert_one_motion(&poses);
        // 8.7° measured: 40 matches at 1.5–4 m fix 10 cm of translation only roughly.
        let direction = direction_error_deg(&poses[0], &truth);
        assert!(
            direction < 15.0,
            "translation direction off by {direction}°"
        );
    }

    /// A plane seen over a small turn, as the initialiser meets it at low parallax: the
    /// homography's four-match samples scatter with the noise, and the best raw one differs
    /// with the seed: here some seeds found no unambiguous motion, and on fr1_rpy at 0.5° of
    /// parallax two of eight seeds initialised a frame earlier than the others, each on a
    /// different map. Refitted to their inliers, every seed gives the same homography, model
    /// and motion.
    #[test]
    fn a_plane_with_outliers_gives_one_homography_whatever_the_seed() {
        let mut rng = Pcg32::new(13, 2);
        let plane: Vec<Point3<f64>> = (0..60)
            .map(|_| {
                let (x, y) = (rng.range(-1.0, 1.0), rng.range(-0.8, 0.8));
                Point3::new(x, y, 2.0 + 0.3 * x - 0.2 * y)
            })
            .collect();
        let (mut q1, q2) = views(&plane, &motion(), 0.5 / 500.0);
        for q in q1.iter_mut().step_by(3) {
            *q += Vector2::new(rng.range(-0.05, 0.05), rng.range(-0.05, 0.05));
        }
        let poses = poses_for_seeds_1_to_8(&q1, &q2);
        assert_eq!(poses[0].model, Model::Homography);
        for pose in &poses[1..] {
            assert_eq!(pose.model, poses[0].model);
            assert_eq!(pose.homography_inliers, poses[0].homography_inliers);
        }
        assert_one_motion(&poses);
    }
}
