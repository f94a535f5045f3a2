//! The oracle SLAM plugin on the synthetic default and the real sequences, run in-process.
//! (Each test binary links at most one plugin crate as a library: every plugin exports the
//! same root-module symbol, so two in one binary do not link.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::path::PathBuf;

use remar::{
    config::{self, Source},
    loader::{LoadedPlugin, Registry},
    pipeline::{self, RunOptions},
};
use remar_core::{
    abi::{slam_module, Describe},
    map::SceneMap,
    roles::Plugin,
    PluginError,
};
use remar_plugin_slam_oracle::Oracle;
use serde::{Deserialize, Serialize};

fn run(dataset: &str) -> remar::report::Report {
    support::run_slam_in_process(slam_module::<Oracle>(), dataset)
}

#[test]
fn synthetic_default_maps_from_depth_with_exact_poses() {
    let report = run("[dataset]\nkind = \"synthetic\"");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.unwrap();
    assert_eq!(slam.frames_tracked, 300);
    assert!(slam.points > 5000, "{} points", slam.points);
    assert!(report.trajectory.unwrap().ate_rmse_m < 1e-6);
    // Its keyframes are true frames too, each matched to its own frame's truth.
    let keyframes = report.keyframe_trajectory.unwrap();
    assert_eq!(keyframes.evaluated_frames, slam.keyframes);
    assert!(keyframes.ate_rmse_m < 1e-6 && keyframes.rot_rmse_deg < 1e-6);
    // Its keyframes never move, so the final trajectory is the tracked one.
    let moved = report.final_trajectory.unwrap();
    assert_eq!(moved.evaluated_frames, 300);
    assert!(moved.ate_rmse_m < 1e-6 && moved.rot_rmse_deg < 1e-6);
    // Points come from the rendered depth: they reproject exactly where they were seen.
    assert!(slam.reprojection_px.unwrap().p95 < 0.01);
}

#[test]
fn tum_window_is_triangulated_with_small_reprojection_error() {
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let report = run(&format!("[dataset]\nkind = \"tum\"\npath = {tum:?}"));
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let slam = report.slam.unwrap();
    assert!(slam.points > 300, "{} points", slam.points);
    let reprojection = slam.reprojection_px.unwrap();
    assert!(
        reprojection.median <= 1.5,
        "median reprojection {} px",
        reprojection.median
    );
    let trajectory = report.trajectory.unwrap();
    assert_eq!(trajectory.evaluated_frames, 197);
    assert!(
        (trajectory.ate_static_m - 0.05).abs() < 0.005,
        "{}",
        trajectory.ate_static_m
    );
}

#[test]
fn euroc_start_reports_no_parallax() {
    let euroc = support::shared_dataset("euroc_v101_start");
    let report = run(&format!("[dataset]\nkind = \"euroc\"\npath = {euroc:?}"));
    assert_eq!(report.errors.len(), 1, "{:?}", report.errors);
    assert!(
        report.errors[0].message.contains("no parallax"),
        "{:?}",
        report.errors
    );
    assert_eq!(report.slam.unwrap().points, 0);
}

/// A reconstruction test double: hands back the mesh in a PLY file, whatever the map.
struct MeshFromFile {
    mesh: remar_core::Mesh,
}

#[derive(Serialize, Deserialize, Default)]
#[serde(default)]
struct MeshFromFileOptions {
    file: PathBuf,
}

impl Describe for MeshFromFile {
    const ID: &'static str = "mesh-from-file";
    const VERSION: &'static str = "0.0.0";
}

impl Plugin for MeshFromFile {
    type Config = MeshFromFileOptions;
    fn new(options: MeshFromFileOptions) -> Result<Self, PluginError> {
        let mesh = remar_core::formats::ply_read::read_mesh(&options.file)
            .map_err(|e| PluginError::config(e.to_string()))?;
        Ok(MeshFromFile { mesh })
    }
}

impl remar_core::roles::ReconstructionBackend for MeshFromFile {
    fn build(&mut self, _map: &SceneMap) -> Result<remar_core::Mesh, PluginError> {
        Ok(self.mesh.clone())
    }
}

#[test]
fn a_mesh_on_the_true_surface_scores_zero_accuracy_and_full_completeness() {
    let work = tempfile::tempdir().unwrap();
    let sequence =
        remar_core::synthetic::SyntheticSequence::new(remar_core::synthetic::SyntheticOptions {
            frames: 1,
            width: 32,
            height: 24,
            ..Default::default()
        })
        .unwrap();
    let truth = work.path().join("truth.ply");
    remar_core::formats::ply::write_mesh(&truth, &sequence.scene.mesh).unwrap();
    let mut registry = Registry::default();
    registry.add(LoadedPlugin::from_module(slam_module::<Oracle>(), None));
    registry.add(LoadedPlugin::from_module(
        remar_core::abi::reconstruction_module::<MeshFromFile>(),
        None,
    ));
    let text = format!(
        "[dataset]\nkind = \"synthetic\"\nsynthetic = {{ frames = 20, width = 160, height = 120 }}\n[pipeline]\nslam = \"oracle\"\nreconstruction = \"mesh-from-file\"\n[reconstruction.mesh-from-file]\nfile = {truth:?}\n"
    );
    let config = config::resolve(
        &Source {
            text,
            origin: "test".into(),
            base_dir: PathBuf::new(),
        },
        &[],
        &registry,
    )
    .unwrap();
    let outcome = pipeline::run(
        &config,
        &registry,
        &RunOptions {
            output_dir: work.path().join("run"),
            quiet: true,
        },
    )
    .unwrap();
    assert!(
        outcome.report.errors.is_empty(),
        "{:?}",
        outcome.report.errors
    );
    let mesh = outcome.report.mesh.unwrap();
    assert!(mesh.accuracy_p90_m.unwrap() < 1e-6, "{mesh:?}");
    assert!(mesh.completeness.unwrap() > 0.999, "{mesh:?}");
    // The oracle's points come from the rendered depth, so they lie on the true surface, and
    // its map's frame is the truth's.
    let points = mesh.input_points.as_ref().unwrap();
    assert!(points.points > 100, "{points:?}");
    assert!(points.p90_m < 1e-3, "{points:?}");
    assert!(points.within_tau > 0.99, "{points:?}");
    let truth_from_map = remar::eval::parse_sim3(mesh.truth_from_map.as_ref().unwrap()).unwrap();
    let p = remar_core::nalgebra::Point3::new(0.3, -0.2, 0.1);
    assert!((truth_from_map * p - p).norm() < 1e-6, "{truth_from_map}");
    assert!(outcome.report.bytes.model.unwrap() > 0);
    // The default point filters ran before the reconstruction and said what they removed.
    let steps: Vec<&str> = outcome.report.filters.iter().map(|s| s.kind).collect();
    assert_eq!(steps, vec!["ratio", "statistical"]);
    let filtered =
        remar_core::formats::ply::read_points(&work.path().join("run").join("points-filtered.ply"))
            .unwrap();
    assert_eq!(filtered.len(), outcome.report.filters[1].remaining);
}

/// The densify filter step on a map thinned to a twentieth of its points: what it adds lies
/// on the true surface (the oracle's poses are exact, so the error is the matching's), each
/// point seen from at least two keyframes, numbered after the map's own, the same every run.
#[test]
fn densify_adds_points_on_the_true_surface() {
    use remar_core::{
        dataset::{self, DatasetSpec},
        densify::{new_points, DensifyOptions},
        metrics::mesh::point_errors,
        nalgebra::Similarity3,
        roles::{SlamBackend, SlamCommand},
    };
    let text = "kind = \"synthetic\"\nsynthetic = { frames = 90 }";
    let spec: DatasetSpec = toml::from_str(text).unwrap();
    let mut data = dataset::open(&spec, std::path::Path::new(".")).unwrap();
    let truth = data.info.truth.clone().unwrap();
    let mut oracle = Oracle::new(Default::default()).unwrap();
    oracle.start(&data.info.camera).unwrap();
    while let Some(frame) = data.next_frame() {
        oracle.track(&frame.unwrap()).unwrap();
    }
    oracle.command(SlamCommand::Finish).unwrap();
    let mut map = oracle.snapshot().unwrap();
    assert!(
        map.keyframes.len() >= 3,
        "{} keyframes",
        map.keyframes.len()
    );
    map.points = map
        .points
        .iter()
        .step_by(20)
        .cloned()
        .collect::<Vec<_>>()
        .into();
    let made = new_points(&map, &DensifyOptions::default());
    assert!(
        made.len() > 300,
        "{} points added to {}",
        made.len(),
        map.points.len()
    );
    let positions: Vec<[f64; 3]> = made.iter().map(|p| p.position).collect();
    let errors = point_errors(&positions, &truth.mesh, &Similarity3::identity(), 0.01).unwrap();
    assert!(errors.median_m < 0.002 && errors.p90_m < 0.01, "{errors:?}");
    let first = map.points.iter().map(|p| p.id).max().unwrap() + 1;
    for (k, p) in made.iter().enumerate() {
        assert_eq!(p.id, first + k as u64);
        assert!(p.observations.len() >= 2, "{p:?}");
        assert_eq!(p.inliers as usize, p.observations.len());
    }
    assert_eq!(made, new_points(&map, &DensifyOptions::default()));
}
