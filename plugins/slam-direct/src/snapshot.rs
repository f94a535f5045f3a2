//! The map for the rest of the pipeline, which LSD-SLAM itself does not make: the
//! keyframes' depth maps merged into one cloud where points from overlapping keyframes
//! that agree within their variances are joined and those that conflict are counted
//! against, and every point given the cameras that see it — the keyframes whose depth
//! maps agree, and the refining frames around its keyframe whose images agree.
use std::collections::BTreeMap;

use remar_core::{
    abi_stable::std_types::{RArc, RVec},
    lie::Sim3,
    map::{Keyframe as MapKeyframe, MapPoint, Observation, SceneMap},
    nalgebra::{Point2, Vector3},
    Camera, GrayImage, Se3,
};

use crate::keyframe::{Keyframe, Observer};
use crate::options::Options;

/// Each keyframe is compared with this many keyframes made before it.
const MERGE_NEIGHBOURS: usize = 4;

/// The observers a keyframe keeps: `n` of the frames tracked against it, spread evenly
/// from the first to the last.
pub fn kept_observers(keyframe: &Keyframe, n: usize) -> Vec<&Observer> {
    let m = keyframe.observers.len();
    if n == 0 || m == 0 {
        return Vec::new();
    }
    if m <= n {
        return keyframe.observers.iter().collect();
    }
    let mut picked: Vec<usize> = (0..n)
        .map(|i| {
            if n == 1 {
                m - 1
            } else {
                (i * (m - 1) + (n - 1) / 2) / (n - 1)
            }
        })
        .collect();
    picked.dedup();
    picked.into_iter().map(|i| &keyframe.observers[i]).collect()
}

struct Candidate {
    keyframe: usize,
    x: usize,
    y: usize,
    idepth: f64,
    var: f64,
    world: Vector3<f64>,
    /// Variance of the position along the ray, in world units².
    world_var: f64,
    outliers: u32,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Joins the clusters of `a` and `b` unless they already hold a candidate of the same
/// keyframe: a point is seen once per camera, and chains of pairwise agreements must not
/// grow one cluster over a whole surface.
fn union(parent: &mut [usize], keyframes_of: &mut [Vec<u32>], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra == rb
        || keyframes_of[ra]
            .iter()
            .any(|k| keyframes_of[rb].contains(k))
    {
        return;
    }
    // The older candidate (lower index) stays the root: stable point ids.
    let (low, high) = if ra < rb { (ra, rb) } else { (rb, ra) };
    parent[high] = low;
    let moved = std::mem::take(&mut keyframes_of[high]);
    keyframes_of[low].extend(moved);
}

/// The candidates of one keyframe: per `stride`² block, its most certain estimate that
/// stereo confirmed and whose σ is small enough.
fn candidates_of(
    index: usize,
    keyframe: &Keyframe,
    options: &Options,
    grid: &mut Vec<u32>,
    out: &mut Vec<Candidate>,
) -> usize {
    let depth = &keyframe.depth;
    let stride = options.snapshot_stride as usize;
    let (gw, gh) = (depth.width.div_ceil(stride), depth.height.div_ceil(stride));
    grid.clear();
    grid.resize(gw * gh, u32::MAX);
    let level = keyframe.frame.finest();
    let world_from_keyframe = keyframe.world_from_keyframe;
    for by in 0..gh {
        for bx in 0..gw {
            let mut best: Option<(f64, usize, usize)> = None;
            for y in by * stride..((by + 1) * stride).min(depth.height) {
                for x in bx * stride..((bx + 1) * stride).min(depth.width) {
                    let p = depth.pixels[y * depth.width + x];
                    if !p.valid
                        || p.observations < options.snapshot_min_observations.max(1)
                        || p.smoothed <= 0.0
                    {
                        continue;
                    }
                    let relative = f64::from(p.var).sqrt() / f64::from(p.smoothed);
                    if relative > options.snapshot_max_rel_std {
                        continue;
                    }
                    if best.is_none_or(|(r, _, _)| relative < r) {
                        best = Some((relative, x, y));
                    }
                }
            }
            let Some((_, x, y)) = best else {
                continue;
            };
            let p = depth.pixels[y * depth.width + x];
            let idepth = f64::from(p.smoothed);
            let in_keyframe = level.intrinsics.ray(x as f64, y as f64) / idepth;
            let world = world_from_keyframe.transform_vector(&in_keyframe);
            let depth_sigma = f64::from(p.var).sqrt() / (idepth * idepth);
            let ray_length = in_keyframe.norm() / in_keyframe.z.max(1e-9);
            let world_sigma = depth_sigma * ray_length * world_from_keyframe.scale;
            grid[by * gw + bx] = out.len() as u32;
            out.push(Candidate {
                keyframe: index,
                x,
                y,
                idepth,
                var: f64::from(p.var),
                world,
                world_var: world_sigma * world_sigma,
                outliers: 0,
            });
        }
    }
    gw
}

/// The merged map.
pub fn build(
    keyframes: &[Keyframe],
    camera: &Camera,
    revision: u64,
    options: &Options,
) -> SceneMap {
    let stride = options.snapshot_stride as usize;
    let mut candidates = Vec::new();
    let mut grids: Vec<(Vec<u32>, usize)> = Vec::with_capacity(keyframes.len());
    for (index, keyframe) in keyframes.iter().enumerate() {
        let mut grid = Vec::new();
        let width = candidates_of(index, keyframe, options, &mut grid, &mut candidates);
        grids.push((grid, width));
    }
    let mut parent: Vec<usize> = (0..candidates.len()).collect();
    let mut keyframes_of: Vec<Vec<u32>> =
        candidates.iter().map(|c| vec![c.keyframe as u32]).collect();
    // Join agreeing candidates of overlapping keyframes; count conflicts.
    let mut conflicts = vec![0u32; candidates.len()];
    for b in 0..keyframes.len() {
        let b_keyframe = &keyframes[b];
        for a in b.saturating_sub(MERGE_NEIGHBOURS)..b {
            let a_keyframe = &keyframes[a];
            let a_from_b: Sim3 =
                a_keyframe.world_from_keyframe.inverse() * b_keyframe.world_from_keyframe;
            let a_level = a_keyframe.frame.finest();
            let a_depth = &a_keyframe.depth;
            let (a_grid, a_grid_width) = &grids[a];
            for (c, candidate) in candidates
                .iter()
                .enumerate()
                .filter(|(_, c)| c.keyframe == b)
            {
                let in_b = b_keyframe
                    .frame
                    .finest()
                    .intrinsics
                    .ray(candidate.x as f64, candidate.y as f64)
                    / candidate.idepth;
                let in_a = a_from_b.transform_vector(&in_b);
                let Some((u, v)) = a_level.intrinsics.project(&in_a) else {
                    continue;
                };
                let (ix, iy) = (u.round(), v.round());
                if ix < 0.0 || iy < 0.0 || ix >= a_depth.width as f64 || iy >= a_depth.height as f64
                {
                    continue;
                }
                let (ix, iy) = (ix as usize, iy as usize);
                let there = a_depth.pixels[iy * a_depth.width + ix];
                if !there.valid || there.observations == 0 {
                    continue;
                }
                let predicted = 1.0 / in_a.z;
                let ratio = predicted / candidate.idepth;
                let predicted_var = candidate.var * ratio.powi(4);
                let gap = predicted - f64::from(there.smoothed);
                if gap * gap > 4.0 * (predicted_var + f64::from(there.var)) {
                    conflicts[c] += 1;
                    continue;
                }
                let cell = a_grid[(iy / stride) * a_grid_width + ix / stride];
                if cell != u32::MAX {
                    let other = &candidates[cell as usize];
                    let other_gap = predicted - other.idepth;
                    let pixel_gap = (u - other.x as f64).hypot(v - other.y as f64);
                    if pixel_gap <= 1.5
                        && other_gap * other_gap <= 4.0 * (predicted_var + other.var)
                    {
                        union(&mut parent, &mut keyframes_of, cell as usize, c);
                    }
                }
            }
        }
    }
    for (c, n) in conflicts.into_iter().enumerate() {
        candidates[c].outliers = n;
    }
    // The observers with their grey images and poses, once each.
    struct Seen<'a> {
        observer: &'a Observer,
        grey: GrayImage,
        world_from_frame: Sim3,
        frame_from_world: Sim3,
    }
    let observers: Vec<Vec<Seen>> = keyframes
        .iter()
        .map(|k| {
            kept_observers(k, options.observers_per_keyframe)
                .into_iter()
                .map(|o| {
                    let world_from_frame =
                        k.world_from_keyframe * Sim3::from_isometry(&o.keyframe_from_frame);
                    Seen {
                        observer: o,
                        grey: o.frame.colour.to_gray(),
                        world_from_frame,
                        frame_from_world: world_from_frame.inverse(),
                    }
                })
                .collect()
        })
        .collect();
    let mut clusters: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for c in 0..candidates.len() {
        let root = find(&mut parent, c);
        clusters.entry(root).or_default().push(c);
    }
    let keyframe_ids: Vec<u64> = keyframes.iter().map(|k| k.id()).collect();
    let mut used_observers: BTreeMap<(usize, usize), ()> = BTreeMap::new();
    let mut points = Vec::with_capacity(clusters.len());
    for (root, members) in clusters {
        let source = &candidates[root];
        let (mut weighted, mut weights) = (Vector3::zeros(), 0.0);
        for &m in &members {
            let w = 1.0 / candidates[m].world_var.max(1e-18);
            weighted += candidates[m].world * w;
            weights += w;
        }
        let position = weighted / weights;
        let mut observations: Vec<Observation> = Vec::new();
        let mut seen_keyframes: Vec<usize> = Vec::new();
        let mut outliers: u32 = 0;
        for &m in &members {
            let c = &candidates[m];
            outliers += c.outliers;
            if seen_keyframes.contains(&c.keyframe) {
                continue;
            }
            // Where the merged point projects: the members agree to within their variance.
            let keyframe_from_world = keyframes[c.keyframe].world_from_keyframe.inverse();
            let Some(pixel) = camera.project(&keyframe_from_world.transform_vector(&position))
            else {
                continue;
            };
            seen_keyframes.push(c.keyframe);
            observations.push(Observation {
                keyframe_id: keyframe_ids[c.keyframe],
                pixel: [pixel.x, pixel.y],
            });
        }
        if seen_keyframes.is_empty() {
            continue;
        }
        let mut inliers = observations.len() as u32;
        // The refining frames around the point's keyframes: theirs and their parents'.
        let source_keyframe = &keyframes[source.keyframe];
        let source_level = source_keyframe.frame.finest();
        let at = source.y * source_level.width + source.x;
        let reference = source_level.intensity[at];
        let [gx, gy] = source_level.gradient[at];
        let tolerance = options.observer_max_difference as f32
            + options.observer_gradient_factor as f32 * (gx * gx + gy * gy).sqrt();
        let mut around: Vec<usize> = Vec::new();
        for &k in &seen_keyframes {
            for c in [Some(k), keyframes[k].parent].into_iter().flatten() {
                if !around.contains(&c) {
                    around.push(c);
                }
            }
        }
        for k in around {
            for (i, seen) in observers[k].iter().enumerate() {
                let in_frame = seen.frame_from_world.transform_vector(&position);
                let Some(pixel) = camera.project(&in_frame) else {
                    continue;
                };
                if !camera.contains(&Point2::new(pixel.x, pixel.y)) {
                    continue;
                }
                let Some(value) = seen.grey.bilinear(pixel.x, pixel.y) else {
                    continue;
                };
                if (value as f32 - reference).abs() <= tolerance {
                    inliers += 1;
                    used_observers.insert((k, i), ());
                    observations.push(Observation {
                        keyframe_id: seen.observer.frame.index,
                        pixel: [pixel.x, pixel.y],
                    });
                } else {
                    outliers += 1;
                }
            }
        }
        if outliers > inliers || observations.len() < 2 || !position.iter().all(|v| v.is_finite()) {
            continue;
        }
        let colour = *source_keyframe
            .frame
            .colour
            .get(source.x as u32, source.y as u32)
            .unwrap_or(&[0, 0, 0]);
        let point_revision = seen_keyframes
            .iter()
            .map(|&k| keyframes[k].revision)
            .max()
            .unwrap_or(revision);
        points.push(MapPoint {
            id: (keyframe_ids[source.keyframe] << 24)
                | (source.y * source_level.width + source.x) as u64,
            position: [position.x, position.y, position.z],
            colour,
            observations: RVec::from(observations),
            inliers,
            outliers,
            created_at: source_keyframe.frame.timestamp,
            revision: point_revision,
        });
    }
    let mut map_keyframes: Vec<MapKeyframe> = keyframes
        .iter()
        .map(|k| MapKeyframe {
            id: k.id(),
            timestamp: k.frame.timestamp,
            world_from_camera: Se3::from_isometry(&k.world_from_keyframe.to_isometry()),
            camera: *camera,
            image: RArc::clone(&k.frame.colour),
            revision: k.revision,
        })
        .collect();
    for (k, i) in used_observers.keys() {
        let seen = &observers[*k][*i];
        map_keyframes.push(MapKeyframe {
            id: seen.observer.frame.index,
            timestamp: seen.observer.frame.timestamp,
            world_from_camera: Se3::from_isometry(&seen.world_from_frame.to_isometry()),
            camera: *camera,
            image: RArc::clone(&seen.observer.frame.colour),
            revision: keyframes[*k].revision,
        });
    }
    map_keyframes.sort_by_key(|k| k.id);
    SceneMap {
        revision,
        keyframes: RVec::from(map_keyframes),
        points: RVec::from(points),
        removed: RVec::new(),
    }
}
