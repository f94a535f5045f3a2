//! `remar eval`: the metrics on files, printed for a person or as JSON with the key names of
//! the matching `report.json` section.
use std::{io::Write, path::Path};

use anyhow::{bail, Context};
use remar_core::{
    formats::{
        tum::{associate, read_tum},
        write_atomically,
    },
    metrics::trajectory::{evaluate_per_frame, Alignment, FrameErrors, TrajectoryErrors},
    nalgebra::Isometry3,
};

/// An estimate associated to its ground truth by timestamp (nearest within 20 ms, each
/// ground-truth pose used once, as the TUM tools do): the estimate's timestamps and the pose
/// pairs.
struct Associated {
    timestamps: Vec<f64>,
    estimated: Vec<Isometry3<f64>>,
    reference: Vec<Isometry3<f64>>,
}

fn associated(gt: &Path, est: &Path) -> anyhow::Result<Associated> {
    let mut truth = read_tum(gt)?;
    let estimate = read_tum(est)?;
    truth.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
    let times: Vec<f64> = estimate.iter().map(|p| p.timestamp).collect();
    let matches = associate(&times, &truth, remar_core::dataset::MAX_ASSOCIATION_S);
    let mut used = std::collections::HashSet::new();
    let mut pairs = Associated {
        timestamps: Vec::new(),
        estimated: Vec::new(),
        reference: Vec::new(),
    };
    for (pose, matched) in estimate.iter().zip(matches) {
        if let Some(i) = matched {
            if used.insert(i) {
                pairs.timestamps.push(pose.timestamp);
                pairs.estimated.push(pose.world_from_camera);
                pairs.reference.push(truth[i].world_from_camera);
            }
        }
    }
    if pairs.estimated.len() < 3 {
        bail!(
            "only {} poses of {} lie within 20 ms of a pose in {}; need at least 3",
            pairs.estimated.len(),
            est.display(),
            gt.display()
        );
    }
    Ok(pairs)
}

/// Associates the estimate to the ground truth by timestamp and evaluates it; with
/// `per_frame`, also writes each associated frame's errors there as CSV (see
/// [`write_frame_errors`]).
pub fn trajectory(
    gt: &Path,
    est: &Path,
    alignment: Alignment,
    per_frame: Option<&Path>,
) -> anyhow::Result<TrajectoryErrors> {
    let pairs = associated(gt, est)?;
    let (errors, (_, frames)) =
        evaluate_per_frame(&pairs.estimated, &pairs.reference, alignment)
            .with_context(|| format!("evaluating {} against {}", est.display(), gt.display()))?;
    if let Some(out) = per_frame {
        write_frame_errors(out, &pairs.timestamps, &frames)?;
    }
    Ok(errors)
}

/// Writes `frames` (with their `timestamps`) to `out` as CSV: `timestamp,position_error_m,
/// rotation_error_deg`, replacing the file only once it is whole.
pub fn write_frame_errors(
    out: &Path,
    timestamps: &[f64],
    frames: &[FrameErrors],
) -> anyhow::Result<()> {
    write_atomically(out, |w| {
        writeln!(w, "timestamp,position_error_m,rotation_error_deg")?;
        for (t, f) in timestamps.iter().zip(frames) {
            writeln!(w, "{t:.6},{:.9},{:.6}", f.position_m, f.rotation_deg)?;
        }
        Ok(())
    })
    .with_context(|| format!("cannot write {}", out.display()))
}

pub fn print_trajectory(errors: &TrajectoryErrors, json: bool) -> String {
    if json {
        return serde_json::to_string_pretty(&serde_json::json!({ "trajectory": errors }))
            .unwrap_or_default();
    }
    format!(
        "frames evaluated   {}\nalignment          {:?}, scale {:.6}\nATE RMSE           {:.6} m\nATE if motionless  {:.6} m\nrotation RMSE      {:.4}°\nRPE per frame      {:.6} m, {:.4}°",
        errors.evaluated_frames, errors.alignment, errors.scale, errors.ate_rmse_m, errors.ate_static_m, errors.rot_rmse_deg, errors.rpe_trans, errors.rpe_rot_deg
    )
}

/// Accuracy and completeness of a reconstructed mesh against a true one (both PLY).
pub fn mesh(
    gt: &Path,
    est: &Path,
    tau_m: f64,
    samples: usize,
    truth_from_estimate: &remar_core::nalgebra::Similarity3<f64>,
) -> anyhow::Result<remar_core::metrics::mesh::MeshErrors> {
    let truth = remar_core::formats::ply_read::read_mesh(gt)?;
    let estimate = remar_core::formats::ply_read::read_mesh(est)?;
    remar_core::metrics::mesh::evaluate(&estimate, &truth, truth_from_estimate, tau_m, samples)
        .with_context(|| format!("evaluating {} against {}", est.display(), gt.display()))
}

/// PSNR, SSIM and coverage of an image against a reference, over a mask (white = compare).
pub fn images(
    reference: &Path,
    image: &Path,
    mask: Option<&Path>,
) -> anyhow::Result<serde_json::Value> {
    use remar_core::{metrics::images, GrayImage, RgbImage};
    let a = RgbImage::read(reference)?;
    let b = RgbImage::read(image)?;
    let mask = match mask {
        Some(path) => RgbImage::read(path)?.to_gray(),
        None => GrayImage::filled(a.width(), a.height(), 255),
    };
    Ok(serde_json::json!({
        "psnr_db": images::psnr(&a, &b, &mask)?,
        "ssim": images::ssim(&a, &b, &mask)?,
        "coverage": images::coverage(&mask),
    }))
}

/// Parses "scale tx ty tz qx qy qz qw" into truth_from_estimate.
pub fn parse_sim3(text: &str) -> anyhow::Result<remar_core::nalgebra::Similarity3<f64>> {
    use remar_core::nalgebra::{Quaternion, Similarity3, Translation3, UnitQuaternion};
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("--sim3: `{s}` is not a number"))
        })
        .collect::<anyhow::Result<_>>()?;
    let [scale, tx, ty, tz, qx, qy, qz, qw] = values[..] else {
        bail!(
            "--sim3: expected 8 numbers (scale tx ty tz qx qy qz qw), got {}",
            values.len()
        );
    };
    let q = Quaternion::new(qw, qx, qy, qz);
    if !(scale.is_finite() && scale > 0.0) || (q.norm() - 1.0).abs() > 1e-3 {
        bail!("--sim3: the scale must be positive and the quaternion of unit length");
    }
    Ok(Similarity3::from_parts(
        Translation3::new(tx, ty, tz),
        UnitQuaternion::from_quaternion(q),
        scale,
    ))
}

/// Writes truth_from_estimate as "scale tx ty tz qx qy qz qw", the text `parse_sim3` reads.
pub fn format_sim3(sim3: &remar_core::nalgebra::Similarity3<f64>) -> String {
    let t = sim3.isometry.translation.vector;
    let q = sim3.isometry.rotation.quaternion().coords;
    format!(
        "{} {} {} {} {} {} {} {}",
        sim3.scaling(),
        t.x,
        t.y,
        t.z,
        q.x,
        q.y,
        q.z,
        q.w
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_sim3_reads_back_as_itself() {
        use remar_core::nalgebra::{Point3, Similarity3, Vector3};
        let sim3 = Similarity3::new(
            Vector3::new(0.1, -2.0, 3.5),
            Vector3::new(0.3, -0.2, 1.1),
            0.53,
        );
        let back = parse_sim3(&format_sim3(&sim3)).unwrap();
        let p = Point3::new(0.7, 0.2, -1.3);
        assert!((sim3 * p - back * p).norm() < 1e-12);
    }

    #[test]
    fn sim3_text_parses_and_bad_text_is_refused() {
        let s = parse_sim3("2 1 0 0 0 0 0 1").unwrap();
        let p = s * remar_core::nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p.x - 3.0).abs() < 1e-12);
        assert!(parse_sim3("1 2 3")
            .unwrap_err()
            .to_string()
            .contains("8 numbers"));
        assert!(parse_sim3("0 0 0 0 0 0 0 1").is_err());
    }
}
