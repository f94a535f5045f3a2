//! The outline of a control element's shape in its own frame (metres of the map, x–y
//! plane, centred on the anchor), its signed distance, and a triangulation for export.
use crate::instructions::Shape;

/// Segments of a circle's outline where a polygon is needed (export, bounding boxes).
pub const CIRCLE_SEGMENTS: usize = 48;

/// The shape's outline as a counter-clockwise polygon, scaled to `width` × `height`.
pub fn outline(shape: &Shape, width: f64, height: f64) -> Vec<[f64; 2]> {
    let ring = |n: usize, phase: f64, radius: f64| -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let a = phase + std::f64::consts::TAU * i as f64 / n as f64;
                [radius * a.cos() * width, radius * a.sin() * height]
            })
            .collect()
    };
    match shape {
        Shape::Circle => ring(CIRCLE_SEGMENTS, 0.0, 0.5),
        // Flat sides on the bounding box, like a stop sign.
        Shape::Octagon => ring(
            8,
            std::f64::consts::PI / 8.0,
            0.5 / (std::f64::consts::PI / 8.0).cos(),
        ),
        Shape::Rectangle => vec![
            [-width / 2.0, -height / 2.0],
            [width / 2.0, -height / 2.0],
            [width / 2.0, height / 2.0],
            [-width / 2.0, height / 2.0],
        ],
        Shape::Polygon(points) => {
            let mut scaled: Vec<[f64; 2]> = points
                .iter()
                .map(|p| [p[0] * width, p[1] * height])
                .collect();
            if signed_area(&scaled) < 0.0 {
                scaled.reverse();
            }
            scaled
        }
    }
}

fn signed_area(polygon: &[[f64; 2]]) -> f64 {
    let n = polygon.len();
    (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

/// A shape prepared for many distance queries.
#[derive(Clone, Debug)]
pub enum Region {
    Ellipse { a: f64, b: f64 },
    Box { a: f64, b: f64 },
    Polygon(Vec<[f64; 2]>),
}

impl Region {
    pub fn new(shape: &Shape, width: f64, height: f64) -> Region {
        match shape {
            Shape::Circle => Region::Ellipse {
                a: width / 2.0,
                b: height / 2.0,
            },
            Shape::Rectangle => Region::Box {
                a: width / 2.0,
                b: height / 2.0,
            },
            other => Region::Polygon(outline(other, width, height)),
        }
    }

    /// Distance to the outline, negative inside (metres; for the ellipse, to first order).
    pub fn signed_distance(&self, x: f64, y: f64) -> f64 {
        match self {
            Region::Ellipse { a, b } => {
                let k = ((x / a).powi(2) + (y / b).powi(2)).sqrt();
                if k < 1e-12 {
                    return -a.min(*b);
                }
                let gradient = ((x / (a * a)).powi(2) + (y / (b * b)).powi(2)).sqrt() / k;
                (k - 1.0) / gradient
            }
            Region::Box { a, b } => {
                let (dx, dy) = (x.abs() - a, y.abs() - b);
                if dx > 0.0 || dy > 0.0 {
                    // Not `hypot`: its care for overflow costs a library call per pixel.
                    let (dx, dy) = (dx.max(0.0), dy.max(0.0));
                    (dx * dx + dy * dy).sqrt()
                } else {
                    dx.max(dy)
                }
            }
            Region::Polygon(points) => polygon_signed_distance(points, x, y),
        }
    }
}

fn polygon_signed_distance(points: &[[f64; 2]], x: f64, y: f64) -> f64 {
    let n = points.len();
    // The nearest edge by squared distance, one square root at the end.
    let mut nearest_sq = f64::INFINITY;
    let mut inside = false;
    for i in 0..n {
        let (a, b) = (points[i], points[(i + 1) % n]);
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let length2 = ex * ex + ey * ey;
        let t = if length2 > 0.0 {
            (((x - a[0]) * ex + (y - a[1]) * ey) / length2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (dx, dy) = (x - a[0] - t * ex, y - a[1] - t * ey);
        nearest_sq = nearest_sq.min(dx * dx + dy * dy);
        // Even-odd crossing of a ray towards +x.
        if (a[1] > y) != (b[1] > y) && x < a[0] + (y - a[1]) / (b[1] - a[1]) * ex {
            inside = !inside;
        }
    }
    let nearest = nearest_sq.sqrt();
    if inside {
        -nearest
    } else {
        nearest
    }
}

/// Triangles (indices into `polygon`) covering a simple polygon, by ear clipping; the
/// polygon is counter-clockwise as [`outline`] gives it.
pub fn triangulate(polygon: &[[f64; 2]]) -> Vec<[u32; 3]> {
    let mut remaining: Vec<usize> = (0..polygon.len()).collect();
    let mut triangles = Vec::new();
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    while remaining.len() > 3 {
        let n = remaining.len();
        let ear = (0..n).find(|&i| {
            let (p, c, q) = (
                polygon[remaining[(i + n - 1) % n]],
                polygon[remaining[i]],
                polygon[remaining[(i + 1) % n]],
            );
            if cross(p, c, q) <= 0.0 {
                return false;
            }
            remaining.iter().all(|&j| {
                let r = polygon[j];
                r == p
                    || r == c
                    || r == q
                    || !(cross(p, c, r) >= 0.0 && cross(c, q, r) >= 0.0 && cross(q, p, r) >= 0.0)
            })
        });
        // A self-intersecting outline has no ear left; fan the rest rather than loop.
        let i = ear.unwrap_or(0);
        triangles.push([
            remaining[(i + n - 1) % n] as u32,
            remaining[i] as u32,
            remaining[(i + 1) % n] as u32,
        ]);
        remaining.remove(i);
    }
    if remaining.len() == 3 {
        triangles.push([
            remaining[0] as u32,
            remaining[1] as u32,
            remaining[2] as u32,
        ]);
    }
    triangles
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_negative_inside_and_zero_on_the_outline() {
        let shapes = [
            Shape::Circle,
            Shape::Octagon,
            Shape::Rectangle,
            Shape::Polygon(vec![[-0.5, -0.5], [0.5, -0.5], [0.0, 0.5]]),
        ];
        for shape in &shapes {
            let region = Region::new(shape, 0.2, 0.1);
            assert!(region.signed_distance(0.0, 0.0) < 0.0, "{shape:?}");
            assert!(region.signed_distance(0.3, 0.0) > 0.0, "{shape:?}");
            for p in outline(shape, 0.2, 0.1) {
                let d = region.signed_distance(p[0], p[1]);
                assert!(d.abs() < 1e-9, "{shape:?} {p:?} {d}");
            }
        }
        let rectangle = Region::new(&Shape::Rectangle, 0.2, 0.1);
        assert!((rectangle.signed_distance(0.0, 0.0) + 0.05).abs() < 1e-12);
        assert!((rectangle.signed_distance(0.2, 0.0) - 0.1).abs() < 1e-12);
        let circle = Region::new(&Shape::Circle, 0.2, 0.2);
        assert!((circle.signed_distance(0.05, 0.0) + 0.05).abs() < 1e-12);
    }

    #[test]
    fn octagon_touches_its_box_with_flat_sides() {
        let region = Region::new(&Shape::Octagon, 1.0, 1.0);
        assert!(region.signed_distance(0.5, 0.0).abs() < 1e-12);
        assert!(region.signed_distance(0.0, -0.5).abs() < 1e-12);
        assert!(region.signed_distance(0.45, 0.45) > 0.0, "corners are cut");
    }

    #[test]
    fn ear_clipping_covers_a_concave_polygon() {
        let l_shape = Shape::Polygon(vec![
            [-0.5, -0.5],
            [0.5, -0.5],
            [0.5, 0.0],
            [0.0, 0.0],
            [0.0, 0.5],
            [-0.5, 0.5],
        ]);
        let polygon = outline(&l_shape, 1.0, 1.0);
        let triangles = triangulate(&polygon);
        assert_eq!(triangles.len(), polygon.len() - 2);
        let area: f64 = triangles
            .iter()
            .map(|t| {
                signed_area(&[
                    polygon[t[0] as usize],
                    polygon[t[1] as usize],
                    polygon[t[2] as usize],
                ])
            })
            .sum();
        assert!((area - 0.75).abs() < 1e-12, "{area}");
    }
}
