//! The merged map's last step: each point's observations measured again in the images (a
//! patch of its first camera found by Lucas–Kanade in every other one), then cameras and
//! points adjusted together over those measurements, and every point triangulated anew.
//!
//! Why: tracking and stereo each hold the other fixed, one keyframe at a time, and over the
//! small baselines of one keyframe depth trades against translation with a rotation making
//! up the difference (the bas-relief ambiguity). The map settles in that valley at
//! initialisation and propagation carries it on: on the synthetic default every depth map
//! sat about 3 % further than its frames' translations implied. The wide baselines between
//! keyframes resolve it only when cameras and points are solved together, as PTAM's bundle
//! adjustment does.
use std::collections::HashMap;

use rayon::prelude::*;
use remar_core::{
    bundle::{huber_weight, Measurement, Problem},
    geometry::transform_pose,
    map::SceneMap,
    metrics::trajectory::umeyama,
    nalgebra::{Isometry3, Matrix2, Point2, Point3, Vector2, Vector3},
    Camera, GrayImage,
};

use crate::options::Options;

/// What the refinement did, for the report and the bench.
#[derive(Clone, Copy, Debug, Default)]
pub struct Refinement {
    /// Observations found again in their image, and those that were not (dropped).
    pub measured: usize,
    pub rejected: usize,
    /// Points the bundle adjustment moved cameras with, and points dropped for too few
    /// measurements.
    pub adjusted_points: usize,
    pub dropped_points: usize,
    /// RMS reprojection error of the measurements before and after (pixels).
    pub rms_before_px: f64,
    pub rms_after_px: f64,
    /// How far the adjustment moved the cameras (RMS of the centres, map units, after the
    /// similarity that keeps the map in the tracker's frame).
    pub camera_shift: f64,
}

/// The zero-mean intensities of a square patch around a sub-pixel position, and their
/// zero-mean gradients.
struct Patch {
    values: Vec<f64>,
    gradients: Vec<Vector2<f64>>,
    norm: f64,
}

fn patch_offsets(half: i32) -> impl Iterator<Item = Vector2<f64>> {
    (-half..=half)
        .flat_map(move |dy| (-half..=half).map(move |dx| Vector2::new(dx as f64, dy as f64)))
}

fn reference_patch(image: &GrayImage, at: &Point2<f64>, half: i32) -> Option<Patch> {
    let mut values = Vec::new();
    let mut gradients = Vec::new();
    for offset in patch_offsets(half) {
        let (x, y) = (at.x + offset.x, at.y + offset.y);
        values.push(image.bilinear(x, y)?);
        gradients.push(Vector2::new(
            0.5 * (image.bilinear(x + 1.0, y)? - image.bilinear(x - 1.0, y)?),
            0.5 * (image.bilinear(x, y + 1.0)? - image.bilinear(x, y - 1.0)?),
        ));
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let mean_gradient = gradients.iter().sum::<Vector2<f64>>() / n;
    values.iter_mut().for_each(|v| *v -= mean);
    gradients.iter_mut().for_each(|g| *g -= mean_gradient);
    let norm = values.iter().map(|v| v * v).sum::<f64>().sqrt();
    Some(Patch {
        values,
        gradients,
        norm,
    })
}

/// A found position and whether its patch pins it in both directions (a corner) or only
/// across an edge.
struct Found {
    pixel: Point2<f64>,
    corner: bool,
}

/// Finds `patch` in `image` near `predicted`, with the reference's pixel axes mapped by
/// `warp` (the local affinity between the views); translation-only Gauss–Newton with the
/// reference's gradients carried through the warp (the inverse-compositional shortcut, so
/// the Hessian is fixed). Along an edge the patch does not constrain the position: that
/// component stays at the prediction.
fn find(
    image: &GrayImage,
    patch: &Patch,
    warp: &Matrix2<f64>,
    predicted: &Point2<f64>,
    half: i32,
    options: &Options,
) -> Option<Found> {
    let inverse_transpose = warp.try_inverse()?.transpose();
    let jacobians: Vec<Vector2<f64>> = patch
        .gradients
        .iter()
        .map(|g| inverse_transpose * g)
        .collect();
    let hessian: Matrix2<f64> = jacobians.iter().map(|j| j * j.transpose()).sum();
    let eigen = hessian.symmetric_eigen();
    let largest = eigen.eigenvalues.max();
    if largest.is_nan() || largest <= 0.0 {
        return None;
    }
    let kept: Vec<usize> = (0..2)
        .filter(|&i| eigen.eigenvalues[i] >= options.refine_corner_ratio * largest)
        .collect();
    let offsets: Vec<Vector2<f64>> = patch_offsets(half).map(|o| warp * o).collect();
    let mut shift = Vector2::zeros();
    let mut converged = false;
    let mut target = vec![0.0; offsets.len()];
    for _ in 0..options.refine_lk_iterations {
        let centre = predicted.coords + shift;
        for (t, o) in target.iter_mut().zip(&offsets) {
            *t = image.bilinear(centre.x + o.x, centre.y + o.y)?;
        }
        let mean = target.iter().sum::<f64>() / target.len() as f64;
        let mut b = Vector2::zeros();
        for ((t, r), j) in target.iter().zip(&patch.values).zip(&jacobians) {
            b += j * (t - mean - r);
        }
        let mut step = Vector2::zeros();
        for &i in &kept {
            let v = eigen.eigenvectors.column(i).into_owned();
            step -= v * (v.dot(&b) / eigen.eigenvalues[i]);
        }
        shift += step;
        if shift.norm() > options.refine_max_shift_px {
            return None;
        }
        if step.norm() < 0.01 {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    // The match must be good as well as stable: zero-mean normalised correlation.
    let centre = predicted.coords + shift;
    for (t, o) in target.iter_mut().zip(&offsets) {
        *t = image.bilinear(centre.x + o.x, centre.y + o.y)?;
    }
    let mean = target.iter().sum::<f64>() / target.len() as f64;
    let (mut dot, mut norm) = (0.0, 0.0);
    for (t, r) in target.iter().zip(&patch.values) {
        dot += (t - mean) * r;
        norm += (t - mean) * (t - mean);
    }
    let ncc = dot / (norm.sqrt() * patch.norm).max(1e-9);
    (ncc >= options.refine_min_ncc).then(|| Found {
        pixel: Point2::from(centre),
        corner: kept.len() == 2,
    })
}

/// Where a unit step along the reference's pixel axes lands in the target, for a point
/// `depth` in front of the reference camera, the surface taken parallel to its image.
fn local_warp(
    camera: &Camera,
    reference_pixel: &Point2<f64>,
    depth: f64,
    target_from_reference: &Isometry3<f64>,
    target_pixel: &Point2<f64>,
) -> Option<Matrix2<f64>> {
    let mut warp = Matrix2::zeros();
    for (axis, step) in [Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)]
        .iter()
        .enumerate()
    {
        let ray = camera.unproject(&(reference_pixel + step))?;
        let moved = target_from_reference * Point3::from(ray * depth);
        let pixel = camera.project(&moved.coords)?;
        warp.set_column(axis, &(pixel - target_pixel));
    }
    warp.iter().all(|v| v.is_finite()).then_some(warp)
}

/// One point's measurements: (camera index, pixel, corner).
type Measured = Vec<(usize, Point2<f64>, bool)>;

fn measure_point(
    position: &Vector3<f64>,
    cameras: &[usize],
    reference_pixel: &Point2<f64>,
    camera: &Camera,
    poses: &[Isometry3<f64>],
    greys: &[GrayImage],
    options: &Options,
) -> Option<Measured> {
    let half = options.refine_patch_half as i32;
    let reference = cameras[0];
    let patch = reference_patch(&greys[reference], reference_pixel, half)?;
    let reference_from_world = poses[reference];
    let depth = (reference_from_world * Point3::from(*position)).z;
    if depth.is_nan() || depth <= 0.0 {
        return None;
    }
    let mut measured = vec![(reference, *reference_pixel, true)];
    for &c in &cameras[1..] {
        let in_target = poses[c] * Point3::from(*position);
        let Some(predicted) = camera.project(&in_target.coords) else {
            continue;
        };
        let target_from_reference = poses[c] * reference_from_world.inverse();
        let Some(warp) = local_warp(
            camera,
            reference_pixel,
            depth,
            &target_from_reference,
            &predicted,
        ) else {
            continue;
        };
        if let Some(found) = find(&greys[c], &patch, &warp, &predicted, half, options) {
            measured.push((c, found.pixel, found.corner));
        }
    }
    Some(measured)
}

/// Refines `map` in place: measurements, bundle adjustment, triangulation; observations
/// that are not found again are dropped, and so are points left with fewer than two.
/// The cameras stay in the tracker's frame: the result is carried back by the similarity
/// that best maps the adjusted camera centres onto the tracked ones.
pub fn refine(map: &mut SceneMap, camera: &Camera, options: &Options) -> Refinement {
    let mut report = Refinement::default();
    if options.refine_iterations == 0 || map.keyframes.len() < 3 {
        return report;
    }
    let index_of: HashMap<u64, usize> = map
        .keyframes
        .iter()
        .enumerate()
        .map(|(i, k)| (k.id, i))
        .collect();
    let tracked: Vec<Isometry3<f64>> = map
        .keyframes
        .iter()
        .map(|k| k.world_from_camera.to_isometry().inverse())
        .collect();
    let clock = std::time::Instant::now();
    let greys: Vec<GrayImage> = map
        .keyframes
        .par_iter()
        .map(|k| k.image.to_gray())
        .collect();
    let measured: Vec<Option<Measured>> = map
        .points
        .par_iter()
        .map(|point| {
            let cameras: Vec<usize> = point
                .observations
                .iter()
                .filter_map(|o| index_of.get(&o.keyframe_id).copied())
                .collect();
            let first = point.observations.first()?;
            if cameras.len() != point.observations.len() {
                return None;
            }
            let reference_pixel = Point2::new(first.pixel[0], first.pixel[1]);
            measure_point(
                &Vector3::from(point.position),
                &cameras,
                &reference_pixel,
                camera,
                &tracked,
                &greys,
                options,
            )
        })
        .collect();
    crate::verbose(|| {
        format!(
            "refine: measured in {:.0} ms",
            clock.elapsed().as_secs_f64() * 1e3
        )
    });
    // The adjustment: points with at least three corner measurements, thinned evenly to
    // at most `refine_max_points`.
    let eligible: Vec<usize> = measured
        .iter()
        .enumerate()
        .filter(|(_, m)| {
            m.as_ref()
                .is_some_and(|m| m.iter().filter(|c| c.2).count() >= 3)
        })
        .map(|(i, _)| i)
        .collect();
    let stride = eligible
        .len()
        .div_ceil(options.refine_max_points.max(1))
        .max(1);
    let chosen: Vec<usize> = eligible.iter().copied().step_by(stride).collect();
    let mut poses = tracked.clone();
    if chosen.len() >= 20 {
        let mut problem = Problem {
            camera,
            camera_from_world: tracked.clone(),
            fixed: (0..tracked.len()).map(|i| i == 0).collect(),
            points: chosen
                .iter()
                .map(|&i| Vector3::from(map.points[i].position))
                .collect(),
            measurements: Vec::new(),
        };
        for (p, &i) in chosen.iter().enumerate() {
            for &(c, pixel, corner) in measured[i].iter().flatten() {
                if corner {
                    problem.measurements.push(Measurement {
                        keyframe: c,
                        point: p,
                        pixel,
                        sigma: 1.0,
                    });
                }
            }
        }
        report.rms_before_px = problem.rms_px();
        problem.solve(options.refine_iterations);
        // Once without the measurements the kernel could only soften.
        let outliers = problem.outliers(3.0);
        if !outliers.is_empty() {
            let mut k = 0;
            problem.measurements.retain(|_| {
                k += 1;
                outliers.binary_search(&(k - 1)).is_err()
            });
            problem.solve(options.refine_iterations);
        }
        report.rms_after_px = problem.rms_px();
        report.adjusted_points = chosen.len();
        // Back into the tracker's frame.
        let adjusted_centres: Vec<Vector3<f64>> = problem
            .camera_from_world
            .iter()
            .map(|p| p.inverse().translation.vector)
            .collect();
        let tracked_centres: Vec<Vector3<f64>> = tracked
            .iter()
            .map(|p| p.inverse().translation.vector)
            .collect();
        if let Ok(tracked_from_adjusted) = umeyama(&adjusted_centres, &tracked_centres, true) {
            let moved: Vec<Isometry3<f64>> = problem
                .camera_from_world
                .iter()
                .map(|p| transform_pose(&tracked_from_adjusted, &p.inverse()).inverse())
                .collect();
            if moved
                .iter()
                .all(|p| p.translation.vector.iter().all(|v| v.is_finite()))
            {
                let shift: f64 = moved
                    .iter()
                    .zip(&tracked)
                    .map(|(a, b)| {
                        (a.inverse().translation.vector - b.inverse().translation.vector)
                            .norm_squared()
                    })
                    .sum::<f64>()
                    / moved.len() as f64;
                report.camera_shift = shift.sqrt();
                poses = moved;
            }
        }
    }
    crate::verbose(|| {
        format!(
            "refine: adjusted by {:.0} ms",
            clock.elapsed().as_secs_f64() * 1e3
        )
    });
    // Every point triangulated with the adjusted cameras held fixed.
    let triangulated: Vec<Option<(Vector3<f64>, Vec<bool>)>> = measured
        .par_iter()
        .zip(map.points.par_iter())
        .map(|(m, point)| {
            let m = m.as_ref()?;
            Some(triangulate(
                camera,
                &poses,
                m,
                Vector3::from(point.position),
                options,
            ))
        })
        .collect();
    crate::verbose(|| {
        format!(
            "refine: triangulated by {:.0} ms",
            clock.elapsed().as_secs_f64() * 1e3
        )
    });
    let mut keep = vec![true; map.points.len()];
    for (i, point) in map.points.iter_mut().enumerate() {
        let (Some(m), Some((position, inlying))) = (&measured[i], &triangulated[i]) else {
            report.rejected += point.observations.len();
            keep[i] = false;
            continue;
        };
        let mut observations = Vec::new();
        for (&(c, pixel, _), &good) in m.iter().zip(inlying) {
            if good {
                observations.push(remar_core::map::Observation {
                    keyframe_id: map.keyframes[c].id,
                    pixel: [pixel.x, pixel.y],
                });
            }
        }
        let lost = point.observations.len() - observations.len();
        report.rejected += lost;
        report.measured += observations.len();
        point.outliers += lost as u32;
        point.inliers = point.inliers.saturating_sub(lost as u32);
        if observations.len() < 2 || !position.iter().all(|v| v.is_finite()) {
            keep[i] = false;
            continue;
        }
        point.position = [position.x, position.y, position.z];
        point.observations = observations.into();
    }
    let before = map.points.len();
    let mut i = 0;
    map.points.retain(|_| {
        i += 1;
        keep[i - 1]
    });
    report.dropped_points = before - map.points.len();
    for (keyframe, pose) in map.keyframes.iter_mut().zip(&poses) {
        keyframe.world_from_camera = remar_core::Se3::from_isometry(&pose.inverse());
    }
    report
}

/// Gauss–Newton on one point's position with its cameras fixed (Huber weights), from
/// `start`; gives the position and which measurements lie within 3 px of it.
fn triangulate(
    camera: &Camera,
    poses: &[Isometry3<f64>],
    measured: &[(usize, Point2<f64>, bool)],
    start: Vector3<f64>,
    options: &Options,
) -> (Vector3<f64>, Vec<bool>) {
    let residuals = |x: &Vector3<f64>| -> Vec<Option<Vector2<f64>>> {
        measured
            .iter()
            .map(|(c, pixel, _)| {
                camera
                    .project(&(poses[*c] * Point3::from(*x)).coords)
                    .map(|p| pixel - p)
            })
            .collect()
    };
    let mut x = start;
    for _ in 0..options.refine_iterations {
        let (mut h, mut g) = (
            remar_core::nalgebra::Matrix3::<f64>::zeros(),
            Vector3::zeros(),
        );
        for (c, pixel, _) in measured {
            let Some(p) = remar_core::lie::project(camera, &poses[*c], &x) else {
                continue;
            };
            let r = pixel - p.pixel;
            let w = huber_weight(r.norm());
            h += p.d_pixel_d_point.transpose() * p.d_pixel_d_point * w;
            g += p.d_pixel_d_point.transpose() * r * w;
        }
        let Some(step) = h.cholesky().map(|c| c.solve(&g)) else {
            break;
        };
        x += step;
        if step.norm() < 1e-9 * (1.0 + x.norm()) {
            break;
        }
    }
    let inlying = residuals(&x)
        .into_iter()
        .map(|r| r.is_some_and(|r| r.norm() <= 3.0))
        .collect();
    (x, inlying)
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::synthetic::{SyntheticOptions, SyntheticSequence};

    /// A patch looked for from a prediction 0.7 px and 0.4 px off lands where it was taken,
    /// wherever its texture pins it in both directions.
    #[test]
    fn lucas_kanade_finds_a_shifted_patch_to_a_twentieth_of_a_pixel() {
        let sequence = SyntheticSequence::new(SyntheticOptions {
            frames: 1,
            ..Default::default()
        })
        .unwrap();
        let grey = sequence.render(0).image.to_gray();
        let options = Options::default();
        let half = options.refine_patch_half as i32;
        let (mut corners, mut worst) = (0, 0.0f64);
        for y in (40..440).step_by(20) {
            for x in (40..600).step_by(20) {
                let at = Point2::new(x as f64 + 0.3, y as f64 + 0.6);
                let Some(patch) = reference_patch(&grey, &at, half) else {
                    continue;
                };
                let predicted = Point2::new(at.x + 0.7, at.y - 0.4);
                let found = find(
                    &grey,
                    &patch,
                    &Matrix2::identity(),
                    &predicted,
                    half,
                    &options,
                );
                if let Some(found) = found.filter(|f| f.corner) {
                    corners += 1;
                    worst = worst.max((found.pixel - at).norm());
                }
            }
        }
        assert!(corners >= 50, "{corners} corners found");
        assert!(
            worst < 0.05,
            "worst error {worst} px over {corners} corners"
        );
    }
}
