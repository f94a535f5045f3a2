//! The tetrahedralisation of the map's points and the rays' votes on it, built once and
//! brought up to date from newer snapshots (Hoppe et al. 2013): new points are inserted, and
//! only the rays that crossed the re-triangulated region are walked again.
use std::collections::{BTreeMap, BTreeSet};

use rayon::prelude::*;
use remar_core::{delaunay::Delaunay3, map::SceneMap, PluginError};

use crate::{
    dirty::DirtyRegion,
    visibility::{self, Span, TargetCell, FULL_VOTE_SIGMAS},
};

/// A ray to walk again: its vertex, its keyframe, and where to start (tetrahedron, stretch);
/// None for the whole ray.
type RayPart = (u32, u64, Option<(u32, Span)>);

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
            ray_count: 0,
        };
        let vertices = model.delaunay.vertex_of_input().to_vec();
        for (k, &i) in used.iter().enumerate() {
            model.add_point(map, i, vertices[k]);
        }
        let work: Vec<(u32, Vec<u64>)> = model.rays.iter().map(|(v, c)| (*v, c.clone())).collect();
        model.cast_batch(&work, None);
        Ok(model)
    }

    #[cfg(test)]
    pub(crate) fn rays_by_vertex(&self) -> impl Iterator<Item = (u32, &[u64])> {
        self.rays.iter().map(|(v, c)| (*v, c.as_slice()))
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
    /// and find them in cache. The chunks are fixed, so the votes do not depend on the
    /// number of threads.
    pub(crate) fn cast_batch(&mut self, work: &[(u32, Vec<u64>)], only: Option<&[bool]>) {
        let mut rays: Vec<RayPart> = work
            .iter()
            .flat_map(|(vertex, cameras)| cameras.iter().map(|id| (*vertex, *id, None)))
            .filter(|(_, id, _)| self.centres.contains_key(id))
            .collect();
        rays.sort_unstable_by_key(|&(vertex, id, _)| (id, vertex));
        self.cast_rays(&rays, only);
        if only.is_none() {
            self.ray_count += rays.len();
        }
    }

    /// Casts rays or stretches of them (vertex, keyframe id, where to start and stop), in a
    /// chunk per thread; the votes are integers, so their sum does not depend on how many.
    fn cast_rays(&mut self, rays: &[RayPart], only: Option<&[bool]>) {
        if rays.is_empty() {
            return;
        }
        // Where each camera lies, found once for all its rays.
        let cells: BTreeMap<u64, TargetCell> = self
            .centres
            .iter()
            .map(|(id, centre)| (*id, TargetCell::locate(&self.delaunay, 0, centre)))
            .collect();
        // The stars of the vertices whose rays start at their point, once each.
        let mut from_point: Vec<u32> = rays
            .iter()
            .filter(|(_, _, part)| part.is_none_or(|(_, span)| span.from == 0.0))
            .map(|(vertex, _, _)| *vertex)
            .collect();
        from_point.sort_unstable();
        from_point.dedup();
        let stars: Vec<Vec<u32>> = from_point
            .par_iter()
            .map(|&vertex| self.delaunay.star(vertex))
            .collect();
        let slots = self.delaunay.slots().len();
        let size = rays.len().div_ceil(rayon::current_num_threads().max(1));
        let (delaunay, centres, sigma) = (&self.delaunay, &self.centres, self.sigma);
        let partial: Vec<visibility::Votes> = rays
            .par_chunks(size)
            .map(|chunk| {
                let mut votes = visibility::Votes::new(slots);
                for &(vertex, id, part) in chunk {
                    let (Some(centre), Some(cell)) = (centres.get(&id), cells.get(&id)) else {
                        continue;
                    };
                    let star = from_point
                        .binary_search(&vertex)
                        .map_or(&[][..], |k| stars[k].as_slice());
                    visibility::cast(
                        delaunay, star, vertex, centre, *cell, sigma, 1.0, only, part, &mut votes,
                    );
                }
                votes
            })
            .collect();
        for votes in partial {
            self.votes.add(&votes);
        }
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
        let mut changed = vec![false; slots];
        for &t in journal.destroyed.iter().chain(&journal.created) {
            self.votes.clear(t);
        }
        for &t in &journal.created {
            changed[t as usize] = self.delaunay.is_alive(t);
        }

        // Old rays through the changed region count again there.
        let region = DirtyRegion::new(&self.delaunay, &changed, self.centres.values());
        // Each ray that may cross it is walked again over the stretch that may, from the
        // point itself where that stretch begins within reach of the point's own votes.
        let reach = (1.0 + FULL_VOTE_SIGMAS) * self.sigma;
        // The rays cast so far (this update's are added below).
        let (delaunay, centres, sigma, region) =
            (&self.delaunay, &self.centres, self.sigma, &region);
        let partial: Vec<RayPart> = self
            .rays
            .par_iter()
            .flat_map_iter(|(vertex, cameras)| {
                let p = delaunay.points()[*vertex as usize];
                cameras.iter().filter_map(move |id| {
                    let c = centres.get(id)?;
                    let d = distance(&p, c);
                    if d == 0.0 {
                        return None;
                    }
                    // From sigma behind the point, where its "occupied" votes go.
                    let behind = [0, 1, 2].map(|k| p[k] - sigma * (c[k] - p[k]) / d);
                    let touch = region.touch(&behind, c)?;
                    let (from, to) = (touch.from - sigma, touch.to - sigma);
                    if from <= reach {
                        return Some((*vertex, *id, Some((0, Span { from: 0.0, to }))));
                    }
                    let start = [0, 1, 2].map(|k| p[k] + from * (c[k] - p[k]) / d);
                    let tet = delaunay.locate_from(touch.hint, &start);
                    // Outside the hull there is nothing further to meet.
                    (!delaunay.slots()[tet as usize].is_infinite()).then_some((
                        *vertex,
                        *id,
                        Some((tet, Span { from, to })),
                    ))
                })
            })
            .collect();
        let rewalked = partial.len();
        let rewalked_partly = partial
            .iter()
            .filter(|(_, _, part)| part.is_some_and(|(_, span)| span.from > 0.0))
            .count();
        self.cast_rays(&partial, Some(&changed));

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
        self.cast_batch(&new_rays, None);
        Ok(Update::Incremental {
            new_points: fresh.len(),
            new_rays: count,
            rewalked,
            rewalked_partly,
        })
    }
}

fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
