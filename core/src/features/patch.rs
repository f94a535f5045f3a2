//! Square patches sampled with sub-pixel accuracy and compared by zero-mean SSD, which
//! ignores a change of brightness between the views.
use crate::image::GrayImage;

/// A patch of `size`×`size` samples centred on a point (size even: the centre lies between
/// the middle samples).
#[derive(Clone, Debug)]
pub struct Patch {
    pub size: usize,
    values: Vec<f64>,
    mean: f64,
}

impl Patch {
    /// Samples the patch bilinearly; `None` when it does not fit inside the image.
    pub fn sample(image: &GrayImage, x: f64, y: f64, size: usize) -> Option<Patch> {
        let half = size as f64 / 2.0 - 0.5;
        let mut values = Vec::with_capacity(size * size);
        for j in 0..size {
            for i in 0..size {
                values.push(image.bilinear(x - half + i as f64, y - half + j as f64)?);
            }
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        Some(Patch { size, values, mean })
    }

    /// Zero-mean sum of squared differences; 0 for identical patches up to brightness.
    pub fn zmssd(&self, other: &Patch) -> f64 {
        self.values
            .iter()
            .zip(&other.values)
            .map(|(a, b)| ((a - self.mean) - (b - other.mean)).powi(2))
            .sum()
    }

    /// Sum of squared deviations from the mean: a patch without texture cannot be matched.
    pub fn variance_sum(&self) -> f64 {
        self.values.iter().map(|v| (v - self.mean).powi(2)).sum()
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
        assert!(a.zmssd(&b) < 1e-9);
        let shifted = Patch::sample(&image, 9.0, 8.0, 8).unwrap();
        assert!(
            a.zmssd(&shifted) < 1e-9,
            "a linear ramp shifted is the same up to brightness"
        );
        assert!(Patch::sample(&image, 1.0, 8.0, 8).is_none());
    }
}
