//! The display stage end to end through the `remar` binary: the synthetic scene's elements
//! drawn over the tracked frames and on the model, the previews, the animated elements in
//! `model.glb`, `remar instruct`, and instructions files that must be refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::{
    path::{Path, PathBuf},
    sync::OnceLock,
};

use remar_core::{
    nalgebra::{Point2, Point3},
    synthetic::{SyntheticOptions, SyntheticSequence},
    RgbImage,
};
use support::{remar, text};

const FRAMES: usize = 40;

fn sequence() -> SyntheticSequence {
    SyntheticSequence::new(SyntheticOptions {
        frames: FRAMES,
        width: 320,
        height: 240,
        ..SyntheticOptions::default()
    })
    .unwrap()
}

fn short_run_args(out: &Path) -> Vec<String> {
    [
        "run",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--set",
        &format!("dataset.synthetic.frames={FRAMES}"),
        "--set",
        "dataset.synthetic.width=320",
        "--set",
        "dataset.synthetic.height=240",
        "--set",
        "pipeline.slam=oracle",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The default pipeline through the oracle (graphcut, filtered-blend, overlay) on a short
/// sequence.
fn short_run() -> &'static Path {
    static RUN: OnceLock<tempfile::TempDir> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let args = short_run_args(dir.path());
        let output = remar(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(output.status.success(), "{}", text(&output));
        dir
    })
    .path()
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Every frame of an animated PNG.
fn apng_frames(path: &Path) -> Vec<Vec<u8>> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let count = reader.info().animation_control().unwrap().num_frames;
    let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
    (0..count)
        .map(|_| {
            let info = reader.next_frame(&mut buffer).unwrap();
            buffer[..info.buffer_size()].to_vec()
        })
        .collect()
}

#[test]
fn the_overlay_draws_moving_elements_over_every_tracked_frame_and_on_the_model() {
    let dir = short_run();
    let overlay = &report(dir)["overlay"];
    assert_eq!(overlay["elements"], 5, "{overlay}");
    assert_eq!(overlay["frames_drawn"], FRAMES, "{overlay}");
    assert_eq!(overlay["textured"], 5, "{overlay}");
    assert_eq!(overlay["model_views"], 3, "{overlay}");
    // Which executor drew is in the report (the CPU where the only adapter is a software
    // one, even under REMAR_REQUIRE_GPU: the plugin's own tests run its GPU path).
    let executor = overlay["executor"].as_str().unwrap_or_default();
    assert!(
        executor.starts_with("gpu (") || executor.starts_with("cpu ("),
        "{overlay}"
    );
    // The oracle's poses are the truth: anchors land where the truth puts them.
    let p95 = overlay["reprojection_px"]["p95"].as_f64().unwrap();
    assert!(p95 <= 0.5, "{overlay}");
    let jitter = overlay["jitter_px"]["p95"].as_f64().unwrap();
    assert!(jitter <= 0.5, "{overlay}");
    // Against the true track of what each element covers in the first keyframe, its depth
    // by a plane sweep over the frames' true poses: with exact poses, what is left is the
    // sweep's own error, where a patch straddles a knob's edge (measured here: median
    // 0.48 px, p95 3.0 px at 320×240).
    let track = &overlay["true_track_px"];
    assert!(
        track["median"].as_f64().unwrap() <= 1.0 && track["p95"].as_f64().unwrap() <= 4.0,
        "{overlay}"
    );

    // Each element's centre, where its motion has it then, is drawn over: the overlay frame
    // differs from the camera's frame there.
    let sequence = sequence();
    let index = 20;
    let seen = sequence.render(index).image;
    let drawn = RgbImage::read(&dir.join(format!("overlay/{index:06}.png"))).unwrap();
    let camera_from_world = sequence.world_from_camera[index].inverse();
    for element in &sequence.scene.instructions.elements {
        let centre = remar_core::motion::centre_at(element, sequence.timestamp(index));
        let anchor = camera_from_world * centre;
        let pixel: Point2<f64> = sequence.camera.project(&anchor.coords).unwrap();
        let (x, y) = (pixel.x.round() as u32, pixel.y.round() as u32);
        assert_ne!(
            seen.get(x, y),
            drawn.get(x, y),
            "{} at ({x}, {y}) is not drawn",
            element.id
        );
    }
    let changed = seen
        .data()
        .iter()
        .zip(drawn.data())
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed < seen.data().len() / 4,
        "{changed} pixels changed: more than the elements"
    );

    // On a view of the model the model stands still and the elements move.
    let frames = apng_frames(&dir.join("model-views/keyframe-0.png"));
    assert!(frames.len() >= 20, "{} frames", frames.len());
    let moved = frames[0]
        .iter()
        .zip(&frames[frames.len() / 4])
        .filter(|(a, b)| a != b)
        .count();
    assert!(moved > 30, "{moved} bytes differ between the frames");
    assert!(moved < frames[0].len() / 4, "{moved}: the model moved too");
    let preview = apng_frames(&dir.join("overlay-preview.png"));
    assert_eq!(preview.len(), FRAMES.div_ceil(3));
}

/// The JSON chunk of a `.glb`.
fn glb_json(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap();
    let length = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&bytes[20..20 + length]).unwrap()
}

#[test]
fn model_glb_holds_the_elements_as_animated_nodes_and_validates() {
    let path = short_run().join("model.glb");
    let validation = support::validate_glb(&path);
    assert_eq!(
        validation["issues"]["numErrors"], 0,
        "{}",
        validation["issues"]
    );
    let document = glb_json(&path);
    let names: Vec<&str> = document["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|n| n["name"].as_str())
        .collect();
    for id in ["knob-left", "knob-right", "button", "door", "keys"] {
        assert!(names.contains(&id), "{names:?}");
    }
    // Four of the five elements move; each motion drives translation, rotation and scale.
    let animation = &document["animations"][0];
    assert_eq!(animation["name"], "instructions");
    assert_eq!(animation["channels"].as_array().unwrap().len(), 4 * 3);
}

fn synthetic_surface_pixel(point: [f64; 3]) -> (f64, f64) {
    let sequence = sequence();
    let camera_from_world = sequence.world_from_camera[0].inverse();
    let pixel = sequence
        .camera
        .project(&(camera_from_world * Point3::from(point)).coords)
        .unwrap();
    (pixel.x, pixel.y)
}

#[test]
fn instruct_add_places_an_element_on_the_surface_and_a_later_run_draws_it() {
    let run = tempfile::tempdir().unwrap();
    copy_dir(short_run(), run.path());
    // A point on the panel's front face (y = 0.05), clear of knobs and door.
    let surface = [-0.2, 0.05, 0.1];
    let (u, v) = synthetic_surface_pixel(surface);
    let at = format!("keyframe:0:{u},{v}");
    let run_dir = run.path().to_str().unwrap();
    let output = remar(&[
        "instruct", "add", "--run", run_dir, "--shape", "octagon", "--at", &at, "--id", "lever",
        "--rotate", "-45", "--size", "0.04",
    ]);
    assert!(output.status.success(), "{}", text(&output));
    let instructions: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.path().join("instructions.json")).unwrap(),
    )
    .unwrap();
    let lever = instructions["elements"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["id"] == "lever")
        .unwrap()
        .clone();
    let position: Vec<f64> = serde_json::from_value(lever["anchor"]["position"].clone()).unwrap();
    let normal: Vec<f64> = serde_json::from_value(lever["anchor"]["normal"].clone()).unwrap();
    let miss = (0..3)
        .map(|i| (position[i] - surface[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    // The graph-cut mesh of the oracle's points lies within millimetres of the truth.
    assert!(
        miss < 0.01,
        "anchor {position:?}, {miss} m from {surface:?}"
    );
    assert!(
        normal[1] < -0.9,
        "the front face looks along −y: {normal:?}"
    );
    assert_eq!(lever["motion"]["end"]["rotation_deg"], -45.0);

    let listed = text(&remar(&["instruct", "list", "--run", run_dir]));
    assert!(
        listed.contains("lever") && listed.contains("octagon"),
        "{listed}"
    );
    let output = remar(&[
        "instruct",
        "add",
        "--run",
        run_dir,
        "--shape",
        "circle",
        "--at",
        "keyframe:9999:1,1",
    ]);
    assert!(!output.status.success());
    assert!(
        text(&output).contains("keyframe 9999 is not in"),
        "{}",
        text(&output)
    );

    // A later run with these instructions textures the new element and draws it.
    let file = run.path().join("instructions.json");
    let again = tempfile::tempdir().unwrap();
    let mut args = short_run_args(again.path());
    args.extend([
        "--set".into(),
        format!("instructions.file={:?}", file.to_str().unwrap()),
    ]);
    let output = remar(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(output.status.success(), "{}", text(&output));
    let overlay = &report(again.path())["overlay"];
    assert_eq!(overlay["elements"], 6, "{overlay}");
    assert_eq!(
        overlay["textured"], 1,
        "only the new element lacked a texture: {overlay}"
    );

    let output = remar(&["instruct", "remove", "--run", run_dir, "lever"]);
    assert!(output.status.success(), "{}", text(&output));
    let output = remar(&["instruct", "remove", "--run", run_dir, "lever"]);
    assert!(
        text(&output).contains("no element \"lever\""),
        "{}",
        text(&output)
    );
}

fn copy_dir(from: &Path, to: &Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target: PathBuf = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            std::fs::create_dir_all(&target).unwrap();
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn bad_instructions_files_are_refused_naming_the_element_and_field() {
    let good = sequence().scene.instructions.to_json();
    let cases: Vec<(String, &[&str])> = vec![
        (
            good.replacen("\"circle\"", "\"triangle\"", 1),
            &["triangle", "line"],
        ),
        (
            good.replacen("\"hold_s\": 0.6", "\"hold_s\": -1.0", 1),
            &["\"keys\"", "hold_s"],
        ),
        (
            good.replacen("\"duration_s\": 1.5", "\"duration_s\": -1.5", 1),
            &["\"knob-left\"", "duration_s"],
        ),
        (
            good.replace("remar-instructions/1", "remar-instructions/7"),
            &["remar-instructions/7", "remar-instructions/1"],
        ),
        (
            {
                let mut value: serde_json::Value = serde_json::from_str(&good).unwrap();
                value["elements"][3]
                    .as_object_mut()
                    .unwrap()
                    .remove("anchor");
                serde_json::to_string_pretty(&value).unwrap()
            },
            &["\"door\"", "anchor"],
        ),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (i, (text_of_file, expected)) in cases.iter().enumerate() {
        assert_ne!(*text_of_file, good, "case {i} changed nothing");
        let file = dir.path().join(format!("bad-{i}.json"));
        std::fs::write(&file, text_of_file).unwrap();
        let out = dir.path().join(format!("out-{i}"));
        let output = remar(&[
            "run",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
            "--set",
            &format!("instructions.file={:?}", file.to_str().unwrap()),
        ]);
        assert!(!output.status.success(), "case {i} ran");
        let message = text(&output);
        for part in *expected {
            assert!(
                message.contains(part),
                "case {i}: {part:?} not in {message}"
            );
        }
        assert!(
            !out.exists(),
            "case {i}: a refused run wrote {}",
            out.display()
        );
    }
}

/// With the `opencv` feature the overlay frames also become `overlay.mp4`.
#[cfg(feature = "opencv")]
#[test]
fn overlay_frames_make_an_mp4() {
    use remar_core::dataset::{self, CameraSpec, DatasetKind, DatasetSpec};
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<PathBuf> = (0..10u8)
        .map(|i| {
            let path = dir.path().join(format!("{i:06}.png"));
            RgbImage::filled(64, 48, [25 * i, 25 * i, 25 * i])
                .write_png(&path)
                .unwrap();
            path
        })
        .collect();
    let video = dir.path().join("overlay.mp4");
    remar::display::write_overlay_video(&video, &frames, 10.0).unwrap();
    let mut spec = DatasetSpec::new(DatasetKind::Video, &video);
    spec.camera = Some(CameraSpec::from_camera(&remar_core::Camera::pinhole(
        64,
        48,
        remar_core::Pinhole::ideal(50.0, 50.0, 31.5, 23.5),
    )));
    let data = dataset::open(&spec, Path::new("")).unwrap();
    let read: Vec<_> = data.map(|f| f.unwrap()).collect();
    assert_eq!(read.len(), 10);
    // Grey level 25·i, within what a lossy codec keeps.
    let [r, _, _] = read[6].image.data()[64 * 24 + 32];
    assert!((i32::from(r) - 150).abs() < 12, "{r}");
    let missing = remar::display::write_overlay_video(&video, &[dir.path().join("nope.png")], 10.0);
    assert!(missing.unwrap_err().to_string().contains("nope.png"));
}

/// fr1_rpy (mostly a turn, by up to 120°): elements placed with `remar instruct add` on
/// the milk carton's side in the keyframe PTAM makes near frame 30, where the carton comes
/// into view, stay on it over every tracked frame. Drawn with the tracked poses, each is
/// measured against the true track of the carton's point (its depth by a plane sweep over
/// the true poses, from the first keyframe that sees it). Five points spread over the side,
/// as one point's figure hangs on the mesh just there: over them the 95th percentile must
/// stay within 30 px, under half the carton's width in that keyframe (about 85 px), and
/// the median within 15 px. Measured over 191 frames (4 of the 5 with a true track):
/// median 10.4 px, p95 23.0 px, max 29.4 px. The mesh's point noise matters here: with
/// graphcut's `sigma_spacing` at 1 (once the default), the carton's side has holes that
/// the anchors' rays pass through, and the track gives 14.5 / 30.25 / 37.4 px.
#[test]
fn on_fr1_rpy_an_element_placed_on_an_object_in_a_keyframe_stays_on_it() {
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let dir = tempfile::tempdir().unwrap();
    let (mapped, drawn) = (dir.path().join("mapped"), dir.path().join("drawn"));
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "run".to_string(),
            "--quiet".into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ];
        for set in [
            "dataset.kind=tum".to_string(),
            format!("dataset.path={:?}", tum.to_str().unwrap()),
            "pipeline.slam=ptam".into(),
            "pipeline.ibr=none".into(),
        ]
        .into_iter()
        .chain(extra.iter().map(|s| s.to_string()))
        {
            args.extend(["--set".to_string(), set]);
        }
        let output = remar(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(output.status.success(), "{}", text(&output));
    };
    run(&mapped, &["pipeline.display=none"]);
    let mut keyframes: Vec<String> = std::fs::read_dir(mapped.join("map/images"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    keyframes.sort();
    // The carton's side is at (225, 220) in frame 30; it moves little in the frames around.
    let near_30 = keyframes
        .iter()
        .map(|name| {
            name.trim_start_matches("keyframe-")
                .trim_end_matches(".png")
                .parse::<u64>()
                .unwrap()
        })
        .min_by_key(|frame| frame.abs_diff(30))
        .unwrap();
    assert!(near_30.abs_diff(30) <= 2, "{keyframes:?}");
    for pixel in ["225,220", "215,210", "235,235", "210,190", "240,200"] {
        let at = format!("keyframe:{near_30}:{pixel}");
        let output = remar(&[
            "instruct",
            "add",
            "--quiet",
            "--run",
            mapped.to_str().unwrap(),
            "--shape",
            "circle",
            "--at",
            &at,
            "--size",
            "0.04",
        ]);
        assert!(output.status.success(), "{}", text(&output));
    }
    let instructions = format!(
        "instructions.file={:?}",
        mapped.join("instructions.json").to_str().unwrap()
    );
    run(&drawn, &[instructions.as_str()]);
    let report = report(&drawn);
    let overlay = &report["overlay"];
    let tracked = report["slam"]["frames_tracked"].as_u64().unwrap();
    assert_eq!(overlay["frames_drawn"].as_u64(), Some(tracked), "{overlay}");
    assert!(
        overlay["true_track_elements"].as_u64().unwrap() >= 4,
        "{overlay}"
    );
    let track = &overlay["true_track_px"];
    eprintln!("true track: {track}");
    assert!(track["p95"].as_f64().unwrap() <= 30.0, "{overlay}");
    assert!(track["median"].as_f64().unwrap() <= 15.0, "{overlay}");
}
