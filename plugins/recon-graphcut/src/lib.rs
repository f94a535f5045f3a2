//! Reconstruction plugin `graphcut`: the surface of sparse SLAM points after Labatut et al.
//! (2007) and Hoppe et al. (2013). The points are tetrahedralised (Delaunay); every
//! camera-to-point ray votes: the tetrahedra it crosses should be free, the one just behind
//! its point occupied, and the facets it crosses should not carry the surface. An exact
//! s-t minimum cut (Boykov–Kolmogorov) labels every tetrahedron free or occupied; the
//! surface is the facets between the two, facing free space.
mod labelling;
mod model;
mod surface;
mod visibility;

use std::time::Instant;

use remar_core::{
    abi::Describe,
    map::SceneMap,
    mesh::Mesh,
    roles::{Plugin, ReconstructionBackend},
    PluginError,
};
use serde::{Deserialize, Serialize};

pub use labelling::Solver;
pub use model::{Model, Update};
pub use surface::Cleanup;

/// The `[reconstruction.graphcut]` table. Costs are per ray.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Cost of labelling a tetrahedron occupied, per ray that crosses it.
    pub alpha_free: f64,
    /// Cost of labelling a tetrahedron free, per ray that ends just in front of it.
    pub alpha_occ: f64,
    /// Cost of a surface facet that a ray crosses, per ray.
    pub beta_vis: f64,
    /// Cost of any surface facet (smoothness), per facet.
    pub beta_init: f64,
    /// The points' noise as a multiple of their median nearest-neighbour spacing: rays say
    /// "free" only softly within it of their point, and "occupied" this far behind it.
    /// SLAM points scatter in depth by more than their spacing: on the noisy bunny (tests/
    /// graphcut.rs) 2 gives an accuracy p90 of 0.253 % of the diagonal against 0.270 % with
    /// 1 (completeness 96.3 % with both); the synthetic default's mesh keeps its accuracy
    /// (p90 0.4 mm) and completeness (87.0 % against 86.2 %). On fr1_rpy, 1 leaves holes in
    /// PTAM's mesh of the milk carton's side that 1.5 to 3 close (tests/overlay.rs). But on
    /// the synthetic default through PTAM, 2 keeps more long facets: accuracy p90 4.5 cm
    /// against 2.9 cm with 1 (median 4.8 and 4.7 mm, completeness 65 % with both). Build
    /// time is the same (7.3 s at 100,000 points).
    pub sigma_spacing: f64,
    /// Drop surface facets with an edge longer than this many times the median surface edge
    /// (0: keep all). Dropping opens the surface there.
    pub max_edge_ratio: f64,
    /// Carve the tetrahedra that make the surface non-manifold (edges on four or more
    /// facets, vertices where surface sheets touch).
    pub manifold: bool,
    /// Drop surface components of fewer facets than this (0 or 1: keep all).
    pub min_component_facets: usize,
    /// Taubin smoothing passes (each a λ = 0.5 and a μ = −0.53 step; 0: none).
    pub smoothing_iterations: usize,
    /// An update treats points and keyframes moved by less than this fraction of the map's
    /// bounding-box diagonal as unmoved; a larger move, or a removal, rebuilds.
    pub update_tolerance: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            alpha_free: 1.0,
            alpha_occ: 1.0,
            beta_vis: 1.0,
            beta_init: 1.0,
            sigma_spacing: 2.0,
            max_edge_ratio: 30.0,
            manifold: true,
            min_component_facets: 50,
            smoothing_iterations: 2,
            update_tolerance: 1e-3,
        }
    }
}

pub struct GraphCut {
    options: Options,
    model: Option<Model>,
    /// The last labelling's graph, which an update's labelling resumes from.
    solver: Solver,
    /// How the last `update` went (for tests and reports).
    pub last_update: Option<Update>,
}

impl Describe for GraphCut {
    const ID: &'static str = "graphcut";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["incremental"];
}

impl Plugin for GraphCut {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        for (name, value) in [
            ("alpha_free", options.alpha_free),
            ("alpha_occ", options.alpha_occ),
            ("beta_vis", options.beta_vis),
            ("beta_init", options.beta_init),
            ("max_edge_ratio", options.max_edge_ratio),
            ("sigma_spacing", options.sigma_spacing),
            ("update_tolerance", options.update_tolerance),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PluginError::config(format!(
                    "{name} = {value} must be zero or more"
                )));
            }
        }
        Ok(GraphCut {
            options,
            model: None,
            solver: Solver::default(),
            last_update: None,
        })
    }
}

/// Seconds spent in each step.
#[derive(Clone, Debug, Default)]
pub struct Timings {
    /// Tetrahedralisation and ray casting (or, in an update, insertion and re-casting).
    pub model_s: f64,
    pub maxflow_s: f64,
    pub manifold_s: f64,
    pub surface_s: f64,
}

/// A labelling's result, for tests, benchmarks and reports.
#[derive(Debug)]
pub struct Reconstruction {
    pub mesh: Mesh,
    pub tetrahedra: usize,
    pub rays: usize,
    pub flow: f64,
    /// Tetrahedra carved free to make the surface manifold.
    pub carved: usize,
    pub cleanup: Cleanup,
    pub timings: Timings,
}

/// Labels the model's tetrahedra and extracts the surface; `solver` holds the last
/// labelling's graph of this model, if any, to resume from.
pub fn surface_of(
    model: &Model,
    solver: &mut Solver,
    options: &Options,
    model_s: f64,
) -> Reconstruction {
    let start = Instant::now();
    let mut labels = solver.solve(&model.delaunay, &model.votes, options);
    let maxflow_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    if options.manifold {
        labelling::make_manifold(&model.delaunay, &mut labels);
    }
    let manifold_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let (mesh, cleanup) =
        surface::extract(&model.delaunay, &labels.occupied, &model.colours, options);
    Reconstruction {
        mesh,
        tetrahedra: model.delaunay.tets().count(),
        rays: model.ray_count,
        flow: labels.flow,
        carved: labels.carved,
        cleanup,
        timings: Timings {
            model_s,
            maxflow_s,
            manifold_s,
            surface_s: start.elapsed().as_secs_f64(),
        },
    }
}

/// Builds the surface of the map from scratch.
pub fn reconstruct(map: &SceneMap, options: &Options) -> Result<Reconstruction, PluginError> {
    let start = Instant::now();
    let model = Model::build(map, options.sigma_spacing)?;
    let mut solver = Solver::default();
    Ok(surface_of(
        &model,
        &mut solver,
        options,
        start.elapsed().as_secs_f64(),
    ))
}

/// The corners (lowest, highest) of the points' bounding box.
pub(crate) fn bounds<'a>(points: impl IntoIterator<Item = &'a [f64; 3]>) -> ([f64; 3], [f64; 3]) {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    (min, max)
}

/// The bounding-box diagonal of the map's points.
fn diagonal(map: &SceneMap) -> f64 {
    let (min, max) = bounds(map.points.iter().map(|p| &p.position));
    (0..3)
        .map(|k| (max[k] - min[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}

impl GraphCut {
    /// The full result of a build.
    pub fn build_reconstruction(&mut self, map: &SceneMap) -> Result<Reconstruction, PluginError> {
        self.model = None;
        self.solver = Solver::default();
        let start = Instant::now();
        let model = Model::build(map, self.options.sigma_spacing)?;
        let result = surface_of(
            &model,
            &mut self.solver,
            &self.options,
            start.elapsed().as_secs_f64(),
        );
        self.model = Some(model);
        Ok(result)
    }

    /// The full result of an update: incremental where the map extends the last one.
    pub fn update_reconstruction(&mut self, map: &SceneMap) -> Result<Reconstruction, PluginError> {
        let Some(mut model) = self.model.take() else {
            self.last_update = Some(Update::NeedsRebuild("nothing built yet".into()));
            return self.build_reconstruction(map);
        };
        let start = Instant::now();
        let update = model.update(map, self.options.update_tolerance * diagonal(map))?;
        self.last_update = Some(update.clone());
        if let Update::NeedsRebuild(_) = update {
            return self.build_reconstruction(map);
        }
        let result = surface_of(
            &model,
            &mut self.solver,
            &self.options,
            start.elapsed().as_secs_f64(),
        );
        self.model = Some(model);
        Ok(result)
    }
}

impl ReconstructionBackend for GraphCut {
    fn build(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        self.build_reconstruction(map).map(|r| r.mesh)
    }

    fn update(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        self.update_reconstruction(map).map(|r| r.mesh)
    }
}

remar_core::export_plugin!(Reconstruction, GraphCut);

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::nalgebra::Vector3;
    use remar_core::{
        abi_stable::std_types::RArc,
        map::{Keyframe, MapPoint, Observation},
        rng::Pcg32,
        Camera, Pinhole, RgbImage, Se3,
    };

    /// Points on a unit sphere, seen by cameras on a ring around it.
    fn sphere_map(n: usize) -> SceneMap {
        noisy_sphere_map(n, 0.0)
    }

    /// Points on a sphere of radius 1 ± `noise` (noise puts them in general position).
    fn noisy_sphere_map(n: usize, noise: f64) -> SceneMap {
        let mut rng = Pcg32::new(3, 3);
        let camera = Camera::pinhole(4, 4, Pinhole::ideal(2.0, 2.0, 1.5, 1.5));
        let centres: Vec<[f64; 3]> = (0..16)
            .map(|i| {
                let a = std::f64::consts::TAU * f64::from(i) / 16.0;
                let z = if i % 2 == 0 { 1.5 } else { -1.5 };
                [3.0 * a.cos(), 3.0 * a.sin(), z]
            })
            .collect();
        let keyframes: Vec<Keyframe> = centres
            .iter()
            .enumerate()
            .map(|(i, c)| Keyframe {
                id: i as u64,
                timestamp: 0.0,
                world_from_camera: Se3 {
                    rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
                    translation: *c,
                },
                camera,
                image: RArc::new(RgbImage::filled(4, 4, [0, 0, 0])),
                revision: 1,
            })
            .collect();
        let points: Vec<MapPoint> = (0..n)
            .map(|i| {
                let (z, a) = (rng.range(-1.0, 1.0), rng.range(0.0, std::f64::consts::TAU));
                let r = (1.0f64 - z * z).sqrt();
                let radius = 1.0 + noise * rng.range(-1.0, 1.0);
                let p = [r * a.cos(), r * a.sin(), z].map(|c| c * radius);
                // A camera sees the point when it is on the point's side of the sphere.
                let observations = centres
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| {
                        p[0] * (c[0] - p[0]) + p[1] * (c[1] - p[1]) + p[2] * (c[2] - p[2]) > 0.1
                    })
                    .map(|(k, _)| Observation {
                        keyframe_id: k as u64,
                        pixel: [0.0, 0.0],
                    })
                    .collect::<Vec<_>>();
                MapPoint {
                    id: i as u64,
                    position: p,
                    colour: [1, 2, 3],
                    observations: observations.into(),
                    inliers: 1,
                    outliers: 0,
                    created_at: 0.0,
                    revision: 1,
                }
            })
            .collect();
        SceneMap {
            revision: 1,
            keyframes: keyframes.into(),
            points: points.into(),
            removed: Default::default(),
        }
    }

    #[test]
    fn a_seen_sphere_becomes_a_closed_manifold_surface() {
        let map = sphere_map(800);
        let result = reconstruct(&map, &Options::default()).unwrap();
        let mesh = &result.mesh;
        assert!(
            mesh.triangles.len() > 1000,
            "{} triangles",
            mesh.triangles.len()
        );
        // Closed and manifold: every edge in exactly two triangles, once in each direction.
        let mut edges = std::collections::HashMap::new();
        for t in mesh.triangles.iter() {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        for (&(a, b), &count) in &edges {
            assert_eq!(count, 1, "edge {a}-{b} used {count} times in one direction");
            assert!(edges.contains_key(&(b, a)), "edge {a}-{b} is on a border");
        }
        // Outward: normals point away from the centre, towards the free space the cameras saw.
        let outward = mesh.triangles.iter().filter(|t| {
            let p = |i: u32| Vector3::from(mesh.positions[i as usize].map(f64::from));
            let n = (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0])));
            n.dot(&(p(t[0]) + p(t[1]) + p(t[2]))) > 0.0
        });
        assert_eq!(outward.count(), mesh.triangles.len());
    }

    /// Votes keyed by the tetrahedron's corners (slot ids differ between two builds).
    #[allow(clippy::type_complexity)]
    fn votes_by_corners(
        model: &Model,
    ) -> std::collections::BTreeMap<[u64; 4], (u64, u64, Vec<([u64; 3], u64)>)> {
        let points = model.delaunay.points();
        model
            .delaunay
            .finite_tets()
            .map(|(t, tet)| {
                let corners = tet.vertices.map(|v| {
                    let p = points[v as usize];
                    p[0].to_bits() ^ p[1].to_bits().rotate_left(21) ^ p[2].to_bits().rotate_left(42)
                });
                let votes = &model.votes.tets[t as usize];
                // Exits keyed by the face's corners (the face opposite corner f).
                let mut exits: Vec<([u64; 3], u64)> = (0..4)
                    .map(|f| {
                        let mut face = [0; 3];
                        for (n, k) in (0..4).filter(|&k| k != f).enumerate() {
                            face[n] = corners[k];
                        }
                        face.sort_unstable();
                        (face, votes.exits[f])
                    })
                    .collect();
                exits.sort_unstable();
                let mut key = corners;
                key.sort_unstable();
                (key, (votes.crossed, votes.behind, exits))
            })
            .collect()
    }

    /// Builds from `full` without the points `missing` picks and its last keyframe, updates
    /// to `full`, and compares the votes with a rebuild's; returns the update's account.
    fn update_matches_rebuild(full: &SceneMap, missing: impl Fn(&MapPoint) -> bool) -> Update {
        let last = full.keyframes.len() as u64 - 1;
        let mut earlier = full.clone();
        earlier.points = full
            .points
            .iter()
            .filter(|p| !missing(p))
            .cloned()
            .map(|mut p| {
                p.observations = p
                    .observations
                    .iter()
                    .filter(|o| o.keyframe_id != last)
                    .cloned()
                    .collect::<Vec<_>>()
                    .into();
                p
            })
            .collect::<Vec<_>>()
            .into();
        earlier.keyframes = full.keyframes[..last as usize].to_vec().into();
        let mut model = Model::build(&earlier, 1.0).unwrap();
        let sigma = model.sigma;
        let options = Options::default();
        let mut solver = Solver::default();
        solver.solve(&model.delaunay, &model.votes, &options);
        let update = model.update(full, 1e-9).unwrap();
        // Each ray's kept path is where it runs in the updated triangulation.
        let stale = model.stale_paths();
        assert!(
            stale.is_empty(),
            "{} stale paths, first {:?}",
            stale.len(),
            stale.first()
        );
        // The same sigma as the incremental model, so the votes can agree.
        let mut rebuilt = Model::build(full, 1.0).unwrap();
        rebuilt.recast(sigma);
        assert_eq!(model.ray_count, rebuilt.ray_count);
        let (a, b) = (votes_by_corners(&model), votes_by_corners(&rebuilt));
        assert_eq!(a.len(), b.len(), "the same tetrahedra");
        for (key, votes) in &a {
            let rebuilt = b.get(key).expect("a tetrahedron of the rebuild");
            assert_eq!(
                votes, rebuilt,
                "{key:?}: (crossed, behind) of update, rebuild"
            );
        }
        // The labelling resumed from the earlier flow finds the rebuild's minimum cut.
        let resumed = solver.solve(&model.delaunay, &model.votes, &options);
        let fresh = Solver::default().solve(&rebuilt.delaunay, &rebuilt.votes, &options);
        assert!(
            (resumed.flow - fresh.flow).abs() <= 1e-9 * fresh.flow,
            "flow resumed {} vs fresh {}",
            resumed.flow,
            fresh.flow
        );
        // A moved point is not an extension: the update asks for a rebuild.
        let mut moved = full.clone();
        moved.points[0].position[0] += 0.5;
        assert!(matches!(
            model.update(&moved, 1e-3).unwrap(),
            Update::NeedsRebuild(_)
        ));
        update
    }

    #[test]
    fn an_update_with_new_points_votes_as_a_rebuild_does() {
        let update = update_matches_rebuild(&noisy_sphere_map(1500, 0.02), |p| p.id % 10 == 3);
        let Update::Incremental {
            new_points,
            new_rays,
            rewalked,
            ..
        } = update
        else {
            panic!("{update:?}");
        };
        assert_eq!(new_points, 150);
        assert!(new_rays > 0 && rewalked > 0, "{new_rays} {rewalked}");

        // Points filling a cube, whose rays cross far through the tetrahedra, and new ones in
        // one corner of it: old rays from elsewhere are walked again only over the stretch
        // near the new points.
        let mut cube = noisy_sphere_map(1500, 0.0);
        let mut rng = Pcg32::new(8, 8);
        for p in cube.points.iter_mut() {
            p.position = [0, 1, 2].map(|_| rng.range(-0.8, 0.8));
        }
        let update = update_matches_rebuild(&cube, |p| p.position[0] > 0.5 && p.position[1] > 0.5);
        let Update::Incremental {
            rewalked_partly, ..
        } = update
        else {
            panic!("{update:?}");
        };
        assert!(rewalked_partly > 100, "{update:?}");
    }

    #[test]
    fn the_same_map_gives_the_same_mesh_and_bad_points_are_errors_or_skipped() {
        let map = noisy_sphere_map(600, 0.01);
        let (a, b) = (
            reconstruct(&map, &Options::default()).unwrap().mesh,
            reconstruct(&map, &Options::default()).unwrap().mesh,
        );
        assert_eq!(a.triangles, b.triangles);
        let bits = |m: &Mesh| -> Vec<u32> {
            m.positions
                .iter()
                .flat_map(|p| p.map(f32::to_bits))
                .collect()
        };
        assert_eq!(bits(&a), bits(&b));

        // Duplicates and a point nobody saw change nothing.
        let mut more = map.clone();
        let mut copy = map.points[5].clone();
        copy.id = 10_000;
        more.points.push(copy);
        let mut unseen = map.points[6].clone();
        unseen.id = 10_001;
        unseen.position = [0.0, 0.0, 0.0];
        unseen.observations = Default::default();
        more.points.push(unseen);
        assert_eq!(
            reconstruct(&more, &Options::default())
                .unwrap()
                .mesh
                .triangles,
            a.triangles
        );

        // A NaN position is an error that names it.
        let mut broken = map.clone();
        broken.points[7].position[1] = f64::NAN;
        let message = reconstruct(&broken, &Options::default())
            .unwrap_err()
            .message()
            .to_string();
        assert!(message.contains("not finite"), "{message}");
    }

    #[test]
    fn too_few_points_and_flat_maps_are_errors_not_meshes() {
        let mut map = sphere_map(3);
        assert!(reconstruct(&map, &Options::default())
            .unwrap_err()
            .message()
            .contains("at least 4"));
        map = sphere_map(50);
        for p in map.points.iter_mut() {
            p.position[2] = 0.0;
        }
        assert!(reconstruct(&map, &Options::default())
            .unwrap_err()
            .message()
            .contains("plane"));
    }
}
