//! Reconstruction timings on SLAM-like maps of the synthetic panel: a full build per size
//! (and its steps), and an update adding 5 % new points against a rebuild, with the max-flow
//! share of each (the update's resumes from the earlier flow).
//! `cargo bench -p remar-plugin-recon-graphcut [-- POINTS…] [-- build]` (`build`: the builds only)
mod panel;

use std::time::Instant;

use remar_core::{map::SceneMap, roles::Plugin};
use remar_plugin_recon_graphcut::{GraphCut, Options, Update};

fn main() {
    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let sizes = if sizes.is_empty() {
        vec![10_000, 100_000]
    } else {
        sizes
    };
    let builds_only = std::env::args().any(|a| a == "build");
    const RAYS: usize = 10;
    println!("points  rays      tets  total_s  model_s  maxflow_s  manifold_s  surface_s  triangles  carved");
    for &n in &sizes {
        let map = panel::panel_map(n, RAYS, 1);
        let Ok(mut plugin) = GraphCut::new(Options::default()) else {
            return;
        };
        let start = Instant::now();
        let result = match plugin.build_reconstruction(&map) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("{n} points: {}", e.message());
                continue;
            }
        };
        let total = start.elapsed().as_secs_f64();
        let t = &result.timings;
        println!(
            "{n:>6} {:>5} {:>9} {total:>8.3} {:>8.3} {:>10.3} {:>11.3} {:>10.3} {:>10} {:>7}",
            result.rays,
            result.tetrahedra,
            t.model_s,
            t.maxflow_s,
            t.manifold_s,
            t.surface_s,
            result.mesh.triangles.len(),
            result.carved
        );
    }
    if builds_only {
        print_peak_rss();
        return;
    }
    println!();
    println!("points  new_points  update_s  rebuild_s  ratio  update_maxflow_s  rebuild_maxflow_s  rewalked_rays");
    for &n in &sizes {
        let full = panel::panel_map(n, RAYS, 1);
        // An earlier snapshot of the same map without 5 % of its points: either spread over
        // the scene, or (as when the camera reaches a new part) the 5 % of largest x.
        let mut by_x: Vec<usize> = (0..n).collect();
        by_x.sort_by(|&a, &b| full.points[a].position[0].total_cmp(&full.points[b].position[0]));
        let spread: Vec<usize> = (0..n).filter(|i| i % 20 == 19).collect();
        let local: Vec<usize> = by_x[n - n / 20..].to_vec();
        for (kind, missing) in [("spread", spread), ("local", local)] {
            let mut absent = vec![false; n];
            for &i in &missing {
                absent[i] = true;
            }
            let mut earlier: SceneMap = full.clone();
            earlier.points = full
                .points
                .iter()
                .enumerate()
                .filter(|(i, _)| !absent[*i])
                .map(|(_, p)| p.clone())
                .collect::<Vec<_>>()
                .into();
            let (Ok(mut incremental), Ok(mut fresh)) = (
                GraphCut::new(Options::default()),
                GraphCut::new(Options::default()),
            ) else {
                return;
            };
            if incremental.build_reconstruction(&earlier).is_err() {
                continue;
            }
            let start = Instant::now();
            let Ok(updated) = incremental.update_reconstruction(&full) else {
                continue;
            };
            let update_s = start.elapsed().as_secs_f64();
            let start = Instant::now();
            let Ok(rebuilt) = fresh.build_reconstruction(&full) else {
                continue;
            };
            let rebuild_s = start.elapsed().as_secs_f64();
            let rewalked = match &incremental.last_update {
                Some(Update::Incremental {
                    rewalked,
                    rewalked_partly,
                    ..
                }) => format!("{rewalked} ({rewalked_partly} partly)"),
                other => format!("{other:?}"),
            };
            println!(
                "{n:>6} {kind:>11} {update_s:>9.3} {rebuild_s:>10.3} {:>6.2} {:>17.3} {:>18.3} {rewalked:>22}",
                update_s / rebuild_s,
                updated.timings.maxflow_s,
                rebuilt.timings.maxflow_s,
            );
        }
    }
    print_peak_rss();
}

/// The process's peak resident memory (maps, models with their ray paths, meshes).
fn print_peak_rss() {
    if let Some(bytes) = remar_core::metrics::peak_rss_bytes() {
        println!("\npeak RSS {:.0} MiB", bytes as f64 / (1024.0 * 1024.0));
    }
}
