//! The tracker: from a prior pose (the motion model's or a relocalisation's), map points
//! projected and found by patch search in a coarse stage (few points, coarse levels, wide
//! radius) then a fine stage (many points, small radius), the pose by robust Gauss–Newton
//! after each; tracking quality from the share of points found; relocalisation priors from
//! small blurry images when lost.
use remar_core::{
    features::sbi,
    nalgebra::{Isometry3, Matrix2, Point2, Point3},
    Camera,
};

use crate::{
    frame::TrackingFrame,
    map::{Map, Measurement},
    options::Options,
    pose::{self, Match},
    search::{self, from_level, to_level, Template},
};

/// What one tracking attempt found.
pub struct Tracked {
    pub camera_from_world: Isometry3<f64>,
    /// Share of the fine stage's searched points found and kept as inliers.
    pub quality: f64,
    /// Points found (inliers), with where.
    pub found: Vec<(usize, Measurement)>,
    /// Points searched for and missed or rejected.
    pub missed: Vec<usize>,
    pub timings_ms: [f64; 3],
}

struct Candidate {
    point: usize,
    predicted: Point2<f64>,
    level: usize,
    warp: search::Warp,
}

fn candidates(
    map: &Map,
    camera: &Camera,
    frame: &TrackingFrame,
    camera_from_world: &Isometry3<f64>,
    only: Option<&[usize]>,
) -> Vec<Candidate> {
    let margin = search::PATCH as f64;
    let all: Vec<usize>;
    let list: &[usize] = match only {
        Some(list) => list,
        None => {
            all = (0..map.points.len()).collect();
            &all
        }
    };
    list.iter()
        .filter_map(|&i| {
            let p = &map.points[i];
            if p.bad {
                return None;
            }
            let in_camera = camera_from_world * Point3::from(p.position);
            let (predicted, jacobian) = camera.project_with_jacobian(&in_camera.coords)?;
            let inside = predicted.x >= margin
                && predicted.y >= margin
                && predicted.x < f64::from(camera.width) - margin
                && predicted.y < f64::from(camera.height) - margin;
            if !inside {
                return None;
            }
            let source = map.source_of(i);
            let warp = search::warp_with_jacobian(
                camera,
                &source,
                &p.position,
                camera_from_world,
                &jacobian,
            )?;
            let level = warp.search_level.min(frame.levels.len() - 1);
            Some(Candidate {
                point: i,
                predicted,
                level,
                warp,
            })
        })
        .collect()
}

/// The templates of earlier frames, as PTAM's patch finders keep theirs: a point's template
/// is sampled again only when its search level or its warp has changed noticeably since.
#[derive(Default)]
pub struct Templates {
    by_point: Vec<Option<CachedTemplate>>,
}

struct CachedTemplate {
    /// The point's id, checked so an entry never serves another point at its index.
    point_id: u64,
    level: usize,
    source_from_current: Matrix2<f64>,
    /// `None` where the warped patch was too flat to search for.
    template: Option<Template>,
}

/// A template is stale once the warp has moved one of its samples by more than this (source
/// pixels).
const STALE_SAMPLE_SHIFT_PX: f64 = 0.05;

impl Templates {
    /// The point's template for this candidate's warp, sampled again where stale.
    fn get(&mut self, map: &Map, candidate: &Candidate) -> Option<&Template> {
        if self.by_point.len() < map.points.len() {
            self.by_point.resize_with(map.points.len(), || None);
        }
        let point_id = map.points[candidate.point].id;
        let warp = &candidate.warp;
        let entry = &mut self.by_point[candidate.point];
        let fresh = entry.as_ref().is_some_and(|cached| {
            // The outermost samples lie (PATCH − 1) / 2 template pixels from the centre, each
            // 2^level current pixels.
            let change = cached.source_from_current - warp.source_from_current;
            let reach = search::HALF * f64::from(1u32 << warp.search_level);
            let shift = reach * (change.column(0).norm() + change.column(1).norm());
            cached.point_id == point_id
                && cached.level == warp.search_level
                && shift <= STALE_SAMPLE_SHIFT_PX
        });
        if !fresh {
            *entry = Some(CachedTemplate {
                point_id,
                level: warp.search_level,
                source_from_current: warp.source_from_current,
                template: Template::new(&map.source_of(candidate.point), warp),
            });
        }
        entry.as_ref().and_then(|cached| cached.template.as_ref())
    }
}

/// An even choice of at most `n` of `items`, keeping their order.
fn choose<T>(items: Vec<T>, n: usize) -> Vec<T> {
    if items.len() <= n {
        return items;
    }
    let step = items.len() as f64 / n as f64;
    let wanted: std::collections::BTreeSet<usize> =
        (0..n).map(|k| (k as f64 * step) as usize).collect();
    items
        .into_iter()
        .enumerate()
        .filter(|(i, _)| wanted.contains(i))
        .map(|(_, c)| c)
        .collect()
}

/// Searches for the chosen candidates; templates are made (or refreshed) for these only.
fn search_all(
    map: &Map,
    templates: &mut Templates,
    candidates: &[Candidate],
    frame: &TrackingFrame,
    radius_px: f64,
    options: &Options,
) -> Vec<(usize, Measurement)> {
    let max = (options.max_zmssd_per_sample * (search::PATCH * search::PATCH) as f64) as f32;
    candidates
        .iter()
        .filter_map(|c| {
            let template = templates.get(map, c)?;
            let radius = (radius_px / f64::from(1u32 << c.level)).max(2.0);
            let (found, _) = template.find(
                frame.level(c.level),
                to_level(c.predicted, c.level),
                radius,
                max,
            )?;
            Some((
                c.point,
                Measurement {
                    pixel: from_level(found, c.level),
                    level: c.level,
                },
            ))
        })
        .collect()
}

fn matches(map: &Map, found: &[(usize, Measurement)]) -> Vec<Match> {
    found
        .iter()
        .map(|(p, m)| Match {
            point: map.points[*p].position,
            pixel: m.pixel,
            sigma: f64::from(1u32 << m.level),
        })
        .collect()
}

/// Tracks `frame` against the map from the prior pose; `radius_scale` widens the searches
/// (relocalisation). With `motion_prior_steps` (the frame intervals the prior pose was
/// predicted over), the refinement also holds the pose near the prior by the options'
/// motion prior.
pub fn track(
    map: &Map,
    templates: &mut Templates,
    camera: &Camera,
    frame: &TrackingFrame,
    prior: Isometry3<f64>,
    radius_scale: f64,
    motion_prior_steps: Option<f64>,
    options: &Options,
) -> Option<Tracked> {
    // The prediction's uncertainty grows with the frame intervals it spans.
    let sigmas = options.motion_prior_sigmas();
    let gaussian = motion_prior_steps
        .filter(|_| sigmas.iter().any(|s| *s > 0.0))
        .map(|steps| pose::Prior {
            camera_from_world: prior,
            sigmas: sigmas * steps.max(1.0),
        });
    let mut timings = [0.0; 3];
    let clock = std::time::Instant::now();
    let mut pose_estimate = prior;
    // Coarse stage.
    let coarse: Vec<Candidate> = candidates(map, camera, frame, &pose_estimate, None)
        .into_iter()
        .filter(|c| c.level >= 2)
        .collect();
    let coarse = choose(coarse, options.coarse_points);
    let coarse_found = search_all(
        map,
        templates,
        &coarse,
        frame,
        options.coarse_radius_px * radius_scale,
        options,
    );
    if coarse_found.len() >= 10 {
        let (refined, _) = pose::refine(
            camera,
            pose_estimate,
            &matches(map, &coarse_found),
            10,
            gaussian.as_ref(),
        );
        pose_estimate = refined;
    }
    timings[0] = clock.elapsed().as_secs_f64() * 1e3;
    // Fine stage.
    let clock = std::time::Instant::now();
    let fine = choose(
        candidates(map, camera, frame, &pose_estimate, None),
        options.fine_points,
    );
    let attempted: Vec<usize> = fine.iter().map(|c| c.point).collect();
    let found = search_all(
        map,
        templates,
        &fine,
        frame,
        options.fine_radius_px * radius_scale,
        options,
    );
    timings[1] = clock.elapsed().as_secs_f64() * 1e3;
    let clock = std::time::Instant::now();
    if found.len() < 10 {
        return None;
    }
    let (refined, inliers) = pose::refine(
        camera,
        pose_estimate,
        &matches(map, &found),
        10,
        gaussian.as_ref(),
    );
    timings[2] = clock.elapsed().as_secs_f64() * 1e3;
    let kept: Vec<(usize, Measurement)> = found
        .iter()
        .zip(&inliers)
        .filter(|(_, &ok)| ok)
        .map(|(f, _)| *f)
        .collect();
    let kept_set: std::collections::HashSet<usize> = kept.iter().map(|(p, _)| *p).collect();
    let missed = attempted
        .iter()
        .copied()
        .filter(|p| !kept_set.contains(p))
        .collect();
    Some(Tracked {
        camera_from_world: refined,
        quality: kept.len() as f64 / attempted.len().max(1) as f64,
        found: kept,
        missed,
        timings_ms: timings,
    })
}

/// Relocalisation prior (PTAM): the keyframe whose small blurry image is closest, and the
/// rotation that explains the image motion between the two small images.
pub fn relocalisation_prior(
    map: &Map,
    camera: &Camera,
    frame: &TrackingFrame,
    options: &Options,
) -> Option<Isometry3<f64>> {
    let (best, difference) = map
        .keyframes
        .iter()
        .enumerate()
        .filter(|(_, kf)| kf.frame.sbi.len() == frame.sbi.len())
        .map(|(k, kf)| {
            let ssd: f32 = kf
                .frame
                .sbi
                .iter()
                .zip(&frame.sbi)
                .map(|(a, b)| (a - b).powi(2))
                .sum();
            (k, f64::from(ssd) / frame.sbi.len().max(1) as f64)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    crate::verbose(|| {
        format!(
        "ptam: relocalisation: keyframe {best} is nearest, small-image difference {difference:.0}"
    )
    });
    if options
        .relocalise_max_sbi_difference
        .is_some_and(|limit| difference > limit)
    {
        return None;
    }
    let kf = &map.keyframes[best];
    let rotation = sbi::rotation(camera, &kf.frame.sbi, &frame.sbi, frame.sbi_size);
    Some(Isometry3::from_parts(Default::default(), rotation) * kf.camera_from_world)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{KeyframeData, PointData};
    use remar_core::{abi_stable::std_types::RArc, nalgebra::Vector3};

    fn map_with_one_point(point_id: u64) -> Map {
        let image = search::marked_texture(96, 5);
        let keyframe = KeyframeData {
            id: 0,
            timestamp: 0.0,
            camera_from_world: Isometry3::identity(),
            frame: std::sync::Arc::new(TrackingFrame::new(&image, &[10, 15, 15, 10])),
            image: RArc::new(image),
            revision: 1,
            measurements: Default::default(),
        };
        let point = PointData {
            id: point_id,
            position: Vector3::new(0.0, 0.0, 2.0),
            source: 0,
            source_level: 0,
            source_pixel: Point2::new(47.3, 51.8),
            colour: [0; 3],
            inliers: 0,
            outliers: 0,
            created_at: 0.0,
            revision: 1,
            bad: false,
        };
        Map {
            keyframes: vec![keyframe],
            points: vec![point],
            ..Map::default()
        }
    }

    fn candidate(source_from_current: Matrix2<f64>) -> Candidate {
        Candidate {
            point: 0,
            predicted: Point2::new(48.0, 48.0),
            level: 0,
            warp: search::Warp {
                source_from_current,
                search_level: 0,
            },
        }
    }

    #[test]
    fn a_template_is_kept_until_its_warp_moves_a_sample_by_a_twentieth_of_a_pixel() {
        let map = map_with_one_point(7);
        let fresh = |m: Matrix2<f64>| Template::new(&map.source_of(0), &candidate(m).warp);
        let mut templates = Templates::default();
        let first = Matrix2::new(1.0, 0.1, -0.1, 1.0);
        let kept = templates.get(&map, &candidate(first)).cloned();
        assert!(kept.is_some() && kept == fresh(first));
        // 0.01 in one column moves the outermost sample (3.5 px out) by 0.035 px: kept.
        let nudged = first + Matrix2::new(0.01, 0.0, 0.0, 0.0);
        assert_ne!(fresh(nudged), kept, "the nudge changes a fresh template");
        assert_eq!(templates.get(&map, &candidate(nudged)).cloned(), kept);
        // 0.02 moves it by 0.07 px: sampled again.
        let moved = first + Matrix2::new(0.02, 0.0, 0.0, 0.0);
        assert_eq!(
            templates.get(&map, &candidate(moved)).cloned(),
            fresh(moved)
        );
        // Another point at the same index (a reset map) gets its own entry.
        let other = map_with_one_point(8);
        assert_eq!(
            templates.get(&other, &candidate(moved)).cloned(),
            fresh(moved)
        );
        assert_eq!(templates.by_point[0].as_ref().map(|c| c.point_id), Some(8));
        // So does another search level.
        let mut coarser = candidate(moved);
        coarser.warp.search_level = 1;
        let expected = Template::new(&other.source_of(0), &coarser.warp);
        assert_ne!(expected, fresh(moved));
        assert_eq!(templates.get(&other, &coarser).cloned(), expected);
    }
}
