//! Finding a map point in an image as PTAM does: its 8×8 patch from the keyframe that made
//! it, warped by the affine map between that keyframe and the current view at the point's
//! depth, compared by zero-mean SSD at the FAST corners near the prediction on the pyramid
//! level where the warped patch has about its source scale, then refined to sub-pixel.
use remar_core::{
    features::patch::lane_sum,
    image::GrayImage,
    nalgebra::{Isometry3, Matrix2, Matrix2x3, Matrix3x2, Point2, Point3, Vector2, Vector3},
    Camera,
};

use crate::frame::Level;

pub const PATCH: usize = 8;
const SAMPLES: usize = PATCH * PATCH;
pub const HALF: f64 = PATCH as f64 / 2.0 - 0.5;

/// Pixel at pyramid level `l` of a level-0 pixel (pixel centres at integers).
pub fn to_level(p: Point2<f64>, l: usize) -> Point2<f64> {
    let s = f64::from(1u32 << l);
    Point2::new((p.x + 0.5) / s - 0.5, (p.y + 0.5) / s - 0.5)
}

pub fn from_level(p: Point2<f64>, l: usize) -> Point2<f64> {
    let s = f64::from(1u32 << l);
    Point2::new((p.x + 0.5) * s - 0.5, (p.y + 0.5) * s - 0.5)
}

/// Where the source saw the point, for warping its patch.
pub struct Source<'a> {
    pub image: &'a GrayImage,
    pub level: usize,
    /// Level-0 pixel of the point in the source keyframe.
    pub pixel: Point2<f64>,
    pub camera_from_world: &'a Isometry3<f64>,
}

/// The affine warp from the current view (level-0 pixels) to the source level, and the
/// pyramid level to search in.
pub struct Warp {
    /// Source-level pixels per current level-0 pixel.
    pub source_from_current: Matrix2<f64>,
    pub search_level: usize,
}

/// The warp at the point: unit steps of the source level, on the plane through the point
/// facing the source camera, projected into the current view.
pub fn warp(
    camera: &Camera,
    source: &Source,
    point: &Vector3<f64>,
    camera_from_world: &Isometry3<f64>,
) -> Option<Warp> {
    let in_current = camera_from_world * Point3::from(*point);
    let (_, current_jacobian) = camera.project_with_jacobian(&in_current.coords)?;
    warp_with_jacobian(camera, source, point, camera_from_world, &current_jacobian)
}

/// [`warp`] given the Jacobian of the point's projection into the current view (the
/// tracker has it from the prediction). To first order, as PTAM has it: a step of the
/// source level's pixel is the inverse of the source projection's Jacobian on the plane,
/// rotated into the current camera and mapped by its Jacobian. Two projections per point,
/// where finite differences would unproject and project three offsets.
pub fn warp_with_jacobian(
    camera: &Camera,
    source: &Source,
    point: &Vector3<f64>,
    camera_from_world: &Isometry3<f64>,
    current_jacobian: &Matrix2x3<f64>,
) -> Option<Warp> {
    let in_source = source.camera_from_world * Point3::from(*point);
    let (_, source_jacobian) = camera.project_with_jacobian(&in_source.coords)?;
    // On the plane z = const in the source camera, the pixel moves by the first two columns.
    let plane_from_source_pixels = source_jacobian
        .fixed_view::<2, 2>(0, 0)
        .into_owned()
        .try_inverse()?
        * f64::from(1u32 << source.level);
    let mut source_steps = Matrix3x2::zeros();
    source_steps
        .fixed_view_mut::<2, 2>(0, 0)
        .copy_from(&plane_from_source_pixels);
    let current_from_source_rotation = (camera_from_world.rotation
        * source.camera_from_world.rotation.inverse())
    .to_rotation_matrix();
    let current_from_source: Matrix2<f64> =
        current_jacobian * current_from_source_rotation.matrix() * source_steps;
    let determinant = current_from_source.determinant();
    if !(determinant.is_finite() && determinant > 1e-6) {
        return None;
    }
    // A template pixel at level l covers 4^l current pixels; match the source pixel's area.
    let level = (0.5 * determinant.log2()).round().clamp(0.0, 3.0) as usize;
    Some(Warp {
        source_from_current: current_from_source.try_inverse()?,
        search_level: level,
    })
}

/// The warped patch at the search level, zero mean.
#[derive(Clone, Debug, PartialEq)]
pub struct Template {
    values: [f32; SAMPLES],
    /// Σ values²: the template's share of every ZMSSD.
    sum_of_squares: f32,
    descent: Descent,
}

/// What the sub-pixel refinement needs of the template alone: its gradients, their sum and
/// the inverse of the fixed Hessian; made once with the template, which the tracker keeps
/// for many frames.
#[derive(Clone, Debug, PartialEq)]
struct Descent {
    gradient_x: [f32; SAMPLES],
    gradient_y: [f32; SAMPLES],
    gradient_sum: Vector2<f64>,
    inverse_hessian: Matrix2<f64>,
}

impl Descent {
    fn of(values: &[f32; SAMPLES]) -> Option<Descent> {
        let at = |i: i64, j: i64| -> f64 {
            let (i, j) = (
                i.clamp(0, PATCH as i64 - 1) as usize,
                j.clamp(0, PATCH as i64 - 1) as usize,
            );
            f64::from(values[j * PATCH + i])
        };
        let (mut gradient_x, mut gradient_y) = ([0f32; SAMPLES], [0f32; SAMPLES]);
        let mut hessian = Matrix2::zeros();
        let mut gradient_sum = Vector2::zeros();
        for j in 0..PATCH as i64 {
            for i in 0..PATCH as i64 {
                // One-sided at the border of the patch, central inside.
                let gx = (at(i + 1, j) - at(i - 1, j))
                    / if i == 0 || i == PATCH as i64 - 1 {
                        1.0
                    } else {
                        2.0
                    };
                let gy = (at(i, j + 1) - at(i, j - 1))
                    / if j == 0 || j == PATCH as i64 - 1 {
                        1.0
                    } else {
                        2.0
                    };
                let g = Vector2::new(gx, gy);
                let k = j as usize * PATCH + i as usize;
                (gradient_x[k], gradient_y[k]) = (gx as f32, gy as f32);
                gradient_sum += g;
                hessian += g * g.transpose();
            }
        }
        Some(Descent {
            gradient_x,
            gradient_y,
            gradient_sum,
            inverse_hessian: hessian.try_inverse()?,
        })
    }
}

impl Template {
    pub fn new(source: &Source, warp: &Warp) -> Option<Template> {
        let scale = f64::from(1u32 << warp.search_level);
        let map = warp.source_from_current * scale;
        let centre = to_level(source.pixel, source.level);
        let mut values = [0f32; SAMPLES];
        let origin = centre + map * Vector2::new(-HALF, -HALF);
        let (step_x, step_y) = (map.column(0), map.column(1));
        source.image.bilinear_affine_grid(
            [origin.x, origin.y],
            [step_x.x, step_x.y],
            [step_y.x, step_y.y],
            PATCH,
            PATCH,
            &mut values,
        )?;
        let mean = lane_sum(&values, |v| v) / SAMPLES as f32;
        for v in &mut values {
            *v -= mean;
        }
        let variance = lane_sum(&values, |v| v * v);
        // A flat patch cannot be found.
        if variance <= SAMPLES as f32 * 4.0 {
            return None;
        }
        Some(Template {
            values,
            sum_of_squares: variance,
            descent: Descent::of(&values)?,
        })
    }

    /// Zero-mean SSD against the image patch whose top-left sample is (x0, y0), expanded
    /// as Σ(p − p̄)² − 2 Σ p·t + Σ t² (the template t has zero mean): the patch's own sums
    /// in exact integers, the cross term with one accumulator per column so it vectorises.
    fn zmssd_at(&self, image: &GrayImage, x0: u32, y0: u32) -> Option<f32> {
        if x0 as usize + PATCH > image.width() as usize
            || y0 as usize + PATCH > image.height() as usize
        {
            return None;
        }
        let (mut sum, mut sum_of_squares) = (0u32, 0u32);
        let mut cross = [0f32; PATCH];
        for (j, template_row) in self.values.chunks_exact(PATCH).enumerate() {
            let row = &image.row(y0 + j as u32)[x0 as usize..x0 as usize + PATCH];
            for i in 0..PATCH {
                let v = row[i];
                sum += u32::from(v);
                sum_of_squares += u32::from(v) * u32::from(v);
                cross[i] += f32::from(v) * template_row[i];
            }
        }
        let spread = (SAMPLES as u64 * u64::from(sum_of_squares) - u64::from(sum).pow(2)) as f32
            / SAMPLES as f32;
        Some(spread - 2.0 * cross.iter().sum::<f32>() + self.sum_of_squares)
    }

    /// Best FAST corner within `radius` of `predicted` (level pixels) by ZMSSD below
    /// `max_zmssd`, refined to sub-pixel; the position in level pixels and its score.
    pub fn find(
        &self,
        level: &Level,
        predicted: Point2<f64>,
        radius: f64,
        max_zmssd: f32,
    ) -> Option<(Point2<f64>, f32)> {
        let mut best: Option<((u32, u32), f32)> = None;
        for (x, y) in level.corners_near(predicted.x, predicted.y, radius) {
            // The patch centred between pixels: samples x − 4 … x + 3 centre at x − 0.5.
            let (Some(x0), Some(y0)) = (
                x.checked_sub(PATCH as u32 / 2),
                y.checked_sub(PATCH as u32 / 2),
            ) else {
                continue;
            };
            let Some(score) = self.zmssd_at(&level.image, x0, y0) else {
                continue;
            };
            if score < max_zmssd && best.is_none_or(|(_, s)| score < s) {
                best = Some(((x, y), score));
            }
        }
        let ((x, y), _) = best?;
        let start = Point2::new(f64::from(x) - 0.5, f64::from(y) - 0.5);
        self.refine(&level.image, start, max_zmssd)
    }

    /// Gauss–Newton on the translation, inverse compositional (Baker & Matthews): the
    /// template's own gradients give a fixed Hessian, so each step samples the image once.
    pub fn refine(
        &self,
        image: &GrayImage,
        start: Point2<f64>,
        max_zmssd: f32,
    ) -> Option<(Point2<f64>, f32)> {
        let descent = &self.descent;
        let (gradient_x, gradient_y) = (&descent.gradient_x, &descent.gradient_y);
        let mut p = start;
        let mut score = f32::INFINITY;
        for _ in 0..8 {
            let mut values = [0f32; SAMPLES];
            image.bilinear_grid(p.x - HALF, p.y - HALF, PATCH, PATCH, &mut values)?;
            // The residual is d − mean(values) with d = value − template: sums of d, d² and
            // g·d give the score and the gradient in one pass, with one partial sum per
            // column so the reductions vectorise (in f32: sums of 64 grey-level products).
            let mut sums = [[0f32; PATCH]; 5];
            for k in (0..SAMPLES).step_by(PATCH) {
                for i in 0..PATCH {
                    let d = values[k + i] - self.values[k + i];
                    sums[0][i] += values[k + i];
                    sums[1][i] += d;
                    sums[2][i] += d * d;
                    sums[3][i] += gradient_x[k + i] * d;
                    sums[4][i] += gradient_y[k + i] * d;
                }
            }
            let [value_sum, d_sum, d_squares, gx_d, gy_d] =
                sums.map(|s| f64::from(s.iter().sum::<f32>()));
            let mean = value_sum / SAMPLES as f64;
            let sum = d_squares - 2.0 * mean * d_sum + SAMPLES as f64 * mean * mean;
            let b = Vector2::new(gx_d, gy_d) - descent.gradient_sum * mean;
            score = sum as f32;
            // The template shifted by Δ matches the image at p; composing with the inverse
            // warp moves the image point by −Δ.
            let step = descent.inverse_hessian * b;
            p -= step;
            if (p - start).norm() > 2.0 {
                return None;
            }
            if step.norm() < 0.03 {
                break;
            }
        }
        (score < max_zmssd).then_some((p, score))
    }
}

/// The textured test image of this crate's tests: dark marks on light, high contrast.
#[cfg(test)]
pub(crate) fn marked_texture(size: u32, seed: u64) -> remar_core::image::RgbImage {
    remar_core::synthetic::texture::make_texture(
        size,
        remar_core::synthetic::texture::Material {
            dark: [20.0; 3],
            light: [230.0; 3],
            mark_density: 20.0,
        },
        seed,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::TrackingFrame;
    use remar_core::camera::Pinhole;

    /// The warp by finite differences: unproject the source pixel and its steps onto the
    /// plane, project them into the current view.
    fn warp_by_differences(
        camera: &Camera,
        source: &Source,
        point: &Vector3<f64>,
        camera_from_world: &Isometry3<f64>,
    ) -> Matrix2<f64> {
        let in_source = source.camera_from_world * Point3::from(*point);
        let pixel = camera.project(&in_source.coords).unwrap();
        let step = f64::from(1u32 << source.level);
        let world_from_source = source.camera_from_world.inverse();
        let project_offset = |dx: f64, dy: f64| {
            let ray = camera
                .unproject(&Point2::new(pixel.x + dx, pixel.y + dy))
                .unwrap();
            let world = world_from_source * Point3::from(ray * in_source.z);
            camera.project(&(camera_from_world * world).coords).unwrap()
        };
        let centre = project_offset(0.0, 0.0);
        Matrix2::from_columns(&[
            project_offset(step, 0.0) - centre,
            project_offset(0.0, step) - centre,
        ])
    }

    #[test]
    fn the_first_order_warp_matches_finite_differences() {
        let camera = Camera::pinhole(
            640,
            480,
            Pinhole {
                k1: 0.26,
                k2: -0.95,
                p1: -0.005,
                p2: 0.003,
                k3: 1.16,
                ..Pinhole::ideal(517.3, 516.5, 318.6, 255.3)
            },
        );
        let image = remar_core::image::GrayImage::filled(640, 480, 0);
        let source_from_world = Isometry3::identity();
        // The current view: turned by 15° and moved sideways, so the patch shears.
        let current_from_world = Isometry3::new(
            Vector3::new(0.3, -0.1, 0.2),
            Vector3::new(0.05, 0.25, -0.05),
        );
        for (x, y, depth, level) in [
            (320.0, 240.0, 2.0, 0),
            (200.0, 300.0, 1.5, 1),
            (400.0, 150.0, 3.0, 2),
        ] {
            let pixel = Point2::new(x, y);
            let point = camera.unproject(&pixel).unwrap() * depth;
            let seen = camera
                .project(&(current_from_world * Point3::from(point)).coords)
                .unwrap();
            assert!(camera.contains(&seen), "{seen}");
            let source = Source {
                image: &image,
                level,
                pixel,
                camera_from_world: &source_from_world,
            };
            let expected = warp_by_differences(&camera, &source, &point, &current_from_world);
            let warped = warp(&camera, &source, &point, &current_from_world).unwrap();
            let current_from_source = warped.source_from_current.try_inverse().unwrap();
            let error = (current_from_source - expected).norm() / expected.norm();
            // Second-order terms grow with the step (4 px at level 2): 0.2 % there.
            assert!(
                error < 0.005,
                "({x}, {y}) level {level}: {current_from_source} vs {expected}"
            );
        }
    }

    #[test]
    fn zmssd_matches_its_definition() {
        let texture = marked_texture(64, 9).to_gray();
        let identity = Isometry3::identity();
        let source = Source {
            image: &texture,
            level: 0,
            pixel: Point2::new(20.3, 30.6),
            camera_from_world: &identity,
        };
        let warp = Warp {
            source_from_current: Matrix2::new(1.1, 0.2, -0.1, 0.9),
            search_level: 0,
        };
        let template = Template::new(&source, &warp).unwrap();
        for (x0, y0) in [(16u32, 26u32), (3, 40), (50, 5)] {
            let patch: Vec<f64> = (0..PATCH as u32)
                .flat_map(|j| (0..PATCH as u32).map(move |i| (i, j)))
                .map(|(i, j)| f64::from(*texture.get(x0 + i, y0 + j).unwrap()))
                .collect();
            let mean = patch.iter().sum::<f64>() / SAMPLES as f64;
            let expected: f64 = patch
                .iter()
                .zip(&template.values)
                .map(|(p, t)| (p - mean - f64::from(*t)).powi(2))
                .sum();
            let zmssd = f64::from(template.zmssd_at(&texture, x0, y0).unwrap());
            assert!(
                (zmssd - expected).abs() < 1e-4 * expected.max(1.0),
                "{zmssd} vs {expected}"
            );
        }
        assert_eq!(
            template.zmssd_at(&texture, 57, 0),
            None,
            "the patch must fit"
        );
    }

    #[test]
    fn a_patch_is_found_at_sub_pixel_accuracy_in_a_shifted_image() {
        let texture = marked_texture(160, 4);
        // The second view: the texture shifted by (3.4, −2.2) px, by bilinear resampling.
        let gray = texture.to_gray();
        let (sx, sy) = (3.4, -2.2);
        let mut shifted = remar_core::image::GrayImage::filled(160, 160, 0);
        for y in 0..160u32 {
            for x in 0..160u32 {
                let v = gray
                    .bilinear(f64::from(x) - sx, f64::from(y) - sy)
                    .unwrap_or(0.0);
                shifted.set(x, y, v.round() as u8);
            }
        }
        let frame = TrackingFrame::new(&shifted.to_rgb(), &[10, 15, 15, 10]);
        let camera = Camera::pinhole(160, 160, Pinhole::ideal(150.0, 150.0, 79.5, 79.5));
        let identity = Isometry3::identity();
        let mut errors = Vec::new();
        for &(x, y) in frame
            .level(0)
            .corners
            .iter()
            .filter(|(x, y)| (30..130).contains(x) && (30..130).contains(y))
            .take(40)
        {
            let pixel = Point2::new(f64::from(x) - sx, f64::from(y) - sy);
            let source = Source {
                image: &gray,
                level: 0,
                pixel,
                camera_from_world: &identity,
            };
            let ray = camera.unproject(&pixel).unwrap();
            let w = warp(&camera, &source, &(ray * 2.0), &identity).unwrap();
            assert_eq!(w.search_level, 0);
            let Some(template) = Template::new(&source, &w) else {
                continue;
            };
            if let Some((p, _)) = template.find(frame.level(0), pixel, 6.0, 64.0 * 400.0) {
                let error = (p - Point2::new(pixel.x + sx, pixel.y + sy)).norm();
                errors.push(error);
            }
        }
        // The shifted view is resampled bilinearly, a slight blur the template does not
        // have: errors spread, but stay well under a pixel.
        errors.sort_by(f64::total_cmp);
        assert!(errors.len() > 20, "{}", errors.len());
        let median = errors[errors.len() / 2];
        let p90 = errors[errors.len() * 9 / 10];
        assert!(median < 0.15 && p90 < 0.4, "median {median}, p90 {p90}");
    }
}
