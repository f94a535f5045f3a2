//! The `ptam` plugin over the synthetic default (or its first N frames: `-- 120`), run in
//! release: the tracker's stage times (pyramid + FAST, coarse, fine, pose), bundle
//! adjustment per keyframe and at the end, the trajectory error and the process's peak
//! memory. `-- threaded` runs mapping on its own thread with frames fed at 30 fps as a live
//! camera gives them: a frame that arrives while the tracker is busy is dropped (the
//! tracker takes the newest), and keyframes deferred while mapping was behind are counted. The
//! targets are in issue 4; figures go in the notes. Last, the cost per frame of rolling-shutter
//! rectification. Pin to one core with `taskset -c 0`
//! for the tracking figures.
use std::time::{Duration, Instant};

use remar_core::{
    features::sbi,
    map::Frame,
    metrics::{
        trajectory::{evaluate, Alignment},
        Summary,
    },
    nalgebra::Vector3,
    roles::{Plugin, SlamBackend, SlamCommand},
    rolling_shutter::Rectifier,
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use remar_plugin_slam_ptam::{Ptam, PtamOptions};

fn print(name: &str, values: &[f64]) {
    match Summary::of(values) {
        Some(s) => println!(
            "{name:<26} n {:>4}  median {:>8.2} ms  p95 {:>8.2} ms  max {:>8.2} ms",
            values.len(),
            s.median,
            s.p95,
            s.max
        ),
        None => println!("{name:<26} (none)"),
    }
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames = args
        .iter()
        .find_map(|a| a.parse::<usize>().ok())
        .unwrap_or(300);
    let threaded = args.iter().any(|a| a == "threaded");
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames,
        ..Default::default()
    })?;
    // Rendering a synthetic frame takes longer than a camera's 33 ms: render them all first.
    let rendered: Vec<(Frame, Option<remar_core::Se3>)> = (0..frames)
        .map(|index| {
            let mut frame: Frame = sequence.render(index);
            let truth = frame.ground_truth.into_option();
            frame.ground_truth = None.into();
            frame.depth = None.into();
            (frame, truth)
        })
        .collect();
    let mut ptam = Ptam::new(PtamOptions {
        deterministic: !threaded,
        ..Default::default()
    })
    .map_err(|e| e.to_string())?;
    ptam.start(&sequence.camera).map_err(|e| e.to_string())?;
    let period = Duration::from_secs_f64(1.0 / 30.0);
    let (mut estimated, mut truth) = (Vec::new(), Vec::new());
    let (mut first_tracked, mut total_ms, mut dropped) = (None, Vec::new(), 0usize);
    let start = Instant::now();
    let mut index = 0;
    while index < frames {
        let (frame, ground_truth) = &rendered[index];
        let clock = Instant::now();
        let output = ptam.track(frame).map_err(|e| e.to_string())?;
        total_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        if let (Some(pose), Some(gt)) = (output.world_from_camera.into_option(), ground_truth) {
            first_tracked.get_or_insert(index);
            estimated.push(pose.to_isometry());
            truth.push(gt.to_isometry());
        }
        if !threaded {
            index += 1;
            continue;
        }
        // A live camera: frame i arrives at i / 30 s, and a busy tracker takes the newest
        // frame when it is free; the ones in between are dropped.
        let newest = (start.elapsed().as_secs_f64() / period.as_secs_f64()) as usize;
        if newest > index + 1 {
            dropped += (newest - index - 1).min(frames.saturating_sub(index + 1));
            index = newest;
        } else {
            index += 1;
            let arrival = start + period * index as u32;
            if let Some(wait) = arrival.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    }
    let clock = Instant::now();
    ptam.command(SlamCommand::Finish)
        .map_err(|e| e.to_string())?;
    let finish_ms = clock.elapsed().as_secs_f64() * 1e3;
    let map = ptam.snapshot().map_err(|e| e.to_string())?;
    let timings = ptam.timings();
    println!(
        "ptam on the synthetic default, {frames} frames, mapping {}",
        if threaded {
            "on its own thread, frames at 30 fps"
        } else {
            "in step (deterministic)"
        }
    );
    print("track() total", &total_ms);
    let stage = |k: usize| timings.frames.iter().map(|t| t[k]).collect::<Vec<_>>();
    print("  pyramid + FAST", &stage(0));
    print("  coarse stage", &stage(1));
    print("  fine stage", &stage(2));
    print("  pose", &stage(3));
    let ba = &timings.bundle_adjustment;
    print("local BA per keyframe", &ba.local_ba_ms);
    print("global BA", &ba.global_ba_ms);
    println!(
        "Finish (queue drained, final global BA) {finish_ms:.0} ms; {} idle global BAs cut short by a keyframe",
        ba.global_ba_aborted
    );
    if threaded {
        println!(
            "frames dropped as a live camera would (the tracker busy when they arrived): {dropped} of {frames}; \
             keyframes deferred (mapping queue full): {}; longest queue {}",
            timings.keyframes_deferred, timings.max_queue
        );
    }
    println!(
        "initialised at frame {:?}; {} of {frames} frames tracked; {} keyframes, {} points",
        first_tracked,
        estimated.len(),
        map.keyframes.len(),
        map.points.len()
    );
    if estimated.len() >= 3 {
        let errors = evaluate(&estimated, &truth, Alignment::Sim3).map_err(|e| e.to_string())?;
        println!(
            "ATE (Sim(3)) {:.4} m (static {:.4} m), rotation {:.3}°",
            errors.ate_rmse_m, errors.ate_static_m, errors.rot_rmse_deg
        );
    }
    // What `rolling_shutter_readout_s` adds (the synthetic frames are a global shutter's,
    // so the runs above leave it off), at fr1_rpy's typical 90°/s: per frame, the raw
    // frame's small blurry image for the turn rate, the source map and the grey frame
    // resampled; per keyframe, its colour image.
    let rectifier = Rectifier::new(&sequence.camera, 0.03);
    let (frame, _) = &rendered[frames / 2];
    let turn_rate = Vector3::new(0.5, 1.2, 0.7);
    let grey = frame.image.to_gray();
    let (mut sbi_ms, mut grey_ms, mut colour_ms) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..50 {
        let clock = Instant::now();
        std::hint::black_box(sbi::small_blurry_image(&grey));
        sbi_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        let clock = Instant::now();
        let map = rectifier
            .source_map(grey.width(), grey.height(), &turn_rate)
            .ok_or("no rectification")?;
        std::hint::black_box(map.gray(&grey));
        grey_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        let clock = Instant::now();
        std::hint::black_box(map.rgb(&frame.image));
        colour_ms.push(clock.elapsed().as_secs_f64() * 1e3);
    }
    print("rolling shutter: raw SBI", &sbi_ms);
    print("  grey frame rectified", &grey_ms);
    print("  keyframe colour", &colour_ms);
    if let Some(bytes) = remar_core::metrics::peak_rss_bytes() {
        println!("peak memory {:.0} MiB", bytes as f64 / (1024.0 * 1024.0));
    }
    Ok(())
}
