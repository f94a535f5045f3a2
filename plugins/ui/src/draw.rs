//! The CPU overlay: each element's moved plane is intersected with the ray of every pixel
//! in its projected box, so the camera's lens model (distortion included) shapes it
//! exactly; the element's own coordinates there give the outline, the fill and the texel.
use rayon::prelude::*;
use remar_core::{
    element_texture::Texels,
    instructions::ControlElement,
    motion,
    nalgebra::{Isometry3, Point2, Point3, Similarity3, Vector3},
    shapes::{self, Region},
    Camera, DepthImage, RgbImage,
};

use crate::options::{Occluded, Options};

/// An element ready to draw: its shape as a region and an outline, its texture decoded.
pub struct Prepared {
    pub element: ControlElement,
    pub(crate) region: Region,
    outline: Vec<[f64; 2]>,
    pub(crate) texels: Option<Texels>,
}

impl Prepared {
    pub fn new(element: ControlElement, texels: Option<Texels>) -> Prepared {
        let region = Region::new(&element.shape, element.width, element.height);
        let outline = shapes::outline(&element.shape, element.width, element.height);
        Prepared {
            element,
            region,
            outline,
            texels,
        }
    }
}

/// Undistorted rays per pixel, made once per camera; a pinhole needs no table.
#[derive(Default)]
pub struct Rays {
    camera: Option<Camera>,
    pub(crate) table: Vec<[f32; 2]>,
}

impl Rays {
    pub(crate) fn prepare(&mut self, camera: &Camera) {
        if self.camera.as_ref() == Some(camera) {
            return;
        }
        self.table = if camera.has_distortion() {
            let width = camera.width as usize;
            (0..width * camera.height as usize)
                .into_par_iter()
                .map(|i| {
                    let pixel = Point2::new((i % width) as f64, (i / width) as f64);
                    camera
                        .pixel_to_normalised(&pixel)
                        .map_or([f32::NAN; 2], |n| [n.x as f32, n.y as f32])
                })
                .collect()
        } else {
            Vec::new()
        };
        self.camera = Some(*camera);
    }

    fn ray(&self, camera: &Camera, x: u32, y: u32) -> Option<Vector3<f64>> {
        if self.table.is_empty() {
            let (fx, fy, cx, cy) = camera.intrinsics();
            return Some(Vector3::new(
                (f64::from(x) - cx) / fx,
                (f64::from(y) - cy) / fy,
                1.0,
            ));
        }
        let n = self.table[(y * camera.width + x) as usize];
        n[0].is_finite()
            .then(|| Vector3::new(f64::from(n[0]), f64::from(n[1]), 1.0))
    }
}

/// One element in the camera frame at the time drawn.
pub(crate) struct Placed<'a> {
    pub(crate) index: usize,
    pub(crate) prepared: &'a Prepared,
    pub(crate) origin: Vector3<f64>,
    pub(crate) x_axis: Vector3<f64>,
    pub(crate) y_axis: Vector3<f64>,
    pub(crate) normal: Vector3<f64>,
    pub(crate) scale: f64,
    /// Pixel box to visit: x0, y0, x1, y1 (exclusive).
    pub(crate) bounds: [u32; 4],
}

fn place<'a>(
    index: usize,
    prepared: &'a Prepared,
    camera: &Camera,
    camera_from_world: &Isometry3<f64>,
    time_s: f64,
    margin_px: f64,
) -> Option<Placed<'a>> {
    let camera_from_moved: Similarity3<f64> = Similarity3::from_isometry(*camera_from_world, 1.0)
        * motion::world_from_moved(&prepared.element, time_s);
    let rotation = camera_from_moved.isometry.rotation;
    let mut low = [f64::INFINITY; 2];
    let mut high = [f64::NEG_INFINITY; 2];
    let mut behind = 0usize;
    for p in &prepared.outline {
        let in_camera = camera_from_moved * Point3::new(p[0], p[1], 0.0);
        match camera.project(&in_camera.coords) {
            Some(pixel) => {
                low = [low[0].min(pixel.x), low[1].min(pixel.y)];
                high = [high[0].max(pixel.x), high[1].max(pixel.y)];
            }
            None => behind += 1,
        }
    }
    if behind == prepared.outline.len() {
        return None;
    }
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    // An outline that crosses the camera plane projects without bounds: visit everything.
    let bounds = if behind > 0 {
        [0, 0, camera.width, camera.height]
    } else {
        let clamp = |v: f64, limit: f64| v.clamp(0.0, limit) as u32;
        [
            clamp((low[0] - margin_px).floor(), w),
            clamp((low[1] - margin_px).floor(), h),
            clamp((high[0] + margin_px).ceil() + 1.0, w),
            clamp((high[1] + margin_px).ceil() + 1.0, h),
        ]
    };
    if bounds[0] >= bounds[2] || bounds[1] >= bounds[3] {
        return None;
    }
    Some(Placed {
        index,
        prepared,
        origin: camera_from_moved.isometry.translation.vector,
        x_axis: rotation * Vector3::x(),
        y_axis: rotation * Vector3::y(),
        normal: rotation * Vector3::z(),
        scale: camera_from_moved.scaling(),
        bounds,
    })
}

/// The elements at `time_s` in the camera frame, with the pixels each may cover, far ones
/// first so that near ones are drawn over them.
pub(crate) fn place_all<'a>(
    elements: &'a [Prepared],
    options: &Options,
    camera: &Camera,
    camera_from_world: &Isometry3<f64>,
    time_s: f64,
) -> Vec<Placed<'a>> {
    let margin = options.outline_px + 2.0;
    let mut placed: Vec<Placed> = elements
        .iter()
        .enumerate()
        .filter_map(|(i, p)| place(i, p, camera, camera_from_world, time_s, margin))
        .collect();
    placed.sort_by(|a, b| b.origin.z.total_cmp(&a.origin.z));
    placed
}

/// Draws the placed elements into `out` on the CPU.
pub(crate) fn draw(
    out: &mut RgbImage,
    placed: &[Placed],
    options: &Options,
    camera: &Camera,
    rays: &mut Rays,
    depth: Option<&DepthImage>,
) {
    rays.prepare(camera);
    let Some(first_row) = placed.iter().map(|p| p.bounds[1]).min() else {
        return;
    };
    let end_row = placed
        .iter()
        .map(|p| p.bounds[3])
        .max()
        .unwrap_or(first_row);
    let width = camera.width as usize;
    let (fx, fy, _, _) = camera.intrinsics();
    let focal = fx.min(fy);
    let rays = &*rays;
    // One parallel pass over the rows any element covers; in each row the elements are
    // drawn far to near.
    let rows = &mut out.data_mut()[first_row as usize * width..end_row as usize * width];
    rows.par_chunks_mut(width)
        .enumerate()
        .for_each(|(row, pixels)| {
            let y = first_row + row as u32;
            for element in placed
                .iter()
                .filter(|p| (p.bounds[1]..p.bounds[3]).contains(&y))
            {
                for x in element.bounds[0]..element.bounds[2] {
                    let Some(ray) = rays.ray(camera, x, y) else {
                        continue;
                    };
                    let model_depth = depth
                        .and_then(|d| d.get(x, y))
                        .map_or(0.0, |d| f64::from(*d));
                    if let Some((colour, alpha)) = shade(element, options, &ray, focal, model_depth)
                    {
                        let pixel = &mut pixels[x as usize];
                        for c in 0..3 {
                            let mixed = f64::from(pixel[c]) * (1.0 - alpha) + colour[c] * alpha;
                            pixel[c] = mixed.round().clamp(0.0, 255.0) as u8;
                        }
                    }
                }
            }
        });
}

/// Colour and opacity the element gives the pixel whose ray is `ray`, or none.
fn shade(
    element: &Placed,
    options: &Options,
    ray: &Vector3<f64>,
    focal: f64,
    model_depth: f64,
) -> Option<([f64; 3], f64)> {
    let facing = element.normal.dot(ray);
    if facing.abs() < 1e-12 {
        return None;
    }
    let along = element.normal.dot(&element.origin) / facing;
    if along <= 0.0 {
        return None;
    }
    let hit = ray * along;
    let offset = hit - element.origin;
    let (x, y) = (
        offset.dot(&element.x_axis) / element.scale,
        offset.dot(&element.y_axis) / element.scale,
    );
    let prepared = element.prepared;
    let distance = prepared.region.signed_distance(x, y);
    // Element units per pixel where the ray meets it.
    let pixel_size = hit.z / (focal * element.scale);
    if distance > 0.5 * pixel_size {
        return None;
    }
    // The outer half pixel is partly covered: an anti-aliased edge.
    let edge = (0.5 - distance / pixel_size).clamp(0.0, 1.0);
    let (colour, mut alpha) = if -distance < options.outline_px * pixel_size {
        (options.outline_colour.map(f64::from), edge)
    } else {
        let fill = options.fill_colour.map(f64::from);
        let colour = match &prepared.texels {
            Some(texels) => {
                let e = &prepared.element;
                let t = texels.sample(x / e.width + 0.5, 0.5 - y / e.height);
                let a = t[3] / 255.0;
                [0, 1, 2].map(|c| t[c] * a + fill[c] * (1.0 - a))
            }
            None => fill,
        };
        (colour, options.fill_opacity * edge)
    };
    if model_depth > 0.0
        && hit.z > model_depth * (1.0 + options.depth_tolerance_ratio) + options.depth_tolerance
    {
        match options.occluded {
            Occluded::Hide => return None,
            Occluded::Faint => alpha *= options.faint_opacity,
        }
    }
    (alpha > 0.0).then_some((colour, alpha))
}
