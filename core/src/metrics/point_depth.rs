//! The depth of the scene point under one pixel, from images with known poses and no depth
//! sensor: a plane sweep, scoring each depth by the patch's normalised cross-correlation
//! in the other views. It gives datasets with ground-truth poses but no depth (TUM's RGB
//! windows) a true image track for any pixel, independent of the system under test.
use nalgebra::{Isometry3, Point2, Point3};

use crate::{image::GrayImage, Camera};

/// How the sweep samples and when it trusts its answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepOptions {
    /// Half the side of the square patch, pixels.
    pub patch_radius: i32,
    /// Depths tried, along the reference camera's z axis, in the poses' units: log-spaced
    /// from `near` to `far`, then refined around the best.
    pub near: f64,
    pub far: f64,
    pub steps: usize,
    /// A depth is kept only when the views agree at least this well (mean NCC, −1 to 1;
    /// sensor noise on weak texture keeps right answers near 0.6)…
    pub min_score: f64,
    /// …and in at least this many views.
    pub min_views: usize,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            patch_radius: 7,
            near: 0.1,
            far: 50.0,
            steps: 400,
            min_score: 0.5,
            min_views: 3,
        }
    }
}

/// An image, its camera and the pose it was taken from.
pub struct PosedImage<'a> {
    pub image: &'a GrayImage,
    pub camera: &'a Camera,
    pub world_from_camera: Isometry3<f64>,
}

/// The depth found for a pixel, and how well the views agreed there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweptDepth {
    /// Along the reference camera's z axis.
    pub depth: f64,
    pub score: f64,
    pub views: usize,
}

/// The depth of the scene point at `pixel` of `reference`: the fronto-parallel patch around
/// it is carried to each of `others` at every depth tried, and the depth where the patches
/// agree best (mean NCC over the better half of the views that see all of it) wins. `None` where the patch has
/// no texture, or no depth makes the views agree (occlusion, a moving object, too few
/// views). Where the views' baselines are too short to tell depths apart, the answer is
/// poorly fixed, but then any depth near it gives the same image track.
pub fn depth_by_plane_sweep(
    reference: &PosedImage,
    pixel: Point2<f64>,
    others: &[PosedImage],
    options: &SweepOptions,
) -> Option<SweptDepth> {
    let r = options.patch_radius;
    let mut rays = Vec::new();
    let mut values = Vec::new();
    for dy in -r..=r {
        for dx in -r..=r {
            let p = Point2::new(pixel.x + f64::from(dx), pixel.y + f64::from(dy));
            values.push(reference.image.bilinear(p.x, p.y)?);
            rays.push(reference.camera.unproject(&p)?);
        }
    }
    let reference_patch = normalised(&values)?;
    let others_from_reference: Vec<Isometry3<f64>> = others
        .iter()
        .map(|o| o.world_from_camera.inverse() * reference.world_from_camera)
        .collect();
    // A depth's score: the mean NCC over the better half of the views that see the whole
    // patch there, so that views blurred by motion or with the point hidden do not drown
    // the ones that agree.
    let score_at = |depth: f64| -> (f64, usize) {
        let mut scores = Vec::with_capacity(others.len());
        let mut sampled = Vec::with_capacity(rays.len());
        for (other, other_from_reference) in others.iter().zip(&others_from_reference) {
            sampled.clear();
            let seen = rays.iter().all(|ray| {
                let in_other = other_from_reference * Point3::from(ray * depth);
                let value = other
                    .camera
                    .project(&in_other.coords)
                    .and_then(|p| other.image.bilinear(p.x, p.y));
                value.map(|v| sampled.push(v)).is_some()
            });
            if let Some(patch) = seen.then(|| normalised(&sampled)).flatten() {
                scores.push(
                    patch
                        .iter()
                        .zip(&reference_patch)
                        .map(|(a, b)| a * b)
                        .sum::<f64>(),
                );
            }
        }
        scores.sort_by(|a, b| b.total_cmp(a));
        let better = scores.len().div_ceil(2);
        if better == 0 {
            return (-1.0, 0);
        }
        (
            scores[..better].iter().sum::<f64>() / better as f64,
            scores.len(),
        )
    };
    let ratio = (options.far / options.near).powf(1.0 / (options.steps.max(2) - 1) as f64);
    let depth_of = |step: f64| options.near * ratio.powf(step);
    let (mut best_step, mut best) = (0.0, (-1.0, 0));
    for step in 0..options.steps {
        let scored = score_at(depth_of(step as f64));
        if scored.1 >= options.min_views && scored.0 > best.0 {
            (best_step, best) = (step as f64, scored);
        }
    }
    // Refine between the neighbouring steps by halving.
    let mut width = 0.5;
    for _ in 0..12 {
        for candidate in [best_step - width, best_step + width] {
            let scored = score_at(depth_of(candidate));
            if scored.1 >= options.min_views && scored.0 > best.0 {
                (best_step, best) = (candidate, scored);
            }
        }
        width *= 0.5;
    }
    (best.1 >= options.min_views && best.0 >= options.min_score).then(|| SweptDepth {
        depth: depth_of(best_step),
        score: best.0,
        views: best.1,
    })
}

/// Zero mean, unit norm; `None` for a flat patch.
fn normalised(values: &[f64]) -> Option<Vec<f64>> {
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    let centred: Vec<f64> = values.iter().map(|v| v - mean).collect();
    let norm = centred.iter().map(|v| v * v).sum::<f64>().sqrt();
    // Below a grey level of contrast per pixel there is nothing to match.
    (norm > (values.len() as f64).sqrt()).then(|| centred.iter().map(|v| v / norm).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{SyntheticOptions, SyntheticSequence};

    /// Pixels of the synthetic default's first frame, swept over later frames with their
    /// true poses, against the rendered depth.
    #[test]
    fn the_sweep_finds_the_rendered_depth() {
        let sequence = SyntheticSequence::new(SyntheticOptions {
            frames: 61,
            ..Default::default()
        })
        .unwrap();
        let reference_frame = sequence.render(0);
        let reference_image = reference_frame.image.to_gray();
        let depth = reference_frame.depth.clone().unwrap();
        let images: Vec<(GrayImage, Isometry3<f64>)> = (10..=60)
            .step_by(10)
            .map(|i| {
                (
                    sequence.render(i).image.to_gray(),
                    sequence.world_from_camera[i],
                )
            })
            .collect();
        let others: Vec<PosedImage> = images
            .iter()
            .map(|(image, pose)| PosedImage {
                image,
                camera: &sequence.camera,
                world_from_camera: *pose,
            })
            .collect();
        let reference = PosedImage {
            image: &reference_image,
            camera: &sequence.camera,
            world_from_camera: sequence.world_from_camera[0],
        };
        let (mut found, mut errors) = (0, Vec::new());
        for (x, y) in [
            (160, 120),
            (320, 240),
            (480, 360),
            (200, 300),
            (420, 180),
            (320, 400),
        ] {
            let Some(swept) = depth_by_plane_sweep(
                &reference,
                Point2::new(f64::from(x), f64::from(y)),
                &others,
                &SweepOptions::default(),
            ) else {
                continue;
            };
            found += 1;
            let truth = f64::from(*depth.get(x, y).unwrap());
            errors.push((swept.depth - truth).abs() / truth);
            eprintln!(
                "({x}, {y}): {:.4} against {truth:.4}, score {:.3}",
                swept.depth, swept.score
            );
        }
        assert!(found >= 4, "{found} of 6 pixels swept");
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        assert!(median < 0.01, "median relative depth error {median}");
    }

    #[test]
    fn a_flat_patch_has_no_depth() {
        let flat = GrayImage::filled(64, 48, 100);
        let camera = Camera::pinhole(
            64,
            48,
            crate::camera::Pinhole::ideal(50.0, 50.0, 32.0, 24.0),
        );
        let view = |x: f64| PosedImage {
            image: &flat,
            camera: &camera,
            world_from_camera: Isometry3::translation(x, 0.0, 0.0),
        };
        let others = [view(0.1), view(0.2), view(0.3)];
        let swept = depth_by_plane_sweep(
            &view(0.0),
            Point2::new(32.0, 24.0),
            &others,
            &SweepOptions::default(),
        );
        assert_eq!(swept, None);
    }
}
