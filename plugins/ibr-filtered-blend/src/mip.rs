//! A colour mip chain of one input view and its trilinear sampling: the low-pass filters
//! that filtered blending picks per sample.
use remar_core::RgbImage;

/// Level 0 is the image; each next level halves it, rounding down as GPU mip chains do (2×2
/// box filter; a last odd row or column is dropped), down to 1×1. The GPU executor uploads
/// these same levels.
#[derive(Clone, Debug)]
pub struct MipChain {
    levels: Vec<Level>,
}

/// One level, as RGBA with opaque alpha: the GPU's texel format, and four lanes that the
/// sampler filters together.
#[derive(Clone, Debug)]
pub struct Level {
    width: u32,
    height: u32,
    texels: Vec<[u8; 4]>,
}

impl Level {
    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn texels(&self) -> &[[u8; 4]] {
        &self.texels
    }
}

impl MipChain {
    pub fn new(image: &RgbImage) -> MipChain {
        let mut levels = vec![Level {
            width: image.width(),
            height: image.height(),
            texels: image
                .data()
                .iter()
                .map(|p| [p[0], p[1], p[2], 255])
                .collect(),
        }];
        loop {
            let last = &levels[levels.len() - 1];
            if last.width <= 1 && last.height <= 1 {
                break;
            }
            let next = half(last);
            levels.push(next);
        }
        MipChain { levels }
    }

    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    pub fn levels(&self) -> &[Level] {
        &self.levels
    }

    /// The colour around level-0 pixel `(x, y)` (centres at integers) filtered to mip level
    /// `level` (fractional: blends the two nearest levels).
    #[inline(always)]
    pub fn sample(&self, x: f64, y: f64, level: f64) -> [f32; 3] {
        let top = (self.levels.len() - 1) as f64;
        let level = level.clamp(0.0, top);
        // `level` is not negative: truncation is its floor, without the libm call.
        let lower = level as usize;
        let t = (level - lower as f64) as f32;
        let a = self.bilinear(lower, x, y);
        if t <= 0.0 {
            return [a[0], a[1], a[2]];
        }
        let b = self.bilinear((lower + 1).min(self.levels.len() - 1), x, y);
        let mut out = [0.0f32; 4];
        for c in 0..4 {
            out[c] = a[c] + (b[c] - a[c]) * t;
        }
        [out[0], out[1], out[2]]
    }

    /// Bilinear sample of one level, clamped at the edges; all four lanes alike, so that
    /// they run as one vector.
    #[inline(always)]
    fn bilinear(&self, level: usize, x: f64, y: f64) -> [f32; 4] {
        let image = &self.levels[level];
        // A power of two: multiplying by its inverse is exactly the division.
        let inverse_scale = 1.0 / f64::from(1u32 << level.min(31));
        let (xl, yl) = (
            (x + 0.5) * inverse_scale - 0.5,
            (y + 0.5) * inverse_scale - 0.5,
        );
        let (w, h) = (i64::from(image.width), i64::from(image.height));
        let (x0, y0) = (floor(xl), floor(yl));
        let (fx, fy) = ((xl - x0 as f64) as f32, (yl - y0 as f64) as f32);
        let data = &image.texels;
        let (p00, p10, p01, p11) = if x0 >= 0 && y0 >= 0 && x0 + 1 < w && y0 + 1 < h {
            // Inside: the four texels are two pairs of neighbours, no clamping needed.
            let top = (y0 * w + x0) as usize;
            let bottom = top + w as usize;
            (data[top], data[top + 1], data[bottom], data[bottom + 1])
        } else {
            let at = |xi: i64, yi: i64| {
                let (xi, yi) = (xi.clamp(0, w - 1), yi.clamp(0, h - 1));
                data[(yi * w + xi) as usize]
            };
            (
                at(x0, y0),
                at(x0 + 1, y0),
                at(x0, y0 + 1),
                at(x0 + 1, y0 + 1),
            )
        };
        let mut out = [0.0f32; 4];
        for c in 0..4 {
            let (a, b) = (f32::from(p00[c]), f32::from(p10[c]));
            let (d, e) = (f32::from(p01[c]), f32::from(p11[c]));
            let top = a + (b - a) * fx;
            let bottom = d + (e - d) * fx;
            out[c] = top + (bottom - top) * fy;
        }
        out
    }
}

/// `x.floor()` as an integer without the libm call that targets without SSE4.1 make of it.
fn floor(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t - 1
    } else {
        t
    }
}

fn half(level: &Level) -> Level {
    let (w, h) = (level.width, level.height);
    let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
    let mut texels = Vec::with_capacity((nw * nh) as usize);
    for y in 0..nh {
        for x in 0..nw {
            let mut sum = [0u32; 4];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = ((2 * x + dx).min(w - 1), (2 * y + dy).min(h - 1));
                let p = level.texels[(sy * w + sx) as usize];
                for c in 0..4 {
                    sum[c] += u32::from(p[c]);
                }
            }
            texels.push(sum.map(|s| ((s + 2) / 4) as u8));
        }
    }
    Level {
        width: nw,
        height: nh,
        texels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(size: u32) -> RgbImage {
        let mut image = RgbImage::filled(size, size, [0, 0, 0]);
        for y in 0..size {
            for x in 0..size {
                if (x + y) % 2 == 0 {
                    image.set(x, y, [200, 100, 50]);
                }
            }
        }
        image
    }

    #[test]
    fn levels_halve_down_to_one_pixel() {
        let chain = MipChain::new(&RgbImage::filled(10, 3, [1, 2, 3]));
        let sizes: Vec<_> = chain
            .levels()
            .iter()
            .map(|l| (l.width(), l.height()))
            .collect();
        assert_eq!(sizes, vec![(10, 3), (5, 1), (2, 1), (1, 1)]);
    }

    #[test]
    fn level_zero_reproduces_pixels_and_coarse_levels_average_them() {
        let chain = MipChain::new(&checker(8));
        assert_eq!(chain.sample(2.0, 2.0, 0.0), [200.0, 100.0, 50.0]);
        assert_eq!(chain.sample(3.0, 2.0, 0.0), [0.0, 0.0, 0.0]);
        // One level up every texel holds two of each colour.
        let mean = chain.sample(3.0, 2.0, 1.0);
        assert!((mean[0] - 100.0).abs() < 1.0, "{mean:?}");
        // Half way between levels 0 and 1: half way between pixel and mean.
        let between = chain.sample(2.0, 2.0, 0.5);
        assert!((between[0] - 150.0).abs() < 1.0, "{between:?}");
        // Beyond the top the one-pixel level holds.
        let top = chain.sample(0.0, 0.0, 99.0);
        assert!((top[0] - 100.0).abs() < 1.0, "{top:?}");
    }
}
