//! Maximum flow / minimum s-t cut by Boykov & Kolmogorov (2004): two search trees grown
//! from the terminals, augmentation along the path where they meet, and adoption of the
//! orphans the augmentation leaves, with the trees kept from one augmentation to the next.
//! Capacities are f64; terminal capacities are given per node.

const NONE: usize = usize::MAX;
/// Marks a node whose parent is a terminal.
const TERMINAL: usize = usize::MAX - 1;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Tree {
    Free,
    Source,
    Sink,
}

#[derive(Clone, Debug)]
struct Node {
    first: usize,
    parent: usize,
    tree: Tree,
    /// Residual terminal capacity: > 0 to the source, < 0 to the sink.
    terminal: f64,
    active: bool,
    /// Distance to the terminal and when it was last computed (for the adoption heuristic).
    dist: usize,
    stamp: usize,
}

#[derive(Clone, Debug)]
struct Arc {
    head: usize,
    next: usize,
    residual: f64,
}

pub struct Graph {
    nodes: Vec<Node>,
    arcs: Vec<Arc>,
    flow: f64,
}

impl Graph {
    pub fn new(nodes: usize) -> Self {
        Graph {
            nodes: vec![
                Node {
                    first: NONE,
                    parent: NONE,
                    tree: Tree::Free,
                    terminal: 0.0,
                    active: false,
                    dist: 0,
                    stamp: 0
                };
                nodes
            ],
            arcs: Vec::new(),
            flow: 0.0,
        }
    }

    /// Adds capacity from the source to `node` and from `node` to the sink.
    pub fn add_terminal(&mut self, node: usize, source: f64, sink: f64) {
        let delta = self.nodes[node].terminal;
        // Only the difference can flow; the common part is cut either way.
        let (source, sink) = if delta > 0.0 {
            (source + delta, sink)
        } else {
            (source, sink - delta)
        };
        self.flow += source.min(sink);
        self.nodes[node].terminal = source - sink;
    }

    /// Adds an edge with capacity `forward` from a to b and `backward` from b to a.
    pub fn add_edge(&mut self, a: usize, b: usize, forward: f64, backward: f64) {
        let i = self.arcs.len();
        self.arcs.push(Arc {
            head: b,
            next: self.nodes[a].first,
            residual: forward,
        });
        self.arcs.push(Arc {
            head: a,
            next: self.nodes[b].first,
            residual: backward,
        });
        self.nodes[a].first = i;
        self.nodes[b].first = i + 1;
    }

    /// Runs the algorithm; returns the maximum flow (= the minimum cut's capacity).
    pub fn maxflow(&mut self) -> f64 {
        let mut active: std::collections::VecDeque<usize> = std::collections::VecDeque::new();
        for (i, node) in self.nodes.iter_mut().enumerate() {
            if node.terminal != 0.0 {
                node.tree = if node.terminal > 0.0 {
                    Tree::Source
                } else {
                    Tree::Sink
                };
                node.parent = TERMINAL;
                node.dist = 1;
                node.active = true;
                active.push_back(i);
            }
        }
        let mut time = 0usize;
        let mut orphans: Vec<usize> = Vec::new();
        loop {
            // Growth: find an arc joining the two trees.
            let mut meeting = None;
            while let Some(&i) = active.front() {
                if self.nodes[i].tree == Tree::Free || !self.nodes[i].active {
                    active.pop_front();
                    self.nodes[i].active = false;
                    continue;
                }
                let tree = self.nodes[i].tree;
                let mut a = self.nodes[i].first;
                while a != NONE {
                    let capacity = if tree == Tree::Source {
                        self.arcs[a].residual
                    } else {
                        self.arcs[a ^ 1].residual
                    };
                    if capacity > 0.0 {
                        let j = self.arcs[a].head;
                        if self.nodes[j].tree == Tree::Free {
                            self.nodes[j].tree = tree;
                            self.nodes[j].parent = a ^ 1;
                            self.nodes[j].dist = self.nodes[i].dist + 1;
                            self.nodes[j].stamp = self.nodes[i].stamp;
                            if !self.nodes[j].active {
                                self.nodes[j].active = true;
                                active.push_back(j);
                            }
                        } else if self.nodes[j].tree != tree {
                            meeting = Some(if tree == Tree::Source { a } else { a ^ 1 });
                            break;
                        }
                    }
                    a = self.arcs[a].next;
                }
                if meeting.is_some() {
                    break;
                }
                active.pop_front();
                self.nodes[i].active = false;
            }
            let Some(middle) = meeting else { break };
            time += 1;
            self.augment(middle, &mut orphans);
            // Adoption.
            while let Some(o) = orphans.pop() {
                self.adopt(o, time, &mut orphans, &mut active);
            }
        }
        self.flow
    }

    /// Pushes the bottleneck along source → … → tail(middle) → head(middle) → … → sink.
    fn augment(&mut self, middle: usize, orphans: &mut Vec<usize>) {
        let mut bottleneck = self.arcs[middle].residual;
        // Source side: from the tail of `middle` up to the source.
        let mut i = self.arcs[middle ^ 1].head;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                bottleneck = bottleneck.min(self.nodes[i].terminal);
                break;
            }
            bottleneck = bottleneck.min(self.arcs[a ^ 1].residual);
            i = self.arcs[a].head;
        }
        let mut i = self.arcs[middle].head;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                bottleneck = bottleneck.min(-self.nodes[i].terminal);
                break;
            }
            bottleneck = bottleneck.min(self.arcs[a].residual);
            i = self.arcs[a].head;
        }
        self.arcs[middle].residual -= bottleneck;
        self.arcs[middle ^ 1].residual += bottleneck;
        let mut i = self.arcs[middle ^ 1].head;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                self.nodes[i].terminal -= bottleneck;
                if self.nodes[i].terminal <= 0.0 {
                    self.nodes[i].parent = NONE;
                    orphans.push(i);
                }
                break;
            }
            self.arcs[a].residual += bottleneck;
            self.arcs[a ^ 1].residual -= bottleneck;
            if self.arcs[a ^ 1].residual <= 0.0 {
                self.nodes[i].parent = NONE;
                orphans.push(i);
            }
            i = self.arcs[a].head;
        }
        let mut i = self.arcs[middle].head;
        loop {
            let a = self.nodes[i].parent;
            if a == TERMINAL {
                self.nodes[i].terminal += bottleneck;
                if self.nodes[i].terminal >= 0.0 {
                    self.nodes[i].parent = NONE;
                    orphans.push(i);
                }
                break;
            }
            self.arcs[a ^ 1].residual += bottleneck;
            self.arcs[a].residual -= bottleneck;
            if self.arcs[a].residual <= 0.0 {
                self.nodes[i].parent = NONE;
                orphans.push(i);
            }
            i = self.arcs[a].head;
        }
        self.flow += bottleneck;
    }

    /// Finds an orphan a new parent in its tree, or frees it.
    fn adopt(
        &mut self,
        o: usize,
        time: usize,
        orphans: &mut Vec<usize>,
        active: &mut std::collections::VecDeque<usize>,
    ) {
        let tree = self.nodes[o].tree;
        let mut best: Option<(usize, usize)> = None;
        let mut a = self.nodes[o].first;
        while a != NONE {
            let j = self.arcs[a].head;
            // The arc from j to o must have capacity in this tree's direction.
            let capacity = if tree == Tree::Source {
                self.arcs[a ^ 1].residual
            } else {
                self.arcs[a].residual
            };
            if capacity > 0.0 && self.nodes[j].tree == tree {
                // j must reach the terminal; count the distance on the way.
                let mut k = j;
                let mut d = 0usize;
                let mut reaches = false;
                loop {
                    if self.nodes[k].stamp == time {
                        d += self.nodes[k].dist;
                        reaches = true;
                        break;
                    }
                    let p = self.nodes[k].parent;
                    d += 1;
                    if p == TERMINAL {
                        self.nodes[k].stamp = time;
                        self.nodes[k].dist = 1;
                        reaches = true;
                        break;
                    }
                    if p == NONE {
                        break;
                    }
                    k = self.arcs[p].head;
                }
                if reaches {
                    if best.is_none_or(|(_, bd)| d < bd) {
                        best = Some((a, d));
                    }
                    // Mark the path with its distances for later queries.
                    let mut k = j;
                    let mut dk = d;
                    while self.nodes[k].stamp != time {
                        self.nodes[k].stamp = time;
                        self.nodes[k].dist = dk;
                        dk = dk.saturating_sub(1);
                        k = self.arcs[self.nodes[k].parent].head;
                    }
                }
            }
            a = self.arcs[a].next;
        }
        if let Some((a, d)) = best {
            self.nodes[o].parent = a;
            self.nodes[o].stamp = time;
            self.nodes[o].dist = d + 1;
            return;
        }
        // No parent: o leaves the tree; its children become orphans, and neighbours that
        // could grow into it become active.
        let mut a = self.nodes[o].first;
        while a != NONE {
            let j = self.arcs[a].head;
            if self.nodes[j].tree == tree {
                let capacity = if tree == Tree::Source {
                    self.arcs[a ^ 1].residual
                } else {
                    self.arcs[a].residual
                };
                if capacity > 0.0 && !self.nodes[j].active {
                    self.nodes[j].active = true;
                    active.push_back(j);
                }
                let p = self.nodes[j].parent;
                if p != TERMINAL && p != NONE && self.arcs[p].head == o {
                    self.nodes[j].parent = NONE;
                    orphans.push(j);
                }
            }
            a = self.arcs[a].next;
        }
        self.nodes[o].tree = Tree::Free;
        self.nodes[o].active = false;
    }

    /// After `maxflow`: true for nodes on the source side of the minimum cut.
    pub fn is_source_side(&self, node: usize) -> bool {
        self.nodes[node].tree == Tree::Source
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    /// Edmonds–Karp on a dense matrix, for checking.
    fn reference(
        n: usize,
        source_caps: &[f64],
        sink_caps: &[f64],
        edges: &[(usize, usize, f64, f64)],
    ) -> f64 {
        let (s, t) = (n, n + 1);
        let mut c = vec![vec![0.0; n + 2]; n + 2];
        for i in 0..n {
            c[s][i] += source_caps[i];
            c[i][t] += sink_caps[i];
        }
        for &(a, b, f, r) in edges {
            c[a][b] += f;
            c[b][a] += r;
        }
        let mut flow = 0.0;
        loop {
            let mut parent = vec![usize::MAX; n + 2];
            parent[s] = s;
            let mut queue = std::collections::VecDeque::from([s]);
            while let Some(u) = queue.pop_front() {
                for v in 0..n + 2 {
                    if parent[v] == usize::MAX && c[u][v] > 1e-12 {
                        parent[v] = u;
                        queue.push_back(v);
                    }
                }
            }
            if parent[t] == usize::MAX {
                return flow;
            }
            let mut bottleneck = f64::INFINITY;
            let mut v = t;
            while v != s {
                bottleneck = bottleneck.min(c[parent[v]][v]);
                v = parent[v];
            }
            let mut v = t;
            while v != s {
                c[parent[v]][v] -= bottleneck;
                c[v][parent[v]] += bottleneck;
                v = parent[v];
            }
            flow += bottleneck;
        }
    }

    #[test]
    fn matches_edmonds_karp_on_random_graphs_and_the_cut_has_the_flow_capacity() {
        for seed in 0..40 {
            let mut rng = Pcg32::new(seed, 3);
            let n = 3 + rng.below(30) as usize;
            let source: Vec<f64> = (0..n)
                .map(|_| {
                    if rng.uniform() < 0.4 {
                        rng.range(0.0, 5.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let sink: Vec<f64> = (0..n)
                .map(|_| {
                    if rng.uniform() < 0.4 {
                        rng.range(0.0, 5.0)
                    } else {
                        0.0
                    }
                })
                .collect();
            let edges: Vec<(usize, usize, f64, f64)> = (0..n * 3)
                .map(|_| {
                    (
                        rng.below(n as u32) as usize,
                        rng.below(n as u32) as usize,
                        rng.range(0.0, 3.0),
                        rng.range(0.0, 3.0),
                    )
                })
                .filter(|(a, b, _, _)| a != b)
                .collect();
            let mut graph = Graph::new(n);
            for i in 0..n {
                graph.add_terminal(i, source[i], sink[i]);
            }
            for &(a, b, f, r) in &edges {
                graph.add_edge(a, b, f, r);
            }
            let flow = graph.maxflow();
            let expected = reference(n, &source, &sink, &edges);
            assert!(
                (flow - expected).abs() < 1e-9,
                "seed {seed}: {flow} vs {expected}"
            );
            // The labelling's cut capacity equals the flow.
            let side: Vec<bool> = (0..n).map(|i| graph.is_source_side(i)).collect();
            let mut cut = 0.0;
            for i in 0..n {
                cut += if side[i] { sink[i] } else { source[i] };
            }
            for &(a, b, f, r) in &edges {
                if side[a] && !side[b] {
                    cut += f;
                }
                if side[b] && !side[a] {
                    cut += r;
                }
            }
            assert!(
                (cut - flow).abs() < 1e-9,
                "seed {seed}: cut {cut} vs flow {flow}"
            );
        }
    }

    #[test]
    fn a_grid_segments_two_regions() {
        // A 20×20 grid whose left half prefers the source and right half the sink.
        let (w, h) = (20, 20);
        let mut graph = Graph::new(w * h);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x < w / 2 {
                    graph.add_terminal(i, 2.0, 1.0)
                } else {
                    graph.add_terminal(i, 1.0, 2.0)
                }
                if x + 1 < w {
                    graph.add_edge(i, i + 1, 0.3, 0.3);
                }
                if y + 1 < h {
                    graph.add_edge(i, i + w, 0.3, 0.3);
                }
            }
        }
        graph.maxflow();
        for y in 0..h {
            for x in 0..w {
                assert_eq!(graph.is_source_side(y * w + x), x < w / 2, "pixel {x},{y}");
            }
        }
    }
}
