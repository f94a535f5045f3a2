//! Walking camera-to-point rays through the tetrahedra and collecting their votes.
use std::collections::HashMap;

use remar_core::delaunay::{orient, Tet, INFINITE};

/// For each vertex, the tetrahedra it belongs to.
pub struct VertexIndex {
    incident: Vec<Vec<u32>>,
}

impl VertexIndex {
    pub fn new(tets: &[Tet], vertices: usize) -> Self {
        let mut incident = vec![Vec::new(); vertices];
        for (t, tet) in tets.iter().enumerate() {
            for &v in &tet.vertices {
                if v != INFINITE {
                    incident[v as usize].push(t as u32);
                }
            }
        }
        VertexIndex { incident }
    }
}

pub struct Votes {
    /// Rays crossing each tetrahedron between a point and its camera.
    pub crossed: Vec<f64>,
    /// Rays whose point lies just in front of each tetrahedron.
    pub behind: Vec<f64>,
    /// Rays crossing each facet, by the pair of tetrahedra sharing it.
    pub facet_crossings: HashMap<(u32, u32), f64>,
}

impl Votes {
    pub fn new(tets: usize) -> Self {
        Votes {
            crossed: vec![0.0; tets],
            behind: vec![0.0; tets],
            facet_crossings: HashMap::new(),
        }
    }
}

pub fn facet_key(a: usize, b: usize) -> (u32, u32) {
    (a.min(b) as u32, a.max(b) as u32)
}

/// orient3d of the tetrahedron with vertex `slot` replaced by `q`.
fn orient_with(tet: &Tet, points: &[[f64; 3]], slot: usize, q: &[f64; 3]) -> f64 {
    let at = |k: usize| {
        if k == slot {
            *q
        } else {
            points[tet.vertices[k] as usize]
        }
    };
    orient(&at(0), &at(1), &at(2), &at(3))
}

/// The finite tetrahedron at `vertex` whose corner holds the direction towards `target`.
fn cone_containing(
    tets: &[Tet],
    points: &[[f64; 3]],
    index: &VertexIndex,
    vertex: u32,
    target: &[f64; 3],
) -> Option<u32> {
    index.incident[vertex as usize].iter().copied().find(|&t| {
        let tet = &tets[t as usize];
        !tet.is_infinite()
            && (0..4).all(|slot| {
                tet.vertices[slot] == vertex || orient_with(tet, points, slot, target) >= 0.0
            })
    })
}

/// Casts the ray from the point at `vertex` to the camera at `centre`.
pub fn cast(
    tets: &[Tet],
    points: &[[f64; 3]],
    index: &VertexIndex,
    vertex: u32,
    centre: &[f64; 3],
    votes: &mut Votes,
) {
    let p = points[vertex as usize];
    // Just behind the point, on the ray's extension: that tetrahedron should be occupied.
    let beyond = [
        2.0 * p[0] - centre[0],
        2.0 * p[1] - centre[1],
        2.0 * p[2] - centre[2],
    ];
    if let Some(t) = cone_containing(tets, points, index, vertex, &beyond) {
        votes.behind[t as usize] += 1.0;
    }
    let Some(mut current) = cone_containing(tets, points, index, vertex, centre) else {
        return;
    };
    let mut entry: Option<usize> = None;
    for _ in 0..100_000 {
        votes.crossed[current as usize] += 1.0;
        let tet = tets[current as usize];
        // The faces the camera lies beyond; the ray leaves through the one it crosses.
        let candidates: Vec<usize> = (0..4)
            .filter(|&f| Some(f) != entry && tet.vertices[f] != vertex)
            .filter(|&f| orient_with(&tet, points, f, centre) < 0.0)
            .collect();
        let exit = match candidates.as_slice() {
            [] => return,
            [only] => *only,
            several => *several
                .iter()
                .find(|&&f| {
                    let corner: Vec<[f64; 3]> = (0..4)
                        .filter(|&k| k != f)
                        .map(|k| points[tet.vertices[k] as usize])
                        .collect();
                    let s = [
                        orient(&p, centre, &corner[0], &corner[1]),
                        orient(&p, centre, &corner[1], &corner[2]),
                        orient(&p, centre, &corner[2], &corner[0]),
                    ];
                    s.iter().all(|v| *v >= 0.0) || s.iter().all(|v| *v <= 0.0)
                })
                .unwrap_or(&several[0]),
        };
        let next = tet.neighbours[exit];
        *votes
            .facet_crossings
            .entry(facet_key(current as usize, next as usize))
            .or_insert(0.0) += 1.0;
        let next_tet = &tets[next as usize];
        if next_tet.is_infinite() {
            return;
        }
        entry = next_tet.neighbours.iter().position(|&n| n == current);
        current = next;
    }
}
