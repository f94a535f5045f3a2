//! Reconstruction plugin `graphcut`: the surface of sparse SLAM points after Labatut et al.
//! (2007) and Hoppe et al. (2013). The points are tetrahedralised (Delaunay); every
//! camera-to-point ray votes: the tetrahedra it crosses should be free, the one just behind
//! its point occupied, and the facets it crosses should not carry the surface. An exact
//! s-t minimum cut (Boykov–Kolmogorov) labels every tetrahedron free or occupied; the
//! surface is the facets between the two, facing free space.
mod visibility;

use remar_core::{
    abi::Describe,
    delaunay::{Delaunay3, INFINITE},
    map::SceneMap,
    maxflow::Graph,
    mesh::Mesh,
    nalgebra::Vector3,
    roles::{Plugin, ReconstructionBackend},
    PluginError,
};
use serde::{Deserialize, Serialize};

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
    /// Drop surface facets with an edge longer than this many times the median edge (0: keep all).
    pub max_edge_ratio: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            alpha_free: 1.0,
            alpha_occ: 1.0,
            beta_vis: 1.0,
            beta_init: 1.0,
            max_edge_ratio: 10.0,
        }
    }
}

pub struct GraphCut {
    options: Options,
}

impl Describe for GraphCut {
    const ID: &'static str = "graphcut";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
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
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PluginError::config(format!(
                    "{name} = {value} must be zero or more"
                )));
            }
        }
        Ok(GraphCut { options })
    }
}

/// A labelling's result, for tests and reports.
#[derive(Debug)]
pub struct Reconstruction {
    pub mesh: Mesh,
    pub tetrahedra: usize,
    pub rays: usize,
    pub flow: f64,
}

/// Builds the surface of the map.
pub fn reconstruct(map: &SceneMap, options: &Options) -> Result<Reconstruction, PluginError> {
    let used: Vec<usize> = (0..map.points.len())
        .filter(|&i| !map.points[i].observations.is_empty())
        .collect();
    let positions: Vec<[f64; 3]> = used.iter().map(|&i| map.points[i].position).collect();
    let mut delaunay = Delaunay3::new(&positions)
        .map_err(|e| PluginError::input(format!("{e} (map points with observations)")))?;
    delaunay.compact();
    let tets: Vec<_> = delaunay.tets().map(|(_, t)| *t).collect();
    let vertex_of_point = delaunay.vertex_of_input().to_vec();

    let mut graph = Graph::new(tets.len());
    let mut votes = visibility::Votes::new(tets.len());
    let centres: std::collections::HashMap<u64, [f64; 3]> = map
        .keyframes
        .iter()
        .map(|k| (k.id, k.world_from_camera.translation))
        .collect();
    let index = visibility::VertexIndex::new(&tets, delaunay.points().len());
    let mut rays = 0;
    for (k, &i) in used.iter().enumerate() {
        let vertex = vertex_of_point[k];
        for observation in map.points[i].observations.iter() {
            let Some(centre) = centres.get(&observation.keyframe_id) else {
                continue;
            };
            visibility::cast(&tets, delaunay.points(), &index, vertex, centre, &mut votes);
            rays += 1;
        }
    }
    const FORCED: f64 = 1e9;
    for (t, tet) in tets.iter().enumerate() {
        let source = if tet.is_infinite() {
            FORCED
        } else {
            options.alpha_free * votes.crossed[t]
        };
        graph.add_terminal(t, source, options.alpha_occ * votes.behind[t]);
    }
    for (t, tet) in tets.iter().enumerate() {
        for face in 0..4 {
            let n = tet.neighbours[face] as usize;
            if n <= t {
                continue;
            }
            let crossings = votes
                .facet_crossings
                .get(&visibility::facet_key(t, n))
                .copied()
                .unwrap_or(0.0);
            let weight = options.beta_init + options.beta_vis * crossings;
            graph.add_edge(t, n, weight, weight);
        }
    }
    let flow = graph.maxflow();

    // The surface: facets between an occupied tetrahedron and a free one, facing the free one.
    let points = delaunay.points();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for (t, tet) in tets.iter().enumerate() {
        if tet.is_infinite() || graph.is_source_side(t) {
            continue;
        }
        for face in 0..4 {
            let n = tet.neighbours[face] as usize;
            if !graph.is_source_side(n) {
                continue;
            }
            let mut corner: Vec<u32> = (0..4)
                .filter(|&k| k != face)
                .map(|k| tet.vertices[k])
                .collect();
            let p = |v: u32| Vector3::from(points[v as usize]);
            let normal = (p(corner[1]) - p(corner[0])).cross(&(p(corner[2]) - p(corner[0])));
            if normal.dot(&(p(tet.vertices[face]) - p(corner[0]))) > 0.0 {
                corner.swap(1, 2);
            }
            triangles.push([corner[0], corner[1], corner[2]]);
        }
    }
    if options.max_edge_ratio > 0.0 && !triangles.is_empty() {
        let longest = |t: &[u32; 3]| {
            let p = |v: u32| Vector3::from(points[v as usize]);
            (0..3)
                .map(|k| (p(t[k]) - p(t[(k + 1) % 3])).norm())
                .fold(0.0, f64::max)
        };
        let mut lengths: Vec<f64> = triangles.iter().map(longest).collect();
        lengths.sort_by(f64::total_cmp);
        let limit = lengths[lengths.len() / 2] * options.max_edge_ratio;
        triangles.retain(|t| longest(t) <= limit);
    }
    // Compact the vertices the surface uses; colour them from their points.
    let mut colour_of_vertex = vec![[200u8, 200, 200]; points.len()];
    for (k, &i) in used.iter().enumerate() {
        colour_of_vertex[vertex_of_point[k] as usize] = map.points[i].colour;
    }
    let mut remap = vec![INFINITE; points.len()];
    let mut mesh = Mesh::default();
    for t in &mut triangles {
        for v in t.iter_mut() {
            if remap[*v as usize] == INFINITE {
                remap[*v as usize] = mesh.positions.len() as u32;
                let p = points[*v as usize];
                mesh.positions.push([p[0] as f32, p[1] as f32, p[2] as f32]);
                mesh.colours.push(colour_of_vertex[*v as usize]);
            }
            *v = remap[*v as usize];
        }
        mesh.triangles.push(*t);
    }
    Ok(Reconstruction {
        mesh,
        tetrahedra: tets.len(),
        rays,
        flow,
    })
}

impl ReconstructionBackend for GraphCut {
    fn build(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        reconstruct(map, &self.options).map(|r| r.mesh)
    }
}

remar_core::export_plugin!(Reconstruction, GraphCut);

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::{
        abi_stable::std_types::RArc,
        map::{Keyframe, MapPoint, Observation},
        rng::Pcg32,
        Camera, Pinhole, RgbImage, Se3,
    };

    /// Points on a unit sphere, seen by cameras on a ring around it.
    fn sphere_map(n: usize) -> SceneMap {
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
                let p = [r * a.cos(), r * a.sin(), z];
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
