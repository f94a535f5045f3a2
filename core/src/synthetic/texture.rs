//! Procedural, seeded textures with detail at every scale, so that corners and gradients
//! are found everywhere and no patch repeats.
use crate::{image::RgbImage, rng::Pcg32};

/// A lattice of random values, interpolated smoothly (value noise), tiling with `period`.
struct ValueNoise {
    period: usize,
    values: Vec<f64>,
}

impl ValueNoise {
    fn new(period: usize, rng: &mut Pcg32) -> Self {
        ValueNoise {
            period,
            values: (0..period * period).map(|_| rng.uniform()).collect(),
        }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let p = self.period;
        let (xf, yf) = (x.floor(), y.floor());
        let (tx, ty) = (x - xf, y - yf);
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let index = |i: f64, j: f64| {
            let (i, j) = (
                (i as i64).rem_euclid(p as i64) as usize,
                (j as i64).rem_euclid(p as i64) as usize,
            );
            self.values[j * p + i]
        };
        let top = index(xf, yf) * (1.0 - sx) + index(xf + 1.0, yf) * sx;
        let bottom = index(xf, yf + 1.0) * (1.0 - sx) + index(xf + 1.0, yf + 1.0) * sx;
        top * (1.0 - sy) + bottom * sy
    }
}

/// The look of one material: two base colours mixed by multi-octave noise, with scattered
/// marks (dots and strokes) for corners.
#[derive(Clone, Copy, Debug)]
pub struct Material {
    pub dark: [f64; 3],
    pub light: [f64; 3],
    /// Marks per 100×100 texels.
    pub mark_density: f64,
}

/// Makes a `size`×`size` texture; the same seed gives the same texture.
pub fn make_texture(size: u32, material: Material, seed: u64) -> RgbImage {
    let mut rng = Pcg32::new(seed, 0x7e57);
    let octaves: Vec<(ValueNoise, f64)> = (0..6)
        .map(|o| {
            let period = 4usize << o;
            (ValueNoise::new(period, &mut rng), 0.75f64.powi(o))
        })
        .collect();
    let norm: f64 = octaves.iter().map(|(_, w)| w).sum();
    let mut image = RgbImage::filled(size, size, [0, 0, 0]);
    for y in 0..size {
        for x in 0..size {
            let (u, v) = (
                f64::from(x) / f64::from(size),
                f64::from(y) / f64::from(size),
            );
            let n: f64 = octaves
                .iter()
                .map(|(noise, w)| w * noise.at(u * noise.period as f64, v * noise.period as f64))
                .sum::<f64>()
                / norm;
            let t = ((n - 0.5) * 1.6 + 0.5).clamp(0.0, 1.0);
            let c = |i: usize| {
                (material.dark[i] * (1.0 - t) + material.light[i] * t).clamp(0.0, 255.0) as u8
            };
            image.set(x, y, [c(0), c(1), c(2)]);
        }
    }
    let marks = (material.mark_density * f64::from(size * size) / 10000.0) as u32;
    for _ in 0..marks {
        let (cx, cy) = (
            rng.range(0.0, f64::from(size)),
            rng.range(0.0, f64::from(size)),
        );
        let shade = if rng.uniform() < 0.5 { 0.25 } else { 1.6 };
        let colour = |c: [f64; 3]| [c[0] * shade, c[1] * shade, c[2] * shade];
        let mark = colour(if shade < 1.0 {
            material.dark
        } else {
            material.light
        });
        let pixel = [
            mark[0].clamp(0.0, 255.0) as u8,
            mark[1].clamp(0.0, 255.0) as u8,
            mark[2].clamp(0.0, 255.0) as u8,
        ];
        if rng.uniform() < 0.6 {
            let radius = rng.range(1.5, 4.5);
            let r = radius.ceil() as i64;
            for dy in -r..=r {
                for dx in -r..=r {
                    if ((dx * dx + dy * dy) as f64) <= radius * radius {
                        let (px, py) = (
                            (cx as i64 + dx).rem_euclid(i64::from(size)),
                            (cy as i64 + dy).rem_euclid(i64::from(size)),
                        );
                        image.set(px as u32, py as u32, pixel);
                    }
                }
            }
        } else {
            let angle = rng.range(0.0, std::f64::consts::PI);
            let length = rng.range(6.0, 18.0);
            let steps = (length * 2.0) as i64;
            for s in 0..=steps {
                let t = s as f64 / 2.0 - length / 2.0;
                for w in -1..=1 {
                    let px = (cx + t * angle.cos() - f64::from(w) * angle.sin()) as i64;
                    let py = (cy + t * angle.sin() + f64::from(w) * angle.cos()) as i64;
                    image.set(
                        px.rem_euclid(i64::from(size)) as u32,
                        py.rem_euclid(i64::from(size)) as u32,
                        pixel,
                    );
                }
            }
        }
    }
    image
}

#[cfg(test)]
mod tests {
    use super::*;

    const WOOD: Material = Material {
        dark: [90.0, 55.0, 30.0],
        light: [200.0, 150.0, 95.0],
        mark_density: 3.0,
    };

    #[test]
    fn same_seed_same_texture_other_seed_other_texture() {
        assert_eq!(make_texture(64, WOOD, 3), make_texture(64, WOOD, 3));
        assert_ne!(make_texture(64, WOOD, 3), make_texture(64, WOOD, 4));
    }

    #[test]
    fn texture_has_contrast_everywhere() {
        let texture = make_texture(256, WOOD, 1).to_gray();
        // Every 32×32 block has visible variation.
        for by in 0..8 {
            for bx in 0..8 {
                let values: Vec<u8> = (0..32)
                    .flat_map(|y| (0..32).map(move |x| (bx * 32 + x, by * 32 + y)))
                    .map(|(x, y)| *texture.get(x, y).unwrap())
                    .collect();
                let (min, max) = (values.iter().min().unwrap(), values.iter().max().unwrap());
                assert!(max - min > 25, "block {bx},{by} is flat: {min}..{max}");
            }
        }
    }
}
