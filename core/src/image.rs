//! Images that cross the plugin boundary as they are (row-major, tightly packed), an image
//! pyramid, and reading/writing PNG/JPEG files.
use std::path::Path;

use abi_stable::{std_types::RVec, StableAbi};

use crate::simd::{self, Build};

/// A row-major image of `T` pixels.
#[repr(C)]
#[derive(StableAbi, Clone, Debug, PartialEq)]
pub struct Image<T> {
    width: u32,
    height: u32,
    data: RVec<T>,
}

/// 8-bit intensity.
pub type GrayImage = Image<u8>;
/// 8-bit sRGB colour.
pub type RgbImage = Image<[u8; 3]>;
/// Depth in metres along the optical axis; 0 marks "no measurement".
pub type DepthImage = Image<f32>;

#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("image size {width}×{height} needs {expected} pixels, got {actual}")]
    SizeMismatch {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("cannot read image {path}: {message}")]
    Read { path: String, message: String },
    #[error("cannot write image {path}: {message}")]
    Write { path: String, message: String },
}

impl<T: Clone> Image<T> {
    pub fn filled(width: u32, height: u32, value: T) -> Self {
        Image {
            width,
            height,
            data: RVec::from(vec![value; width as usize * height as usize]),
        }
    }
}

impl<T> Image<T> {
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Result<Self, ImageError> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(ImageError::SizeMismatch {
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(Image {
            width,
            height,
            data: RVec::from(data),
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn data(&self) -> &[T] {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut [T] {
        &mut self.data
    }

    pub fn into_vec(self) -> Vec<T> {
        self.data.into_vec()
    }

    fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    pub fn get(&self, x: u32, y: u32) -> Option<&T> {
        (x < self.width && y < self.height).then(|| &self.data[self.index(x, y)])
    }

    pub fn set(&mut self, x: u32, y: u32, value: T) {
        if x < self.width && y < self.height {
            let i = self.index(x, y);
            self.data[i] = value;
        }
    }

    pub fn row(&self, y: u32) -> &[T] {
        let start = self.index(0, y);
        &self.data[start..start + self.width as usize]
    }

    pub fn map<U>(&self, f: impl Fn(&T) -> U) -> Image<U> {
        Image {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(f).collect(),
        }
    }
}

impl GrayImage {
    /// Bilinear intensity at a sub-pixel position; `None` outside the image.
    pub fn bilinear(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) || x > (self.width - 1) as f64 || y > (self.height - 1) as f64 {
            return None;
        }
        // Non-negative, so truncation is the floor, without the libm call that `floor` is on
        // baseline x86-64.
        let (x0, y0) = (x as u32, y as u32);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: u32, yy: u32| f64::from(self.data[self.index(xx, yy)]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// Bilinear intensities on the affine grid `origin + i·step_x + j·step_y`, written to
    /// `out[j * cols + i]`; `None` unless every sample lies inside the image. The grid's
    /// corners are checked once (an affine grid lies within them), then no sample is.
    pub fn bilinear_affine_grid(
        &self,
        origin: [f64; 2],
        step_x: [f64; 2],
        step_y: [f64; 2],
        cols: usize,
        rows: usize,
        out: &mut [f32],
    ) -> Option<()> {
        if cols == 0 || rows == 0 || out.len() < cols * rows {
            return None;
        }
        let (last_i, last_j) = ((cols - 1) as f64, (rows - 1) as f64);
        let (max_x, max_y) = ((self.width - 1) as f64, (self.height - 1) as f64);
        for (i, j) in [(0.0, 0.0), (last_i, 0.0), (0.0, last_j), (last_i, last_j)] {
            let x = origin[0] + i * step_x[0] + j * step_y[0];
            let y = origin[1] + i * step_x[1] + j * step_y[1];
            // Strictly inside on the far sides, so every sample has its right and lower
            // neighbours.
            if !(x >= 0.0 && y >= 0.0 && x < max_x && y < max_y) {
                return None;
            }
        }
        let width = self.width as usize;
        for j in 0..rows {
            let (mut x, mut y) = (
                origin[0] + j as f64 * step_y[0],
                origin[1] + j as f64 * step_y[1],
            );
            for value in &mut out[j * cols..(j + 1) * cols] {
                // Rounding could carry a corner-checked sample just past the last pixel, or
                // just below 0, where the cast saturates to 0 as the floor would.
                let (x0, y0) = (
                    (x as usize).min(width - 2),
                    (y as usize).min(self.height as usize - 2),
                );
                let (fx, fy) = (x - x0 as f64, y - y0 as f64);
                let top = &self.data[y0 * width + x0..][..2];
                let bottom = &self.data[(y0 + 1) * width + x0..][..2];
                let upper = f64::from(top[0]) + fx * (f64::from(top[1]) - f64::from(top[0]));
                let lower =
                    f64::from(bottom[0]) + fx * (f64::from(bottom[1]) - f64::from(bottom[0]));
                *value = (upper + fy * (lower - upper)) as f32;
                x += step_x[0];
                y += step_x[1];
            }
        }
        Some(())
    }

    /// Bilinear intensities on the unit grid from (x, y): `out[j * cols + i]` at
    /// (x + i, y + j). The samples share one set of weights, so this costs a fraction of
    /// `cols × rows` calls of [`GrayImage::bilinear`]; `None` where any sample falls outside.
    /// In `f32`, which the grid's arithmetic vectorises in twice as many lanes; grey levels
    /// need no more.
    pub fn bilinear_grid(
        &self,
        x: f64,
        y: f64,
        cols: usize,
        rows: usize,
        out: &mut [f32],
    ) -> Option<()> {
        let (last_x, last_y) = (x + (cols as f64 - 1.0), y + (rows as f64 - 1.0));
        if !(x >= 0.0 && y >= 0.0) || out.len() < cols * rows {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (width, height) = (self.width as usize, self.height as usize);
        // The right and bottom neighbours must exist for every sample: else sample by sample.
        if x0 + cols >= width || y0 + rows >= height {
            if last_x > (self.width - 1) as f64 || last_y > (self.height - 1) as f64 {
                return None;
            }
            for j in 0..rows {
                for i in 0..cols {
                    out[j * cols + i] = self.bilinear(x + i as f64, y + j as f64)? as f32;
                }
            }
            return Some(());
        }
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let weights = [
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        ];
        for j in 0..rows {
            let top = &self.data[(y0 + j) * width + x0..][..cols + 1];
            let bottom = &self.data[(y0 + j + 1) * width + x0..][..cols + 1];
            for i in 0..cols {
                out[j * cols + i] = weights[0] * f32::from(top[i])
                    + weights[1] * f32::from(top[i + 1])
                    + weights[2] * f32::from(bottom[i])
                    + weights[3] * f32::from(bottom[i + 1]);
            }
        }
        Some(())
    }

    /// Half resolution by 2×2 box averaging (odd last rows and columns are dropped).
    pub fn half_sample(&self) -> GrayImage {
        self.half_sample_by(Build::Detected)
    }

    fn half_sample_by(&self, build: Build) -> GrayImage {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        if self.width >= 2 && self.height >= 2 {
            // Every output pixel has its full 2×2 block: pair the rows and columns directly,
            // which the compiler vectorises.
            let data = simd::run(
                build,
                #[inline(always)]
                || {
                    // Plain loops, not `extend`: its inner fold is a call the closure does
                    // not inline, which would stay baseline code.
                    let mut data = vec![0u8; w as usize * h as usize];
                    for (y, out) in (0..h).zip(data.chunks_exact_mut(w as usize)) {
                        let top = &self.row(2 * y)[..2 * w as usize];
                        let bottom = &self.row(2 * y + 1)[..2 * w as usize];
                        let pairs = top.chunks_exact(2).zip(bottom.chunks_exact(2));
                        for (o, (t, b)) in out.iter_mut().zip(pairs) {
                            *o = ((u16::from(t[0])
                                + u16::from(t[1])
                                + u16::from(b[0])
                                + u16::from(b[1])
                                + 2)
                                / 4) as u8;
                        }
                    }
                    data
                },
            );
            return Image {
                width: w,
                height: h,
                data: RVec::from(data),
            };
        }
        let mut data = Vec::with_capacity(w as usize * h as usize);
        for y in 0..h {
            let (r0, r1) = (
                (2 * y).min(self.height - 1),
                (2 * y + 1).min(self.height - 1),
            );
            let (top, bottom) = (self.row(r0), self.row(r1));
            for x in 0..w {
                let (c0, c1) = (
                    (2 * x).min(self.width - 1) as usize,
                    (2 * x + 1).min(self.width - 1) as usize,
                );
                let sum = u32::from(top[c0])
                    + u32::from(top[c1])
                    + u32::from(bottom[c0])
                    + u32::from(bottom[c1]);
                data.push(((sum + 2) / 4) as u8);
            }
        }
        Image {
            width: w,
            height: h,
            data: RVec::from(data),
        }
    }

    pub fn to_rgb(&self) -> RgbImage {
        self.map(|&v| [v, v, v])
    }
}

/// `weighted / 1000` for every weighted sum of an RGB pixel (at most 255,500), without the
/// division: `⌊⌊v / 8⌋ / 125⌋ = ⌊v / 1000⌋`, and the multiply-shift is exact for
/// `v / 8 < 2¹⁵` (checked over the whole range in the tests). It keeps the conversion in
/// 32-bit lanes, which vectorise.
#[inline(always)]
fn luma_601(weighted: u32) -> u8 {
    (((weighted >> 3) * 33_555) >> 22) as u8
}

impl RgbImage {
    /// Luma by the Rec. 601 weights, as OpenCV's RGB→grey conversion.
    pub fn to_gray(&self) -> GrayImage {
        self.to_gray_by(Build::Detected)
    }

    fn to_gray_by(&self, build: Build) -> GrayImage {
        let data: Vec<u8> = simd::run(
            build,
            #[inline(always)]
            || {
                self.data
                    .iter()
                    .map(|&[r, g, b]| {
                        luma_601(299 * u32::from(r) + 587 * u32::from(g) + 114 * u32::from(b) + 500)
                    })
                    .collect()
            },
        );
        Image {
            width: self.width,
            height: self.height,
            data: RVec::from(data),
        }
    }

    /// Reads a PNG or JPEG file (grey images are replicated to three channels).
    pub fn read(path: &Path) -> Result<RgbImage, ImageError> {
        let decoded = ::image::open(path).map_err(|e| ImageError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let rgb = decoded.into_rgb8();
        let (width, height) = rgb.dimensions();
        let pixels: Vec<[u8; 3]> = bytemuck::cast_slice::<u8, [u8; 3]>(rgb.as_raw()).to_vec();
        Image::from_vec(width, height, pixels)
    }

    /// Writes a PNG through a temporary file, so a failed write leaves no partial file.
    pub fn write_png(&self, path: &Path) -> Result<(), ImageError> {
        let bytes: &[u8] = bytemuck::cast_slice(self.data());
        let buffer = ::image::RgbImage::from_raw(self.width, self.height, bytes.to_vec())
            .ok_or_else(|| ImageError::Write {
                path: path.display().to_string(),
                message: "buffer size does not match".into(),
            })?;
        crate::formats::write_atomically(path, |file| {
            buffer
                .write_to(file, ::image::ImageFormat::Png)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })
        .map_err(|e| ImageError::Write {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

impl DepthImage {
    /// Reads a 16-bit PNG depth image, dividing by `scale` (5000 per metre in TUM).
    pub fn read_png16(path: &Path, scale: f32) -> Result<DepthImage, ImageError> {
        let decoded = ::image::open(path).map_err(|e| ImageError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let luma = decoded.into_luma16();
        let (width, height) = luma.dimensions();
        let depth = luma
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / scale)
            .collect();
        Image::from_vec(width, height, depth)
    }
}

impl DepthImage {
    /// Writes a 16-bit PNG of `depth · scale` (TUM: 5000 per metre); 0 stays "no depth".
    pub fn write_png16(&self, path: &Path, scale: f32) -> Result<(), ImageError> {
        let values: Vec<u16> = self
            .data()
            .iter()
            .map(|&d| {
                if d > 0.0 {
                    (d * scale).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        let buffer = ::image::ImageBuffer::<::image::Luma<u16>, Vec<u16>>::from_raw(
            self.width,
            self.height,
            values,
        )
        .ok_or_else(|| ImageError::Write {
            path: path.display().to_string(),
            message: "buffer size does not match".into(),
        })?;
        crate::formats::write_atomically(path, |file| {
            ::image::DynamicImage::ImageLuma16(buffer)
                .write_to(file, ::image::ImageFormat::Png)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })
        .map_err(|e| ImageError::Write {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

/// Intensity pyramid: level 0 is the full image, each next level half the size.
#[derive(Clone, Debug)]
pub struct Pyramid {
    levels: Vec<GrayImage>,
}

impl Pyramid {
    /// Builds up to `levels` levels, stopping early when a level would be under 8 pixels.
    pub fn new(base: GrayImage, levels: usize) -> Self {
        let mut all = vec![base];
        while all.len() < levels.max(1) {
            let last = &all[all.len() - 1];
            if last.width() < 16 || last.height() < 16 {
                break;
            }
            let next = last.half_sample();
            all.push(next);
        }
        Pyramid { levels: all }
    }

    pub fn levels(&self) -> &[GrayImage] {
        &self.levels
    }

    pub fn into_levels(self) -> Vec<GrayImage> {
        self.levels
    }

    pub fn level(&self, i: usize) -> Option<&GrayImage> {
        self.levels.get(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_build_of_grey_and_halving_gives_the_same_pixels() {
        let mut rng = crate::rng::Pcg32::new(3, 2);
        let (w, h) = (161u32, 45u32);
        let mut rgb = RgbImage::filled(w, h, [0, 0, 0]);
        for y in 0..h {
            for x in 0..w {
                let mut c = || rng.below(256) as u8;
                rgb.set(x, y, [c(), c(), c()]);
            }
        }
        let grey = rgb.to_gray_by(Build::Baseline);
        assert_eq!(rgb.to_gray_by(Build::Detected), grey);
        assert_eq!(
            grey.half_sample_by(Build::Detected),
            grey.half_sample_by(Build::Baseline)
        );
        assert_ne!(grey.data().iter().min(), grey.data().iter().max());
    }

    #[test]
    fn a_bilinear_grid_matches_sample_by_sample_and_refuses_the_outside() {
        let mut image = GrayImage::filled(12, 10, 0);
        for y in 0..10 {
            for x in 0..12 {
                image.set(x, y, ((x * 37 + y * 91) % 251) as u8);
            }
        }
        let mut out = [0f32; 12];
        // Inside, against the right edge (sample by sample), and beyond it.
        for (x, y) in [(2.3, 1.7), (0.0, 0.0), (7.6, 6.2), (8.0, 7.0)] {
            image.bilinear_grid(x, y, 4, 3, &mut out).unwrap();
            for j in 0..3 {
                for i in 0..4 {
                    let expected = image.bilinear(x + i as f64, y + j as f64).unwrap();
                    // f32 against f64 on grey levels up to 255.
                    assert!(
                        (f64::from(out[j * 4 + i]) - expected).abs() < 1e-4,
                        "({x}, {y}) + ({i}, {j})"
                    );
                }
            }
        }
        assert!(image.bilinear_grid(8.1, 0.0, 4, 3, &mut out).is_none());
        // A rotated, scaled grid against sample by sample; and one reaching outside.
        let mut warped = [0f32; 12];
        let (origin, step_x, step_y) = ([3.2, 2.1], [0.9, 0.4], [-0.35, 1.1]);
        image
            .bilinear_affine_grid(origin, step_x, step_y, 4, 3, &mut warped)
            .unwrap();
        for j in 0..3 {
            for i in 0..4 {
                let (i, j) = (i as f64, j as f64);
                let expected = image
                    .bilinear(
                        origin[0] + i * step_x[0] + j * step_y[0],
                        origin[1] + i * step_x[1] + j * step_y[1],
                    )
                    .unwrap();
                let got = warped[j as usize * 4 + i as usize];
                assert!((f64::from(got) - expected).abs() < 1e-3, "({i}, {j})");
            }
        }
        assert!(image
            .bilinear_affine_grid([9.5, 2.0], step_x, step_y, 4, 3, &mut warped)
            .is_none());
        assert!(image.bilinear_grid(-0.1, 0.0, 4, 3, &mut out).is_none());
        assert!(image.bilinear_grid(0.0, 7.5, 4, 3, &mut out).is_none());
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let error = GrayImage::from_vec(4, 3, vec![0; 11]).unwrap_err();
        assert!(error.to_string().contains("needs 12"), "{error}");
    }

    #[test]
    fn bilinear_interpolates_between_pixels() {
        let image = GrayImage::from_vec(2, 2, vec![0, 100, 100, 200]).unwrap();
        assert_eq!(image.bilinear(0.5, 0.5), Some(100.0));
        assert_eq!(image.bilinear(1.0, 0.0), Some(100.0));
        assert_eq!(image.bilinear(1.5, 0.0), None);
    }

    #[test]
    fn half_sample_averages_each_two_by_two_block_and_drops_odd_edges() {
        let mut rng = crate::rng::Pcg32::new(3, 0);
        for (width, height) in [(7u32, 5u32), (8, 6), (1, 4), (5, 1)] {
            let mut image = GrayImage::filled(width, height, 0);
            for y in 0..height {
                for x in 0..width {
                    image.set(x, y, rng.range(0.0, 255.0) as u8);
                }
            }
            let half = image.half_sample();
            assert_eq!(
                (half.width(), half.height()),
                ((width / 2).max(1), (height / 2).max(1))
            );
            for y in 0..half.height() {
                for x in 0..half.width() {
                    let at = |xx: u32, yy: u32| {
                        u32::from(*image.get(xx.min(width - 1), yy.min(height - 1)).unwrap())
                    };
                    let sum = at(2 * x, 2 * y)
                        + at(2 * x + 1, 2 * y)
                        + at(2 * x, 2 * y + 1)
                        + at(2 * x + 1, 2 * y + 1);
                    assert_eq!(
                        u32::from(*half.get(x, y).unwrap()),
                        (sum + 2) / 4,
                        "{width}×{height} at ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn pyramid_of_640_by_480_has_four_levels_down_to_80_by_60() {
        let pyramid = Pyramid::new(GrayImage::filled(640, 480, 7), 4);
        let sizes: Vec<_> = pyramid
            .levels()
            .iter()
            .map(|l| (l.width(), l.height()))
            .collect();
        assert_eq!(sizes, vec![(640, 480), (320, 240), (160, 120), (80, 60)]);
        assert!(pyramid.levels()[3].data().iter().all(|&v| v == 7));
    }

    #[test]
    fn png_round_trip_and_corrupt_file_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let mut image = RgbImage::filled(5, 4, [10, 20, 30]);
        image.set(2, 1, [255, 0, 7]);
        image.write_png(&path).unwrap();
        assert_eq!(RgbImage::read(&path).unwrap(), image);

        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let error = RgbImage::read(&bad).unwrap_err().to_string();
        assert!(error.contains("bad.png"), "{error}");
    }

    #[test]
    fn grey_conversion_uses_rec601_weights() {
        let image = RgbImage::filled(1, 1, [255, 0, 0]);
        assert_eq!(image.to_gray().data()[0], 76);
        for weighted in 0..=255_500u32 {
            assert_eq!(u32::from(luma_601(weighted)), weighted / 1000, "{weighted}");
        }
    }
}
