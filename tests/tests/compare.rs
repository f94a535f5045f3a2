//! `remar compare`: the matrix, failures as rows, shards and their merge.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use support::{plugin_dir, remar, shared_dataset, text};

fn config(dir: &std::path::Path) -> std::path::PathBuf {
    let euroc = shared_dataset("euroc_v101_start");
    let file = dir.join("compare.toml");
    std::fs::write(
        &file,
        format!(
            "[[datasets]]\nkind = \"synthetic\"\nsynthetic = {{ frames = 12, width = 160, height = 120 }}\n\n\
             [[datasets]]\nkind = \"euroc\"\npath = {euroc:?}\nrange = [0, 40]\n\n\
             [matrix]\nslam = [\"oracle\", \"faulty\"]\n\n[slam.faulty]\nmin_parallax_deg = 1.0\n"
        ),
    )
    .unwrap();
    file
}

fn rows(dir: &std::path::Path) -> Vec<serde_json::Value> {
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("compare.json")).unwrap()).unwrap();
    assert_eq!(json["format"], "remar-compare/1");
    json["rows"].as_array().unwrap().clone()
}

#[test]
fn every_combination_runs_and_a_failure_is_a_row() {
    let plugins = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let work = tempfile::tempdir().unwrap();
    let config = config(work.path());
    let out = work.path().join("all");
    let output = remar(&[
        "--plugin-dir",
        plugins.path().to_str().unwrap(),
        "--quiet",
        "compare",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let rows = rows(&out);
    assert_eq!(rows.len(), 4);
    let find = |dataset: &str, slam: &str| {
        rows.iter()
            .find(|r| r["dataset"].as_str().unwrap().starts_with(dataset) && r["slam"] == slam)
            .unwrap()
            .clone()
    };
    let synthetic_oracle = find("synthetic", "oracle");
    assert_eq!(synthetic_oracle["status"], "ok", "{synthetic_oracle}");
    assert!(synthetic_oracle["ate_rmse_m"].as_f64().unwrap() < 1e-6);
    let euroc_oracle = find("euroc", "oracle");
    assert_eq!(euroc_oracle["status"], "failed");
    assert!(
        euroc_oracle["errors"][0]
            .as_str()
            .unwrap()
            .contains("no parallax"),
        "{euroc_oracle}"
    );
    // The faulty plugin never initialises: it runs, tracks nothing, and says so.
    assert_eq!(find("synthetic", "faulty")["tracked_fraction"], 0.0);
    for file in ["compare.md", "compare.csv", "ate.svg"] {
        assert!(out.join(file).is_file(), "{file}");
    }
    let csv = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
}

#[test]
fn shards_split_the_matrix_and_merge_back() {
    let plugins = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let work = tempfile::tempdir().unwrap();
    let config = config(work.path());
    let mut shard_dirs = Vec::new();
    for shard in ["1/3", "2/3", "3/3"] {
        let out = work.path().join(format!("shard{}", &shard[..1]));
        let output = remar(&[
            "--plugin-dir",
            plugins.path().to_str().unwrap(),
            "--quiet",
            "compare",
            "--config",
            config.to_str().unwrap(),
            "--shard",
            shard,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(output.status.success(), "{}", text(&output));
        shard_dirs.push(out);
    }
    assert_eq!(rows(&shard_dirs[0]).len(), 2);
    assert_eq!(rows(&shard_dirs[2]).len(), 1);
    let merged = work.path().join("merged");
    let mut args = vec!["compare", "merge", "--out", merged.to_str().unwrap()];
    args.extend(shard_dirs.iter().map(|d| d.to_str().unwrap()));
    let output = remar(&args);
    assert!(output.status.success(), "{}", text(&output));
    let indices: Vec<u64> = rows(&merged)
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, vec![0, 1, 2, 3]);

    // A shard merged twice is refused.
    let output = remar(&[
        "compare",
        "merge",
        "--out",
        merged.to_str().unwrap(),
        shard_dirs[0].to_str().unwrap(),
        shard_dirs[0].to_str().unwrap(),
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(text(&output).contains("in two shards"), "{}", text(&output));
    let output = remar(&[
        "compare",
        "--config",
        config.to_str().unwrap(),
        "--shard",
        "4/3",
    ]);
    assert!(text(&output).contains("1 ≤ i ≤ n"), "{}", text(&output));
}

/// Writes `config` into a fresh folder and runs `remar compare` on it there; the folder and
/// the comparison's output folder.
fn compare_in_new_folder(config: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let work = tempfile::tempdir().unwrap();
    let file = work.path().join("compare.toml");
    std::fs::write(&file, config).unwrap();
    let out = work.path().join("out");
    let output = remar(&[
        "--quiet",
        "compare",
        "--config",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", text(&output));
    (work, out)
}

#[test]
fn rows_carry_the_mesh_ibr_and_overlay_figures() {
    let (_work, out) = compare_in_new_folder(
        "[[datasets]]\nkind = \"synthetic\"\nsynthetic = { frames = 40, width = 320, height = 240 }\n\n\
         [matrix]\nslam = [\"oracle\"]\nreconstruction = [\"graphcut\"]\nibr = [\"filtered-blend\"]\n",
    );
    let rows = rows(&out);
    assert_eq!(rows.len(), 1);
    let row = &rows[0];
    assert_eq!(row["status"], "ok", "{row}");
    assert!(row["ibr_psnr_db"].as_f64().unwrap() > 28.0, "{row}");
    assert!(row["ibr_coverage"].as_f64().unwrap() > 0.5, "{row}");
    assert!(row["mesh_completeness"].as_f64().unwrap() > 0.5, "{row}");
    // The oracle's poses are the truth: the scene's elements land where the truth puts them.
    assert!(
        row["overlay_reprojection_p95_px"].as_f64().unwrap() < 0.5,
        "{row}"
    );
    assert!(
        row["overlay_jitter_p95_px"].as_f64().unwrap() < 0.5,
        "{row}"
    );
    // Against the true track of what each element covers: only the plane sweep's own error
    // (0.48 px median at this size, measured).
    assert!(
        row["overlay_true_track_median_px"].as_f64().unwrap() < 1.0,
        "{row}"
    );
    let csv = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.contains("ibr_psnr_db,ibr_ssim,ibr_coverage,overlay_reprojection_median_px"));
    assert!(header.contains("overlay_true_track_median_px,overlay_true_track_p95_px"));
    // No cell of this row is quoted text with a comma, so columns count by commas.
    let columns = header.split(',').count();
    assert_eq!(lines.next().unwrap().split(',').count(), columns, "{csv}");
}

#[test]
fn seeds_run_a_seeded_slam_once_each_and_are_summarised() {
    let (work, out) = compare_in_new_folder(
        "[[datasets]]\nkind = \"synthetic\"\nsynthetic = { frames = 12, width = 160, height = 120 }\n\n\
         [matrix]\nslam = [\"oracle\", \"ptam\"]\nseeds = [5, 2]\n",
    );
    let rows = rows(&out);
    let runs: Vec<(&str, Option<u64>)> = rows
        .iter()
        .map(|r| (r["slam"].as_str().unwrap(), r["seed"].as_u64()))
        .collect();
    // The oracle has no seed key: it runs once.
    assert_eq!(
        runs,
        [("oracle", None), ("ptam", Some(5)), ("ptam", Some(2))]
    );
    for row in &rows[1..] {
        let config = std::fs::read_to_string(
            std::path::Path::new(row["run_dir"].as_str().unwrap()).join("config.toml"),
        )
        .unwrap();
        let config: toml::Table = config.parse().unwrap();
        assert_eq!(
            config["slam"]["ptam"]["seed"].as_integer(),
            row["seed"].as_i64(),
            "{config}"
        );
    }
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert!(md.contains("## Over seeds"), "{md}");
    assert!(
        md.contains("| ptam | — | — | — | 5, 2 | — | 2 / 2 |"),
        "{md}"
    );
    let csv = std::fs::read_to_string(out.join("compare-seeds.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "{csv}");
    assert!(
        csv.lines().nth(1).unwrap().contains(",ptam,,,,5 2,,2,"),
        "{csv}"
    );

    // The same seed twice is refused before anything runs.
    let file = work.path().join("twice.toml");
    std::fs::write(
        &file,
        "[[datasets]]\nkind = \"synthetic\"\n\n[matrix]\nslam = [\"ptam\"]\nseeds = [1, 1]\n",
    )
    .unwrap();
    let output = remar(&["compare", "--config", file.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2), "{}", text(&output));
    assert!(text(&output).contains("1 twice"), "{}", text(&output));
}

#[test]
fn start_frames_run_the_sequence_from_each_and_are_summarised() {
    let (_work, out) = compare_in_new_folder(
        "[[datasets]]\nkind = \"synthetic\"\nsynthetic = { frames = 12, width = 160, height = 120 }\n\n\
         [matrix]\nslam = [\"oracle\"]\nstarts = [0, 4]\n",
    );
    let rows = rows(&out);
    let runs: Vec<(Option<u64>, Option<u64>)> = rows
        .iter()
        .map(|r| (r["start"].as_u64(), r["frames"].as_u64()))
        .collect();
    assert_eq!(runs, [(Some(0), Some(12)), (Some(4), Some(8))]);
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert!(md.contains("## Over seeds and start frames"), "{md}");
    assert!(
        md.contains("| oracle | — | — | — | — | 0, 4 | 2 / 2 |"),
        "{md}"
    );
    let csv = std::fs::read_to_string(out.join("compare.csv")).unwrap();
    assert!(
        csv.lines().next().unwrap().contains(",seed,start,status,"),
        "{csv}"
    );
}
