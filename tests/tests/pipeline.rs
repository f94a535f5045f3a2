//! The pipeline end to end with in-process plugins (as test support runs them, without
#![allow(clippy::unwrap_used, clippy::expect_used)]
//! loading a library): a SLAM test double that replays ground truth, and the README's
//! crosshair display drawing over the tracked frames.
mod support;

use std::path::{Path, PathBuf};

use remar::{
    config::{self, Source},
    loader::{LoadedPlugin, Registry},
    pipeline::{self, RunOptions},
};
use remar_core::{
    abi::{display_module, slam_module, Describe},
    abi_stable::std_types::{RArc, ROption},
    formats::tum::{read_tum, StampedPose},
    instructions::{Anchor, ControlElement, Instructions, Motion, Pivot, Shape},
    map::{Frame, Keyframe, MapPoint, Observation, SceneMap},
    nalgebra::Point3,
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackingState},
    Camera, PluginError, RgbImage, Se3,
};
use remar_plugin_crosshair::Crosshair;
use serde::{Deserialize, Serialize};

/// Replays a TUM trajectory by timestamp; keeps every 10th frame as a keyframe and maps the
/// configured points into every keyframe that sees them.
struct Replay {
    options: ReplayOptions,
    poses: Vec<StampedPose>,
    camera: Option<Camera>,
    keyframes: Vec<Keyframe>,
}

#[derive(Serialize, Deserialize, Default)]
#[serde(default)]
struct ReplayOptions {
    trajectory: PathBuf,
    points: Vec<[f64; 3]>,
}

impl Describe for Replay {
    const ID: &'static str = "replay";
    const VERSION: &'static str = "0.0.0";
}

impl Plugin for Replay {
    type Config = ReplayOptions;
    fn new(options: ReplayOptions) -> Result<Self, PluginError> {
        let poses =
            read_tum(&options.trajectory).map_err(|e| PluginError::config(e.to_string()))?;
        Ok(Replay {
            options,
            poses,
            camera: None,
            keyframes: Vec::new(),
        })
    }
}

impl SlamBackend for Replay {
    fn start(&mut self, camera: &Camera) -> Result<(), PluginError> {
        self.camera = Some(*camera);
        Ok(())
    }
    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        let distance = |p: &&StampedPose| (p.timestamp - frame.timestamp).abs();
        let pose = self
            .poses
            .iter()
            .filter(|p| distance(p) <= 0.02)
            .min_by(|a, b| distance(a).total_cmp(&distance(b)));
        let Some(pose) = pose else {
            return Ok(TrackOutput {
                state: TrackingState::Lost,
                world_from_camera: ROption::RNone,
                keyframe_added: false,
                relocalised: false,
            });
        };
        let world_from_camera = Se3::from_isometry(&pose.world_from_camera);
        let keyframe_added = frame.index.is_multiple_of(10);
        if keyframe_added {
            self.keyframes.push(Keyframe {
                id: frame.index,
                timestamp: frame.timestamp,
                world_from_camera,
                camera: self
                    .camera
                    .ok_or_else(|| PluginError::input("track before start"))?,
                image: RArc::new(frame.image.clone()),
                revision: frame.index + 1,
            });
        }
        Ok(TrackOutput {
            state: TrackingState::Good,
            world_from_camera: ROption::RSome(world_from_camera),
            keyframe_added,
            relocalised: false,
        })
    }
    fn command(&mut self, _command: SlamCommand) -> Result<(), PluginError> {
        Ok(())
    }
    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        let points = self
            .options
            .points
            .iter()
            .enumerate()
            .map(|(id, &position)| {
                let observations = self
                    .keyframes
                    .iter()
                    .filter_map(|k| {
                        let in_camera =
                            k.world_from_camera.to_isometry().inverse() * Point3::from(position);
                        let pixel = k
                            .camera
                            .project(&in_camera.coords)
                            .filter(|p| k.camera.contains(p))?;
                        Some(Observation {
                            keyframe_id: k.id,
                            pixel: [pixel.x, pixel.y],
                        })
                    })
                    .collect::<Vec<_>>();
                MapPoint {
                    id: id as u64,
                    position,
                    colour: [200, 10, 10],
                    observations: observations.into(),
                    inliers: 1,
                    outliers: 0,
                    created_at: 0.0,
                    revision: 1,
                }
            })
            .collect::<Vec<_>>();
        let revision = self.keyframes.last().map_or(0, |k| k.revision);
        Ok(SceneMap {
            revision,
            keyframes: self.keyframes.clone().into(),
            points: points.into(),
            removed: Default::default(),
        })
    }
}

fn registry() -> Registry {
    let mut registry = Registry::default();
    registry.add(LoadedPlugin::from_module(slam_module::<Replay>(), None));
    registry.add(LoadedPlugin::from_module(
        display_module::<Crosshair>(),
        None,
    ));
    registry
}

fn element_in_front_of(world_from_camera: &Se3) -> (Instructions, [f64; 3]) {
    let anchor = world_from_camera.to_isometry() * Point3::new(0.05, -0.02, 1.2);
    let element = ControlElement {
        id: "knob".into(),
        label: None,
        shape: Shape::Circle,
        anchor: Anchor {
            position: anchor.coords.into(),
            normal: [0.0, 0.0, 1.0],
            axis: [1.0, 0.0, 0.0],
        },
        width: 0.05,
        height: 0.05,
        pivot: Pivot::Centre,
        texture: None,
        motion: Motion::None,
    };
    (Instructions::new(vec![element]), anchor.coords.into())
}

#[test]
fn replayed_poses_come_out_as_the_trajectory_and_the_overlay_marks_the_anchor() {
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let work = tempfile::tempdir().unwrap();
    let registry = registry();

    let info = remar_core::dataset::open(
        &remar_core::dataset::DatasetSpec::new(remar_core::dataset::DatasetKind::Tum, &tum),
        Path::new(""),
    )
    .unwrap()
    .info;
    let first_pose = Se3::from_isometry(&info.ground_truth[0].unwrap());
    let (instructions, anchor) = element_in_front_of(&first_pose);
    let instructions_path = work.path().join("instructions.json");
    std::fs::write(&instructions_path, instructions.to_json()).unwrap();

    let text = format!(
        "[dataset]\nkind = \"tum\"\npath = {tum:?}\nrange = [0, 25]\n\n[pipeline]\nslam = \"replay\"\ndisplay = \"crosshair\"\n\n\
         [slam.replay]\ntrajectory = {gt:?}\npoints = [{anchor:?}]\n\n[display.crosshair]\narm_px = 6\ncolour = [0, 255, 0]\n\n\
         [instructions]\nfile = {instructions_path:?}\n",
        gt = tum.join("groundtruth.txt"),
    );
    let source = Source {
        text,
        origin: "test".into(),
        base_dir: PathBuf::new(),
    };
    let config = config::resolve(&source, &[], &registry).unwrap();
    let out = work.path().join("run");
    let outcome = pipeline::run(
        &config,
        &registry,
        &RunOptions {
            output_dir: out.clone(),
            quiet: true,
        },
    )
    .unwrap();
    let report = &outcome.report;
    assert!(report.errors.is_empty(), "{:?}", report.errors);

    // Every frame of the window with a pose within 20 ms is tracked, with exactly that pose.
    let slam = report.slam.as_ref().unwrap();
    let expected_tracked = info.ground_truth[..25]
        .iter()
        .filter(|g| g.is_some())
        .count();
    assert_eq!(slam.frames, 25);
    assert_eq!(slam.frames_tracked, expected_tracked);
    assert_eq!(slam.keyframes, 3);
    assert_eq!(slam.points, 1);
    let written = read_tum(&out.join("trajectory.tum")).unwrap();
    assert_eq!(written.len(), expected_tracked);
    let error = (written[0].world_from_camera.translation.vector
        - info.ground_truth[0].unwrap().translation.vector)
        .norm();
    assert!(error < 1e-8, "{error}");

    // The point is in points.ply with one observation per keyframe that sees it.
    let points = remar_core::formats::ply::read_points(&out.join("points.ply")).unwrap();
    assert_eq!(points.len(), 1);
    assert!(points[0].observations >= 1);

    // The overlay of frame 0 has the crosshair where the anchor projects.
    let overlay = RgbImage::read(&out.join("overlay").join("000000.png")).unwrap();
    let camera_from_world = first_pose.to_isometry().inverse();
    let pixel = info
        .camera
        .project(&(camera_from_world * Point3::from(anchor)).coords)
        .unwrap();
    let (x, y) = (pixel.x.round() as u32, pixel.y.round() as u32);
    assert_eq!(overlay.get(x, y), Some(&[0, 255, 0]));
    assert_eq!(overlay.get(x + 6, y), Some(&[0, 255, 0]));
    let original = RgbImage::read(&tum.join("rgb").join("1305031240.529672.png")).unwrap();
    assert_eq!(overlay.get(x + 20, y + 20), original.get(x + 20, y + 20));

    // The report says what ran and what was skipped.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["format"], "remar-report/1");
    assert_eq!(json["pipeline"]["slam"], "replay");
    assert_eq!(json["slam"]["frames_tracked"], expected_tracked);
    let skipped: Vec<&str> = json["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(skipped, vec!["reconstruction", "ibr"]);
    assert!(std::fs::read_to_string(out.join("report.md"))
        .unwrap()
        .contains("frames tracked"));
}

#[test]
fn same_input_same_outputs() {
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let registry = registry();
    let work = tempfile::tempdir().unwrap();
    let text = format!(
        "[dataset]\nkind = \"tum\"\npath = {tum:?}\nrange = [0, 12]\n[pipeline]\nslam = \"replay\"\n[slam.replay]\ntrajectory = {gt:?}\npoints = [[1.0, 0.5, 1.0]]\n",
        gt = tum.join("groundtruth.txt")
    );
    let source = Source {
        text,
        origin: "test".into(),
        base_dir: PathBuf::new(),
    };
    let config = config::resolve(&source, &[], &registry).unwrap();
    for name in ["a", "b"] {
        pipeline::run(
            &config,
            &registry,
            &RunOptions {
                output_dir: work.path().join(name),
                quiet: true,
            },
        )
        .unwrap();
    }
    for file in ["trajectory.tum", "points.ply", "config.toml"] {
        let a = std::fs::read(work.path().join("a").join(file)).unwrap();
        let b = std::fs::read(work.path().join("b").join(file)).unwrap();
        assert_eq!(a, b, "{file} differs between two identical runs");
    }
}
