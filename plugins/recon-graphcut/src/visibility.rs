//! Walking camera-to-point rays through the tetrahedra and collecting their votes.
use remar_core::delaunay::{fast_orient, orient, Delaunay3, Tet};

/// One ray's whole vote in the fixed-point units votes are counted in. Integer sums do not
/// depend on their order, so rays can be cast in any number of parallel chunks and an
/// update's votes equal a rebuild's exactly.
pub const VOTE_UNIT: f64 = 4_294_967_296.0;

/// A vote of `weight` rays (0 to 1 each) in fixed point, rounded.
#[inline(always)]
fn fixed(weight: f64) -> u64 {
    // `round` is a library call on baseline x86-64; the weight is never negative.
    (weight * VOTE_UNIT + 0.5) as u64
}

/// What the rays say about one tetrahedron, in [`VOTE_UNIT`]s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TetVotes {
    /// Rays crossing the tetrahedron between a point and its camera: those leaving its
    /// neighbours into it, derived from their exits by [`Votes::derive_crossed`] (a walk
    /// enters a tetrahedron at the distance it leaves the one before, and the first one, at
    /// the point, gets no free vote).
    pub crossed: u64,
    /// Rays whose point lies just in front of the tetrahedron (it is on their extension).
    pub behind: u64,
    /// Rays leaving the tetrahedron through each face (indexed like the neighbours); the
    /// rays crossing a facet are those leaving through it from either side.
    pub exits: [u64; 4],
}

impl TetVotes {
    /// A count in [`VOTE_UNIT`]s as a number of rays.
    pub fn rays(fixed: u64) -> f64 {
        fixed as f64 / VOTE_UNIT
    }
}

/// Per tetrahedron slot, its votes.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Votes {
    pub tets: Vec<TetVotes>,
}

impl Votes {
    pub fn new(slots: usize) -> Self {
        Votes {
            tets: vec![TetVotes::default(); slots],
        }
    }

    pub fn resize(&mut self, slots: usize) {
        self.tets.resize(slots, TetVotes::default());
    }

    /// Adds the exits and behind votes `tally` counted. Saturating sums of counts that are
    /// never negative do not depend on their order either.
    pub fn add(&mut self, tally: &Tally) {
        let parts = self
            .tets
            .iter_mut()
            .zip(&tally.whole_exits)
            .zip(&tally.near);
        for ((votes, whole), near) in parts {
            for k in 0..4 {
                let sum = u64::from(whole[k]) * VOTE_UNIT as u64 + near[k];
                votes.exits[k] = votes.exits[k].saturating_add(sum);
            }
            votes.behind = votes.behind.saturating_add(near[BEHIND_VOTE]);
        }
    }

    /// Sets each finite tetrahedron's `crossed` from its neighbours' exits into it.
    pub fn derive_crossed(&mut self, delaunay: &Delaunay3) {
        use rayon::prelude::*;
        let tets = delaunay.slots();
        let crossed: Vec<u64> = (0..self.tets.len())
            .into_par_iter()
            .map(|t| {
                let tet = &tets[t];
                if tet.is_infinite() || !delaunay.is_alive(t as u32) {
                    return 0;
                }
                tet.neighbours.iter().fold(0u64, |sum, &n| {
                    let n = n as usize;
                    let back = tets[n].neighbours.iter().position(|&m| m as usize == t);
                    sum.saturating_add(back.map_or(0, |b| self.tets[n].exits[b]))
                })
            })
            .collect();
        for (votes, crossed) in self.tets.iter_mut().zip(crossed) {
            votes.crossed = crossed;
        }
    }

    pub fn clear(&mut self, slot: u32) {
        self.tets[slot as usize] = TetVotes::default();
    }
}

/// The index of the behind vote in [`Tally::near`].
const BEHIND_VOTE: usize = 4;

/// One walker's votes while it casts. Most of a ray's facet crossings are beyond
/// [`FULL_VOTE_SIGMAS`] of its point, where each is one whole vote: those are counted in
/// four bytes a face, so the array every step writes to is a third of [`TetVotes`]' size and
/// more of it stays in cache. The crossings near the point, in [`VOTE_UNIT`]s, and the behind
/// votes go to a second array that only the ends of rays touch. Both start as zeroed pages
/// the system maps only where written.
pub struct Tally {
    whole_exits: Vec<[u32; 4]>,
    /// Per slot: fractional exits through each face, then the behind vote.
    near: Vec<[u64; 5]>,
}

impl Tally {
    /// A tally for at most `u32::MAX` rays (a count per face cannot exceed its rays).
    pub fn new(slots: usize) -> Self {
        Tally {
            whole_exits: vec![[0; 4]; slots],
            near: vec![[0; 5]; slots],
        }
    }
}

/// orient3d of the tetrahedron with vertex `slot` replaced by `q`.
#[inline(always)]
fn orient_with(tet: &Tet, points: &[[f64; 3]], slot: usize, q: &[f64; 3]) -> f64 {
    let at = |k: usize| {
        if k == slot {
            q
        } else {
            &points[tet.vertices[k] as usize]
        }
    };
    fast_orient(at(0), at(1), at(2), at(3))
}

/// The line a walk follows, from `p` through `target`, set up so that its orientation
/// against an edge is one cross and one dot product: orient3d(p, target, x, y) equals
/// (x − p) · (u × (y − p)) with u = target − p.
struct Line<'a> {
    p: &'a [f64; 3],
    target: &'a [f64; 3],
    u: [f64; 3],
    /// Below this magnitude the floating-point orientation may have the wrong sign.
    error_bound: f64,
}

/// A vertex `y` seen from the line: y − p and u × (y − p), reused by every edge to `y`.
struct Towards<'a> {
    y: &'a [f64; 3],
    w: [f64; 3],
}

/// The error of the dot-product orientation over |u|∞ |x − p|∞ |y − p|∞: each of its six
/// terms passes through at most eight roundings (three input differences, two products, the
/// cross product's difference, the dot product's two sums), so the error stays below
/// 6 · γ₈ ≈ 48ε of that product; 64ε leaves room for rounding in the bound itself.
const LINE_ERROR_BOUND: f64 = 64.0 * f64::EPSILON / 2.0;

fn max_abs(v: &[f64; 3]) -> f64 {
    v[0].abs().max(v[1].abs()).max(v[2].abs())
}

impl<'a> Line<'a> {
    /// The line from `p` through `target`, for orientations against edges between points
    /// within `extent` (per axis) of `p`: the error bound is taken once for all of them.
    fn new(p: &'a [f64; 3], target: &'a [f64; 3], extent: f64) -> Self {
        let u = [target[0] - p[0], target[1] - p[1], target[2] - p[2]];
        Line {
            p,
            target,
            error_bound: LINE_ERROR_BOUND * max_abs(&u) * extent * extent,
            u,
        }
    }

    #[inline(always)]
    fn towards<'b>(&self, y: &'b [f64; 3]) -> Towards<'b> {
        let (p, u) = (self.p, &self.u);
        let v = [y[0] - p[0], y[1] - p[1], y[2] - p[2]];
        Towards {
            y,
            w: [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ],
        }
    }

    /// orient3d(p, target, x, y): in floating point where it is clear of the rounding
    /// error, exactly otherwise.
    #[inline(always)]
    fn side(&self, x: &[f64; 3], towards: &Towards) -> f64 {
        let p = self.p;
        let v = [x[0] - p[0], x[1] - p[1], x[2] - p[2]];
        let w = &towards.w;
        let det = v[0] * w[0] + v[1] * w[1] + v[2] * w[2];
        if det.abs() > self.error_bound {
            det
        } else {
            orient(p, self.target, x, towards.y)
        }
    }
}

/// Where the target of a walk lies, found once for all the rays to it, so that the walk
/// need not test at every step whether it has arrived.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetCell {
    /// Strictly inside this finite tetrahedron.
    Inside(u32),
    /// Strictly outside the hull: the walk ends where it leaves it.
    OutsideHull,
    /// On a face, edge or vertex, or not looked for: tested at each step.
    Unknown,
}

impl TargetCell {
    /// Locates `target`, starting the search at `hint`.
    pub fn locate(delaunay: &Delaunay3, hint: u32, target: &[f64; 3]) -> Self {
        let t = delaunay.locate_from(hint, target);
        let tet = &delaunay.slots()[t as usize];
        if tet.is_infinite() {
            // The locating walk steps onto the hull only across a facet that sees the
            // target strictly, and the hull is convex.
            return TargetCell::OutsideHull;
        }
        let strictly_inside = (0..4).all(|f| orient_with(tet, delaunay.points(), f, target) > 0.0);
        if strictly_inside {
            TargetCell::Inside(t)
        } else {
            TargetCell::Unknown
        }
    }
}

/// The finite tetrahedron of `star` (the tetrahedra at `vertex`) whose corner at `vertex`
/// holds the direction towards `target`: the first in `star`'s order where several do.
///
/// Found by walking from corner to corner across the faces at `vertex` that the direction
/// lies beyond: a few steps, where testing the star in order cost a tenth of a
/// reconstruction. Where the walk ends on a face (a zero orientation), steps outside the
/// hull or goes on too long, the star is tested in order, so the answer is always the
/// ordered search's.
fn cone_containing(
    tets: &[Tet],
    points: &[[f64; 3]],
    star: &[u32],
    vertex: u32,
    target: &[f64; 3],
    extent: f64,
) -> Option<u32> {
    let mut current = star
        .iter()
        .copied()
        .find(|&t| !tets[t as usize].is_infinite())?;
    let p = &points[vertex as usize];
    let line = Line::new(p, target, extent);
    for _ in 0..star.len() {
        let tet = &tets[current as usize];
        let Some(at) = tet.vertices.iter().position(|&v| v == vertex) else {
            break;
        };
        let [ia, ib, ic] = OTHER_SLOTS[at];
        let corner = |k: usize| &points[tet.vertices[k] as usize];
        let (a, b, c) = (corner(ia), corner(ib), corner(ic));
        // orient_with(tet, k, target) for the faces at the point, in slot order, as the
        // line's orientation against each face's far edge: the same sign, exactly.
        let sign = &CONE_FACE_SIGN[at];
        let towards_c = line.towards(c);
        let mut on_a_face = false;
        let mut beyond = None;
        for (j, sign) in sign.iter().enumerate() {
            let side = sign
                * match j {
                    0 => line.side(b, &towards_c),
                    1 => line.side(a, &towards_c),
                    _ => line.side(a, &line.towards(b)),
                };
            if side < 0.0 {
                beyond = Some(j);
                break;
            }
            on_a_face |= side == 0.0;
        }
        match beyond {
            // Strictly inside one cone: no other holds the direction.
            None if !on_a_face => return Some(current),
            None => break,
            Some(j) => {
                let next = tet.neighbours[OTHER_SLOTS[at][j]];
                if tets[next as usize].is_infinite() {
                    break;
                }
                current = next;
            }
        }
    }
    cone_containing_in_order(tets, points, star, vertex, target)
}

/// Per slot of the point, per face at it (opposite the other slots in order): the sign
/// that turns orient3d(p, target, x, y), x and y the face's other corners in slot order,
/// into the orientation of the tetrahedron with the opposite corner moved to the target.
/// The determinant changes sign with each swap of its rows: the parity of the slot order
/// (p, target, x, y).
const CONE_FACE_SIGN: [[f64; 3]; 4] = cone_face_signs();

const fn cone_face_signs() -> [[f64; 3]; 4] {
    let mut signs = [[0.0; 3]; 4];
    let mut at = 0;
    while at < 4 {
        let others = OTHER_SLOTS[at];
        let mut j = 0;
        while j < 3 {
            // The face opposite others[j]; its other corners keep their slot order.
            let (x, y) = match j {
                0 => (others[1], others[2]),
                1 => (others[0], others[2]),
                _ => (others[0], others[1]),
            };
            let order = [at, others[j], x, y];
            let mut inversions = 0;
            let mut m = 0;
            while m < 4 {
                let mut n = m + 1;
                while n < 4 {
                    if order[m] > order[n] {
                        inversions += 1;
                    }
                    n += 1;
                }
                m += 1;
            }
            signs[at][j] = if inversions % 2 == 0 { 1.0 } else { -1.0 };
            j += 1;
        }
        at += 1;
    }
    signs
}

/// [`cone_containing`] by testing the star's tetrahedra in order.
#[cold]
fn cone_containing_in_order(
    tets: &[Tet],
    points: &[[f64; 3]],
    star: &[u32],
    vertex: u32,
    target: &[f64; 3],
) -> Option<u32> {
    star.iter().copied().find(|&t| {
        let tet = &tets[t as usize];
        !tet.is_infinite()
            && (0..4).all(|slot| {
                tet.vertices[slot] == vertex || orient_with(tet, points, slot, target) >= 0.0
            })
    })
}

/// Beyond this many sigma from its point a ray's free vote is whole (1 − e^(−18)).
pub const FULL_VOTE_SIGMAS: f64 = 6.0;

/// The distance from `p` along `direction` at which the ray meets the plane of `corner`,
/// kept within [`from`, `to`].
fn exit_distance(
    corner: &[[f64; 3]; 3],
    p: &[f64; 3],
    direction: &[f64; 3],
    from: f64,
    to: f64,
) -> f64 {
    let [a, b, c] = corner;
    let (u, v) = (
        [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
        [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
    );
    let normal = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let along = normal[0] * direction[0] + normal[1] * direction[1] + normal[2] * direction[2];
    let offset = normal[0] * (a[0] - p[0]) + normal[1] * (a[1] - p[1]) + normal[2] * (a[2] - p[2]);
    if along != 0.0 {
        (offset / along).clamp(from, to)
    } else {
        from
    }
}

/// How strongly a ray says "free" at distance `d` from its point: hardly at all within the
/// noise `sigma` of it (Labatut et al. 2009's soft visibility), fully beyond.
fn free_weight(d: f64, sigma: f64) -> f64 {
    if d >= FULL_VOTE_SIGMAS * sigma {
        return 1.0;
    }
    1.0 - (-(d * d) / (2.0 * sigma * sigma)).exp()
}

/// What a straight walk meets.
enum Met {
    /// A tetrahedron.
    Tet(u32),
    /// A facet, (tetrahedron, face), left through at this distance.
    Facet(u32, usize, f64),
    /// The infinite tetrahedron beyond the hull facet just left: the walk ends.
    Hull(u32),
}

/// Walks the segment from `p` to `target` (in `cell`) from `start` (a tetrahedron the
/// segment crosses; `p`'s own where it starts at `p`; entered through face `start_entry`
/// where that is known), reporting each tetrahedron and facet crossed, until the
/// tetrahedron holding `target`, the hull, or, with `stay_in`, the first tetrahedron it does
/// not mark. Distances only matter within `near`; beyond, they are not computed and read as
/// `near`.
#[allow(clippy::too_many_arguments)]
fn walk_line(
    tets: &[Tet],
    points: &[[f64; 3]],
    vertex: u32,
    start: u32,
    start_entry: Option<usize>,
    target: &[f64; 3],
    cell: TargetCell,
    near: f64,
    extent: f64,
    stay_in: Option<&[bool]>,
    mut met: impl FnMut(Met),
) {
    let p = &points[vertex as usize];
    let to_target = [target[0] - p[0], target[1] - p[1], target[2] - p[2]];
    let length = (to_target[0].powi(2) + to_target[1].powi(2) + to_target[2].powi(2)).sqrt();
    if length == 0.0 {
        return;
    }
    let direction = to_target.map(|c| c / length);
    let line = Line::new(p, target, extent);
    let mut current = start;
    let mut entry = start_entry;
    let mut entered_at = 0.0;
    // A segment crosses each tetrahedron once; the bound only guards against a broken mesh.
    for _ in 0..tets.len() {
        met(Met::Tet(current));
        if cell == TargetCell::Inside(current) {
            return;
        }
        let tet = tets[current as usize];
        let by_edges = match entry {
            Some(f) => exit_by_edges(&tet, points, f, &line),
            // A tetrahedron at the point holds the segment's start in its corner there
            // (no other one at the point can meet it), so the segment leaves it through
            // the face opposite the point.
            None => tet.vertices.iter().position(|&v| v == vertex),
        };
        let exit = match by_edges {
            // The segment ends here unless the target lies beyond the face it leaves by.
            Some(exit)
                if cell == TargetCell::Unknown
                    && orient_with(&tet, points, exit, target) >= 0.0 =>
            {
                return
            }
            Some(exit) => exit,
            None => match exit_by_faces(&tet, points, entry, p, target) {
                Some(exit) => exit,
                None => return,
            },
        };
        let corners = |f: usize| {
            let mut corner = [[0.0; 3]; 3];
            for (n, k) in (0..4).filter(|&k| k != f).enumerate() {
                corner[n] = points[tet.vertices[k] as usize];
            }
            corner
        };
        let left_at = if entered_at >= near {
            near
        } else {
            exit_distance(&corners(exit), p, &direction, entered_at, length)
        };
        let next = tet.neighbours[exit];
        let next_tet = &tets[next as usize];
        met(Met::Facet(current, exit, left_at));
        if next_tet.is_infinite() {
            met(Met::Hull(next));
            return;
        }
        if stay_in.is_some_and(|marked| !marked[next as usize]) {
            return;
        }
        // Without branches, for the same reason as the exit.
        let n = &next_tet.neighbours;
        let at = u32::from(n[0] == current)
            | u32::from(n[1] == current) << 1
            | u32::from(n[2] == current) << 2
            | u32::from(n[3] == current) << 3;
        let back = (at.trailing_zeros() as usize).min(3);
        entry = Some(back);
        entered_at = left_at;
        current = next;
    }
}

/// The face a segment from `p` to `target` leaves `tet` by, having entered through face
/// `entry` (if any), tested face by face: where it meets an edge or a vertex, or starts in
/// the tetrahedron. It leaves through a face the target lies beyond; when several, the one
/// whose triangle it passes through. `None` where the target lies inside. Rare, so kept out
/// of the walk's loop.
#[inline(never)]
#[cold]
fn exit_by_faces(
    tet: &Tet,
    points: &[[f64; 3]],
    entry: Option<usize>,
    p: &[f64; 3],
    target: &[f64; 3],
) -> Option<usize> {
    let mut candidates = [0usize; 4];
    let mut count = 0;
    for f in 0..4 {
        if Some(f) != entry && orient_with(tet, points, f, target) < 0.0 {
            candidates[count] = f;
            count += 1;
        }
    }
    match count {
        0 => None,
        1 => Some(candidates[0]),
        _ => Some(
            candidates[..count]
                .iter()
                .copied()
                .find(|&f| {
                    let corner = OTHER_SLOTS[f].map(|k| &points[tet.vertices[k] as usize]);
                    let s = [
                        fast_orient(p, target, corner[0], corner[1]),
                        fast_orient(p, target, corner[1], corner[2]),
                        fast_orient(p, target, corner[2], corner[0]),
                    ];
                    s.iter().all(|v| *v >= 0.0) || s.iter().all(|v| *v <= 0.0)
                })
                .unwrap_or(candidates[0]),
        ),
    }
}

/// The other three vertex slots of a tetrahedron, per face (the slot opposite it), in order.
const OTHER_SLOTS: [[usize; 3]; 4] = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]];

/// `at_b` or `at_c` where those hold (never both), else `otherwise`: plain selects, which
/// compile without branches.
#[inline(always)]
fn pick<T: Copy>(b: bool, c: bool, at_b: T, at_c: T, otherwise: T) -> T {
    let x = if b { at_b } else { otherwise };
    if c {
        at_c
    } else {
        x
    }
}

/// The side orient3d(p, target, a, b) of a line entering a tetrahedron through the face
/// opposite slot `entry`, whose other slots are a < b < c: the line passes that face's edges
/// a→b, b→c, c→a all on one side, the side of the face's orientation against the line's
/// direction, which the tetrahedron's positive orientation fixes with the parity of the
/// slot order (a, b, c, entry).
#[inline(always)]
fn entry_side(entry: usize) -> f64 {
    if entry & 1 == 1 {
        1.0
    } else {
        -1.0
    }
}

/// The face a line through `p` and `target` leaves `tet` by, having entered through face
/// `entry`: of the three faces at the vertex opposite the entry, the one whose edges the
/// line passes on the same side as the entry face's (orientations of the line against the
/// edges to that vertex). `None` where the line meets an edge or a vertex (a zero
/// orientation); the caller then tests the faces one by one.
#[inline(always)]
fn exit_by_edges(tet: &Tet, points: &[[f64; 3]], entry: usize, line: &Line) -> Option<usize> {
    let [ia, ib, ic] = OTHER_SLOTS[entry];
    let vertex = |k: usize| &points[tet.vertices[k] as usize];
    let (a, b, c, d) = (vertex(ia), vertex(ib), vertex(ic), vertex(entry));
    let sigma = entry_side(entry);
    let towards_d = line.towards(d);
    let side = |x: &[f64; 3]| line.side(x, &towards_d) * sigma;
    // Face opposite a (b, c, d): edges b→c (σ), c→d and d→b on the same side; likewise
    // for the faces opposite b and c.
    let (xa, xb, xc) = (side(a), side(b), side(c));
    // Exact zeros are rare; a product that underflows only sends the step the long way.
    if xa * xb * xc == 0.0 {
        return None;
    }
    // With xa > 0 the face opposite c is out (it needs d→a on σ's side): opposite b where
    // xc < 0, else opposite a; with xa < 0, opposite c where xb > 0, else opposite a.
    // Chosen by table rather than branch, the exit being as good as random to a predictor.
    let past_a = xa > 0.0;
    let opposite_b = past_a & (xc < 0.0);
    let opposite_c = !past_a & (xb > 0.0);
    Some(pick(opposite_b, opposite_c, ib, ic, ia))
}

/// Marks the tetrahedra of a ray's path that lie behind its point (on its extension).
pub const BEHIND: u32 = 1 << 31;
/// Marks an infinite tetrahedron a walk ended in (it left the hull), or, where the ray left
/// the hull at its point, those of the point's star: when the hull grows there, the walk
/// has further to go.
pub const HULL: u32 = 1 << 30;
/// The slot id of a path entry.
pub const SLOT: u32 = HULL - 1;

/// Records the infinite tetrahedra of `star` as where a walk from its point left the hull.
fn left_at_point(tets: &[Tet], star: &[u32], flag: u32, path: &mut Vec<u32>) {
    for &t in star {
        if tets[t as usize].is_infinite() {
            path.push(t | HULL | flag);
        }
    }
}

/// Where a walk along a ray begins.
#[derive(Clone, Copy)]
pub enum Start<'a> {
    /// At the ray's point, whose tetrahedra are these (its star).
    AtPoint(&'a [u32]),
    /// In tetrahedron `tet`, which the ray crosses, entering it from its neighbour `from`
    /// where that is known (so the walk leaves `tet` by the edge test, not face by face).
    In { tet: u32, from: Option<u32> },
}

/// Casts camera-to-point rays: "free" votes along each ray, softened within `sigma` of its
/// point, "occupied" votes for the tetrahedra on its extension up to `sigma` behind the
/// point. With `only`, votes go only to the slots it marks (the rest are already counted).
/// Each cast records the tetrahedra it met (behind ones marked [`BEHIND`]), so that an
/// update can walk again exactly the stretches that cross a re-triangulated region.
pub struct Caster<'a> {
    delaunay: &'a Delaunay3,
    sigma: f64,
    only: Option<&'a [bool]>,
    /// The largest extent of the points along an axis.
    extent: f64,
}

impl<'a> Caster<'a> {
    pub fn new(delaunay: &'a Delaunay3, sigma: f64, only: Option<&'a [bool]>) -> Self {
        let (min, max) = crate::bounds(delaunay.points());
        let extent = (0..3).map(|k| max[k] - min[k]).fold(0.0, f64::max);
        Caster {
            delaunay,
            sigma,
            only,
            extent,
        }
    }

    fn counts(&self, t: u32) -> bool {
        self.only.is_none_or(|marked| marked[t as usize])
    }

    /// The whole ray from the point at `vertex` (with tetrahedra `star`) to the camera at
    /// `centre` (in `centre_cell`): behind the point, then in front.
    #[allow(clippy::too_many_arguments)]
    pub fn cast(
        &self,
        star: &[u32],
        vertex: u32,
        centre: &[f64; 3],
        centre_cell: TargetCell,
        tally: &mut Tally,
        path: &mut Vec<u32>,
    ) {
        self.behind(star, vertex, centre, tally, path);
        self.front(
            Start::AtPoint(star),
            vertex,
            centre,
            centre_cell,
            tally,
            path,
        );
    }

    /// The stretch up to `sigma` behind the point, every tetrahedron of it recorded.
    pub fn behind(
        &self,
        star: &[u32],
        vertex: u32,
        centre: &[f64; 3],
        tally: &mut Tally,
        path: &mut Vec<u32>,
    ) {
        let (tets, points) = (self.delaunay.slots(), self.delaunay.points());
        let p = points[vertex as usize];
        let to_camera = [centre[0] - p[0], centre[1] - p[1], centre[2] - p[2]];
        let length = (to_camera[0].powi(2) + to_camera[1].powi(2) + to_camera[2].powi(2)).sqrt();
        if length == 0.0 {
            return;
        }
        let behind = [0, 1, 2].map(|k| p[k] - self.sigma * to_camera[k] / length);
        let Some(cone) = cone_containing(tets, points, star, vertex, &behind, self.extent) else {
            left_at_point(tets, star, BEHIND, path);
            return;
        };
        let vote = fixed(1.0);
        let cell = TargetCell::Unknown;
        walk_line(
            tets,
            points,
            vertex,
            cone,
            None,
            &behind,
            cell,
            0.0,
            self.extent,
            None,
            #[inline(always)]
            |met| match met {
                Met::Tet(t) => {
                    path.push(t | BEHIND);
                    if self.counts(t) {
                        let votes = &mut tally.near[t as usize][BEHIND_VOTE];
                        *votes = votes.saturating_add(vote);
                    }
                }
                Met::Hull(t) => path.push(t | HULL | BEHIND),
                Met::Facet(..) => {}
            },
        );
    }

    /// The ray in front of the point, from `start` to the camera at `centre` (in
    /// `centre_cell`). From [`Start::In`] it walks only while in the tetrahedra `only`
    /// marks, and records only those.
    #[allow(clippy::too_many_arguments)]
    pub fn front(
        &self,
        start: Start,
        vertex: u32,
        centre: &[f64; 3],
        centre_cell: TargetCell,
        tally: &mut Tally,
        path: &mut Vec<u32>,
    ) {
        let (tets, points) = (self.delaunay.slots(), self.delaunay.points());
        let first = match start {
            Start::AtPoint(star) => {
                let Some(cone) = cone_containing(tets, points, star, vertex, centre, self.extent)
                else {
                    left_at_point(tets, star, 0, path);
                    return;
                };
                cone
            }
            Start::In { tet, .. } => tet,
        };
        let entry = match start {
            Start::In {
                tet,
                from: Some(from),
            } => tets[tet as usize]
                .neighbours
                .iter()
                .position(|&n| n == from),
            _ => None,
        };
        let sigma = self.sigma;
        let near = FULL_VOTE_SIGMAS * sigma;
        walk_line(
            tets,
            points,
            vertex,
            first,
            entry,
            centre,
            centre_cell,
            near,
            self.extent,
            self.only,
            #[inline(always)]
            |met| match met {
                // Its free vote is the one of the facet it was entered by (see
                // `TetVotes::crossed`).
                Met::Tet(t) => {
                    if self.counts(t) {
                        path.push(t);
                    }
                }
                Met::Facet(t, face, at) => {
                    if self.counts(t) {
                        // Beyond `near` the weight is one exactly (`free_weight`).
                        if at >= near {
                            tally.whole_exits[t as usize][face] += 1;
                        } else {
                            let votes = &mut tally.near[t as usize][face];
                            *votes = votes.saturating_add(fixed(free_weight(at, sigma)));
                        }
                    }
                }
                // Like the tetrahedra, recorded only where counted: one outside the changed
                // region is in the path already.
                Met::Hull(t) => {
                    if self.counts(t) {
                        path.push(t | HULL);
                    }
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::rng::Pcg32;

    /// Four points in the unit cube.
    fn four_points(rng: &mut Pcg32) -> [[f64; 3]; 4] {
        [(); 4].map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
    }

    #[test]
    fn the_line_orientation_agrees_with_the_exact_one() {
        let mut rng = Pcg32::new(6, 6);
        for _ in 0..20_000 {
            let [p, target, x, off] = four_points(&mut rng);
            // y on the plane of p, target and x up to rounding, or anywhere.
            let (u, v) = (rng.range(-2.0, 2.0), rng.range(-2.0, 2.0));
            let on = [0, 1, 2].map(|k| p[k] + u * (target[k] - p[k]) + v * (x[k] - p[k]));
            for y in [off, on] {
                let extent = [p, x, y]
                    .iter()
                    .flat_map(|a| [p, x, y].map(|b| max_abs(&[0, 1, 2].map(|k| a[k] - b[k]))))
                    .fold(0.0, f64::max);
                let line = Line::new(&p, &target, extent);
                assert_eq!(
                    line.side(&x, &line.towards(&y)).signum(),
                    orient(&p, &target, &x, &y).signum()
                );
            }
        }
    }

    #[test]
    fn a_line_entering_a_tetrahedron_sees_its_entry_face_by_the_slot_parity() {
        let mut rng = Pcg32::new(3, 3);
        let points: Vec<[f64; 3]> = (0..200)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect();
        let delaunay = Delaunay3::new(&points).unwrap();
        let (tets, points) = (delaunay.slots(), delaunay.points());
        let mut checked = 0;
        for (_, tet) in delaunay.finite_tets() {
            let corner = |k: usize| points[tet.vertices[k] as usize];
            for (entry, others) in OTHER_SLOTS.iter().enumerate() {
                let [a, b, c] = others.map(corner);
                // From outside the entry face, through a point of it, into the tetrahedron.
                let (u, v) = (rng.uniform(), rng.uniform());
                let (u, v) = if u + v > 1.0 {
                    (1.0 - u, 1.0 - v)
                } else {
                    (u, v)
                };
                let on = [0, 1, 2].map(|k| a[k] + u * (b[k] - a[k]) + v * (c[k] - a[k]));
                let inside = [0, 1, 2]
                    .map(|k| (corner(0)[k] + corner(1)[k] + corner(2)[k] + corner(3)[k]) / 4.0);
                let p = [0, 1, 2].map(|k| on[k] - (inside[k] - on[k]));
                let target = [0, 1, 2].map(|k| on[k] + 2.0 * (inside[k] - on[k]));
                let side = orient(&p, &target, &a, &b);
                if side != 0.0 {
                    assert_eq!(
                        side.signum(),
                        entry_side(entry),
                        "{tet:?} entered by {entry}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000 && tets.len() > 500);
    }

    #[test]
    fn the_walk_around_a_point_finds_the_cone_the_ordered_search_does() {
        let mut rng = Pcg32::new(5, 3);
        // Random points, and a grid (co-planar and co-spherical sets): directions along
        // faces and edges, and hull points whose stars hold infinite tetrahedra.
        let mut points: Vec<[f64; 3]> = (0..300)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    points.push([2.0 + f64::from(i), f64::from(j), f64::from(k)]);
                }
            }
        }
        let delaunay = Delaunay3::new(&points).unwrap();
        let (tets, all) = (delaunay.slots(), delaunay.points());
        let extent = 7.0;
        let (mut found, mut none) = (0, 0);
        for (i, p) in points.iter().enumerate() {
            let vertex = delaunay.vertex_of_input()[i];
            let star = delaunay.star(vertex);
            let grid = [p[0].round(), p[1].round(), p[2].round()];
            let targets = [
                [
                    rng.range(-1.0, 8.0),
                    rng.range(-2.0, 6.0),
                    rng.range(-2.0, 6.0),
                ],
                [grid[0] + 1.0, grid[1], grid[2]],
                [grid[0] + 1.0, grid[1] + 1.0, grid[2] - 1.0],
                [p[0], p[1], p[2] - 0.5],
            ];
            for target in &targets {
                let walked = cone_containing(tets, all, &star, vertex, target, extent);
                let ordered = cone_containing_in_order(tets, all, &star, vertex, target);
                assert_eq!(walked, ordered, "point {i}, target {target:?}");
                if walked.is_some() {
                    found += 1;
                } else {
                    none += 1;
                }
            }
        }
        assert!(
            found > 1000 && none > 50,
            "{found} found, {none} outside the hull"
        );
    }

    #[test]
    fn cone_face_signs_match_the_tetrahedron_orientation() {
        let mut rng = Pcg32::new(9, 4);
        for _ in 0..200 {
            let corners = four_points(&mut rng);
            let points: Vec<[f64; 3]> = corners.to_vec();
            let positive = orient(&corners[0], &corners[1], &corners[2], &corners[3]) > 0.0;
            let tet = Tet {
                vertices: if positive { [0, 1, 2, 3] } else { [1, 0, 2, 3] },
                neighbours: [0; 4],
            };
            let target = [
                rng.range(-1.0, 2.0),
                rng.range(-1.0, 2.0),
                rng.range(-1.0, 2.0),
            ];
            for at in 0..4 {
                let p = &points[tet.vertices[at] as usize];
                let line = Line::new(p, &target, 4.0);
                let [ia, ib, ic] = OTHER_SLOTS[at];
                let corner = |k: usize| &points[tet.vertices[k] as usize];
                let sides = [
                    line.side(corner(ib), &line.towards(corner(ic))),
                    line.side(corner(ia), &line.towards(corner(ic))),
                    line.side(corner(ia), &line.towards(corner(ib))),
                ];
                for j in 0..3 {
                    let by_line = CONE_FACE_SIGN[at][j] * sides[j];
                    let by_tet = orient_with(&tet, &points, OTHER_SLOTS[at][j], &target);
                    assert_eq!(by_line.signum(), by_tet.signum(), "slot {at}, face {j}");
                }
            }
        }
    }

    #[test]
    fn a_ray_votes_exactly_the_tetrahedra_along_its_segment() {
        let mut rng = Pcg32::new(1, 1);
        let points: Vec<[f64; 3]> = (0..500)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect();
        let delaunay = Delaunay3::new(&points).unwrap();
        let tets = delaunay.slots();
        let contains = |t: usize, q: &[f64; 3]| {
            !tets[t].is_infinite()
                && delaunay.is_alive(t as u32)
                && (0..4).all(|f| orient_with(&tets[t], delaunay.points(), f, q) > 0.0)
        };
        for (i, &p) in points.iter().enumerate().take(20) {
            let vertex = delaunay.vertex_of_input()[i];
            let centre = [
                rng.range(-1.0, 2.0),
                rng.range(-1.0, 2.0),
                rng.range(-1.0, 2.0),
            ];
            let mut tally = Tally::new(tets.len());
            let star = delaunay.star(vertex);
            let cell = TargetCell::locate(&delaunay, 0, &centre);
            let caster = Caster::new(&delaunay, 1e-12, None);
            let mut path = Vec::new();
            caster.cast(&star, vertex, &centre, cell, &mut tally, &mut path);
            let mut votes = Votes::new(tets.len());
            votes.add(&tally);
            votes.derive_crossed(&delaunay);
            let in_front: Vec<usize> = path
                .iter()
                .filter(|t| *t & (BEHIND | HULL) == 0)
                .map(|t| *t as usize)
                .collect();
            let crossed: Vec<usize> = (0..tets.len())
                .filter(|&t| votes.tets[t].crossed > 0)
                .collect();
            let mut along = Vec::new();
            for s in 1..4000 {
                let u = f64::from(s) / 4000.0;
                let q = [0, 1, 2].map(|k| p[k] + u * (centre[k] - p[k]));
                if let Some(t) = (0..tets.len()).find(|&t| contains(t, &q)) {
                    if !along.contains(&t) {
                        along.push(t);
                    }
                }
            }
            along.sort_unstable();
            // The first tetrahedron, at the point, is within sigma and gets no free vote.
            let missed: Vec<&usize> = along.iter().filter(|t| !crossed.contains(t)).collect();
            assert!(
                missed.len() <= 1 && missed.iter().all(|&&t| tets[t].vertices.contains(&vertex)),
                "ray {i}: tetrahedra {missed:?} on the segment not voted; voted {crossed:?}"
            );
            assert!(
                crossed.len() <= along.len() + 2,
                "ray {i}: voted {crossed:?}, along {along:?}"
            );
            // The recorded path is the voted tetrahedra (and the one at the point), in order.
            assert!(crossed.iter().all(|t| in_front.contains(t)));
            assert!(in_front.len() <= crossed.len() + 1);
            assert!(in_front
                .windows(2)
                .all(|w| tets[w[0]].neighbours.contains(&(w[1] as u32))));
            // With sigma this small every vote past the point is whole: one for each
            // tetrahedron entered (derived from the exits), one exit from each one left.
            let whole = VOTE_UNIT as u64;
            for w in in_front.windows(2) {
                assert_eq!(
                    votes.tets[w[1]].crossed, whole,
                    "ray {i}: entering {}",
                    w[1]
                );
                let face = tets[w[0]]
                    .neighbours
                    .iter()
                    .position(|&n| n as usize == w[1]);
                let left = face.map(|f| votes.tets[w[0]].exits[f]);
                assert_eq!(left, Some(whole), "ray {i}: leaving {}", w[0]);
            }
            let exits: u64 = votes.tets.iter().flat_map(|v| v.exits).sum();
            // A ray leaving the hull at its point walks nothing and votes nothing.
            let hull_exit = path.iter().any(|t| *t & (HULL | BEHIND) == HULL);
            let left_count = match in_front.len() {
                0 => 0,
                walked => walked - 1 + usize::from(hull_exit),
            };
            assert_eq!(exits, whole * left_count as u64, "ray {i}: exits");
        }
    }
}
