//! The tetrahedralisation of the map's points and the rays' votes on it, built once and
//! brought up to date from newer snapshots (Hoppe et al. 2013): new points are inserted, and
//! only the rays that crossed the re-triangulated region are walked again.
use std::collections::{BTreeMap, BTreeSet};

use rayon::prelude::*;
use remar_core::{delaunay::Delaunay3, map::SceneMap, PluginError};

use crate::visibility::{self, Caster, Start, TargetCell, BEHIND, HULL, SLOT};

/// A camera-to-point ray: the point's vertex and the camera's keyframe id.
type Ray = (u32, u64);

/// What the model was built from, to tell an extension of it from a different map.
#[derive(Clone, Copy, Debug)]
struct Seen {
    vertex: u32,
    position: [f64; 3],
}

pub struct Model {
    pub delaunay: Delaunay3,
    pub votes: visibility::Votes,
    /// Camera centre per keyframe id.
    centres: BTreeMap<u64, [f64; 3]>,
    points: BTreeMap<u64, Seen>,
    /// The rays cast: per vertex, the keyframe ids of its cameras.
    rays: BTreeMap<u32, Vec<u64>>,
    /// The tetrahedra each of them met.
    paths: Paths,
    pub colours: Vec<[u8; 3]>,
    pub ray_count: usize,
    /// The points' noise, in map units: `sigma_spacing` times their median spacing, fixed at
    /// the build so that updates vote as a rebuild would.
    pub sigma: f64,
}

/// The median over vertices of the distance to the nearest other vertex (always a Delaunay
/// neighbour).
fn median_spacing(delaunay: &Delaunay3) -> f64 {
    let points = delaunay.points();
    let mut nearest = vec![f64::INFINITY; points.len()];
    for (_, tet) in delaunay.finite_tets() {
        for i in 0..4 {
            for j in i + 1..4 {
                let (a, b) = (tet.vertices[i] as usize, tet.vertices[j] as usize);
                let d = distance(&points[a], &points[b]);
                nearest[a] = nearest[a].min(d);
                nearest[b] = nearest[b].min(d);
            }
        }
    }
    let mut finite: Vec<f64> = nearest.into_iter().filter(|d| d.is_finite()).collect();
    if finite.is_empty() {
        return 0.0;
    }
    let middle = finite.len() / 2;
    *finite.select_nth_unstable_by(middle, f64::total_cmp).1
}

/// How an update went.
#[derive(Clone, Debug, PartialEq)]
pub enum Update {
    Incremental {
        new_points: usize,
        new_rays: usize,
        /// Old rays walked again because they crossed the re-triangulated region.
        rewalked: usize,
        /// Of those, the ones walked over a stretch away from their point only.
        rewalked_partly: usize,
    },
    /// The map is not an extension of the model's (why).
    NeedsRebuild(String),
}

fn unseen_point_error(e: remar_core::delaunay::DelaunayError) -> PluginError {
    PluginError::input(format!("{e} (map points with observations)"))
}

impl Model {
    pub fn build(map: &SceneMap, sigma_spacing: f64) -> Result<Self, PluginError> {
        let used: Vec<usize> = (0..map.points.len())
            .filter(|&i| !map.points[i].observations.is_empty())
            .collect();
        let positions: Vec<[f64; 3]> = used.iter().map(|&i| map.points[i].position).collect();
        let mut delaunay = Delaunay3::new(&positions).map_err(unseen_point_error)?;
        delaunay.sort_spatially();
        let sigma = (sigma_spacing * median_spacing(&delaunay)).max(f64::MIN_POSITIVE);
        let mut model = Model {
            sigma,
            votes: visibility::Votes::new(delaunay.slots().len()),
            colours: vec![[200, 200, 200]; delaunay.points().len()],
            delaunay,
            centres: map
                .keyframes
                .iter()
                .map(|k| (k.id, k.world_from_camera.translation))
                .collect(),
            points: BTreeMap::new(),
            rays: BTreeMap::new(),
            paths: Paths::default(),
            ray_count: 0,
        };
        let vertices = model.delaunay.vertex_of_input().to_vec();
        for (k, &i) in used.iter().enumerate() {
            model.add_point(map, i, vertices[k]);
        }
        let work: Vec<(u32, Vec<u64>)> = model.rays.iter().map(|(v, c)| (*v, c.clone())).collect();
        model.cast_batch(&work);
        Ok(model)
    }

    /// Casts every ray again from scratch with the points' noise `sigma`.
    #[cfg(test)]
    pub(crate) fn recast(&mut self, sigma: f64) {
        self.sigma = sigma;
        self.votes = visibility::Votes::new(self.delaunay.slots().len());
        self.paths = Paths::default();
        self.ray_count = 0;
        let work: Vec<(u32, Vec<u64>)> = self.rays.iter().map(|(v, c)| (*v, c.clone())).collect();
        self.cast_batch(&work);
    }

    /// Records point `i` of the map as `vertex` and its observations as rays to cast.
    fn add_point(&mut self, map: &SceneMap, i: usize, vertex: u32) -> Vec<u64> {
        let point = &map.points[i];
        // The triangulation keeps the position the point was inserted at.
        self.points.entry(point.id).or_insert(Seen {
            vertex,
            position: point.position,
        });
        self.colours[vertex as usize] = point.colour;
        let cast = self.rays.entry(vertex).or_default();
        let mut new = Vec::new();
        for observation in point.observations.iter() {
            let id = observation.keyframe_id;
            if self.centres.contains_key(&id) && !cast.contains(&id) {
                cast.push(id);
                new.push(id);
            }
        }
        new
    }

    /// Casts the rays of each (vertex, cameras) entry, camera by camera with the points in
    /// insertion (Morton) order, so that consecutive rays cross nearly the same tetrahedra
    /// and find them in cache.
    pub(crate) fn cast_batch(&mut self, work: &[(u32, Vec<u64>)]) {
        let mut rays: Vec<Ray> = work
            .iter()
            .flat_map(|(vertex, cameras)| cameras.iter().map(|id| (*vertex, *id)))
            .filter(|(_, id)| self.centres.contains_key(id))
            .collect();
        rays.sort_unstable_by_key(|&(vertex, id)| (id, vertex));
        self.ray_count += rays.len();
        let cells = self.camera_cells();
        let mut stars: Vec<u32> = rays.iter().map(|(vertex, _)| *vertex).collect();
        stars.sort_unstable();
        stars.dedup();
        let stars: Vec<(u32, Vec<u32>)> = stars
            .into_par_iter()
            .map(|vertex| (vertex, self.delaunay.star(vertex)))
            .collect();
        let caster = Caster::new(&self.delaunay, self.sigma, None);
        let slots = self.delaunay.slots().len();
        let centres = &self.centres;
        let cast: Vec<(visibility::Tally, Paths)> = rays
            .par_chunks(chunk_size(rays.len()))
            .map(|chunk| {
                let mut tally = visibility::Tally::new(slots);
                let mut paths = Paths::default();
                let mut path = Vec::new();
                for &(vertex, id) in chunk {
                    let (Some(centre), Some(cell)) = (centres.get(&id), cells.get(&id)) else {
                        continue;
                    };
                    let star = stars
                        .binary_search_by_key(&vertex, |(v, _)| *v)
                        .map_or(&[][..], |k| stars[k].1.as_slice());
                    path.clear();
                    caster.cast(star, vertex, centre, *cell, &mut tally, &mut path);
                    paths.push((vertex, id), &path);
                }
                (tally, paths)
            })
            .collect();
        for (tally, paths) in cast {
            self.votes.add(&tally);
            self.paths.append(paths);
        }
        // Every update ends with this batch (of its new rays, perhaps none), so the free
        // votes are derived here for the rays walked again as well.
        self.votes.derive_crossed(&self.delaunay);
    }

    /// Where each camera lies in the current triangulation.
    fn camera_cells(&self) -> BTreeMap<u64, TargetCell> {
        self.centres
            .iter()
            .map(|(id, centre)| (*id, TargetCell::locate(&self.delaunay, 0, centre)))
            .collect()
    }

    /// Walks the cast rays again over the stretches of their paths that crossed a
    /// `destroyed` tetrahedron, through the `changed` ones that took its place, voting
    /// there only; returns how many rays were walked again, and of those how many only
    /// away from their point.
    fn rewalk(&mut self, destroyed: &[bool], changed: &[bool]) -> (usize, usize) {
        let cells = self.camera_cells();
        let caster = Caster::new(&self.delaunay, self.sigma, Some(changed));
        let paths = &self.paths;
        let is_destroyed = |t: &u32| destroyed[(t & SLOT) as usize];
        // The stars of the points some ray restarts at, once each.
        let mut restart_at: Vec<u32> = (0..paths.len())
            .into_par_iter()
            .filter(|&k| restarts_at_point(paths.path(k), &is_destroyed))
            .map(|k| paths.rays[k].0)
            .collect();
        restart_at.sort_unstable();
        restart_at.dedup();
        let stars: Vec<Vec<u32>> = restart_at
            .par_iter()
            .map(|&vertex| self.delaunay.star(vertex))
            .collect();
        let star_of = |vertex: u32| {
            restart_at
                .binary_search(&vertex)
                .map_or(&[][..], |k| stars[k].as_slice())
        };
        let slots = self.delaunay.slots().len();
        let centres = &self.centres;
        let size = chunk_size(paths.len());
        // Per chunk: its votes, its rays' new paths (with the index of each ray) and how many
        // were walked only away from their point.
        type Rewalked = (visibility::Tally, Paths, Vec<usize>, usize);
        let chunks: Vec<Rewalked> = (0..paths.len().div_ceil(size))
            .into_par_iter()
            .map(|c| {
                let mut tally = visibility::Tally::new(slots);
                let (mut new_paths, mut rays, mut partly) = (Paths::default(), Vec::new(), 0);
                let mut path = Vec::new();
                for k in c * size..((c + 1) * size).min(paths.len()) {
                    let was = paths.path(k);
                    if !was.iter().any(is_destroyed) {
                        continue;
                    }
                    let (vertex, id) = paths.rays[k];
                    let (Some(centre), Some(cell)) = (centres.get(&id), cells.get(&id)) else {
                        continue;
                    };
                    let walk = RayWalk {
                        caster: &caster,
                        vertex,
                        centre,
                        cell: *cell,
                        star: star_of(vertex),
                    };
                    partly += usize::from(!restarts_at_point(was, &is_destroyed));
                    path.clear();
                    walk.splice(was, &is_destroyed, &mut tally, &mut path);
                    new_paths.push((vertex, id), &path);
                    rays.push(k);
                }
                (tally, new_paths, rays, partly)
            })
            .collect();
        let (mut rewalked, mut partly) = (0, 0);
        for (tally, new_paths, rays, p) in chunks {
            self.votes.add(&tally);
            rewalked += rays.len();
            self.paths.replace(&rays, new_paths);
            partly += p;
        }
        self.paths.compact_if_sparse();
        (rewalked, partly)
    }

    /// Brings the model up to `map` when `map` extends what it was built from: the same
    /// keyframes and points (moved by at most `tolerance`, in map units) plus new ones.
    pub fn update(&mut self, map: &SceneMap, tolerance: f64) -> Result<Update, PluginError> {
        for keyframe in map.keyframes.iter() {
            if let Some(old) = self.centres.get(&keyframe.id) {
                if distance(old, &keyframe.world_from_camera.translation) > tolerance {
                    return Ok(Update::NeedsRebuild(format!(
                        "keyframe {} moved",
                        keyframe.id
                    )));
                }
            }
        }
        let present: BTreeSet<u64> = map.points.iter().map(|p| p.id).collect();
        if let Some(id) = self.points.keys().find(|id| !present.contains(id)) {
            return Ok(Update::NeedsRebuild(format!("point {id} was removed")));
        }
        let keyframes: BTreeSet<u64> = map.keyframes.iter().map(|k| k.id).collect();
        if let Some(id) = self.centres.keys().find(|id| !keyframes.contains(id)) {
            return Ok(Update::NeedsRebuild(format!("keyframe {id} was removed")));
        }
        let mut fresh = Vec::new();
        for (i, point) in map.points.iter().enumerate() {
            match self.points.get(&point.id) {
                Some(seen) if distance(&seen.position, &point.position) > tolerance => {
                    return Ok(Update::NeedsRebuild(format!("point {} moved", point.id)));
                }
                Some(_) => {}
                None if !point.observations.is_empty() => fresh.push(i),
                None => {}
            }
        }
        // Insert the new points, noting the tetrahedra that changed.
        let positions: Vec<[f64; 3]> = fresh.iter().map(|&i| map.points[i].position).collect();
        self.delaunay.start_journal();
        let inserted = self.delaunay.insert(&positions).map_err(unseen_point_error);
        let journal = self.delaunay.take_journal();
        let vertices = inserted?;
        for keyframe in map.keyframes.iter() {
            self.centres
                .entry(keyframe.id)
                .or_insert(keyframe.world_from_camera.translation);
        }
        let slots = self.delaunay.slots().len();
        self.votes.resize(slots);
        self.colours
            .resize(self.delaunay.points().len(), [200, 200, 200]);
        let (mut destroyed, mut changed) = (vec![false; slots], vec![false; slots]);
        for &t in &journal.destroyed {
            destroyed[t as usize] = true;
            self.votes.clear(t);
        }
        for &t in &journal.created {
            changed[t as usize] = self.delaunay.is_alive(t);
            self.votes.clear(t);
        }
        // The rays cast so far count again where they crossed the changed region.
        let (rewalked, rewalked_partly) = self.rewalk(&destroyed, &changed);

        // New rays: those of new points and new observations of old points.
        let mut new_rays = Vec::new();
        for (k, &i) in fresh.iter().enumerate() {
            let cameras = self.add_point(map, i, vertices[k]);
            new_rays.push((vertices[k], cameras));
        }
        for (i, point) in map.points.iter().enumerate() {
            if let Some(seen) = self.points.get(&point.id).copied() {
                let cameras = self.add_point(map, i, seen.vertex);
                if !cameras.is_empty() {
                    new_rays.push((seen.vertex, cameras));
                }
            }
        }
        let count = new_rays.iter().map(|(_, c)| c.len()).sum();
        self.cast_batch(&new_rays);
        Ok(Update::Incremental {
            new_points: fresh.len(),
            new_rays: count,
            rewalked,
            rewalked_partly,
        })
    }
}

/// Rays per parallel chunk: one chunk per thread (the votes are integers, so their sum
/// does not depend on the split), and no more than a [`visibility::Tally`] can count.
fn chunk_size(rays: usize) -> usize {
    rays.div_ceil(rayon::current_num_threads().max(1))
        .clamp(1, u32::MAX as usize)
}

/// Whether a path must be walked again from its point: a tetrahedron behind the point, the
/// first in front of it, or one of the markers of where it left the hull at the point, is
/// destroyed.
fn restarts_at_point(path: &[u32], is_destroyed: &impl Fn(&u32) -> bool) -> bool {
    let (behind, front) = split_path(path);
    behind.iter().any(is_destroyed) || front_restarts(front, is_destroyed)
}

/// A path's tetrahedra behind its point, and those in front.
fn split_path(path: &[u32]) -> (&[u32], &[u32]) {
    path.split_at(path.iter().take_while(|t| *t & BEHIND != 0).count())
}

/// How many markers of where the ray left the hull at its point lead the front (where
/// there are any, the front is only those).
fn point_markers(front: &[u32]) -> usize {
    front.iter().take_while(|t| *t & HULL != 0).count()
}

/// Whether the front must be walked again from the point: its first tetrahedron, or one of
/// its point markers, was destroyed.
fn front_restarts(front: &[u32], is_destroyed: &impl Fn(&u32) -> bool) -> bool {
    match point_markers(front) {
        0 => front.first().is_some_and(is_destroyed),
        markers => front[..markers].iter().any(is_destroyed),
    }
}

/// One ray walked again after an update.
struct RayWalk<'a> {
    caster: &'a Caster<'a>,
    vertex: u32,
    centre: &'a [f64; 3],
    cell: TargetCell,
    /// The point's star, where the ray restarts at its point.
    star: &'a [u32],
}

impl RayWalk<'_> {
    /// Writes the ray's new path to `out`: its old path `was` with each run of destroyed
    /// tetrahedra replaced by the changed ones the ray now crosses there (it crossed the
    /// re-triangulated region over that run, and leaves it where the run ends).
    fn splice(
        &self,
        was: &[u32],
        is_destroyed: &impl Fn(&u32) -> bool,
        tally: &mut visibility::Tally,
        out: &mut Vec<u32>,
    ) {
        let (caster, vertex, centre, cell) = (self.caster, self.vertex, self.centre, self.cell);
        let (behind, front) = split_path(was);
        if behind.iter().any(is_destroyed) {
            caster.behind(self.star, vertex, centre, tally, out);
        } else {
            out.extend_from_slice(behind);
        }
        let mut i = 0;
        if front_restarts(front, is_destroyed) {
            caster.front(Start::AtPoint(self.star), vertex, centre, cell, tally, out);
            i = point_markers(front);
            while i < front.len() && is_destroyed(&front[i]) {
                i += 1;
            }
        }
        while i < front.len() {
            if !is_destroyed(&front[i]) {
                out.push(front[i]);
                i += 1;
                continue;
            }
            let start = Start::In {
                tet: front[i - 1] & SLOT,
                from: (i >= 2 && front[i - 2] & HULL == 0).then(|| front[i - 2] & SLOT),
            };
            caster.front(start, vertex, centre, cell, tally, out);
            while i < front.len() && is_destroyed(&front[i]) {
                i += 1;
            }
        }
    }
}

/// The tetrahedra each cast ray met: ray k is `rays[k]`, and its path lies in block
/// `spans[k].0` from `spans[k].1` to `spans[k].2`. Blocks are allocated once at their full
/// size and never grow, so storing paths costs no copying; merging stores moves blocks. A
/// path walked again is written at the end; the space it left is reclaimed once it is most
/// of the store.
#[derive(Default)]
struct Paths {
    rays: Vec<Ray>,
    spans: Vec<(u32, u32, u32)>,
    blocks: Vec<Vec<u32>>,
    stored: usize,
    unused: usize,
}

/// Entries per block (16 MiB).
const BLOCK: usize = 1 << 22;

impl Paths {
    fn len(&self) -> usize {
        self.rays.len()
    }

    fn path(&self, k: usize) -> &[u32] {
        let (block, start, end) = self.spans[k];
        &self.blocks[block as usize][start as usize..end as usize]
    }

    /// Stores `path`, returning its span.
    fn store(&mut self, path: &[u32]) -> (u32, u32, u32) {
        let fits = self
            .blocks
            .last()
            .is_some_and(|b| b.capacity() - b.len() >= path.len());
        if !fits {
            self.blocks.push(Vec::with_capacity(BLOCK.max(path.len())));
        }
        let index = self.blocks.len() - 1;
        let block = &mut self.blocks[index];
        let start = block.len();
        block.extend_from_slice(path);
        self.stored += path.len();
        (index as u32, start as u32, block.len() as u32)
    }

    fn push(&mut self, ray: Ray, path: &[u32]) {
        let span = self.store(path);
        self.rays.push(ray);
        self.spans.push(span);
    }

    /// Gives rays `rays` the paths of `new` (in that order), taking over its blocks.
    fn replace(&mut self, rays: &[usize], new: Paths) {
        let offset = self.blocks.len() as u32;
        for (&k, &(block, start, end)) in rays.iter().zip(&new.spans) {
            let (_, old_start, old_end) = self.spans[k];
            self.unused += (old_end - old_start) as usize;
            self.spans[k] = (block + offset, start, end);
        }
        self.blocks.extend(new.blocks);
        self.stored += new.stored;
    }

    fn compact_if_sparse(&mut self) {
        if self.unused * 2 <= self.stored {
            return;
        }
        let old = std::mem::take(self);
        for (k, ray) in old.rays.iter().enumerate() {
            self.push(*ray, old.path(k));
        }
    }

    fn append(&mut self, other: Paths) {
        let offset = self.blocks.len() as u32;
        self.rays.extend(other.rays);
        self.spans.extend(
            other
                .spans
                .iter()
                .map(|(block, start, end)| (block + offset, *start, *end)),
        );
        self.blocks.extend(other.blocks);
        self.stored += other.stored;
        self.unused += other.unused;
    }
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
impl Model {
    /// The rays whose kept path differs from a fresh walk in the current triangulation
    /// (ray, kept, fresh); the markers of a point's star are compared as a set.
    pub(crate) fn stale_paths(&self) -> Vec<(usize, Vec<u32>, Vec<u32>)> {
        let normalised = |path: &[u32]| {
            let mut path = path.to_vec();
            for run in path.chunk_by_mut(|a, b| a & HULL != 0 && b & HULL != 0) {
                run.sort_unstable();
            }
            path
        };
        let cells = self.camera_cells();
        let caster = Caster::new(&self.delaunay, self.sigma, None);
        let mut stale = Vec::new();
        for k in 0..self.paths.len() {
            let (vertex, id) = self.paths.rays[k];
            let star = self.delaunay.star(vertex);
            let mut tally = visibility::Tally::new(self.delaunay.slots().len());
            let mut fresh = Vec::new();
            caster.cast(
                &star,
                vertex,
                &self.centres[&id],
                cells[&id],
                &mut tally,
                &mut fresh,
            );
            let (kept, fresh) = (normalised(self.paths.path(k)), normalised(&fresh));
            if kept != fresh {
                stale.push((k, kept, fresh));
            }
        }
        stale
    }
}
