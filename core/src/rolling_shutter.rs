//! Rolling-shutter rectification: a frame whose rows were exposed one after another,
//! resampled to what a global shutter would have seen at the frame's timestamp, for a camera
//! turning at a known rate. The translation within one readout is neglected (a few
//! millimetres at hand-held speeds), as in Ringaby & Forssén's rotation-only rectification.
//!
//! Row `y` of an `h`-row frame is taken to be exposed at `timestamp + (y / (h − 1) − ½) ·
//! readout`: the timestamp is the middle row's time, and `readout` runs from the first row
//! to the last.
use nalgebra::{Point2, UnitQuaternion, Vector3};

use crate::{
    camera::Camera,
    image::{GrayImage, RgbImage},
};

/// Output pixels between the nodes where the source position is computed exactly; between
/// them it is interpolated (the map is smooth: lens distortion and a small turn).
const GRID_PX: u32 = 16;

/// Turns below this many radians over a whole readout leave the frame as it is.
const NEGLIGIBLE_TURN_RAD: f64 = 1e-6;

/// Resamples frames of one camera; the rays of the grid nodes are found once.
#[derive(Clone, Debug)]
pub struct Rectifier {
    camera: Camera,
    readout_s: f64,
    nodes_x: usize,
    nodes_y: usize,
    /// Per grid node (row-major), the ray through it at z = 1, where the model inverts.
    rays: Vec<Option<Vector3<f64>>>,
}

impl Rectifier {
    /// For frames of `camera` whose rows take `readout_s` seconds from first to last.
    pub fn new(camera: &Camera, readout_s: f64) -> Self {
        let nodes = |size: u32| (size.saturating_sub(1)).div_ceil(GRID_PX) as usize + 1;
        let (nodes_x, nodes_y) = (nodes(camera.width), nodes(camera.height));
        let mut rays = Vec::with_capacity(nodes_x * nodes_y);
        for j in 0..nodes_y {
            for i in 0..nodes_x {
                rays.push(camera.unproject(&node_pixel(camera, i, j)));
            }
        }
        Rectifier {
            camera: *camera,
            readout_s,
            nodes_x,
            nodes_y,
            rays,
        }
    }

    /// Seconds after the timestamp at which row `y` (fractional) was exposed.
    fn row_time(&self, y: f64) -> f64 {
        let last = f64::from(self.camera.height.saturating_sub(1).max(1));
        (y / last - 0.5) * self.readout_s
    }

    /// Where in the rolling-shutter frame the ray seen by a global shutter at the timestamp
    /// was exposed, the camera turning at `angular_velocity` (rad/s, in the camera frame, as
    /// camera_from_world(t + τ) = exp(ω τ) · camera_from_world(t)). The row fixes the time,
    /// which moves the row: a few fixed-point steps settle it.
    fn source(
        &self,
        ray: &Vector3<f64>,
        start_row: f64,
        angular_velocity: &Vector3<f64>,
    ) -> Option<Point2<f64>> {
        let mut row = start_row;
        let mut pixel = None;
        for _ in 0..3 {
            let turn = UnitQuaternion::from_scaled_axis(angular_velocity * self.row_time(row));
            let p = self.camera.project(&(turn * ray))?;
            row = p.y;
            pixel = Some(p);
        }
        pixel
    }

    /// Where each pixel of the global shutter's frame lies in a `width`×`height` rolling
    /// shutter frame; `None` where that is the pixel itself (a negligible or unknown turn, or
    /// another camera's size).
    pub fn source_map(
        &self,
        width: u32,
        height: u32,
        angular_velocity: &Vector3<f64>,
    ) -> Option<SourceMap> {
        let turn_per_readout = angular_velocity.norm() * self.readout_s.abs();
        if width != self.camera.width
            || height != self.camera.height
            || width < 2
            || height < 2
            || turn_per_readout <= NEGLIGIBLE_TURN_RAD
            || !turn_per_readout.is_finite()
        {
            return None;
        }
        // Where the model does not invert or project, a node maps to itself.
        let mut sources = Vec::with_capacity(self.rays.len());
        for j in 0..self.nodes_y {
            for i in 0..self.nodes_x {
                let own = node_pixel(&self.camera, i, j);
                let found = self.rays[j * self.nodes_x + i]
                    .and_then(|ray| self.source(&ray, own.y, angular_velocity));
                let p = found.unwrap_or(own);
                sources.push((p.x, p.y));
            }
        }
        Some(SourceMap {
            width: width as usize,
            height: height as usize,
            node_x: (0..self.nodes_x)
                .map(|i| node_pixel(&self.camera, i, 0).x as usize)
                .collect(),
            node_y: (0..self.nodes_y)
                .map(|j| node_pixel(&self.camera, 0, j).y as usize)
                .collect(),
            sources,
        })
    }

    /// `image` as a global shutter at its timestamp would have seen it; `None` where that
    /// is the image itself.
    pub fn rectify(&self, image: &RgbImage, angular_velocity: &Vector3<f64>) -> Option<RgbImage> {
        self.source_map(image.width(), image.height(), angular_velocity)?
            .rgb(image)
    }
}

/// Per pixel of a global shutter's frame, where it lies in the rolling shutter's: exact at
/// grid nodes, interpolated between. Pixels whose source lies outside the frame take the
/// nearest edge pixel's value, so the border adds no corners of its own.
#[derive(Clone, Debug)]
pub struct SourceMap {
    width: usize,
    height: usize,
    node_x: Vec<usize>,
    node_y: Vec<usize>,
    /// Per node (row-major), its source pixel.
    sources: Vec<(f64, f64)>,
}

impl SourceMap {
    /// Each output pixel's `sample` at its source, row by row: `sample(index, ax, ay)` of
    /// the source's top-left neighbour and the offsets from it in 1/256ths of a pixel.
    fn resample<T: Copy + Default>(&self, mut sample: impl FnMut(usize, u32, u32) -> T) -> Vec<T> {
        let (w, h) = (self.width, self.height);
        let (nodes_x, nodes_y) = (self.node_x.len(), self.node_y.len());
        // Positions in 1/256ths of a pixel, kept where a pixel to the right and below exists
        // (the last column and row are sampled from their left and upper neighbours at full
        // weight, which reads the same value).
        let (max_x, max_y) = (((w - 1) * 256) as i64, ((h - 1) * 256) as i64);
        let mut out = vec![T::default(); w * h];
        let mut across = vec![(0.0f64, 0.0f64); nodes_x];
        for (y, row) in out.chunks_exact_mut(w).enumerate() {
            // The source positions at this row's node columns, between the node rows.
            let j = self
                .node_y
                .partition_point(|&ny| ny <= y)
                .clamp(1, nodes_y - 1)
                - 1;
            let (y0, y1) = (self.node_y[j], self.node_y[(j + 1).min(nodes_y - 1)]);
            let fy = if y1 > y0 {
                (y - y0) as f64 / (y1 - y0) as f64
            } else {
                0.0
            };
            for (i, at) in across.iter_mut().enumerate() {
                let (a, b) = (
                    self.sources[j * nodes_x + i],
                    self.sources[(j + 1).min(nodes_y - 1) * nodes_x + i],
                );
                *at = (a.0 + (b.0 - a.0) * fy, a.1 + (b.1 - a.1) * fy);
            }
            // Along each cell of the row the position moves by a constant step, in fixed
            // point with 16 more bits, so that a cell's steps do not drift.
            let mut x = 0;
            for i in 0..nodes_x.saturating_sub(1) {
                let end = if i + 2 == nodes_x {
                    w
                } else {
                    self.node_x[i + 1]
                };
                let span = self.node_x[i + 1].saturating_sub(self.node_x[i]).max(1) as f64;
                let (l, r) = (across[i], across[i + 1]);
                let fixed = |v: f64| (v * 256.0 * 65536.0).round() as i64;
                let (mut sx, mut sy) = (fixed(l.0), fixed(l.1));
                let (dx, dy) = (fixed((r.0 - l.0) / span), fixed((r.1 - l.1) / span));
                sx += dx * (x - self.node_x[i]) as i64;
                sy += dy * (x - self.node_x[i]) as i64;
                for slot in &mut row[x..end] {
                    let px = (sx >> 16).clamp(0, max_x) as usize;
                    let py = (sy >> 16).clamp(0, max_y) as usize;
                    *slot = sample(
                        (py >> 8) * w + (px >> 8),
                        (px & 255) as u32,
                        (py & 255) as u32,
                    );
                    sx += dx;
                    sy += dy;
                }
                x = end;
            }
        }
        out
    }

    /// The colour frame resampled; `None` for a frame of another size.
    pub fn rgb(&self, image: &RgbImage) -> Option<RgbImage> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        if (w, h) != (self.width, self.height) {
            return None;
        }
        let data = image.data();
        let out = self.resample(|k, ax, ay| {
            let corners = neighbours(data, w, k);
            let mut colour = [0u8; 3];
            for (c, value) in colour.iter_mut().enumerate() {
                *value = blend(corners.map(|p| p[c]), ax, ay);
            }
            colour
        });
        RgbImage::from_vec(image.width(), image.height(), out).ok()
    }

    /// The grey frame resampled; `None` for a frame of another size.
    pub fn gray(&self, image: &GrayImage) -> Option<GrayImage> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        if (w, h) != (self.width, self.height) {
            return None;
        }
        let data = image.data();
        let out = self.resample(|k, ax, ay| blend(neighbours(data, w, k), ax, ay));
        GrayImage::from_vec(image.width(), image.height(), out).ok()
    }
}

/// The output pixel of grid node (i, j), the last nodes on the last row and column.
fn node_pixel(camera: &Camera, i: usize, j: usize) -> Point2<f64> {
    let at = |k: usize, size: u32| ((k as u32 * GRID_PX).min(size.saturating_sub(1))) as f64;
    Point2::new(at(i, camera.width), at(j, camera.height))
}

/// The pixel at `k` and its neighbours to the right, below and below right. A source at
/// the last column or row has no weight beyond it, so whatever stands there (the next row's
/// first pixel, or the pixel itself past the end) does not count.
#[inline(always)]
fn neighbours<T: Copy>(data: &[T], w: usize, k: usize) -> [T; 4] {
    let last = data.len() - 1;
    let below = if k + w <= last { w } else { 0 };
    [
        data[k],
        data[(k + 1).min(last)],
        data[k + below],
        data[(k + below + 1).min(last)],
    ]
}

/// Bilinear blend of the four values around a point (top left, top right, bottom left,
/// bottom right), rounded.
#[inline(always)]
fn blend(values: [u8; 4], ax: u32, ay: u32) -> u8 {
    let [p00, p10, p01, p11] = values.map(u32::from);
    let top = p00 * (256 - ax) + p10 * ax;
    let bottom = p01 * (256 - ax) + p11 * ax;
    ((top * (256 - ay) + bottom * ay + (1 << 15)) >> 16) as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Pinhole;

    /// TUM freiburg1's calibration: strong radial distortion, as real lenses have.
    fn camera() -> Camera {
        Camera::pinhole(
            640,
            480,
            Pinhole {
                fx: 517.3,
                fy: 516.5,
                cx: 318.6,
                cy: 255.3,
                k1: 0.262,
                k2: -0.953,
                p1: -0.005,
                p2: 0.003,
                k3: 1.163,
            },
        )
    }

    /// A smooth texture, so that bilinear resampling itself adds little error.
    fn texture(x: f64, y: f64) -> [u8; 3] {
        let v =
            128.0 + 50.0 * (x / 9.0).sin() * (y / 13.0).cos() + 30.0 * ((x + 2.0 * y) / 23.0).sin();
        let g = v.clamp(0.0, 255.0) as u8;
        [g, 255 - g, g / 2]
    }

    /// What a global shutter sees at the timestamp.
    fn global_shutter(camera: &Camera) -> RgbImage {
        let mut data = Vec::new();
        for y in 0..camera.height {
            for x in 0..camera.width {
                data.push(texture(f64::from(x), f64::from(y)));
            }
        }
        RgbImage::from_vec(camera.width, camera.height, data).unwrap()
    }

    /// What a rolling shutter turning at `rate` sees: row y at its own time, through the
    /// camera turned by exp(ω τ) from where it was at the timestamp.
    fn rolling_shutter(camera: &Camera, readout_s: f64, rate: &Vector3<f64>) -> RgbImage {
        let rectifier = Rectifier::new(camera, readout_s);
        let mut data = Vec::new();
        for y in 0..camera.height {
            let turn = UnitQuaternion::from_scaled_axis(rate * rectifier.row_time(f64::from(y)));
            for x in 0..camera.width {
                let ray = camera
                    .unproject(&Point2::new(f64::from(x), f64::from(y)))
                    .unwrap();
                let seen = camera.project(&(turn.inverse() * ray)).unwrap();
                data.push(texture(seen.x, seen.y));
            }
        }
        RgbImage::from_vec(camera.width, camera.height, data).unwrap()
    }

    /// Mean absolute difference of the green channel over the image less a 40-pixel border
    /// (where the rolling shutter saw beyond the global shutter's frame).
    fn difference(a: &RgbImage, b: &RgbImage) -> f64 {
        let (mut sum, mut n) = (0.0, 0.0);
        for y in 40..a.height() - 40 {
            for x in 40..a.width() - 40 {
                let (p, q) = (a.get(x, y).unwrap()[1], b.get(x, y).unwrap()[1]);
                sum += (f64::from(p) - f64::from(q)).abs();
                n += 1.0;
            }
        }
        sum / n
    }

    #[test]
    fn a_turning_rolling_shutter_frame_is_made_the_global_shutters() {
        let camera = camera();
        // About 75°/s, fr1_rpy's typical turn: up to 1.1° between the middle row and the
        // first or last over a 30 ms readout.
        let rate = Vector3::new(0.4, 1.1, 0.6);
        let truth = global_shutter(&camera);
        let rolling = rolling_shutter(&camera, 0.03, &rate);
        let rectifier = Rectifier::new(&camera, 0.03);
        let rectified = rectifier.rectify(&rolling, &rate).unwrap();
        let (before, after) = (difference(&rolling, &truth), difference(&rectified, &truth));
        // The turn the other way doubles the distortion instead of undoing it.
        let wrong = difference(&rectifier.rectify(&rolling, &-rate).unwrap(), &truth);
        eprintln!("mean |difference|: rolling {before:.2}, rectified {after:.2}, turned the wrong way {wrong:.2}");
        assert!(before > 5.0, "rolling shutter differs by {before:.2}");
        assert!(after < 0.5, "rectified differs by {after:.2}");
        assert!(wrong > before, "{wrong:.2} against {before:.2}");
    }

    #[test]
    fn the_grey_frame_is_resampled_as_the_colour_one() {
        let camera = camera();
        let rate = Vector3::new(0.4, 1.1, 0.6);
        let rolling = rolling_shutter(&camera, 0.03, &rate);
        let map = Rectifier::new(&camera, 0.03)
            .source_map(camera.width, camera.height, &rate)
            .unwrap();
        let grey = map.gray(&rolling.map(|p| p[1])).unwrap();
        assert_eq!(grey, map.rgb(&rolling).unwrap().map(|p| p[1]));
        assert!(map.gray(&GrayImage::filled(320, 240, 0)).is_none());
    }

    #[test]
    fn no_turn_no_readout_or_another_size_leaves_the_frame_alone() {
        let camera = camera();
        let image = global_shutter(&camera);
        let rate = Vector3::new(0.0, 1.0, 0.0);
        assert!(Rectifier::new(&camera, 0.03)
            .rectify(&image, &Vector3::zeros())
            .is_none());
        assert!(Rectifier::new(&camera, 0.0)
            .rectify(&image, &rate)
            .is_none());
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert!(Rectifier::new(&camera, 0.03)
            .rectify(&image, &nan)
            .is_none());
        let small = RgbImage::filled(320, 240, [9, 9, 9]);
        assert!(Rectifier::new(&camera, 0.03)
            .rectify(&small, &rate)
            .is_none());
    }
}
