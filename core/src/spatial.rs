//! Neighbour queries on point clouds through a hashed uniform grid: k nearest and all within
//! a radius, exact, independent of insertion order.
use std::collections::HashMap;

use nalgebra::Point3;

pub struct PointGrid<'a> {
    points: &'a [Point3<f64>],
    cell: f64,
    cells: HashMap<[i64; 3], Vec<u32>>,
}

impl<'a> PointGrid<'a> {
    /// `cell` near the typical spacing of the points keeps queries fast; any positive size
    /// gives exact answers.
    pub fn new(points: &'a [Point3<f64>], cell: f64) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            1.0
        };
        let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(i as u32);
        }
        PointGrid {
            points,
            cell,
            cells,
        }
    }

    /// A cell size for about `per_cell` points per occupied cell, from the extent of the
    /// middle 96 % of the points along each axis: a few far outliers (a SLAM map has them)
    /// would otherwise make the cells so large that every query sorts the whole cloud.
    pub fn suggested_cell(points: &[Point3<f64>], per_cell: f64) -> f64 {
        if points.len() < 2 {
            return 1.0;
        }
        let spread = |axis: usize| {
            let mut values: Vec<f64> = points.iter().map(|p| p[axis]).collect();
            let last = values.len() - 1;
            let (low, high) = (last / 50, last - last / 50);
            let (_, &mut high_value, _) = values.select_nth_unstable_by(high, f64::total_cmp);
            let (_, &mut low_value, _) = values.select_nth_unstable_by(low, f64::total_cmp);
            high_value - low_value
        };
        let extent = [spread(0), spread(1), spread(2)];
        // Points of a scan lie on surfaces: their density is per area, not per volume.
        let area =
            (extent[0] * extent[1] + extent[1] * extent[2] + extent[0] * extent[2]).max(1e-12);
        (area * per_cell / points.len() as f64).sqrt().max(1e-9)
    }

    fn key(p: &Point3<f64>, cell: f64) -> [i64; 3] {
        [
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        ]
    }

    fn visit_shell(&self, centre: [i64; 3], ring: i64, mut visit: impl FnMut(u32)) {
        for dz in -ring..=ring {
            for dy in -ring..=ring {
                for dx in -ring..=ring {
                    if dx.abs().max(dy.abs()).max(dz.abs()) != ring {
                        continue;
                    }
                    if let Some(list) =
                        self.cells
                            .get(&[centre[0] + dx, centre[1] + dy, centre[2] + dz])
                    {
                        list.iter().for_each(|&i| visit(i));
                    }
                }
            }
        }
    }

    /// The `k` nearest points to `query` other than index `exclude`, nearest first, with
    /// their distances. Ties break by index.
    pub fn k_nearest(
        &self,
        query: &Point3<f64>,
        k: usize,
        exclude: Option<usize>,
    ) -> Vec<(usize, f64)> {
        let centre = Self::key(query, self.cell);
        let mut found: Vec<(usize, f64)> = Vec::new();
        let total = self.points.len() - usize::from(exclude.is_some());
        let mut ring: i64 = 0;
        loop {
            // A query far from the cloud (an outlier) would walk rings of empty cells; once
            // a ring has more cells than are occupied, look at every point instead.
            if ring > 0 && 24 * ring * ring + 2 > self.cells.len() as i64 {
                return self.k_nearest_of_all(query, k, exclude);
            }
            self.visit_shell(centre, ring, |i| {
                if Some(i as usize) != exclude {
                    found.push((i as usize, (self.points[i as usize] - query).norm()));
                }
            });
            found.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            // Points not yet visited are at least `ring · cell` away.
            if (found.len() >= k && found[k - 1].1 <= ring as f64 * self.cell)
                || found.len() >= total
            {
                found.truncate(k);
                return found;
            }
            ring += 1;
        }
    }

    fn k_nearest_of_all(
        &self,
        query: &Point3<f64>,
        k: usize,
        exclude: Option<usize>,
    ) -> Vec<(usize, f64)> {
        let mut found: Vec<(usize, f64)> = (0..self.points.len())
            .filter(|&i| Some(i) != exclude)
            .map(|i| (i, (self.points[i] - query).norm()))
            .collect();
        let order = |a: &(usize, f64), b: &(usize, f64)| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0));
        if k < found.len() {
            found.select_nth_unstable_by(k, order);
            found.truncate(k);
        }
        found.sort_by(order);
        found
    }

    /// Every point within `radius` of `query` (itself included when it is one of them).
    pub fn within(&self, query: &Point3<f64>, radius: f64) -> Vec<usize> {
        let centre = Self::key(query, self.cell);
        let rings = (radius / self.cell).ceil() as i64 + 1;
        let mut out = Vec::new();
        for ring in 0..=rings {
            self.visit_shell(centre, ring, |i| {
                if (self.points[i as usize] - query).norm() <= radius {
                    out.push(i as usize);
                }
            });
        }
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    #[test]
    fn k_nearest_and_radius_match_brute_force() {
        let mut rng = Pcg32::new(2, 2);
        let points: Vec<Point3<f64>> = (0..500)
            .map(|_| {
                Point3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(0.0, 0.1),
                )
            })
            .collect();
        for cell in [0.01, 0.1, PointGrid::suggested_cell(&points, 4.0), 5.0] {
            let grid = PointGrid::new(&points, cell);
            for q in 0..20 {
                let query = points[q];
                let mut brute: Vec<(usize, f64)> = points
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != q)
                    .map(|(i, p)| (i, (p - query).norm()))
                    .collect();
                brute.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                brute.truncate(8);
                assert_eq!(grid.k_nearest(&query, 8, Some(q)), brute, "cell {cell}");
                let mut near: Vec<usize> = points
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| (*p - query).norm() <= 0.2)
                    .map(|(i, _)| i)
                    .collect();
                near.sort_unstable();
                assert_eq!(grid.within(&query, 0.2), near);
            }
        }
    }

    /// One point a kilometre off must not make the cells huge (every query would sort the
    /// whole cloud), and its own query must not walk rings of empty cells out to the cloud.
    #[test]
    fn a_far_outlier_keeps_the_cells_small_and_is_answered_exactly() {
        let mut rng = Pcg32::new(3, 3);
        let mut points: Vec<Point3<f64>> = (0..2000)
            .map(|_| Point3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0))
            .collect();
        let without = PointGrid::suggested_cell(&points, 4.0);
        points.push(Point3::new(1000.0, 0.0, 0.0));
        let with = PointGrid::suggested_cell(&points, 4.0);
        assert!(
            (with / without - 1.0).abs() < 0.1,
            "{without} against {with}"
        );
        let grid = PointGrid::new(&points, with);
        let outlier = points.len() - 1;
        let mut brute: Vec<(usize, f64)> = (0..outlier)
            .map(|i| (i, (points[i] - points[outlier]).norm()))
            .collect();
        brute.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        brute.truncate(8);
        assert_eq!(grid.k_nearest(&points[outlier], 8, Some(outlier)), brute);
    }

    #[test]
    fn fewer_points_than_k_returns_them_all() {
        let points = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)];
        let grid = PointGrid::new(&points, 0.1);
        assert_eq!(grid.k_nearest(&Point3::origin(), 5, Some(0)).len(), 1);
    }
}
