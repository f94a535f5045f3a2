//! FAST-9 corners (Rosten & Drummond): a pixel is a corner when 9 contiguous pixels of the
//! 16 on a circle of radius 3 are all brighter or all darker than it by a threshold. The
//! score is the largest threshold for which it stays a corner; non-maximum suppression over
//! 3×3 keeps one corner per blob.
use crate::image::GrayImage;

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

/// For every 16-bit ring mask, whether it holds an arc of nine: one bit per mask.
static ARCS_OF_NINE: [u64; 1024] = {
    let mut table = [0u64; 1024];
    let mut mask = 0u32;
    while mask < 1 << 16 {
        let doubled = mask | (mask << 16);
        let mut run = doubled;
        let mut shift = 1;
        while shift < 9 {
            run &= doubled >> shift;
            shift += 1;
        }
        if run != 0 {
            table[(mask >> 6) as usize] |= 1 << (mask & 63);
        }
        mask += 1;
    }
    table
};

fn holds_arc_of_nine(mask: u16) -> bool {
    ARCS_OF_NINE[usize::from(mask >> 6)] & (1 << (mask & 63)) != 0
}

/// The largest threshold for which it stays a corner: over every arc of 9 and both
/// polarities, the arc's smallest difference from the centre, less one (the test is strict).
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
    let (w, h) = (image.width() as i32, image.height() as i32);
    if w < 7 || h < 7 {
        return Vec::new();
    }
    let scores = corner_scores(image, threshold);
    suppress_non_maxima(&scores, w, h)
}

/// Per pixel, row-major: its score where it is a corner at `threshold`, else 0. The image
/// is at least 7×7.
fn corner_scores(image: &GrayImage, threshold: u8) -> Vec<u16> {
    let (w, h) = (image.width() as i32, image.height() as i32);
    let data = image.data();
    let offsets: [isize; 16] = CIRCLE.map(|(dx, dy)| (dy * w + dx) as isize);
    let mut scores = vec![0u16; (w * h) as usize];
    let width = w as usize;
    let mut candidates = vec![false; width];
    for y in 3..h as usize - 3 {
        // Every arc of 9 holds ring pixel 0 or 8, and 4 or 12: a branch-free pass over the
        // row (in u8, so it vectorises) rejects most pixels on those four reads.
        let (above, row, below) = (
            &data[(y - 3) * width..(y - 2) * width],
            &data[y * width..(y + 1) * width],
            &data[(y + 3) * width..(y + 4) * width],
        );
        // Equal-length slices, so the compiler drops the bounds checks and vectorises.
        let n = width - 6;
        let (centres, up, down) = (&row[3..][..n], &above[3..][..n], &below[3..][..n]);
        let (right, left) = (&row[6..][..n], &row[..n]);
        let flags = &mut candidates[3..][..n];
        for x in 0..n {
            let centre = centres[x];
            let (high, low) = (
                centre.saturating_add(threshold),
                centre.saturating_sub(threshold),
            );
            let (p0, p4, p8, p12) = (up[x], right[x], down[x], left[x]);
            let bright = ((p0 > high) | (p8 > high)) & ((p4 > high) | (p12 > high));
            let dark = ((p0 < low) | (p8 < low)) & ((p4 < low) | (p12 < low));
            flags[x] = bright | dark;
        }
        for x in 3..width - 3 {
            if !candidates[x] {
                continue;
            }
            let i = (y * width + x) as isize;
            let centre = row[x];
            let (high, low) = (
                centre.saturating_add(threshold),
                centre.saturating_sub(threshold),
            );
            let (mut brighter, mut darker) = (0u16, 0u16);
            for (k, offset) in offsets.iter().enumerate() {
                let v = data[(i + offset) as usize];
                brighter |= u16::from(v > high) << k;
                darker |= u16::from(v < low) << k;
            }
            if holds_arc_of_nine(brighter) || holds_arc_of_nine(darker) {
                let ring = offsets.map(|offset| i16::from(data[(i + offset) as usize]));
                scores[i as usize] = score(&ring, i16::from(centre));
            }
        }
    }
    scores
}

fn suppress_non_maxima(scores: &[u16], w: i32, h: i32) -> Vec<Corner> {
    let mut corners = Vec::new();
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            let s = scores[(y * w + x) as usize];
            if s == 0 {
                continue;
            }
            let mut is_max = true;
            'window: for dy in -1..=1 {
                for dx in -1..=1 {
                    let other = scores[((y + dy) * w + x + dx) as usize];
                    // Ties go to the first in row-major order, so a plateau keeps one corner.
                    if other > s || (other == s && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'window;
                    }
                }
            }
            if is_max {
                corners.push(Corner {
                    x: x as u32,
                    y: y as u32,
                    score: s,
                });
            }
        }
    }
    corners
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
            let scores = corner_scores(&image, threshold);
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
