//! One run: dataset → SLAM → reconstruction → IBR, with the display drawing over tracked
//! frames; outputs and the report in the run folder. A stage whose plugin fails is recorded
//! in the report and the stages after it are skipped; the run still finishes.
use std::{
    path::{Path, PathBuf},
    time::Instant,
};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use remar_core::{
    abi::{DisplayHandle, IbrHandle, ReconstructionHandle, SlamHandle},
    dataset::{self, CameraSpec, DatasetInfo, DatasetKind, SceneTruth},
    formats::{self, colmap, ply, tum::StampedPose},
    instructions::Instructions,
    map::SceneMap,
    mesh::{Mesh, TexturedMesh},
    metrics::{self, trajectory::Alignment},
    nalgebra::{self, Isometry3, Similarity3},
    roles::{Role, SlamCommand},
    PluginError,
};

use crate::{
    config::Config,
    final_trajectory,
    held_out::{self, HeldOut},
    loader::Registry,
    report::{
        peak_rss_bytes, BytesSection, DatasetSection, IbrSection, MeshSection, OverlaySection,
        PipelineSection, Report, SlamSection, StageNote, StagesMs, UpdateSection,
    },
};

pub struct RunOptions {
    pub output_dir: PathBuf,
    pub quiet: bool,
}

pub struct RunOutcome {
    pub report: Report,
    pub output_dir: PathBuf,
}

struct Stages {
    slam: Option<SlamHandle>,
    reconstruction: Option<ReconstructionHandle>,
    ibr: Option<IbrHandle>,
    display: Option<DisplayHandle>,
}

fn instantiate<T>(
    config: &Config,
    registry: &Registry,
    role: Role,
    make: impl Fn(remar_core::abi::PluginModuleRef, &str) -> Result<T, PluginError>,
) -> anyhow::Result<Option<T>> {
    let Some(choice) = config.stage(role) else {
        return Ok(None);
    };
    let plugin = registry.find(&choice.plugin).with_context(|| {
        format!(
            "{role} plugin `{}` is no longer in the registry",
            choice.plugin
        )
    })?;
    let handle = make(plugin.module, &choice.config_toml).map_err(|e| {
        anyhow::anyhow!(
            "{role} plugin `{}` ({}) could not start from its table [{role}.{}]: {e}",
            plugin.id,
            plugin.location(),
            plugin.id
        )
    })?;
    Ok(Some(handle))
}

fn progress(quiet: bool, length: Option<usize>, label: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = match length {
        Some(n) => ProgressBar::new(n as u64),
        None => ProgressBar::new_spinner(),
    };
    let style = ProgressStyle::with_template("{prefix:>14} [{bar:40}] {pos}/{len} {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    bar.set_style(style);
    bar.set_prefix(label.to_string());
    bar
}

fn elapsed_ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1000.0
}

fn write_error(path: &Path) -> impl Fn(std::io::Error) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("cannot write {}: {e}", path.display())
}

/// Everything a run checks before it writes anything: the dataset opens, the instructions
/// parse, and every configured plugin accepts its table.
pub struct Prepared {
    dataset: Option<dataset::Dataset>,
    /// A COLMAP model given as the dataset: the map itself, in place of SLAM.
    model: Option<(DatasetInfo, SceneMap)>,
    instructions: Option<Instructions>,
    stages: Stages,
}

pub fn prepare(config: &Config, registry: &Registry) -> anyhow::Result<Prepared> {
    let (dataset, model) = if config.dataset.kind == DatasetKind::Colmap {
        if config.stage(Role::Slam).is_some() {
            bail!("dataset.kind = \"colmap\" is a map already: set pipeline.slam = \"none\"");
        }
        (None, Some(read_colmap(config)?))
    } else {
        (
            Some(dataset::open(&config.dataset, &config.base_dir)?),
            None,
        )
    };
    let instructions = match &config.instructions {
        Some(path) => Some(Instructions::read(path)?),
        None => None,
    };
    let stages = Stages {
        slam: instantiate(config, registry, Role::Slam, SlamHandle::new)?,
        reconstruction: instantiate(
            config,
            registry,
            Role::Reconstruction,
            ReconstructionHandle::new,
        )?,
        ibr: instantiate(config, registry, Role::Ibr, IbrHandle::new)?,
        display: instantiate(config, registry, Role::Display, DisplayHandle::new)?,
    };
    Ok(Prepared {
        dataset,
        model,
        instructions,
        stages,
    })
}

/// Runs the pipeline. Problems found before any output is written (a missing dataset, an
/// unreadable instructions file, a plugin refusing its config) are errors and leave the
/// output folder untouched; a stage failing later is recorded in the report.
pub fn run(
    config: &Config,
    registry: &Registry,
    options: &RunOptions,
) -> anyhow::Result<RunOutcome> {
    let Prepared {
        mut dataset,
        model,
        instructions,
        mut stages,
    } = prepare(config, registry)?;
    let out = &options.output_dir;
    if out.exists() && !out.is_dir() {
        bail!("output {} exists and is not a folder", out.display());
    }
    let info = match (&dataset, &model) {
        (Some(dataset), _) => dataset.info.clone(),
        (None, Some((info, _))) => info.clone(),
        (None, None) => bail!("no dataset"),
    };
    let camera = info.camera;
    // A command for a frame the dataset does not have is a mistake in the config: say so
    // before anything is written.
    let first_frame = config.dataset.range.map_or(0, |[start, _]| start as u64);
    if let Some(frames) = info.frame_count {
        let last_frame = first_frame + frames as u64 - 1;
        if let Some(c) = config
            .commands
            .iter()
            .find(|c| !(first_frame..=last_frame).contains(&c.frame))
        {
            bail!(
                "pipeline.commands: {} at frame {}, but the frames read are {first_frame} to {last_frame}",
                c.command.key(),
                c.frame
            );
        }
    }
    let mut commands = config.commands.iter().peekable();
    let mut feature_log = None;
    let mut errors = Vec::new();
    let mut skipped = Vec::new();
    let mut stages_ms = StagesMs::default();
    let stage_error = |stage: Role, e: &PluginError| StageNote {
        stage: stage.key().into(),
        message: e.to_string(),
    };

    if let Some(slam) = stages.slam.as_mut() {
        if let Err(e) = slam.start(&camera) {
            errors.push(stage_error(Role::Slam, &e));
            stages.slam = None;
        }
    }
    // A map to start from is input: one that does not load stops the run before it writes.
    if let (Some(slam), Some(map)) = (stages.slam.as_mut(), config.load_map.as_ref()) {
        let dir = map.to_str().ok_or_else(|| {
            anyhow::anyhow!("pipeline.load_map = {}: not a UTF-8 path", map.display())
        })?;
        slam.load_map(dir)
            .map_err(|e| anyhow::anyhow!("pipeline.load_map = {}: {e}", map.display()))?;
    }
    std::fs::create_dir_all(out)
        .map_err(|e| anyhow::anyhow!("cannot create output folder {}: {e}", out.display()))?;
    let config_path = out.join("config.toml");
    formats::write_text(&config_path, &config.text).map_err(write_error(&config_path))?;
    if config.write_features && stages.slam.is_some() {
        feature_log = Some(
            crate::features::FeatureLog::new(out.join("features"))
                .map_err(|e| anyhow::anyhow!("output.features: {e}"))?,
        );
    }
    // The frame loop: every frame is read (a run with no SLAM checks the dataset), tracked
    // when a SLAM plugin is configured, and drawn over when a display plugin is.
    let bar = progress(options.quiet, info.frame_count, "frames");
    let loop_start = Instant::now();
    let mut frames_read = 0usize;
    let mut trajectory = Vec::new();
    // Each trajectory entry's truth, and the tracked poses of the frames made keyframes, for
    // the final trajectory.
    let mut trajectory_truth = Vec::new();
    let mut keyframes_made = Vec::new();
    let mut evaluated_pairs: Vec<(Isometry3<f64>, Isometry3<f64>)> = Vec::new();
    let mut evaluated_times = Vec::new();
    let mut track_ms = Vec::new();
    let mut initialised_at = None;
    let mut relocalisations = 0usize;
    let mut slam_ms = 0.0;
    // Per frame in reading order, its tracked pose: the overlay pass draws by it.
    let mut tracked_poses: Vec<Option<remar_core::Se3>> = Vec::new();
    // The frames again, for the overlay drawn once the model exists.
    let mut kept_frames = crate::display::KeptFrames::new();
    let mut dataset_error = None;
    let had_slam = stages.slam.is_some();
    let mut held_out = HeldOut::new(info.frame_count);
    // Without a display, only the frames the plane sweep of `overlay.true_track_px` reads.
    let has_truth = info.ground_truth.iter().any(Option::is_some);
    let sweep_stride = info
        .frame_count
        .filter(|_| has_truth)
        .map(|n| n.div_ceil(SWEEP_VIEWS).max(1));
    while let Some(frame) = dataset.as_mut().and_then(|d| d.next_frame()) {
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => {
                dataset_error = Some(e.to_string());
                break;
            }
        };
        frames_read += 1;
        tracked_poses.push(None);
        if stages.display.is_some()
            || sweep_stride.is_some_and(|stride| (frames_read - 1).is_multiple_of(stride))
        {
            kept_frames.keep(frame.index, frame.timestamp, &frame.image);
        }
        bar.inc(1);
        let Some(slam) = stages.slam.as_mut() else {
            continue;
        };
        let mut given = Ok(());
        while let Some(c) = commands.next_if(|c| c.frame <= frame.index) {
            given = given.and_then(|()| {
                if c.frame == frame.index {
                    slam.command(c.command).map_err(|e| e.to_string())
                } else {
                    Err(format!("frame {} was never read", c.frame))
                }
                .map_err(|e| format!("frame {}: command {}: {e}", frame.index, c.command.key()))
            });
        }
        if let Err(message) = given {
            errors.push(StageNote {
                stage: "slam".into(),
                message,
            });
            stages.slam = None;
            continue;
        }
        let start = Instant::now();
        let tracked = slam.track(&frame);
        let ms = elapsed_ms(start);
        slam_ms += ms;
        track_ms.push(ms);
        let output = match tracked {
            Ok(output) => output,
            Err(e) => {
                errors.push(StageNote {
                    stage: "slam".into(),
                    message: format!("frame {}: {e}", frame.index),
                });
                stages.slam = None;
                continue;
            }
        };
        relocalisations += usize::from(output.relocalised);
        let pose = output
            .world_from_camera
            .into_option()
            .filter(|_| output.state.is_tracked());
        let Some(world_from_camera) = pose else {
            continue;
        };
        if !world_from_camera.is_valid() {
            errors.push(StageNote {
                stage: "slam".into(),
                message: format!(
                    "frame {}: the plugin returned a non-finite pose",
                    frame.index
                ),
            });
            stages.slam = None;
            continue;
        }
        initialised_at.get_or_insert(frame.index);
        if let Some(log) = feature_log.as_mut() {
            let recorded = slam
                .tracked_features()
                .map_err(|e| e.to_string())
                .and_then(|features| log.record(&frame, &features));
            if let Err(message) = recorded {
                errors.push(StageNote {
                    stage: "features".into(),
                    message,
                });
                feature_log = None;
            }
        }
        if let Some(slot) = tracked_poses.last_mut() {
            *slot = Some(world_from_camera);
        }
        if stages.ibr.is_some() {
            held_out.offer(
                frames_read - 1,
                frame.index,
                frame.timestamp,
                &frame.image,
                world_from_camera,
                output.keyframe_added,
            );
        }
        let stamped = StampedPose {
            timestamp: frame.timestamp,
            world_from_camera: world_from_camera.to_isometry(),
        };
        trajectory.push(stamped);
        if output.keyframe_added {
            keyframes_made.push(stamped);
        }
        let truth = frame.ground_truth.into_option().map(|t| t.to_isometry());
        trajectory_truth.push(truth);
        if let Some(truth) = truth {
            evaluated_pairs.push((stamped.world_from_camera, truth));
            evaluated_times.push(frame.timestamp);
        }
    }
    bar.finish_and_clear();
    stages_ms.dataset = Some(elapsed_ms(loop_start) - slam_ms);
    if let Some(log) = feature_log {
        let path = out.join("features.csv");
        if let Err(e) = formats::write_text(&path, &log.into_csv()) {
            errors.push(StageNote {
                stage: "features".into(),
                message: format!("{}: {e}", path.display()),
            });
        }
    }
    // Commands for frames past the end (a dataset of unknown length) were never given.
    if stages.slam.is_some() {
        for c in commands {
            errors.push(StageNote {
                stage: "slam".into(),
                message: format!(
                    "command {} at frame {} was not given: the sequence ended first",
                    c.command.key(),
                    c.frame
                ),
            });
        }
    }
    if let Some(message) = dataset_error {
        errors.push(StageNote {
            stage: "dataset".into(),
            message,
        });
    }

    // The map, once the sequence has ended.
    let from_model = model.is_some();
    let mut snapshot: Option<SceneMap> = model.map(|(_, map)| map);
    if from_model {
        frames_read = info.frame_count.unwrap_or(0);
    }
    if let Some(slam) = stages.slam.as_mut() {
        let start = Instant::now();
        let result = slam
            .command(SlamCommand::Finish)
            .and_then(|()| slam.snapshot());
        slam_ms += elapsed_ms(start);
        if config.save_map && result.is_ok() {
            let dir = out.join("slam-map");
            if let Err(e) = slam.save_map(&dir.to_string_lossy()) {
                errors.push(StageNote {
                    stage: "slam".into(),
                    message: format!("the map was not saved to {}: {e}", dir.display()),
                });
            }
        }
        match result {
            Ok(map) => match map.validate() {
                Ok(()) => snapshot = Some(map),
                Err(e) => errors.push(StageNote {
                    stage: "slam".into(),
                    message: format!("the map snapshot is inconsistent: {e}"),
                }),
            },
            Err(e) => errors.push(stage_error(Role::Slam, &e)),
        }
    }
    if had_slam {
        stages_ms.slam = Some(slam_ms);
        let path = out.join("trajectory.tum");
        formats::tum::write_tum(&path, &trajectory)?;
    } else {
        let message = if from_model {
            "the COLMAP model is the map"
        } else {
            "no SLAM plugin configured (pipeline.slam)"
        };
        skipped.push(StageNote {
            stage: "slam".into(),
            message: message.into(),
        });
    }
    let final_trajectory = snapshot
        .as_ref()
        .filter(|_| had_slam)
        .and_then(|map| final_trajectory::refine(&trajectory, &keyframes_made, &map.keyframes));
    if let Some(refined) = &final_trajectory {
        formats::tum::write_tum(&out.join("trajectory-final.tum"), refined)?;
        held_out.move_to(refined);
    }
    if let Some(map) = &snapshot {
        ply::write_points(&out.join("points.ply"), &map.points)?;
        if had_slam {
            // The map as a COLMAP text model, for COLMAP, OpenMVS or a later run.
            colmap::write_model(map, &out.join("map"))?;
        }
    }

    // The point filters feed the reconstruction; without one they have nothing to do.
    let mut filter_steps = Vec::new();
    let filtered = match (&snapshot, stages.reconstruction.is_some()) {
        (Some(map), true) => {
            let start = Instant::now();
            let (filtered, steps) = remar_core::filters::apply(map, &config.filters)?;
            stages_ms.filters = Some(elapsed_ms(start));
            ply::write_points(&out.join("points-filtered.ply"), &filtered.points)?;
            filter_steps = steps;
            Some(filtered)
        }
        _ => None,
    };
    let mesh = run_reconstruction(
        &mut stages,
        filtered.as_ref().or(snapshot.as_ref()),
        out,
        &mut stages_ms,
        &mut errors,
        &mut skipped,
    )?;
    let reconstruction_update = match (&mesh, config.measure_update) {
        (Some(_), true) => measure_update(
            &mut stages,
            filtered.as_ref().or(snapshot.as_ref()),
            stages_ms.reconstruction,
            &mut errors,
        ),
        _ => None,
    };
    let (ibr_section, baked_model) = run_ibr(
        &mut stages,
        snapshot.as_ref(),
        mesh.as_ref(),
        (&camera, &mut held_out),
        out,
        &mut stages_ms,
        &mut errors,
        &mut skipped,
    )?;

    // The trajectory's Sim(3), computed once for the plots, the overlay and the mesh figures.
    let (estimated, truth): (Vec<_>, Vec<_>) = evaluated_pairs.iter().copied().unzip();
    let (evaluation, alignment): (_, Alignment3) =
        match metrics::trajectory::evaluate_per_frame(&estimated, &truth, Alignment::Sim3) {
            Ok((errors, per_frame)) => (Ok(errors), Ok(per_frame)),
            Err(e) => (Err(e.clone()), Err(e)),
        };
    let trajectory_section = if had_slam && !evaluated_pairs.is_empty() {
        match evaluation {
            Ok(errors) => {
                if let Ok((truth_from_estimate, frame_errors)) = &alignment {
                    write_trajectory_plots(
                        out,
                        &evaluated_pairs,
                        &evaluated_times,
                        truth_from_estimate,
                        frame_errors,
                    )?;
                }
                Some(errors)
            }
            Err(e) => {
                skipped.push(StageNote {
                    stage: "trajectory".into(),
                    message: format!("not evaluated: {e}"),
                });
                None
            }
        }
    } else {
        if had_slam {
            skipped.push(StageNote {
                stage: "trajectory".into(),
                message: "not evaluated: no tracked frame has ground truth".into(),
            });
        }
        None
    };
    let reprojection = snapshot
        .as_ref()
        .and_then(|m| metrics::reprojection::map_reprojection(m).ok());
    let reference = info.truth.as_ref().map(|t| t.instructions.clone());
    let depth_m = reference_depth(&evaluated_pairs, reference.as_ref());
    let overlay_alignment = overlay_alignment(&evaluated_pairs, depth_m, &alignment);
    let truth = truth_poses(&info);
    let keyframe_pairs = keyframes_with_truth(
        snapshot.as_ref().map_or(&[][..], |s| &s.keyframes[..]),
        &truth,
    );
    let map_alignment = map_alignment(&keyframe_pairs, depth_m, &overlay_alignment);
    let keyframe_trajectory = keyframe_trajectory(&keyframe_pairs, &mut skipped);
    let final_trajectory = final_trajectory.and_then(|refined| {
        let (estimated, truth): (Vec<_>, Vec<_>) = refined
            .iter()
            .zip(&trajectory_truth)
            .filter_map(|(pose, truth)| Some((pose.world_from_camera, (*truth)?)))
            .unzip();
        (!estimated.is_empty())
            .then(|| metrics::trajectory::evaluate(&estimated, &truth, Alignment::Sim3))?
            .map_err(|e| {
                skipped.push(StageNote {
                    stage: "final trajectory".into(),
                    message: format!("not evaluated: {e}"),
                })
            })
            .ok()
    });
    let sweep_views = sweep_views(&kept_frames, &truth);
    let placed = run_display(
        config,
        &mut stages,
        DisplayInputs {
            file: instructions.as_ref(),
            reference: reference.as_ref(),
            alignment: &map_alignment,
            camera: &camera,
            tracked_poses: &tracked_poses,
            mesh: mesh.as_ref(),
            keyframes: snapshot.as_ref().map_or(&[][..], |s| &s.keyframes[..]),
            baked_model: baked_model.as_ref(),
            no_second_reading: if from_model {
                Some("the dataset is a COLMAP model, without frames")
            } else if config.dataset.kind == DatasetKind::Camera && kept_frames.overflowed() {
                Some("a live camera's frames outgrew the memory kept for them and cannot be read again")
            } else {
                None
            },
            kept_frames,
        },
        out,
        options.quiet,
        &mut stages_ms,
        &mut errors,
        &mut skipped,
    )?;
    let overlay_section = placed.as_ref().map(|(elements, done)| {
        let (reprojection_px, jitter_px) =
            anchor_reprojection(&camera, elements, &evaluated_pairs, &overlay_alignment);
        let (true_track_px, true_track_elements) = true_track(
            &camera,
            elements,
            snapshot.as_ref().map_or(&[][..], |s| &s.keyframes[..]),
            &truth,
            &sweep_views,
            &evaluated_pairs,
        );
        OverlaySection {
            elements: elements.elements.len(),
            reprojection_px,
            jitter_px,
            part_px: part_offsets(&camera, elements, reference.as_ref(), &evaluated_pairs),
            true_track_px,
            true_track_elements,
            frames_drawn: done.frames_drawn,
            draw_ms: done.draw_ms,
            executor: done.executor.clone(),
            textured: done.textured,
            model_views: done.model_views,
        }
    });
    let instructions_bytes = placed.as_ref().map(|(i, _)| i.to_json().len() as u64);
    let duration_s = match (info.timestamps.first(), info.timestamps.last()) {
        (Some(first), Some(last)) if info.timestamps.len() > 1 => {
            (last - first) * info.timestamps.len() as f64 / (info.timestamps.len() - 1) as f64
        }
        _ => 0.0,
    };
    let model_bytes = ["model.glb", "mesh.ply"]
        .iter()
        .find_map(|f| std::fs::metadata(out.join(f)).ok())
        .map(|m| m.len());
    let bytes = BytesSection {
        model: model_bytes,
        instructions: instructions_bytes,
        // The same sequence as H.264 at 1 Mbit/s, what a video call would send instead.
        video_equivalent: (duration_s * 1_000_000.0 / 8.0).round() as u64,
    };
    let slam_section = had_slam.then(|| SlamSection {
        frames: frames_read,
        frames_tracked: trajectory.len(),
        tracked_fraction: if frames_read == 0 {
            0.0
        } else {
            trajectory.len() as f64 / frames_read as f64
        },
        initialised_at_frame: initialised_at,
        keyframes: snapshot.as_ref().map_or(0, |m| m.keyframes.len()),
        points: snapshot.as_ref().map_or(0, |m| m.points.len()),
        relocalisations,
        // A SLAM stage that failed before its first frame reports zeros.
        track_ms: metrics::Summary::of(&track_ms).unwrap_or_default(),
        reprojection_px: reprojection,
    });
    let name = |role: Role| config.stage(role).map(|s| s.plugin.clone());
    let report = Report {
        format: crate::report::FORMAT,
        dataset: DatasetSection {
            kind: info.kind.as_str().into(),
            path: info.path.display().to_string(),
            frames: frames_read,
            width: camera.width,
            height: camera.height,
            ground_truth_frames: info.ground_truth_frames(),
            camera: serde_json::to_value(CameraSpec::from_camera(&camera)).unwrap_or_default(),
        },
        pipeline: PipelineSection {
            slam: name(Role::Slam),
            reconstruction: name(Role::Reconstruction),
            ibr: name(Role::Ibr),
            display: name(Role::Display),
        },
        slam: slam_section,
        trajectory: trajectory_section,
        keyframe_trajectory,
        final_trajectory,
        reconstruction_update,
        mesh: mesh.as_ref().map(|m| {
            let keyframes = snapshot.as_ref().map_or(&[][..], |s| &s.keyframes[..]);
            let given = filtered.as_ref().or(snapshot.as_ref());
            mesh_section(
                m,
                given.map_or(&[][..], |g| &g.points[..]),
                info.truth.as_deref(),
                keyframes,
                &map_alignment,
                &mut skipped,
            )
        }),
        ibr: ibr_section,
        filters: filter_steps,
        overlay: overlay_section,
        bytes,
        stages_ms,
        peak_rss_bytes: peak_rss_bytes(),
        skipped,
        errors,
    };
    let json_path = out.join("report.json");
    formats::write_text(&json_path, &report.to_json()).map_err(write_error(&json_path))?;
    let md_path = out.join("report.md");
    formats::write_text(&md_path, &report.to_markdown()).map_err(write_error(&md_path))?;
    Ok(RunOutcome {
        report,
        output_dir: out.clone(),
    })
}

/// What the display stage works from.
struct DisplayInputs<'a> {
    /// The config's elements, authored in the SLAM frame.
    file: Option<&'a Instructions>,
    /// The dataset's reference elements, in its ground-truth frame.
    reference: Option<&'a Instructions>,
    /// The map's Sim(3) to the truth, which carries the dataset's reference elements.
    alignment: &'a Fit,
    camera: &'a remar_core::Camera,
    tracked_poses: &'a [Option<remar_core::Se3>],
    mesh: Option<&'a Mesh>,
    keyframes: &'a [remar_core::Keyframe],
    baked_model: Option<&'a TexturedMesh>,
    /// Why the frames cannot be had a second time, where they cannot.
    no_second_reading: Option<&'static str>,
    kept_frames: crate::display::KeptFrames,
}

/// What the display stage did, for the report.
#[derive(Default)]
struct DisplayDone {
    frames_drawn: usize,
    draw_ms: Option<metrics::Summary>,
    executor: Option<String>,
    textured: usize,
    model_views: usize,
}

/// The elements placed in the SLAM frame (the config's, else the dataset's reference carried
/// by the trajectory's Sim(3)), textured from the model, written as `instructions.json`,
/// drawn by the display plugin over the sequence and the model, and put into `model.glb`.
#[allow(clippy::too_many_arguments)]
fn run_display(
    config: &Config,
    stages: &mut Stages,
    inputs: DisplayInputs,
    out: &Path,
    quiet: bool,
    stages_ms: &mut StagesMs,
    errors: &mut Vec<StageNote>,
    skipped: &mut Vec<StageNote>,
) -> anyhow::Result<Option<(Instructions, DisplayDone)>> {
    let note = |stage: &str, message: String| StageNote {
        stage: stage.into(),
        message,
    };
    let mut placed = match (inputs.file, inputs.reference, inputs.alignment) {
        (Some(file), _, _) => Some(file.clone()),
        (None, Some(reference), Ok(truth_from_estimate)) => Some(crate::display::into_slam_frame(
            reference,
            &truth_from_estimate.inverse(),
        )),
        (None, Some(_), Err(e)) => {
            skipped.push(note(
                "display",
                format!("the dataset's reference elements cannot be carried into the SLAM frame without the map's Sim(3) to the truth: {e}"),
            ));
            None
        }
        (None, None, _) => None,
    };
    let mut done = DisplayDone::default();
    let start = Instant::now();
    if let (Some(elements), Some(options), Some(ibr)) = (
        placed.as_mut(),
        config.element_textures.as_ref(),
        stages.ibr.as_mut(),
    ) {
        match crate::display::texture_elements(ibr, elements, options) {
            Ok(count) => done.textured = count,
            Err(message) => errors.push(note("texture", message)),
        }
    }
    if let Some(elements) = &placed {
        let path = out.join("instructions.json");
        formats::write_text(&path, &elements.to_json()).map_err(write_error(&path))?;
    }
    let empty = Instructions::new(Vec::new());
    if let Some(model) = inputs.baked_model {
        let path = out.join("model.glb");
        let elements = placed.as_ref().unwrap_or(&empty);
        remar_core::formats::glb::write(&path, model, &elements.elements)?;
    }
    let Some(display) = stages.display.as_mut() else {
        return Ok(placed.map(|p| (p, done)));
    };
    let Some(elements) = placed.as_ref() else {
        skipped.push(note(
            "display",
            "no elements to show: no [instructions] file, and the dataset has no reference elements".into(),
        ));
        return Ok(None);
    };
    if let Err(e) = display.set_instructions(elements) {
        errors.push(note(Role::Display.key(), e.to_string()));
        stages.display = None;
        return Ok(placed.map(|p| (p, done)));
    }
    if let Some(reason) = inputs.no_second_reading {
        skipped.push(note(
            "display",
            format!("no overlay over the frames: {reason}"),
        ));
    } else {
        let mut frames: Box<dyn Iterator<Item = _>> = match inputs.kept_frames.into_frames() {
            Some(kept) => Box::new(kept.into_iter().map(Ok)),
            None => Box::new(crate::display::read_again(dataset::open(
                &config.dataset,
                &config.base_dir,
            )?)),
        };
        let bar = progress(quiet, Some(inputs.tracked_poses.len()), "overlay");
        let pass = crate::display::overlay_pass(
            display,
            &mut frames,
            inputs.camera,
            inputs.tracked_poses,
            inputs.mesh,
            out,
            &bar,
        )?;
        bar.finish_and_clear();
        match pass {
            Ok(pass) => {
                done.frames_drawn = pass.frames_drawn;
                done.draw_ms = pass.draw_ms;
                done.executor = pass.executor;
            }
            Err(message) => errors.push(note("display", message)),
        }
    }
    if let Some(ibr) = stages.ibr.as_mut() {
        match crate::display::model_views(display, ibr, inputs.keyframes, elements, out)? {
            Ok(count) => done.model_views = count,
            Err(e) => errors.push(note("display", format!("drawing on the model: {e}"))),
        }
    }
    stages_ms.display = Some(elapsed_ms(start));
    Ok(placed.map(|p| (p, done)))
}

/// The trajectory's `truth_from_estimate` and each frame's errors.
type Alignment3 = Result<metrics::trajectory::PerFrame, metrics::MetricError>;
/// A Sim(3) `truth_from_estimate`, or why it could not be fitted.
type Fit = Result<Similarity3<f64>, metrics::MetricError>;

/// `trajectory.svg` (top-down, estimate aligned onto the truth), `trajectory-error.svg` and
/// `trajectory-errors.csv` (each frame's errors, as `remar eval traj --per-frame` writes).
fn write_trajectory_plots(
    out: &Path,
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    times: &[f64],
    truth_from_estimate: &Similarity3<f64>,
    errors: &[metrics::trajectory::FrameErrors],
) -> anyhow::Result<()> {
    let (estimated, truth): (Vec<_>, Vec<_>) = pairs.iter().copied().unzip();
    let truth_positions: Vec<[f64; 3]> =
        truth.iter().map(|p| p.translation.vector.into()).collect();
    let estimate_positions: Vec<[f64; 3]> = estimated
        .iter()
        .map(|p| {
            (truth_from_estimate * nalgebra::Point3::from(p.translation.vector))
                .coords
                .into()
        })
        .collect();
    let top = crate::plots::top_down(
        "Trajectory, top-down (x–y, metres)",
        &[
            ("ground truth", "#333333", truth_positions),
            ("estimate (Sim(3))", "#c0392b", estimate_positions),
        ],
    );
    formats::write_text(&out.join("trajectory.svg"), &top)
        .map_err(write_error(&out.join("trajectory.svg")))?;
    let samples: Vec<(f64, f64)> = times
        .iter()
        .zip(errors)
        .map(|(t, e)| (*t, e.position_m))
        .collect();
    let error = crate::plots::over_time("Position error after Sim(3) alignment", "m", &samples);
    formats::write_text(&out.join("trajectory-error.svg"), &error)
        .map_err(write_error(&out.join("trajectory-error.svg")))?;
    crate::eval::write_frame_errors(&out.join("trajectory-errors.csv"), times, errors)
}

/// Median depth of the reference elements in the true cameras (1 m without them): the depth
/// the Sim(3) fits also align the cameras' view directions at, since the position-only fit
/// of the trajectory figures can leave a degree or more of rotation free, which moves
/// content at scene depth by pixels.
fn reference_depth(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    reference: Option<&Instructions>,
) -> f64 {
    let mut depths: Vec<f64> = pairs
        .iter()
        .flat_map(|(_, truth)| {
            let camera_from_truth = truth.inverse();
            reference
                .map_or(&[][..], |r| &r.elements[..])
                .iter()
                .map(move |e| (camera_from_truth * nalgebra::Point3::from(e.anchor.position)).z)
        })
        .filter(|z| *z > 0.0)
        .collect();
    depths.sort_by(f64::total_cmp);
    depths.get(depths.len() / 2).copied().unwrap_or(1.0)
}

/// The Sim(3) that carries the tracked poses between the truth and the SLAM frame, fitted to
/// the cameras' centres and where they look at `depth_m`.
fn overlay_alignment(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    depth_m: f64,
    alignment: &Alignment3,
) -> Fit {
    alignment.as_ref().map_err(Clone::clone)?;
    let (estimated, truth): (Vec<_>, Vec<_>) = pairs.iter().copied().unzip();
    metrics::trajectory::align_poses(&estimated, &truth, depth_m)
}

/// The Sim(3) between the truth and the map's frame, fitted to the snapshot's keyframes
/// against the truth at their timestamps (centres and view directions at `depth_m`). The
/// mesh, and elements authored on it, are in this frame; bundle adjustment can move it
/// away from the frame each frame was tracked in (PTAM's scale by 2 % over the first half
/// of the synthetic default). The trajectory's fit where fewer than 3 keyframes have truth.
fn map_alignment(
    (estimated, truth): &(Vec<Isometry3<f64>>, Vec<Isometry3<f64>>),
    depth_m: f64,
    trajectory: &Fit,
) -> Fit {
    if estimated.len() < 3 {
        return trajectory.clone();
    }
    metrics::trajectory::align_poses(estimated, truth, depth_m).or_else(|_| trajectory.clone())
}

/// The snapshot's keyframe poses (world_from_camera) and the truth (in time order) at their
/// timestamps, for the keyframes that have it.
fn keyframes_with_truth(
    keyframes: &[remar_core::Keyframe],
    truth: &[StampedPose],
) -> (Vec<Isometry3<f64>>, Vec<Isometry3<f64>>) {
    // Keyframes are frames: their times are the frames' own.
    let times: Vec<f64> = keyframes.iter().map(|k| k.timestamp).collect();
    formats::tum::associate(&times, truth, 1e-6)
        .into_iter()
        .zip(keyframes)
        .filter_map(|(i, k)| {
            Some((
                k.world_from_camera.to_isometry(),
                truth[i?].world_from_camera,
            ))
        })
        .unzip()
}

/// The trajectory errors of the map's keyframes as the map ends (after its last
/// adjustment), where at least 3 have truth: the keyframe ATE that DSO and ORB-SLAM report.
fn keyframe_trajectory(
    (estimated, truth): &(Vec<Isometry3<f64>>, Vec<Isometry3<f64>>),
    skipped: &mut Vec<StageNote>,
) -> Option<metrics::trajectory::TrajectoryErrors> {
    if estimated.len() < 3 {
        return None;
    }
    metrics::trajectory::evaluate(estimated, truth, Alignment::Sim3)
        .map_err(|e| {
            skipped.push(StageNote {
                stage: "keyframe trajectory".into(),
                message: format!("not evaluated: {e}"),
            })
        })
        .ok()
}

/// The dataset's ground-truth poses, in time order.
fn truth_poses(info: &remar_core::dataset::DatasetInfo) -> Vec<StampedPose> {
    let mut truth: Vec<StampedPose> = info
        .timestamps
        .iter()
        .zip(&info.ground_truth)
        .filter_map(|(&timestamp, pose)| {
            Some(StampedPose {
                timestamp,
                world_from_camera: (*pose)?,
            })
        })
        .collect();
    truth.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
    truth
}

/// At most this many frames are searched for a scene point's depth.
const SWEEP_VIEWS: usize = 24;

/// Grey copies of up to [`SWEEP_VIEWS`] kept frames with ground truth, spread evenly over the
/// sequence, with their true poses: the views [`true_track`] finds depths in.
fn sweep_views(
    kept: &crate::display::KeptFrames,
    truth: &[StampedPose],
) -> Vec<(remar_core::image::GrayImage, Isometry3<f64>)> {
    let times: Vec<f64> = kept.frames().iter().map(|f| f.timestamp).collect();
    let with_truth: Vec<(usize, Isometry3<f64>)> = formats::tum::associate(&times, truth, 1e-6)
        .into_iter()
        .enumerate()
        .filter_map(|(k, i)| Some((k, truth[i?].world_from_camera)))
        .collect();
    let stride = with_truth.len().div_ceil(SWEEP_VIEWS).max(1);
    with_truth
        .into_iter()
        .step_by(stride)
        .map(|(k, pose)| (kept.frames()[k].image.to_gray(), pose))
        .collect()
}

/// Pixel distance between each anchor drawn with the tracked pose and the true image track
/// of the scene point it covers in the first keyframe that sees it: that point's depth
/// along the true pose of the keyframe by a plane sweep over `views`, carried into each
/// frame by the true poses, where that track is in the image; and how many elements that
/// covers. Elements whose point no depth explains (no texture, not seen) or that no
/// keyframe with ground truth sees are left out; `None` when none is left.
fn true_track(
    camera: &remar_core::Camera,
    instructions: &Instructions,
    keyframes: &[remar_core::Keyframe],
    truth: &[StampedPose],
    views: &[(remar_core::image::GrayImage, Isometry3<f64>)],
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
) -> (Option<metrics::Summary>, usize) {
    use metrics::point_depth::{depth_by_plane_sweep, PosedImage, SweepOptions};
    let mut by_time: Vec<&remar_core::Keyframe> = keyframes.iter().collect();
    by_time.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
    // Keyframes with ground truth, earliest first, with their grey image made once.
    let with_truth: Vec<_> = by_time
        .into_iter()
        .filter_map(|kf| {
            let index = formats::tum::associate(&[kf.timestamp], truth, 1e-6)
                .first()
                .copied()
                .flatten()?;
            Some((
                kf,
                truth[index].world_from_camera,
                kf.world_from_camera.to_isometry().inverse(),
            ))
        })
        .collect();
    let mut grey = std::collections::HashMap::new();
    let anchors: Vec<(nalgebra::Point3<f64>, nalgebra::Point3<f64>)> = instructions
        .elements
        .iter()
        .filter_map(|e| {
            let anchor = nalgebra::Point3::from(e.anchor.position);
            // The keyframe's own camera: a backend may keep undistorted keyframes.
            let (k, pixel) =
                with_truth
                    .iter()
                    .enumerate()
                    .find_map(|(k, (kf, _, kf_from_world))| {
                        let pixel = kf.camera.project(&(kf_from_world * anchor).coords)?;
                        kf.camera.contains(&pixel).then_some((k, pixel))
                    })?;
            let (kf, truth_world_from_kf, _) = &with_truth[k];
            let image = grey.entry(k).or_insert_with(|| kf.image.to_gray());
            let reference = PosedImage {
                image,
                camera: &kf.camera,
                world_from_camera: *truth_world_from_kf,
            };
            let others: Vec<PosedImage> = views
                .iter()
                .filter(|(_, pose)| pose != truth_world_from_kf)
                .map(|(image, pose)| PosedImage {
                    image,
                    camera,
                    world_from_camera: *pose,
                })
                .collect();
            let swept = depth_by_plane_sweep(&reference, pixel, &others, &SweepOptions::default())?;
            let in_keyframe = nalgebra::Point3::from(kf.camera.unproject(&pixel)? * swept.depth);
            Some((anchor, truth_world_from_kf * in_keyframe))
        })
        .collect();
    (drawn_against_truth(camera, &anchors, pairs), anchors.len())
}

/// Over the tracked frames with ground truth, the pixel distance between each point of
/// the map's frame drawn with the tracked pose and its counterpart in the truth's frame
/// seen with the true pose, where the counterpart is in the image.
fn drawn_against_truth(
    camera: &remar_core::Camera,
    map_and_truth_points: &[(nalgebra::Point3<f64>, nalgebra::Point3<f64>)],
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
) -> Option<metrics::Summary> {
    let mut distances = Vec::new();
    for (world_from_camera, truth_from_camera) in pairs {
        let (camera_from_world, camera_from_truth) =
            (world_from_camera.inverse(), truth_from_camera.inverse());
        for (in_map, in_truth) in map_and_truth_points {
            let drawn = camera.project(&(camera_from_world * in_map).coords);
            let truth = camera
                .project(&(camera_from_truth * in_truth).coords)
                .filter(|pixel| camera.contains(pixel));
            if let (Some(drawn), Some(truth)) = (drawn, truth) {
                distances.push((drawn - truth).norm());
            }
        }
    }
    metrics::Summary::of(&distances)
}

/// Pixel distance between each element drawn with the tracked pose and the part it stands
/// for (the dataset's reference element of the same id) drawn with the true pose, over the
/// tracked frames with ground truth where the part is in the image: what the person on site
/// sees, placement and tracking errors together. `None` when no element has a reference
/// counterpart.
fn part_offsets(
    camera: &remar_core::Camera,
    placed: &Instructions,
    reference: Option<&Instructions>,
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
) -> Option<metrics::Summary> {
    let reference = reference?;
    let matched: Vec<(nalgebra::Point3<f64>, nalgebra::Point3<f64>)> = placed
        .elements
        .iter()
        .filter_map(|e| {
            let part = reference.elements.iter().find(|r| r.id == e.id)?;
            Some((e.anchor.position.into(), part.anchor.position.into()))
        })
        .collect();
    drawn_against_truth(camera, &matched, pairs)
}

/// Pixel distance between each element's anchor (in the SLAM frame) drawn with the tracked
/// pose and with the ground-truth pose carried into the SLAM frame by `alignment`, over the
/// tracked frames with ground truth; and how much that offset moves from frame to frame.
fn anchor_reprojection(
    camera: &remar_core::Camera,
    instructions: &Instructions,
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    alignment: &Fit,
) -> (Option<metrics::Summary>, Option<metrics::Summary>) {
    let Ok(truth_from_estimate) = alignment.as_ref() else {
        return (None, None);
    };
    let estimate_from_truth = truth_from_estimate.inverse();
    let anchors: Vec<[f64; 3]> = instructions
        .elements
        .iter()
        .map(|e| e.anchor.position)
        .collect();
    let offsets: Vec<_> = pairs
        .iter()
        .map(|(world_from_camera, truth_world_from_camera)| {
            let reference =
                remar_core::geometry::transform_pose(&estimate_from_truth, truth_world_from_camera);
            metrics::reprojection::anchor_offsets(camera, &anchors, world_from_camera, &reference)
        })
        .collect();
    let errors: Vec<f64> = offsets
        .iter()
        .flatten()
        .flatten()
        .map(|o| o.norm())
        .collect();
    let jitter = metrics::reprojection::anchor_jitter(&offsets);
    (metrics::Summary::of(&errors), metrics::Summary::of(&jitter))
}

/// Which points of the true surface (truth frame) some keyframe saw: in its image, in front,
/// and not hidden behind the true surface (its depth rendered from the keyframe's pose,
/// moved into the truth frame).
fn seen_by_keyframes(
    truth: &Mesh,
    keyframes: &[remar_core::Keyframe],
    truth_from_estimate: &remar_core::nalgebra::Similarity3<f64>,
) -> impl Fn(&remar_core::nalgebra::Point3<f64>) -> bool {
    use remar_core::synthetic::raster;
    let scene = raster::TexturedScene::untextured(truth);
    let views: Vec<_> = keyframes
        .iter()
        .map(|k| {
            // The keyframe's camera in the truth frame (metres), at a quarter of its size.
            // (A similarity times an isometry scales the isometry's translation.)
            let truth_from_camera =
                (truth_from_estimate * k.world_from_camera.to_isometry()).isometry;
            let (fx, fy, cx, cy) = k.camera.intrinsics();
            let pinhole = raster::Pinhole {
                width: (k.camera.width / 4).max(1),
                height: (k.camera.height / 4).max(1),
                fx: fx / 4.0,
                fy: fy / 4.0,
                cx: (cx + 0.5) / 4.0 - 0.5,
                cy: (cy + 0.5) / 4.0 - 0.5,
            };
            let camera_from_truth = truth_from_camera.inverse();
            let (_, depth) = raster::render(&scene, &pinhole, &camera_from_truth, [0, 0, 0]);
            (pinhole, camera_from_truth, depth)
        })
        .collect();
    move |p| {
        views.iter().any(|(pinhole, camera_from_truth, depth)| {
            let q = camera_from_truth * p;
            if q.z <= 0.0 {
                return false;
            }
            let (u, v) = (
                pinhole.fx * q.x / q.z + pinhole.cx,
                pinhole.fy * q.y / q.z + pinhole.cy,
            );
            let (x, y) = (u.round(), v.round());
            if x < 0.0 || y < 0.0 || x >= f64::from(pinhole.width) || y >= f64::from(pinhole.height)
            {
                return false;
            }
            let surface = depth.get(x as u32, y as u32).map_or(0.0, |d| f64::from(*d));
            // 1 cm of slack (and 1 % of the depth) for the coarse depth image.
            surface > 0.0 && q.z <= surface * 1.01 + 0.01
        })
    }
}

/// Mesh size, and where the dataset knows the true surface, accuracy and completeness at
/// τ = 1 cm after the map's Sim(3) to the truth; completeness over the part of the true surface
/// that the keyframes saw, inside the dataset's focus box where it has one.
fn mesh_section(
    mesh: &Mesh,
    given: &[remar_core::MapPoint],
    truth: Option<&SceneTruth>,
    keyframes: &[remar_core::Keyframe],
    alignment: &Fit,
    skipped: &mut Vec<StageNote>,
) -> MeshSection {
    let mut section = MeshSection {
        vertices: mesh.positions.len(),
        triangles: mesh.triangles.len(),
        accuracy_median_m: None,
        accuracy_p90_m: None,
        completeness: None,
        tau_m: None,
        input_points: None,
        truth_from_map: None,
    };
    let Some(truth) = truth else { return section };
    if let Ok(truth_from_estimate) = alignment {
        let positions: Vec<[f64; 3]> = given.iter().map(|p| p.position).collect();
        section.input_points =
            metrics::mesh::point_errors(&positions, &truth.mesh, truth_from_estimate, 0.01).ok();
        section.truth_from_map = Some(crate::eval::format_sim3(truth_from_estimate));
    }
    let evaluated = match alignment {
        Ok(truth_from_estimate) => {
            let seen = seen_by_keyframes(&truth.mesh, keyframes, truth_from_estimate);
            let focus = truth.focus;
            let seen = move |p: &remar_core::nalgebra::Point3<f64>| {
                focus.is_none_or(|[low, high]| (0..3).all(|k| low[k] <= p[k] && p[k] <= high[k]))
                    && seen(p)
            };
            metrics::mesh::evaluate_where(
                mesh,
                &truth.mesh,
                truth_from_estimate,
                0.01,
                30_000,
                &seen,
            )
        }
        Err(e) => Err(e.clone()),
    };
    match evaluated {
        Ok(errors) => {
            section.accuracy_median_m = Some(errors.accuracy_median_m);
            section.accuracy_p90_m = Some(errors.accuracy_p90_m);
            section.completeness = Some(errors.completeness);
            section.tau_m = Some(errors.tau_m);
        }
        Err(e) => skipped.push(StageNote {
            stage: "mesh".into(),
            message: format!("not evaluated: {e}"),
        }),
    }
    section
}

fn read_colmap(config: &Config) -> anyhow::Result<(DatasetInfo, SceneMap)> {
    let spec = &config.dataset;
    let path = spec.path.as_ref().context("dataset colmap: `path` is required (the folder with cameras.txt, images.txt, points3D.txt)")?;
    let path = if path.is_absolute() {
        path.clone()
    } else {
        config.base_dir.join(path)
    };
    if !path.exists() {
        bail!("dataset path {} does not exist", path.display());
    }
    let images = spec.images.as_ref().map(|i| path.join(i));
    let map = colmap::read_model(&path, images.as_deref())?;
    let camera = map
        .keyframes
        .first()
        .map(|k| k.camera)
        .context("the COLMAP model has no images")?;
    let info = DatasetInfo {
        kind: DatasetKind::Colmap,
        path,
        camera,
        frame_count: Some(map.keyframes.len()),
        timestamps: map.keyframes.iter().map(|k| k.timestamp).collect(),
        ground_truth: vec![None; map.keyframes.len()],
        has_depth: false,
        truth: None,
    };
    Ok((info, map))
}

fn run_reconstruction(
    stages: &mut Stages,
    snapshot: Option<&SceneMap>,
    out: &Path,
    stages_ms: &mut StagesMs,
    errors: &mut Vec<StageNote>,
    skipped: &mut Vec<StageNote>,
) -> anyhow::Result<Option<Mesh>> {
    let Some(reconstruction) = stages.reconstruction.as_mut() else {
        skipped.push(StageNote {
            stage: "reconstruction".into(),
            message: "no reconstruction plugin configured".into(),
        });
        return Ok(None);
    };
    let Some(map) = snapshot else {
        skipped.push(StageNote {
            stage: "reconstruction".into(),
            message: "no map: the SLAM stage did not run or failed".into(),
        });
        return Ok(None);
    };
    let start = Instant::now();
    let result = reconstruction.build(map);
    stages_ms.reconstruction = Some(elapsed_ms(start));
    match result.and_then(|mesh| {
        mesh.validate()
            .map(|()| mesh)
            .map_err(|e| PluginError::internal(format!("the plugin returned a broken mesh: {e}")))
    }) {
        Ok(mesh) => {
            ply::write_mesh(&out.join("mesh.ply"), &mesh)?;
            Ok(Some(mesh))
        }
        Err(e) => {
            errors.push(StageNote {
                stage: "reconstruction".into(),
                message: e.to_string(),
            });
            Ok(None)
        }
    }
}

/// Builds the map without its newest 5 % of points (by creation time), then times the
/// update to the whole map against the build's `rebuild_ms`. The run's mesh stays the build's.
fn measure_update(
    stages: &mut Stages,
    map: Option<&SceneMap>,
    rebuild_ms: Option<f64>,
    errors: &mut Vec<StageNote>,
) -> Option<UpdateSection> {
    let (reconstruction, map, rebuild_ms) = (stages.reconstruction.as_mut()?, map?, rebuild_ms?);
    let mut order: Vec<usize> = (0..map.points.len()).collect();
    order.sort_by(|&a, &b| {
        let (p, q) = (&map.points[a], &map.points[b]);
        p.created_at.total_cmp(&q.created_at).then(p.id.cmp(&q.id))
    });
    let new_points = map.points.len() / 20;
    let mut keep = vec![true; map.points.len()];
    for &i in &order[map.points.len() - new_points..] {
        keep[i] = false;
    }
    let mut earlier = map.clone();
    earlier.points = map
        .points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| p.clone())
        .collect::<Vec<_>>()
        .into();
    let result = reconstruction.build(&earlier).and_then(|_| {
        let start = Instant::now();
        reconstruction.update(map).map(|_| elapsed_ms(start))
    });
    match result {
        Ok(update_ms) => Some(UpdateSection {
            new_points,
            update_ms,
            rebuild_ms,
        }),
        Err(e) => {
            errors.push(StageNote {
                stage: "reconstruction".into(),
                message: format!("measuring the update: {e}"),
            });
            None
        }
    }
}

/// Gives the IBR stage the mesh and keyframes, then renders the held-out frames.
#[allow(clippy::too_many_arguments)]
fn run_ibr(
    stages: &mut Stages,
    snapshot: Option<&SceneMap>,
    mesh: Option<&Mesh>,
    (camera, held_out): (&remar_core::Camera, &mut HeldOut),
    out: &Path,
    stages_ms: &mut StagesMs,
    errors: &mut Vec<StageNote>,
    skipped: &mut Vec<StageNote>,
) -> anyhow::Result<(Option<IbrSection>, Option<TexturedMesh>)> {
    let Some(ibr) = stages.ibr.as_mut() else {
        skipped.push(StageNote {
            stage: "ibr".into(),
            message: "no IBR plugin configured".into(),
        });
        return Ok((None, None));
    };
    let (Some(map), Some(mesh)) = (snapshot, mesh) else {
        skipped.push(StageNote {
            stage: "ibr".into(),
            message: "no mesh: the reconstruction stage did not run or failed".into(),
        });
        return Ok((None, None));
    };
    let start = Instant::now();
    let views_dir = out.join("views");
    std::fs::create_dir_all(&views_dir).map_err(write_error(&views_dir))?;
    held_out.without_keyframes(&map.keyframes);
    let result = ibr
        .set_scene(mesh, &map.keyframes)
        .and_then(|()| held_out::evaluate(ibr, camera, held_out, &views_dir));
    stages_ms.ibr = Some(elapsed_ms(start));
    match result {
        Ok(mut section) => {
            // The textured model, where the plugin can bake one; written with the elements
            // once they are placed.
            let start = Instant::now();
            let mut baked = None;
            match ibr.bake() {
                Ok(model) => {
                    section.bake_ms = Some(elapsed_ms(start));
                    baked = Some(model);
                }
                Err(e) if e.kind == remar_core::ErrorKind::Unsupported => skipped.push(StageNote {
                    stage: "bake".into(),
                    message: e.to_string(),
                }),
                Err(e) => errors.push(StageNote {
                    stage: "bake".into(),
                    message: e.to_string(),
                }),
            }
            Ok((Some(section), baked))
        }
        Err(e) => {
            errors.push(StageNote {
                stage: "ibr".into(),
                message: e.to_string(),
            });
            stages.ibr = None;
            Ok((None, None))
        }
    }
}
