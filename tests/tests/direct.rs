//! The `direct` SLAM plugin (LSD-SLAM after Engel et al.) on the synthetic default and the
//! real sequences, run in-process. (One plugin crate per test binary: see oracle.rs.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar_core::{
    abi::slam_module,
    map::Frame,
    metrics::trajectory::{aligned_position_errors, Alignment},
    nalgebra::Isometry3,
    roles::{Plugin, SlamBackend, SlamCommand},
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use remar_plugin_slam_direct::{Direct, DirectOptions};

fn run(config_text: &str) -> remar::report::Report {
    support::run_slam_in_process(slam_module::<Direct>(), config_text)
}

/// The acceptance on the synthetic default: initialised within 60 frames, every
/// later frame tracked, ATE ≤ 1 cm after Sim(3), and a merged cloud of ≥ 20,000 points
/// seen by ≥ 3 cameras on median.
#[test]
fn synthetic_default_initialises_tracks_every_later_frame_and_meets_the_ate_target() {
    meets_the_synthetic_targets("");
}

/// The same targets with PTAM's rotation estimator as the motion prior.
#[test]
fn the_rotation_prior_meets_the_synthetic_targets_too() {
    meets_the_synthetic_targets("[slam.direct]\nrotation_prior = true\n");
}

fn meets_the_synthetic_targets(options: &str) {
    let report = run(&format!("[dataset]\nkind = \"synthetic\"\n{options}"));
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.unwrap();
    let initialised = slam.initialised_at_frame.expect("initialised") as usize;
    assert!(initialised <= 60, "initialised at frame {initialised}");
    assert_eq!(
        slam.frames_tracked,
        300 - initialised,
        "every frame after initialisation is tracked"
    );
    assert!(slam.points >= 20_000, "{} points", slam.points);
    let trajectory = report.trajectory.unwrap();
    eprintln!(
        "direct: initialised at {initialised}, ATE {:.4} m, rotation {:.3}°, {} points",
        trajectory.ate_rmse_m, trajectory.rot_rmse_deg, slam.points
    );
    assert!(
        trajectory.ate_rmse_m <= 0.01,
        "ATE {} m",
        trajectory.ate_rmse_m
    );
}

fn short_sequence(frames: usize) -> SyntheticSequence {
    SyntheticSequence::new(SyntheticOptions {
        frames,
        ..Default::default()
    })
    .unwrap()
}

/// Runs `frames` frames; gives the tracked poses beside the true ones.
fn drive(
    direct: &mut Direct,
    sequence: &SyntheticSequence,
    frames: usize,
) -> (Vec<Isometry3<f64>>, Vec<Isometry3<f64>>) {
    direct.start(&sequence.camera).unwrap();
    let (mut estimated, mut truth) = (Vec::new(), Vec::new());
    for index in 0..frames {
        let mut frame: Frame = sequence.render(index);
        // A SLAM system under test gets neither ground truth nor depth.
        frame.ground_truth = None.into();
        frame.depth = None.into();
        let output = direct.track(&frame).unwrap();
        if let Some(pose) = output.world_from_camera.into_option() {
            estimated.push(pose.to_isometry());
            truth.push(sequence.world_from_camera[index]);
        }
    }
    direct.command(SlamCommand::Finish).unwrap();
    (estimated, truth)
}

/// The snapshot's points each have several observing cameras, every observation names a
/// camera of the map, and the merged cloud keeps most points seen by three or more.
#[test]
fn the_merged_cloud_gives_points_several_observing_cameras() {
    let sequence = short_sequence(60);
    let mut direct = Direct::new(DirectOptions::default()).unwrap();
    let (estimated, truth) = drive(&mut direct, &sequence, 60);
    let map = direct.snapshot().unwrap();
    map.validate().unwrap();
    assert!(map.points.len() >= 5_000, "{} points", map.points.len());
    let mut cameras: Vec<usize> = map.points.iter().map(|p| p.observations.len()).collect();
    cameras.sort_unstable();
    assert!(cameras[0] >= 2, "a point with one camera");
    assert!(
        cameras[cameras.len() / 2] >= 3,
        "median {} cameras",
        cameras[cameras.len() / 2]
    );
    // Points lie where the scene is: their depth in the true scale is positive and each
    // observation projects near the recorded pixel.
    for point in map.points.iter().take(2000) {
        for observation in point.observations.iter() {
            let keyframe = map.keyframe(observation.keyframe_id).unwrap();
            let in_camera = keyframe
                .world_from_camera
                .inverse()
                .transform_point(&point.position.into());
            let pixel = keyframe.camera.project(&in_camera.coords).unwrap();
            let off = (pixel.x - observation.pixel[0]).hypot(pixel.y - observation.pixel[1]);
            assert!(
                off < 3.0,
                "point {} is {off} px off in {}",
                point.id,
                observation.keyframe_id
            );
        }
    }
    // The cloud is where the scene is, in the trajectory's frame: carried into the true
    // world by the Sim(3) that fits the tracked trajectory, each point's depth along its
    // first camera's ray against the true depth there. Tracking and stereo alone leave the
    // depths about 5 % too far (median) against the tracked translations; the snapshot's
    // joint refinement brings them to 1.5 %.
    let (truth_from_estimate, _) =
        aligned_position_errors(&estimated, &truth, Alignment::Sim3).unwrap();
    let mut errors: Vec<f64> = sequence
        .point_depth_errors(&map.points, &truth_from_estimate, 10)
        .iter()
        .map(|e| e.abs())
        .collect();
    errors.sort_by(f64::total_cmp);
    let (median, p90) = (errors[errors.len() / 2], errors[errors.len() * 9 / 10]);
    eprintln!(
        "merged cloud depth error: median {:.2} %, p90 {:.2} % ({} points)",
        100.0 * median,
        100.0 * p90,
        errors.len()
    );
    assert!(median <= 0.025 && p90 <= 0.06, "median {median}, p90 {p90}");
}

fn map_of_short_run(deterministic: bool) -> String {
    let sequence = short_sequence(60);
    let mut direct = Direct::new(DirectOptions {
        deterministic,
        ..Default::default()
    })
    .unwrap();
    drive(&mut direct, &sequence, 60);
    let map = direct.snapshot().unwrap();
    let keyframes: Vec<_> = map
        .keyframes
        .iter()
        .map(|k| (k.id, k.world_from_camera))
        .collect();
    let points: Vec<_> = map
        .points
        .iter()
        .map(|p| {
            (
                p.id,
                p.position,
                p.inliers,
                p.outliers,
                p.observations.len(),
            )
        })
        .collect();
    format!("{keyframes:?}\n{points:?}")
}

#[test]
fn deterministic_mode_repeats_the_map_exactly() {
    assert_eq!(map_of_short_run(true), map_of_short_run(true));
}

#[test]
fn background_optimisation_makes_a_map_too() {
    assert!(map_of_short_run(false).len() > 1000);
}

#[test]
fn a_camera_that_stands_still_never_initialises() {
    support::assert_a_still_camera_never_initialises(slam_module::<Direct>(), "direct");
}

#[test]
fn bad_options_name_the_key() {
    let error = Direct::new(DirectOptions {
        quality_lost: 0.9,
        quality_good: 0.5,
        ..Default::default()
    })
    .err()
    .unwrap();
    assert!(
        error.message().contains("quality_lost = 0.9"),
        "{}",
        error.message()
    );
    let error = Direct::new(DirectOptions {
        huber: f64::NAN,
        ..Default::default()
    })
    .err()
    .unwrap();
    assert!(error.message().contains("huber"), "{}", error.message());
}

/// How far the first pose back after an interruption may turn from the truth (noise-free
/// synthetic scene; direct comes back 0.28–0.45° off).
const MAX_TURN_ERROR_DEG: f64 = 1.0;

/// A blank stretch, a stretch of another scene and a 0.5 s gap: lost where the scene is
/// not there, back by relocalising within five frames once it is, on the true pose.
#[test]
fn interruptions_are_lost_and_tracking_resumes_by_relocalising() {
    let sequence = short_sequence(120);
    for (interruption, stretch) in [
        (support::Interruption::Blank, 80..85),
        (support::Interruption::OtherScene, 80..85),
        (support::Interruption::Gap, 80..95),
    ] {
        let mut direct = Direct::new(DirectOptions::default()).unwrap();
        support::assert_relocalises_after(
            &mut direct,
            &sequence,
            120,
            75,
            stretch,
            interruption,
            5,
            Some(MAX_TURN_ERROR_DEG),
        );
    }
}

/// The plugin on the shared fr1_rpy window, with these `[slam.direct]` lines.
fn run_fr1_rpy(direct_options: &str) -> remar::report::Report {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    run(&format!(
        "[dataset]\nkind = \"tum\"\npath = {:?}\n[slam.direct]\n{direct_options}",
        path.display().to_string()
    ))
}

/// fr1_rpy is a hand-held rotation with little translation: the run ends, most frames are
/// tracked, and the trajectory beats standing still.
#[test]
fn tum_fr1_rpy_runs_to_the_end_with_an_honest_report() {
    let report = run_fr1_rpy("");
    let slam = report.slam.unwrap();
    assert_eq!(slam.frames, 200);
    eprintln!(
        "direct on fr1_rpy: initialised at {:?}, {} of 200 tracked, {} keyframes, {} points, {} relocalisations; trajectory {:?}; errors {:?}",
        slam.initialised_at_frame,
        slam.frames_tracked,
        slam.keyframes,
        slam.points,
        slam.relocalisations,
        report.trajectory.as_ref().map(|t| (t.ate_rmse_m, t.ate_static_m, t.rot_rmse_deg)),
        report.errors
    );
    // Measured: initialised at frame 16, 184 frames tracked, ATE 3.7 cm against 4.6 cm for
    // a camera that never moves. The targets (95 %, 2 cm, 1.5°) are not met yet.
    assert!(
        slam.frames_tracked >= 150,
        "{} frames tracked",
        slam.frames_tracked
    );
    let trajectory = report.trajectory.expect("tracked frames are evaluated");
    assert!(
        trajectory.ate_rmse_m < trajectory.ate_static_m,
        "ATE {} m is no better than standing still ({} m)",
        trajectory.ate_rmse_m,
        trajectory.ate_static_m
    );
}

/// On fr1_rpy with seed 16 the tracker loses the camera at frame 101, in a fast turn, and
/// from frame 105 the frames align well (over 75 % of the residuals fitting) with the first
/// keyframe, truly 5–8° away. Both other keyframes keep the frame within 2° of where that
/// puts it; one fits 57 % of its residuals, which tracking takes (over 50 %) but the check
/// used to refuse (under 60 %), so the camera stayed lost to the end.
#[test]
fn on_fr1_rpy_a_lost_camera_relocalises_when_its_first_keyframe_comes_back_into_view() {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    let report = run(&format!(
        "[dataset]\nkind = \"tum\"\npath = {:?}\nrange = [0, 130]\n[slam.direct]\nseed = 16\n",
        path.display().to_string()
    ));
    let slam = report.slam.unwrap();
    eprintln!(
        "fr1_rpy seed 16, frames 0-129: initialised at {:?}, {} tracked, {} relocalisations",
        slam.initialised_at_frame, slam.frames_tracked, slam.relocalisations
    );
    // Measured: initialised at frame 27, lost at 101, relocalised at 105: 99 frames tracked,
    // one relocalisation; before, 74 frames tracked and none relocalised.
    assert!(slam.relocalisations >= 1, "{slam:?}");
    assert!(
        slam.frames_tracked >= 90,
        "{} frames tracked",
        slam.frames_tracked
    );
}

/// On fr1_rpy with seed 2 the camera turns away from the first keyframe before its depth
/// converges. Handing the depth on to the frame that leaves it keeps the map going; without
/// it the map started again from random depth at frame 25 and initialised only at frame 59.
#[test]
fn on_fr1_rpy_the_first_keyframe_hands_its_depth_on_instead_of_starting_again() {
    let slam = run_fr1_rpy("seed = 2\n").slam.unwrap();
    eprintln!(
        "fr1_rpy seed 2: initialised at {:?}, {} of 200 tracked",
        slam.initialised_at_frame, slam.frames_tracked
    );
    // Measured: frame 28 and 172 frames tracked; with `init_handover_usage = 0`, frame 59
    // and 141.
    assert!(
        slam.initialised_at_frame.is_some_and(|f| f <= 35),
        "initialised at {:?}",
        slam.initialised_at_frame
    );
    assert!(
        slam.frames_tracked >= 165,
        "{} frames tracked",
        slam.frames_tracked
    );
}

/// A saved map loads into a fresh instance, which relocalises into it on the next frames;
/// a damaged manifest is refused naming the file.
#[test]
fn a_saved_map_loads_and_is_relocalised_into() {
    support::assert_a_saved_map_is_relocalised_into(
        || Direct::new(DirectOptions::default()).unwrap(),
        |direct| direct.keyframes().len(),
        &short_sequence(90),
        60,
        2,
        0.02,
    );
}
