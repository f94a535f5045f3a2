//! Maximum flow / minimum s-t cut by Boykov & Kolmogorov (2004): two search trees grown
//! from the terminals, augmentation along the path where they meet, and adoption of the
//! orphans the augmentation leaves, with the trees kept from one augmentation to the next.
//! Capacities are f64; terminal capacities are given per node.
//!
//! After a solve, capacities may change and nodes be added; `maxflow_reusing_trees` then
//! resumes from the previous flow and search trees (Kohli & Torr 2005, as in Kolmogorov's
//! maxflow 3): a lowered capacity below its arc's flow is repaired by moving the excess onto
//! the terminal links, and only the trees around the changed nodes are rebuilt.
use std::collections::VecDeque;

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
    /// Changed since the last solve: restarts the search there.
    marked: bool,
    /// Distance to the terminal and when it was last computed (for the adoption heuristic).
    dist: usize,
    stamp: usize,
}

#[derive(Clone, Debug)]
struct Arc {
    head: usize,
    next: usize,
    residual: f64,
    /// As given, for changing it later.
    capacity: f64,
}

/// An edge added by [`Graph::add_edge`]: its forward arc.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct EdgeId(usize);

impl EdgeId {
    /// Its place in the order edges were added.
    pub fn index(self) -> usize {
        self.0 / 2
    }
}

pub struct Graph {
    nodes: Vec<Node>,
    arcs: Vec<Arc>,
    flow: f64,
    /// Nodes changed since the last solve, in order.
    marked: Vec<usize>,
    /// Adoption clock; kept across solves so that old distance stamps stay stale.
    time: usize,
}

const FREE_NODE: Node = Node {
    first: NONE,
    parent: NONE,
    tree: Tree::Free,
    terminal: 0.0,
    active: false,
    marked: false,
    dist: 0,
    stamp: 0,
};

impl Graph {
    pub fn new(nodes: usize) -> Self {
        Graph {
            nodes: vec![FREE_NODE; nodes],
            arcs: Vec::new(),
            flow: 0.0,
            marked: Vec::new(),
            time: 0,
        }
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Appends nodes without capacities; they are numbered on from the last.
    pub fn add_nodes(&mut self, count: usize) {
        self.nodes.resize(self.nodes.len() + count, FREE_NODE);
    }

    fn mark(&mut self, node: usize) {
        if !self.nodes[node].marked {
            self.nodes[node].marked = true;
            self.marked.push(node);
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
        self.mark(node);
    }

    /// Changes `node`'s terminal capacities from (`old_source`, `old_sink`), which must be
    /// what was added so far, to (`source`, `sink`).
    pub fn set_terminal(
        &mut self,
        node: usize,
        (old_source, old_sink): (f64, f64),
        (source, sink): (f64, f64),
    ) {
        // A node's terminal costs enter the cut additively: the difference is added, and a
        // lowered capacity below its flow shows as flow taken back.
        if source != old_source || sink != old_sink {
            self.add_terminal(node, source - old_source, sink - old_sink);
        }
    }

    /// Adds an edge with capacity `forward` from a to b and `backward` from b to a.
    pub fn add_edge(&mut self, a: usize, b: usize, forward: f64, backward: f64) -> EdgeId {
        let i = self.arcs.len();
        self.arcs.push(Arc {
            head: b,
            next: self.nodes[a].first,
            residual: forward,
            capacity: forward,
        });
        self.arcs.push(Arc {
            head: a,
            next: self.nodes[b].first,
            residual: backward,
            capacity: backward,
        });
        self.nodes[a].first = i;
        self.nodes[b].first = i + 1;
        self.mark(a);
        self.mark(b);
        EdgeId(i)
    }

    pub fn edge_count(&self) -> usize {
        self.arcs.len() / 2
    }

    /// The `index`-th edge added.
    pub fn edge(&self, index: usize) -> EdgeId {
        EdgeId(2 * index)
    }

    /// The edge's end nodes (a, b) and capacities (a → b, b → a).
    pub fn edge_ends(&self, edge: EdgeId) -> ((usize, usize), (f64, f64)) {
        let (forward, backward) = (&self.arcs[edge.0], &self.arcs[edge.0 ^ 1]);
        (
            (backward.head, forward.head),
            (forward.capacity, backward.capacity),
        )
    }

    /// Changes an edge's capacities, keeping the flow found so far where it fits.
    pub fn set_edge(&mut self, edge: EdgeId, forward: f64, backward: f64) {
        let (f, b) = (edge.0, edge.0 ^ 1);
        let (old_forward, old_backward) = (self.arcs[f].capacity, self.arcs[b].capacity);
        if forward == old_forward && backward == old_backward {
            return;
        }
        let (tail, head) = (self.arcs[b].head, self.arcs[f].head);
        self.arcs[f].capacity = forward;
        self.arcs[b].capacity = backward;
        self.arcs[f].residual += forward - old_forward;
        self.arcs[b].residual += backward - old_backward;
        // More flow than the new capacity: take the excess e back off the arc. Cut-wise,
        // -e·[tail ∈ S, head ∈ T] = -e + e·[tail ∈ T] + e·[head ∈ S] - e·[head ∈ S, tail ∈ T]:
        // the reverse arc loses e, tail gains e from the source, head e to the sink.
        self.return_excess(f, b, tail, head);
        self.return_excess(b, f, head, tail);
        self.mark(tail);
        self.mark(head);
    }

    /// Takes the flow above arc `arc`'s capacity (from `from` to `to`, reverse `reverse`)
    /// back off it, through the terminals as `set_edge` explains.
    fn return_excess(&mut self, arc: usize, reverse: usize, from: usize, to: usize) {
        let excess = -self.arcs[arc].residual;
        if excess > 0.0 {
            self.arcs[arc].residual = 0.0;
            self.arcs[reverse].residual -= excess;
            self.flow -= excess;
            self.add_terminal(from, excess, 0.0);
            self.add_terminal(to, 0.0, excess);
        }
    }

    /// Runs the algorithm from fresh search trees (keeping any flow already found); returns
    /// the maximum flow (= the minimum cut's capacity).
    pub fn maxflow(&mut self) -> f64 {
        for i in std::mem::take(&mut self.marked) {
            self.nodes[i].marked = false;
        }
        let mut active = VecDeque::new();
        for (i, node) in self.nodes.iter_mut().enumerate() {
            node.parent = NONE;
            node.tree = Tree::Free;
            node.active = false;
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
        self.run(active)
    }

    /// Resumes after capacities changed or nodes were added since the last solve: the search
    /// trees are kept except around the changed nodes. Returns the new maximum flow.
    pub fn maxflow_reusing_trees(&mut self) -> f64 {
        self.time += 1;
        let time = self.time;
        let mut active = VecDeque::new();
        let mut orphans = Vec::new();
        let marked = std::mem::take(&mut self.marked);
        for &i in &marked {
            self.nodes[i].marked = false;
            self.activate(i, &mut active);
            let terminal = self.nodes[i].terminal;
            if terminal == 0.0 {
                if self.nodes[i].parent != NONE {
                    self.nodes[i].parent = NONE;
                    orphans.push(i);
                }
                continue;
            }
            // A changed node with terminal capacity left is a root of that terminal's
            // tree. Where it changes tree its children lose their parent, and the other
            // tree's passive nodes with open arcs towards it must look again: the search
            // never left them with an open arc to anything but their own tree.
            let tree = if terminal > 0.0 {
                Tree::Source
            } else {
                Tree::Sink
            };
            if self.nodes[i].tree != tree || self.nodes[i].parent == NONE {
                let mut a = self.nodes[i].first;
                while a != NONE {
                    let j = self.arcs[a].head;
                    if !self.nodes[j].marked {
                        if self.nodes[j].parent == (a ^ 1) {
                            self.nodes[j].parent = NONE;
                            orphans.push(j);
                        }
                        // Source → sink direction: i → j when i is a source root.
                        let open = match tree {
                            Tree::Source => self.arcs[a].residual,
                            _ => self.arcs[a ^ 1].residual,
                        };
                        let other = self.nodes[j].tree;
                        if other != Tree::Free && other != tree && open > 0.0 {
                            self.activate(j, &mut active);
                        }
                    }
                    a = self.arcs[a].next;
                }
            }
            let node = &mut self.nodes[i];
            node.tree = tree;
            node.parent = TERMINAL;
            node.stamp = time;
            node.dist = 1;
        }
        while let Some(o) = orphans.pop() {
            self.adopt(o, time, &mut orphans, &mut active);
        }
        self.run(active)
    }

    fn activate(&mut self, i: usize, active: &mut VecDeque<usize>) {
        if !self.nodes[i].active {
            self.nodes[i].active = true;
            active.push_back(i);
        }
    }

    /// Growth, augmentation and adoption until the trees no longer meet.
    fn run(&mut self, mut active: VecDeque<usize>) -> f64 {
        let mut orphans = Vec::new();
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
            self.time += 1;
            let time = self.time;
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
        active: &mut VecDeque<usize>,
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

    /// The capacity of the cut the graph's labels make.
    fn cut_of(
        graph: &Graph,
        source: &[f64],
        sink: &[f64],
        edges: &[(usize, usize, f64, f64)],
    ) -> f64 {
        let side: Vec<bool> = (0..source.len()).map(|i| graph.is_source_side(i)).collect();
        let mut cut = 0.0;
        for i in 0..source.len() {
            cut += if side[i] { sink[i] } else { source[i] };
        }
        for &(a, b, f, r) in edges {
            if side[a] && !side[b] {
                cut += f;
            }
            if side[b] && !side[a] {
                cut += r;
            }
        }
        cut
    }

    #[test]
    fn reusing_the_trees_after_changes_finds_the_new_maximum_flow() {
        for seed in 0..200 {
            let mut rng = Pcg32::new(seed, 7);
            let mut n = 3 + rng.below(30) as usize;
            let capacity = |rng: &mut Pcg32| {
                if rng.uniform() < 0.4 {
                    rng.range(0.0, 5.0)
                } else {
                    0.0
                }
            };
            let mut source: Vec<f64> = (0..n).map(|_| capacity(&mut rng)).collect();
            let mut sink: Vec<f64> = (0..n).map(|_| capacity(&mut rng)).collect();
            let mut edges: Vec<(usize, usize, f64, f64)> = Vec::new();
            let mut graph = Graph::new(n);
            for i in 0..n {
                graph.add_terminal(i, source[i], sink[i]);
            }
            for _ in 0..n * 3 {
                let (a, b) = (rng.below(n as u32) as usize, rng.below(n as u32) as usize);
                if a != b {
                    let (f, r) = (rng.range(0.0, 3.0), rng.range(0.0, 3.0));
                    graph.add_edge(a, b, f, r);
                    edges.push((a, b, f, r));
                }
            }
            graph.maxflow();
            for round in 0..5 {
                // Raise and lower terminal and edge capacities (some to zero, as a removed
                // tetrahedron's), and grow the graph.
                for i in 0..n {
                    if rng.uniform() < 0.3 {
                        let old = (source[i], sink[i]);
                        (source[i], sink[i]) = (capacity(&mut rng), capacity(&mut rng));
                        graph.set_terminal(i, old, (source[i], sink[i]));
                    }
                }
                for (k, edge) in edges.iter_mut().enumerate() {
                    if rng.uniform() < 0.3 {
                        let zero = rng.uniform() < 0.3;
                        edge.2 = if zero { 0.0 } else { rng.range(0.0, 3.0) };
                        edge.3 = if zero { 0.0 } else { rng.range(0.0, 3.0) };
                        graph.set_edge(graph.edge(k), edge.2, edge.3);
                        assert_eq!(
                            graph.edge_ends(graph.edge(k)),
                            ((edge.0, edge.1), (edge.2, edge.3))
                        );
                    }
                }
                let added = rng.below(4) as usize;
                graph.add_nodes(added);
                for _ in 0..added {
                    source.push(capacity(&mut rng));
                    sink.push(capacity(&mut rng));
                    graph.add_terminal(n, source[n], sink[n]);
                    n += 1;
                }
                for _ in 0..rng.below(6) {
                    let (a, b) = (rng.below(n as u32) as usize, rng.below(n as u32) as usize);
                    if a != b {
                        let (f, r) = (rng.range(0.0, 3.0), rng.range(0.0, 3.0));
                        graph.add_edge(a, b, f, r);
                        edges.push((a, b, f, r));
                    }
                }
                assert_eq!(graph.node_count(), n);
                let flow = graph.maxflow_reusing_trees();
                let expected = reference(n, &source, &sink, &edges);
                assert!(
                    (flow - expected).abs() < 1e-9,
                    "seed {seed} round {round}: {flow} vs {expected}"
                );
                let cut = cut_of(&graph, &source, &sink, &edges);
                assert!(
                    (cut - flow).abs() < 1e-9,
                    "seed {seed} round {round}: cut {cut} vs flow {flow}"
                );
            }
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
