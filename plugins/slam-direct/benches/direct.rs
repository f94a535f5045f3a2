//! The `direct` plugin over the synthetic default (or its first N frames: `-- 120`), run
//! in release: per-frame tracking, depth-map update, keyframe creation, constraint search
//! and pose-graph times (median, p95, max), the trajectory error, the merged map's size,
//! and the process's peak memory. The targets are in issue 5; figures go in the notes.
use std::time::Instant;

use remar_core::{
    map::Frame,
    metrics::trajectory::{evaluate, Alignment},
    roles::{Plugin, SlamBackend, SlamCommand},
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use remar_plugin_slam_direct::{Direct, DirectOptions};

fn summary(name: &str, mut values: Vec<f64>) {
    if values.is_empty() {
        println!("{name:<28} (none)");
        return;
    }
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    println!(
        "{name:<28} n {:>4}  median {:>8.2} ms  p95 {:>8.2} ms  max {:>8.2} ms",
        values.len(),
        at(0.5),
        at(0.95),
        at(1.0)
    );
}

fn main() -> Result<(), String> {
    let frames = std::env::args()
        .skip(1)
        .find_map(|a| a.parse::<usize>().ok())
        .unwrap_or(300);
    let mut synthetic = SyntheticOptions {
        frames,
        ..Default::default()
    };
    if let Some(speed) = std::env::var("REMAR_SYNTH_SPEED")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        synthetic.trajectory.speed = speed;
    }
    let sequence = SyntheticSequence::new(synthetic)?;
    // `REMAR_DIRECT_OPTIONS='init_level = 1'`: options as TOML, for experiments.
    let options: DirectOptions = match std::env::var("REMAR_DIRECT_OPTIONS") {
        Ok(text) => toml::from_str(&text).map_err(|e| e.to_string())?,
        Err(_) => DirectOptions::default(),
    };
    let mut direct = Direct::new(options).map_err(|e| e.to_string())?;
    direct.start(&sequence.camera).map_err(|e| e.to_string())?;
    let mut estimated = Vec::new();
    let mut truth = Vec::new();
    let mut first_tracked = None;
    let mut total_ms = Vec::new();
    for index in 0..frames {
        let mut frame: Frame = sequence.render(index);
        let ground_truth = frame.ground_truth.into_option();
        frame.ground_truth = None.into();
        frame.depth = None.into();
        let clock = Instant::now();
        let output = direct.track(&frame).map_err(|e| e.to_string())?;
        total_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        if let (Some(pose), Some(gt)) = (output.world_from_camera.into_option(), ground_truth) {
            first_tracked.get_or_insert(index);
            estimated.push(pose.to_isometry());
            truth.push(gt.to_isometry());
        }
    }
    direct
        .command(SlamCommand::Finish)
        .map_err(|e| e.to_string())?;
    let clock = Instant::now();
    let map = direct.snapshot().map_err(|e| e.to_string())?;
    let snapshot_ms = clock.elapsed().as_secs_f64() * 1e3;
    if std::env::var_os("REMAR_DIRECT_VERBOSE").is_some() {
        for keyframe in direct.keyframes() {
            let truth = sequence
                .render(keyframe.id() as usize)
                .depth
                .into_option()
                .ok_or("depth")?;
            let mut ratios: Vec<f64> = keyframe
                .depth
                .pixels
                .iter()
                .zip(truth.data())
                .filter(|(p, &z)| p.valid && p.observations > 0 && z > 0.0)
                .map(|(p, &z)| f64::from(p.smoothed) * f64::from(z))
                .collect();
            ratios.sort_by(f64::total_cmp);
            if ratios.is_empty() {
                continue;
            }
            let scale = ratios[ratios.len() / 2];
            let mut errors: Vec<f64> = ratios.iter().map(|r| (r / scale - 1.0).abs()).collect();
            errors.sort_by(f64::total_cmp);
            println!(
                "keyframe {}: scale of its depth × truth {:.4}, of its pose {:.4}; {} confirmed pixels, relative inverse-depth error median {:.4}, p90 {:.4}",
                keyframe.id(),
                scale,
                keyframe.world_from_keyframe.scale,
                errors.len(),
                errors[errors.len() / 2],
                errors[errors.len() * 9 / 10]
            );
        }
    }
    let timings = &direct.timings;
    println!("direct on the synthetic default, {frames} frames");
    summary("track() total", total_ms);
    summary(
        "  undistort + pyramid",
        timings.frames.iter().map(|t| t[0]).collect(),
    );
    summary(
        "  alignment (tracking)",
        timings.frames.iter().map(|t| t[1]).collect(),
    );
    summary(
        "  depth-map update",
        timings.frames.iter().map(|t| t[2]).collect(),
    );
    summary("keyframe creation", timings.keyframe_ms.clone());
    summary("Sim(3) constraints", timings.constraint_ms.clone());
    summary("pose-graph optimisation", timings.pose_graph_ms.clone());
    println!("snapshot                     {snapshot_ms:.0} ms");
    println!("snapshot refinement: {:?}", direct.last_refinement);
    println!(
        "initialised at frame {:?}; {} of {frames} frames tracked; {} keyframes, {} constraints ({} loop closures)",
        first_tracked,
        estimated.len(),
        direct.keyframes().len(),
        direct.constraints().len(),
        direct.loop_closures
    );
    let mut cameras: Vec<usize> = map.points.iter().map(|p| p.observations.len()).collect();
    cameras.sort_unstable();
    println!(
        "merged map: {} points, observing cameras median {}, {} keyframes and observers",
        map.points.len(),
        cameras.get(cameras.len() / 2).copied().unwrap_or(0),
        map.keyframes.len()
    );
    if estimated.len() >= 3 {
        let errors = evaluate(&estimated, &truth, Alignment::Sim3).map_err(|e| e.to_string())?;
        if std::env::var_os("REMAR_DIRECT_VERBOSE").is_some() {
            let (_, per_frame) = remar_core::metrics::trajectory::aligned_position_errors(
                &estimated,
                &truth,
                Alignment::Sim3,
            )
            .map_err(|e| e.to_string())?;
            for (i, e) in per_frame.iter().enumerate().step_by(5) {
                println!("tracked frame {i}: position error {:.4} m", e);
            }
        }
        // The merged cloud against the true depth: each point carried into the true world
        // by the trajectory's Sim(3), then compared along the ray of its first camera.
        let (truth_from_estimate, _) = remar_core::metrics::trajectory::aligned_position_errors(
            &estimated,
            &truth,
            Alignment::Sim3,
        )
        .map_err(|e| e.to_string())?;
        let mut signed_errors = sequence.point_depth_errors(&map.points, &truth_from_estimate, 10);
        let mut depth_errors: Vec<f64> = signed_errors.iter().map(|e| e.abs()).collect();
        depth_errors.sort_by(f64::total_cmp);
        signed_errors.sort_by(f64::total_cmp);
        println!(
            "trajectory alignment scale (truth from estimate): {:.4}",
            truth_from_estimate.scaling()
        );
        if !depth_errors.is_empty() {
            let n = signed_errors.len();
            println!(
                "merged cloud signed depth error (+: too far): p10 {:+.2} %, median {:+.2} %, p90 {:+.2} %",
                100.0 * signed_errors[n / 10],
                100.0 * signed_errors[n / 2],
                100.0 * signed_errors[n * 9 / 10]
            );
            println!(
                "merged cloud depth error against the truth: median {:.2} %, p90 {:.2} % of the depth ({} points sampled)",
                100.0 * depth_errors[depth_errors.len() / 2],
                100.0 * depth_errors[depth_errors.len() * 9 / 10],
                depth_errors.len()
            );
        }
        println!(
            "ATE (Sim(3)) {:.4} m (static {:.4} m), rotation {:.3}°",
            errors.ate_rmse_m, errors.ate_static_m, errors.rot_rmse_deg
        );
    }
    if let Some(bytes) = remar_core::metrics::peak_rss_bytes() {
        println!("peak memory {:.0} MiB", bytes as f64 / (1024.0 * 1024.0));
    }
    Ok(())
}
