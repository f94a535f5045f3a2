//! The `ptam` SLAM plugin on the synthetic default and the real sequences, run in-process.
//! (One plugin crate per test binary: see oracle.rs.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar_core::{
    abi::slam_module,
    dataset::{self, DatasetKind, DatasetSpec},
    map::Frame,
    nalgebra::{Isometry3, Point2, Point3},
    roles::{Plugin, SlamBackend, SlamCommand},
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use remar_plugin_slam_ptam::{Ptam, PtamOptions};

fn run(config_text: &str) -> remar::report::Report {
    support::run_slam_in_process(slam_module::<Ptam>(), config_text)
}

/// The issue's synthetic targets but accuracy: initialised within 30 frames, every later
/// frame tracked, at least 2,000 points; the trajectory figures for further checks.
fn assert_tracks_the_synthetic_default(
    report: &remar::report::Report,
) -> remar_core::metrics::trajectory::TrajectoryErrors {
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.as_ref().unwrap();
    let initialised = slam.initialised_at_frame.expect("initialised") as usize;
    assert!(initialised <= 30, "initialised at frame {initialised}");
    assert_eq!(
        slam.frames_tracked,
        300 - initialised,
        "every frame after initialisation is tracked"
    );
    assert!(slam.points >= 2000, "{} points", slam.points);
    report.trajectory.clone().unwrap()
}

#[test]
fn synthetic_default_initialises_early_tracks_every_later_frame_and_meets_the_ate_target() {
    let report = run("[dataset]\nkind = \"synthetic\"");
    let trajectory = assert_tracks_the_synthetic_default(&report);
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
    // Bundle adjustment leaves the keyframes closer to the truth than the frames were
    // tracked (0.18 mm against 1.85 mm measured).
    let keyframes = report.keyframe_trajectory.clone().unwrap();
    assert!(
        keyframes.ate_rmse_m < 0.5 * trajectory.ate_rmse_m,
        "keyframe ATE {} m, frames {} m",
        keyframes.ate_rmse_m,
        trajectory.ate_rmse_m
    );
    // Moved with the keyframes, the frames follow the adjustment part of the way (2.06 mm
    // against 2.60 mm as tracked, measured): what is left is each frame's own tracking.
    let moved = report.final_trajectory.clone().unwrap();
    assert!(
        moved.ate_rmse_m < 0.9 * trajectory.ate_rmse_m,
        "final ATE {} m, as tracked {} m",
        moved.ate_rmse_m,
        trajectory.ate_rmse_m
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

/// Mapping on its own thread (PTAM's design): runs do not repeat exactly. The 5 mm ATE
/// target is not asserted here: with frames fed as fast as they are tracked, how far
/// mapping lags, and so the accuracy, depends on the machine's load (3.5 mm alone, 6.0 mm
/// once with the other tests of this file running on 2 cores). The bench measures it with
/// frames at 30 fps; here the map must still be far better than standing still.
#[test]
fn threaded_mapping_tracks_the_synthetic_default() {
    let report = run("[dataset]\nkind = \"synthetic\"\n[slam.ptam]\ndeterministic = false");
    let trajectory = assert_tracks_the_synthetic_default(&report);
    assert!(
        trajectory.ate_rmse_m < trajectory.ate_static_m / 10.0,
        "ATE {} m against {} m standing still",
        trajectory.ate_rmse_m,
        trajectory.ate_static_m
    );
    let slam = report.slam.unwrap();
    eprintln!(
        "threaded: {} keyframes, {} points, ATE {:.4} m, rotation {:.3}°",
        slam.keyframes, slam.points, trajectory.ate_rmse_m, trajectory.rot_rmse_deg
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

/// The points of the map that the retirement rule condemns: missed or rejected more than
/// `retire_min_outliers` times, and more often than found.
fn condemned_points(map: &remar_core::map::SceneMap) -> usize {
    let min = PtamOptions::default().retire_min_outliers;
    map.points
        .iter()
        .filter(|p| p.outliers > min && p.outliers > p.inliers)
        .count()
}

/// `retire_each_frame` retires a point at the frame whose miss condemns it; by default the
/// condemned wait for the next keyframe. fr1_rpy's first 80 frames, where the camera turns
/// in place and makes no keyframe for long stretches, leave some of them waiting.
#[test]
fn retiring_at_each_frame_leaves_no_condemned_point_waiting_for_a_keyframe() {
    let map_after = |retire_each_frame: bool| {
        let mut ptam = Ptam::new(PtamOptions {
            retire_each_frame,
            ..PtamOptions::default()
        })
        .unwrap();
        let path = support::shared_dataset("tum_fr1_rpy_330_529");
        let mut spec = DatasetSpec::new(DatasetKind::Tum, &path);
        spec.range = Some([0, 80]);
        let data = dataset::open(&spec, std::path::Path::new("")).unwrap();
        ptam.start(&data.info.camera).unwrap();
        for frame in data {
            let mut frame = frame.unwrap();
            frame.ground_truth = None.into();
            ptam.track(&frame).unwrap();
        }
        ptam.snapshot().unwrap()
    };
    let (waiting, retired) = (map_after(false), map_after(true));
    assert!(condemned_points(&waiting) > 0, "nothing to retire");
    assert_eq!(condemned_points(&retired), 0);
    assert!(retired.points.len() < waiting.points.len());
}

#[test]
fn deterministic_mode_repeats_the_map_exactly() {
    assert_eq!(map_of_short_run(), map_of_short_run());
}

#[test]
fn a_camera_that_stands_still_never_initialises() {
    support::assert_a_still_camera_never_initialises(slam_module::<Ptam>(), "ptam");
}

/// The synthetic default's first 80 frames with `initialisation = "manual"` and the
/// commands `commands` (a TOML array) given as `--set pipeline.commands=…`.
fn run_manual(commands: &str) -> remar::report::Report {
    let out = tempfile::tempdir().unwrap();
    support::run_slam_in_process_into(
        slam_module::<Ptam>(),
        "[dataset]\nkind = \"synthetic\"\nrange = [0, 80]\n[slam.ptam]\ninitialisation = \"manual\"",
        &[format!("pipeline.commands={commands}")],
        out.path(),
    )
}

/// PTAM's space bar from the config: the map is made from the two frames the commands
/// name, and nothing is made without them, the report saying which command never came.
#[test]
fn manual_initialisation_takes_the_two_frames_the_commands_name() {
    let report = run_manual(
        r#"[{ frame = 4, command = "initialise-first" }, { frame = 24, command = "initialise-second" }]"#,
    );
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.as_ref().unwrap();
    assert_eq!(slam.initialised_at_frame, Some(24));
    assert_eq!(slam.frames_tracked, 80 - 24, "every later frame tracked");
    let trajectory = report.trajectory.unwrap();
    assert!(
        trajectory.ate_rmse_m <= 0.005,
        "ATE {} m",
        trajectory.ate_rmse_m
    );

    for (commands, why) in [
        ("[]", "no initialise-first command came"),
        // Its trails die before the end (or the report would say the second never came).
        (
            r#"[{ frame = 4, command = "initialise-first" }]"#,
            "initialisation = \"manual\"",
        ),
    ] {
        let report = run_manual(commands);
        let slam = report.slam.as_ref().unwrap();
        assert_eq!((slam.frames_tracked, slam.keyframes), (0, 0), "{commands}");
        assert!(
            report.errors.iter().any(|e| e.message.contains(why)),
            "{commands}: {:?}",
            report.errors
        );
    }
}

/// Commands are checked before the run: a second view needs a first one before it, and a
/// frame the dataset does not have is refused before anything is written.
#[test]
fn commands_out_of_order_or_past_the_frames_are_refused() {
    let plugin = remar::loader::LoadedPlugin::from_module(slam_module::<Ptam>(), None);
    let mut registry = remar::loader::Registry::default();
    registry.add(plugin);
    let resolve = |commands: &str| {
        let text = format!(
            "[dataset]\nkind = \"synthetic\"\nrange = [0, 40]\n[pipeline]\nslam = \"ptam\"\ncommands = {commands}\n"
        );
        let source = remar::config::Source {
            text,
            origin: "test".into(),
            base_dir: std::path::PathBuf::new(),
        };
        remar::config::resolve(&source, &[], &registry)
    };
    let error = resolve(
        r#"[{ frame = 9, command = "initialise-second" }, { frame = 12, command = "initialise-first" }]"#,
    )
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("line 6: pipeline.commands[0]: initialise-second at frame 9 needs an initialise-first at an earlier frame"),
        "{error}"
    );
    let config = resolve(r#"[{ frame = 40, command = "reset" }]"#).unwrap();
    let out = tempfile::tempdir().unwrap();
    let run_dir = out.path().join("run");
    let error = remar::pipeline::run(
        &config,
        &registry,
        &remar::pipeline::RunOptions {
            output_dir: run_dir.clone(),
            quiet: true,
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        error.contains("pipeline.commands: reset at frame 40, but the frames read are 0 to 39"),
        "{error}"
    );
    assert!(!run_dir.exists(), "nothing written");
}

/// The features the tracker used, through the SLAM trait: each is where its map point
/// really is in the frame (its first observation's pixel at the true depth, seen from the
/// frame's true pose), and `output.features` writes them all (a CSV row each) and a drawing
/// of every tracked frame.
#[test]
fn the_tracked_features_are_where_their_points_are_and_are_written_per_frame() {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 40,
        ..Default::default()
    })
    .unwrap();
    let mut ptam = Ptam::new(PtamOptions::default()).unwrap();
    ptam.start(&sequence.camera).unwrap();
    let mut last = None;
    for index in 0..40 {
        let mut frame: Frame = sequence.render(index);
        frame.ground_truth = None.into();
        frame.depth = None.into();
        let output = ptam.track(&frame).unwrap();
        let features = ptam.tracked_features();
        if output.state.is_tracked() {
            assert!(
                features.len() > 100,
                "frame {index}: {} features",
                features.len()
            );
            last = Some((index, features));
        } else {
            assert!(features.is_empty(), "frame {index}: features but no pose");
        }
    }
    let (index, features) = last.expect("tracked");
    assert_eq!(index, 39);
    let map = ptam.snapshot().unwrap();
    let camera = &sequence.camera;
    let frame_from_world = sequence.world_from_camera[index].inverse();
    let mut depths = std::collections::BTreeMap::new();
    let mut errors: Vec<f64> = features
        .iter()
        .filter_map(|f| {
            // The mapper may have retired a point since.
            let point = map.points.iter().find(|p| p.id == f.point_id)?;
            let seen = point.observations.first()?;
            let keyframe = seen.keyframe_id as usize;
            let depth = depths
                .entry(keyframe)
                .or_insert_with(|| sequence.render(keyframe).depth.into_option().unwrap());
            let pixel = Point2::new(seen.pixel[0], seen.pixel[1]);
            let z = *depth.get(pixel.x.round() as u32, pixel.y.round() as u32)?;
            let world = sequence.world_from_camera[keyframe]
                * Point3::from(camera.unproject(&pixel)? * f64::from(z));
            let truth = camera.project(&(frame_from_world * world).coords)?;
            Some((truth.x - f64::from(f.pixel[0])).hypot(truth.y - f64::from(f.pixel[1])))
        })
        .collect();
    assert!(
        errors.len() * 10 >= features.len() * 9,
        "{} of {}",
        errors.len(),
        features.len()
    );
    errors.sort_by(f64::total_cmp);
    // 1.6 px measured: the matches' own error, 39 frames from the first keyframe (a wrong
    // id, or a coarse level's pixel left unscaled, would be tens of pixels off).
    let median = errors[errors.len() / 2];
    assert!(median < 3.0, "median {median} px from the truth");
    assert!(features.iter().all(|f| f.level < 4));

    let out = tempfile::tempdir().unwrap();
    let report = support::run_slam_in_process_into(
        slam_module::<Ptam>(),
        "[dataset]\nkind = \"synthetic\"\nrange = [0, 30]",
        &["output.features=true".to_string()],
        out.path(),
    );
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let tracked = report.slam.unwrap().frames_tracked;
    let csv = std::fs::read_to_string(out.path().join("features.csv")).unwrap();
    let frames: std::collections::BTreeSet<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(frames.len(), tracked, "rows for every tracked frame");
    let drawings = std::fs::read_dir(out.path().join("features"))
        .unwrap()
        .count();
    assert_eq!(drawings, tracked);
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

/// PTAM on the first 120 synthetic frames with `interruption` over `stretch`: lost there,
/// back within five frames, and with `max_turn_error_deg` on the true pose.
fn interrupt(
    interruption: support::Interruption,
    stretch: std::ops::Range<usize>,
    max_turn_error_deg: Option<f64>,
) {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 120,
        ..Default::default()
    })
    .unwrap();
    let mut ptam = Ptam::new(PtamOptions::default()).unwrap();
    support::assert_relocalises_after(
        &mut ptam,
        &sequence,
        120,
        60,
        stretch,
        interruption,
        5,
        max_turn_error_deg,
    );
}

/// A blank stretch, a stretch of another scene and a 0.5 s gap: lost where the scene is
/// not there, back by relocalising within five frames once it is. Across the gap, where
/// the camera turned 13°, the motion model predicts the turn at the speed it had, so
/// tracking goes on from the true pose (on the panel's repeated keys and knobs, a prior
/// 12° off converged on a pose 17° off).
#[test]
fn interruptions_are_lost_and_tracking_resumes_by_relocalising() {
    interrupt(support::Interruption::Blank, 70..75, None);
    interrupt(support::Interruption::OtherScene, 70..75, None);
    interrupt(support::Interruption::Gap, 70..85, Some(1.0));
}

/// The other side of predicting a gap at the camera's speed: a camera that stood still
/// through it. Frame 69's view comes again 0.5 s later; the steady-motion prior is 12°
/// off, and the stopped camera's prior, tracked too, must win.
#[test]
fn after_a_gap_in_which_the_camera_stood_still_tracking_resumes_where_it_stopped() {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 86,
        ..Default::default()
    })
    .unwrap();
    let frame = |index: usize| {
        let mut frame = sequence.render(index);
        frame.ground_truth = None.into();
        frame.depth = None.into();
        frame
    };
    let mut ptam = Ptam::new(PtamOptions::default()).unwrap();
    ptam.start(&sequence.camera).unwrap();
    let mut last = None;
    for index in 0..70 {
        last = ptam
            .track(&frame(index))
            .unwrap()
            .world_from_camera
            .into_option();
    }
    let stopped: Isometry3<f64> = last.expect("frame 69 is tracked").into();
    let truth_turn = (sequence.world_from_camera[69].inverse() * sequence.world_from_camera[85])
        .rotation
        .angle()
        .to_degrees();
    assert!(truth_turn > 10.0, "the steady guess turns {truth_turn:.1}°");
    for index in 85..88 {
        let mut still = frame(69);
        still.index = index as u64;
        still.timestamp = sequence.timestamp(index);
        let output = ptam.track(&still).unwrap();
        assert!(
            output.state.is_tracked(),
            "frame {index}: {:?}",
            output.state
        );
        let pose: Isometry3<f64> = output.world_from_camera.into_option().unwrap().into();
        let turn = (stopped.inverse() * pose).rotation.angle().to_degrees();
        assert!(
            turn < 0.5,
            "frame {index} turned {turn:.2}° from where the camera stopped"
        );
    }
}

/// fr1_rpy turns far more than it moves: the keyframe nearest to a new one (PTAM's only
/// partner for new points) often looks elsewhere, and the map grows slowly where the camera
/// looks. Searching new points in the keyframes that share the most points as well makes
/// three times the points (876 against 272) and pins the poses better: rotation error
/// 1.56° against 2.21°, ATE 2.80 cm against 4.29 cm. (Before the two-view fit was
/// refined, nearest-only also lost tracking once, 188 frames tracked.)
#[test]
fn new_points_from_overlapping_keyframes_keep_a_turning_camera_accurate() {
    let nearest_only = run(&fr1_rpy("new_point_partners = 0"));
    let overlapping = fr1_rpy_with_defaults();
    let (near, over) = (
        nearest_only.slam.as_ref().unwrap(),
        overlapping.slam.as_ref().unwrap(),
    );
    let start = over.initialised_at_frame.expect("fr1_rpy initialises");
    assert_eq!(
        over.frames_tracked as u64,
        200 - start,
        "initialised at {start}"
    );
    assert_eq!(over.relocalisations, 0);
    assert!(
        over.points > 2 * near.points,
        "{} points against {} from the nearest keyframe only",
        over.points,
        near.points
    );
    let (near_rot, over_rot) = (
        nearest_only.trajectory.as_ref().unwrap().rot_rmse_deg,
        overlapping.trajectory.as_ref().unwrap().rot_rmse_deg,
    );
    assert!(
        over_rot + 0.3 < near_rot,
        "rotation error {over_rot:.2}° against {near_rot:.2}° from the nearest keyframe only"
    );
}

/// fr1_rpy's camera turns far more than it moves, so two views barely fix the translation
/// of the two-view fit: RANSAC samples land in several basins of its score, and which one
/// held the best raw sample used to depend on the seed (the map was made at frame 9 or at
/// 15–18, 182–191 frames tracked over seeds 1–16). Refining every good sample's fit on its
/// inliers (LO-RANSAC) finds the same best fit for every seed: the same frame, the same
/// map, and trajectories that agree to about 1e-6.
#[test]
fn the_ransac_seed_does_not_change_the_run() {
    let seeded = run(&fr1_rpy("seed = 7"));
    let default = fr1_rpy_with_defaults();
    let (a, b) = (
        seeded.slam.as_ref().unwrap(),
        default.slam.as_ref().unwrap(),
    );
    assert_eq!(a.initialised_at_frame, b.initialised_at_frame);
    assert_eq!(a.frames_tracked, b.frames_tracked);
    assert_eq!(a.keyframes, b.keyframes);
    let (a, b) = (
        seeded.trajectory.as_ref().unwrap(),
        default.trajectory.as_ref().unwrap(),
    );
    assert!(
        (a.rot_rmse_deg - b.rot_rmse_deg).abs() < 0.01,
        "rotation error {} with seed 7 against {} with seed 1",
        a.rot_rmse_deg,
        b.rot_rmse_deg
    );
}

/// fr1_rpy turns up to 6° a frame, unevenly. PTAM's rotation estimator measures each turn
/// on the small blurry images before the patches are searched. It also predicts where the
/// initialiser's corner trails go and how their patches turn, so that they survive the
/// turn: the map is made at frame 9, not 45, and with the coverage rule adding keyframes
/// as the camera turns away from the map, every later frame is tracked (191 of 200, 36
/// more than without; the same for every RANSAC seed).
#[test]
fn the_rotation_estimator_steadies_a_turning_camera() {
    let with = fr1_rpy_with_defaults().slam.clone().unwrap();
    let without = run(&fr1_rpy("rotation_estimator = false")).slam.unwrap();
    let start = with.initialised_at_frame.unwrap();
    assert!(start <= 12, "initialised at frame {start}");
    assert_eq!(with.frames_tracked as u64, 200 - start);
    let late = without.initialised_at_frame.unwrap();
    assert!(
        late > 30,
        "without the estimator, initialised at frame {late}"
    );
    assert!(
        with.frames_tracked > without.frames_tracked + 20,
        "{} frames tracked with the estimator, {} without",
        with.frames_tracked,
        without.frames_tracked
    );
}

/// PTAM adds a keyframe only where the camera has moved a tenth of the scene depth from
/// every keyframe. Turning on the spot, the camera leaves the map long before that: on
/// fr1_rpy the map made at frame 9 is lost at frame 23 and never found again. Adding a
/// keyframe once the points found fall under 80 % of the most found since the last one
/// keeps every frame tracked (22 keyframes against 2).
#[test]
fn keyframes_where_the_map_runs_out_keep_a_turning_camera_tracked() {
    let distance_only = run(&fr1_rpy("keyframe_coverage_ratio = 0")).slam.unwrap();
    let coverage = fr1_rpy_with_defaults().slam.clone().unwrap();
    let start = coverage.initialised_at_frame.unwrap();
    assert_eq!(coverage.frames_tracked as u64, 200 - start);
    assert!(
        distance_only.frames_tracked < 50,
        "{} frames tracked with PTAM's distance rule alone",
        distance_only.frames_tracked
    );
    assert!(coverage.keyframes > distance_only.keyframes + 3);
}

/// fr1_rpy's Kinect exposes its rows one after another (a rolling shutter) while the
/// camera turns at up to 90°/s, so each frame is slightly sheared. Rectifying each frame to
/// a global shutter's, at the turn rate the rotation estimator measures and a 30 ms readout,
/// from the first frames of the initialisation on, steadies the rotation. A single run is
/// chaotic (a change of rounding moves it by tenths of a degree, and start frame 0 happens
/// to be one of the few where rectifying does worse: 1.97° against 1.56°), so the gain is
/// measured over start frames 0 to 9. Measured: rotation error 1.39° against 1.74° on
/// average (over starts 0 to 29, 1.46° against 1.95°, better on 25 of 30), ATE 2.38 against
/// 3.00 cm, 93.4 % of frames tracked against 90.9 %; moved with their keyframes to where the
/// map ends (the final trajectory), ATE 1.75 cm and rotation 1.29°.
#[test]
fn rectifying_the_rolling_shutter_steadies_a_turning_camera() {
    let starts = 0..10;
    let runs = |ptam_lines: &str| -> Vec<remar::report::Report> {
        starts
            .clone()
            .map(|start| run(&fr1_rpy_from(start, ptam_lines)))
            .collect()
    };
    let (rectified, global) = (runs("rolling_shutter_readout_s = 0.03"), runs(""));
    let mean = |reports: &[remar::report::Report], figure: fn(&remar::report::Report) -> f64| {
        reports.iter().map(figure).sum::<f64>() / reports.len() as f64
    };
    let rotation = |r: &remar::report::Report| r.trajectory.as_ref().unwrap().rot_rmse_deg;
    let ate = |r: &remar::report::Report| r.trajectory.as_ref().unwrap().ate_rmse_m;
    let tracked = |r: &remar::report::Report| r.slam.as_ref().unwrap().tracked_fraction;
    let (with, without) = (mean(&rectified, rotation), mean(&global, rotation));
    assert!(
        with <= 1.5 && with + 0.25 < without,
        "mean rotation error {with:.3}° rectified against {without:.3}°"
    );
    let (with_ate, without_ate) = (mean(&rectified, ate), mean(&global, ate));
    assert!(
        with_ate < without_ate,
        "mean ATE {with_ate:.4} m rectified against {without_ate:.4} m"
    );
    let (with_tracked, without_tracked) = (mean(&rectified, tracked), mean(&global, tracked));
    assert!(
        with_tracked >= without_tracked,
        "tracked {with_tracked:.3} rectified against {without_tracked:.3}"
    );
    // The final trajectory follows the adjusted keyframes closer than the frames were tracked.
    let final_ate = mean(&rectified, |r| {
        r.final_trajectory.as_ref().unwrap().ate_rmse_m
    });
    assert!(
        final_ate < 0.85 * with_ate,
        "mean final ATE {final_ate:.4} m against {with_ate:.4} m as tracked"
    );
}

/// The fr1_rpy window with PTAM's defaults, run once for the tests that compare with it.
fn fr1_rpy_with_defaults() -> &'static remar::report::Report {
    static REPORT: std::sync::OnceLock<remar::report::Report> = std::sync::OnceLock::new();
    REPORT.get_or_init(|| run(&fr1_rpy("")))
}

/// The fr1_rpy window with the given `[slam.ptam]` lines.
fn fr1_rpy(ptam_lines: &str) -> String {
    fr1_rpy_from(0, ptam_lines)
}

/// The fr1_rpy window from frame `start` on, with the given `[slam.ptam]` lines.
fn fr1_rpy_from(start: usize, ptam_lines: &str) -> String {
    let path = support::shared_dataset("tum_fr1_rpy_330_529");
    format!(
        "[dataset]\nkind = \"tum\"\npath = {:?}\nrange = [{start}, 200]\n[slam.ptam]\n{ptam_lines}\n",
        path.display().to_string()
    )
}

/// A saved map loads into a fresh instance, which relocalises into it on the next frames;
/// a damaged manifest is refused naming the file.
#[test]
fn a_saved_map_loads_and_is_relocalised_into() {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 120,
        ..Default::default()
    })
    .unwrap();
    support::assert_a_saved_map_is_relocalised_into(
        || Ptam::new(PtamOptions::default()).unwrap(),
        |ptam| ptam.map().keyframes.len(),
        &sequence,
        90,
        2,
        0.02,
    );
}

/// The map-save round trip through the pipeline: a run over the first half of the synthetic
/// default saves its map and places the scene's elements in its frame; a second run over
/// the other half loads that map, relocalises into it, and draws those same elements where
/// the truth says they are.
#[test]
fn elements_authored_on_a_saved_map_show_in_a_later_run() {
    let folder = tempfile::tempdir().unwrap();
    let (first_out, second_out) = (folder.path().join("first"), folder.path().join("second"));
    let first = support::run_slam_in_process_into(
        slam_module::<Ptam>(),
        "[dataset]\nkind = \"synthetic\"\nrange = [0, 150]\n[instructions]\ntexture = false",
        &["pipeline.save_map=true".into()],
        &first_out,
    );
    assert!(first.errors.is_empty(), "{:?}", first.errors);
    let map = first_out.join("slam-map");
    let elements = first_out.join("instructions.json");
    assert!(map.join("manifest.json").is_file() && elements.is_file());
    // Beside the COLMAP export every run writes, not mixed into it.
    assert!(first_out.join("map/cameras.txt").is_file() && !map.join("cameras.txt").exists());

    let second = support::run_slam_in_process_into(
        slam_module::<Ptam>(),
        &format!(
            "[dataset]\nkind = \"synthetic\"\nrange = [150, 300]\n[instructions]\nfile = {:?}\ntexture = false",
            elements
        ),
        &[format!("pipeline.load_map={:?}", map.to_str().unwrap())],
        &second_out,
    );
    assert!(second.errors.is_empty(), "{:?}", second.errors);
    let slam = second.slam.as_ref().unwrap();
    let resumed = slam.initialised_at_frame.expect("tracking resumes") as usize;
    // The elements keep the reference's ids, so each is compared with the part it stands
    // for: drawn with the second run's poses from the first run's placement.
    let on_the_part = |report: &remar::report::Report| {
        report
            .overlay
            .as_ref()
            .and_then(|o| o.part_px)
            .expect("elements compared with their parts")
    };
    let (before, after) = (on_the_part(&first), on_the_part(&second));
    eprintln!(
        "second run: resumed at frame {resumed}, {} relocalisation(s), {} of 150 frames tracked; \
         elements against their parts, median/p95: first run {:.2}/{:.2} px, second {:.2}/{:.2} px",
        slam.relocalisations,
        slam.frames_tracked,
        before.median,
        before.p95,
        after.median,
        after.p95
    );
    assert!(
        slam.relocalisations >= 1 && resumed <= 152,
        "resumed at frame {resumed}"
    );
    assert_eq!(
        slam.frames_tracked,
        300 - resumed,
        "every later frame is tracked"
    );
    assert!(
        after.median <= 2.0 && after.p95 <= 5.0,
        "elements drawn median {} px, p95 {} px from their parts",
        after.median,
        after.p95
    );
}
