//! Frames held out from the map to judge the IBR stage: up to 20 tracked frames that are
//! not keyframes, spread over the sequence, later rendered at their pose and compared with
//! what the camera saw (PSNR and SSIM on covered pixels, and coverage). The pose is the
//! final trajectory's where there is one: the model is made from the map as it ends, and a
//! frame's tracked pose is where the map stood when it was tracked.
use std::{path::Path, time::Instant};

use remar_core::{
    abi::IbrHandle,
    formats::tum::StampedPose,
    map::Keyframe,
    metrics::{self, images},
    Camera, PluginError, RgbImage, Se3,
};

use crate::report::IbrSection;

/// Frames the IBR stage is judged on.
pub const HELD_OUT_FRAMES: usize = 20;

pub struct HeldOutFrame {
    pub index: u64,
    pub timestamp: f64,
    pub image: RgbImage,
    pub world_from_camera: Se3,
}

/// Picks the frames to keep as the sequence goes by: the first tracked non-keyframe at or
/// after each of evenly spaced positions.
pub struct HeldOut {
    step: usize,
    /// The position from which the next frame is wanted.
    next_due: usize,
    pub frames: Vec<HeldOutFrame>,
}

impl HeldOut {
    /// Spreads the frames over `frame_count` frames; with the length unknown (a live
    /// camera), one frame a second at 30 fps until enough are kept.
    pub fn new(frame_count: Option<usize>) -> HeldOut {
        let step = frame_count.map_or(30, |n| (n / HELD_OUT_FRAMES).max(1));
        HeldOut {
            step,
            next_due: step / 2,
            frames: Vec::new(),
        }
    }

    /// Offers a tracked frame at `position` (0-based, in reading order).
    pub fn offer(
        &mut self,
        position: usize,
        index: u64,
        timestamp: f64,
        image: &RgbImage,
        world_from_camera: Se3,
        became_keyframe: bool,
    ) {
        if became_keyframe || position < self.next_due || self.frames.len() >= HELD_OUT_FRAMES {
            return;
        }
        self.frames.push(HeldOutFrame {
            index,
            timestamp,
            image: image.clone(),
            world_from_camera,
        });
        self.next_due = (position / self.step + 1) * self.step + self.step / 2;
    }

    /// Moves each frame to its pose in `final_trajectory` (same timestamp), where it has one.
    pub fn move_to(&mut self, final_trajectory: &[StampedPose]) {
        for frame in &mut self.frames {
            if let Some(pose) = final_trajectory
                .iter()
                .find(|p| (p.timestamp - frame.timestamp).abs() < 1e-9)
            {
                frame.world_from_camera = Se3::from_isometry(&pose.world_from_camera);
            }
        }
    }

    /// Drops frames the final map kept as keyframes after all.
    pub fn without_keyframes(&mut self, keyframes: &[Keyframe]) {
        self.frames.retain(|f| {
            !keyframes
                .iter()
                .any(|k| (k.timestamp - f.timestamp).abs() < 1e-9)
        });
    }
}

/// Renders every held-out frame, writes `views/frame-NNNNNN.png`, and scores it.
pub fn evaluate(
    ibr: &mut IbrHandle,
    camera: &Camera,
    held_out: &HeldOut,
    views_dir: &Path,
) -> Result<IbrSection, PluginError> {
    let (mut psnr, mut ssim, mut coverage, mut render_ms) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for frame in &held_out.frames {
        let start = Instant::now();
        let view = ibr.render(camera, &frame.world_from_camera)?;
        render_ms.push(start.elapsed().as_secs_f64() * 1e3);
        view.image
            .write_png(&views_dir.join(format!("frame-{:06}.png", frame.index)))
            .map_err(|e| PluginError::internal(e.to_string()))?;
        let covered = view.coverage.data().iter().filter(|m| **m > 0).count();
        coverage.push(covered as f64 / view.coverage.data().len().max(1) as f64);
        // A frame the model does not cover at all counts only in the coverage.
        if let (Ok(p), Ok(s)) = (
            images::psnr(&view.image, &frame.image, &view.coverage),
            images::ssim(&view.image, &frame.image, &view.coverage),
        ) {
            psnr.push(p);
            ssim.push(s);
        }
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    Ok(IbrSection {
        frames: held_out.frames.len(),
        psnr_db: mean(&psnr),
        ssim: mean(&ssim),
        coverage: mean(&coverage).unwrap_or(0.0),
        render_ms: metrics::Summary::of(&render_ms),
        executor: Some(ibr.executor()?).filter(|e| !e.is_empty()),
        bake_ms: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `frame_count` frames offered in order (index and timestamp their position, at the
    /// origin), the one at `keyframe_at` a keyframe.
    fn offered(frame_count: usize, keyframe_at: Option<usize>) -> HeldOut {
        let mut held_out = HeldOut::new(Some(frame_count));
        let image = RgbImage::filled(2, 2, [0, 0, 0]);
        for position in 0..frame_count {
            held_out.offer(
                position,
                position as u64,
                position as f64,
                &image,
                Se3::default(),
                keyframe_at == Some(position),
            );
        }
        held_out
    }

    #[test]
    fn frames_are_spread_and_a_keyframe_passes_its_turn_on() {
        let held_out = offered(100, Some(2));
        let kept: Vec<u64> = held_out.frames.iter().map(|f| f.index).collect();
        assert_eq!(kept.len(), HELD_OUT_FRAMES);
        assert_eq!(&kept[..4], &[3, 7, 12, 17]);
        assert_eq!(kept[19], 97);
    }

    #[test]
    fn frames_move_to_their_final_pose_where_it_is_known() {
        // Fewer frames than are held out: all four are kept.
        let mut held_out = offered(4, None);
        assert_eq!(held_out.frames.len(), 4);
        let moved = remar_core::nalgebra::Isometry3::translation(0.0, 0.5, 0.0);
        held_out.move_to(&[StampedPose {
            timestamp: 1.0,
            world_from_camera: moved,
        }]);
        let poses: Vec<[f64; 3]> = held_out
            .frames
            .iter()
            .map(|f| f.world_from_camera.translation)
            .collect();
        assert_eq!(poses, vec![[0.0; 3], [0.0, 0.5, 0.0], [0.0; 3], [0.0; 3]]);
    }
}
