//! The map the tracker and mapper share: keyframes with their pyramids and the
//! measurements of points in them, points with their source patch and PTAM's counts, and
//! the revision bookkeeping the snapshot hands on.
use std::collections::BTreeMap;

use remar_core::{
    abi_stable::std_types::RArc,
    image::RgbImage,
    map::{ItemKind, Keyframe, MapPoint, Observation, SceneMap, Tombstone},
    nalgebra::{Isometry3, Point2, Point3, Vector3},
    Camera, Se3,
};

use crate::frame::TrackingFrame;

#[derive(Clone, Copy, Debug)]
pub struct Measurement {
    /// Level-0 pixel.
    pub pixel: Point2<f64>,
    pub level: usize,
}

pub struct KeyframeData {
    pub id: u64,
    pub timestamp: f64,
    pub camera_from_world: Isometry3<f64>,
    /// Shared, so the mapper's searches can read it without holding the map's lock.
    pub frame: std::sync::Arc<TrackingFrame>,
    pub image: RArc<RgbImage>,
    pub revision: u64,
    /// Point index → where this keyframe saw it.
    pub measurements: BTreeMap<usize, Measurement>,
}

impl KeyframeData {
    pub fn centre(&self) -> Vector3<f64> {
        self.camera_from_world.inverse().translation.vector
    }
}

pub struct PointData {
    pub id: u64,
    pub position: Vector3<f64>,
    /// Index of the keyframe whose patch is searched for, the level and level-0 pixel there.
    pub source: usize,
    pub source_level: usize,
    pub source_pixel: Point2<f64>,
    pub colour: [u8; 3],
    pub inliers: u32,
    pub outliers: u32,
    pub created_at: f64,
    pub revision: u64,
    pub bad: bool,
}

impl PointData {
    /// The retirement rule (see `Options::retire_min_outliers`): missed or rejected more
    /// than `min_outliers` times, and more often than found.
    pub fn missed_too_often(&self, min_outliers: u32) -> bool {
        self.outliers > min_outliers && self.outliers > self.inliers
    }
}

#[derive(Default)]
pub struct Map {
    pub keyframes: Vec<KeyframeData>,
    pub points: Vec<PointData>,
    pub revision: u64,
    pub removed: Vec<Tombstone>,
}

impl Map {
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty()
    }

    pub fn bump(&mut self) -> u64 {
        self.revision += 1;
        self.revision
    }

    pub fn good_points(&self) -> usize {
        self.points.iter().filter(|p| !p.bad).count()
    }

    /// Depth of the points a keyframe measures, median; `None` without any.
    pub fn median_depth(&self, keyframe: usize) -> Option<f64> {
        let kf = &self.keyframes[keyframe];
        let mut depths: Vec<f64> = kf
            .measurements
            .keys()
            .filter(|&&p| !self.points[p].bad)
            .map(|&p| (kf.camera_from_world * Point3::from(self.points[p].position)).z)
            .filter(|z| *z > 0.0)
            .collect();
        if depths.is_empty() {
            return None;
        }
        depths.sort_by(f64::total_cmp);
        Some(depths[depths.len() / 2])
    }

    /// Keyframes by the distance of their centre from `centre`, nearest first.
    pub fn nearest_keyframes(&self, centre: &Vector3<f64>) -> Vec<usize> {
        let mut order: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(k, kf)| ((kf.centre() - centre).norm(), k))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        order.into_iter().map(|(_, k)| k).collect()
    }

    /// Where a point's patch comes from: its source keyframe's level image and pixel.
    pub fn source_of(&self, point: usize) -> crate::search::Source<'_> {
        let p = &self.points[point];
        let kf = &self.keyframes[p.source];
        crate::search::Source {
            image: &kf.frame.level(p.source_level).image,
            level: p.source_level,
            pixel: p.source_pixel,
            camera_from_world: &kf.camera_from_world,
        }
    }

    /// Counts a tracked frame's searches on its points: found, or missed or rejected.
    pub fn count_searches(&mut self, found: impl IntoIterator<Item = usize>, missed: &[usize]) {
        for p in found {
            self.points[p].inliers += 1;
        }
        for &p in missed {
            self.points[p].outliers += 1;
        }
    }

    /// Retires those of `points` that the retirement rule condemns; returns how many.
    pub fn retire_condemned(
        &mut self,
        points: impl IntoIterator<Item = usize>,
        min_outliers: u32,
    ) -> usize {
        let mut retired = 0;
        for p in points {
            if !self.points[p].bad && self.points[p].missed_too_often(min_outliers) {
                self.retire(p);
                retired += 1;
            }
        }
        retired
    }

    /// Marks a point bad and forgets its measurements.
    pub fn retire(&mut self, point: usize) {
        if self.points[point].bad {
            return;
        }
        let revision = self.bump();
        self.points[point].bad = true;
        for kf in &mut self.keyframes {
            kf.measurements.remove(&point);
        }
        self.removed.push(Tombstone {
            kind: ItemKind::Point,
            id: self.points[point].id,
            revision,
        });
    }

    pub fn snapshot(&self, camera: &Camera) -> SceneMap {
        let keyframes = self
            .keyframes
            .iter()
            .map(|kf| Keyframe {
                id: kf.id,
                timestamp: kf.timestamp,
                world_from_camera: Se3::from_isometry(&kf.camera_from_world.inverse()),
                camera: *camera,
                image: kf.image.clone(),
                revision: kf.revision,
            })
            .collect();
        let mut observations: Vec<Vec<Observation>> = vec![Vec::new(); self.points.len()];
        for kf in &self.keyframes {
            for (&p, m) in &kf.measurements {
                observations[p].push(Observation {
                    keyframe_id: kf.id,
                    pixel: [m.pixel.x, m.pixel.y],
                });
            }
        }
        let points = self
            .points
            .iter()
            .zip(observations)
            .filter(|(p, observations)| !p.bad && observations.len() >= 2)
            .map(|(p, mut observations)| {
                observations.sort_by_key(|o| o.keyframe_id);
                MapPoint {
                    id: p.id,
                    position: p.position.into(),
                    colour: p.colour,
                    observations: observations.into(),
                    inliers: p.inliers,
                    outliers: p.outliers,
                    created_at: p.created_at,
                    revision: p.revision,
                }
            })
            .collect();
        SceneMap {
            revision: self.revision,
            keyframes,
            points,
            removed: self.removed.clone().into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(id: u64, inliers: u32, outliers: u32) -> PointData {
        PointData {
            id,
            position: Vector3::new(0.0, 0.0, 2.0),
            source: 0,
            source_level: 0,
            source_pixel: Point2::new(10.0, 10.0),
            colour: [0; 3],
            inliers,
            outliers,
            created_at: 0.0,
            revision: 1,
            bad: false,
        }
    }

    #[test]
    fn a_point_is_condemned_by_the_miss_that_makes_its_misses_many_and_the_most() {
        let min_outliers = 20;
        let mut map = Map {
            // Missed 20 times and found 3: one more miss condemns it.
            // Missed 20 times and found 30: it has been found more often.
            // Missed once: young.
            points: vec![point(10, 3, 20), point(11, 30, 20), point(12, 0, 1)],
            ..Map::default()
        };
        let all = [0, 1, 2];
        assert_eq!(map.retire_condemned(all, min_outliers), 0);
        // Found: counted, not condemned.
        map.count_searches([0], &[1, 2]);
        assert_eq!((map.points[0].inliers, map.points[0].outliers), (4, 20));
        assert_eq!((map.points[1].inliers, map.points[1].outliers), (30, 21));
        assert_eq!(map.retire_condemned(all, min_outliers), 0);
        // Point 0's miss number 21, with 4 finds, condemns it.
        map.count_searches([], &all);
        assert_eq!(map.retire_condemned(all, min_outliers), 1);
        assert!(map.points[0].bad && !map.points[1].bad && !map.points[2].bad);
        assert_eq!(map.removed.len(), 1);
        assert_eq!(map.removed[0].id, 10);
        // It is not retired twice.
        map.count_searches([], &[0]);
        assert_eq!(map.retire_condemned(all, min_outliers), 0);
        assert_eq!(map.removed.len(), 1);
    }
}
