//! More points for the reconstruction from a map's keyframes: corners weaker than a SLAM
//! system tracks, matched along the epipolar line between keyframes with the map's poses,
//! so the surface reaches the weakly textured parts of a scene (the table around a machine)
//! where the SLAM's own points are few. Works on any map whose keyframes carry images.
use std::collections::HashSet;

use nalgebra::{Isometry3, Point2, Point3};

use crate::{
    features::{
        epipolar::{self, EpipolarOptions},
        fast,
        patch::Patch,
        triangulate,
    },
    image::GrayImage,
    map::{MapPoint, Observation, SceneMap},
    Camera,
};

/// How the new points are found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DensifyOptions {
    /// At most one new point per cell of this many pixels, and none in a cell where a
    /// keyframe already sees a point.
    pub cell_px: u32,
    /// FAST threshold of the candidate corners (grey levels).
    pub fast_threshold: u8,
    /// Keyframes a corner is matched in: those sharing the most points with its own.
    pub partners: usize,
    /// Largest zero-mean SSD per sample of a match (grey levels²).
    pub max_zmssd_per_sample: f64,
    /// Smallest angle between the two rays of a new point (degrees).
    pub min_parallax_deg: f64,
    /// Largest distance (pixels) between a point's projection and where it was measured.
    pub max_reprojection_px: f64,
    /// Partners lie at least this share of the keyframe's median scene depth away.
    pub min_baseline_ratio: f64,
}

impl Default for DensifyOptions {
    fn default() -> Self {
        DensifyOptions {
            cell_px: 8,
            fast_threshold: 8,
            partners: 2,
            max_zmssd_per_sample: 100.0,
            min_parallax_deg: 1.0,
            max_reprojection_px: 2.0,
            min_baseline_ratio: 0.02,
        }
    }
}

const PATCH: usize = 8;

/// A keyframe as the search needs it.
struct View {
    id: u64,
    timestamp: f64,
    camera: Camera,
    camera_from_world: Isometry3<f64>,
    /// Its inverse, taken once: the rays and centres of every search start from it.
    world_from_camera: Isometry3<f64>,
    gray: GrayImage,
    /// Pixels where it sees the map's points, by point index.
    seen: Vec<(usize, Point2<f64>)>,
}

impl View {
    fn project(&self, point: &Point3<f64>) -> Option<Point2<f64>> {
        let in_camera = self.camera_from_world * point;
        if in_camera.z <= 0.0 {
            return None;
        }
        self.camera
            .project(&in_camera.coords)
            .filter(|p| self.camera.contains(p))
    }

    fn centre(&self) -> Point3<f64> {
        Point3::from(self.world_from_camera.translation.vector)
    }

    fn median_depth(&self, points: &[MapPoint]) -> Option<f64> {
        let mut depths: Vec<f64> = self
            .seen
            .iter()
            .map(|(i, _)| (self.camera_from_world * Point3::from(points[*i].position)).z)
            .filter(|z| *z > 0.0)
            .collect();
        if depths.is_empty() {
            return None;
        }
        depths.sort_by(f64::total_cmp);
        Some(depths[depths.len() / 2])
    }
}

fn views(map: &SceneMap) -> Vec<View> {
    let index: std::collections::BTreeMap<u64, usize> = map
        .keyframes
        .iter()
        .enumerate()
        .map(|(k, kf)| (kf.id, k))
        .collect();
    let mut views: Vec<View> = map
        .keyframes
        .iter()
        .map(|kf| {
            let camera_from_world = kf.world_from_camera.to_isometry().inverse();
            View {
                id: kf.id,
                timestamp: kf.timestamp,
                camera: kf.camera,
                camera_from_world,
                world_from_camera: camera_from_world.inverse(),
                gray: kf.image.to_gray(),
                seen: Vec::new(),
            }
        })
        .collect();
    for (i, point) in map.points.iter().enumerate() {
        for o in point.observations.iter() {
            if let Some(&k) = index.get(&o.keyframe_id) {
                views[k].seen.push((i, Point2::new(o.pixel[0], o.pixel[1])));
            }
        }
    }
    views
}

/// The keyframes view `k` is matched in: sharing the most points with it, then nearest.
fn partners(views: &[View], k: usize, depth: f64, options: &DensifyOptions) -> Vec<usize> {
    let own: HashSet<usize> = views[k].seen.iter().map(|(i, _)| *i).collect();
    let centre = views[k].centre();
    let mut ranked: Vec<(usize, usize)> = views
        .iter()
        .enumerate()
        .filter(|(j, other)| {
            *j != k && (other.centre() - centre).norm() >= options.min_baseline_ratio * depth
        })
        .map(|(j, other)| {
            let shared = other.seen.iter().filter(|(i, _)| own.contains(i)).count();
            (shared, j)
        })
        .filter(|(shared, _)| *shared > 0)
        .collect();
    ranked.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    ranked
        .into_iter()
        .take(options.partners)
        .map(|(_, j)| j)
        .collect()
}

/// The point nearest, in the least-squares sense, to the rays through the pixels where the
/// keyframes found it; `None` where the rays are (nearly) parallel.
fn closest_to_rays(views: &[View], found_in: &[(usize, Point2<f64>)]) -> Option<Point3<f64>> {
    let mut normal = nalgebra::Matrix3::<f64>::zeros();
    let mut right = nalgebra::Vector3::<f64>::zeros();
    for (j, at) in found_in {
        let view = &views[*j];
        let direction = (view.world_from_camera.rotation * view.camera.unproject(at)?).normalize();
        let across = nalgebra::Matrix3::identity() - direction * direction.transpose();
        normal += across;
        right += across * view.centre().coords;
    }
    // Two rays a degree apart leave the smallest eigenvalue near 3e-4; far below, they are
    // parallel and the depth unknown.
    if normal.symmetric_eigenvalues().min() < 1e-6 {
        return None;
    }
    normal.cholesky().map(|c| Point3::from(c.solve(&right)))
}

/// New points for `map`, keyframe by keyframe in order: its FAST corners, one per free
/// cell, found along the epipolar line in a partner keyframe and triangulated, then looked
/// for in every other keyframe that should see them: found, an observation and an inlier;
/// not found, an outlier, so the point filters judge them as they judge the SLAM's own.
/// Ids follow the map's largest. Deterministic: no randomness, a fixed order.
pub fn new_points(map: &SceneMap, options: &DensifyOptions) -> Vec<MapPoint> {
    let views = views(map);
    let cell = options.cell_px.max(1);
    let first_id = map.points.iter().map(|p| p.id + 1).max().unwrap_or(0);
    let max_score = options.max_zmssd_per_sample * (PATCH * PATCH) as f64;
    let mut made: Vec<MapPoint> = Vec::new();
    for (k, view) in views.iter().enumerate() {
        let Some(depth) = view.median_depth(&map.points) else {
            continue;
        };
        let mut occupied: HashSet<(u32, u32)> = view
            .seen
            .iter()
            .map(|(_, p)| (p.x as u32 / cell, p.y as u32 / cell))
            .collect();
        for point in &made {
            if let Some(p) = view.project(&Point3::from(point.position)) {
                occupied.insert((p.x as u32 / cell, p.y as u32 / cell));
            }
        }
        let corners: Vec<_> = fast::detect(&view.gray, options.fast_threshold)
            .into_iter()
            .filter(|c| !occupied.contains(&(c.x / cell, c.y / cell)))
            .collect();
        let corners = fast::spread(&corners, view.gray.width(), view.gray.height(), cell, 1);
        let partners = partners(&views, k, depth, options);
        let search = EpipolarOptions {
            min_depth: depth * 0.3,
            max_depth: depth * 3.0,
            patch_size: PATCH,
            max_score_per_sample: options.max_zmssd_per_sample,
            uniqueness: 1.4,
            warp_by_rotation: false,
        };
        let world_from_view = &view.world_from_camera;
        for corner in corners {
            let pixel = Point2::new(f64::from(corner.x), f64::from(corner.y));
            let Some(ray) = view.camera.unproject(&pixel) else {
                continue;
            };
            let matched = partners.iter().find_map(|&j| {
                let partner = &views[j];
                let found = epipolar::search(
                    &view.gray,
                    &view.camera,
                    pixel,
                    &partner.gray,
                    &partner.camera,
                    &(partner.camera_from_world * world_from_view),
                    &search,
                )?;
                let t = triangulate::midpoint(
                    &view.centre(),
                    &(world_from_view.rotation * ray),
                    &partner.centre(),
                    &(partner.world_from_camera.rotation
                        * partner.camera.unproject(&found.pixel)?),
                )?;
                let reprojects = |v: &View, measured: &Point2<f64>| {
                    v.project(&t.point)
                        .is_some_and(|p| (p - measured).norm() <= options.max_reprojection_px)
                };
                (t.parallax_deg >= options.min_parallax_deg
                    && reprojects(view, &pixel)
                    && reprojects(partner, &found.pixel))
                .then_some((j, found.pixel, t.point))
            });
            let Some((partner, partner_pixel, position)) = matched else {
                continue;
            };
            let Some(reference) = Patch::sample(&view.gray, pixel.x, pixel.y, PATCH) else {
                continue;
            };
            // Found in the partner; now in every other keyframe that should see it, the
            // point moved to fit all it was found in, twice: a closer estimate predicts
            // where to look in the keyframes farther away.
            let mut position = position;
            let mut found_in: Vec<(usize, Point2<f64>)> = Vec::new();
            for _ in 0..2 {
                found_in = vec![(k, pixel), (partner, partner_pixel)];
                for (j, other) in views.iter().enumerate() {
                    if j == k || j == partner {
                        continue;
                    }
                    let Some(predicted) = other.project(&position) else {
                        continue;
                    };
                    let found = epipolar::refine(&reference, &other.gray, predicted, PATCH).filter(
                        |(at, score)| {
                            *score <= max_score
                                && (at - predicted).norm() <= options.max_reprojection_px
                        },
                    );
                    if let Some((at, _)) = found {
                        found_in.push((j, at));
                    }
                }
                if let Some(fitted) = closest_to_rays(&views, &found_in) {
                    position = fitted;
                }
            }
            // Where the fitted point does not reproject, the keyframe did not see it.
            found_in.retain(|(j, at)| {
                views[*j]
                    .project(&position)
                    .is_some_and(|p| (p - at).norm() <= options.max_reprojection_px)
            });
            if found_in.len() < 2 {
                continue;
            }
            let visible = views
                .iter()
                .filter(|v| v.project(&position).is_some())
                .count()
                .max(found_in.len());
            let outliers = (visible - found_in.len()) as u32;
            let mut observations: Vec<Observation> = found_in
                .iter()
                .map(|(j, at)| Observation {
                    keyframe_id: views[*j].id,
                    pixel: [at.x, at.y],
                })
                .collect();
            observations.sort_by_key(|o| o.keyframe_id);
            let colour = map.keyframes[k]
                .image
                .get(corner.x, corner.y)
                .copied()
                .unwrap_or([0, 0, 0]);
            made.push(MapPoint {
                id: first_id + made.len() as u64,
                position: position.coords.into(),
                colour,
                inliers: observations.len() as u32,
                outliers,
                observations: observations.into(),
                created_at: view.timestamp,
                revision: map.revision,
            });
        }
    }
    made
}
