//! The tracker's features per frame (`output.features`): a CSV of every frame's, and each
//! tracked frame drawn with them, coloured by pyramid level as PTAM's own view draws them.
use std::{fmt::Write as _, path::PathBuf};

use remar_core::{image::RgbImage, map::Frame, roles::TrackedFeature};

/// Level 0 red, 1 yellow, 2 green, 3 blue; coarser ones grey.
const LEVEL_COLOURS: [[u8; 3]; 4] = [[255, 0, 0], [255, 255, 0], [0, 255, 0], [0, 96, 255]];

pub struct FeatureLog {
    csv: String,
    dir: PathBuf,
}

impl FeatureLog {
    /// A log whose frame drawings go to `dir` (made here).
    pub fn new(dir: PathBuf) -> Result<Self, String> {
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        Ok(FeatureLog {
            csv: "frame,timestamp,x,y,level,point_id\n".into(),
            dir,
        })
    }

    /// Adds `frame`'s features to the CSV and writes the frame drawn with them.
    pub fn record(&mut self, frame: &Frame, features: &[TrackedFeature]) -> Result<(), String> {
        for f in features {
            // Writing to a String does not fail.
            let _ = writeln!(
                self.csv,
                "{},{:.6},{:.2},{:.2},{},{}",
                frame.index, frame.timestamp, f.pixel[0], f.pixel[1], f.level, f.point_id
            );
        }
        let path = self.dir.join(format!("{:06}.png", frame.index));
        draw(&frame.image, features)
            .write_png(&path)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The CSV's text, once every frame is recorded.
    pub fn into_csv(self) -> String {
        self.csv
    }
}

/// `image` with a square outline around each feature, wider for coarser levels (the patch
/// a level's 8×8 template covers at full resolution, halved).
pub fn draw(image: &RgbImage, features: &[TrackedFeature]) -> RgbImage {
    let mut out = image.clone();
    let (width, height) = (i64::from(image.width()), i64::from(image.height()));
    for f in features {
        let colour = LEVEL_COLOURS
            .get(usize::from(f.level))
            .copied()
            .unwrap_or([160, 160, 160]);
        let half = 2i64 << f.level.min(3);
        let (cx, cy) = (f.pixel[0].round() as i64, f.pixel[1].round() as i64);
        for d in -half..=half {
            for (x, y) in [
                (cx + d, cy - half),
                (cx + d, cy + half),
                (cx - half, cy + d),
                (cx + half, cy + d),
            ] {
                if (0..width).contains(&x) && (0..height).contains(&y) {
                    out.set(x as u32, y as u32, colour);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_feature_is_outlined_in_its_level_colour_and_edges_are_clipped() {
        let image = RgbImage::filled(40, 30, [0, 0, 0]);
        let features = [
            TrackedFeature {
                pixel: [10.2, 10.0],
                level: 0,
                point_id: 1,
            },
            TrackedFeature {
                pixel: [38.0, 1.0],
                level: 1,
                point_id: 2,
            },
        ];
        let drawn = draw(&image, &features);
        // Level 0: a 5×5 outline around (10, 10), its centre untouched.
        assert_eq!(drawn.get(8, 8), Some(&[255, 0, 0]));
        assert_eq!(drawn.get(12, 10), Some(&[255, 0, 0]));
        assert_eq!(drawn.get(10, 10), Some(&[0, 0, 0]));
        // Level 1: 9×9, cut by the image's edges.
        assert_eq!(drawn.get(34, 5), Some(&[255, 255, 0]));
        assert_eq!(drawn.get(34, 1), Some(&[255, 255, 0]));
        assert_eq!(drawn.get(20, 20), Some(&[0, 0, 0]));
    }
}
