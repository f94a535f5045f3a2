//! `remar bench`: speed measurements that are reported, not asserted in tests.
use std::time::Instant;

use remar_core::{
    delaunay::Delaunay3, metrics::mesh::sample_surface, nalgebra::Point3, rng::Pcg32,
    synthetic::scene,
};

pub struct DelaunayTiming {
    pub kind: &'static str,
    pub points: usize,
    pub seconds: f64,
    pub tetrahedra: usize,
}

/// Delaunay of `n` uniform random points and of `n` points sampled on the synthetic scene's
/// surfaces with 1 mm noise (how SLAM points are spread).
pub fn delaunay(n: usize, seed: u64) -> anyhow::Result<Vec<DelaunayTiming>> {
    let mut rng = Pcg32::new(seed, 1);
    let random: Vec<[f64; 3]> = (0..n)
        .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
        .collect();
    let truth = scene::control_panel(seed).mesh;
    let tris: Vec<[Point3<f64>; 3]> = truth
        .triangles
        .iter()
        .map(|t| t.map(|i| Point3::from(truth.positions[i as usize].map(f64::from))))
        .collect();
    let surface: Vec<[f64; 3]> = sample_surface(&tris, n, seed)
        .into_iter()
        .map(|p| {
            [
                p.x + 0.001 * rng.gaussian(),
                p.y + 0.001 * rng.gaussian(),
                p.z + 0.001 * rng.gaussian(),
            ]
        })
        .collect();
    let mut out = Vec::new();
    for (kind, points) in [("random", random), ("surface", surface)] {
        let start = Instant::now();
        let triangulation = Delaunay3::new(&points)?;
        let seconds = start.elapsed().as_secs_f64();
        out.push(DelaunayTiming {
            kind,
            points: points.len(),
            seconds,
            tetrahedra: triangulation.finite_tets().count(),
        });
    }
    Ok(out)
}
