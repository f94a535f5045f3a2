//! The CPU executor: rasterises the mesh into the virtual view, then for every pixel picks
//! the views that see its surface point, chooses each view's filter footprint and blends.
//! It is the reference every other executor is tested against.
use rayon::prelude::*;
use remar_core::{
    nalgebra::{Isometry3, Point2, Point3, Vector3},
    roles::RenderedView,
    simd::{self, Build},
    synthetic::raster,
    Camera, DepthImage, GrayImage, PluginError, RgbImage,
};

use crate::{
    candidates::{CandidateViews, Seen, LANES},
    options::{Footprint, Mode, Options},
    scene::{Scene, View},
    weights::{self, Candidate},
};

/// Renders the scene seen by `camera` from `world_from_camera`.
pub fn render(
    scene: &Scene,
    options: &Options,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
) -> Result<RenderedView, PluginError> {
    render_by(scene, options, camera, world_from_camera, Build::Detected)
}

fn render_by(
    scene: &Scene,
    options: &Options,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
    build: Build,
) -> Result<RenderedView, PluginError> {
    let camera_from_world = world_from_camera.inverse();
    let pinhole = raster::Pinhole::of(camera);
    let (model_depth, triangle_ids) = raster::render_depth_and_ids(
        &scene.positions,
        &scene.triangles,
        &pinhole,
        &camera_from_world,
    );
    let frame = VirtualView {
        camera,
        world_from_camera,
        centre: Point3::from(world_from_camera.translation.vector),
        focal: camera.intrinsics().0,
        depth: &model_depth,
        triangle_ids: &triangle_ids,
        edge_lengths: &scene.edge_lengths,
        options,
    };
    let candidates = CandidateViews::new(scene, candidate_views(scene, options, world_from_camera));
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut colour = vec![[0u8; 3]; w * h];
    let mut coverage = vec![0u8; w * h];
    let mut depth = vec![0f32; w * h];
    colour
        .par_chunks_mut(w)
        .zip(coverage.par_chunks_mut(w))
        .zip(depth.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((colour, coverage), depth))| {
            // About a tenth faster with AVX2 and FMA (the same pixels): what the closure
            // inlines, `shade` and all beneath it, is compiled for them (see `simd::run`).
            simd::run(
                build,
                #[inline(always)]
                || {
                    let mut scratch = Scratch::default();
                    for x in 0..colour.len() {
                        let pixel = Point2::new(x as f64, y as f64);
                        let Some(point) = frame.surface_point(&pixel) else {
                            continue;
                        };
                        if let Some(rgb) = shade(scene, &frame, &point, &candidates, &mut scratch) {
                            colour[x] = rgb;
                            coverage[x] = 255;
                            depth[x] = point.depth as f32;
                        }
                    }
                },
            );
        });
    let internal = |e: remar_core::image::ImageError| PluginError::internal(e.to_string());
    Ok(RenderedView {
        image: RgbImage::from_vec(camera.width, camera.height, colour).map_err(internal)?,
        coverage: GrayImage::from_vec(camera.width, camera.height, coverage).map_err(internal)?,
        depth: DepthImage::from_vec(camera.width, camera.height, depth).map_err(internal)?,
    })
}

/// The view being rendered and the mesh's depth in it (ideal pinhole).
struct VirtualView<'a> {
    camera: &'a Camera,
    world_from_camera: &'a Isometry3<f64>,
    centre: Point3<f64>,
    focal: f64,
    depth: &'a DepthImage,
    triangle_ids: &'a [u32],
    edge_lengths: &'a [f64],
    options: &'a Options,
}

/// The surface point a virtual pixel shows.
struct SurfacePoint {
    world: Point3<f64>,
    /// Unit direction of the viewing ray, in the world frame.
    direction: Vector3<f64>,
    /// Depth along the optical axis.
    depth: f64,
    /// How far (map units, along the ray) the true surface may lie from it.
    uncertainty: f64,
}

impl VirtualView<'_> {
    #[inline(always)]
    fn surface_point(&self, pixel: &Point2<f64>) -> Option<SurfacePoint> {
        // One inversion of the lens model gives both the ray and where the ideal pinhole
        // (the depth buffer's camera) sees it.
        let n = self.camera.pixel_to_normalised(pixel)?;
        let (fx, fy, cx, cy) = self.camera.intrinsics();
        let ideal = Point2::new(fx * n.x + cx, fy * n.y + cy);
        if ideal.x < -0.5 || ideal.y < -0.5 {
            return None;
        }
        let (xi, yi) = ((ideal.x + 0.5) as u32, (ideal.y + 0.5) as u32);
        let depth = f64::from(*self.depth.get(xi, yi)?);
        if depth <= 0.0 {
            return None;
        }
        let triangle = self.triangle_ids[(yi * self.depth.width() + xi) as usize];
        let edge = self
            .edge_lengths
            .get(triangle as usize)
            .copied()
            .unwrap_or(0.0);
        let in_camera = Vector3::new(n.x, n.y, 1.0) * depth;
        let range = in_camera.norm();
        let world = self.world_from_camera * Point3::from(in_camera);
        Some(SurfacePoint {
            world,
            direction: (world - self.centre) / range,
            depth,
            uncertainty: self.options.depth_uncertainty_ratio * range
                + self.options.depth_uncertainty
                + self.options.edge_uncertainty * edge,
        })
    }
}

/// The views worth testing this frame: ranked by their penalty at the point of the virtual
/// camera's optical axis nearest the mesh's centre. The GPU executor takes the same list.
pub fn candidate_views(
    scene: &Scene,
    options: &Options,
    world_from_camera: &Isometry3<f64>,
) -> Vec<usize> {
    let centre = Point3::from(world_from_camera.translation.vector);
    let axis = world_from_camera.rotation * Vector3::z();
    let along = (scene.centre - centre).dot(&axis).max(0.1);
    let target = centre + axis * along;
    let mut ranked: Vec<(f64, usize)> = scene
        .views
        .iter()
        .enumerate()
        .map(|(i, view)| {
            let p = weights::penalty(&target, &centre, &view.centre, options.resolution_weight);
            (p, i)
        })
        .collect();
    ranked.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let keep = if options.candidate_views == 0 {
        ranked.len()
    } else {
        options.candidate_views.min(ranked.len())
    };
    ranked.into_iter().take(keep).map(|(_, i)| i).collect()
}

/// Whether a view sees the point, and where: its depth map must agree and the point must
/// project inside its image.
#[inline(always)]
fn sight(
    view: &View,
    index: usize,
    penalty: f64,
    (ideal, z): (Point2<f64>, f64),
    point: &SurfacePoint,
    options: &Options,
) -> Option<Candidate> {
    if z <= 0.0 {
        return None;
    }
    if ideal.x < -0.5 || ideal.y < -0.5 {
        return None;
    }
    // Truncation rounds here: both are at least −0.5.
    let (u, v) = ((ideal.x + 0.5) as u32, (ideal.y + 0.5) as u32);
    let seen = f64::from(*view.depth.get(u, v)?);
    if seen <= 0.0 || (z - seen).abs() > options.visibility_tolerance * seen {
        return None;
    }
    let pixel = if view.distorted {
        view.camera
            .project(&(view.camera_from_world * point.world).coords)?
    } else {
        ideal
    };
    if !view.camera.contains(&pixel) {
        return None;
    }
    let fade = if options.border_fade_px > 0.0 {
        let inside = (pixel.x + 0.5)
            .min(pixel.y + 0.5)
            .min(view.camera.width as f64 - 0.5 - pixel.x)
            .min(view.camera.height as f64 - 0.5 - pixel.y);
        (inside / options.border_fade_px).clamp(0.0, 1.0)
    } else {
        1.0
    };
    Some(Candidate {
        view: index,
        penalty,
        fade,
        pixel: [pixel.x, pixel.y],
        depth: z,
    })
}

/// Per-pixel buffers, kept across a row's pixels.
#[derive(Default)]
struct Scratch {
    seen_from: Vec<Seen>,
    /// Candidates by penalty, then view index: see [`rank_key`].
    ranked: Vec<u128>,
    seen: Vec<Candidate>,
    chosen: Vec<(Candidate, f64)>,
}

/// The blended colour of one surface point, or `None` when no view sees it.
#[inline(always)]
fn shade(
    scene: &Scene,
    frame: &VirtualView<'_>,
    point: &SurfacePoint,
    candidates: &CandidateViews,
    scratch: &mut Scratch,
) -> Option<[u8; 3]> {
    let options = frame.options;
    let Scratch {
        seen_from,
        ranked,
        seen,
        chosen,
    } = scratch;
    // Penalties need only the point. Sorted, they say which views' depth maps are worth
    // reading: `choose` uses the k + 1 best views that see the point, and no others.
    let penalties = weights::Penalties::at(&point.world, &frame.centre, options.resolution_weight);
    candidates.see(&penalties, &point.world, seen_from);
    ranked.clear();
    ranked.extend(candidates.indices.iter().enumerate().map(|(slot, &index)| {
        rank_key(seen_from[slot / LANES].penalty[slot % LANES], index, slot)
    }));
    ranked.sort_unstable();
    seen.clear();
    let wanted = options.blended_views() + 1;
    for &key in ranked.iter() {
        let (index, slot) = ((key >> 32) as u32 as usize, key as u32 as usize);
        let (block, lane) = (&seen_from[slot / LANES], slot % LANES);
        let penalty = block.penalty[lane];
        let image = (Point2::new(block.x[lane], block.y[lane]), block.depth[lane]);
        if let Some(c) = sight(&scene.views[index], index, penalty, image, point, options) {
            seen.push(c);
            if seen.len() == wanted {
                break;
            }
        }
    }
    weights::choose(
        seen,
        options.blended_views(),
        options.weight_epsilon_rad,
        chosen,
    );
    if chosen.is_empty() {
        return None;
    }
    let mut sum = [0.0f64; 3];
    for (candidate, weight) in chosen.iter() {
        let view = &scene.views[candidate.view];
        let sample = sample_view(view, candidate, point, frame, options);
        for c in 0..3 {
            sum[c] += weight * f64::from(sample[c]);
        }
    }
    // Rounds half up, as `round` would here (the sum is not negative), without its libm call.
    Some(sum.map(|v| (v.clamp(0.0, 255.0) + 0.5) as u8))
}

/// Samples one view at its candidate pixel with the filter the mode asks for.
#[inline(always)]
fn sample_view(
    view: &View,
    candidate: &Candidate,
    point: &SurfacePoint,
    frame: &VirtualView<'_>,
    options: &Options,
) -> [f32; 3] {
    let [x, y] = candidate.pixel;
    // An output pixel spans depth/focal metres; the view sees that as this many of its pixels.
    let footprint = (point.depth * view.pinhole.fx) / (frame.focal * candidate.depth);
    if options.mode != Mode::Filtered {
        return view.mip.sample(x, y, mip_level(footprint));
    }
    // The surface lies somewhere within ±delta of the point along the viewing ray; where
    // that segment lands in this view is how far the sample may be off.
    let delta = point.uncertainty;
    let ends = if view.distorted {
        let project = |p: Point3<f64>| view.camera.project(&(view.camera_from_world * p).coords);
        project(point.world - point.direction * delta)
            .zip(project(point.world + point.direction * delta))
    } else {
        // The projection is linear in homogeneous coordinates: the segment's ends are the
        // point's image, known from `sight`, less and plus the image of the offset.
        let z = candidate.depth;
        let at_point = Vector3::new(x * z, y * z, z);
        let offset = view.projection.fixed_columns::<3>(0) * point.direction * delta;
        let dehomogenise =
            |q: Vector3<f64>| (q.z > 1e-12).then(|| Point2::new(q.x / q.z, q.y / q.z));
        dehomogenise(at_point - offset).zip(dehomogenise(at_point + offset))
    };
    let Some((near, far)) = ends else {
        return view.mip.sample(x, y, mip_level(footprint));
    };
    let length = (far - near).norm();
    // The texel of the footprint's own level is `footprint` view pixels wide.
    let texel = footprint.max(1.0);
    // Half a texel or less of segment (most samples) is one tap: `2·length ≤ texel` is
    // exactly `2·length / texel ≤ 1` for positive floats, and skips the division and
    // libm's `ceil`. A NaN span takes the long way, to one tap as before (`texel` is never
    // NaN: `max` returns its other operand).
    let span = 2.0 * length;
    let taps = match options.footprint {
        Footprint::Anisotropic if span > texel || span.is_nan() => {
            ((span / texel).ceil() as usize).clamp(1, options.max_taps)
        }
        _ => 1,
    };
    // The footprint's level, or a coarser one where the taps' spacing is over a texel: one
    // sample where the whole segment fits in half a texel, else taps along it.
    if taps == 1 {
        return view.mip.sample(x, y, mip_level(texel.max(span)));
    }
    let level = mip_level(texel.max(span / taps as f64));
    let mut sum = [0.0f32; 3];
    for j in 0..taps {
        let t = (j as f64 + 0.5) / taps as f64;
        let at = near + (far - near) * t;
        let s = view.mip.sample(at.x, at.y, level);
        for c in 0..3 {
            sum[c] += s[c];
        }
    }
    sum.map(|v| v / taps as f32)
}

/// The mip level whose texels are `texels` level-0 pixels wide; 0 for one or fewer (and for
/// NaN, as `max(1.0)` made it before), without the libm call: often half the samples are at
/// level 0.
fn mip_level(texels: f64) -> f64 {
    if texels > 1.0 {
        texels.log2()
    } else {
        0.0
    }
}

/// One sortable integer for a candidate: its penalty in `f64::total_cmp`'s order, then its
/// view index (ties), then its position in the candidate list (to find its data). Integers
/// compare in a few instructions where the tuple's comparator took tens, per pixel.
/// A scene's views and candidates number far below 2³².
fn rank_key(penalty: f64, index: usize, slot: usize) -> u128 {
    let bits = penalty.to_bits();
    let ordered = if bits >> 63 == 1 {
        !bits
    } else {
        bits | 1 << 63
    };
    (u128::from(ordered) << 64) | (u128::from(index as u32) << 32) | u128::from(slot as u32)
}

#[cfg(test)]
mod tests {
    use remar_core::synthetic::{SyntheticOptions, SyntheticSequence};

    use super::*;

    #[test]
    fn every_build_of_the_pixel_code_renders_the_same_pixels() {
        let sequence = SyntheticSequence::new(SyntheticOptions {
            width: 160,
            height: 120,
            focal_px: 130.0,
            ..SyntheticOptions::default()
        })
        .unwrap();
        let camera = sequence.camera;
        let views: Vec<_> = (0..60).step_by(10).map(|i| sequence.keyframe(i)).collect();
        let scene = Scene::new(&sequence.scene.mesh, &views).unwrap();
        let pose = sequence.world_from_camera[25];
        for mode in [Mode::Nearest, Mode::Linear, Mode::Filtered] {
            let options = Options {
                mode,
                depth_uncertainty: 0.02,
                ..Options::default()
            };
            let detected = render_by(&scene, &options, &camera, &pose, Build::Detected).unwrap();
            let baseline = render_by(&scene, &options, &camera, &pose, Build::Baseline).unwrap();
            let covered = baseline.coverage.data().iter().filter(|&&c| c > 0).count();
            assert!(
                covered > 160 * 120 / 2,
                "{mode:?}: {covered} pixels covered"
            );
            assert_eq!(detected.image, baseline.image, "{mode:?}");
            assert_eq!(detected.coverage, baseline.coverage, "{mode:?}");
            assert_eq!(detected.depth, baseline.depth, "{mode:?}");
        }
    }

    #[test]
    fn mip_level_is_the_log2_of_at_least_one_texel() {
        for texels in [f64::NAN, -3.0, 0.0, 0.5, 1.0, 1.5, 2.0, 8.0, 1e9] {
            assert_eq!(mip_level(texels), texels.max(1.0).log2(), "{texels}");
        }
    }

    #[test]
    fn rank_keys_sort_as_total_cmp_then_view_index() {
        let penalties = [
            0.3,
            0.0,
            -0.0,
            1e-300,
            2.0,
            0.3,
            f64::INFINITY,
            -1.5,
            0.1,
            0.3,
        ];
        let mut by_keys: Vec<u128> = penalties
            .iter()
            .enumerate()
            // View indices run backwards, so ties are broken by them, not by the slot.
            .map(|(slot, &p)| rank_key(p, 100 - slot, slot))
            .collect();
        by_keys.sort_unstable();
        let mut by_tuples: Vec<(f64, usize, usize)> = penalties
            .iter()
            .enumerate()
            .map(|(slot, &p)| (p, 100 - slot, slot))
            .collect();
        by_tuples.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let slots: Vec<usize> = by_keys.iter().map(|k| *k as u32 as usize).collect();
        let expected: Vec<usize> = by_tuples.iter().map(|t| t.2).collect();
        assert_eq!(slots, expected);
        assert_eq!(
            by_keys.iter().map(|k| (k >> 32) as u32).collect::<Vec<_>>()[..3],
            [93, 98, 99]
        );
    }
}
