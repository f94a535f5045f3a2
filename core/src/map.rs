//! What SLAM hands the later stages: frames in, keyframes and map points out, and the
//! snapshot of the map with a cheap way to take only what changed since an earlier one.
//!
//! Every keyframe and point carries the map revision at which it last changed; a snapshot
//! remembers removals as tombstones. `changes_since(r)` then costs one pass over the ids,
//! and keyframe images are shared (`RArc`), so snapshots do not copy pixels.
use std::collections::BTreeMap;

use abi_stable::{
    std_types::{RArc, ROption, RVec},
    StableAbi,
};

use crate::{camera::Camera, geometry::Se3, image::DepthImage, image::RgbImage};

/// One input frame: its index in the sequence, time in seconds, colour image, optional depth.
#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct Frame {
    pub index: u64,
    pub timestamp: f64,
    pub image: RgbImage,
    pub depth: ROption<DepthImage>,
    /// The dataset's ground-truth world_from_camera for this frame, where it has one. For
    /// oracle plugins and evaluation; a SLAM system under test must not read it.
    pub ground_truth: ROption<Se3>,
}

/// A keyframe: a frame SLAM kept, with its camera, pose and colour image.
#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct Keyframe {
    pub id: u64,
    pub timestamp: f64,
    pub world_from_camera: Se3,
    pub camera: Camera,
    pub image: RArc<RgbImage>,
    /// Map revision at which this keyframe was added or last moved.
    pub revision: u64,
}

/// A keyframe saw a point at this pixel (distorted image coordinates).
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    pub keyframe_id: u64,
    pub pixel: [f64; 2],
}

/// A sparse map point.
#[repr(C)]
#[derive(StableAbi, Clone, Debug, PartialEq)]
pub struct MapPoint {
    pub id: u64,
    pub position: [f64; 3],
    pub colour: [u8; 3],
    pub observations: RVec<Observation>,
    /// Times the tracker found the point where it was predicted (PTAM's inlier count).
    pub inliers: u32,
    /// Times it was searched for and not found, or rejected as an outlier.
    pub outliers: u32,
    /// Sequence time in seconds at which the point was made.
    pub created_at: f64,
    /// Map revision at which this point was added or last changed.
    pub revision: u64,
}

#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ItemKind {
    Keyframe,
    Point,
}

/// A removal, remembered so that a later delta can report it.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tombstone {
    pub kind: ItemKind,
    pub id: u64,
    pub revision: u64,
}

/// A snapshot of the map at one revision.
#[repr(C)]
#[derive(StableAbi, Clone, Debug, Default)]
pub struct SceneMap {
    pub revision: u64,
    pub keyframes: RVec<Keyframe>,
    pub points: RVec<MapPoint>,
    pub removed: RVec<Tombstone>,
}

/// What changed between two revisions of a map.
#[derive(Clone, Debug, Default)]
pub struct SceneMapDelta {
    pub from_revision: u64,
    pub to_revision: u64,
    /// Keyframes added or moved after `from_revision`.
    pub keyframes: Vec<Keyframe>,
    /// Points added or changed after `from_revision`.
    pub points: Vec<MapPoint>,
    pub removed_keyframes: Vec<u64>,
    pub removed_points: Vec<u64>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapError {
    #[error("map delta starts at revision {delta_from}, but the map is at revision {map}")]
    RevisionGap { delta_from: u64, map: u64 },
    #[error("point {point} is observed by keyframe {keyframe}, which is not in the map")]
    UnknownKeyframe { point: u64, keyframe: u64 },
    #[error("{what} {id} has a non-finite {field}")]
    NotFinite {
        what: &'static str,
        id: u64,
        field: &'static str,
    },
    #[error("keyframe {id} appears twice")]
    DuplicateKeyframe { id: u64 },
    #[error("point {id} appears twice")]
    DuplicatePoint { id: u64 },
}

impl SceneMap {
    pub fn is_empty(&self) -> bool {
        self.keyframes.is_empty() && self.points.is_empty()
    }

    pub fn keyframe(&self, id: u64) -> Option<&Keyframe> {
        self.keyframes.iter().find(|k| k.id == id)
    }

    /// Checks ids are unique, numbers finite and every observation names a keyframe.
    pub fn validate(&self) -> Result<(), MapError> {
        let mut keyframe_ids = std::collections::BTreeSet::new();
        for keyframe in self.keyframes.iter() {
            if !keyframe_ids.insert(keyframe.id) {
                return Err(MapError::DuplicateKeyframe { id: keyframe.id });
            }
            if !keyframe.world_from_camera.is_valid() {
                return Err(MapError::NotFinite {
                    what: "keyframe",
                    id: keyframe.id,
                    field: "world_from_camera",
                });
            }
        }
        let mut point_ids = std::collections::BTreeSet::new();
        for point in self.points.iter() {
            if !point_ids.insert(point.id) {
                return Err(MapError::DuplicatePoint { id: point.id });
            }
            if !point.position.iter().all(|v| v.is_finite()) {
                return Err(MapError::NotFinite {
                    what: "point",
                    id: point.id,
                    field: "position",
                });
            }
            for observation in point.observations.iter() {
                if !keyframe_ids.contains(&observation.keyframe_id) {
                    return Err(MapError::UnknownKeyframe {
                        point: point.id,
                        keyframe: observation.keyframe_id,
                    });
                }
            }
        }
        Ok(())
    }

    /// Everything that changed after `revision`, for a stage that has seen that revision.
    pub fn changes_since(&self, revision: u64) -> SceneMapDelta {
        let removed = |kind| {
            self.removed
                .iter()
                .filter(|t| t.kind == kind && t.revision > revision)
                .map(|t| t.id)
                .collect::<Vec<_>>()
        };
        SceneMapDelta {
            from_revision: revision,
            to_revision: self.revision,
            keyframes: self
                .keyframes
                .iter()
                .filter(|k| k.revision > revision)
                .cloned()
                .collect(),
            points: self
                .points
                .iter()
                .filter(|p| p.revision > revision)
                .cloned()
                .collect(),
            removed_keyframes: removed(ItemKind::Keyframe),
            removed_points: removed(ItemKind::Point),
        }
    }

    /// Brings a copy up to date with a delta taken from a later snapshot of the same map.
    pub fn apply(&mut self, delta: &SceneMapDelta) -> Result<(), MapError> {
        if delta.from_revision > self.revision {
            return Err(MapError::RevisionGap {
                delta_from: delta.from_revision,
                map: self.revision,
            });
        }
        fn merge<T: Clone>(
            items: &mut RVec<T>,
            changed: &[T],
            removed: &[u64],
            id: impl Fn(&T) -> u64,
        ) {
            let mut by_id: BTreeMap<u64, T> =
                items.iter().map(|item| (id(item), item.clone())).collect();
            for item in changed {
                by_id.insert(id(item), item.clone());
            }
            for gone in removed {
                by_id.remove(gone);
            }
            *items = by_id.into_values().collect();
        }
        merge(
            &mut self.keyframes,
            &delta.keyframes,
            &delta.removed_keyframes,
            |k| k.id,
        );
        merge(
            &mut self.points,
            &delta.points,
            &delta.removed_points,
            |p| p.id,
        );
        self.revision = self.revision.max(delta.to_revision);
        Ok(())
    }

    /// Removes a point, remembering the removal for later deltas. Returns whether it existed.
    pub fn remove_point(&mut self, id: u64) -> bool {
        let before = self.points.len();
        self.points.retain(|p| p.id != id);
        let removed = self.points.len() != before;
        if removed {
            self.revision += 1;
            self.removed.push(Tombstone {
                kind: ItemKind::Point,
                id,
                revision: self.revision,
            });
        }
        removed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Pinhole;

    fn keyframe(id: u64, revision: u64) -> Keyframe {
        Keyframe {
            id,
            timestamp: id as f64,
            world_from_camera: Se3::IDENTITY,
            camera: Camera::pinhole(4, 4, Pinhole::ideal(2.0, 2.0, 1.5, 1.5)),
            image: RArc::new(RgbImage::filled(4, 4, [0, 0, 0])),
            revision,
        }
    }

    fn point(id: u64, keyframe_id: u64, revision: u64) -> MapPoint {
        MapPoint {
            id,
            position: [0.0, 0.0, 1.0],
            colour: [1, 2, 3],
            observations: vec![Observation {
                keyframe_id,
                pixel: [1.0, 1.0],
            }]
            .into(),
            inliers: 1,
            outliers: 0,
            created_at: 0.0,
            revision,
        }
    }

    #[test]
    fn delta_carries_only_what_changed_and_rebuilds_the_map() {
        let early = SceneMap {
            revision: 1,
            keyframes: vec![keyframe(0, 1)].into(),
            points: vec![point(0, 0, 1)].into(),
            removed: RVec::new(),
        };
        let mut late = early.clone();
        late.revision = 3;
        late.keyframes.push(keyframe(1, 2));
        late.points.push(point(1, 1, 2));
        late.points[0].position = [0.0, 0.0, 2.0];
        late.points[0].revision = 3;
        late.points.push(point(2, 1, 3));
        assert!(late.remove_point(2));

        let delta = late.changes_since(early.revision);
        assert_eq!(delta.keyframes.len(), 1);
        assert_eq!(
            delta.points.iter().map(|p| p.id).collect::<Vec<_>>(),
            vec![0, 1]
        );
        assert_eq!(delta.removed_points, vec![2]);

        let mut rebuilt = early.clone();
        rebuilt.apply(&delta).unwrap();
        assert_eq!(rebuilt.revision, late.revision);
        assert_eq!(rebuilt.points.to_vec(), late.points.to_vec());
        assert_eq!(rebuilt.keyframes.len(), 2);
        assert!(late.changes_since(late.revision).points.is_empty());
    }

    #[test]
    fn delta_from_the_future_is_refused() {
        let mut map = SceneMap::default();
        let delta = SceneMapDelta {
            from_revision: 5,
            to_revision: 6,
            ..Default::default()
        };
        assert_eq!(
            map.apply(&delta),
            Err(MapError::RevisionGap {
                delta_from: 5,
                map: 0
            })
        );
    }

    #[test]
    fn validate_finds_dangling_observation_and_nan() {
        let mut map = SceneMap {
            revision: 1,
            keyframes: vec![keyframe(0, 1)].into(),
            points: vec![point(0, 7, 1)].into(),
            removed: RVec::new(),
        };
        assert_eq!(
            map.validate(),
            Err(MapError::UnknownKeyframe {
                point: 0,
                keyframe: 7
            })
        );
        map.points[0] = point(0, 0, 1);
        map.points[0].position[2] = f64::NAN;
        assert!(map.validate().unwrap_err().to_string().contains("position"));
    }
}
