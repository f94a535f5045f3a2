//! A colour mip chain of one input view and its trilinear sampling: the low-pass filters
//! that filtered blending picks per sample.
use remar_core::RgbImage;

/// Level 0 is the image; each next level halves it, rounding down as GPU mip chains do (2×2
/// box filter; a last odd row or column is dropped), down to 1×1. The GPU executor uploads
/// these same levels.
#[derive(Clone, Debug)]
pub struct MipChain {
    levels: Vec<RgbImage>,
}

impl MipChain {
    pub fn new(image: &RgbImage) -> MipChain {
        let mut levels = vec![image.clone()];
        loop {
            let last = &levels[levels.len() - 1];
            if last.width() <= 1 && last.height() <= 1 {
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

    pub fn levels(&self) -> &[RgbImage] {
        &self.levels
    }

    /// The colour around level-0 pixel `(x, y)` (centres at integers) filtered to mip level
    /// `level` (fractional: blends the two nearest levels).
    pub fn sample(&self, x: f64, y: f64, level: f64) -> [f32; 3] {
        let top = (self.levels.len() - 1) as f64;
        let level = level.clamp(0.0, top);
        // `level` is not negative: truncation is its floor, without the libm call.
        let lower = level as usize;
        let t = (level - lower as f64) as f32;
        let a = self.bilinear(lower, x, y);
        if t <= 0.0 {
            return a;
        }
        let b = self.bilinear((lower + 1).min(self.levels.len() - 1), x, y);
        [0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * t)
    }

    /// Bilinear sample of one level, clamped at the edges.
    fn bilinear(&self, level: usize, x: f64, y: f64) -> [f32; 3] {
        let image = &self.levels[level];
        // A power of two: multiplying by its inverse is exactly the division.
        let inverse_scale = 1.0 / f64::from(1u32 << level.min(31));
        let (xl, yl) = (
            (x + 0.5) * inverse_scale - 0.5,
            (y + 0.5) * inverse_scale - 0.5,
        );
        let (w, h) = (image.width() as i64, image.height() as i64);
        let (x0, y0) = (floor(xl), floor(yl));
        let (fx, fy) = ((xl - x0 as f64) as f32, (yl - y0 as f64) as f32);
        let data = image.data();
        let at = |xi: i64, yi: i64| {
            let (xi, yi) = (xi.clamp(0, w - 1), yi.clamp(0, h - 1));
            data[(yi * w + xi) as usize].map(f32::from)
        };
        let (p00, p10, p01, p11) = (
            at(x0, y0),
            at(x0 + 1, y0),
            at(x0, y0 + 1),
            at(x0 + 1, y0 + 1),
        );
        [0, 1, 2].map(|c| {
            let top = p00[c] + (p10[c] - p00[c]) * fx;
            let bottom = p01[c] + (p11[c] - p01[c]) * fx;
            top + (bottom - top) * fy
        })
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

fn half(image: &RgbImage) -> RgbImage {
    let (w, h) = (image.width(), image.height());
    let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
    let mut out = RgbImage::filled(nw, nh, [0, 0, 0]);
    for y in 0..nh {
        for x in 0..nw {
            let mut sum = [0u32; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (sx, sy) = ((2 * x + dx).min(w - 1), (2 * y + dy).min(h - 1));
                if let Some(p) = image.get(sx, sy) {
                    for c in 0..3 {
                        sum[c] += u32::from(p[c]);
                    }
                }
            }
            out.set(x, y, sum.map(|s| ((s + 2) / 4) as u8));
        }
    }
    out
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
