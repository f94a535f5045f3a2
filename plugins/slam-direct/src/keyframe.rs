//! A keyframe: its frame, its depth map, its pose in the world (a similarity: each
//! keyframe has its own scale), and the depth map summarised per pyramid level for
//! tracking and keyframe-to-keyframe alignment.
use remar_core::{
    lie::Sim3,
    nalgebra::{Isometry3, Vector3},
};

use crate::{depth::DepthMap, frame::DirectFrame};

/// A point of the keyframe at one pyramid level: where it is in the keyframe's
/// coordinates, its intensity there, its inverse depth and that inverse depth's variance.
#[derive(Clone, Copy, Debug)]
pub struct RefPoint {
    pub position: Vector3<f64>,
    pub intensity: f32,
    pub idepth: f32,
    pub var: f32,
}

/// Inverse depth per pixel of one level (0 where none), with its variance.
#[derive(Clone, Debug)]
pub struct LevelDepth {
    pub width: usize,
    pub idepth: Vec<f32>,
    pub var: Vec<f32>,
    pub points: Vec<RefPoint>,
}

/// A frame tracked against a keyframe, kept as a candidate observer for the snapshot.
#[derive(Clone, Debug)]
pub struct Observer {
    pub frame: DirectFrame,
    pub keyframe_from_frame: Isometry3<f64>,
}

pub struct Keyframe {
    pub frame: DirectFrame,
    pub depth: DepthMap,
    pub world_from_keyframe: Sim3,
    /// The keyframe it was made from.
    pub parent: Option<usize>,
    /// Per pyramid level, rebuilt after each depth update.
    pub levels: Vec<LevelDepth>,
    /// Frames tracked against it; thinned to the kept observers when it is finished.
    pub observers: Vec<Observer>,
    pub finished: bool,
    /// While the map initialises: the first keyframe's depth at a coarse level.
    pub coarse: Option<(usize, DepthMap)>,
    /// …and at full resolution beside it, for slow motion, where it converges first.
    pub fine: Option<DepthMap>,
    /// Map revision at which it was made or last moved.
    pub revision: u64,
}

impl Keyframe {
    pub fn new(
        frame: DirectFrame,
        depth: DepthMap,
        world_from_keyframe: Sim3,
        parent: Option<usize>,
        revision: u64,
    ) -> Self {
        let mut keyframe = Keyframe {
            frame,
            depth,
            world_from_keyframe,
            parent,
            levels: Vec::new(),
            observers: Vec::new(),
            finished: false,
            coarse: None,
            fine: None,
            revision,
        };
        keyframe.rebuild_levels();
        keyframe
    }

    pub fn id(&self) -> u64 {
        self.frame.index
    }

    /// Summarises the depth map per level: the inverse-variance weighted mean over each
    /// 2ˡ×2ˡ block.
    pub fn rebuild_levels(&mut self) {
        let depth = &self.depth;
        self.levels = self
            .frame
            .levels
            .iter()
            .enumerate()
            .map(|(l, level)| {
                let block = 1usize << l;
                let mut idepth = vec![0.0f32; level.width * level.height];
                let mut var = vec![0.0f32; level.width * level.height];
                let mut points = Vec::new();
                for by in 0..level.height {
                    for bx in 0..level.width {
                        let (mut weighted, mut weights, mut n) = (0.0f32, 0.0f32, 0usize);
                        for y in by * block..((by + 1) * block).min(depth.height) {
                            for x in bx * block..((bx + 1) * block).min(depth.width) {
                                let p = depth.pixels[y * depth.width + x];
                                if p.valid {
                                    weighted += p.smoothed / p.var;
                                    weights += 1.0 / p.var;
                                    n += 1;
                                }
                            }
                        }
                        if n == 0 {
                            continue;
                        }
                        let d = weighted / weights;
                        let v = n as f32 / weights;
                        if d <= 1e-6 {
                            continue;
                        }
                        let i = by * level.width + bx;
                        idepth[i] = d;
                        var[i] = v;
                        points.push(RefPoint {
                            position: level.intrinsics.ray(bx as f64, by as f64) / f64::from(d),
                            intensity: level.intensity[i],
                            idepth: d,
                            var: v,
                        });
                    }
                }
                LevelDepth {
                    width: level.width,
                    idepth,
                    var,
                    points,
                }
            })
            .collect();
    }

    /// The keyframe's camera centre in the world.
    pub fn centre(&self) -> Vector3<f64> {
        self.world_from_keyframe.translation
    }
}
