//! Shared by the cross-crate tests: builds the `remar` binary and the plugin libraries once
//! per test binary (cargo test does not build cdylibs), and lays out plugin folders.
#![allow(dead_code)]
use std::{
    path::{Path, PathBuf},
    process::{Command, Output},
    sync::OnceLock,
};

pub const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

pub struct Artifacts {
    pub bin_dir: PathBuf,
}

/// Builds the host and the plugin libraries with the profile the tests run under.
pub fn artifacts() -> &'static Artifacts {
    static BUILT: OnceLock<Artifacts> = OnceLock::new();
    BUILT.get_or_init(|| {
        let release = !cfg!(debug_assertions);
        // The whole workspace, so that every plugin crate is built and covered by the
        // cross-backend tests the moment it exists.
        let mut command = Command::new(env!("CARGO"));
        command
            .current_dir(WORKSPACE)
            .args(["build", "--quiet", "--workspace"]);
        if release {
            command.arg("--release");
        }
        let status = command
            .status()
            .expect("run cargo build for the test plugins");
        assert!(
            status.success(),
            "cargo build of the host and the test plugins failed"
        );
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(WORKSPACE).join("target"));
        let bin_dir = target.join(if release { "release" } else { "debug" });
        Artifacts { bin_dir }
    })
}

/// Path of a built library by crate name.
pub fn library(crate_name: &str) -> PathBuf {
    let file = format!(
        "{}{}{}",
        std::env::consts::DLL_PREFIX,
        crate_name.replace('-', "_"),
        std::env::consts::DLL_SUFFIX
    );
    artifacts().bin_dir.join(file)
}

/// A fresh folder holding the given test libraries under plugin file names
/// (`(crate, plugin name)`), so the host's search finds them.
pub fn plugin_dir(libraries: &[(&str, &str)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temporary plugin folder");
    for (crate_name, name) in libraries {
        let file = format!(
            "{}remar_plugin_{}{}",
            std::env::consts::DLL_PREFIX,
            name,
            std::env::consts::DLL_SUFFIX
        );
        std::fs::copy(library(crate_name), dir.path().join(file)).expect("copy test plugin");
    }
    dir
}

/// Runs the built `remar` with the given arguments from the workspace root, with an empty
/// REMAR_PLUGIN_PATH so only the folders the test names (and the binary's own) count.
pub fn remar(args: &[&str]) -> Output {
    remar_with_env(args, &[])
}

/// `remar` as above with further environment variables.
pub fn remar_with_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    Command::new(artifacts().bin_dir.join("remar"))
        .current_dir(WORKSPACE)
        .env("REMAR_PLUGIN_PATH", "")
        .env("RUST_BACKTRACE", "0")
        .envs(env.iter().copied())
        .args(args)
        .output()
        .expect("run remar")
}

pub fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// A dataset from ../shared/datasets; a test that needs one fails, naming the path, when it
/// is not there.
pub fn shared_dataset(name: &str) -> PathBuf {
    let path = Path::new(WORKSPACE)
        .join("..")
        .join("shared")
        .join("datasets")
        .join(name);
    assert!(
        path.is_dir(),
        "dataset {} is missing: the tests need ../shared/datasets beside the repository",
        path.display()
    );
    path
}

/// Every real plugin the workspace builds (`remar-plugin-*`; not the test plugins), loaded
/// from the build folder.
pub fn built_plugins() -> Vec<remar::loader::LoadedPlugin> {
    let registry = remar::loader::Registry::discover(&[artifacts().bin_dir.clone()]);
    assert!(
        registry.failures.is_empty(),
        "plugins failed to load: {:?}",
        registry.failures
    );
    assert!(
        !registry.plugins.is_empty(),
        "no plugins built in {}",
        artifacts().bin_dir.display()
    );
    registry.plugins
}

/// Runs `body` for every built plugin of `role`, and fails naming each plugin whose body
/// failed, so one broken backend does not hide another.
pub fn for_each_plugin(role: remar_core::roles::Role, body: impl Fn(&remar::loader::LoadedPlugin)) {
    let plugins: Vec<_> = built_plugins()
        .into_iter()
        .filter(|p| p.role == role)
        .collect();
    let mut failures = Vec::new();
    for plugin in &plugins {
        if let Err(panic) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(plugin)))
        {
            let message = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            failures.push(format!("{}: {message}", plugin.id));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} {role} plugins failed:\n{}",
        failures.len(),
        plugins.len(),
        failures.join("\n")
    );
}

/// Every combination of one built plugin per listed role (roles without plugins are left
/// out), as `(role, id)` lists.
pub fn combinations(
    roles: &[remar_core::roles::Role],
) -> Vec<Vec<(remar_core::roles::Role, String)>> {
    let plugins = built_plugins();
    let mut all: Vec<Vec<(remar_core::roles::Role, String)>> = vec![Vec::new()];
    for role in roles {
        let ids: Vec<String> = plugins
            .iter()
            .filter(|p| p.role == *role)
            .map(|p| p.id.clone())
            .collect();
        if ids.is_empty() {
            continue;
        }
        all = all
            .into_iter()
            .flat_map(|c| {
                ids.iter().map(move |id| {
                    let mut d = c.clone();
                    d.push((*role, id.clone()));
                    d
                })
            })
            .collect();
    }
    all
}

/// Runs the pipeline in-process with one SLAM module (linked into the test binary) and the
/// config text, the module's id as `pipeline.slam`; the report.
pub fn run_slam_in_process(
    module: remar_core::abi::PluginModuleRef,
    config_text: &str,
) -> remar::report::Report {
    let out = tempfile::tempdir().expect("temporary run folder");
    run_slam_in_process_into(module, config_text, &[], out.path())
}

/// As [`run_slam_in_process`], with `--set` assignments, the run's files written to `out`.
pub fn run_slam_in_process_into(
    module: remar_core::abi::PluginModuleRef,
    config_text: &str,
    assignments: &[String],
    out: &Path,
) -> remar::report::Report {
    let plugin = remar::loader::LoadedPlugin::from_module(module, None);
    let text = format!("{config_text}\n[pipeline]\nslam = {:?}\n", plugin.id);
    let mut registry = remar::loader::Registry::default();
    registry.add(plugin);
    let config = remar::config::resolve(
        &remar::config::Source {
            text,
            origin: "test".into(),
            base_dir: PathBuf::new(),
        },
        assignments,
        &registry,
    )
    .expect("the test config resolves");
    remar::pipeline::run(
        &config,
        &registry,
        &remar::pipeline::RunOptions {
            output_dir: out.to_path_buf(),
            quiet: true,
        },
    )
    .expect("the pipeline runs")
    .report
}

/// The Khronos validator (npm `gltf-validator`), installed under target/ on first use.
pub fn gltf_validator() -> std::path::PathBuf {
    let prefix = Path::new(WORKSPACE).join("target").join("gltf-validator");
    let module = prefix.join("node_modules");
    if !module.join("gltf-validator").is_dir() {
        let status = std::process::Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--prefix"])
            .arg(&prefix)
            .arg("gltf-validator@2.0.0-dev.3.10")
            .status()
            .expect("the glTF test needs node and npm on the PATH");
        assert!(
            status.success(),
            "npm install gltf-validator into {} failed",
            prefix.display()
        );
    }
    module
}

pub fn validate_glb(path: &Path) -> serde_json::Value {
    let script = Path::new(WORKSPACE).join("tests/js/validate-gltf.mjs");
    let output = std::process::Command::new("node")
        .arg(&script)
        .arg(gltf_validator())
        .arg(path)
        .output()
        .expect("the glTF test needs node on the PATH");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

/// What happens to the frames of a stretch of the sequence.
pub enum Interruption {
    /// Flat grey, as from a covered lens.
    Blank,
    /// A frame from another scene in place of each (the TUM desk in the synthetic panel).
    OtherScene,
    /// No frames at all: the camera has moved on when they come back.
    Gap,
}

/// A frame from fr1_rpy, the other scene of `Interruption::OtherScene`, at `width`×`height`.
fn other_scene(width: u32, height: u32) -> remar_core::image::RgbImage {
    let dir = shared_dataset("tum_fr1_rpy_330_529").join("rgb");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let image = remar_core::image::RgbImage::read(&files[0]).expect("a TUM frame");
    assert_eq!(
        (image.width(), image.height()),
        (width, height),
        "the other scene must have the sequence's size"
    );
    image
}

/// Feeds `frames` synthetic frames to `slam` (without ground truth or depth), with the
/// frames in `stretch` interrupted, and asserts what every relocalising backend must do:
/// tracked at `tracked_before`, lost on every frame of a blank or foreign stretch, then
/// back at most `max_frames_to_return` frames after the stretch, by relocalising where it
/// was lost.
/// With `max_turn_error_deg`, the first frame back must also turn from the last one
/// before the interruption as the truth does, within that many degrees.
#[allow(clippy::too_many_arguments)]
pub fn assert_relocalises_after(
    slam: &mut impl remar_core::roles::SlamBackend,
    sequence: &remar_core::synthetic::SyntheticSequence,
    frames: usize,
    tracked_before: usize,
    stretch: std::ops::Range<usize>,
    interruption: Interruption,
    max_frames_to_return: usize,
    max_turn_error_deg: Option<f64>,
) {
    slam.start(&sequence.camera).expect("start");
    let foreign = matches!(interruption, Interruption::OtherScene)
        .then(|| other_scene(sequence.camera.width, sequence.camera.height));
    let mut states = Vec::new();
    for index in 0..frames {
        let mut frame: remar_core::map::Frame = sequence.render(index);
        frame.ground_truth = None.into();
        frame.depth = None.into();
        if stretch.contains(&index) {
            match (&interruption, &foreign) {
                (Interruption::Gap, _) => {
                    states.push(None);
                    continue;
                }
                (Interruption::OtherScene, Some(image)) => frame.image = image.clone(),
                _ => {
                    frame.image = remar_core::image::RgbImage::filled(
                        frame.image.width(),
                        frame.image.height(),
                        [128, 128, 128],
                    )
                }
            }
        }
        states.push(Some(slam.track(&frame).expect("track")));
    }
    let state = |i: usize| states[i].as_ref().expect("a tracked frame");
    assert!(
        state(tracked_before).state.is_tracked(),
        "tracking before the interruption"
    );
    if !matches!(interruption, Interruption::Gap) {
        assert!(
            stretch
                .clone()
                .all(|i| state(i).state == remar_core::roles::TrackingState::Lost),
            "interrupted frames are lost"
        );
    }
    let back = (stretch.end..frames)
        .find(|&i| state(i).state.is_tracked())
        .expect("tracking resumes");
    eprintln!(
        "{}: tracked again at frame {back}, relocalised: {}",
        match interruption {
            Interruption::Blank => "blank",
            Interruption::OtherScene => "other scene",
            Interruption::Gap => "gap",
        },
        state(back).relocalised
    );
    // After a blank or foreign stretch, or lost frames after a gap, the way back is by
    // relocalising; across a gap the tracker may also just go on.
    if !matches!(interruption, Interruption::Gap) || back > stretch.end {
        assert!(
            state(back).relocalised,
            "frame {back} resumes by relocalising"
        );
    }
    assert!(
        back <= stretch.end + max_frames_to_return,
        "relocalised only at frame {back}"
    );
    // Where it came back: the turn from the last frame before the interruption must be the
    // true one (rotation needs no alignment of the map's frame or scale). A wrong minimum
    // that fits one keyframe is off by degrees.
    let Some(max_turn_error_deg) = max_turn_error_deg else {
        return;
    };
    let before = (0..stretch.start)
        .rev()
        .find(|&i| state(i).state.is_tracked())
        .expect("a tracked frame before the interruption");
    let pose = |i: usize| -> remar_core::nalgebra::Isometry3<f64> {
        state(i)
            .world_from_camera
            .into_option()
            .expect("a tracked frame has a pose")
            .into()
    };
    let estimated = pose(before).inverse() * pose(back);
    let truth = sequence.world_from_camera[before].inverse() * sequence.world_from_camera[back];
    let error = (truth.rotation.inverse() * estimated.rotation)
        .angle()
        .to_degrees();
    assert!(
        error < max_turn_error_deg,
        "frame {back} came back {error:.2}° off the true turn from frame {before}"
    );
}

/// The start of EuRoC V1_01 holds the camera still: a SLAM backend run there in-process
/// (`module`, id `id`) must make no map and say it could not initialise.
pub fn assert_a_still_camera_never_initialises(module: remar_core::abi::PluginModuleRef, id: &str) {
    let euroc = shared_dataset("euroc_v101_start");
    let report = run_slam_in_process(
        module,
        &format!("[dataset]\nkind = \"euroc\"\npath = {euroc:?}"),
    );
    let slam = report.slam.expect("a SLAM report");
    assert_eq!(slam.keyframes, 0);
    assert_eq!(slam.points, 0);
    assert_eq!(slam.frames_tracked, 0);
    let expected = format!("{id} could not initialise");
    assert!(
        report.errors.iter().any(|e| e.message.contains(&expected)),
        "{:?}",
        report.errors
    );
}

/// What every backend with `map-save` must do: a map saved after `saved_after` frames of
/// `sequence` loads into a fresh instance (`make`), with as many keyframes (`keyframes`
/// counts them); the next frames relocalise into it within `max_frames_to_relocalise`,
/// less than `max_gap` map units from where an uninterrupted run tracks that frame; and a
/// damaged manifest is refused naming the file.
pub fn assert_a_saved_map_is_relocalised_into<B: remar_core::roles::SlamBackend>(
    make: impl Fn() -> B,
    keyframes: impl Fn(&B) -> usize,
    sequence: &remar_core::synthetic::SyntheticSequence,
    saved_after: usize,
    max_frames_to_relocalise: usize,
    max_gap: f64,
) {
    let frame = |index: usize| {
        let mut frame: remar_core::map::Frame = sequence.render(index);
        frame.ground_truth = None.into();
        frame.depth = None.into();
        frame
    };
    let mut first = make();
    first.start(&sequence.camera).expect("start");
    for index in 0..saved_after {
        first.track(&frame(index)).expect("track");
    }
    let folder = tempfile::tempdir().expect("temporary folder");
    let dir = folder.path().join("map");
    first.save_map(dir.to_str().unwrap()).expect("save_map");
    assert!(dir.join("manifest.json").is_file());

    let mut again = make();
    again.start(&sequence.camera).expect("start");
    again.load_map(dir.to_str().unwrap()).expect("load_map");
    assert_eq!(keyframes(&again), keyframes(&first));
    let outputs: Vec<_> = (saved_after..saved_after + max_frames_to_relocalise + 10)
        .map(|index| again.track(&frame(index)).expect("track"))
        .collect();
    let back = outputs
        .iter()
        .position(|o| o.state.is_tracked())
        .expect("tracking resumes in the loaded map");
    assert!(outputs[back].relocalised, "it resumes by relocalising");
    assert!(
        back <= max_frames_to_relocalise,
        "relocalised only {back} frames after loading"
    );
    // The pose is in the saved map's frame: close to where the first run puts it.
    let tracked = outputs[back].world_from_camera.into_option().unwrap();
    let mut expected = None;
    for index in saved_after..=saved_after + back {
        expected = first
            .track(&frame(index))
            .expect("track")
            .world_from_camera
            .into_option();
    }
    let expected = expected.expect("the first run tracks that frame");
    let gap = (tracked.position() - expected.position()).norm();
    eprintln!(
        "relocalised {back} frames after loading, {gap:.4} map units from the uninterrupted run"
    );
    assert!(
        gap < max_gap,
        "relocalised {gap} map units from where the first run tracked it"
    );

    std::fs::write(
        dir.join("manifest.json"),
        "{ \"format\": \"something-else\" }",
    )
    .unwrap();
    let error = again.load_map(dir.to_str().unwrap()).unwrap_err();
    assert!(
        error.message().contains("manifest.json"),
        "{}",
        error.message()
    );
}
