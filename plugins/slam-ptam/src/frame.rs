//! What tracking and mapping need of one image: the grey four-level pyramid, FAST corners
//! per level indexed by row (for searches in a window), and the small blurred image that
//! relocalisation compares.
use remar_core::{
    features::{fast, sbi},
    image::{GrayImage, Pyramid, RgbImage},
};

/// One pyramid level and its corners, sorted by (y, x), with the first corner of each row.
pub struct Level {
    pub image: GrayImage,
    pub corners: Vec<(u32, u32)>,
    row_start: Vec<usize>,
}

impl Level {
    fn new(image: GrayImage, threshold: u8) -> Level {
        let mut corners: Vec<(u32, u32)> = fast::detect(&image, threshold)
            .into_iter()
            .map(|c| (c.x, c.y))
            .collect();
        corners.sort_by_key(|&(x, y)| (y, x));
        let mut row_start = vec![corners.len(); image.height() as usize + 1];
        for (i, &(_, y)) in corners.iter().enumerate().rev() {
            row_start[y as usize] = i;
        }
        for y in (0..image.height() as usize).rev() {
            row_start[y] = row_start[y].min(row_start[y + 1]);
        }
        Level {
            image,
            corners,
            row_start,
        }
    }

    /// Corners within the square of half-side `radius` around (x, y).
    pub fn corners_near(
        &self,
        x: f64,
        y: f64,
        radius: f64,
    ) -> impl Iterator<Item = (u32, u32)> + '_ {
        let h = self.image.height() as i64;
        let y0 = ((y - radius).floor() as i64).clamp(0, h) as usize;
        let y1 = ((y + radius).ceil() as i64 + 1).clamp(0, h) as usize;
        let (x0, x1) = (x - radius, x + radius);
        self.corners[self.row_start[y0]..self.row_start[y1]]
            .iter()
            .copied()
            .filter(move |&(cx, _)| f64::from(cx) >= x0 && f64::from(cx) <= x1)
    }
}

pub struct TrackingFrame {
    pub levels: Vec<Level>,
    /// The small blurred image, zero mean, row-major, `sbi_size` pixels.
    pub sbi: Vec<f32>,
    pub sbi_size: (u32, u32),
}

impl TrackingFrame {
    pub fn new(image: &RgbImage, fast_thresholds: &[u8; 4]) -> TrackingFrame {
        Self::from_gray(image.to_gray(), fast_thresholds)
    }

    pub fn from_gray(image: GrayImage, fast_thresholds: &[u8; 4]) -> TrackingFrame {
        let pyramid = Pyramid::new(image, 4);
        let levels: Vec<Level> = pyramid
            .into_levels()
            .into_iter()
            .enumerate()
            .map(|(l, level)| Level::new(level, fast_thresholds[l.min(3)]))
            .collect();
        // The pyramid holds the first halvings the small image needs: start from the first
        // level small enough, or go on from the coarsest.
        let start = levels
            .iter()
            .position(|l| !sbi::needs_halving(&l.image))
            .unwrap_or(levels.len() - 1);
        let (sbi, sbi_size) = sbi::small_blurry_image(&levels[start].image);
        TrackingFrame {
            levels,
            sbi,
            sbi_size,
        }
    }

    pub fn level(&self, l: usize) -> &Level {
        &self.levels[l.min(self.levels.len() - 1)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_near_finds_exactly_those_in_the_window() {
        let mut image = GrayImage::filled(64, 48, 30);
        for (x0, y0) in [(10u32, 10u32), (40, 12), (20, 30)] {
            for y in y0..y0 + 6 {
                for x in x0..x0 + 6 {
                    image.set(x, y, 220);
                }
            }
        }
        let level = Level::new(image, 20);
        assert!(!level.corners.is_empty());
        let near: Vec<_> = level.corners_near(12.0, 12.0, 5.0).collect();
        let brute: Vec<_> = level
            .corners
            .iter()
            .copied()
            .filter(|&(x, y)| {
                (f64::from(x) - 12.0).abs() <= 5.0 && (f64::from(y) - 12.0).abs() <= 5.0
            })
            .collect();
        assert_eq!(near, brute);
        assert!(!near.is_empty());
    }
}
