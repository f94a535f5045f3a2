//! Finding a map point in an image as PTAM does: its 8×8 patch from the keyframe that made
//! it, warped by the affine map between that keyframe and the current view at the point's
//! depth, compared by zero-mean SSD at the FAST corners near the prediction on the pyramid
//! level where the warped patch has about its source scale, then refined to sub-pixel.
use remar_core::{
    image::GrayImage,
    nalgebra::{Isometry3, Matrix2, Point2, Point3, Vector2, Vector3},
    Camera,
};

use crate::frame::Level;

pub const PATCH: usize = 8;
const SAMPLES: usize = PATCH * PATCH;
const HALF: f64 = PATCH as f64 / 2.0 - 0.5;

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
    let in_source = source.camera_from_world * Point3::from(*point);
    let world_from_source = source.camera_from_world.inverse();
    let step = f64::from(1u32 << source.level);
    let project_offset = |dx: f64, dy: f64| -> Option<Point2<f64>> {
        let ray = camera.unproject(&Point2::new(source.pixel.x + dx, source.pixel.y + dy))?;
        let world = world_from_source * Point3::from(ray * in_source.z);
        camera.project(&(camera_from_world * world).coords)
    };
    let centre = project_offset(0.0, 0.0)?;
    let dx = project_offset(step, 0.0)? - centre;
    let dy = project_offset(0.0, step)? - centre;
    let current_from_source = Matrix2::from_columns(&[dx, dy]);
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
#[derive(Clone)]
pub struct Template {
    values: [f32; SAMPLES],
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
        let mean = values.iter().sum::<f32>() / SAMPLES as f32;
        let mut variance = 0.0;
        for v in &mut values {
            *v -= mean;
            variance += *v * *v;
        }
        // A flat patch cannot be found.
        (variance > SAMPLES as f32 * 4.0).then_some(Template { values })
    }

    /// Zero-mean SSD against the image patch whose top-left sample is (x0, y0).
    fn zmssd_at(&self, image: &GrayImage, x0: u32, y0: u32) -> Option<f32> {
        if x0 as usize + PATCH > image.width() as usize
            || y0 as usize + PATCH > image.height() as usize
        {
            return None;
        }
        let mut patch = [0f32; SAMPLES];
        for j in 0..PATCH {
            let row = &image.row(y0 + j as u32)[x0 as usize..x0 as usize + PATCH];
            for (i, v) in row.iter().enumerate() {
                patch[j * PATCH + i] = f32::from(*v);
            }
        }
        let mean = patch.iter().sum::<f32>() / SAMPLES as f32;
        Some(
            patch
                .iter()
                .zip(&self.values)
                .map(|(p, t)| (p - mean - t).powi(2))
                .sum(),
        )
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
        let at = |i: i64, j: i64| -> f64 {
            let (i, j) = (
                i.clamp(0, PATCH as i64 - 1) as usize,
                j.clamp(0, PATCH as i64 - 1) as usize,
            );
            f64::from(self.values[j * PATCH + i])
        };
        let mut gradients = [Vector2::zeros(); SAMPLES];
        let mut hessian = Matrix2::zeros();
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
                gradients[j as usize * PATCH + i as usize] = g;
                hessian += g * g.transpose();
            }
        }
        let inverse = hessian.try_inverse()?;
        let mut p = start;
        let mut score = f32::INFINITY;
        for _ in 0..8 {
            let mut values = [0f64; SAMPLES];
            image.bilinear_grid(p.x - HALF, p.y - HALF, PATCH, PATCH, &mut values)?;
            let mean = values.iter().sum::<f64>() / SAMPLES as f64;
            let mut b = Vector2::zeros();
            let mut sum = 0.0;
            for k in 0..SAMPLES {
                let residual = values[k] - mean - f64::from(self.values[k]);
                sum += residual * residual;
                b += gradients[k] * residual;
            }
            score = sum as f32;
            // The template shifted by Δ matches the image at p; composing with the inverse
            // warp moves the image point by −Δ.
            let step = inverse * b;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::TrackingFrame;
    use remar_core::{
        camera::Pinhole,
        synthetic::texture::{make_texture, Material},
    };

    #[test]
    fn a_patch_is_found_at_sub_pixel_accuracy_in_a_shifted_image() {
        let texture = make_texture(
            160,
            Material {
                dark: [20.0; 3],
                light: [230.0; 3],
                mark_density: 20.0,
            },
            4,
        );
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
