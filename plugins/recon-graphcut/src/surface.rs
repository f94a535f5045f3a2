//! The surface between occupied and free tetrahedra, facing free space, and its cleanup:
//! facets with edges far longer than around them, small components, Taubin smoothing.
use remar_core::{
    delaunay::{Delaunay3, INFINITE},
    mesh::Mesh,
    nalgebra::Vector3,
};

use crate::Options;

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Cleanup {
    pub long_facets: usize,
    pub small_components: usize,
    pub small_component_facets: usize,
    /// Vertices duplicated where surface sheets touched at a point.
    pub split_vertices: usize,
}

/// Facets (vertex ids of the triangulation) between an occupied tetrahedron and a free one,
/// counter-clockwise seen from the free side.
pub fn facets(delaunay: &Delaunay3, occupied: &[bool]) -> Vec<[u32; 3]> {
    let points = delaunay.points();
    let mut triangles = Vec::new();
    for (t, tet) in delaunay.tets() {
        if !occupied[t as usize] {
            continue;
        }
        for face in 0..4 {
            if occupied[tet.neighbours[face] as usize] {
                continue;
            }
            let mut corner = [0u32; 3];
            for (n, k) in (0..4).filter(|&k| k != face).enumerate() {
                corner[n] = tet.vertices[k];
            }
            let p = |v: u32| Vector3::from(points[v as usize]);
            let normal = (p(corner[1]) - p(corner[0])).cross(&(p(corner[2]) - p(corner[0])));
            if normal.dot(&(p(tet.vertices[face]) - p(corner[0]))) > 0.0 {
                corner.swap(1, 2);
            }
            triangles.push(corner);
        }
    }
    triangles
}

fn length(points: &[[f64; 3]], a: u32, b: u32) -> f64 {
    (Vector3::from(points[a as usize]) - Vector3::from(points[b as usize])).norm()
}

/// Drops facets with an edge longer than `ratio` times the median surface edge. (A median
/// over the facet's neighbourhood would keep the hull's large facets, whose neighbours are
/// as large.)
fn drop_long_facets(points: &[[f64; 3]], triangles: &mut Vec<[u32; 3]>, ratio: f64) -> usize {
    let longest = |t: &[u32; 3]| {
        (0..3)
            .map(|k| length(points, t[k], t[(k + 1) % 3]))
            .fold(0.0, f64::max)
    };
    let mut lengths: Vec<f64> = triangles
        .iter()
        .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3])))
        .map(|(a, b)| length(points, a, b))
        .collect();
    if lengths.is_empty() {
        return 0;
    }
    let middle = lengths.len() / 2;
    let median = *lengths.select_nth_unstable_by(middle, f64::total_cmp).1;
    let before = triangles.len();
    triangles.retain(|t| longest(t) <= ratio * median);
    before - triangles.len()
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

/// Drops components (connected through vertices) with fewer than `minimum` facets.
fn drop_small_components(
    vertices: usize,
    triangles: &mut Vec<[u32; 3]>,
    minimum: usize,
) -> (usize, usize) {
    let mut parent: Vec<u32> = (0..vertices as u32).collect();
    for t in triangles.iter() {
        for k in 1..3 {
            let (a, b) = (find(&mut parent, t[0]), find(&mut parent, t[k]));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut size = vec![0usize; vertices];
    for t in triangles.iter() {
        size[find(&mut parent, t[0]) as usize] += 1;
    }
    let small = size.iter().filter(|&&s| s > 0 && s < minimum).count();
    let before = triangles.len();
    triangles.retain(|t| size[find(&mut parent, t[0]) as usize] >= minimum);
    (small, before - triangles.len())
}

/// Gives each fan of triangles around a vertex its own copy of the vertex where surface
/// sheets touch at a point (a pinch), so that every vertex's triangles form one fan.
fn split_pinched_vertices(
    positions: &mut Vec<[f64; 3]>,
    colours: &mut Vec<[u8; 3]>,
    triangles: &mut [[u32; 3]],
) -> usize {
    let mut corners_at: Vec<Vec<(u32, u8)>> = vec![Vec::new(); positions.len()];
    for (t, tri) in triangles.iter().enumerate() {
        for k in 0..3 {
            corners_at[tri[k] as usize].push((t as u32, k as u8));
        }
    }
    let mut split = 0;
    for v in 0..corners_at.len() {
        let corners = &corners_at[v];
        if corners.len() < 2 {
            continue;
        }
        // Union the corners whose triangles share an edge at v (the same other endpoint).
        let mut group: Vec<usize> = (0..corners.len()).collect();
        fn root(group: &mut [usize], mut x: usize) -> usize {
            while group[x] != x {
                group[x] = group[group[x]];
                x = group[x];
            }
            x
        }
        let mut by_neighbour: std::collections::BTreeMap<u32, usize> = Default::default();
        for (c, &(t, k)) in corners.iter().enumerate() {
            let tri = triangles[t as usize];
            for other in [tri[(k as usize + 1) % 3], tri[(k as usize + 2) % 3]] {
                if let Some(&first) = by_neighbour.get(&other) {
                    let (a, b) = (root(&mut group, first), root(&mut group, c));
                    group[a.max(b)] = a.min(b);
                } else {
                    by_neighbour.insert(other, c);
                }
            }
        }
        let roots: Vec<usize> = (0..corners.len()).map(|c| root(&mut group, c)).collect();
        let mut copy_of_root: std::collections::BTreeMap<usize, u32> = Default::default();
        for (c, &r) in roots.iter().enumerate() {
            if r == roots[0] {
                continue;
            }
            let copy = *copy_of_root.entry(r).or_insert_with(|| {
                positions.push(positions[v]);
                colours.push(colours[v]);
                split += 1;
                (positions.len() - 1) as u32
            });
            let (t, k) = corners[c];
            triangles[t as usize][k as usize] = copy;
        }
    }
    split
}

/// Taubin's λ|μ smoothing: a Laplacian step then a slightly larger negative one, which
/// removes noise without shrinking the surface.
fn taubin(positions: &mut [[f64; 3]], triangles: &[[u32; 3]], iterations: usize) {
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); positions.len()];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            neighbours[a as usize].push(b);
            neighbours[b as usize].push(a);
        }
    }
    for list in &mut neighbours {
        list.sort_unstable();
        list.dedup();
    }
    for _ in 0..iterations {
        for factor in [0.5, -0.53] {
            let moved: Vec<[f64; 3]> = (0..positions.len())
                .map(|v| {
                    let list = &neighbours[v];
                    if list.is_empty() {
                        return positions[v];
                    }
                    let mut mean = [0.0; 3];
                    for &n in list {
                        for k in 0..3 {
                            mean[k] += positions[n as usize][k] / list.len() as f64;
                        }
                    }
                    [0, 1, 2].map(|k| positions[v][k] + factor * (mean[k] - positions[v][k]))
                })
                .collect();
            positions.copy_from_slice(&moved);
        }
    }
}

/// The cleaned-up surface as a mesh with only the vertices it uses.
pub fn extract(
    delaunay: &Delaunay3,
    occupied: &[bool],
    colours: &[[u8; 3]],
    options: &Options,
) -> (Mesh, Cleanup) {
    let points = delaunay.points();
    let mut triangles = facets(delaunay, occupied);
    let mut cleanup = Cleanup::default();
    if options.max_edge_ratio > 0.0 {
        cleanup.long_facets = drop_long_facets(points, &mut triangles, options.max_edge_ratio);
    }
    if options.min_component_facets > 1 {
        (cleanup.small_components, cleanup.small_component_facets) =
            drop_small_components(points.len(), &mut triangles, options.min_component_facets);
    }
    let mut remap = vec![INFINITE; points.len()];
    let mut positions: Vec<[f64; 3]> = Vec::new();
    let mut mesh = Mesh::default();
    for t in &mut triangles {
        for v in t.iter_mut() {
            if remap[*v as usize] == INFINITE {
                remap[*v as usize] = positions.len() as u32;
                positions.push(points[*v as usize]);
                mesh.colours.push(colours[*v as usize]);
            }
            *v = remap[*v as usize];
        }
    }
    let mut colours_out: Vec<[u8; 3]> = mesh.colours.to_vec();
    cleanup.split_vertices =
        split_pinched_vertices(&mut positions, &mut colours_out, &mut triangles);
    mesh.colours = colours_out.into();
    taubin(&mut positions, &triangles, options.smoothing_iterations);
    mesh.positions = positions
        .iter()
        .map(|p| p.map(|c| c as f32))
        .collect::<Vec<_>>()
        .into();
    mesh.triangles = triangles.into();
    (mesh, cleanup)
}
