//! Square patches sampled with sub-pixel accuracy and compared by zero-mean SSD, which
//! ignores a change of brightness between the views.
use crate::image::GrayImage;

/// A patch of `size`×`size` samples centred on a point (size even: the centre lies between
/// the middle samples).
#[derive(Clone, Debug)]
pub struct Patch {
    pub size: usize,
    /// The samples less their mean, row-major: zero-mean comparisons need no more. In
    /// `f32`, as the grid sampler gives them; grey levels need no more.
    centred: Vec<f32>,
    variance_sum: f64,
}

/// Lanes of the ZMSSD's partial sums: independent accumulators, so the loop vectorises.
const LANES: usize = 8;

/// Σ f(v) in `LANES` partial sums, which vectorises where one running sum cannot (the
/// compiler keeps a single sum's order of additions).
pub fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let chunks = values.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    let mut lanes = [0f32; LANES];
    for chunk in chunks {
        for i in 0..LANES {
            lanes[i] += f(chunk[i]);
        }
    }
    lanes.iter().sum::<f32>() + tail
}

impl Patch {
    /// Samples the patch bilinearly; `None` when it does not fit inside the image.
    pub fn sample(image: &GrayImage, x: f64, y: f64, size: usize) -> Option<Patch> {
        let half = size as f64 / 2.0 - 0.5;
        let mut samples = vec![0f32; size * size];
        image.bilinear_grid(x - half, y - half, size, size, &mut samples)?;
        Some(Patch::centred(size, samples))
    }

    /// The patch of `samples` (row-major), less their mean.
    fn centred(size: usize, mut samples: Vec<f32>) -> Patch {
        let mean = lane_sum(&samples, |v| v) / samples.len() as f32;
        for v in &mut samples {
            *v -= mean;
        }
        Patch {
            size,
            variance_sum: f64::from(lane_sum(&samples, |v| v * v)),
            centred: samples,
        }
    }

    /// Samples the patch bilinearly along the columns of `steps`: sample (i, j) lies at
    /// the centre + `steps` · (i − h, j − h), so a patch seen under a known warp can be
    /// compared with an axis-aligned one of another view. `None` when it leaves the image.
    pub fn sample_warped(
        image: &GrayImage,
        x: f64,
        y: f64,
        size: usize,
        steps: &nalgebra::Matrix2<f64>,
    ) -> Option<Patch> {
        let half = size as f64 / 2.0 - 0.5;
        let mut samples = Vec::with_capacity(size * size);
        for row in 0..size {
            for col in 0..size {
                let offset = steps * nalgebra::Vector2::new(col as f64 - half, row as f64 - half);
                samples.push(image.bilinear(x + offset.x, y + offset.y)? as f32);
            }
        }
        Some(Patch::centred(size, samples))
    }

    /// Zero-mean sum of squared differences; 0 for identical patches up to brightness.
    pub fn zmssd(&self, other: &Patch) -> f64 {
        if self.centred.len() != other.centred.len() {
            return f64::INFINITY;
        }
        let (ours, theirs) = (
            self.centred.chunks_exact(LANES),
            other.centred.chunks_exact(LANES),
        );
        let tail: f32 = ours
            .remainder()
            .iter()
            .zip(theirs.remainder())
            .map(|(a, b)| (a - b).powi(2))
            .sum();
        let mut lanes = [0f32; LANES];
        for (a, b) in ours.zip(theirs) {
            for i in 0..LANES {
                lanes[i] += (a[i] - b[i]).powi(2);
            }
        }
        f64::from(lanes.iter().sum::<f32>() + tail)
    }

    /// Sum of squared deviations from the mean: a patch without texture cannot be matched.
    pub fn variance_sum(&self) -> f64 {
        self.variance_sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> GrayImage {
        let mut image = GrayImage::filled(20, 20, 0);
        for y in 0..20 {
            for x in 0..20 {
                image.set(x, y, (x * 10 + y * 3) as u8);
            }
        }
        image
    }

    #[test]
    fn brightness_offset_does_not_count() {
        let image = ramp();
        let brighter = image.map(|v| v.saturating_add(20));
        let a = Patch::sample(&image, 8.0, 8.0, 8).unwrap();
        let b = Patch::sample(&brighter, 8.0, 8.0, 8).unwrap();
        // Zero up to the f32 rounding of the samples (grey levels around 100: 1e-5 each).
        assert!(a.zmssd(&b) < 1e-6);
        let shifted = Patch::sample(&image, 9.0, 8.0, 8).unwrap();
        assert!(
            a.zmssd(&shifted) < 1e-6,
            "a linear ramp shifted is the same up to brightness"
        );
        assert!(Patch::sample(&image, 1.0, 8.0, 8).is_none());
    }

    #[test]
    fn zmssd_and_variance_match_their_definitions() {
        let mut rng = crate::rng::Pcg32::new(11, 0);
        let mut image = GrayImage::filled(40, 40, 0);
        for y in 0..40 {
            for x in 0..40 {
                image.set(x, y, rng.range(0.0, 255.0) as u8);
            }
        }
        // Size 7 leaves a remainder past the lanes.
        for size in [8, 7] {
            let by_definition = |x: f64, y: f64| -> Vec<f64> {
                let half = size as f64 / 2.0 - 0.5;
                let values: Vec<f64> = (0..size * size)
                    .map(|k| {
                        let (i, j) = ((k % size) as f64, (k / size) as f64);
                        image.bilinear(x - half + i, y - half + j).unwrap()
                    })
                    .collect();
                let mean = values.iter().sum::<f64>() / values.len() as f64;
                values.iter().map(|v| v - mean).collect()
            };
            let (a, b) = (by_definition(12.3, 14.8), by_definition(25.6, 20.1));
            let expected: f64 = a.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum();
            let variance: f64 = a.iter().map(|p| p * p).sum();
            let pa = Patch::sample(&image, 12.3, 14.8, size).unwrap();
            let pb = Patch::sample(&image, 25.6, 20.1, size).unwrap();
            // f32 samples against f64: relative differences around 1e-7.
            assert!(
                (pa.zmssd(&pb) - expected).abs() < 1e-5 * expected,
                "size {size}"
            );
            assert!(
                (pa.variance_sum() - variance).abs() < 1e-5 * variance,
                "size {size}"
            );
        }
    }
}
