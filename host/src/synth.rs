//! `remar synth`: the synthetic sequence written to disk in TUM layout, with the scene mesh,
//! the reference instructions and the camera, so any tool can read it.
use std::path::Path;

use anyhow::{bail, Context};
use remar_core::{
    dataset::{CameraSpec, DatasetKind, DatasetSpec},
    formats::{self, ply, tum::StampedPose},
    synthetic::SyntheticSequence,
};

/// Writes the sequence the spec describes (which must be synthetic) into `out`.
pub fn write_sequence(spec: &DatasetSpec, out: &Path, quiet: bool) -> anyhow::Result<usize> {
    if spec.kind != DatasetKind::Synthetic {
        bail!(
            "remar synth writes the synthetic scene; dataset.kind is `{}`",
            spec.kind.as_str()
        );
    }
    let sequence = SyntheticSequence::new(spec.synthetic.clone().unwrap_or_default())
        .map_err(anyhow::Error::msg)?;
    let (start, end) = spec.range.map_or((0, sequence.options.frames), |[s, e]| {
        (s, e.min(sequence.options.frames))
    });
    if start >= end {
        bail!("dataset.range [{start}, {end}) selects no frames");
    }
    for folder in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(folder))
            .with_context(|| format!("cannot create {}", out.join(folder).display()))?;
    }
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new((end - start) as u64)
    };
    let mut rgb_list = String::from("# color images\n# timestamp filename\n");
    let mut depth_list =
        String::from("# depth maps (16-bit PNG, 5000 per metre)\n# timestamp filename\n");
    let mut poses = Vec::new();
    for index in start..end {
        let frame = sequence.render(index);
        let name = format!("{:.6}.png", frame.timestamp);
        frame.image.write_png(&out.join("rgb").join(&name))?;
        if let Some(depth) = frame.depth.as_ref().into_option() {
            depth.write_png16(&out.join("depth").join(&name), 5000.0)?;
        }
        rgb_list += &format!("{:.6} rgb/{name}\n", frame.timestamp);
        depth_list += &format!("{:.6} depth/{name}\n", frame.timestamp);
        poses.push(StampedPose {
            timestamp: frame.timestamp,
            world_from_camera: sequence.world_from_camera[index],
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let write = |name: &str, text: &str| {
        formats::write_text(&out.join(name), text)
            .with_context(|| format!("cannot write {}", out.join(name).display()))
    };
    write("rgb.txt", &rgb_list)?;
    write("depth.txt", &depth_list)?;
    formats::tum::write_tum(&out.join("groundtruth.txt"), &poses)?;
    write("instructions.json", &sequence.scene.instructions.to_json())?;
    write(
        "camera.toml",
        &toml::to_string(&CameraSpec::from_camera(&sequence.camera))?,
    )?;
    ply::write_mesh(&out.join("mesh.ply"), &sequence.scene.mesh)?;
    Ok(end - start)
}
