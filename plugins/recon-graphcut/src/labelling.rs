//! Free/occupied labels for the tetrahedra by an exact s-t minimum cut over the rays' votes
//! (the source side is free space), then made to bound a manifold: occupied tetrahedra that
//! touch the rest only along an edge or at a vertex are carved free.
use std::collections::BTreeMap;

use remar_core::{
    delaunay::Delaunay3,
    maxflow::{EdgeId, Graph},
};

use crate::{
    visibility::{TetVotes, Votes},
    Options,
};

/// An infinite tetrahedron is outside every object: it is tied to the source this strongly.
const FORCED: f64 = 1e9;

pub struct Labels {
    /// Per slot: occupied (inside matter). Dead slots are false.
    pub occupied: Vec<bool>,
    pub flow: f64,
    /// Tetrahedra carved free to remove non-manifold edges and vertices.
    pub carved: usize,
}

/// The s-t graph of the last labelling, kept so that the labelling after an update resumes
/// from its flow and search trees instead of starting over: nodes are tetrahedron slots,
/// edges their shared facets.
#[derive(Default)]
pub struct Solver {
    graph: Option<Graph>,
    /// Per slot: the (source, sink) capacities the graph holds.
    terminals: Vec<(f64, f64)>,
    /// Per slot and face: the graph edge of that facet, held by the lower-numbered slot.
    edges: Vec<[Option<EdgeId>; 4]>,
}

impl Solver {
    /// Labels the tetrahedra by a minimum cut; after the first call, only what changed in the
    /// triangulation and votes is changed in the graph, and the flow is resumed.
    pub fn solve(&mut self, delaunay: &Delaunay3, votes: &Votes, options: &Options) -> Labels {
        let tets = delaunay.slots();
        let live_edges = 2 * delaunay.tets().count();
        // Edges of facets that are gone stay in the graph with no capacity; once they
        // outnumber the live ones, a fresh graph is cheaper to search.
        if self
            .graph
            .as_ref()
            .is_some_and(|g| g.edge_count() > 2 * live_edges)
        {
            *self = Solver::default();
        }
        let fresh = self.graph.is_none();
        let graph = self.graph.get_or_insert_with(|| Graph::new(0));
        if graph.node_count() < tets.len() {
            graph.add_nodes(tets.len() - graph.node_count());
            self.terminals.resize(tets.len(), (0.0, 0.0));
            self.edges.resize(tets.len(), [None; 4]);
        }
        for (t, tet) in tets.iter().enumerate() {
            let wanted = if !delaunay.is_alive(t as u32) {
                (0.0, 0.0)
            } else if tet.is_infinite() {
                (
                    FORCED,
                    options.alpha_occ * TetVotes::rays(votes.tets[t].behind),
                )
            } else {
                (
                    options.alpha_free * TetVotes::rays(votes.tets[t].crossed),
                    options.alpha_occ * TetVotes::rays(votes.tets[t].behind),
                )
            };
            if fresh {
                graph.add_terminal(t, wanted.0, wanted.1);
            } else {
                graph.set_terminal(t, self.terminals[t], wanted);
            }
            self.terminals[t] = wanted;
        }
        let mut used = vec![false; graph.edge_count()];
        for (t, tet) in delaunay.tets() {
            let t = t as usize;
            for face in 0..4 {
                let n = tet.neighbours[face] as usize;
                if n <= t {
                    continue;
                }
                // The rays crossing the facet are the ones leaving either side through it.
                let back = tets[n].neighbours.iter().position(|&m| m as usize == t);
                let leaving_n = back.map_or(0, |b| votes.tets[n].exits[b]);
                let crossings = TetVotes::rays(votes.tets[t].exits[face].saturating_add(leaving_n));
                let weight = options.beta_init + options.beta_vis * crossings;
                match self.edges[t][face] {
                    Some(edge) if graph.edge_ends(edge).0 == (t, n) && !used[edge.index()] => {
                        graph.set_edge(edge, weight, weight);
                        used[edge.index()] = true;
                    }
                    _ => {
                        self.edges[t][face] = Some(graph.add_edge(t, n, weight, weight));
                        used.push(true);
                    }
                }
            }
        }
        for (index, _) in used.iter().enumerate().filter(|(_, used)| !**used) {
            graph.set_edge(graph.edge(index), 0.0, 0.0);
        }
        let flow = if fresh {
            graph.maxflow()
        } else {
            graph.maxflow_reusing_trees()
        };
        let occupied = (0..tets.len())
            .map(|t| delaunay.is_alive(t as u32) && !graph.is_source_side(t))
            .collect();
        Labels {
            occupied,
            flow,
            carved: 0,
        }
    }
}

/// The tetrahedra around the edge (a, b), in order, starting from `start` (which has it).
fn edge_ring(delaunay: &Delaunay3, start: u32, a: u32, b: u32) -> Vec<u32> {
    let tets = delaunay.slots();
    let mut ring = vec![start];
    let first = tets[start as usize];
    // Leave through the face opposite one of the other two corners.
    let Some(mut face) = (0..4).find(|&k| first.vertices[k] != a && first.vertices[k] != b) else {
        return ring;
    };
    let mut current = start;
    for _ in 0..tets.len() {
        let next = tets[current as usize].neighbours[face];
        if next == start {
            break;
        }
        let tet = tets[next as usize];
        ring.push(next);
        // In the next tetrahedron, the face with a and b that is not the one shared with `current`.
        let Some(back) = tet.neighbours.iter().position(|&n| n == current) else {
            break;
        };
        let Some(other) =
            (0..4).find(|&k| k != back && tet.vertices[k] != a && tet.vertices[k] != b)
        else {
            break;
        };
        face = other;
        current = next;
    }
    ring
}

/// Relabels tetrahedra until no edge of the boundary between free and occupied is on more
/// than two facets: around each such edge the occupied tetrahedra must form one run, so all
/// runs but one of one label are flipped, whichever flips fewer (infinite tetrahedra stay
/// free). A tetrahedron flips once at most; after a few rounds only carving (occupied →
/// free) is allowed, which always ends.
pub fn make_manifold(delaunay: &Delaunay3, labels: &mut Labels) {
    let tets = delaunay.slots();
    let mut locked = vec![false; tets.len()];
    for round in 0.. {
        let carve_only = round >= 8;
        // Each surface edge with one tetrahedron that has it; one on more than two surface
        // facets is non-manifold.
        let mut edges: BTreeMap<(u32, u32), (usize, u32)> = BTreeMap::new();
        for (t, tet) in delaunay.tets() {
            if !labels.occupied[t as usize] {
                continue;
            }
            for face in 0..4 {
                if labels.occupied[tet.neighbours[face] as usize] {
                    continue;
                }
                let corners: Vec<u32> = (0..4)
                    .filter(|&k| k != face)
                    .map(|k| tet.vertices[k])
                    .collect();
                for k in 0..3 {
                    let (a, b) = (corners[k], corners[(k + 1) % 3]);
                    let entry = edges.entry((a.min(b), a.max(b))).or_insert((0, t));
                    entry.0 += 1;
                }
            }
        }
        let mut flips: Vec<u32> = Vec::new();
        for (&(a, b), &(count, t)) in &edges {
            if count <= 2 {
                continue;
            }
            let ring = edge_ring(delaunay, t, a, b);
            let n = ring.len();
            let Some(free_at) = (0..n).find(|&k| !labels.occupied[ring[k] as usize]) else {
                continue;
            };
            // The runs of each label around the edge, starting after a free one.
            let mut runs: Vec<(bool, Vec<u32>)> = Vec::new();
            for k in 1..=n {
                let t = ring[(free_at + k) % n];
                let occupied = labels.occupied[t as usize];
                match runs.last_mut() {
                    Some((label, run)) if *label == occupied => run.push(t),
                    _ => runs.push((occupied, vec![t])),
                }
            }
            let plan = |flip_occupied: bool| -> Option<Vec<u32>> {
                let of_label: Vec<&Vec<u32>> = runs
                    .iter()
                    .filter(|(label, _)| *label == flip_occupied)
                    .map(|(_, run)| run)
                    .collect();
                // Keep the run that must stay (one with an infinite tetrahedron), else the
                // largest.
                let must_keep: Vec<usize> = (0..of_label.len())
                    .filter(|&r| of_label[r].iter().any(|&t| tets[t as usize].is_infinite()))
                    .collect();
                let keep = match must_keep.as_slice() {
                    [] => {
                        (0..of_label.len()).max_by_key(|&r| (of_label[r].len(), usize::MAX - r))?
                    }
                    [only] => *only,
                    _ => return None,
                };
                let flipped: Vec<u32> = (0..of_label.len())
                    .filter(|&r| r != keep)
                    .flat_map(|r| of_label[r].iter().copied())
                    .collect();
                let allowed = flip_occupied || flipped.iter().all(|&t| !locked[t as usize]);
                allowed.then_some(flipped)
            };
            let carve = plan(true);
            let fill = if carve_only { None } else { plan(false) };
            let chosen = match (carve, fill) {
                (Some(c), Some(f)) => {
                    if f.len() < c.len() && f.iter().all(|&t| !locked[t as usize]) {
                        f
                    } else {
                        c
                    }
                }
                (Some(c), None) => c,
                (None, Some(f)) => f,
                (None, None) => continue,
            };
            flips.extend(chosen);
        }
        if flips.is_empty() {
            return;
        }
        flips.sort_unstable();
        flips.dedup();
        for t in flips {
            let t = t as usize;
            // A round can ask for both labels of one tetrahedron; carving wins.
            let allowed = labels.occupied[t] || (!locked[t] && !carve_only);
            if allowed {
                labels.occupied[t] = !labels.occupied[t];
                locked[t] = true;
                labels.carved += 1;
            }
        }
    }
}
