//! The contract every backend keeps, run against every plugin the workspace builds (see
//! `support::for_each_plugin`): a new plugin is tested here as soon as it exists.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::path::Path;

use remar::loader::LoadedPlugin;
use remar_core::{
    abi::{module_defaults, DisplayHandle, SlamHandle},
    instructions::Instructions,
    roles::Role,
    synthetic::{SyntheticOptions, SyntheticSequence},
    ErrorKind,
};
use support::{for_each_plugin, remar, shared_dataset, text};

const SMALL_SYNTHETIC: &[&str] = &[
    "--set",
    "dataset.kind=synthetic",
    "--set",
    "dataset.synthetic.frames=40",
    "--set",
    "dataset.synthetic.width=320",
    "--set",
    "dataset.synthetic.height=240",
];

fn run(out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let output = remar(&args);
    assert!(
        output.status.code().is_some(),
        "remar crashed: {}",
        text(&output)
    );
    serde_json::from_str(
        &std::fs::read_to_string(out.join("report.json"))
            .unwrap_or_else(|_| panic!("no report: {}", text(&output))),
    )
    .unwrap()
}

fn no_panics(report: &serde_json::Value) {
    for error in report["errors"].as_array().unwrap() {
        assert!(
            !error["message"].as_str().unwrap().contains("panicked"),
            "a plugin panicked: {error}"
        );
    }
}

#[test]
fn every_plugin_accepts_its_own_defaults_and_refuses_an_unknown_key() {
    for role in Role::ALL {
        for_each_plugin(role, |plugin: &LoadedPlugin| {
            let defaults = module_defaults(plugin.module).unwrap();
            let unknown = format!("{defaults}\nsurely_not_an_option = 1\n");
            let (ok, refused) = match role {
                Role::Slam => (
                    SlamHandle::new(plugin.module, &defaults).err(),
                    SlamHandle::new(plugin.module, &unknown).err(),
                ),
                Role::Display => (
                    DisplayHandle::new(plugin.module, &defaults).err(),
                    DisplayHandle::new(plugin.module, &unknown).err(),
                ),
                Role::Reconstruction => (
                    remar_core::abi::ReconstructionHandle::new(plugin.module, &defaults).err(),
                    remar_core::abi::ReconstructionHandle::new(plugin.module, &unknown).err(),
                ),
                Role::Ibr => (
                    remar_core::abi::IbrHandle::new(plugin.module, &defaults).err(),
                    remar_core::abi::IbrHandle::new(plugin.module, &unknown).err(),
                ),
            };
            assert!(ok.is_none(), "its own defaults are refused: {ok:?}");
            let refused = refused.expect("an unknown key is accepted");
            assert_eq!(refused.kind, ErrorKind::Config);
            assert!(
                refused.message().contains(&plugin.id)
                    && refused.message().contains("surely_not_an_option"),
                "{refused}"
            );
        });
    }
}

#[test]
fn every_slam_plugin_runs_a_synthetic_sequence_deterministically() {
    for_each_plugin(Role::Slam, |plugin| {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let slam = format!("pipeline.slam={}", plugin.id);
        let mut args = SMALL_SYNTHETIC.to_vec();
        args.extend(["--set", slam.as_str()]);
        let (ra, rb) = (run(a.path(), &args), run(b.path(), &args));
        no_panics(&ra);
        assert_eq!(ra["slam"]["frames"], 40);
        for key in ["frames_tracked", "keyframes", "points"] {
            assert_eq!(
                ra["slam"][key], rb["slam"][key],
                "{key} differs between identical runs"
            );
        }
        assert_eq!(
            std::fs::read(a.path().join("trajectory.tum")).unwrap(),
            std::fs::read(b.path().join("trajectory.tum")).unwrap()
        );
    });
}

#[test]
fn no_slam_plugin_makes_up_a_map_from_a_camera_that_does_not_move() {
    let euroc = shared_dataset("euroc_v101_start");
    for_each_plugin(Role::Slam, |plugin| {
        let out = tempfile::tempdir().unwrap();
        let (slam, path) = (
            format!("pipeline.slam={}", plugin.id),
            format!("dataset.path={}", euroc.display()),
        );
        let report = run(
            out.path(),
            &[
                "--set",
                "dataset.kind=euroc",
                "--set",
                &path,
                "--set",
                &slam,
            ],
        );
        no_panics(&report);
        assert_eq!(report["slam"]["points"], 0, "{}", report["slam"]);
    });
}

#[test]
fn every_display_plugin_draws_over_a_frame_and_refuses_a_mismatched_one() {
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 2,
        width: 160,
        height: 120,
        ..Default::default()
    })
    .unwrap();
    let frame = sequence.render(1);
    let world_from_camera = remar_core::Se3::from_isometry(&sequence.world_from_camera[1]);
    let instructions: Instructions = sequence.scene.instructions.clone();
    for_each_plugin(Role::Display, |plugin| {
        let mut display = DisplayHandle::new(plugin.module, "").unwrap();
        display.set_instructions(&instructions).unwrap();
        let drawn = display
            .draw_over_frame(
                &frame.image,
                &sequence.camera,
                &world_from_camera,
                0.5,
                None,
            )
            .unwrap();
        assert_eq!((drawn.width(), drawn.height()), (160, 120));
        assert_ne!(
            drawn, frame.image,
            "nothing was drawn although the elements are in view"
        );
        let wrong = remar_core::RgbImage::filled(10, 10, [0, 0, 0]);
        let error = display
            .draw_over_frame(&wrong, &sequence.camera, &world_from_camera, 0.5, None)
            .unwrap_err();
        assert_ne!(error.kind, ErrorKind::Panic, "{error}");
    });
}

#[test]
fn every_combination_of_slam_reconstruction_and_display_runs_on_the_synthetic_scene() {
    let instructions = tempfile::tempdir().unwrap();
    let file = instructions.path().join("instructions.json");
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 1,
        width: 64,
        height: 48,
        ..Default::default()
    })
    .unwrap();
    std::fs::write(&file, sequence.scene.instructions.to_json()).unwrap();
    for combination in support::combinations(&[Role::Slam, Role::Reconstruction, Role::Display]) {
        let out = tempfile::tempdir().unwrap();
        let mut sets: Vec<String> = combination
            .iter()
            .map(|(role, id)| format!("pipeline.{role}={id}"))
            .collect();
        sets.push(format!("instructions.file={}", file.display()));
        let mut args = SMALL_SYNTHETIC.to_vec();
        for set in &sets {
            args.extend(["--set", set.as_str()]);
        }
        let report = run(out.path(), &args);
        assert!(
            report["errors"].as_array().unwrap().is_empty(),
            "{combination:?}: {}",
            report["errors"]
        );
        if combination.iter().any(|(role, _)| *role == Role::Display)
            && report["slam"]["frames_tracked"].as_u64().unwrap_or(0) > 0
        {
            assert!(
                out.path()
                    .join("overlay")
                    .read_dir()
                    .unwrap()
                    .next()
                    .is_some(),
                "{combination:?}: no overlay frames"
            );
        }
    }
}
