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

fn is_corner(ring: &[i16; 16], centre: i16, threshold: i16) -> bool {
    let brighter = |v: i16| v > centre + threshold;
    let darker = |v: i16| v < centre - threshold;
    for test in [&brighter as &dyn Fn(i16) -> bool, &darker] {
        let mut run = 0;
        for i in 0..16 + 8 {
            if test(ring[i % 16]) {
                run += 1;
                if run >= 9 {
                    return true;
                }
            } else {
                run = 0;
            }
        }
    }
    false
}

fn score(ring: &[i16; 16], centre: i16, threshold: i16) -> u16 {
    // Binary search for the largest threshold that still makes it a corner.
    let (mut low, mut high) = (threshold, 255i16);
    while low < high {
        let mid = (low + high + 1) / 2;
        if is_corner(ring, centre, mid) {
            low = mid
        } else {
            high = mid - 1
        }
    }
    low as u16
}

/// Corners with score above `threshold` (grey levels), at least 3 pixels from the border,
/// after 3×3 non-maximum suppression, in row-major order.
pub fn detect(image: &GrayImage, threshold: u8) -> Vec<Corner> {
    let (w, h) = (image.width() as i32, image.height() as i32);
    if w < 7 || h < 7 {
        return Vec::new();
    }
    let data = image.data();
    let at = |x: i32, y: i32| i16::from(data[(y * w + x) as usize]);
    let threshold = i16::from(threshold);
    let mut scores = vec![0u16; (w * h) as usize];
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            let centre = at(x, y);
            // Quick rejection: of pixels 1, 5, 9, 13 at least three must differ for a 9-arc.
            let compass = [at(x, y - 3), at(x + 3, y), at(x, y + 3), at(x - 3, y)];
            let bright = compass.iter().filter(|&&v| v > centre + threshold).count();
            let dark = compass.iter().filter(|&&v| v < centre - threshold).count();
            if bright < 2 && dark < 2 {
                continue;
            }
            let mut ring = [0i16; 16];
            for (i, (dx, dy)) in CIRCLE.iter().enumerate() {
                ring[i] = at(x + dx, y + dy);
            }
            if is_corner(&ring, centre, threshold) {
                scores[(y * w + x) as usize] = score(&ring, centre, threshold);
            }
        }
    }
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
