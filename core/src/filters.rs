//! Point filters between SLAM and reconstruction, as a chain configured in TOML. Each step
//! reports how many points it removed (or, densifying, added). Distances are in map units, times in seconds.
use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{
    densify::{self, DensifyOptions},
    map::{MapPoint, Observation, SceneMap},
    spatial::PointGrid,
};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FilterSpec {
    /// PTAM's inlier ratio: keep points found at least `min` (0..1) of the times searched.
    Ratio { min: f64 },
    /// Keep points made at least `min_s` seconds before the map's newest point.
    Age { min_s: f64 },
    /// Statistical outlier removal: drop points whose mean distance to their `k` nearest
    /// neighbours exceeds the mean of that over all points by `std` standard deviations.
    Statistical { k: usize, std: f64 },
    /// Moving least squares: move each point onto a polynomial surface (order 1: plane,
    /// 2: quadric) fitted, Gaussian-weighted, to its neighbours within `radius`.
    Mls { radius: f64, order: u32 },
    /// One point per `cell`-sized voxel: mean position and colour, observations merged.
    Voxel { cell: f64 },
    /// Adds points matched between the keyframes with the map's poses (see
    /// [`crate::densify`]): FAST corners at `fast_threshold` (grey levels), at most one per
    /// `cell_px`-pixel cell that holds no point yet, each matched along the epipolar line in
    /// up to `partners` keyframes. Put it before `ratio`, which then judges the new points by
    /// how often the other keyframes found them.
    Densify {
        #[serde(default = "densify_cell_px")]
        cell_px: u32,
        #[serde(default = "densify_fast_threshold")]
        fast_threshold: u8,
        #[serde(default = "densify_partners")]
        partners: usize,
        /// Smallest angle between a new point's two rays (degrees): far points, whose
        /// depth is least certain, need a wider baseline.
        #[serde(default = "densify_min_parallax_deg")]
        min_parallax_deg: f64,
    },
}

fn densify_cell_px() -> u32 {
    DensifyOptions::default().cell_px
}

fn densify_fast_threshold() -> u8 {
    DensifyOptions::default().fast_threshold
}

fn densify_partners() -> usize {
    DensifyOptions::default().partners
}

fn densify_min_parallax_deg() -> f64 {
    DensifyOptions::default().min_parallax_deg
}

impl FilterSpec {
    pub fn kind(&self) -> &'static str {
        match self {
            FilterSpec::Ratio { .. } => "ratio",
            FilterSpec::Age { .. } => "age",
            FilterSpec::Statistical { .. } => "statistical",
            FilterSpec::Mls { .. } => "mls",
            FilterSpec::Voxel { .. } => "voxel",
            FilterSpec::Densify { .. } => "densify",
        }
    }

    /// The chain used when a config names none: what works on SLAM maps.
    pub fn default_chain() -> Vec<FilterSpec> {
        vec![
            FilterSpec::Ratio { min: 0.5 },
            FilterSpec::Statistical { k: 8, std: 2.0 },
        ]
    }

    fn validate(&self, index: usize) -> Result<(), FilterError> {
        let fail = |field: &str, message: String| {
            Err(FilterError::Parameter {
                index,
                kind: self.kind(),
                field: field.to_string(),
                message,
            })
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match *self {
            FilterSpec::Ratio { min } if !(0.0..=1.0).contains(&min) => {
                fail("min", format!("{min} must lie in 0..1"))
            }
            FilterSpec::Age { min_s } if !(min_s.is_finite() && min_s >= 0.0) => {
                fail("min_s", format!("{min_s} must be zero or more seconds"))
            }
            FilterSpec::Statistical { k: 0, .. } => fail("k", "must be at least 1".into()),
            FilterSpec::Statistical { std, .. } if !positive(std) => {
                fail("std", format!("{std} must be positive"))
            }
            FilterSpec::Mls { radius, .. } if !positive(radius) => {
                fail("radius", format!("{radius} must be a positive distance"))
            }
            FilterSpec::Mls { order, .. } if order != 1 && order != 2 => fail(
                "order",
                format!("{order}; expected 1 (plane) or 2 (quadric)"),
            ),
            FilterSpec::Voxel { cell } if !positive(cell) => {
                fail("cell", format!("{cell} must be a positive distance"))
            }
            FilterSpec::Densify { cell_px: 0, .. } => {
                fail("cell_px", "must be at least 1 pixel".into())
            }
            FilterSpec::Densify { partners: 0, .. } => {
                fail("partners", "must be at least 1 keyframe".into())
            }
            FilterSpec::Densify {
                min_parallax_deg, ..
            } if !(min_parallax_deg.is_finite() && (0.0..90.0).contains(&min_parallax_deg)) => {
                fail(
                    "min_parallax_deg",
                    format!("{min_parallax_deg} must lie in 0..90 degrees"),
                )
            }
            _ => Ok(()),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FilterError {
    #[error("filters.chain[{index}] ({kind}): {field}: {message}")]
    Parameter {
        index: usize,
        kind: &'static str,
        field: String,
        message: String,
    },
}

/// What one step of the chain did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilterStep {
    pub kind: &'static str,
    pub removed: usize,
    pub added: usize,
    pub remaining: usize,
}

/// Checks every step's parameters, naming the step and field of the first bad one.
pub fn validate_chain(chain: &[FilterSpec]) -> Result<(), FilterError> {
    chain
        .iter()
        .enumerate()
        .try_for_each(|(index, spec)| spec.validate(index))
}

/// Runs the chain over the map's points; keyframes are kept as they are.
pub fn apply(
    map: &SceneMap,
    chain: &[FilterSpec],
) -> Result<(SceneMap, Vec<FilterStep>), FilterError> {
    validate_chain(chain)?;
    let mut points: Vec<MapPoint> = map.points.to_vec();
    let mut steps = Vec::new();
    for spec in chain {
        let before = points.len();
        points = match *spec {
            FilterSpec::Ratio { min } => points
                .into_iter()
                .filter(|p| inlier_ratio(p) >= min)
                .collect(),
            FilterSpec::Age { min_s } => {
                let newest = points
                    .iter()
                    .map(|p| p.created_at)
                    .fold(f64::NEG_INFINITY, f64::max);
                points
                    .into_iter()
                    .filter(|p| newest - p.created_at >= min_s)
                    .collect()
            }
            FilterSpec::Statistical { k, std } => statistical(points, k, std),
            FilterSpec::Mls { radius, order } => mls(points, radius, order),
            FilterSpec::Voxel { cell } => voxel(points, cell),
            FilterSpec::Densify {
                cell_px,
                fast_threshold,
                partners,
                min_parallax_deg,
            } => {
                let options = DensifyOptions {
                    cell_px,
                    fast_threshold,
                    partners,
                    min_parallax_deg,
                    ..Default::default()
                };
                let current = SceneMap {
                    points: points.into(),
                    ..map.clone()
                };
                let added = densify::new_points(&current, &options);
                let mut points = current.points.into_vec();
                points.extend(added);
                points
            }
        };
        steps.push(FilterStep {
            kind: spec.kind(),
            removed: before.saturating_sub(points.len()),
            added: points.len().saturating_sub(before),
            remaining: points.len(),
        });
    }
    let mut filtered = map.clone();
    filtered.points = points.into();
    Ok((filtered, steps))
}

fn inlier_ratio(point: &MapPoint) -> f64 {
    let searched = point.inliers + point.outliers;
    if searched == 0 {
        1.0
    } else {
        f64::from(point.inliers) / f64::from(searched)
    }
}

fn positions(points: &[MapPoint]) -> Vec<Point3<f64>> {
    points.iter().map(|p| Point3::from(p.position)).collect()
}

fn statistical(points: Vec<MapPoint>, k: usize, std: f64) -> Vec<MapPoint> {
    if points.len() <= k {
        return points;
    }
    let cloud = positions(&points);
    let grid = PointGrid::new(&cloud, PointGrid::suggested_cell(&cloud, 4.0));
    let mean_distances: Vec<f64> = cloud
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let near = grid.k_nearest(p, k, Some(i));
            near.iter().map(|(_, d)| d).sum::<f64>() / near.len().max(1) as f64
        })
        .collect();
    let n = mean_distances.len() as f64;
    let mean = mean_distances.iter().sum::<f64>() / n;
    let sigma = (mean_distances
        .iter()
        .map(|d| (d - mean).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0))
    .sqrt();
    let limit = mean + std * sigma;
    points
        .into_iter()
        .zip(mean_distances)
        .filter(|(_, d)| *d <= limit)
        .map(|(p, _)| p)
        .collect()
}

fn mls(points: Vec<MapPoint>, radius: f64, order: u32) -> Vec<MapPoint> {
    let cloud = positions(&points);
    let grid = PointGrid::new(&cloud, radius);
    let h2 = (radius / 2.0).powi(2);
    let moved: Vec<Option<[f64; 3]>> = cloud
        .iter()
        .map(|p| {
            let neighbours = grid.within(p, radius);
            if neighbours.len() < 3 {
                return None;
            }
            let weights: Vec<f64> = neighbours
                .iter()
                .map(|&j| (-(cloud[j] - p).norm_squared() / h2).exp())
                .collect();
            let total: f64 = weights.iter().sum();
            let centroid = neighbours
                .iter()
                .zip(&weights)
                .map(|(&j, w)| cloud[j].coords * *w)
                .sum::<Vector3<f64>>()
                / total;
            let mut covariance = Matrix3::zeros();
            for (&j, w) in neighbours.iter().zip(&weights) {
                let d = cloud[j].coords - centroid;
                covariance += d * d.transpose() * *w;
            }
            let eigen = covariance.symmetric_eigen();
            let mut order_of: Vec<usize> = (0..3).collect();
            order_of.sort_by(|a, b| eigen.eigenvalues[*a].total_cmp(&eigen.eigenvalues[*b]));
            let normal = eigen.eigenvectors.column(order_of[0]).into_owned();
            let (u_axis, v_axis) = (
                eigen.eigenvectors.column(order_of[2]).into_owned(),
                eigen.eigenvectors.column(order_of[1]).into_owned(),
            );
            let local = |q: &Point3<f64>| {
                let d = q.coords - centroid;
                (d.dot(&u_axis), d.dot(&v_axis), d.dot(&normal))
            };
            let (pu, pv, _) = local(p);
            let height = if order == 2 && neighbours.len() >= 6 {
                let mut a = DMatrix::zeros(neighbours.len(), 6);
                let mut b = DVector::zeros(neighbours.len());
                for (row, (&j, w)) in neighbours.iter().zip(&weights).enumerate() {
                    let (u, v, n) = local(&cloud[j]);
                    let sw = w.sqrt();
                    for (col, value) in [1.0, u, v, u * u, u * v, v * v].iter().enumerate() {
                        a[(row, col)] = value * sw;
                    }
                    b[row] = n * sw;
                }
                match crate::geometry::bounded_svd(a, true, true).map(|svd| svd.solve(&b, 1e-12)) {
                    Some(Ok(c)) => {
                        c[0] + c[1] * pu
                            + c[2] * pv
                            + c[3] * pu * pu
                            + c[4] * pu * pv
                            + c[5] * pv * pv
                    }
                    // A neighbourhood the fit cannot use keeps the point on its plane.
                    Some(Err(_)) | None => 0.0,
                }
            } else {
                0.0
            };
            Some((centroid + u_axis * pu + v_axis * pv + normal * height).into())
        })
        .collect();
    points
        .into_iter()
        .zip(moved)
        .map(|(mut point, position)| {
            if let Some(position) = position {
                point.position = position;
            }
            point
        })
        .collect()
}

fn voxel(points: Vec<MapPoint>, cell: f64) -> Vec<MapPoint> {
    let mut cells: BTreeMap<[i64; 3], Vec<MapPoint>> = BTreeMap::new();
    for point in points {
        let key = point.position.map(|v| (v / cell).floor() as i64);
        cells.entry(key).or_default().push(point);
    }
    cells
        .into_values()
        .map(|members| {
            let n = members.len() as f64;
            let mean = |f: &dyn Fn(&MapPoint) -> f64| members.iter().map(f).sum::<f64>() / n;
            let position = [
                mean(&|p| p.position[0]),
                mean(&|p| p.position[1]),
                mean(&|p| p.position[2]),
            ];
            let colour = [0, 1, 2].map(|c| mean(&|p| f64::from(p.colour[c])).round() as u8);
            let mut observations: BTreeMap<u64, Observation> = BTreeMap::new();
            for member in &members {
                for o in member.observations.iter() {
                    observations.entry(o.keyframe_id).or_insert(*o);
                }
            }
            MapPoint {
                id: members.iter().map(|p| p.id).min().unwrap_or(0),
                position,
                colour,
                observations: observations.into_values().collect(),
                inliers: members.iter().map(|p| p.inliers).sum(),
                outliers: members.iter().map(|p| p.outliers).sum(),
                created_at: members
                    .iter()
                    .map(|p| p.created_at)
                    .fold(f64::INFINITY, f64::min),
                revision: members.iter().map(|p| p.revision).max().unwrap_or(0),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    fn point(
        id: u64,
        position: [f64; 3],
        inliers: u32,
        outliers: u32,
        created_at: f64,
    ) -> MapPoint {
        MapPoint {
            id,
            position,
            colour: [100, 100, 100],
            observations: vec![Observation {
                keyframe_id: id % 3,
                pixel: [0.0, 0.0],
            }]
            .into(),
            inliers,
            outliers,
            created_at,
            revision: 1,
        }
    }

    fn map(points: Vec<MapPoint>) -> SceneMap {
        SceneMap {
            points: points.into(),
            ..Default::default()
        }
    }

    /// A noisy plane z = 0 with a few far outliers.
    fn plane_with_outliers(rng: &mut Pcg32) -> Vec<MapPoint> {
        let mut points: Vec<MapPoint> = (0..2000)
            .map(|i| {
                point(
                    i,
                    [
                        rng.range(0.0, 1.0),
                        rng.range(0.0, 1.0),
                        0.002 * rng.gaussian(),
                    ],
                    5,
                    1,
                    0.0,
                )
            })
            .collect();
        for i in 0..20 {
            points.push(point(
                10_000 + i,
                [
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.3, 1.0),
                ],
                5,
                1,
                0.0,
            ));
        }
        points
    }

    #[test]
    fn ratio_and_age_keep_what_they_should() {
        let points = vec![
            point(0, [0.0; 3], 6, 4, 0.0),
            point(1, [0.0; 3], 4, 6, 5.0),
            point(2, [0.0; 3], 0, 0, 30.0),
        ];
        let (kept, steps) = apply(
            &map(points),
            &[
                FilterSpec::Ratio { min: 0.6 },
                FilterSpec::Age { min_s: 20.0 },
            ],
        )
        .unwrap();
        assert_eq!(
            kept.points.iter().map(|p| p.id).collect::<Vec<_>>(),
            vec![0]
        );
        assert_eq!(
            steps,
            vec![
                FilterStep {
                    kind: "ratio",
                    removed: 1,
                    added: 0,
                    remaining: 2
                },
                FilterStep {
                    kind: "age",
                    removed: 1,
                    added: 0,
                    remaining: 1
                }
            ]
        );
    }

    #[test]
    fn statistical_removal_drops_the_far_outliers() {
        let mut rng = Pcg32::new(1, 1);
        let (kept, steps) = apply(
            &map(plane_with_outliers(&mut rng)),
            &[FilterSpec::Statistical { k: 8, std: 2.0 }],
        )
        .unwrap();
        assert!(
            kept.points.iter().all(|p| p.position[2].abs() < 0.05),
            "an outlier survived"
        );
        assert!(steps[0].removed >= 20 && steps[0].removed < 60, "{steps:?}");
    }

    #[test]
    fn mls_flattens_noise_on_a_plane() {
        let mut rng = Pcg32::new(2, 1);
        let noisy: Vec<MapPoint> = plane_with_outliers(&mut rng)
            .into_iter()
            .take(2000)
            .collect();
        let rms = |points: &[MapPoint]| {
            (points.iter().map(|p| p.position[2].powi(2)).sum::<f64>() / points.len() as f64).sqrt()
        };
        // Gaussian weights over 0.12 m of this cloud give about 40 effective neighbours: even
        // a six-parameter quadric averages the noise down by more than three.
        for order in [1, 2] {
            let (smoothed, _) = apply(
                &map(noisy.clone()),
                &[FilterSpec::Mls {
                    radius: 0.12,
                    order,
                }],
            )
            .unwrap();
            assert!(
                rms(&smoothed.points) < rms(&noisy) / 3.0,
                "order {order}: {} vs {}",
                rms(&smoothed.points),
                rms(&noisy)
            );
        }
    }

    #[test]
    fn voxel_grid_merges_points_and_their_observations() {
        let points = vec![
            point(3, [0.01, 0.01, 0.01], 2, 0, 4.0),
            point(4, [0.02, 0.02, 0.02], 1, 1, 2.0),
            point(5, [0.5, 0.5, 0.5], 1, 0, 0.0),
        ];
        let (kept, _) = apply(&map(points), &[FilterSpec::Voxel { cell: 0.1 }]).unwrap();
        assert_eq!(kept.points.len(), 2);
        let merged = &kept.points[0];
        assert_eq!(
            (
                merged.id,
                merged.inliers,
                merged.outliers,
                merged.created_at
            ),
            (3, 3, 1, 2.0)
        );
        assert!((merged.position[0] - 0.015).abs() < 1e-12);
        assert_eq!(merged.observations.len(), 2);
    }

    #[test]
    fn bad_parameters_name_the_step_and_field() {
        let error = apply(
            &map(vec![]),
            &[
                FilterSpec::Ratio { min: 0.5 },
                FilterSpec::Statistical { k: 0, std: 1.0 },
            ],
        )
        .unwrap_err();
        assert_eq!(
            error.to_string(),
            "filters.chain[1] (statistical): k: must be at least 1"
        );
        let error = apply(
            &map(vec![]),
            &[FilterSpec::Mls {
                radius: 0.1,
                order: 3,
            }],
        )
        .unwrap_err()
        .to_string();
        assert!(error.contains("order"), "{error}");
    }

    #[test]
    fn chain_parses_from_toml() {
        #[derive(Deserialize)]
        struct Table {
            chain: Vec<FilterSpec>,
        }
        let table: Table = toml::from_str("chain = [{ kind = \"ratio\", min = 0.6 }, { kind = \"statistical\", k = 8, std = 1.0 }]").unwrap();
        assert_eq!(
            table.chain,
            vec![
                FilterSpec::Ratio { min: 0.6 },
                FilterSpec::Statistical { k: 8, std: 1.0 }
            ]
        );
        assert!(toml::from_str::<Table>("chain = [{ kind = \"ratio\", mn = 0.6 }]").is_err());
        // A densify step may leave every parameter to its default.
        let table: Table = toml::from_str("chain = [{ kind = \"densify\", cell_px = 4 }]").unwrap();
        let defaults = DensifyOptions::default();
        assert_eq!(
            table.chain,
            vec![FilterSpec::Densify {
                cell_px: 4,
                fast_threshold: defaults.fast_threshold,
                partners: defaults.partners,
                min_parallax_deg: defaults.min_parallax_deg,
            }]
        );
        assert!(toml::from_str::<Table>("chain = [{ kind = \"densify\", cells = 4 }]").is_err());
    }

    #[test]
    fn a_densify_step_names_its_bad_field_and_adds_nothing_without_keyframes() {
        let step = |cell_px, partners, min_parallax_deg| FilterSpec::Densify {
            cell_px,
            fast_threshold: 8,
            partners,
            min_parallax_deg,
        };
        for (spec, field) in [
            (step(0, 2, 1.0), "cell_px"),
            (step(8, 0, 1.0), "partners"),
            (step(8, 2, f64::NAN), "min_parallax_deg"),
            (step(8, 2, 90.0), "min_parallax_deg"),
        ] {
            let error = apply(&map(vec![]), &[spec]).unwrap_err().to_string();
            assert!(
                error.starts_with("filters.chain[0] (densify): ") && error.contains(field),
                "{error}"
            );
        }
        let points: Vec<MapPoint> = (0..5)
            .map(|i| point(i, [0.0, 0.0, i as f64], 3, 0, 0.0))
            .collect();
        let (densified, steps) = apply(&map(points), &[step(8, 2, 1.0)]).unwrap();
        assert_eq!(densified.points.len(), 5);
        assert_eq!(
            (steps[0].removed, steps[0].added, steps[0].remaining),
            (0, 0, 5)
        );
    }
}
