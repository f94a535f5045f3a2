//! Finding a point of one view in another by searching along its epipolar curve: the
//! source pixel's ray, projected into the target for each depth in a range (a curve, not a
//! line, under lens distortion), sampled about one pixel apart and scored by ZMSSD.
use nalgebra::{Isometry3, Point2, Point3};

use super::patch::Patch;
use crate::{
    camera::{turn_jacobian, turned_pixel, Camera},
    image::GrayImage,
};

#[derive(Clone, Copy, Debug)]
pub struct EpipolarOptions {
    /// Depth range searched, in the source camera (map units).
    pub min_depth: f64,
    pub max_depth: f64,
    /// Patch side in pixels.
    pub patch_size: usize,
    /// Accept a match only below this mean squared difference per sample (grey levels²).
    pub max_score_per_sample: f64,
    /// The best match must beat every other one more than 2 px away by this factor.
    pub uniqueness: f64,
    /// Warp the source patch by the turn between the views (their infinite homography)
    /// before comparing it along the line: under a roll of the camera an unwarped patch
    /// matches nothing.
    pub warp_by_rotation: bool,
}

impl Default for EpipolarOptions {
    fn default() -> Self {
        EpipolarOptions {
            min_depth: 0.1,
            max_depth: 10.0,
            patch_size: 8,
            max_score_per_sample: 60.0,
            uniqueness: 1.4,
            warp_by_rotation: false,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpipolarMatch {
    pub pixel: Point2<f64>,
    /// ZMSSD per sample at the match.
    pub score: f64,
}

const MAX_SAMPLES: usize = 3000;

/// Searches `target` for the patch around `source_pixel` of `source`.
#[allow(clippy::too_many_arguments)]
pub fn search(
    source: &GrayImage,
    source_camera: &Camera,
    source_pixel: Point2<f64>,
    target: &GrayImage,
    target_camera: &Camera,
    target_from_source: &Isometry3<f64>,
    options: &EpipolarOptions,
) -> Option<EpipolarMatch> {
    let reference = if options.warp_by_rotation {
        // Source pixels per step of the target image, where the point lies if far away.
        let source_from_target = target_from_source.rotation.inverse();
        let far = turned_pixel(
            source_camera,
            target_camera,
            &target_from_source.rotation,
            &source_pixel,
        )?;
        let steps = turn_jacobian(target_camera, source_camera, &source_from_target, &far)?;
        Patch::sample_warped(
            source,
            source_pixel.x,
            source_pixel.y,
            options.patch_size,
            &steps,
        )?
    } else {
        Patch::sample(source, source_pixel.x, source_pixel.y, options.patch_size)?
    };
    let samples = (options.patch_size * options.patch_size) as f64;
    if reference.variance_sum() < samples * 25.0 {
        return None;
    }
    let ray = source_camera.unproject(&source_pixel)?;
    let project = |inverse_depth: f64| {
        let point = target_from_source * Point3::from(ray / inverse_depth);
        target_camera.project(&point.coords)
    };
    // Coarse inverse-depth samples, refined so that consecutive pixels are about 1 px apart.
    let (near, far) = (1.0 / options.min_depth, 1.0 / options.max_depth);
    let coarse = 64;
    let mut candidates: Vec<Point2<f64>> = Vec::new();
    let mut previous: Option<(f64, Point2<f64>)> = None;
    for k in 0..=coarse {
        let rho = near + (far - near) * k as f64 / coarse as f64;
        let Some(pixel) = project(rho) else {
            previous = None;
            continue;
        };
        if let Some((prev_rho, prev_pixel)) = previous {
            let steps = ((pixel - prev_pixel).norm().ceil() as usize).clamp(1, MAX_SAMPLES);
            for s in 1..=steps {
                let r = prev_rho + (rho - prev_rho) * s as f64 / steps as f64;
                if let Some(p) = project(r) {
                    candidates.push(p);
                }
            }
        } else {
            candidates.push(pixel);
        }
        previous = Some((rho, pixel));
        if candidates.len() > MAX_SAMPLES {
            break;
        }
    }
    let mut scored: Vec<(Point2<f64>, f64)> = candidates
        .into_iter()
        .filter(|p| target_camera.contains(p))
        .filter_map(|p| {
            Patch::sample(target, p.x, p.y, options.patch_size)
                .map(|patch| (p, reference.zmssd(&patch) / samples))
        })
        .collect();
    if scored.is_empty() {
        return None;
    }
    scored.sort_by(|a, b| a.1.total_cmp(&b.1));
    let (best_pixel, best_score) = scored[0];
    if best_score > options.max_score_per_sample {
        return None;
    }
    if let Some((_, second)) = scored.iter().find(|(p, _)| (p - best_pixel).norm() > 2.0) {
        if *second < best_score * options.uniqueness {
            return None;
        }
    }
    refine(&reference, target, best_pixel, options.patch_size).map(|(pixel, score)| EpipolarMatch {
        pixel,
        score: score / samples,
    })
}

/// Sub-pixel refinement of a match: a small 2D search by ZMSSD around `start`, then a
/// parabola through the neighbours in x and in y.
pub fn refine(
    reference: &Patch,
    target: &GrayImage,
    start: Point2<f64>,
    size: usize,
) -> Option<(Point2<f64>, f64)> {
    let score_at =
        |p: Point2<f64>| Patch::sample(target, p.x, p.y, size).map(|patch| reference.zmssd(&patch));
    let mut best = (start, score_at(start)?);
    for _ in 0..3 {
        let mut moved = false;
        for (dx, dy) in [
            (-0.5, 0.0),
            (0.5, 0.0),
            (0.0, -0.5),
            (0.0, 0.5),
            (-0.5, -0.5),
            (0.5, 0.5),
            (-0.5, 0.5),
            (0.5, -0.5),
        ] {
            let p = Point2::new(best.0.x + dx, best.0.y + dy);
            if let Some(s) = score_at(p) {
                if s < best.1 {
                    best = (p, s);
                    moved = true;
                }
            }
        }
        if !moved {
            break;
        }
    }
    let h = 0.5;
    let parabola = |minus: Option<f64>, centre: f64, plus: Option<f64>| match (minus, plus) {
        (Some(m), Some(p)) if m + p - 2.0 * centre > 1e-9 => {
            (0.5 * h * (m - p) / (m + p - 2.0 * centre)).clamp(-h, h)
        }
        _ => 0.0,
    };
    let c = best.0;
    let dx = parabola(
        score_at(Point2::new(c.x - h, c.y)),
        best.1,
        score_at(Point2::new(c.x + h, c.y)),
    );
    let dy = parabola(
        score_at(Point2::new(c.x, c.y - h)),
        best.1,
        score_at(Point2::new(c.x, c.y + h)),
    );
    let refined = Point2::new(c.x + dx, c.y + dy);
    let score = score_at(refined).unwrap_or(best.1);
    Some((refined, score))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        camera::Pinhole,
        synthetic::texture::{make_texture, Material},
    };

    /// Dark marks on light, 128 pixels square: the plane the tests' cameras see.
    fn marked_texture() -> GrayImage {
        make_texture(
            128,
            Material {
                dark: [20.0; 3],
                light: [230.0; 3],
                mark_density: 20.0,
            },
            9,
        )
        .to_gray()
    }

    #[test]
    fn finds_a_textured_plane_point_in_a_translated_view() {
        // A fronto-parallel textured plane at depth 2 seen by two cameras 10 cm apart: the
        // view is the texture shifted by f·b/z = 100·0.1/2 = 5 px.
        let texture = marked_texture();
        let mut shifted = GrayImage::filled(128, 128, 0);
        for y in 0..128 {
            for x in 0..128u32 {
                let source_x = x + 5;
                shifted.set(x, y, *texture.get(source_x.min(127), y).unwrap());
            }
        }
        let camera = Camera::pinhole(128, 128, Pinhole::ideal(100.0, 100.0, 63.5, 63.5));
        // The target camera sits 10 cm to the right: target_from_source moves points left.
        let target_from_source = Isometry3::translation(-0.1, 0.0, 0.0);
        // The most textured spot in the middle of the image.
        let (x, y) = (40..88u32)
            .flat_map(|y| (40..88u32).map(move |x| (x, y)))
            .max_by(|a, b| {
                let v = |p: &(u32, u32)| {
                    Patch::sample(&texture, f64::from(p.0), f64::from(p.1), 8)
                        .unwrap()
                        .variance_sum()
                };
                v(a).total_cmp(&v(b))
            })
            .unwrap();
        let found = search(
            &texture,
            &camera,
            Point2::new(f64::from(x), f64::from(y)),
            &shifted,
            &camera,
            &target_from_source,
            &EpipolarOptions::default(),
        )
        .expect("a textured point is found");
        assert!(
            (found.pixel - Point2::new(f64::from(x) - 5.0, f64::from(y))).norm() < 0.3,
            "{:?}",
            found.pixel
        );
    }

    #[test]
    fn a_patch_warped_by_the_turn_is_found_in_a_rolled_view() {
        // The same plane at depth 2, seen by a camera rolled 30° about its axis and 10 cm
        // aside: target pixel = R(30°)·(source − c) + c − (5, 0).
        let texture = marked_texture();
        let (c, angle) = (63.5, 30f64.to_radians());
        let roll = nalgebra::Rotation2::new(angle);
        let mut rolled = GrayImage::filled(128, 128, 0);
        for y in 0..128u32 {
            for x in 0..128u32 {
                let offset = nalgebra::Vector2::new(f64::from(x) - c + 5.0, f64::from(y) - c);
                let source = roll.inverse() * offset;
                if let Some(v) = texture.bilinear(source.x + c, source.y + c) {
                    rolled.set(x, y, v.round() as u8);
                }
            }
        }
        let camera = Camera::pinhole(128, 128, Pinhole::ideal(100.0, 100.0, c, c));
        let target_from_source = Isometry3::from_parts(
            nalgebra::Translation3::new(-0.1, 0.0, 0.0),
            nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), angle),
        );
        let source_pixel = Point2::new(60.0, 66.0);
        let expected = Point2::from(
            roll * (source_pixel.coords - nalgebra::Vector2::new(c, c))
                + nalgebra::Vector2::new(c - 5.0, c),
        );
        let search_with = |warp_by_rotation: bool| {
            search(
                &texture,
                &camera,
                source_pixel,
                &rolled,
                &camera,
                &target_from_source,
                &EpipolarOptions {
                    warp_by_rotation,
                    max_score_per_sample: 400.0,
                    ..Default::default()
                },
            )
        };
        let warped = search_with(true).expect("the warped patch is found");
        assert!(
            (warped.pixel - expected).norm() < 0.5,
            "{:?} against {expected:?}",
            warped.pixel
        );
        assert!(
            search_with(false).is_none_or(|m| (m.pixel - expected).norm() > 1.0),
            "an unwarped patch matched under a 30° roll"
        );
    }
}
