//! `remar`: runs the pipeline on a dataset, lists plugins, prints formats.
use std::{path::PathBuf, process::ExitCode};

use clap::{Parser, Subcommand};
use remar::{
    config::{self, Source},
    loader::{self, Registry},
    pipeline::{self, RunOptions},
};

const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (plugin ABI ",
    remar_core::abi_version!(),
    ")"
);

#[derive(Parser)]
#[command(name = "remar", version, long_version = LONG_VERSION, about = "Remote AR instructions: SLAM, reconstruction, image-based rendering, overlay")]
struct Cli {
    /// A folder to load plugins from, searched before REMAR_PLUGIN_PATH and the executable's folder.
    #[arg(long = "plugin-dir", global = true)]
    plugin_dirs: Vec<PathBuf>,
    /// No progress bars.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the pipeline on a dataset (with no --config: the built-in default).
    Run {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output folder (overrides output.dir).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a config key: --set dataset.kind=tum (values are TOML).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// List the plugins found: id, role, version, ABI, capabilities, path.
    Plugins {
        /// Print one plugin's default config table instead.
        #[arg(long, value_name = "ID")]
        defaults: Option<String>,
    },
    /// Write the synthetic sequence to disk in TUM layout, with mesh, instructions and camera.
    Synth {
        #[arg(long)]
        out: PathBuf,
        /// A config whose [dataset] is synthetic; without it, the default synthetic scene.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Override a key: --set dataset.synthetic.frames=60.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Print the JSON Schema of the instructions file.
    Schema,
    /// Place, list and remove control elements in a run's instructions.json.
    #[command(subcommand)]
    Instruct(Instruct),
    /// Metrics on files.
    #[command(subcommand)]
    Eval(Eval),
    /// Speed measurements.
    #[command(subcommand)]
    Bench(Bench),
    /// Every combination of the listed backends on the listed datasets, side by side.
    #[command(args_conflicts_with_subcommands = true)]
    Compare {
        #[command(subcommand)]
        action: Option<CompareAction>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run only the i-th of n slices of the matrix (1 ≤ i ≤ n).
        #[arg(long, value_name = "i/n")]
        shard: Option<String>,
        #[arg(long, default_value = "runs/compare")]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum Instruct {
    /// Place an element where a keyframe pixel's ray meets the run's mesh.
    Add(Box<AddArgs>),
    /// List the elements of a run.
    List {
        #[arg(long)]
        run: PathBuf,
    },
    /// Remove an element from a run.
    Remove {
        #[arg(long)]
        run: PathBuf,
        id: String,
    },
}

#[derive(clap::Args)]
struct AddArgs {
    /// The run folder (with map/ and mesh.ply); its instructions.json is updated.
    #[arg(long)]
    run: PathBuf,
    /// circle, octagon, rectangle or polygon (with --points).
    #[arg(long)]
    shape: String,
    /// Polygon outline in the unit square: "x,y;x,y;x,y…".
    #[arg(long)]
    points: Option<String>,
    /// keyframe:ID:u,v — pixel (u, v) of keyframe ID (as in map/images/keyframe-ID.png).
    #[arg(long)]
    at: String,
    #[arg(long)]
    id: Option<String>,
    #[arg(long)]
    label: Option<String>,
    /// Width[,height] in map units (default: 8 % of the distance from the keyframe).
    #[arg(long, value_name = "W[,H]")]
    size: Option<String>,
    /// centre, top, bottom, left or right: what rotations turn about.
    #[arg(long, default_value = "centre")]
    pivot: String,
    /// Turn by this many degrees (a continuous motion).
    #[arg(long, value_name = "DEG", allow_hyphen_values = true)]
    rotate: Option<f64>,
    /// Axis of the turn in the element's frame: x, y or z (z: in the surface plane).
    #[arg(long)]
    axis: Option<String>,
    /// Move by dx,dy,dz (map units, element frame) (a continuous motion).
    #[arg(long, value_name = "DX,DY,DZ", allow_hyphen_values = true)]
    translate: Option<String>,
    /// Seconds from start to end of a continuous motion.
    #[arg(long)]
    duration: Option<f64>,
    /// ping-pong, loop, or once[:HOLD_S].
    #[arg(long)]
    repeat: Option<String>,
    /// Step motion: "dx,dy,dz@hold_s;…".
    #[arg(long, allow_hyphen_values = true)]
    steps: Option<String>,
    /// With --steps: grow to this scale and back at each step.
    #[arg(long)]
    pulse: Option<f64>,
}

#[derive(Subcommand)]
enum Bench {
    /// 3D Delaunay of random and surface-sampled points: points per second.
    Delaunay {
        /// Point counts to time.
        #[arg(long, num_args = 1.., default_values_t = [10_000usize, 100_000])]
        points: Vec<usize>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

#[derive(Subcommand)]
enum CompareAction {
    /// Join the reports of shards (folders holding compare.json) into one.
    Merge {
        dirs: Vec<PathBuf>,
        #[arg(long, default_value = "runs/compare")]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum Eval {
    /// Trajectory accuracy of an estimate (TUM format) against ground truth (TUM format).
    Traj {
        #[arg(long)]
        gt: PathBuf,
        #[arg(long)]
        est: PathBuf,
        /// sim3 for monocular estimates (scale unknown), se3 where the scale is metric.
        #[arg(long, default_value = "sim3")]
        align: String,
        #[arg(long)]
        json: bool,
        /// Also write each frame's errors to this CSV file (timestamp, position error in
        /// metres, rotation error in degrees, after the same alignments).
        #[arg(long, value_name = "FILE")]
        per_frame: Option<PathBuf>,
    },
    /// Accuracy (median, 90th percentile) and completeness of a mesh against the true one.
    Mesh {
        #[arg(long)]
        gt: PathBuf,
        #[arg(long)]
        est: PathBuf,
        /// Completeness threshold in metres.
        #[arg(long, default_value_t = 0.01)]
        tau: f64,
        /// Points sampled on each surface.
        #[arg(long, default_value_t = 100_000)]
        samples: usize,
        /// Move the estimate into the truth's frame first: "scale tx ty tz qx qy qz qw"
        /// (e.g. the alignment of the run's trajectory).
        #[arg(long, value_name = "S TX TY TZ QX QY QZ QW")]
        sim3: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// PSNR, SSIM and coverage of a rendered image against a reference over a mask.
    Images {
        #[arg(long)]
        reference: PathBuf,
        #[arg(long)]
        image: PathBuf,
        /// White where pixels count; all pixels without it.
        #[arg(long)]
        mask: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match execute(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn execute(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Eval(Eval::Traj {
            gt,
            est,
            align,
            json,
            per_frame,
        }) => {
            let alignment = remar_core::metrics::trajectory::Alignment::parse(&align)
                .ok_or_else(|| anyhow::anyhow!("--align {align}: expected sim3 or se3"))?;
            let errors = remar::eval::trajectory(&gt, &est, alignment, per_frame.as_deref())?;
            println!("{}", remar::eval::print_trajectory(&errors, json));
            Ok(ExitCode::SUCCESS)
        }
        Command::Compare {
            action: Some(CompareAction::Merge { dirs, out }),
            ..
        } => {
            let report = remar::compare::merge(&dirs, &out)?;
            eprintln!(
                "merged {} rows of {} into {}",
                report.rows.len(),
                report.combinations,
                out.join("compare.md").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Compare {
            action: None,
            config,
            shard,
            out,
        } => {
            let config = config.ok_or_else(|| {
                anyhow::anyhow!("remar compare needs --config F (or `remar compare merge DIR…`)")
            })?;
            let shard = shard
                .as_deref()
                .map(remar::compare::parse_shard)
                .transpose()?
                .unwrap_or((1, 1));
            let registry = Registry::discover(&loader::search_path(&cli.plugin_dirs));
            let report = remar::compare::run(&config, shard, &out, &registry, cli.quiet)?;
            let failed = report.rows.iter().filter(|r| r.status != "ok").count();
            eprintln!(
                "{} combinations run ({} failed); wrote {}",
                report.rows.len(),
                failed,
                out.join("compare.md").display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval(Eval::Mesh {
            gt,
            est,
            tau,
            samples,
            sim3,
            json,
        }) => {
            let truth_from_estimate = sim3
                .as_deref()
                .map(remar::eval::parse_sim3)
                .transpose()?
                .unwrap_or_else(remar_core::nalgebra::Similarity3::identity);
            let errors = remar::eval::mesh(&gt, &est, tau, samples, &truth_from_estimate)?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({ "mesh": errors }))?
                );
            } else {
                println!(
                    "accuracy median  {:.6} m\naccuracy p90     {:.6} m\ncompleteness     {:.4} (τ = {} m)\nsamples          {}",
                    errors.accuracy_median_m, errors.accuracy_p90_m, errors.completeness, errors.tau_m, errors.samples
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval(Eval::Images {
            reference,
            image,
            mask,
        }) => {
            let values = remar::eval::images(&reference, &image, mask.as_deref())?;
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({ "ibr": values }))?
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Delaunay { points, seed }) => {
            println!(
                "{:<8} {:>9} {:>10} {:>12} {:>14}",
                "points", "n", "seconds", "points/s", "tetrahedra"
            );
            for n in points {
                for t in remar::bench::delaunay(n, seed)? {
                    println!(
                        "{:<8} {:>9} {:>10.3} {:>12.0} {:>14}",
                        t.kind,
                        t.points,
                        t.seconds,
                        t.points as f64 / t.seconds,
                        t.tetrahedra
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Instruct(action) => instruct(action),
        Command::Schema => {
            print!("{}", remar_core::instructions::generated_schema());
            Ok(ExitCode::SUCCESS)
        }
        Command::Synth { out, config, sets } => {
            let source = match &config {
                Some(path) => Source::file(path)?,
                None => Source {
                    text: "[dataset]\nkind = \"synthetic\"\n".into(),
                    origin: "the synthetic default".into(),
                    base_dir: PathBuf::new(),
                },
            };
            let config = config::resolve(&source, &sets, &Registry::default())?;
            let frames = remar::synth::write_sequence(&config.dataset, &out, cli.quiet)?;
            if !cli.quiet {
                eprintln!(
                    "wrote {frames} frames to {} (TUM layout; read it with dataset.kind = \"tum\")",
                    out.display()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Plugins { defaults } => {
            let registry = Registry::discover(&loader::search_path(&cli.plugin_dirs));
            plugins(&registry, defaults.as_deref())
        }
        Command::Run { config, out, sets } => {
            let registry = Registry::discover(&loader::search_path(&cli.plugin_dirs));
            for failure in &registry.failures {
                tracing::warn!("skipping {}: {}", failure.path.display(), failure.reason);
            }
            let source = match &config {
                Some(path) => Source::file(path)?,
                None => Source::default_config(),
            };
            let config = config::resolve(&source, &sets, &registry)?;
            let output_dir = out.unwrap_or_else(|| config.output_dir.clone());
            let outcome = pipeline::run(
                &config,
                &registry,
                &RunOptions {
                    output_dir,
                    quiet: cli.quiet,
                },
            )?;
            let report = &outcome.report;
            if !cli.quiet {
                eprintln!(
                    "{} frames of {} ({}×{}, ground truth for {}); wrote {}",
                    report.dataset.frames,
                    report.dataset.path,
                    report.dataset.width,
                    report.dataset.height,
                    report.dataset.ground_truth_frames,
                    outcome.output_dir.join("report.md").display()
                );
            }
            for note in &report.errors {
                eprintln!("error in stage {}: {}", note.stage, note.message);
            }
            Ok(if report.errors.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
    }
}

fn instruct(action: Instruct) -> anyhow::Result<ExitCode> {
    use remar::instruct;
    match action {
        Instruct::Add(args) => {
            let AddArgs {
                run,
                shape,
                points,
                at,
                id,
                label,
                size,
                pivot,
                rotate,
                axis,
                translate,
                duration,
                repeat,
                steps,
                pulse,
            } = *args;
            let size = size.as_deref().map(instruct::parse_size).transpose()?;
            let options = instruct::AddOptions {
                id,
                label,
                shape: instruct::parse_shape(&shape, points.as_deref())?,
                at: instruct::parse_at(&at)?,
                size,
                pivot: instruct::parse_pivot(&pivot)?,
                motion: instruct::parse_motion(&instruct::MotionFlags {
                    rotate_deg: rotate,
                    axis,
                    translate,
                    duration_s: duration,
                    repeat,
                    steps,
                    pulse,
                })?,
            };
            let element = instruct::add(&run, &options)?;
            let p = element.anchor.position;
            println!(
                "added {} at ({:.4}, {:.4}, {:.4}), normal ({:.3}, {:.3}, {:.3}), {:.4} × {:.4}",
                element.id,
                p[0],
                p[1],
                p[2],
                element.anchor.normal[0],
                element.anchor.normal[1],
                element.anchor.normal[2],
                element.width,
                element.height
            );
        }
        Instruct::List { run } => print!("{}", instruct::list(&run)?),
        Instruct::Remove { run, id } => {
            instruct::remove(&run, &id)?;
            println!("removed {id}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn plugins(registry: &Registry, defaults: Option<&str>) -> anyhow::Result<ExitCode> {
    if let Some(id) = defaults {
        let Some(plugin) = registry.find(id) else {
            anyhow::bail!(
                "no plugin `{id}`; found: {} (searched: {})",
                registry
                    .plugins
                    .iter()
                    .map(|p| p.id.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                registry.searched_text()
            );
        };
        let text = remar_core::abi::module_defaults(plugin.module)?;
        println!("[{}.{}]\n{}", plugin.role, plugin.id, text.trim_end());
        return Ok(ExitCode::SUCCESS);
    }
    let capabilities: Vec<String> = registry
        .plugins
        .iter()
        .map(|p| {
            if p.capabilities.is_empty() {
                "-".to_string()
            } else {
                p.capabilities.join(",")
            }
        })
        .collect();
    // The column as wide as its longest entry, so that the paths line up.
    let width = capabilities.iter().map(String::len).fold(24, usize::max);
    println!(
        "{:<16} {:<15} {:<9} {:<6} {:<width$} path",
        "id", "role", "version", "abi", "capabilities"
    );
    for (p, caps) in registry.plugins.iter().zip(&capabilities) {
        println!(
            "{:<16} {:<15} {:<9} {:<6} {:<width$} {}",
            p.id,
            p.role.key(),
            p.version,
            p.abi_version,
            caps,
            p.location()
        );
    }
    if registry.plugins.is_empty() {
        println!("(no plugins found; searched: {})", registry.searched_text());
    }
    for failure in &registry.failures {
        println!("not loaded: {}", failure.reason);
    }
    println!(
        "host ABI {}; searched: {}",
        loader::host_abi(),
        registry.searched_text()
    );
    Ok(ExitCode::SUCCESS)
}
