//! The `ptam` SLAM plugin on the synthetic default and the real sequences, run in-process.
//! (One plugin crate per test binary: see oracle.rs.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar_core::{
    abi::slam_module,
    map::Frame,
    roles::{Plugin, SlamBackend, SlamCommand},
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use remar_plugin_slam_ptam::{Ptam, PtamOptions};

fn run(config_text: &str) -> remar::report::Report {
    support::run_slam_in_process(slam_module::<Ptam>(), config_text)
}

#[test]
fn synthetic_default_initialises_early_tracks_every_later_frame_and_meets_the_ate_target() {
    let report = run("[dataset]\nkind = \"synthetic\"");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.unwrap();
    let initialised = slam.initialised_at_frame.expect("initialised") as usize;
    assert!(initialised <= 30, "initialised at frame {initialised}");
    assert_eq!(
        slam.frames_tracked,
        300 - initialised,
        "every frame after initialisation is tracked"
    );
    assert!(slam.points >= 2000, "{} points", slam.points);
    let trajectory = report.trajectory.unwrap();
    assert!(
        trajectory.ate_rmse_m <= 0.005,
        "ATE {} m",
        trajectory.ate_rmse_m
    );
    assert!(
        trajectory.rot_rmse_deg <= 0.5,
        "rotation RMSE {}°",
        trajectory.rot_rmse_deg
    );
    // The scene's elements, carried into the SLAM frame by the run's Sim(3), drawn with the
    // tracked poses against the true ones.
    let overlay = report.overlay.expect("the reference elements are placed");
    let reprojection = overlay.reprojection_px.expect("anchors compared");
    let jitter = overlay.jitter_px.expect("consecutive frames compared");
    eprintln!(
        "overlay: reprojection median {:.2} px, p95 {:.2} px; jitter median {:.2} px, p95 {:.2} px",
        reprojection.median, reprojection.p95, jitter.median, jitter.p95
    );
    assert!(
        reprojection.median <= 2.0 && reprojection.p95 <= 5.0,
        "anchor reprojection median {} px, p95 {} px",
        reprojection.median,
        reprojection.p95
    );
}

/// The plugin driven directly over a short synthetic sequence: the snapshot as JSON.
fn map_of_short_run() -> String {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 60,
        ..Default::default()
    })
    .unwrap();
    let mut ptam = Ptam::new(PtamOptions::default()).unwrap();
    ptam.start(&sequence.camera).unwrap();
    for index in 0..60 {
        let mut frame: Frame = sequence.render(index);
        // A SLAM system under test gets neither ground truth nor depth.
        frame.ground_truth = None.into();
        frame.depth = None.into();
        ptam.track(&frame).unwrap();
    }
    ptam.command(SlamCommand::Finish).unwrap();
    let map = ptam.snapshot().unwrap();
    assert!(map.points.len() > 300, "{} points", map.points.len());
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
                p.observations
                    .iter()
                    .map(|o| (o.keyframe_id, o.pixel))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    format!("{keyframes:?}\n{points:?}")
}

#[test]
fn deterministic_mode_repeats_the_map_exactly() {
    assert_eq!(map_of_short_run(), map_of_short_run());
}

#[test]
fn a_camera_that_stands_still_never_initialises() {
    support::assert_a_still_camera_never_initialises(slam_module::<Ptam>(), "ptam");
}

#[test]
fn bad_options_name_the_key() {
    let error = Ptam::new(PtamOptions {
        quality_lost: 0.5,
        quality_good: 0.3,
        ..Default::default()
    })
    .err()
    .unwrap();
    assert!(
        error.message().contains("quality_lost = 0.5"),
        "{}",
        error.message()
    );
    let error = Ptam::new(PtamOptions {
        init_baseline: f64::NAN,
        ..Default::default()
    })
    .err()
    .unwrap();
    assert!(
        error.message().contains("init_baseline"),
        "{}",
        error.message()
    );
}

#[test]
fn a_blank_frame_is_lost_and_tracking_resumes_by_relocalising() {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 120,
        ..Default::default()
    })
    .unwrap();
    let mut ptam = Ptam::new(PtamOptions::default()).unwrap();
    support::assert_relocalises_after_a_blank_stretch(&mut ptam, &sequence, 120, 60, 70..75, 5);
}

/// On the first 60 frames of fr1_rpy (a nearly pure rotation), an early two-view fit
/// explains about a third of the trails: initialising from it makes a map lost within ten
/// frames. `init_min_inlier_share` refuses it and waits for a fit that holds.
#[test]
fn a_weak_two_view_fit_does_not_initialise() {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    let config = |share: f64| {
        format!(
            "[dataset]\nkind = \"tum\"\npath = {:?}\nrange = [0, 60]\n[slam.ptam]\ninit_min_inlier_share = {share}\n",
            path.display().to_string()
        )
    };
    let weak = run(&config(0.0)).slam.unwrap();
    let guarded = run(&config(0.5)).slam.unwrap();
    let weak_start = weak
        .initialised_at_frame
        .expect("the unguarded run initialises");
    assert!(weak_start < 20, "unguarded: initialised at {weak_start}");
    assert!(
        guarded.initialised_at_frame.is_none_or(|f| f > 30),
        "guarded: initialised at {:?}",
        guarded.initialised_at_frame
    );
    // The unguarded map is lost soon after it is made; the guarded one keeps tracking.
    assert!(
        weak.frames_tracked < 20,
        "unguarded: {} frames tracked",
        weak.frames_tracked
    );
    assert!(
        guarded.frames_tracked > weak.frames_tracked,
        "guarded {} against unguarded {} frames tracked",
        guarded.frames_tracked,
        weak.frames_tracked
    );
}
