//! The `remar` command as a user types it.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use support::{remar, shared_dataset, text};

fn report(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn dataset_check_on_the_tum_window() {
    let tum = shared_dataset("tum_fr1_rpy_330_529");
    let out = tempfile::tempdir().unwrap();
    let output = remar(&[
        "run",
        "--set",
        "pipeline.slam=none",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "dataset.kind=tum",
        "--set",
        &format!("dataset.path={}", tum.display()),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let json = report(out.path());
    assert_eq!(json["format"], "remar-report/1");
    let dataset = &json["dataset"];
    assert_eq!(
        (
            dataset["kind"].as_str(),
            dataset["frames"].as_u64(),
            dataset["width"].as_u64(),
            dataset["height"].as_u64()
        ),
        (Some("tum"), Some(200), Some(640), Some(480))
    );
    assert_eq!(dataset["ground_truth_frames"], 197);
    assert_eq!(dataset["camera"]["k1"], 0.262383);
    assert_eq!(dataset["camera"]["k3"], 1.163314);
    assert!(json["errors"].as_array().unwrap().is_empty());
    assert_eq!(json["skipped"][0]["stage"], "slam");
    for file in ["config.toml", "report.json", "report.md"] {
        assert!(out.path().join(file).is_file(), "{file} missing");
    }
    // A run without SLAM writes no trajectory and no points, and says why.
    assert!(!out.path().join("trajectory.tum").exists());
}

#[test]
fn dataset_check_on_the_euroc_start() {
    let euroc = shared_dataset("euroc_v101_start");
    let out = tempfile::tempdir().unwrap();
    let output = remar(&[
        "run",
        "--set",
        "pipeline.slam=none",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "dataset.kind=euroc",
        "--set",
        &format!("dataset.path={}", euroc.display()),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let dataset = &report(out.path())["dataset"];
    assert_eq!(
        (
            dataset["frames"].as_u64(),
            dataset["width"].as_u64(),
            dataset["ground_truth_frames"].as_u64()
        ),
        (Some(95), Some(752), Some(74))
    );
    assert_eq!(dataset["camera"]["k1"], -0.28340811);
}

/// The stages after SLAM, as the default runs them: mesh, renderings, model, overlay.
fn assert_meshes_renders_and_bakes(out: &std::path::Path, json: &serde_json::Value) {
    assert_eq!(json["pipeline"]["reconstruction"], "graphcut");
    let mesh = &json["mesh"];
    let written = remar_core::formats::ply_read::read_mesh(&out.join("mesh.ply")).unwrap();
    assert!(!written.triangles.is_empty(), "{mesh}");
    assert_eq!(
        written.triangles.len() as u64,
        mesh["triangles"].as_u64().unwrap()
    );
    assert_eq!(json["pipeline"]["ibr"], "filtered-blend");
    let ibr = &json["ibr"];
    assert_eq!(ibr["frames"], 20, "{ibr}");
    let views = std::fs::read_dir(out.join("views")).unwrap().count();
    assert_eq!(views, 20);
    let model = std::fs::metadata(out.join("model.glb")).unwrap().len();
    assert_eq!(json["bytes"]["model"], model, "{}", json["bytes"]);
    assert!(ibr["bake_ms"].as_f64().is_some(), "{ibr}");
    // The report says which executor rendered; where the GPU is required, it is the GPU.
    let executor = ibr["executor"].as_str().unwrap_or_default();
    let gpu_required = std::env::var("REMAR_REQUIRE_GPU").is_ok_and(|v| v == "1");
    let expected = if gpu_required { "gpu (" } else { "" };
    assert!(
        (executor.starts_with("gpu (") || executor.starts_with("cpu"))
            && executor.starts_with(expected),
        "{ibr}"
    );
    assert_eq!(json["pipeline"]["display"], "overlay");
    assert!(
        json["overlay"]["elements"].as_u64().unwrap_or(0) > 0,
        "{}",
        json["overlay"]
    );
}

/// Issue 4: once PTAM met its synthetic figures it became the default's SLAM. Its targets
/// are asserted here on the default as the README's first command runs it (initialised
/// within 30 frames, every later frame tracked, ATE ≤ 5 mm, ≥ 2,000 points).
#[test]
fn the_built_in_default_is_the_synthetic_scene_through_ptam_and_graphcut() {
    let out = tempfile::tempdir().unwrap();
    let output = remar(&["run", "--quiet", "--out", out.path().to_str().unwrap()]);
    assert!(output.status.success(), "{}", text(&output));
    let json = report(out.path());
    assert_eq!(json["dataset"]["kind"], "synthetic");
    assert_eq!(
        (
            json["dataset"]["frames"].as_u64(),
            json["dataset"]["width"].as_u64(),
            json["dataset"]["height"].as_u64()
        ),
        (Some(300), Some(640), Some(480))
    );
    assert_eq!(json["pipeline"]["slam"], "ptam");
    let slam = &json["slam"];
    let initialised = slam["initialised_at_frame"].as_u64().unwrap();
    assert!(initialised <= 30, "{slam}");
    assert_eq!(
        slam["frames_tracked"].as_u64(),
        Some(300 - initialised),
        "{slam}"
    );
    assert!(slam["points"].as_u64().unwrap() >= 2000, "{slam}");
    assert!(
        json["trajectory"]["ate_rmse_m"].as_f64().unwrap() <= 0.005,
        "{}",
        json["trajectory"]
    );
    let points = remar_core::formats::ply::read_points(&out.path().join("points.ply")).unwrap();
    assert_eq!(points.len() as u64, slam["points"].as_u64().unwrap());
    assert_frame_errors_agree_with_the_report(out.path(), &json["trajectory"]);
    assert_meshes_renders_and_bakes(out.path(), &json);
}

/// `trajectory-errors.csv` has a row per evaluated frame, whose root mean squares are the
/// report's ATE and rotation RMSE.
fn assert_frame_errors_agree_with_the_report(
    out: &std::path::Path,
    trajectory: &serde_json::Value,
) {
    let csv = std::fs::read_to_string(out.join("trajectory-errors.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("timestamp,position_error_m,rotation_error_deg")
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(
        rows.len() as u64,
        trajectory["evaluated_frames"].as_u64().unwrap()
    );
    assert!(
        rows.windows(2).all(|w| w[0][0] < w[1][0]),
        "not in time order"
    );
    let rms = |column: usize| {
        (rows.iter().map(|r| r[column] * r[column]).sum::<f64>() / rows.len() as f64).sqrt()
    };
    let (ate, rotation) = (
        trajectory["ate_rmse_m"].as_f64().unwrap(),
        trajectory["rot_rmse_deg"].as_f64().unwrap(),
    );
    assert!((rms(1) - ate).abs() < 1e-8, "{} against {ate}", rms(1));
    assert!(
        (rms(2) - rotation).abs() < 1e-5,
        "{} against {rotation}",
        rms(2)
    );
}

/// The default with the oracle's exact map: the figures issues 6 and 7 set for it.
#[test]
fn the_default_through_the_oracle_meets_the_mesh_and_rendering_targets() {
    let out = tempfile::tempdir().unwrap();
    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "pipeline.slam=oracle",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let json = report(out.path());
    assert_eq!(json["pipeline"]["slam"], "oracle");
    assert!(
        json["trajectory"]["ate_rmse_m"].as_f64().unwrap() < 1e-6,
        "{}",
        json["trajectory"]
    );
    assert!(
        json["slam"]["points"].as_u64().unwrap() > 5000,
        "{}",
        json["slam"]
    );
    assert_eq!(json["slam"]["frames_tracked"], 300);
    // Issue 6: the surface within 1 cm (p90) and covering 80 % of the panel and table the
    // keyframes saw, at τ = 1 cm.
    let mesh = &json["mesh"];
    assert!(mesh["accuracy_p90_m"].as_f64().unwrap() <= 0.01, "{mesh}");
    assert!(mesh["completeness"].as_f64().unwrap() >= 0.8, "{mesh}");
    // Issue 7: the model rendered at 20 frames that are not keyframes matches them (the
    // plugin's own tests hold the comparison of modes).
    let ibr = &json["ibr"];
    assert!(ibr["psnr_db"].as_f64().unwrap() >= 30.0, "{ibr}");
    assert!(ibr["coverage"].as_f64().unwrap() >= 0.7, "{ibr}");
    assert_meshes_renders_and_bakes(out.path(), &json);
}

/// Issue 6 through PTAM: `examples/dense-mesh.toml` (the synthetic default, the `densify`
/// step and shorter facets) meets the figures the oracle is held to above: accuracy p90
/// ≤ 1 cm and completeness ≥ 80 % at τ = 1 cm (measured 8.3 mm and 82.4 %).
#[test]
fn the_dense_mesh_example_through_ptam_meets_the_mesh_targets() {
    let out = tempfile::tempdir().unwrap();
    let output = remar(&[
        "run",
        "--quiet",
        "--config",
        "examples/dense-mesh.toml",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "pipeline.ibr=none",
        "--set",
        "pipeline.display=none",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let json = report(out.path());
    assert_eq!(json["pipeline"]["slam"], "ptam");
    let densify = &json["filters"][0];
    assert_eq!(densify["kind"], "densify");
    assert!(densify["added"].as_u64().unwrap() > 1000, "{densify}");
    let mesh = &json["mesh"];
    assert!(mesh["accuracy_p90_m"].as_f64().unwrap() <= 0.01, "{mesh}");
    assert!(mesh["completeness"].as_f64().unwrap() >= 0.8, "{mesh}");
}

#[test]
fn measure_update_times_the_reconstruction_update_against_the_build() {
    let out = tempfile::tempdir().unwrap();
    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "dataset.synthetic.frames=60",
        "--set",
        "pipeline.measure_update=true",
        "--set",
        "pipeline.slam=oracle",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let json = report(out.path());
    let update = &json["reconstruction_update"];
    let points = json["slam"]["points"].as_u64().unwrap();
    assert!(update["new_points"].as_u64().unwrap() > 0, "{update}");
    assert!(
        update["new_points"].as_u64().unwrap() <= points / 10,
        "{update}"
    );
    assert!(update["update_ms"].as_f64().unwrap() > 0.0, "{update}");
    assert_eq!(update["rebuild_ms"], json["stages_ms"]["reconstruction"]);
}

#[test]
fn missing_dataset_path_is_named_and_nothing_is_written() {
    let parent = tempfile::tempdir().unwrap();
    let out = parent.path().join("run");
    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "dataset.path=/data/nowhere/fr1",
        "--set",
        "dataset.kind=tum",
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("dataset path /data/nowhere/fr1 does not exist"),
        "{}",
        text(&output)
    );
    assert!(!out.exists());
}

#[test]
fn a_failed_run_leaves_an_earlier_report_alone() {
    let tum = shared_dataset("tum_fr1_rpy_330_529");
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    let good = remar(&[
        "run",
        "--set",
        "pipeline.slam=none",
        "--quiet",
        "--out",
        dir,
        "--set",
        "dataset.kind=tum",
        "--set",
        &format!("dataset.path={}", tum.display()),
        "--set",
        "dataset.range=[0, 3]",
    ]);
    assert!(good.status.success(), "{}", text(&good));
    let before = std::fs::read(out.path().join("report.json")).unwrap();
    let bad = remar(&[
        "run",
        "--quiet",
        "--out",
        dir,
        "--set",
        "dataset.kind=euroc",
        "--set",
        &format!("dataset.path={}", tum.display()),
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad));
    assert!(text(&bad).contains("data.csv"), "{}", text(&bad));
    assert_eq!(
        std::fs::read(out.path().join("report.json")).unwrap(),
        before
    );
}

#[test]
fn unknown_plugin_lists_the_ids_found_and_the_folders_searched() {
    let dir = support::plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let output = remar(&[
        "--plugin-dir",
        dir.path().to_str().unwrap(),
        "run",
        "--quiet",
        "--set",
        "pipeline.slam=no-such-slam",
    ]);
    let message = text(&output);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        message.contains("no slam plugin `no-such-slam`; slam plugins found: faulty"),
        "{message}"
    );
    assert!(message.contains(dir.path().to_str().unwrap()), "{message}");
}

#[test]
fn malformed_config_file_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("broken.toml");
    std::fs::write(&file, "[dataset]\nkind = \"tum\"\npath = \n").unwrap();
    let output = remar(&["run", "--config", file.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    let message = text(&output);
    assert!(
        message.contains("broken.toml") && message.contains("line 3"),
        "{message}"
    );
}

#[test]
fn version_names_the_plugin_abi() {
    let output = remar(&["--version"]);
    assert!(
        text(&output).contains(remar_core::abi::ABI_VERSION),
        "{}",
        text(&output)
    );
}

/// Without an adapter (here: only a backend Linux does not have), the IBR falls back to its
/// CPU executor, unless REMAR_REQUIRE_GPU=1 makes that an error.
#[test]
fn a_missing_gpu_falls_back_to_the_cpu_unless_required() {
    for (required, expect_success) in [("0", true), ("1", false)] {
        let out = tempfile::tempdir().unwrap();
        let output = support::remar_with_env(
            &[
                "run",
                "--quiet",
                "--out",
                out.path().to_str().unwrap(),
                "--set",
                "dataset.synthetic.frames=40",
                "--set",
                "pipeline.slam=oracle",
            ],
            &[("WGPU_BACKEND", "dx12"), ("REMAR_REQUIRE_GPU", required)],
        );
        let text = support::text(&output);
        assert_eq!(output.status.success(), expect_success, "{text}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap())
                .unwrap();
        if expect_success {
            assert!(
                report["ibr"]["psnr_db"].as_f64().unwrap() > 30.0,
                "{}",
                report["ibr"]
            );
        } else {
            let errors = report["errors"].to_string();
            assert!(
                errors.contains("REMAR_REQUIRE_GPU=1") && errors.contains("no GPU adapter"),
                "{errors}"
            );
        }
    }
}
