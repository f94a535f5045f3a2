//! `remar eval` on files, against hand-made transformations of real ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar_core::{
    formats::tum::{read_tum, write_tum, StampedPose},
    nalgebra::{Similarity3, Vector3},
    rng::Pcg32,
};
use support::{remar, shared_dataset, text};

fn eval_json(gt: &std::path::Path, est: &std::path::Path) -> serde_json::Value {
    let output = remar(&[
        "eval",
        "traj",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        est.to_str().unwrap(),
        "--json",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    serde_json::from_slice::<serde_json::Value>(&output.stdout).unwrap()["trajectory"].clone()
}

#[test]
fn known_similarity_is_recovered_and_noise_gives_its_rms() {
    let gt = shared_dataset("tum_fr1_rpy_330_529").join("groundtruth.txt");
    let truth = read_tum(&gt).unwrap();
    let estimate_from_truth = Similarity3::new(
        Vector3::new(0.5, -2.0, 1.0),
        Vector3::new(0.3, 1.1, -0.4),
        0.37,
    );
    let dir = tempfile::tempdir().unwrap();

    let moved: Vec<StampedPose> = truth
        .iter()
        .map(|p| StampedPose {
            timestamp: p.timestamp,
            world_from_camera: remar_core::geometry::transform_pose(
                &estimate_from_truth,
                &p.world_from_camera,
            ),
        })
        .collect();
    let exact = dir.path().join("exact.tum");
    write_tum(&exact, &moved).unwrap();
    let errors = eval_json(&gt, &exact);
    assert!(errors["ate_rmse_m"].as_f64().unwrap() < 1e-6, "{errors}");
    assert!(
        (errors["scale"].as_f64().unwrap() - 1.0 / 0.37).abs() < 1e-4,
        "{errors}"
    );
    assert!(errors["rot_rmse_deg"].as_f64().unwrap() < 1e-3, "{errors}");

    let mut rng = Pcg32::new(11, 3);
    let noisy: Vec<StampedPose> = truth
        .iter()
        .map(|p| {
            let mut q = p.world_from_camera;
            q.translation.vector +=
                Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.01;
            StampedPose {
                timestamp: p.timestamp,
                world_from_camera: remar_core::geometry::transform_pose(&estimate_from_truth, &q),
            }
        })
        .collect();
    let noisy_file = dir.path().join("noisy.tum");
    write_tum(&noisy_file, &noisy).unwrap();
    let errors = eval_json(&gt, &noisy_file);
    let ate = errors["ate_rmse_m"].as_f64().unwrap();
    assert!((ate - 0.0173).abs() <= 0.00173, "ATE {ate}");
    assert!(errors["rot_rmse_deg"].as_f64().unwrap() < 1e-3, "{errors}");
}

#[test]
fn ground_truth_against_itself_scores_zero_beside_the_motionless_five_centimetres() {
    let gt = shared_dataset("tum_fr1_rpy_330_529").join("groundtruth.txt");
    let errors = eval_json(&gt, &gt);
    assert!(errors["ate_rmse_m"].as_f64().unwrap() < 1e-9);
    let static_ate = errors["ate_static_m"].as_f64().unwrap();
    assert!((0.045..0.06).contains(&static_ate), "{static_ate}");
}

#[test]
fn too_few_matching_poses_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("two.tum");
    std::fs::write(&file, "1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n").unwrap();
    let output = remar(&[
        "eval",
        "traj",
        "--gt",
        file.to_str().unwrap(),
        "--est",
        file.to_str().unwrap(),
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("need at least 3"),
        "{}",
        text(&output)
    );
}

#[test]
fn per_frame_errors_show_the_frame_that_went_wrong() {
    let gt = shared_dataset("tum_fr1_rpy_330_529").join("groundtruth.txt");
    let truth = read_tum(&gt).unwrap();
    let estimate_from_truth = Similarity3::new(
        Vector3::new(0.5, -2.0, 1.0),
        Vector3::new(0.3, 1.1, -0.4),
        0.37,
    );
    // Every tenth pose (one estimate per ground-truth pose), frame 20 turned by 2°.
    let turn = remar_core::nalgebra::UnitQuaternion::from_euler_angles(2f64.to_radians(), 0.0, 0.0);
    let estimate: Vec<StampedPose> = truth
        .iter()
        .step_by(10)
        .enumerate()
        .map(|(k, p)| {
            let mut world_from_camera =
                remar_core::geometry::transform_pose(&estimate_from_truth, &p.world_from_camera);
            if k == 20 {
                world_from_camera.rotation *= turn;
            }
            StampedPose {
                timestamp: p.timestamp,
                world_from_camera,
            }
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let est = dir.path().join("turned.tum");
    write_tum(&est, &estimate).unwrap();
    let csv = dir.path().join("frames.csv");
    let output = remar(&[
        "eval",
        "traj",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        est.to_str().unwrap(),
        "--json",
        "--per-frame",
        csv.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let summary =
        &serde_json::from_slice::<serde_json::Value>(&output.stdout).unwrap()["trajectory"];

    let text_of_csv = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text_of_csv.lines();
    assert_eq!(
        lines.next(),
        Some("timestamp,position_error_m,rotation_error_deg")
    );
    let rows: Vec<[f64; 3]> = lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    assert_eq!(rows.len(), estimate.len());
    assert_eq!(
        rows.len() as u64,
        summary["evaluated_frames"].as_u64().unwrap()
    );
    assert!((rows[20][0] - estimate[20].timestamp).abs() < 1e-6);
    let n = rows.len() as f64;
    for (k, row) in rows.iter().enumerate() {
        assert!(row[1] < 1e-6, "frame {k}: position error {}", row[1]);
        if k == 20 {
            let expected = 2.0 * (n - 1.0) / n;
            assert!(
                (row[2] - expected).abs() < 0.05,
                "{} against {expected}",
                row[2]
            );
        } else {
            assert!(row[2] < 0.1, "frame {k}: {}°", row[2]);
        }
    }
    let rms = (rows.iter().map(|r| r[2] * r[2]).sum::<f64>() / n).sqrt();
    let reported = summary["rot_rmse_deg"].as_f64().unwrap();
    assert!((rms - reported).abs() < 1e-5, "{rms} against {reported}");
}

#[test]
fn per_frame_errors_into_a_missing_folder_is_an_error_that_names_it() {
    let gt = shared_dataset("tum_fr1_rpy_330_529").join("groundtruth.txt");
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("no-such-folder").join("frames.csv");
    let output = remar(&[
        "eval",
        "traj",
        "--gt",
        gt.to_str().unwrap(),
        "--est",
        gt.to_str().unwrap(),
        "--per-frame",
        csv.to_str().unwrap(),
    ]);
    assert_ne!(output.status.code(), Some(0));
    assert!(
        text(&output).contains(csv.to_str().unwrap()),
        "{}",
        text(&output)
    );
}
