//! FAST-9 corners (Rosten & Drummond): a pixel is a corner when 9 contiguous pixels of the
//! 16 on a circle of radius 3 are all brighter or all darker than it by a threshold. The
//! score is the largest threshold for which it stays a corner; non-maximum suppression over
//! 3×3 keeps one corner per blob.
use crate::{
    image::GrayImage,
    simd::{self, Build},
};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub x: u32,
    pub y: u32,
    pub score: u16,
}

const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// Bit k set where ring pixels k … k + 8 (around the circle) are all set: nonzero exactly
/// when the mask holds an arc of nine. Rotations and ands only, so a row of masks vectorises.
fn arcs_of_nine(mask: u16) -> u16 {
    let two = mask & mask.rotate_right(1);
    let four = two & two.rotate_right(2);
    let eight = four & four.rotate_right(4);
    eight & mask.rotate_right(8)
}

/// Pixels per pass of the segment test: the byte masks of 32 pixels fill two SSE2
/// registers each (measured faster than 8 or 16 on a textured 640×480 frame).
const LANES: usize = 32;

/// The segment test for the `L` pixels from index `first`: bit l set where pixel
/// `first + l` has an arc of nine ring pixels all brighter or all darker than it by more
/// than `threshold`. The fixed-size
/// lanes keep the masks in registers and let the compiler vectorise every step; all the
/// ring pixels must lie inside `data`.
#[inline(always)]
fn segment_test<const L: usize>(
    data: &[u8],
    first: usize,
    offsets: &[isize; 16],
    threshold: u8,
) -> u32 {
    let centres = &data[first..first + L];
    let (mut high, mut low) = ([0u8; L], [0u8; L]);
    for l in 0..L {
        high[l] = centres[l].saturating_add(threshold);
        low[l] = centres[l].saturating_sub(threshold);
    }
    // Every arc of nine holds ring pixel 0 or 8, and 4 or 12: those four reads reject most
    // pixels, and the whole test runs only where some lane survives them.
    let ring = |k: usize| {
        let start = (first as isize + offsets[k]) as usize;
        &data[start..start + L]
    };
    let (up, right, down, left) = (ring(0), ring(4), ring(8), ring(12));
    let mut any = false;
    for l in 0..L {
        let (p0, p4, p8, p12) = (up[l], right[l], down[l], left[l]);
        let (hi, lo) = (high[l], low[l]);
        let bright = ((p0 > hi) | (p8 > hi)) & ((p4 > hi) | (p12 > hi));
        let dark = ((p0 < lo) | (p8 < lo)) & ((p4 < lo) | (p12 < lo));
        any |= bright | dark;
    }
    if !any {
        return 0;
    }
    // Ring pixels 0–7 and 8–15 in separate byte masks, sixteen lanes per SSE2 register;
    // one loop per half keeps each mask in a register across its loop.
    let half_masks = |ring_pixels: std::ops::Range<usize>| {
        let (mut brighter, mut darker) = ([0u8; L], [0u8; L]);
        for k in ring_pixels {
            let start = (first as isize + offsets[k]) as usize;
            let ring = &data[start..start + L];
            let bit = 1u8 << (k % 8);
            for l in 0..L {
                brighter[l] |= if ring[l] > high[l] { bit } else { 0 };
                darker[l] |= if ring[l] < low[l] { bit } else { 0 };
            }
        }
        (brighter, darker)
    };
    let (brighter_low, darker_low) = half_masks(0..8);
    let (brighter_high, darker_high) = half_masks(8..16);
    let mut passed = 0u32;
    for l in 0..L {
        let brighter = u16::from(brighter_low[l]) | u16::from(brighter_high[l]) << 8;
        let darker = u16::from(darker_low[l]) | u16::from(darker_high[l]) << 8;
        passed |= u32::from((arcs_of_nine(brighter) | arcs_of_nine(darker)) != 0) << l;
    }
    passed
}

/// The largest threshold for which it stays a corner: over every arc of 9 and both
/// polarities, the arc's smallest difference from the centre, less one (the test is strict).
#[inline(always)]
fn score(ring: &[i16; 16], centre: i16) -> u16 {
    // Minima over every window of 9 around the ring (doubled so windows do not wrap), by
    // doubling windows 1 → 2 → 4 → 8 and one more: fixed-size steps that vectorise.
    let mut brighter = [0i16; 32];
    let mut darker = [0i16; 32];
    for k in 0..32 {
        brighter[k] = ring[k % 16] - centre;
        darker[k] = centre - ring[k % 16];
    }
    let window_minima = |d: &[i16; 32]| -> i16 {
        let mut m2 = [0i16; 31];
        for k in 0..31 {
            m2[k] = d[k].min(d[k + 1]);
        }
        let mut m4 = [0i16; 29];
        for k in 0..29 {
            m4[k] = m2[k].min(m2[k + 2]);
        }
        let mut best = i16::MIN;
        for k in 0..16 {
            best = best.max(m4[k].min(m4[k + 4]).min(d[k + 8]));
        }
        best
    };
    let best = window_minima(&brighter).max(window_minima(&darker));
    (best - 1).clamp(0, 255) as u16
}

/// Corners with score above `threshold` (grey levels), at least 3 pixels from the border,
/// after 3×3 non-maximum suppression, in row-major order.
pub fn detect(image: &GrayImage, threshold: u8) -> Vec<Corner> {
    detect_by(Build::Detected, image, threshold)
}

/// [`detect`] by the given compilation of the segment test.
fn detect_by(build: Build, image: &GrayImage, threshold: u8) -> Vec<Corner> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    if w < 7 || h < 7 {
        return Vec::new();
    }
    let (scores, corners) = simd::run(
        build,
        #[inline(always)]
        || corner_scores(image, threshold),
    );
    suppress_non_maxima(&scores, &corners, w)
}

/// Per pixel, row-major: its score where it is a corner at `threshold`, else 0; and the
/// indices of the corners, in row-major order. The image is at least 7×7.
#[inline(always)]
fn corner_scores(image: &GrayImage, threshold: u8) -> (Vec<u16>, Vec<usize>) {
    let (width, height) = (image.width() as usize, image.height() as usize);
    let data = image.data();
    let mut scores = vec![0u16; width * height];
    let mut corners = Vec::new();
    let offsets: [isize; 16] = CIRCLE.map(|(dx, dy)| dy as isize * width as isize + dx as isize);
    let n = width - 6;
    for y in 3..height - 3 {
        let row = y * width + 3;
        // `LANES` pixels at a time, then one at a time for the rest of the row.
        let mut x = 0;
        while x < n {
            let (mut passed, lanes) = if x + LANES <= n {
                (
                    segment_test::<LANES>(data, row + x, &offsets, threshold),
                    LANES,
                )
            } else {
                (segment_test::<1>(data, row + x, &offsets, threshold), 1)
            };
            while passed != 0 {
                let i = row + x + passed.trailing_zeros() as usize;
                passed &= passed - 1;
                let ring = offsets.map(|offset| i16::from(data[(i as isize + offset) as usize]));
                scores[i] = score(&ring, i16::from(data[i]));
                corners.push(i);
            }
            x += lanes;
        }
    }
    (scores, corners)
}

/// The corners that no neighbour in their 3×3 window outscores.
fn suppress_non_maxima(scores: &[u16], corners: &[usize], width: usize) -> Vec<Corner> {
    corners
        .iter()
        .filter_map(|&i| {
            let s = scores[i];
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    let other = scores[(i as isize + dy * width as isize + dx) as usize];
                    // Ties go to the first in row-major order, so a plateau keeps one corner.
                    if other > s || (other == s && (dy < 0 || (dy == 0 && dx < 0))) {
                        return None;
                    }
                }
            }
            Some(Corner {
                x: (i % width) as u32,
                y: (i / width) as u32,
                score: s,
            })
        })
        .collect()
}

/// The best corners, at most `per_cell` in each `cell`×`cell` block, so they spread over the image.
pub fn spread(
    corners: &[Corner],
    width: u32,
    height: u32,
    cell: u32,
    per_cell: usize,
) -> Vec<Corner> {
    let (cols, rows) = (width.div_ceil(cell), height.div_ceil(cell));
    let mut cells: Vec<Vec<Corner>> = vec![Vec::new(); (cols * rows) as usize];
    for c in corners {
        cells[((c.y / cell) * cols + c.x / cell) as usize].push(*c);
    }
    let mut out = Vec::new();
    for mut bucket in cells {
        bucket.sort_by(|a, b| b.score.cmp(&a.score).then((a.y, a.x).cmp(&(b.y, b.x))));
        out.extend(bucket.into_iter().take(per_cell));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_build_of_the_segment_test_finds_the_same_corners() {
        let mut rng = crate::rng::Pcg32::new(7, 1);
        // Blocks of random grey with noise: corners everywhere, rows not a multiple of the
        // lanes.
        let (w, h) = (203u32, 77u32);
        let blocks: Vec<u8> = (0..(w / 4 + 1) * (h / 4 + 1))
            .map(|_| rng.below(256) as u8)
            .collect();
        let mut image = GrayImage::filled(w, h, 0);
        for y in 0..h {
            for x in 0..w {
                let block = blocks[((y / 4) * (w / 4 + 1) + x / 4) as usize];
                image.set(x, y, block.saturating_add(rng.below(12) as u8));
            }
        }
        for threshold in [5, 20, 60] {
            let detected = detect_by(Build::Detected, &image, threshold);
            let baseline = detect_by(Build::Baseline, &image, threshold);
            assert!(
                baseline.len() > 50,
                "{threshold}: {} corners",
                baseline.len()
            );
            assert_eq!(detected, baseline, "threshold {threshold}");
        }
    }

    #[test]
    fn bright_square_has_corners_at_its_four_corners_only() {
        let mut image = GrayImage::filled(40, 40, 20);
        for y in 10..30 {
            for x in 10..30 {
                image.set(x, y, 220);
            }
        }
        let corners = detect(&image, 40);
        assert!(!corners.is_empty());
        for c in &corners {
            let near = |v: u32, edge: u32| (v as i32 - edge as i32).abs() <= 2;
            assert!(
                (near(c.x, 10) || near(c.x, 29)) && (near(c.y, 10) || near(c.y, 29)),
                "corner at {c:?}"
            );
        }
        for (x, y) in [(10, 10), (29, 10), (10, 29), (29, 29)] {
            assert!(
                corners
                    .iter()
                    .any(|c| (c.x as i32 - x).abs() <= 2 && (c.y as i32 - y).abs() <= 2),
                "no corner near {x},{y}"
            );
        }
    }

    /// The segment test and score straight from their definitions.
    fn brute_force_score(image: &GrayImage, x: i32, y: i32, threshold: i16) -> u16 {
        let at = |dx: i32, dy: i32| {
            i16::from(
                image
                    .get((x + dx) as u32, (y + dy) as u32)
                    .copied()
                    .unwrap_or(0),
            )
        };
        let centre = at(0, 0);
        let corner_at = |t: i16| {
            (0..16).any(|start| {
                let arc = (0..9).map(|k| CIRCLE[(start + k) % 16]);
                arc.clone().all(|(dx, dy)| at(dx, dy) > centre + t)
                    || arc.clone().all(|(dx, dy)| at(dx, dy) < centre - t)
            })
        };
        if !corner_at(threshold) {
            return 0;
        }
        (threshold..=255)
            .take_while(|&t| corner_at(t))
            .last()
            .unwrap_or(threshold) as u16
    }

    #[test]
    fn scores_match_the_segment_test_by_definition() {
        let mut rng = crate::rng::Pcg32::new(7, 0);
        let mut image = GrayImage::filled(48, 40, 0);
        for y in 0..40 {
            for x in 0..48 {
                // Blocks of random grey with noise: corners, edges and flat patches.
                let block = ((x / 6) * 31 + (y / 5) * 17) % 7;
                let v = f64::from(block * 36) + rng.range(-12.0, 12.0);
                image.set(x, y, v.clamp(0.0, 255.0) as u8);
            }
        }
        for threshold in [5u8, 20, 60] {
            let (scores, listed) = corner_scores(&image, threshold);
            let mut corners = 0;
            for y in 3..37 {
                for x in 3..45 {
                    let expected = brute_force_score(&image, x, y, i16::from(threshold));
                    assert_eq!(
                        scores[(y * 48 + x) as usize],
                        expected,
                        "({x}, {y}) at {threshold}"
                    );
                    corners += usize::from(expected > 0);
                }
            }
            assert!(corners > 0, "no corner at threshold {threshold}");
            assert_eq!(listed.len(), corners, "the list holds every scored pixel");
            assert!(listed.iter().all(|&i| scores[i] > 0));
            // Non-maximum suppression straight from its definition, over the whole image.
            let expected: Vec<(u32, u32)> = (3..37i32)
                .flat_map(|y| (3..45i32).map(move |x| (x, y)))
                .filter(|&(x, y)| {
                    let s = scores[(y * 48 + x) as usize];
                    s > 0
                        && (-1..=1).all(|dy| {
                            (-1..=1).all(|dx| {
                                let other = scores[((y + dy) * 48 + x + dx) as usize];
                                let earlier = dy < 0 || (dy == 0 && dx < 0);
                                other < s || (other == s && !earlier)
                            })
                        })
                })
                .map(|(x, y)| (x as u32, y as u32))
                .collect();
            let detected: Vec<(u32, u32)> = detect(&image, threshold)
                .iter()
                .map(|c| (c.x, c.y))
                .collect();
            assert_eq!(detected, expected, "threshold {threshold}");
        }
    }

    #[test]
    fn flat_image_has_none_and_edges_are_not_corners() {
        assert!(detect(&GrayImage::filled(30, 30, 100), 10).is_empty());
        let mut edge = GrayImage::filled(30, 30, 0);
        for y in 0..30 {
            for x in 15..30 {
                edge.set(x, y, 255);
            }
        }
        assert!(detect(&edge, 30).is_empty());
    }

    #[test]
    fn spread_keeps_the_best_per_cell() {
        let corners = vec![
            Corner {
                x: 1,
                y: 1,
                score: 5,
            },
            Corner {
                x: 2,
                y: 2,
                score: 9,
            },
            Corner {
                x: 20,
                y: 2,
                score: 1,
            },
        ];
        let kept = spread(&corners, 32, 16, 16, 1);
        assert_eq!(
            kept,
            vec![
                Corner {
                    x: 2,
                    y: 2,
                    score: 9
                },
                Corner {
                    x: 20,
                    y: 2,
                    score: 1
                }
            ]
        );
    }
}
