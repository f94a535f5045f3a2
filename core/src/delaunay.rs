//! 3D Delaunay tetrahedralisation by incremental Bowyer–Watson insertion: exact orientation
//! and in-sphere predicates (Shewchuk's, from `robust`), a visibility walk to locate each
//! point, points inserted in Morton order, and an infinite vertex that closes the convex
//! hull so that every facet has two tetrahedra. Points can be added to an existing
//! triangulation. Duplicates map to the vertex already there.
use robust::{insphere, orient3d, Coord3D};

/// The vertex at infinity, shared by every tetrahedron on the hull.
pub const INFINITE: u32 = u32::MAX;
const NONE: u32 = u32::MAX;

/// A tetrahedron: its vertices (positively oriented: `orient3d(v0, v1, v2, v3) > 0` with
/// Shewchuk's sign), and the neighbour across the face opposite each vertex.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tet {
    pub vertices: [u32; 4],
    pub neighbours: [u32; 4],
}

impl Tet {
    #[inline]
    pub fn is_infinite(&self) -> bool {
        self.vertices.contains(&INFINITE)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DelaunayError {
    #[error("Delaunay: needs at least 4 distinct points, got {0}")]
    TooFew(usize),
    #[error("Delaunay: point {index} is not finite: {point:?}")]
    NotFinite { index: usize, point: [f64; 3] },
    #[error("Delaunay: all points lie on one {0}; a volume needs points off it")]
    Degenerate(&'static str),
}

pub struct Delaunay3 {
    points: Vec<[f64; 3]>,
    tets: Vec<Tet>,
    alive: Vec<bool>,
    free: Vec<u32>,
    hint: u32,
    /// Per tetrahedron, the insertion that last put it in a cavity.
    mark: Vec<u64>,
    stamp: u64,
    /// Per input point given to `new` or `insert`, the vertex it became.
    vertex_of_input: Vec<u32>,
    /// Per vertex, one tetrahedron that has it as a corner.
    vertex_tet: Vec<u32>,
    journal: Option<Journal>,
    /// Scratch for `link_around` and the cavity, kept to spare allocations per insertion.
    open_faces: OpenFaces,
    cavity: Vec<u32>,
    boundary: Vec<(u32, usize)>,
    created: Vec<u32>,
}

/// The tetrahedra an insertion destroyed and made, in slot ids; a slot can be in both when
/// it was freed and reused.
#[derive(Clone, Debug, Default)]
pub struct Journal {
    pub destroyed: Vec<u32>,
    pub created: Vec<u32>,
}

fn coord(p: &[f64; 3]) -> Coord3D<f64> {
    Coord3D {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

/// Shewchuk's exact orientation: positive when `d` lies below the plane of a, b, c (a, b, c
/// counterclockwise seen from above).
pub fn orient(a: &[f64; 3], b: &[f64; 3], c: &[f64; 3], d: &[f64; 3]) -> f64 {
    orient3d(coord(a), coord(b), coord(c), coord(d))
}

/// Shewchuk's orient3d, det[a−d, b−d, c−d], in plain floating point when its magnitude is
/// clear of the rounding error (the bound of his static filter), exactly otherwise.
#[inline(always)]
pub fn fast_orient(a: &[f64; 3], b: &[f64; 3], c: &[f64; 3], d: &[f64; 3]) -> f64 {
    let (ax, ay, az) = (a[0] - d[0], a[1] - d[1], a[2] - d[2]);
    let (bx, by, bz) = (b[0] - d[0], b[1] - d[1], b[2] - d[2]);
    let (cx, cy, cz) = (c[0] - d[0], c[1] - d[1], c[2] - d[2]);
    let (bxcy, cxby) = (bx * cy, cx * by);
    let (cxay, axcy) = (cx * ay, ax * cy);
    let (axby, bxay) = (ax * by, bx * ay);
    let det = az * (bxcy - cxby) + bz * (cxay - axcy) + cz * (axby - bxay);
    let permanent = (bxcy.abs() + cxby.abs()) * az.abs()
        + (cxay.abs() + axcy.abs()) * bz.abs()
        + (axby.abs() + bxay.abs()) * cz.abs();
    // Shewchuk's o3derrboundA = (7 + 56ε)ε with ε = 2⁻⁵³.
    const ERROR_BOUND: f64 = 7.771561172376103e-16;
    if det.abs() > ERROR_BOUND * permanent {
        det
    } else {
        orient(a, b, c, d)
    }
}

/// Shewchuk's insphere in plain floating point when its magnitude clears his static error
/// bound, exactly otherwise (positive when `e` is inside the sphere through a, b, c, d,
/// those positively oriented).
fn fast_insphere(
    a: Coord3D<f64>,
    b: Coord3D<f64>,
    c: Coord3D<f64>,
    d: Coord3D<f64>,
    e: Coord3D<f64>,
) -> f64 {
    let (aex, aey, aez) = (a.x - e.x, a.y - e.y, a.z - e.z);
    let (bex, bey, bez) = (b.x - e.x, b.y - e.y, b.z - e.z);
    let (cex, cey, cez) = (c.x - e.x, c.y - e.y, c.z - e.z);
    let (dex, dey, dez) = (d.x - e.x, d.y - e.y, d.z - e.z);
    let (aexbey, bexaey) = (aex * bey, bex * aey);
    let ab = aexbey - bexaey;
    let (bexcey, cexbey) = (bex * cey, cex * bey);
    let bc = bexcey - cexbey;
    let (cexdey, dexcey) = (cex * dey, dex * cey);
    let cd = cexdey - dexcey;
    let (dexaey, aexdey) = (dex * aey, aex * dey);
    let da = dexaey - aexdey;
    let (aexcey, cexaey) = (aex * cey, cex * aey);
    let ac = aexcey - cexaey;
    let (bexdey, dexbey) = (bex * dey, dex * bey);
    let bd = bexdey - dexbey;
    let abc = aez * bc - bez * ac + cez * ab;
    let bcd = bez * cd - cez * bd + dez * bc;
    let cda = cez * da + dez * ac + aez * cd;
    let dab = dez * ab + aez * bd + bez * da;
    let alift = aex * aex + aey * aey + aez * aez;
    let blift = bex * bex + bey * bey + bez * bez;
    let clift = cex * cex + cey * cey + cez * cez;
    let dlift = dex * dex + dey * dey + dez * dez;
    let det = (dlift * abc - clift * dab) + (blift * cda - alift * bcd);
    let (aezp, bezp, cezp, dezp) = (aez.abs(), bez.abs(), cez.abs(), dez.abs());
    let permanent = ((cexdey.abs() + dexcey.abs()) * bezp
        + (dexbey.abs() + bexdey.abs()) * cezp
        + (bexcey.abs() + cexbey.abs()) * dezp)
        * alift
        + ((dexaey.abs() + aexdey.abs()) * cezp
            + (aexcey.abs() + cexaey.abs()) * dezp
            + (cexdey.abs() + dexcey.abs()) * aezp)
            * blift
        + ((aexbey.abs() + bexaey.abs()) * dezp
            + (bexdey.abs() + dexbey.abs()) * aezp
            + (dexaey.abs() + aexdey.abs()) * bezp)
            * clift
        + ((bexcey.abs() + cexbey.abs()) * aezp
            + (cexaey.abs() + aexcey.abs()) * bezp
            + (aexbey.abs() + bexaey.abs()) * cezp)
            * dlift;
    // Shewchuk's isperrboundA = (16 + 224ε)ε with ε = 2⁻⁵³.
    const ERROR_BOUND: f64 = 1.7763568394002532e-15;
    if det.abs() > ERROR_BOUND * permanent {
        det
    } else {
        insphere(a, b, c, d, e)
    }
}

/// Per pair of distinct slots (k, f), the other two slots, in order.
const EDGE_BESIDE: [[[usize; 2]; 4]; 4] = {
    let mut table = [[[0; 2]; 4]; 4];
    let mut k = 0;
    while k < 4 {
        let mut f = 0;
        while f < 4 {
            let mut n = 0;
            let mut s = 0;
            while s < 4 {
                if s != k && s != f && n < 2 {
                    table[k][f][n] = s;
                    n += 1;
                }
                s += 1;
            }
            f += 1;
        }
        k += 1;
    }
    table
};

/// The faces around a new vertex still waiting for the face they share an edge with: an
/// open-addressing table keyed by that edge. Its entries count only under the current
/// stamp, so it is never cleared between insertions (sorting the faces to pair them cost
/// about a quarter of an insertion).
#[derive(Default)]
struct OpenFaces {
    /// (stamp, edge key, tetrahedron, face) per slot; a power of two of them.
    slots: Vec<(u32, u64, u32, u8)>,
    stamp: u32,
}

impl OpenFaces {
    /// Starts a round of at most `faces` faces.
    fn start(&mut self, faces: usize) {
        let wanted = (faces * 2).next_power_of_two().max(64);
        if self.slots.len() < wanted {
            self.slots = vec![(0, 0, 0, 0); wanted];
            self.stamp = 0;
        }
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            self.slots.fill((0, 0, 0, 0));
            self.stamp = 1;
        }
    }

    /// The face waiting with `key`, if one is; otherwise `tet`'s `face` waits.
    fn pair(&mut self, key: u64, tet: u32, face: u8) -> Option<(u32, u8)> {
        let mask = self.slots.len() - 1;
        let bits = self.slots.len().trailing_zeros();
        let mut i = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - bits)) as usize;
        loop {
            let slot = &mut self.slots[i];
            if slot.0 != self.stamp {
                *slot = (self.stamp, key, tet, face);
                return None;
            }
            if slot.1 == key {
                // Each edge is shared by two faces, so no third comes for this slot; it stays
                // taken, as emptying it would cut the probe sequences that pass it.
                return Some((slot.2, slot.3));
            }
            i = (i + 1) & mask;
        }
    }
}

/// Morton (Z-order) keys on a 21-bit grid over the bounding box: nearby points get nearby
/// keys, so each walk starts close to where it ends.
fn morton_order(points: &[[f64; 3]]) -> Vec<usize> {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let spread = |v: u64| {
        let mut x = v & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f00000000ffff;
        x = (x | (x << 16)) & 0x1f0000ff0000ff;
        x = (x | (x << 8)) & 0x100f00f00f00f00f;
        x = (x | (x << 4)) & 0x10c30c30c30c30c3;
        (x | (x << 2)) & 0x1249249249249249
    };
    let key = |p: &[f64; 3]| {
        let cell = |k: usize| {
            let extent = (max[k] - min[k]).max(1e-300);
            (((p[k] - min[k]) / extent) * 2097151.0) as u64
        };
        spread(cell(0)) | (spread(cell(1)) << 1) | (spread(cell(2)) << 2)
    };
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_unstable_by_key(|&i| (key(&points[i]), i));
    order
}

/// The first point with a NaN or infinite coordinate, as an error.
fn check_finite(points: &[[f64; 3]]) -> Result<(), DelaunayError> {
    match points
        .iter()
        .enumerate()
        .find(|(_, p)| !p.iter().all(|v| v.is_finite()))
    {
        Some((index, point)) => Err(DelaunayError::NotFinite {
            index,
            point: *point,
        }),
        None => Ok(()),
    }
}

impl Delaunay3 {
    /// Triangulates the points (at least 4, not all on a plane).
    pub fn new(points: &[[f64; 3]]) -> Result<Self, DelaunayError> {
        check_finite(points)?;
        let order = morton_order(points);
        // The first tetrahedron: four points of the order spanning a volume.
        let first = order[..].first().copied().ok_or(DelaunayError::TooFew(0))?;
        let a = points[first];
        let find = |start: usize, test: &dyn Fn(&[f64; 3]) -> bool| {
            order[start..]
                .iter()
                .position(|&i| test(&points[i]))
                .map(|k| k + start)
        };
        let distinct = points.iter().any(|p| *p != a);
        let Some(ib) = find(1, &|p: &[f64; 3]| *p != a) else {
            return Err(DelaunayError::TooFew(usize::from(distinct) + 1));
        };
        let b = points[order[ib]];
        let collinear = |p: &[f64; 3]| {
            let (u, v) = (
                [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                [p[0] - a[0], p[1] - a[1], p[2] - a[2]],
            );
            let cross = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            // Exact enough for a seed choice: a wrong "not collinear" is caught by orient3d below.
            cross.iter().all(|c| *c == 0.0)
        };
        let Some(ic) = find(ib + 1, &|p: &[f64; 3]| !collinear(p)) else {
            return Err(if points.len() < 4 {
                DelaunayError::TooFew(points.len())
            } else {
                DelaunayError::Degenerate("line")
            });
        };
        let c = points[order[ic]];
        let Some(id) = find(ic + 1, &|p: &[f64; 3]| orient(&a, &b, &c, p) != 0.0) else {
            return Err(if points.len() < 4 {
                DelaunayError::TooFew(points.len())
            } else {
                DelaunayError::Degenerate("plane")
            });
        };
        let d = points[order[id]];
        let mut triangulation = Delaunay3 {
            points: vec![a, b, c, d],
            tets: Vec::new(),
            alive: Vec::new(),
            free: Vec::new(),
            hint: 0,
            mark: Vec::new(),
            stamp: 0,
            vertex_of_input: vec![NONE; points.len()],
            vertex_tet: vec![0; 4],
            journal: None,
            open_faces: OpenFaces::default(),
            cavity: Vec::new(),
            boundary: Vec::new(),
            created: Vec::new(),
        };
        triangulation.seed();
        let seeds = [order[0], order[ib], order[ic], order[id]];
        for (v, &input) in seeds.iter().enumerate() {
            triangulation.vertex_of_input[input] = v as u32;
        }
        for &i in &order {
            if triangulation.vertex_of_input[i] == NONE {
                let v = triangulation.insert_point(points[i]);
                triangulation.vertex_of_input[i] = v;
            }
        }
        Ok(triangulation)
    }

    /// Builds the first tetrahedron from vertices 0..4 and its four infinite neighbours.
    fn seed(&mut self) {
        let mut v = [0u32, 1, 2, 3];
        if orient(
            &self.points[0],
            &self.points[1],
            &self.points[2],
            &self.points[3],
        ) < 0.0
        {
            v.swap(0, 1);
        }
        self.tets.push(Tet {
            vertices: v,
            neighbours: [1, 2, 3, 4],
        });
        self.alive.push(true);
        self.mark.push(0);
        for i in 0..4 {
            // Across face i: v[i] replaced by infinity, two others swapped to flip orientation.
            let mut vertices = v;
            vertices[i] = INFINITE;
            let (j, k) = ((i + 1) % 4, (i + 2) % 4);
            vertices.swap(j, k);
            let mut neighbours = [NONE; 4];
            neighbours[i] = 0;
            self.tets.push(Tet {
                vertices,
                neighbours,
            });
            self.alive.push(true);
            self.mark.push(0);
        }
        // The four hull tetrahedra meet each other across faces through the infinite vertex.
        self.link_around(INFINITE, &[1, 2, 3, 4]);
        self.vertex_tet = vec![0; 4];
    }

    /// Connects the faces the given tetrahedra share among themselves: open faces are
    /// keyed by their sorted vertices, sorted, and paired.
    fn point(&self, v: u32) -> Option<&[f64; 3]> {
        (v != INFINITE).then(|| &self.points[v as usize])
    }

    /// orient3d of tet `t` with vertex `slot` replaced by `p` (the infinite vertex too).
    fn orient_with(&self, t: &Tet, slot: usize, p: &[f64; 3]) -> f64 {
        let at = |k: usize| {
            if k == slot {
                *p
            } else {
                self.points[t.vertices[k] as usize]
            }
        };
        fast_orient(&at(0), &at(1), &at(2), &at(3))
    }

    fn in_conflict(&self, t: u32, p: &[f64; 3]) -> bool {
        let tet = &self.tets[t as usize];
        match tet.vertices.iter().position(|&v| v == INFINITE) {
            None => {
                let q = |k: usize| coord(&self.points[tet.vertices[k] as usize]);
                fast_insphere(q(0), q(1), q(2), q(3), coord(p)) > 0.0
            }
            Some(slot) => {
                let side = self.orient_with(tet, slot, p);
                // On the hull facet's plane: in conflict where it is inside the facet's
                // circle, which is where the finite tetrahedron behind it is in conflict.
                side > 0.0 || (side == 0.0 && self.in_conflict(tet.neighbours[slot], p))
            }
        }
    }

    /// A tetrahedron containing `p`, or an infinite one whose hull facet sees it.
    fn locate(&self, p: &[f64; 3]) -> u32 {
        self.locate_from(self.hint, p)
    }

    /// The tetrahedron holding `p` (an infinite one when `p` is outside the hull), found by
    /// a visibility walk from `hint`.
    pub fn locate_from(&self, hint: u32, p: &[f64; 3]) -> u32 {
        let mut t = hint;
        if !self.alive[t as usize] {
            t = self.alive.iter().position(|a| *a).unwrap_or(0) as u32;
        }
        if let Some(slot) = self.tets[t as usize]
            .vertices
            .iter()
            .position(|&v| v == INFINITE)
        {
            t = self.tets[t as usize].neighbours[slot];
        }
        let mut turn = 0usize;
        'walk: loop {
            let tet = self.tets[t as usize];
            if tet.is_infinite() {
                return t;
            }
            for k in 0..4 {
                let face = (k + turn) % 4;
                if self.orient_with(&tet, face, p) < 0.0 {
                    t = tet.neighbours[face];
                    turn += 1;
                    continue 'walk;
                }
            }
            return t;
        }
    }

    fn insert_point(&mut self, p: [f64; 3]) -> u32 {
        let start = self.locate(&p);
        for &v in &self.tets[start as usize].vertices {
            if self.point(v) == Some(&p) {
                return v;
            }
        }
        // The cavity: every tetrahedron whose circumsphere holds p, grown from where it is.
        self.stamp += 1;
        let stamp = self.stamp;
        let mut cavity = std::mem::take(&mut self.cavity);
        cavity.clear();
        cavity.push(start);
        self.mark[start as usize] = stamp;
        let mut boundary = std::mem::take(&mut self.boundary);
        boundary.clear();
        let mut k = 0;
        while k < cavity.len() {
            let t = cavity[k];
            k += 1;
            for face in 0..4 {
                let n = self.tets[t as usize].neighbours[face];
                if self.mark[n as usize] == stamp {
                    continue;
                }
                if self.in_conflict(n, &p) {
                    self.mark[n as usize] = stamp;
                    cavity.push(n);
                } else {
                    boundary.push((t, face));
                }
            }
        }
        // Duplicates that the walk did not end beside are found here, on a cavity vertex.
        for &t in &cavity {
            for &v in &self.tets[t as usize].vertices {
                if self.point(v) == Some(&p) {
                    self.cavity = cavity;
                    self.boundary = boundary;
                    return v;
                }
            }
        }
        let vertex = self.points.len() as u32;
        self.points.push(p);
        self.vertex_tet.push(start);
        let mut created = std::mem::take(&mut self.created);
        created.clear();
        for &(t, face) in &boundary {
            let old = self.tets[t as usize];
            let mut vertices = old.vertices;
            vertices[face] = vertex;
            let mut neighbours = [NONE; 4];
            let outside = old.neighbours[face];
            neighbours[face] = outside;
            let id = self.allocate(Tet {
                vertices,
                neighbours,
            });
            let back = self.tets[outside as usize]
                .neighbours
                .iter()
                .position(|&n| n == t)
                .unwrap_or(0);
            self.tets[outside as usize].neighbours[back] = id;
            created.push(id);
        }
        for &t in &cavity {
            self.alive[t as usize] = false;
            self.free.push(t);
        }
        if let Some(journal) = &mut self.journal {
            journal.destroyed.extend(&cavity);
        }
        self.link_around(vertex, &created);
        self.hint = created
            .iter()
            .copied()
            .find(|&t| !self.tets[t as usize].is_infinite())
            .unwrap_or(created[0]);
        self.cavity = cavity;
        self.boundary = boundary;
        self.created = created;
        vertex
    }

    /// Links the faces between the tetrahedra made around `vertex` (a new one, or the
    /// infinite one at the seed): each such face holds the vertex and one edge of the
    /// cavity's boundary, by which they pair up.
    fn link_around(&mut self, vertex: u32, created: &[u32]) {
        let mut open = std::mem::take(&mut self.open_faces);
        open.start(created.len() * 3);
        for &t in created {
            let tet = self.tets[t as usize];
            let Some(at) = tet.vertices.iter().position(|&v| v == vertex) else {
                continue;
            };
            for (face, &[i, j]) in EDGE_BESIDE[at].iter().enumerate() {
                if face == at {
                    continue;
                }
                // The face opposite `face` holds the vertex and the edge of the other two.
                let (a, b) = (tet.vertices[i], tet.vertices[j]);
                let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
                if let Some((other, other_face)) = open.pair(key, t, face as u8) {
                    self.tets[t as usize].neighbours[face] = other;
                    self.tets[other as usize].neighbours[other_face as usize] = t;
                }
            }
        }
        self.open_faces = open;
    }

    fn allocate(&mut self, tet: Tet) -> u32 {
        // Slots freed by earlier insertions are reused; this insertion's cavity is released
        // only after its new tetrahedra exist.
        let id = if let Some(id) = self.free.pop() {
            self.tets[id as usize] = tet;
            self.alive[id as usize] = true;
            id
        } else {
            self.tets.push(tet);
            self.alive.push(true);
            self.mark.push(0);
            (self.tets.len() - 1) as u32
        };
        for &v in &tet.vertices {
            if v != INFINITE {
                self.vertex_tet[v as usize] = id;
            }
        }
        if let Some(journal) = &mut self.journal {
            journal.created.push(id);
        }
        id
    }

    /// Adds points to the triangulation (incremental update); returns their vertices.
    pub fn insert(&mut self, points: &[[f64; 3]]) -> Result<Vec<u32>, DelaunayError> {
        check_finite(points)?;
        let mut vertices = vec![NONE; points.len()];
        for i in morton_order(points) {
            vertices[i] = self.insert_point(points[i]);
        }
        self.vertex_of_input.extend(&vertices);
        Ok(vertices)
    }

    /// Starts recording which tetrahedra insertions destroy and make.
    pub fn start_journal(&mut self) {
        self.journal = Some(Journal::default());
    }

    /// The record since `start_journal`, which it ends.
    pub fn take_journal(&mut self) -> Journal {
        self.journal.take().unwrap_or_default()
    }

    /// Every slot, dead ones included: ids stay valid until `compact`.
    pub fn slots(&self) -> &[Tet] {
        &self.tets
    }

    pub fn is_alive(&self, id: u32) -> bool {
        self.alive[id as usize]
    }

    /// The tetrahedra (infinite ones included) with `vertex` as a corner, in a fixed order.
    pub fn star(&self, vertex: u32) -> Vec<u32> {
        let start = self.vertex_tet[vertex as usize];
        let mut star = vec![start];
        let mut k = 0;
        while k < star.len() {
            let tet = self.tets[star[k] as usize];
            k += 1;
            for face in 0..4 {
                if tet.vertices[face] == vertex {
                    continue;
                }
                let n = tet.neighbours[face];
                if !star.contains(&n) {
                    star.push(n);
                }
            }
        }
        star
    }

    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The vertex each input point became (duplicates share one).
    pub fn vertex_of_input(&self) -> &[u32] {
        &self.vertex_of_input
    }

    /// Live tetrahedra (finite and infinite) with their ids.
    pub fn tets(&self) -> impl Iterator<Item = (u32, &Tet)> {
        self.tets
            .iter()
            .enumerate()
            .filter(|(i, _)| self.alive[*i])
            .map(|(i, t)| (i as u32, t))
    }

    pub fn tet(&self, id: u32) -> &Tet {
        &self.tets[id as usize]
    }

    pub fn finite_tets(&self) -> impl Iterator<Item = (u32, &Tet)> {
        self.tets().filter(|(_, t)| !t.is_infinite())
    }

    /// Drops freed slots so ids are dense again; returns the old-to-new id map.
    pub fn compact(&mut self) -> Vec<u32> {
        let order: Vec<u32> = (0..self.tets.len() as u32)
            .filter(|&t| self.alive[t as usize])
            .collect();
        self.renumber(&order)
    }

    /// Drops freed slots and orders the rest by their lowest finite vertex, which is their
    /// place along the Morton curve the points were inserted on: a walk from a tetrahedron
    /// to its neighbours then stays within nearby memory. Returns the old-to-new id map.
    pub fn sort_spatially(&mut self) -> Vec<u32> {
        let mut order: Vec<u32> = (0..self.tets.len() as u32)
            .filter(|&t| self.alive[t as usize])
            .collect();
        let lowest = |t: u32| {
            self.tets[t as usize]
                .vertices
                .iter()
                .copied()
                .min()
                .unwrap_or(0)
        };
        order.sort_unstable_by_key(|&t| (lowest(t), t));
        self.renumber(&order)
    }

    /// Keeps the slots of `order` (every live one, each once), in that order.
    fn renumber(&mut self, order: &[u32]) -> Vec<u32> {
        let mut map = vec![NONE; self.tets.len()];
        for (new, &old) in order.iter().enumerate() {
            map[old as usize] = new as u32;
        }
        let tets: Vec<Tet> = order
            .iter()
            .map(|&old| {
                let t = &self.tets[old as usize];
                Tet {
                    vertices: t.vertices,
                    neighbours: t.neighbours.map(|n| map[n as usize]),
                }
            })
            .collect();
        for t in &mut self.vertex_tet {
            *t = map[*t as usize];
        }
        self.alive = vec![true; tets.len()];
        self.mark = vec![0; tets.len()];
        self.tets = tets;
        self.free.clear();
        self.hint = map
            .get(self.hint as usize)
            .copied()
            .filter(|&m| m != NONE)
            .unwrap_or(0);
        map
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filtered_orientation_agrees_with_the_exact_one() {
        let mut rng = Pcg32::new(5, 5);
        for _ in 0..20_000 {
            let [a, b, c, off_plane] =
                [(); 4].map(|_| [rng.uniform(), rng.uniform(), rng.uniform()]);
            // Near-degenerate too: d on the plane of a, b, c up to rounding.
            let (u, v) = (rng.uniform(), rng.uniform());
            let on_plane = [0, 1, 2].map(|k| a[k] + u * (b[k] - a[k]) + v * (c[k] - a[k]));
            for d in [off_plane, on_plane] {
                assert_eq!(
                    fast_orient(&a, &b, &c, &d).signum(),
                    orient(&a, &b, &c, &d).signum()
                );
            }
        }
    }

    #[test]
    fn the_filtered_insphere_agrees_with_the_exact_one() {
        let mut rng = crate::rng::Pcg32::new(4, 4);
        let c = |p: [f64; 3]| coord(&p);
        for _ in 0..20_000 {
            let mut q = [[0.0; 3]; 5];
            for p in &mut q {
                *p = [rng.uniform(), rng.uniform(), rng.uniform()];
            }
            // And a fifth point on the unit sphere with four others: co-spherical up to rounding.
            let angle = |rng: &mut crate::rng::Pcg32| {
                let (z, a) = (rng.range(-1.0, 1.0), rng.range(0.0, std::f64::consts::TAU));
                let r = (1.0f64 - z * z).sqrt();
                [r * a.cos(), r * a.sin(), z]
            };
            let sphere: Vec<[f64; 3]> = (0..5).map(|_| angle(&mut rng)).collect();
            for p in [q.to_vec(), sphere] {
                let exact = insphere(c(p[0]), c(p[1]), c(p[2]), c(p[3]), c(p[4]));
                let fast = fast_insphere(c(p[0]), c(p[1]), c(p[2]), c(p[3]), c(p[4]));
                assert_eq!(fast.signum(), exact.signum(), "{p:?}");
            }
        }
    }
    use crate::rng::Pcg32;

    fn check(triangulation: &Delaunay3) {
        let points = triangulation.points();
        for (id, tet) in triangulation.tets() {
            for face in 0..4 {
                let n = tet.neighbours[face];
                assert!(
                    triangulation.alive[n as usize],
                    "tet {id} points to a dead neighbour"
                );
                assert!(
                    triangulation.tet(n).neighbours.contains(&id),
                    "neighbours of {id} are not mutual"
                );
            }
            if tet.is_infinite() {
                continue;
            }
            let q = |k: usize| points[tet.vertices[k] as usize];
            assert!(
                orient(&q(0), &q(1), &q(2), &q(3)) > 0.0,
                "tet {id} is flat or inverted"
            );
            for (i, p) in points.iter().enumerate() {
                if tet.vertices.contains(&(i as u32)) {
                    continue;
                }
                let inside = insphere(
                    coord(&q(0)),
                    coord(&q(1)),
                    coord(&q(2)),
                    coord(&q(3)),
                    coord(p),
                );
                assert!(
                    inside <= 0.0,
                    "point {i} lies inside the circumsphere of tet {id}"
                );
            }
        }
    }

    fn random(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = Pcg32::new(seed, 9);
        (0..n)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect()
    }

    #[test]
    fn random_points_give_an_empty_sphere_triangulation() {
        let points = random(300, 1);
        let triangulation = Delaunay3::new(&points).unwrap();
        check(&triangulation);
        assert_eq!(triangulation.points().len(), 300);
    }

    #[test]
    fn grid_points_are_cospherical_and_still_valid() {
        let mut points = Vec::new();
        for x in 0..5 {
            for y in 0..5 {
                for z in 0..5 {
                    points.push([f64::from(x), f64::from(y), f64::from(z)]);
                }
            }
        }
        let triangulation = Delaunay3::new(&points).unwrap();
        check(&triangulation);
        // The cube's volume, 4³, is filled exactly.
        let volume: f64 = triangulation
            .finite_tets()
            .map(|(_, t)| {
                let p = |k: usize| triangulation.points()[t.vertices[k] as usize];
                orient(&p(0), &p(1), &p(2), &p(3)) / 6.0
            })
            .sum();
        assert!((volume - 64.0).abs() < 1e-9, "{volume}");
    }

    #[test]
    fn duplicates_share_a_vertex_and_inserting_more_keeps_it_delaunay() {
        let mut points = random(100, 2);
        points.push(points[10]);
        points.push(points[10]);
        let mut triangulation = Delaunay3::new(&points).unwrap();
        assert_eq!(triangulation.points().len(), 100);
        let map = triangulation.vertex_of_input();
        assert_eq!(map[100], map[10]);
        assert_eq!(map[101], map[10]);
        let more = random(50, 3);
        let vertices = triangulation.insert(&more).unwrap();
        assert_eq!(vertices.len(), 50);
        check(&triangulation);
        let before = triangulation.tets().count();
        triangulation.compact();
        assert_eq!(triangulation.tets().count(), before);
        check(&triangulation);
    }

    #[test]
    fn sorting_the_slots_spatially_keeps_the_triangulation() {
        let mut triangulation = Delaunay3::new(&random(300, 6)).unwrap();
        triangulation.insert(&random(100, 7)).unwrap();
        let before: Vec<Tet> = triangulation.tets().map(|(_, t)| *t).collect();
        let map = triangulation.sort_spatially();
        check(&triangulation);
        let after = triangulation.slots();
        assert_eq!(after.len(), before.len());
        let lowest = |t: &Tet| t.vertices.iter().copied().min();
        assert!(after.windows(2).all(|w| lowest(&w[0]) <= lowest(&w[1])));
        // Every live tetrahedron kept its corners under its new id.
        let live: Vec<usize> = (0..map.len()).filter(|&t| map[t] != NONE).collect();
        assert_eq!(live.len(), before.len());
        for (old, tet) in live.iter().zip(&before) {
            assert_eq!(after[map[*old] as usize].vertices, tet.vertices);
        }
        // Insertion still works from the renumbered slots.
        triangulation.insert(&random(50, 8)).unwrap();
        check(&triangulation);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        assert_eq!(
            Delaunay3::new(&random(3, 4)).err(),
            Some(DelaunayError::TooFew(3))
        );
        let plane: Vec<[f64; 3]> = random(20, 5)
            .into_iter()
            .map(|[x, y, _]| [x, y, 0.5])
            .collect();
        assert_eq!(
            Delaunay3::new(&plane).err(),
            Some(DelaunayError::Degenerate("plane"))
        );
        let line: Vec<[f64; 3]> = (0..10).map(|i| [f64::from(i), 0.0, 0.0]).collect();
        assert_eq!(
            Delaunay3::new(&line).err(),
            Some(DelaunayError::Degenerate("line"))
        );
        assert_eq!(
            Delaunay3::new(&[[0.0; 3]; 10]).err(),
            Some(DelaunayError::TooFew(1))
        );
        let mut nan = random(10, 6);
        nan[4][1] = f64::NAN;
        assert!(matches!(
            Delaunay3::new(&nan),
            Err(DelaunayError::NotFinite { index: 4, .. })
        ));
    }

    #[test]
    fn points_on_a_sphere_and_on_the_hull_planes() {
        let mut rng = Pcg32::new(7, 7);
        let mut points: Vec<[f64; 3]> = (0..200)
            .map(|_| {
                let (z, a) = (rng.range(-1.0, 1.0), rng.range(0.0, std::f64::consts::TAU));
                let r = (1.0f64 - z * z).sqrt();
                [r * a.cos(), r * a.sin(), z]
            })
            .collect();
        // Points exactly on the faces of a box around it, coplanar with hull facets.
        for i in 0..30 {
            let t = f64::from(i) / 30.0;
            points.push([2.0, t * 2.0 - 1.0, 0.3]);
            points.push([2.0, 0.7, t * 2.0 - 1.0]);
        }
        let triangulation = Delaunay3::new(&points).unwrap();
        check(&triangulation);
    }
}
#[cfg(test)]
mod star_tests {
    use super::*;

    #[test]
    fn stars_hold_their_vertex() {
        let mut rng = crate::rng::Pcg32::new(1, 1);
        let points: Vec<[f64; 3]> = (0..2000)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect();
        let d = Delaunay3::new(&points).unwrap();
        let mut total = 0;
        for v in 0..d.points().len() as u32 {
            let star = d.star(v);
            assert!(
                star.iter().all(|&t| d.tet(t).vertices.contains(&v)),
                "vertex {v} star {}",
                star.len()
            );
            total += star.len();
        }
        // About 27 tetrahedra per vertex for random points (Okabe et al.).
        let mean = total as f64 / 2000.0;
        assert!((20.0..35.0).contains(&mean), "mean star {mean}");
    }
}
