//! `remar compare`: every combination of the listed backends on every listed dataset, one
//! report side by side. A combination that fails is a row with its error, not the end of
//! the comparison. `--shard i/n` runs every n-th combination, so a batch scheduler can
//! spread the matrix; `remar compare merge` joins the shards' reports. `matrix.seeds` runs
//! each seeded SLAM once per seed and adds the mean and range over them, since one run of a
//! randomised system on real video says little; `matrix.starts` does the same over start
//! frames, for systems whose runs are chaotic rather than random.
use std::{
    collections::BTreeMap,
    path::{Path, PathBuf},
    time::Instant,
};

use anyhow::{bail, Context};
use remar_core::{formats, roles::Role};
use serde::{Deserialize, Serialize};

use crate::{
    config::{self, Source},
    loader::Registry,
    pipeline::{self, RunOptions},
    report::Report,
};

pub const FORMAT: &str = "remar-compare/1";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCompare {
    datasets: Vec<toml::Table>,
    #[serde(default)]
    matrix: Matrix,
    slam: Option<toml::Table>,
    reconstruction: Option<toml::Table>,
    ibr: Option<toml::Table>,
    display: Option<toml::Table>,
    instructions: Option<toml::Table>,
}

#[derive(Debug, Default, Deserialize, Serialize, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Matrix {
    #[serde(default)]
    pub slam: Vec<String>,
    #[serde(default)]
    pub reconstruction: Vec<String>,
    #[serde(default)]
    pub ibr: Vec<String>,
    #[serde(default)]
    pub display: Vec<String>,
    /// Each combination whose SLAM plugin has a `seed` key runs once per seed, with that
    /// key set; one without (the oracle) runs once. Empty: once, with the config's seed.
    #[serde(default)]
    pub seeds: Vec<u64>,
    /// Each combination also runs once per start frame: the dataset from that frame on,
    /// counted within its `range` where it has one. A SLAM run on a short real window is
    /// chaotic, so the mean over start frames says more than one run. Empty: once, from
    /// the dataset's own start.
    #[serde(default)]
    pub starts: Vec<usize>,
}

/// One cell of the matrix: a dataset and a plugin per role.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Combination {
    pub index: usize,
    pub dataset: String,
    pub slam: Option<String>,
    pub reconstruction: Option<String>,
    pub ibr: Option<String>,
    pub display: Option<String>,
    /// The SLAM plugin's `seed` for this run, where `matrix.seeds` set it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The first frame of this run within the dataset, where `matrix.starts` set it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<usize>,
}

impl Combination {
    /// Everything but the seed, start and index: the rows a summary joins.
    fn setting(
        &self,
    ) -> (
        &str,
        &Option<String>,
        &Option<String>,
        &Option<String>,
        &Option<String>,
    ) {
        (
            &self.dataset,
            &self.slam,
            &self.reconstruction,
            &self.ibr,
            &self.display,
        )
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Row {
    #[serde(flatten)]
    pub combination: Combination,
    pub status: String,
    pub errors: Vec<String>,
    pub frames: Option<usize>,
    pub tracked_fraction: Option<f64>,
    pub keyframes: Option<usize>,
    pub points: Option<usize>,
    pub ate_rmse_m: Option<f64>,
    pub ate_static_m: Option<f64>,
    pub rot_rmse_deg: Option<f64>,
    /// The map's keyframes as it ends (after its last adjustment).
    pub keyframe_ate_rmse_m: Option<f64>,
    pub keyframe_rot_rmse_deg: Option<f64>,
    /// Every tracked frame moved with its keyframes to where the map ends.
    pub final_ate_rmse_m: Option<f64>,
    pub final_rot_rmse_deg: Option<f64>,
    pub reprojection_median_px: Option<f64>,
    pub track_ms_median: Option<f64>,
    pub mesh_triangles: Option<usize>,
    pub mesh_accuracy_p90_m: Option<f64>,
    pub mesh_completeness: Option<f64>,
    /// The IBR stage on the run's held-out frames.
    pub ibr_psnr_db: Option<f64>,
    pub ibr_ssim: Option<f64>,
    pub ibr_coverage: Option<f64>,
    /// Control-element anchors drawn with the tracked pose against the true one (pixels),
    /// and how much that error moves from frame to frame.
    pub overlay_reprojection_median_px: Option<f64>,
    pub overlay_reprojection_p95_px: Option<f64>,
    /// Elements against the parts they stand for, median (pixels).
    pub overlay_part_median_px: Option<f64>,
    pub overlay_jitter_p95_px: Option<f64>,
    /// Elements against the true image track of what they cover (no alignment), median
    /// and p95 (pixels).
    pub overlay_true_track_median_px: Option<f64>,
    pub overlay_true_track_p95_px: Option<f64>,
    pub wall_ms: f64,
    pub run_dir: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CompareReport {
    pub format: String,
    /// Identifies the comparison, so shards of different configs are not merged.
    pub config_digest: String,
    pub combinations: usize,
    pub shards: Vec<String>,
    pub rows: Vec<Row>,
}

fn digest(text: &str) -> String {
    // FNV-1a: enough to tell configs apart, stable across machines.
    let mut hash: u64 = 0xcbf29ce484222325;
    for byte in text.bytes() {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x100000001b3);
    }
    format!("{hash:016x}")
}

/// Parses `i/n` (1 ≤ i ≤ n).
pub fn parse_shard(text: &str) -> anyhow::Result<(usize, usize)> {
    let (i, n) = text
        .split_once('/')
        .with_context(|| format!("--shard {text}: expected i/n, e.g. 2/8"))?;
    let (i, n): (usize, usize) = (
        i.trim().parse().context("--shard: i is not a number")?,
        n.trim().parse().context("--shard: n is not a number")?,
    );
    if n == 0 || i == 0 || i > n {
        bail!("--shard {text}: need 1 ≤ i ≤ n");
    }
    Ok((i, n))
}

struct Plan {
    combinations: Vec<(Combination, String)>,
    digest: String,
}

fn dataset_label(table: &toml::Table) -> String {
    let kind = table.get("kind").and_then(|k| k.as_str()).unwrap_or("?");
    match table.get("path").and_then(|p| p.as_str()) {
        Some(path) => format!(
            "{kind}:{}",
            Path::new(path)
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default()
        ),
        None => kind.to_string(),
    }
}

/// The combinations of a compare config. `has_seed` says whether a SLAM plugin has a
/// `seed` key (only those run once per seed).
fn plan(text: &str, origin: &str, has_seed: &dyn Fn(&str) -> bool) -> anyhow::Result<Plan> {
    let raw: RawCompare = toml::from_str(text)
        .map_err(|e| anyhow::anyhow!("{origin}: {}", e.to_string().trim_end()))?;
    if raw.datasets.is_empty() {
        bail!("{origin}: no [[datasets]]; list at least one");
    }
    check_seeds(&raw, origin)?;
    let starts = &raw.matrix.starts;
    if let Some(i) = (1..starts.len()).find(|&i| starts[..i].contains(&starts[i])) {
        bail!("{origin}: matrix.starts lists {} twice", starts[i]);
    }
    let starts: Vec<Option<usize>> = if starts.is_empty() {
        vec![None]
    } else {
        starts.iter().copied().map(Some).collect()
    };
    let lists: Vec<(Role, Vec<Option<String>>)> = [
        (Role::Slam, &raw.matrix.slam),
        (Role::Reconstruction, &raw.matrix.reconstruction),
        (Role::Ibr, &raw.matrix.ibr),
        (Role::Display, &raw.matrix.display),
    ]
    .into_iter()
    .map(|(role, ids)| {
        (
            role,
            if ids.is_empty() {
                vec![None]
            } else {
                ids.iter().map(|i| Some(i.clone())).collect()
            },
        )
    })
    .collect();
    let mut combinations = Vec::new();
    for dataset in &raw.datasets {
        let mut partial: Vec<BTreeMap<Role, Option<String>>> = vec![BTreeMap::new()];
        for (role, ids) in &lists {
            partial = partial
                .into_iter()
                .flat_map(|p| {
                    ids.iter().map(move |id| {
                        let mut q = p.clone();
                        q.insert(*role, id.clone());
                        q
                    })
                })
                .collect();
        }
        for choice in partial {
            let slam = choice.get(&Role::Slam).cloned().flatten();
            let seeds: Vec<Option<u64>> = match &slam {
                Some(id) if !raw.matrix.seeds.is_empty() && has_seed(id) => {
                    raw.matrix.seeds.iter().copied().map(Some).collect()
                }
                _ => vec![None],
            };
            let mut doc = toml::Table::new();
            doc.insert("dataset".into(), toml::Value::Table(dataset.clone()));
            let mut pipeline_table = toml::Table::new();
            for role in Role::ALL {
                pipeline_table.insert(
                    role.key().into(),
                    toml::Value::String(
                        choice
                            .get(&role)
                            .cloned()
                            .flatten()
                            .unwrap_or_else(|| "none".into()),
                    ),
                );
            }
            doc.insert("pipeline".into(), toml::Value::Table(pipeline_table));
            for (key, table) in [
                ("slam", &raw.slam),
                ("reconstruction", &raw.reconstruction),
                ("ibr", &raw.ibr),
                ("display", &raw.display),
                ("instructions", &raw.instructions),
            ] {
                if let Some(table) = table {
                    doc.insert(key.into(), toml::Value::Table(table.clone()));
                }
            }
            for seed in &seeds {
                for start in &starts {
                    let mut doc = doc.clone();
                    if let (Some(seed), Some(id)) = (seed, &slam) {
                        set_seed(&mut doc, id, *seed);
                    }
                    if let Some(start) = start {
                        start_at(&mut doc, *start, origin)?;
                    }
                    let combination = Combination {
                        index: combinations.len(),
                        dataset: dataset_label(dataset),
                        slam: slam.clone(),
                        reconstruction: choice.get(&Role::Reconstruction).cloned().flatten(),
                        ibr: choice.get(&Role::Ibr).cloned().flatten(),
                        display: choice.get(&Role::Display).cloned().flatten(),
                        seed: *seed,
                        start: *start,
                    };
                    combinations.push((combination, toml::to_string(&doc)?));
                }
            }
        }
    }
    Ok(Plan {
        combinations,
        digest: digest(text),
    })
}

/// `matrix.seeds`: each at most once, each a TOML integer, and not also set in a SLAM table
/// (which of the two would win is not obvious).
fn check_seeds(raw: &RawCompare, origin: &str) -> anyhow::Result<()> {
    let seeds = &raw.matrix.seeds;
    for (i, seed) in seeds.iter().enumerate() {
        if seeds[..i].contains(seed) {
            bail!("{origin}: matrix.seeds lists {seed} twice");
        }
        if i64::try_from(*seed).is_err() {
            bail!(
                "{origin}: matrix.seeds: {seed} is beyond a TOML integer (at most {})",
                i64::MAX
            );
        }
    }
    if seeds.is_empty() {
        return Ok(());
    }
    for (id, table) in raw.slam.iter().flatten() {
        if table.as_table().is_some_and(|t| t.contains_key("seed")) {
            bail!("{origin}: slam.{id}.seed and matrix.seeds are both set; keep one");
        }
    }
    Ok(())
}

/// Starts a run config's dataset `start` frames later: `dataset.range` from there, to the
/// end of its own range or of the sequence.
fn start_at(doc: &mut toml::Table, start: usize, origin: &str) -> anyhow::Result<()> {
    let Some(dataset) = doc.get_mut("dataset").and_then(|d| d.as_table_mut()) else {
        return Ok(());
    };
    let (first, end) = match dataset.get("range") {
        None => (0, i64::MAX),
        Some(range) => {
            let bounds: Option<Vec<i64>> = range
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|v| v.as_integer())
                        .collect::<Option<Vec<i64>>>()
                })
                .and_then(|b| b.filter(|b| b.len() == 2 && b[0] >= 0));
            match bounds {
                Some(b) => (b[0], b[1]),
                None => bail!(
                    "{origin}: matrix.starts: the dataset's range is {range}, expected [start, end] (frames)"
                ),
            }
        }
    };
    let Some(from) = i64::try_from(start).ok().and_then(|s| s.checked_add(first)) else {
        bail!("{origin}: matrix.starts: {start} is beyond a TOML integer");
    };
    dataset.insert(
        "range".into(),
        toml::Value::Array(vec![toml::Value::Integer(from), toml::Value::Integer(end)]),
    );
    Ok(())
}

/// Sets `slam.<id>.seed` in a run config.
fn set_seed(doc: &mut toml::Table, id: &str, seed: u64) {
    let slam = doc
        .entry("slam")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(slam) = slam.as_table_mut() {
        let table = slam
            .entry(id)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(table) = table.as_table_mut() {
            // `check_seeds` admits only seeds that fit.
            table.insert("seed".into(), toml::Value::Integer(seed as i64));
        }
    }
}

/// Whether a SLAM plugin's default config has a `seed` key.
fn slam_has_seed(registry: &Registry, id: &str) -> bool {
    registry.find(id).is_some_and(|plugin| {
        plugin.role == Role::Slam
            && remar_core::abi::module_defaults(plugin.module)
                .ok()
                .and_then(|text| text.parse::<toml::Table>().ok())
                .is_some_and(|table| table.contains_key("seed"))
    })
}

fn row_from_report(combination: Combination, report: &Report, wall_ms: f64, run_dir: &Path) -> Row {
    let slam = report.slam.as_ref();
    let trajectory = report.trajectory.as_ref();
    let overlay = report.overlay.as_ref();
    Row {
        combination,
        status: if report.errors.is_empty() {
            "ok".into()
        } else {
            "failed".into()
        },
        errors: report
            .errors
            .iter()
            .map(|e| format!("{}: {}", e.stage, e.message))
            .collect(),
        frames: Some(report.dataset.frames),
        tracked_fraction: slam.map(|s| s.tracked_fraction),
        keyframes: slam.map(|s| s.keyframes),
        points: slam.map(|s| s.points),
        ate_rmse_m: trajectory.map(|t| t.ate_rmse_m),
        ate_static_m: trajectory.map(|t| t.ate_static_m),
        rot_rmse_deg: trajectory.map(|t| t.rot_rmse_deg),
        keyframe_ate_rmse_m: report.keyframe_trajectory.as_ref().map(|t| t.ate_rmse_m),
        keyframe_rot_rmse_deg: report.keyframe_trajectory.as_ref().map(|t| t.rot_rmse_deg),
        final_ate_rmse_m: report.final_trajectory.as_ref().map(|t| t.ate_rmse_m),
        final_rot_rmse_deg: report.final_trajectory.as_ref().map(|t| t.rot_rmse_deg),
        reprojection_median_px: slam.and_then(|s| s.reprojection_px).map(|r| r.median),
        track_ms_median: slam.map(|s| s.track_ms.median),
        mesh_triangles: report.mesh.as_ref().map(|m| m.triangles),
        mesh_accuracy_p90_m: report.mesh.as_ref().and_then(|m| m.accuracy_p90_m),
        mesh_completeness: report.mesh.as_ref().and_then(|m| m.completeness),
        ibr_psnr_db: report.ibr.as_ref().and_then(|i| i.psnr_db),
        ibr_ssim: report.ibr.as_ref().and_then(|i| i.ssim),
        ibr_coverage: report.ibr.as_ref().map(|i| i.coverage),
        overlay_reprojection_median_px: overlay.and_then(|o| o.reprojection_px).map(|r| r.median),
        overlay_reprojection_p95_px: overlay.and_then(|o| o.reprojection_px).map(|r| r.p95),
        overlay_part_median_px: overlay.and_then(|o| o.part_px).map(|p| p.median),
        overlay_jitter_p95_px: overlay.and_then(|o| o.jitter_px).map(|j| j.p95),
        overlay_true_track_median_px: overlay.and_then(|o| o.true_track_px).map(|t| t.median),
        overlay_true_track_p95_px: overlay.and_then(|o| o.true_track_px).map(|t| t.p95),
        wall_ms,
        run_dir: run_dir.display().to_string(),
    }
}

fn failed_row(combination: Combination, error: String, wall_ms: f64, run_dir: &Path) -> Row {
    Row {
        combination,
        status: "failed".into(),
        errors: vec![error],
        frames: None,
        tracked_fraction: None,
        keyframes: None,
        points: None,
        ate_rmse_m: None,
        ate_static_m: None,
        rot_rmse_deg: None,
        keyframe_ate_rmse_m: None,
        keyframe_rot_rmse_deg: None,
        final_ate_rmse_m: None,
        final_rot_rmse_deg: None,
        reprojection_median_px: None,
        track_ms_median: None,
        mesh_triangles: None,
        mesh_accuracy_p90_m: None,
        mesh_completeness: None,
        ibr_psnr_db: None,
        ibr_ssim: None,
        ibr_coverage: None,
        overlay_reprojection_median_px: None,
        overlay_reprojection_p95_px: None,
        overlay_part_median_px: None,
        overlay_jitter_p95_px: None,
        overlay_true_track_median_px: None,
        overlay_true_track_p95_px: None,
        wall_ms,
        run_dir: run_dir.display().to_string(),
    }
}

/// Runs this shard's combinations and writes the report into `out`.
pub fn run(
    config_path: &Path,
    shard: (usize, usize),
    out: &Path,
    registry: &Registry,
    quiet: bool,
) -> anyhow::Result<CompareReport> {
    let text = std::fs::read_to_string(config_path)
        .with_context(|| format!("cannot read compare config {}", config_path.display()))?;
    let origin = config_path.display().to_string();
    let plan = plan(&text, &origin, &|id| slam_has_seed(registry, id))?;
    let base_dir = config_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (i, n) = shard;
    let mut rows = Vec::new();
    for (combination, run_text) in plan
        .combinations
        .iter()
        .filter(|(c, _)| c.index % n == i - 1)
    {
        let run_dir = out.join("runs").join(format!("{:03}", combination.index));
        if !quiet {
            eprintln!(
                "[{}/{}] {} slam={}{} reconstruction={}",
                combination.index + 1,
                plan.combinations.len(),
                combination.dataset,
                combination.slam.as_deref().unwrap_or("-"),
                combination
                    .seed
                    .map(|s| format!(" (seed {s})"))
                    .into_iter()
                    .chain(combination.start.map(|s| format!(" (from frame {s})")))
                    .collect::<String>(),
                combination.reconstruction.as_deref().unwrap_or("-")
            );
        }
        let start = Instant::now();
        let source = Source {
            text: run_text.clone(),
            origin: format!("{origin} (combination {})", combination.index),
            base_dir: base_dir.clone(),
        };
        let outcome = config::resolve(&source, &[], registry)
            .map_err(anyhow::Error::from)
            .and_then(|config| {
                pipeline::run(
                    &config,
                    registry,
                    &RunOptions {
                        output_dir: run_dir.clone(),
                        quiet: true,
                    },
                )
            });
        let wall_ms = start.elapsed().as_secs_f64() * 1000.0;
        rows.push(match outcome {
            Ok(outcome) => row_from_report(combination.clone(), &outcome.report, wall_ms, &run_dir),
            Err(e) => failed_row(combination.clone(), format!("{e:#}"), wall_ms, &run_dir),
        });
    }
    let report = CompareReport {
        format: FORMAT.into(),
        config_digest: plan.digest,
        combinations: plan.combinations.len(),
        shards: vec![format!("{i}/{n}")],
        rows,
    };
    write(&report, out)?;
    Ok(report)
}

/// Joins shard reports (each folder holding a `compare.json`) into one.
pub fn merge(dirs: &[PathBuf], out: &Path) -> anyhow::Result<CompareReport> {
    let mut merged: Option<CompareReport> = None;
    for dir in dirs {
        let file = dir.join("compare.json");
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("cannot read {}", file.display()))?;
        let part: CompareReport = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a {FORMAT} report", file.display()))?;
        if part.format != FORMAT {
            bail!("{}: format {} is not {FORMAT}", file.display(), part.format);
        }
        match &mut merged {
            None => merged = Some(part),
            Some(m) => {
                if m.config_digest != part.config_digest || m.combinations != part.combinations {
                    bail!(
                        "{}: comes from another compare config (digest {} vs {})",
                        file.display(),
                        part.config_digest,
                        m.config_digest
                    );
                }
                for row in part.rows {
                    if m.rows
                        .iter()
                        .any(|r| r.combination.index == row.combination.index)
                    {
                        bail!(
                            "{}: combination {} is in two shards",
                            file.display(),
                            row.combination.index
                        );
                    }
                    m.rows.push(row);
                }
                m.shards.extend(part.shards);
            }
        }
    }
    let mut merged = merged.context("no folders to merge")?;
    merged.rows.sort_by_key(|r| r.combination.index);
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    write(&merged, out)?;
    Ok(merged)
}

fn cell<T: std::fmt::Display>(value: Option<T>) -> String {
    value.map(|v| v.to_string()).unwrap_or_else(|| "—".into())
}

fn fmt(value: Option<f64>, digits: usize) -> String {
    value
        .map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "—".into())
}

fn write(report: &CompareReport, out: &Path) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(report)? + "\n";
    formats::write_text(&out.join("compare.json"), &json)
        .with_context(|| format!("cannot write {}", out.join("compare.json").display()))?;

    let header = "index,dataset,slam,reconstruction,ibr,display,seed,start,status,frames,tracked_fraction,keyframes,points,ate_rmse_m,ate_static_m,rot_rmse_deg,keyframe_ate_rmse_m,keyframe_rot_rmse_deg,final_ate_rmse_m,final_rot_rmse_deg,reprojection_median_px,track_ms_median,mesh_triangles,mesh_accuracy_p90_m,mesh_completeness,ibr_psnr_db,ibr_ssim,ibr_coverage,overlay_reprojection_median_px,overlay_reprojection_p95_px,overlay_part_median_px,overlay_jitter_p95_px,overlay_true_track_median_px,overlay_true_track_p95_px,wall_ms,errors";
    let mut csv = String::from(header) + "\n";
    for r in &report.rows {
        let c = &r.combination;
        let quote = |s: &str| format!("\"{}\"", s.replace('"', "\"\""));
        let opt = |v: &Option<String>| v.clone().unwrap_or_default();
        csv += &[
            c.index.to_string(),
            quote(&c.dataset),
            opt(&c.slam),
            opt(&c.reconstruction),
            opt(&c.ibr),
            opt(&c.display),
            cell(c.seed),
            cell(c.start),
            r.status.clone(),
            cell(r.frames),
            cell(r.tracked_fraction),
            cell(r.keyframes),
            cell(r.points),
            cell(r.ate_rmse_m),
            cell(r.ate_static_m),
            cell(r.rot_rmse_deg),
            cell(r.keyframe_ate_rmse_m),
            cell(r.keyframe_rot_rmse_deg),
            cell(r.final_ate_rmse_m),
            cell(r.final_rot_rmse_deg),
            cell(r.reprojection_median_px),
            cell(r.track_ms_median),
            cell(r.mesh_triangles),
            cell(r.mesh_accuracy_p90_m),
            cell(r.mesh_completeness),
            cell(r.ibr_psnr_db),
            cell(r.ibr_ssim),
            cell(r.ibr_coverage),
            cell(r.overlay_reprojection_median_px),
            cell(r.overlay_reprojection_p95_px),
            cell(r.overlay_part_median_px),
            cell(r.overlay_jitter_p95_px),
            cell(r.overlay_true_track_median_px),
            cell(r.overlay_true_track_p95_px),
            format!("{:.1}", r.wall_ms),
            quote(&r.errors.join("; ")),
        ]
        .join(",")
        .replace('—', "");
        csv += "\n";
    }
    formats::write_text(&out.join("compare.csv"), &csv)?;

    let mut md = format!(
        "# remar comparison\n\n{} combinations; shards {}.\n\n",
        report.combinations,
        report.shards.join(", ")
    );
    md += "| # | dataset | slam | recon | ibr | display | seed | start | status | tracked | points | ATE m | ATE if motionless m | rot ° | keyframes: ATE m / rot ° | final: ATE m / rot ° | reproj px | track ms | mesh p90 m | complete | IBR PSNR dB | IBR SSIM | overlay px (median / p95) | on the part px | on the true track px (median / p95) | wall s |\n";
    md += "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
    for r in &report.rows {
        let c = &r.combination;
        let name = |v: &Option<String>| v.clone().unwrap_or_else(|| "—".into());
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} | {} / {} | {} | {} | {} | {} | {} | {} | {} / {} | {} | {} / {} | {:.1} |\n",
            c.index,
            c.dataset,
            name(&c.slam),
            name(&c.reconstruction),
            name(&c.ibr),
            name(&c.display),
            cell(c.seed),
            cell(c.start),
            r.status,
            r.tracked_fraction
                .map(|f| format!("{:.1} %", 100.0 * f))
                .unwrap_or_else(|| "—".into()),
            cell(r.points),
            fmt(r.ate_rmse_m, 4),
            fmt(r.ate_static_m, 4),
            fmt(r.rot_rmse_deg, 3),
            fmt(r.keyframe_ate_rmse_m, 4),
            fmt(r.keyframe_rot_rmse_deg, 3),
            fmt(r.final_ate_rmse_m, 4),
            fmt(r.final_rot_rmse_deg, 3),
            fmt(r.reprojection_median_px, 2),
            fmt(r.track_ms_median, 2),
            fmt(r.mesh_accuracy_p90_m, 4),
            r.mesh_completeness
                .map(|f| format!("{:.1} %", 100.0 * f))
                .unwrap_or_else(|| "—".into()),
            fmt(r.ibr_psnr_db, 2),
            fmt(r.ibr_ssim, 4),
            fmt(r.overlay_reprojection_median_px, 2),
            fmt(r.overlay_reprojection_p95_px, 2),
            fmt(r.overlay_part_median_px, 2),
            fmt(r.overlay_true_track_median_px, 2),
            fmt(r.overlay_true_track_p95_px, 2),
            r.wall_ms / 1000.0
        );
    }
    let summaries = seed_summaries(&report.rows);
    if !summaries.is_empty() {
        md += &seed_summary_markdown(&summaries);
        formats::write_text(
            &out.join("compare-seeds.csv"),
            &seed_summary_csv(&summaries),
        )?;
    }
    let failures: Vec<&Row> = report
        .rows
        .iter()
        .filter(|r| !r.errors.is_empty())
        .collect();
    if !failures.is_empty() {
        md += "\n## Errors\n\n";
        for r in failures {
            md += &format!(
                "- #{} ({}): {}\n",
                r.combination.index,
                r.combination.dataset,
                r.errors.join("; ")
            );
        }
    }
    md += "\n![ATE per combination](ate.svg)\n";
    formats::write_text(&out.join("compare.md"), &md)?;
    formats::write_text(
        &out.join("ate.svg"),
        &crate::plots::bar_chart(
            "ATE RMSE (m) beside a motionless estimate",
            &report
                .rows
                .iter()
                .map(|r| {
                    (
                        format!("#{} {}", r.combination.index, r.combination.dataset),
                        r.ate_rmse_m,
                        r.ate_static_m,
                    )
                })
                .collect::<Vec<_>>(),
        ),
    )?;
    Ok(())
}

/// A figure over the seeds of one setting: mean, least and most, over the runs that have it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    fn of(values: impl Iterator<Item = Option<f64>>) -> Option<Spread> {
        let values: Vec<f64> = values.flatten().filter(|v| v.is_finite()).collect();
        if values.is_empty() {
            return None;
        }
        Some(Spread {
            mean: values.iter().sum::<f64>() / values.len() as f64,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

/// The rows of one setting (dataset and plugins) run with several seeds or start frames.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedSummary {
    pub combination: Combination,
    /// The seeds and start frames its runs had, each once, in the order of the rows.
    pub seeds: Vec<u64>,
    pub starts: Vec<usize>,
    pub runs: usize,
    /// Runs without errors, of `runs`.
    pub ok: usize,
    /// Each figure in [`SEED_FIGURES`] order.
    pub figures: Vec<Option<Spread>>,
}

impl SeedSummary {
    fn seed_list(&self, separator: &str) -> String {
        let seeds: Vec<String> = self.seeds.iter().map(u64::to_string).collect();
        seeds.join(separator)
    }

    fn start_list(&self, separator: &str) -> String {
        let starts: Vec<String> = self.starts.iter().map(usize::to_string).collect();
        starts.join(separator)
    }
}

/// The figures summarised over seeds: CSV name, markdown header, digits, and the value.
type Figure = (&'static str, &'static str, usize, fn(&Row) -> Option<f64>);

const SEED_FIGURES: [Figure; 9] = [
    ("tracked_fraction", "tracked", 3, |r| r.tracked_fraction),
    ("ate_rmse_m", "ATE m", 4, |r| r.ate_rmse_m),
    ("rot_rmse_deg", "rot °", 3, |r| r.rot_rmse_deg),
    ("keyframe_ate_rmse_m", "keyframes: ATE m", 4, |r| {
        r.keyframe_ate_rmse_m
    }),
    ("keyframe_rot_rmse_deg", "keyframes: rot °", 3, |r| {
        r.keyframe_rot_rmse_deg
    }),
    ("final_ate_rmse_m", "final: ATE m", 4, |r| {
        r.final_ate_rmse_m
    }),
    ("final_rot_rmse_deg", "final: rot °", 3, |r| {
        r.final_rot_rmse_deg
    }),
    ("points", "points", 0, |r| r.points.map(|p| p as f64)),
    ("track_ms_median", "track ms", 2, |r| r.track_ms_median),
];

/// One summary per setting that ran two or more times with seeds or start frames, in the
/// order of its first row. Failed runs count in `ok`, not in the figures.
pub fn seed_summaries(rows: &[Row]) -> Vec<SeedSummary> {
    let mut summaries: Vec<(SeedSummary, Vec<&Row>)> = Vec::new();
    let varied = |r: &&Row| r.combination.seed.is_some() || r.combination.start.is_some();
    for row in rows.iter().filter(varied) {
        let setting = row.combination.setting();
        match summaries
            .iter_mut()
            .find(|(s, _)| s.combination.setting() == setting)
        {
            Some((_, members)) => members.push(row),
            None => summaries.push((
                SeedSummary {
                    combination: row.combination.clone(),
                    seeds: Vec::new(),
                    starts: Vec::new(),
                    runs: 0,
                    ok: 0,
                    figures: Vec::new(),
                },
                vec![row],
            )),
        }
    }
    summaries
        .into_iter()
        .filter(|(_, members)| members.len() >= 2)
        .map(|(mut summary, members)| {
            for row in &members {
                if let Some(seed) = row.combination.seed.filter(|s| !summary.seeds.contains(s)) {
                    summary.seeds.push(seed);
                }
                if let Some(start) = row
                    .combination
                    .start
                    .filter(|s| !summary.starts.contains(s))
                {
                    summary.starts.push(start);
                }
            }
            summary.runs = members.len();
            let ok: Vec<&Row> = members
                .iter()
                .copied()
                .filter(|r| r.errors.is_empty())
                .collect();
            summary.ok = ok.len();
            summary.figures = SEED_FIGURES
                .iter()
                .map(|(_, _, _, value)| Spread::of(ok.iter().map(|r| value(r))))
                .collect();
            summary
        })
        .collect()
}

fn seed_summary_markdown(summaries: &[SeedSummary]) -> String {
    let over = if summaries.iter().any(|s| !s.starts.is_empty()) {
        "seeds and start frames"
    } else {
        "seeds"
    };
    let mut md = format!(
        "\n## Over {over}\n\nMean (least–most) over the runs without errors.\n\n| dataset | slam | recon | ibr | display | seeds | starts | ok |",
    );
    for (_, header, _, _) in SEED_FIGURES {
        md += &format!(" {header} |");
    }
    md += "\n|";
    md += &" --- |".repeat(8 + SEED_FIGURES.len());
    md += "\n";
    for s in summaries {
        let c = &s.combination;
        let name = |v: &Option<String>| v.clone().unwrap_or_else(|| "—".into());
        let list = |l: String| if l.is_empty() { "—".to_string() } else { l };
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} / {} |",
            c.dataset,
            name(&c.slam),
            name(&c.reconstruction),
            name(&c.ibr),
            name(&c.display),
            list(s.seed_list(", ")),
            list(s.start_list(", ")),
            s.ok,
            s.runs
        );
        for ((_, _, digits, _), spread) in SEED_FIGURES.iter().zip(&s.figures) {
            md += &match spread {
                Some(v) => format!(
                    " {:.d$} ({:.d$}–{:.d$}) |",
                    v.mean,
                    v.min,
                    v.max,
                    d = *digits
                ),
                None => " — |".into(),
            };
        }
        md += "\n";
    }
    md
}

fn seed_summary_csv(summaries: &[SeedSummary]) -> String {
    let mut csv = String::from("dataset,slam,reconstruction,ibr,display,seeds,starts,ok");
    for (name, _, _, _) in SEED_FIGURES {
        csv += &format!(",{name}_mean,{name}_min,{name}_max");
    }
    csv += "\n";
    for s in summaries {
        let c = &s.combination;
        let opt = |v: &Option<String>| v.clone().unwrap_or_default();
        let mut fields = vec![
            format!("\"{}\"", c.dataset.replace('"', "\"\"")),
            opt(&c.slam),
            opt(&c.reconstruction),
            opt(&c.ibr),
            opt(&c.display),
            s.seed_list(" "),
            s.start_list(" "),
            s.ok.to_string(),
        ];
        for spread in &s.figures {
            match spread {
                Some(v) => fields.extend([v.mean, v.min, v.max].map(|x| x.to_string())),
                None => fields.extend(["", "", ""].map(String::from)),
            }
        }
        csv += &fields.join(",");
        csv += "\n";
    }
    csv
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    const SEEDED: &str = "[[datasets]]\nkind = \"synthetic\"\n\n\
         [matrix]\nslam = [\"oracle\", \"ptam\"]\nseeds = [3, 1]\n\n\
         [slam.ptam]\nfine_points = 500\n";

    fn only_ptam_is_seeded(id: &str) -> bool {
        id == "ptam"
    }

    #[test]
    fn a_seeded_slam_runs_once_per_seed_and_the_others_once() {
        let plan = plan(SEEDED, "c.toml", &only_ptam_is_seeded).unwrap();
        let runs: Vec<(Option<&str>, Option<u64>)> = plan
            .combinations
            .iter()
            .map(|(c, _)| (c.slam.as_deref(), c.seed))
            .collect();
        assert_eq!(
            runs,
            [
                (Some("oracle"), None),
                (Some("ptam"), Some(3)),
                (Some("ptam"), Some(1))
            ]
        );
        let indices: Vec<usize> = plan.combinations.iter().map(|(c, _)| c.index).collect();
        assert_eq!(indices, [0, 1, 2]);
        let config: toml::Table = plan.combinations[2].1.parse().unwrap();
        let ptam = config["slam"]["ptam"].as_table().unwrap();
        assert_eq!(ptam["seed"].as_integer(), Some(1));
        assert_eq!(ptam["fine_points"].as_integer(), Some(500));
        let oracle: toml::Table = plan.combinations[0].1.parse().unwrap();
        assert!(oracle["slam"].get("oracle").is_none(), "{oracle}");
    }

    #[test]
    fn seeds_twice_or_also_in_the_slam_table_are_refused() {
        let twice = SEEDED.replace("[3, 1]", "[3, 1, 3]");
        let error = plan(&twice, "c.toml", &only_ptam_is_seeded)
            .err()
            .unwrap()
            .to_string();
        assert!(
            error.contains("c.toml") && error.contains("3 twice"),
            "{error}"
        );
        let both = SEEDED.replace("fine_points = 500", "seed = 4");
        let error = plan(&both, "c.toml", &only_ptam_is_seeded)
            .err()
            .unwrap()
            .to_string();
        assert!(error.contains("slam.ptam.seed"), "{error}");
        let negative = SEEDED.replace("[3, 1]", "[-1]");
        assert!(plan(&negative, "c.toml", &only_ptam_is_seeded).is_err());
    }

    #[test]
    fn each_start_frame_is_a_run_from_there_within_the_datasets_range() {
        let text = "[[datasets]]\nkind = \"synthetic\"\n\n[[datasets]]\nkind = \"synthetic\"\nrange = [10, 50]\n\n\
             [matrix]\nslam = [\"ptam\"]\nseeds = [1, 2]\nstarts = [0, 5]\n";
        let plan = plan(text, "c.toml", &only_ptam_is_seeded).unwrap();
        let runs: Vec<(Option<u64>, Option<usize>, Vec<i64>)> = plan
            .combinations
            .iter()
            .map(|(c, run)| {
                let run: toml::Table = run.parse().unwrap();
                let range = run["dataset"]["range"].as_array().unwrap();
                (
                    c.seed,
                    c.start,
                    range.iter().map(|v| v.as_integer().unwrap()).collect(),
                )
            })
            .collect();
        let whole = |s: i64| vec![s, i64::MAX];
        assert_eq!(
            runs,
            [
                (Some(1), Some(0), whole(0)),
                (Some(1), Some(5), whole(5)),
                (Some(2), Some(0), whole(0)),
                (Some(2), Some(5), whole(5)),
                (Some(1), Some(0), vec![10, 50]),
                (Some(1), Some(5), vec![15, 50]),
                (Some(2), Some(0), vec![10, 50]),
                (Some(2), Some(5), vec![15, 50]),
            ]
        );
        let twice = text.replace("[0, 5]", "[0, 5, 0]");
        let error = plan_error(&twice);
        assert!(
            error.contains("c.toml") && error.contains("0 twice"),
            "{error}"
        );
        let malformed = text.replace("range = [10, 50]", "range = \"all\"");
        let error = plan_error(&malformed);
        assert!(error.contains("expected [start, end]"), "{error}");
    }

    fn plan_error(text: &str) -> String {
        plan(text, "c.toml", &only_ptam_is_seeded)
            .err()
            .unwrap()
            .to_string()
    }

    #[test]
    fn start_frames_are_summarised_with_the_seeds() {
        let at = |seed: u64, start: usize, rot: f64| {
            let mut row = row("ptam", Some(seed), Some(rot), &[]);
            row.combination.start = Some(start);
            row
        };
        let rows = [at(1, 0, 1.0), at(1, 5, 2.0), at(2, 0, 3.0), at(2, 5, 6.0)];
        let summaries = seed_summaries(&rows);
        assert_eq!(summaries.len(), 1, "{summaries:?}");
        let summary = &summaries[0];
        assert_eq!(
            (summary.seeds.as_slice(), summary.starts.as_slice()),
            (&[1, 2][..], &[0, 5][..])
        );
        assert_eq!((summary.runs, summary.ok), (4, 4));
        let rot = SEED_FIGURES
            .iter()
            .position(|f| f.0 == "rot_rmse_deg")
            .unwrap();
        assert_eq!(
            summary.figures[rot],
            Some(Spread {
                mean: 3.0,
                min: 1.0,
                max: 6.0
            })
        );
        let md = seed_summary_markdown(&summaries);
        assert!(md.contains("## Over seeds and start frames"), "{md}");
        assert!(md.contains("| 1, 2 | 0, 5 | 4 / 4 |"), "{md}");
        assert!(seed_summary_csv(&summaries).contains(",1 2,0 5,4,"));
    }

    #[test]
    fn every_example_compare_config_plans() {
        let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/compare");
        let mut seen = 0;
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            let text = std::fs::read_to_string(&path).unwrap();
            let origin = path.display().to_string();
            let plan = plan(&text, &origin, &|id| id == "ptam" || id == "direct").unwrap();
            assert!(!plan.combinations.is_empty(), "{origin}");
            if path.ends_with("fr1-rpy-seeds.toml") {
                assert_eq!(plan.combinations.len(), 32, "{origin}");
            }
            if path.ends_with("fr1-rpy-starts.toml") {
                assert_eq!(plan.combinations.len(), 30, "{origin}");
            }
            seen += 1;
        }
        assert!(seen >= 4, "{seen} example configs in {}", folder.display());
    }

    fn row(slam: &str, seed: Option<u64>, rot: Option<f64>, errors: &[&str]) -> Row {
        let combination = Combination {
            index: 0,
            dataset: "tum:x".into(),
            slam: Some(slam.into()),
            reconstruction: None,
            ibr: None,
            display: None,
            seed,
            start: None,
        };
        let mut row = failed_row(combination, String::new(), 1.0, Path::new("r"));
        row.errors = errors.iter().map(|e| e.to_string()).collect();
        row.rot_rmse_deg = rot;
        row
    }

    #[test]
    fn seed_summaries_give_mean_and_range_over_runs_without_errors() {
        let rows = [
            row("oracle", None, Some(0.0), &[]),
            row("ptam", Some(1), Some(1.0), &[]),
            row("ptam", Some(2), Some(2.5), &[]),
            row("ptam", Some(3), Some(9.0), &["slam: lost"]),
            row("direct", Some(1), Some(4.0), &[]),
        ];
        let summaries = seed_summaries(&rows);
        // The oracle has no seed and direct only one: nothing to summarise for them.
        assert_eq!(summaries.len(), 1);
        let ptam = &summaries[0];
        assert_eq!(ptam.seeds, [1, 2, 3]);
        assert_eq!(ptam.ok, 2);
        let rot = SEED_FIGURES
            .iter()
            .position(|f| f.0 == "rot_rmse_deg")
            .unwrap();
        assert_eq!(
            ptam.figures[rot],
            Some(Spread {
                mean: 1.75,
                min: 1.0,
                max: 2.5
            })
        );
        let ate = SEED_FIGURES
            .iter()
            .position(|f| f.0 == "ate_rmse_m")
            .unwrap();
        assert_eq!(ptam.figures[ate], None);
        let md = seed_summary_markdown(&summaries);
        assert!(md.contains("| 1, 2, 3 | — | 2 / 3 |"), "{md}");
        assert!(md.contains("1.750 (1.000–2.500)"), "{md}");
        let csv = seed_summary_csv(&summaries);
        assert_eq!(csv.lines().count(), 2);
        assert!(csv.contains(",1.75,1,2.5"), "{csv}");
    }
}
