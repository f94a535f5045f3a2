//! The measuring bench: the synthetic sequence on disk and back, mesh evaluation, and
//! determinism of everything it writes.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::path::Path;

use remar_core::{
    dataset::{self, DatasetKind, DatasetSpec},
    formats::{ply, ply_read},
    nalgebra::Vector3,
    synthetic::{SyntheticOptions, SyntheticSequence},
};
use support::{remar, text};

fn synth(out: &Path, frames: usize) {
    let output = remar(&[
        "synth",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--set",
        &format!("dataset.synthetic.frames={frames}"),
    ]);
    assert!(output.status.success(), "{}", text(&output));
}

#[test]
fn synth_writes_tum_layout_that_reads_back_identically() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), 4);
    for file in [
        "rgb.txt",
        "depth.txt",
        "groundtruth.txt",
        "mesh.ply",
        "instructions.json",
        "camera.toml",
    ] {
        assert!(dir.path().join(file).is_file(), "{file} missing");
    }
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 4,
        ..Default::default()
    })
    .unwrap();
    let read = dataset::open(
        &DatasetSpec::new(DatasetKind::Tum, dir.path()),
        Path::new(""),
    )
    .unwrap();
    assert_eq!(read.info.camera, sequence.camera);
    assert_eq!(read.info.ground_truth_frames(), 4);
    for (i, frame) in read.enumerate() {
        let frame = frame.unwrap();
        let rendered = sequence.render(i);
        assert_eq!(frame.image, rendered.image, "frame {i} differs");
        let truth = frame.ground_truth.into_option().unwrap().to_isometry();
        assert!(
            (truth.translation.vector - sequence.world_from_camera[i].translation.vector).norm()
                < 1e-8
        );
        let (a, b) = (
            frame.depth.into_option().unwrap(),
            rendered.depth.into_option().unwrap(),
        );
        let worst = a
            .data()
            .iter()
            .zip(b.data())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 0.5 / 5000.0 + 1e-6,
            "depth off by {worst} m beyond the 16-bit quantisation"
        );
    }
    remar_core::instructions::Instructions::read(&dir.path().join("instructions.json")).unwrap();
}

#[test]
fn mesh_against_itself_and_against_a_copy_offset_along_the_normals() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), 1);
    let truth_path = dir.path().join("mesh.ply");
    let eval = |est: &Path| {
        let output = remar(&[
            "eval",
            "mesh",
            "--gt",
            truth_path.to_str().unwrap(),
            "--est",
            est.to_str().unwrap(),
            "--tau",
            "0.01",
            "--samples",
            "20000",
            "--json",
        ]);
        assert!(output.status.success(), "{}", text(&output));
        serde_json::from_slice::<serde_json::Value>(&output.stdout).unwrap()["mesh"].clone()
    };
    let itself = eval(&truth_path);
    assert_eq!(itself["accuracy_median_m"], 0.0);
    assert_eq!(itself["completeness"], 1.0);

    let mut mesh = ply_read::read_mesh(&truth_path).unwrap();
    let mut normals = vec![Vector3::<f64>::zeros(); mesh.positions.len()];
    for t in mesh.triangles.iter() {
        let p = |i: u32| Vector3::from(mesh.positions[i as usize].map(f64::from));
        let n = (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0])));
        for &i in t {
            normals[i as usize] += n;
        }
    }
    for (position, normal) in mesh.positions.iter_mut().zip(&normals) {
        let moved = Vector3::from(position.map(f64::from)) + normal.normalize() * 0.005;
        *position = [moved.x as f32, moved.y as f32, moved.z as f32];
    }
    let offset = dir.path().join("offset.ply");
    ply::write_mesh(&offset, &mesh).unwrap();
    let shifted = eval(&offset);
    let median = shifted["accuracy_median_m"].as_f64().unwrap();
    assert!((median - 0.005).abs() < 0.0005, "{shifted}");
}

#[test]
fn same_seed_same_images_and_same_report_numbers() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    synth(a.path(), 3);
    synth(b.path(), 3);
    for entry in std::fs::read_dir(a.path().join("rgb")).unwrap() {
        let name = entry.unwrap().file_name();
        assert_eq!(
            std::fs::read(a.path().join("rgb").join(&name)).unwrap(),
            std::fs::read(b.path().join("rgb").join(&name)).unwrap()
        );
    }
    let run = |out: &Path| {
        let output = remar(&[
            "run",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
            "--set",
            "dataset.synthetic.frames=40",
            "--set",
            "dataset.synthetic.width=320",
            "--set",
            "dataset.synthetic.height=240",
            "--set",
            "pipeline.slam=oracle",
        ]);
        assert!(output.status.success(), "{}", text(&output));
        let mut report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
                .unwrap();
        // Wall times and memory are measurements of this run, not results.
        for key in ["stages_ms", "peak_rss_bytes"] {
            report.as_object_mut().unwrap().remove(key);
        }
        report["slam"].as_object_mut().unwrap().remove("track_ms");
        for key in ["render_ms", "bake_ms"] {
            report["ibr"].as_object_mut().unwrap().remove(key);
        }
        report["overlay"].as_object_mut().unwrap().remove("draw_ms");
        report
    };
    let (ra, rb) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    assert_eq!(run(ra.path()), run(rb.path()));
    for file in [
        "trajectory.tum",
        "points.ply",
        "model.glb",
        "instructions.json",
        "overlay/000020.png",
        "overlay-preview.png",
        "model-views/keyframe-0.png",
    ] {
        assert_eq!(
            std::fs::read(ra.path().join(file)).unwrap(),
            std::fs::read(rb.path().join(file)).unwrap(),
            "{file}"
        );
    }
}

#[test]
fn a_run_writes_its_map_as_a_colmap_model_and_a_run_starts_from_one() {
    let (first, second) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        first.path().to_str().unwrap(),
        "--set",
        "dataset.synthetic.frames=30",
        "--set",
        "dataset.synthetic.width=320",
        "--set",
        "dataset.synthetic.height=240",
        "--set",
        "pipeline.slam=oracle",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let map = first.path().join("map");
    for file in ["cameras.txt", "images.txt", "points3D.txt"] {
        assert!(map.join(file).is_file(), "{file}");
    }
    let report = |dir: &Path| {
        serde_json::from_str::<serde_json::Value>(
            &std::fs::read_to_string(dir.join("report.json")).unwrap(),
        )
        .unwrap()
    };
    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        second.path().to_str().unwrap(),
        "--set",
        "dataset.kind=colmap",
        "--set",
        &format!("dataset.path={}", map.display()),
        "--set",
        "pipeline.slam=none",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let (a, b) = (report(first.path()), report(second.path()));
    assert_eq!(b["dataset"]["kind"], "colmap");
    assert_eq!(b["dataset"]["frames"], a["slam"]["keyframes"]);
    let (pa, pb) = (
        ply::read_points(&first.path().join("points.ply")).unwrap(),
        ply::read_points(&second.path().join("points.ply")).unwrap(),
    );
    assert_eq!(
        pa, pb,
        "the points survive the round trip through COLMAP's format"
    );

    let output = remar(&[
        "run",
        "--quiet",
        "--out",
        second.path().to_str().unwrap(),
        "--set",
        "dataset.kind=colmap",
        "--set",
        &format!("dataset.path={}", map.display()),
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("set pipeline.slam = \"none\""),
        "{}",
        text(&output)
    );
}
