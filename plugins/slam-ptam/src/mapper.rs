//! Map making: a keyframe joins with what the tracker found in it; new points come from
//! FAST corners matched along the epipolar curve in the nearest keyframe, else in those
//! sharing the most points with it; points are re-found in further keyframes; bundle
//! adjustment, local after each keyframe and global at the end, moves keyframes and points;
//! points the tracker keeps missing retire.
use std::{
    collections::{BTreeSet, HashSet},
    sync::Arc,
};

use remar_core::{
    abi_stable::std_types::RArc,
    features::{
        epipolar::{self, EpipolarOptions},
        fast::{self, Corner},
        triangulate,
    },
    image::{GrayImage, RgbImage},
    nalgebra::{Isometry3, Point2, Point3, Vector3},
    Camera,
};

use crate::{
    bundle::{self, Problem},
    frame::TrackingFrame,
    map::{Map, Measurement, PointData},
    options::Options,
    search::{self, from_level, to_level, Template},
};

/// Smaller eigenvalue of the structure tensor over the 8×8 window at (x, y), per pixel.
fn shi_tomasi(image: &GrayImage, x: u32, y: u32) -> f64 {
    let (w, h) = (image.width(), image.height());
    if x < 5 || y < 5 || x + 5 >= w || y + 5 >= h {
        return 0.0;
    }
    let at = |x: u32, y: u32| f64::from(image.data()[(y * w + x) as usize]);
    let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
    for v in y - 4..y + 4 {
        for u in x - 4..x + 4 {
            let gx = 0.5 * (at(u + 1, v) - at(u - 1, v));
            let gy = 0.5 * (at(u, v + 1) - at(u, v - 1));
            xx += gx * gx;
            xy += gx * gy;
            yy += gy * gy;
        }
    }
    let (xx, xy, yy) = (xx / 64.0, xy / 64.0, yy / 64.0);
    let trace = xx + yy;
    let det = xx * yy - xy * xy;
    0.5 * (trace - (trace * trace - 4.0 * det).max(0.0).sqrt())
}

/// Finds a point in a keyframe near its projection; the measurement when found.
pub fn find_in_keyframe(
    map: &Map,
    camera: &Camera,
    point: usize,
    keyframe: usize,
    radius_px: f64,
    options: &Options,
) -> Option<Measurement> {
    let p = &map.points[point];
    let kf = &map.keyframes[keyframe];
    let pixel = camera.project(&(kf.camera_from_world * Point3::from(p.position)).coords)?;
    let source = map.source_of(point);
    let warp = search::warp(camera, &source, &p.position, &kf.camera_from_world)?;
    let template = Template::new(&source, &warp)?;
    let level = warp.search_level;
    let radius = (radius_px / f64::from(1u32 << level)).max(2.0);
    let max = (options.max_zmssd_per_sample * (search::PATCH * search::PATCH) as f64) as f32;
    let (found, _) = template.find(kf.frame.level(level), to_level(pixel, level), radius, max)?;
    Some(Measurement {
        pixel: from_level(found, level),
        level,
    })
}

/// The keyframes new points of `keyframe` are searched in, in order: its nearest (PTAM's
/// choice), then up to `extra` of those sharing the most points with it (their views
/// overlap; under rotation the nearest may look elsewhere) with a baseline of at least
/// `min_baseline_ratio` of the scene depth.
fn partners(
    map: &Map,
    keyframe: usize,
    nearest: usize,
    depth: f64,
    extra: usize,
    min_baseline_ratio: f64,
) -> Vec<usize> {
    let kf = &map.keyframes[keyframe];
    let centre = kf.centre();
    let mut ranked: Vec<(usize, f64, usize)> = map
        .keyframes
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != keyframe && *k != nearest)
        .map(|(k, other)| {
            let shared = kf
                .measurements
                .keys()
                .filter(|p| other.measurements.contains_key(p))
                .count();
            (shared, (other.centre() - centre).norm(), k)
        })
        .filter(|(shared, baseline, _)| *shared > 0 && *baseline >= min_baseline_ratio * depth)
        .collect();
    ranked.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
    std::iter::once(nearest)
        .chain(ranked.into_iter().take(extra).map(|(_, _, k)| k))
        .collect()
}

/// New points from the corners of keyframe `keyframe`, each matched along its epipolar
/// curve in the first of its partner keyframes where it is found.
pub fn add_new_points(map: &mut Map, camera: &Camera, keyframe: usize, options: &Options) -> usize {
    match NewPointSearch::plan(map, keyframe, options) {
        Some(search) => {
            let found = search.run(camera, options);
            add_points(map, found)
        }
        None => 0,
    }
}

/// What the search for a keyframe's new points reads, taken from the map (the pyramids
/// shared, not copied) so that the search, the costly part of a keyframe's insertion, runs
/// without holding the map's lock while the tracker waits for it.
pub struct NewPointSearch {
    keyframe: usize,
    frame: Arc<TrackingFrame>,
    image: RArc<RgbImage>,
    camera_from_world: Isometry3<f64>,
    timestamp: f64,
    /// The 8×8 cells that already hold a point the tracker measured.
    occupied: HashSet<(i64, i64)>,
    depth: f64,
    partners: Vec<Partner>,
}

/// A partner keyframe: its pyramid, its pose in the world (both ways, once, not per corner)
/// and relative to the new keyframe.
struct Partner {
    index: usize,
    frame: Arc<TrackingFrame>,
    camera_from_world: Isometry3<f64>,
    world_from_camera: Isometry3<f64>,
    other_from_this: Isometry3<f64>,
}

/// The points a search found in the new keyframe.
pub struct NewPoints {
    keyframe: usize,
    timestamp: f64,
    made: Vec<NewPoint>,
}

struct NewPoint {
    position: Vector3<f64>,
    level: usize,
    /// Level-0 pixel in the new keyframe.
    pixel: Point2<f64>,
    /// The partner keyframe it was found in, and where.
    partner: usize,
    partner_pixel: Point2<f64>,
    colour: [u8; 3],
}

impl NewPointSearch {
    /// `None` when the map holds no other keyframe to match in.
    pub fn plan(map: &Map, keyframe: usize, options: &Options) -> Option<NewPointSearch> {
        let nearest = map
            .nearest_keyframes(&map.keyframes[keyframe].centre())
            .into_iter()
            .find(|&k| k != keyframe)?;
        let depth = map
            .median_depth(keyframe)
            .or_else(|| map.median_depth(nearest))
            .unwrap_or(1.0);
        let kf = &map.keyframes[keyframe];
        let partners = partners(
            map,
            keyframe,
            nearest,
            depth,
            options.new_point_partners,
            options.new_point_min_baseline_ratio,
        )
        .into_iter()
        .map(|index| {
            let other = &map.keyframes[index];
            Partner {
                index,
                frame: other.frame.clone(),
                camera_from_world: other.camera_from_world,
                world_from_camera: other.camera_from_world.inverse(),
                other_from_this: other.camera_from_world * kf.camera_from_world.inverse(),
            }
        })
        .collect();
        Some(NewPointSearch {
            keyframe,
            frame: kf.frame.clone(),
            image: kf.image.clone(),
            camera_from_world: kf.camera_from_world,
            timestamp: kf.timestamp,
            occupied: kf
                .measurements
                .values()
                .map(|m| ((m.pixel.x / 8.0) as i64, (m.pixel.y / 8.0) as i64))
                .collect(),
            depth,
            partners,
        })
    }

    pub fn run(&self, camera: &Camera, options: &Options) -> NewPoints {
        let world_from_this = self.camera_from_world.inverse();
        let mut made = Vec::new();
        for level in 0..self.frame.levels.len().min(4) {
            let scale = f64::from(1u32 << level);
            let level_camera = camera.scaled(1.0 / scale);
            let image = &self.frame.level(level).image;
            let corners: Vec<Corner> = self
                .frame
                .level(level)
                .corners
                .iter()
                .map(|&(x, y)| Corner { x, y, score: 0 })
                .filter(|c| {
                    let p = from_level(Point2::new(f64::from(c.x), f64::from(c.y)), level);
                    !self
                        .occupied
                        .contains(&((p.x / 8.0) as i64, (p.y / 8.0) as i64))
                })
                .map(|c| Corner {
                    score: (shi_tomasi(image, c.x, c.y).min(65535.0)) as u16,
                    ..c
                })
                .filter(|c| f64::from(c.score) >= options.min_shi_tomasi)
                .collect();
            let corners = fast::spread(
                &corners,
                image.width(),
                image.height(),
                options.new_point_cell_px,
                1,
            );
            let search_options = EpipolarOptions {
                min_depth: self.depth * 0.3,
                max_depth: self.depth * 3.0,
                patch_size: search::PATCH,
                max_score_per_sample: options.new_point_max_zmssd_per_sample,
                uniqueness: 1.4,
                warp_by_rotation: options.new_point_warp_by_rotation,
            };
            let (tried, before) = (corners.len(), made.len());
            for corner in corners {
                let pixel_level = Point2::new(f64::from(corner.x), f64::from(corner.y));
                let pixel = from_level(pixel_level, level);
                let Some(ray) = camera.unproject(&pixel) else {
                    continue;
                };
                let found_in_partner = self.partners.iter().find_map(|partner| {
                    let found = epipolar::search(
                        image,
                        &level_camera,
                        pixel_level,
                        &partner.frame.level(level).image,
                        &level_camera,
                        &partner.other_from_this,
                        &search_options,
                    )?;
                    let other_pixel = from_level(found.pixel, level);
                    let other_ray = camera.unproject(&other_pixel)?;
                    let world_from_other = &partner.world_from_camera;
                    let t = triangulate::midpoint(
                        &Point3::from(world_from_this.translation.vector),
                        &(world_from_this.rotation * ray),
                        &Point3::from(world_from_other.translation.vector),
                        &(world_from_other.rotation * other_ray),
                    )?;
                    if t.parallax_deg < 0.5 {
                        return None;
                    }
                    let reprojects = |pose: &Isometry3<f64>, measured: &Point2<f64>| {
                        camera
                            .project(&(pose * t.point).coords)
                            .is_some_and(|p| (p - measured).norm() < 2.0 * scale)
                    };
                    (reprojects(&self.camera_from_world, &pixel)
                        && reprojects(&partner.camera_from_world, &other_pixel))
                    .then_some((partner.index, other_pixel, t.point))
                });
                let Some((partner, other_pixel, point)) = found_in_partner else {
                    continue;
                };
                let colour = *self
                    .image
                    .get(pixel.x.round() as u32, pixel.y.round() as u32)
                    .unwrap_or(&[0, 0, 0]);
                made.push(NewPoint {
                    position: point.coords,
                    level,
                    pixel,
                    partner,
                    partner_pixel: other_pixel,
                    colour,
                });
            }
            crate::verbose(|| {
                format!(
                "ptam: keyframe {}: level {level}: {} new points from {tried} corners, {} partners",
                self.keyframe,
                made.len() - before,
                self.partners.len()
            )
            });
        }
        NewPoints {
            keyframe: self.keyframe,
            timestamp: self.timestamp,
            made,
        }
    }
}

/// Adds what a search found to the map, measured in the new keyframe and the partner
/// where it was found; the number of points.
pub fn add_points(map: &mut Map, found: NewPoints) -> usize {
    let NewPoints {
        keyframe,
        timestamp,
        made,
    } = found;
    let count = made.len();
    let revision = map.bump();
    for NewPoint {
        position,
        level,
        pixel,
        partner,
        partner_pixel,
        colour,
    } in made
    {
        let index = map.points.len();
        map.points.push(PointData {
            id: index as u64,
            position,
            source: keyframe,
            source_level: level,
            source_pixel: pixel,
            colour,
            inliers: 0,
            outliers: 0,
            created_at: timestamp,
            revision,
            bad: false,
        });
        map.keyframes[keyframe]
            .measurements
            .insert(index, Measurement { pixel, level });
        map.keyframes[partner].measurements.insert(
            index,
            Measurement {
                pixel: partner_pixel,
                level,
            },
        );
    }
    count
}

/// Data association refinement: points not yet measured in the given keyframes are
/// searched for there near their projection.
pub fn refind(
    map: &mut Map,
    camera: &Camera,
    points: &[usize],
    keyframes: &[usize],
    options: &Options,
) -> usize {
    let mut found = Vec::new();
    for &k in keyframes {
        for &p in points {
            if map.points[p].bad || map.keyframes[k].measurements.contains_key(&p) {
                continue;
            }
            if let Some(m) = find_in_keyframe(map, camera, p, k, 4.0, options) {
                found.push((k, p, m));
            }
        }
    }
    let count = found.len();
    if count > 0 {
        let revision = map.bump();
        for (k, p, m) in found {
            map.keyframes[k].measurements.insert(p, m);
            map.points[p].revision = revision;
        }
    }
    count
}

/// Bundle-adjusts the keyframes in `moving` (all but the first when `None`) and the points
/// they measure, the other keyframes that see those points held fixed; drops measurements
/// beyond 2.45 σ and retires points left with fewer than two.
pub fn bundle_adjust(
    map: &mut Map,
    camera: &Camera,
    moving: Option<&[usize]>,
    iterations: usize,
) -> bundle::Summary {
    let Some(mut job) = BundleJob::new(map, moving) else {
        return bundle::Summary::default();
    };
    let summary = job.solve(camera, iterations);
    job.apply(map);
    summary
}

/// A bundle adjustment's inputs copied out of the map, so that it can be solved while the
/// map is in use elsewhere (the tracker, in threaded mode) and its result written back.
/// Between the copy and the write-back only the tracker's counts may change; the mapping
/// side, the only one that adds or retires, waits.
pub struct BundleJob {
    moving: BTreeSet<usize>,
    point_slot: std::collections::BTreeMap<usize, usize>,
    /// Per measurement: (keyframe, point index in the map).
    owners: Vec<(usize, usize)>,
    camera_from_world: Vec<Isometry3<f64>>,
    fixed: Vec<bool>,
    points: Vec<remar_core::nalgebra::Vector3<f64>>,
    measurements: Vec<bundle::Measurement>,
    outliers: Vec<usize>,
}

impl BundleJob {
    /// `None` when the keyframes in `moving` measure no point.
    pub fn new(map: &Map, moving: Option<&[usize]>) -> Option<BundleJob> {
        let moving: BTreeSet<usize> = match moving {
            Some(list) => list.iter().copied().filter(|&k| k != 0).collect(),
            None => (1..map.keyframes.len()).collect(),
        };
        let points: BTreeSet<usize> = moving
            .iter()
            .flat_map(|&k| map.keyframes[k].measurements.keys().copied())
            .filter(|&p| !map.points[p].bad)
            .collect();
        if points.is_empty() {
            return None;
        }
        let point_slot: std::collections::BTreeMap<usize, usize> = points
            .iter()
            .enumerate()
            .map(|(slot, &p)| (p, slot))
            .collect();
        let mut measurements = Vec::new();
        let mut owners = Vec::new();
        for (k, kf) in map.keyframes.iter().enumerate() {
            for (&p, m) in &kf.measurements {
                if let Some(&slot) = point_slot.get(&p) {
                    measurements.push(bundle::Measurement {
                        keyframe: k,
                        point: slot,
                        pixel: m.pixel,
                        sigma: f64::from(1u32 << m.level),
                    });
                    owners.push((k, p));
                }
            }
        }
        Some(BundleJob {
            camera_from_world: map
                .keyframes
                .iter()
                .map(|kf| kf.camera_from_world)
                .collect(),
            fixed: (0..map.keyframes.len())
                .map(|k| !moving.contains(&k))
                .collect(),
            points: points.iter().map(|&p| map.points[p].position).collect(),
            moving,
            point_slot,
            owners,
            measurements,
            outliers: Vec::new(),
        })
    }

    /// Runs up to `iterations` more Levenberg–Marquardt iterations.
    pub fn solve(&mut self, camera: &Camera, iterations: usize) -> bundle::Summary {
        let mut problem = Problem {
            camera,
            camera_from_world: std::mem::take(&mut self.camera_from_world),
            fixed: std::mem::take(&mut self.fixed),
            points: std::mem::take(&mut self.points),
            measurements: std::mem::take(&mut self.measurements),
        };
        let summary = problem.solve(iterations);
        // √χ²₂(95 %) ≈ 2.45 σ.
        self.outliers = problem.outliers(2.45);
        self.camera_from_world = problem.camera_from_world;
        self.fixed = problem.fixed;
        self.points = problem.points;
        self.measurements = problem.measurements;
        summary
    }

    /// Writes the adjusted keyframes and points into `map`, drops the outlying
    /// measurements, and retires points left with fewer than two.
    pub fn apply(self, map: &mut Map) {
        let revision = map.bump();
        for &k in &self.moving {
            map.keyframes[k].camera_from_world = self.camera_from_world[k];
            map.keyframes[k].revision = revision;
        }
        for (&p, &slot) in &self.point_slot {
            map.points[p].position = self.points[slot];
            map.points[p].revision = revision;
        }
        for &k in &self.outliers {
            let (keyframe, point) = self.owners[k];
            map.keyframes[keyframe].measurements.remove(&point);
        }
        let mut counts = vec![0usize; map.points.len()];
        for kf in &map.keyframes {
            for &p in kf.measurements.keys() {
                counts[p] += 1;
            }
        }
        for &p in self.point_slot.keys() {
            if counts[p] < 2 {
                map.retire(p);
            }
        }
    }
}

/// The retirement rule on the tracker's counts, over the whole map.
pub fn retire_missed_points(map: &mut Map, options: &Options) -> usize {
    map.retire_condemned(0..map.points.len(), options.retire_min_outliers)
}

/// The keyframes a local bundle adjustment moves: the new one and its nearest.
pub fn local_window(map: &Map, keyframe: usize, neighbours: usize) -> Vec<usize> {
    let centre = map.keyframes[keyframe].centre();
    let mut window: Vec<usize> = map
        .nearest_keyframes(&centre)
        .into_iter()
        .take(neighbours + 1)
        .collect();
    if !window.contains(&keyframe) {
        window.push(keyframe);
    }
    window
}
