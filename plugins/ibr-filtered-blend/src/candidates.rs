//! One frame's candidate views laid out for per-pixel batches: centres and projection
//! matrices in blocks of four views, entry by entry, so that a surface point's penalty and
//! image in every candidate are computed in vector registers rather than view by view.
use remar_core::nalgebra::{Matrix3x4, Point3};

use crate::{scene::Scene, weights::Penalties};

/// Views per block.
pub const LANES: usize = 4;

#[derive(Clone, Copy, Debug)]
struct Block {
    /// x, y and z of each view's centre.
    centre: [[f64; LANES]; 3],
    /// Entry `r * 4 + c` of each view's ideal-pinhole projection `K [R | t]`.
    projection: [[f64; LANES]; 12],
}

pub struct CandidateViews {
    /// The views' indices in the scene, in the order of every batch.
    pub indices: Vec<usize>,
    /// The last block is padded with copies of the last view.
    blocks: Vec<Block>,
}

/// A point seen from four candidates: each view's penalty, its ideal-pinhole pixel and
/// depth along its optical axis. The pixel is meaningless where the depth is not positive.
#[derive(Clone, Copy, Debug, Default)]
pub struct Seen {
    pub penalty: [f64; LANES],
    pub x: [f64; LANES],
    pub y: [f64; LANES],
    pub depth: [f64; LANES],
}

impl CandidateViews {
    pub fn new(scene: &Scene, indices: Vec<usize>) -> CandidateViews {
        let views: Vec<_> = indices
            .iter()
            .map(|&i| (scene.views[i].centre, scene.views[i].projection))
            .collect();
        CandidateViews {
            indices,
            blocks: blocks(&views),
        }
    }

    /// Penalty and image of `point` in every candidate, block by block, into `out`.
    #[inline(always)]
    pub fn see(&self, penalties: &Penalties, point: &Point3<f64>, out: &mut Vec<Seen>) {
        out.clear();
        for block in &self.blocks {
            out.push(see(block, penalties, point));
        }
    }
}

/// Views (centre, projection) in blocks of [`LANES`].
fn blocks(views: &[(Point3<f64>, Matrix3x4<f64>)]) -> Vec<Block> {
    views
        .chunks(LANES)
        .map(|chunk| {
            let lane = |i: usize| &chunk[i.min(chunk.len() - 1)];
            Block {
                centre: std::array::from_fn(|c| std::array::from_fn(|i| lane(i).0[c])),
                projection: std::array::from_fn(|e| {
                    std::array::from_fn(|i| lane(i).1[(e / 4, e % 4)])
                }),
            }
        })
        .collect()
}

#[inline(always)]
fn see(block: &Block, penalties: &Penalties, point: &Point3<f64>) -> Seen {
    let [cx, cy, cz] = &block.centre;
    let m = &block.projection;
    let (px, py, pz) = (point.x, point.y, point.z);
    let row = |r: usize| -> [f64; LANES] {
        std::array::from_fn(|i| {
            m[4 * r][i] * px + m[4 * r + 1][i] * py + m[4 * r + 2][i] * pz + m[4 * r + 3][i]
        })
    };
    let (qx, qy, qz) = (row(0), row(1), row(2));
    Seen {
        penalty: penalties.of_lanes(cx, cy, cz),
        x: std::array::from_fn(|i| qx[i] / qz[i]),
        y: std::array::from_fn(|i| qy[i] / qz[i]),
        depth: qz,
    }
}

#[cfg(test)]
mod tests {
    use remar_core::{
        nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3},
        synthetic::raster::Pinhole,
        Camera,
    };

    use super::*;
    use crate::scene::projection_of;

    #[test]
    fn blocks_give_each_views_penalty_and_projection() {
        let camera = Camera::pinhole(
            64,
            48,
            remar_core::camera::Pinhole::ideal(50.0, 52.0, 31.5, 23.5),
        );
        let pinhole = Pinhole::of(&camera);
        // Six views: one full block and one padded.
        let views: Vec<_> = (0..6)
            .map(|i| {
                let a = i as f64 * 0.3;
                let world_from_camera = Isometry3::from_parts(
                    Translation3::new(0.1 * a, -0.2, 0.05 * i as f64),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.1, a, -0.05 * a)),
                );
                (
                    Point3::from(world_from_camera.translation.vector),
                    projection_of(&pinhole, &world_from_camera.inverse()),
                )
            })
            .collect();
        let candidates = CandidateViews {
            indices: (0..views.len()).collect(),
            blocks: blocks(&views),
        };
        let point = Point3::new(0.3, -0.1, 2.0);
        let penalties = Penalties::at(&point, &Point3::new(0.0, 0.1, -0.5), 0.1);
        let mut out = Vec::new();
        candidates.see(&penalties, &point, &mut out);
        assert_eq!(out.len(), 2);
        for (i, (centre, m)) in views.iter().enumerate() {
            let (block, lane) = (&out[i / LANES], i % LANES);
            let q = m * point.to_homogeneous();
            assert_eq!(block.penalty[lane], penalties.of(centre), "{i}");
            assert!((block.depth[lane] - q.z).abs() < 1e-12, "{i}");
            assert!((block.x[lane] - q.x / q.z).abs() < 1e-9, "{i}");
            assert!((block.y[lane] - q.y / q.z).abs() < 1e-9, "{i}");
        }
    }
}
