//! Image similarity over a mask: PSNR and SSIM (8-bit luma; SSIM with an 8×8 window as
//! Wang et al. 2004 with the usual constants), and coverage.
use super::MetricError;
use crate::image::{GrayImage, RgbImage};

/// PSNR in dB over pixels where `mask` is non-zero, on all three channels.
pub fn psnr(a: &RgbImage, b: &RgbImage, mask: &GrayImage) -> Result<f64, MetricError> {
    same_size(a, b, mask)?;
    let (mut sum, mut count) = (0.0, 0usize);
    for ((pa, pb), m) in a.data().iter().zip(b.data()).zip(mask.data()) {
        if *m == 0 {
            continue;
        }
        for c in 0..3 {
            sum += (f64::from(pa[c]) - f64::from(pb[c])).powi(2);
        }
        count += 3;
    }
    if count == 0 {
        return Err(MetricError::TooFew {
            what: "PSNR mask",
            needed: 1,
            got: 0,
        });
    }
    let mse = sum / count as f64;
    Ok(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    })
}

/// Mean SSIM over the 8×8 windows (stride 4) that lie entirely inside the mask.
pub fn ssim(a: &RgbImage, b: &RgbImage, mask: &GrayImage) -> Result<f64, MetricError> {
    same_size(a, b, mask)?;
    let (ga, gb) = (a.to_gray(), b.to_gray());
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let (w, h) = (a.width(), a.height());
    let (mut total, mut windows) = (0.0, 0usize);
    let mut y = 0;
    while y + 8 <= h {
        let mut x = 0;
        while x + 8 <= w {
            let inside =
                (y..y + 8).all(|yy| (x..x + 8).all(|xx| mask.get(xx, yy).is_some_and(|m| *m > 0)));
            if inside {
                let values = |g: &GrayImage| {
                    (y..y + 8)
                        .flat_map(|yy| (x..x + 8).map(move |xx| (xx, yy)))
                        .map(|(xx, yy)| f64::from(*g.get(xx, yy).unwrap_or(&0)))
                        .collect::<Vec<_>>()
                };
                let (va, vb) = (values(&ga), values(&gb));
                let n = 64.0;
                let (ma, mb) = (va.iter().sum::<f64>() / n, vb.iter().sum::<f64>() / n);
                let sa = va.iter().map(|v| (v - ma).powi(2)).sum::<f64>() / (n - 1.0);
                let sb = vb.iter().map(|v| (v - mb).powi(2)).sum::<f64>() / (n - 1.0);
                let sab = va
                    .iter()
                    .zip(&vb)
                    .map(|(p, q)| (p - ma) * (q - mb))
                    .sum::<f64>()
                    / (n - 1.0);
                total += ((2.0 * ma * mb + c1) * (2.0 * sab + c2))
                    / ((ma * ma + mb * mb + c1) * (sa + sb + c2));
                windows += 1;
            }
            x += 4;
        }
        y += 4;
    }
    if windows == 0 {
        return Err(MetricError::TooFew {
            what: "SSIM windows inside the mask",
            needed: 1,
            got: 0,
        });
    }
    Ok(total / windows as f64)
}

/// Share of pixels the mask covers.
pub fn coverage(mask: &GrayImage) -> f64 {
    mask.data().iter().filter(|m| **m > 0).count() as f64 / mask.data().len().max(1) as f64
}

fn same_size(a: &RgbImage, b: &RgbImage, mask: &GrayImage) -> Result<(), MetricError> {
    let size = |w: u32, h: u32| format!("{w}×{h}");
    if (a.width(), a.height()) != (b.width(), b.height())
        || (a.width(), a.height()) != (mask.width(), mask.height())
    {
        return Err(MetricError::SizeMismatch {
            what: "images",
            a: size(a.width(), a.height()),
            b: size(b.width(), b.height()),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_are_perfect_and_known_error_gives_known_psnr() {
        let mut a = RgbImage::filled(16, 16, [100, 100, 100]);
        for i in 0..16 {
            a.set(i, i, [200, 10, 50]);
        }
        let mask = GrayImage::filled(16, 16, 255);
        assert_eq!(psnr(&a, &a, &mask).unwrap(), f64::INFINITY);
        assert!((ssim(&a, &a, &mask).unwrap() - 1.0).abs() < 1e-12);
        let b = a.map(|p| {
            [
                p[0].saturating_add(5),
                p[1].saturating_add(5),
                p[2].saturating_add(5),
            ]
        });
        // Every value off by 5: MSE 25, PSNR = 10·log10(255²/25) = 34.15 dB.
        assert!((psnr(&a, &b, &mask).unwrap() - 34.1514).abs() < 1e-3);
    }

    #[test]
    fn empty_mask_is_an_error() {
        let a = RgbImage::filled(8, 8, [0, 0, 0]);
        let mask = GrayImage::filled(8, 8, 0);
        assert!(psnr(&a, &a, &mask).is_err());
        assert!(ssim(&a, &a, &mask).is_err());
        assert_eq!(coverage(&mask), 0.0);
    }
}
