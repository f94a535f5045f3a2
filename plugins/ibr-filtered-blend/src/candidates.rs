//! One frame's candidate views laid out for per-pixel batches: their centres and projection
//! matrices entry by entry, so that a surface point's penalty and image in every candidate
//! are computed two views at a time in vector registers rather than one by one.
use remar_core::nalgebra::Point3;

use crate::{scene::Scene, weights::Centres};

pub struct CandidateViews {
    /// The views' indices in the scene, in the order of every batch.
    pub indices: Vec<usize>,
    pub centres: Centres,
    /// Entry `r * 4 + c` of each view's ideal-pinhole projection `K [R | t]`.
    projection: [Vec<f64>; 12],
}

/// A point's image in each candidate view: ideal-pinhole pixel and depth along the view's
/// optical axis. The pixel is meaningless where the depth is not positive.
#[derive(Default)]
pub struct Projected {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub depth: Vec<f64>,
}

impl CandidateViews {
    pub fn new(scene: &Scene, indices: Vec<usize>) -> CandidateViews {
        let centres = Centres::new(indices.iter().map(|&i| &scene.views[i].centre));
        let projection = std::array::from_fn(|entry| {
            indices
                .iter()
                .map(|&i| scene.views[i].projection[(entry / 4, entry % 4)])
                .collect()
        });
        CandidateViews {
            indices,
            centres,
            projection,
        }
    }

    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// `point`'s image in every candidate, in `indices` order.
    pub fn project(&self, point: &Point3<f64>, out: &mut Projected) {
        let n = self.len();
        for v in [&mut out.x, &mut out.y, &mut out.depth] {
            v.clear();
            v.resize(n, 0.0);
        }
        // Every slice cut to the same length, so the loop runs without bounds checks.
        let m: [&[f64]; 12] = std::array::from_fn(|e| &self.projection[e][..n]);
        let (xs, ys, zs) = (&mut out.x[..n], &mut out.y[..n], &mut out.depth[..n]);
        let (px, py, pz) = (point.x, point.y, point.z);
        for i in 0..n {
            let qx = m[0][i] * px + m[1][i] * py + m[2][i] * pz + m[3][i];
            let qy = m[4][i] * px + m[5][i] * py + m[6][i] * pz + m[7][i];
            let qz = m[8][i] * px + m[9][i] * py + m[10][i] * pz + m[11][i];
            xs[i] = qx / qz;
            ys[i] = qy / qz;
            zs[i] = qz;
        }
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
    fn batch_projection_matches_each_matrix() {
        let camera = Camera::pinhole(
            64,
            48,
            remar_core::camera::Pinhole::ideal(50.0, 52.0, 31.5, 23.5),
        );
        let pinhole = Pinhole::of(&camera);
        let poses: Vec<Isometry3<f64>> = (0..5)
            .map(|i| {
                let a = i as f64 * 0.3;
                Isometry3::from_parts(
                    Translation3::new(0.1 * a, -0.2, 0.05 * i as f64),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.1, a, -0.05 * a)),
                )
            })
            .collect();
        let matrices: Vec<_> = poses.iter().map(|p| projection_of(&pinhole, p)).collect();
        let views = CandidateViews {
            indices: (0..poses.len()).collect(),
            centres: Centres::new(&[]),
            projection: std::array::from_fn(|e| {
                matrices.iter().map(|m| m[(e / 4, e % 4)]).collect()
            }),
        };
        let point = Point3::new(0.3, -0.1, 2.0);
        let mut out = Projected::default();
        views.project(&point, &mut out);
        for (i, m) in matrices.iter().enumerate() {
            let q = m * point.to_homogeneous();
            assert!((out.depth[i] - q.z).abs() < 1e-12);
            assert!((out.x[i] - q.x / q.z).abs() < 1e-9, "{i}");
            assert!((out.y[i] - q.y / q.z).abs() < 1e-9, "{i}");
        }
    }
}
