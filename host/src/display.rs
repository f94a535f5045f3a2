//! The display stage of a run, once the model exists: the control elements carried into the
//! SLAM frame, textured from the model, drawn over every tracked frame with the model's
//! depth (the AR view) and over views of the model (the offline manual), with animated
//! previews of both.
use std::{path::Path, time::Instant};

use remar_core::{
    abi::{DisplayHandle, IbrHandle},
    dataset::Dataset,
    element_texture::{self, TextureOptions},
    formats::apng,
    instructions::{Instructions, Motion},
    map::Keyframe,
    metrics::Summary,
    motion,
    nalgebra::{Point3, Similarity3, Vector3},
    synthetic::raster::LensDepth,
    Camera, Mesh, PluginError, RgbImage, Se3,
};

/// The preview plays at this rate, taking every `PREVIEW_STEP`-th frame of the sequence.
const PREVIEW_FPS: u16 = 10;
const PREVIEW_STEP: usize = 3;
/// Frames a preview holds at most (15 s at 10 fps).
const PREVIEW_FRAMES: usize = 150;
/// Keyframes the elements are shown on the model from.
const MODEL_VIEWS: usize = 3;

/// Elements authored in the dataset's ground-truth frame, moved into the SLAM frame by
/// `estimate_from_truth`: positions and directions move, sizes and motion distances scale.
pub fn into_slam_frame(
    instructions: &Instructions,
    estimate_from_truth: &Similarity3<f64>,
) -> Instructions {
    let scale = estimate_from_truth.scaling();
    let rotation = estimate_from_truth.isometry.rotation;
    let mut moved = instructions.clone();
    for element in &mut moved.elements {
        let anchor = &mut element.anchor;
        anchor.position = (estimate_from_truth * Point3::from(anchor.position))
            .coords
            .into();
        anchor.normal = (rotation * Vector3::from(anchor.normal)).into();
        anchor.axis = (rotation * Vector3::from(anchor.axis)).into();
        element.width *= scale;
        element.height *= scale;
        // Motions are in the element's own frame, which turns with it: only lengths change.
        match &mut element.motion {
            Motion::None => {}
            Motion::Continuous { start, end, .. } => {
                for t in [start, end] {
                    t.translation = t.translation.map(|v| v * scale);
                }
            }
            Motion::Steps { steps, .. } => {
                for step in steps {
                    step.transform.translation = step.transform.translation.map(|v| v * scale);
                }
            }
        }
    }
    moved
}

/// Gives each element without a texture one cut from the model as the IBR stage renders it
/// along the element's normal; returns how many were textured.
pub fn texture_elements(
    ibr: &mut IbrHandle,
    instructions: &mut Instructions,
    options: &TextureOptions,
) -> Result<usize, String> {
    let mut textured = 0;
    for element in &mut instructions.elements {
        if element.texture.is_some() {
            continue;
        }
        let (camera, world_from_camera, _) =
            element_texture::texture_camera(element, options.size_px);
        let view = ibr
            .render(&camera, &world_from_camera)
            .map_err(|e| format!("element {:?}: rendering its texture: {e}", element.id))?;
        element.texture =
            Some(element_texture::cut(element, &view, options).map_err(|e| e.to_string())?);
        textured += 1;
    }
    Ok(textured)
}

/// A frame of the sequence as the overlay needs it.
pub struct SeenFrame {
    pub index: u64,
    pub timestamp: f64,
    pub image: RgbImage,
}

/// The frames of the first pass, kept for the overlay while they fit in
/// [`KEPT_FRAMES_BYTES`]; a longer sequence is read a second time instead.
pub struct KeptFrames {
    frames: Vec<SeenFrame>,
    bytes: usize,
    overflowed: bool,
}

/// Memory the kept frames may take (about 1100 frames of 640×480).
pub const KEPT_FRAMES_BYTES: usize = 1 << 30;

impl KeptFrames {
    pub fn new() -> KeptFrames {
        KeptFrames {
            frames: Vec::new(),
            bytes: 0,
            overflowed: false,
        }
    }

    pub fn keep(&mut self, index: u64, timestamp: f64, image: &RgbImage) {
        if self.overflowed {
            return;
        }
        self.bytes += image.data().len() * 3;
        if self.bytes > KEPT_FRAMES_BYTES {
            self.overflowed = true;
            self.frames = Vec::new();
            return;
        }
        self.frames.push(SeenFrame {
            index,
            timestamp,
            image: image.clone(),
        });
    }

    /// The frames kept so far (none once they outgrew their memory).
    pub fn frames(&self) -> &[SeenFrame] {
        &self.frames
    }

    pub fn overflowed(&self) -> bool {
        self.overflowed
    }

    /// The kept frames, or `None` when the sequence was too long to keep.
    pub fn into_frames(self) -> Option<Vec<SeenFrame>> {
        (!self.overflowed).then_some(self.frames)
    }
}

impl Default for KeptFrames {
    fn default() -> Self {
        KeptFrames::new()
    }
}

/// The sequence read again, for one too long to keep.
pub fn read_again(dataset: Dataset) -> impl Iterator<Item = Result<SeenFrame, String>> {
    let mut dataset = dataset;
    std::iter::from_fn(move || dataset.next_frame()).map(|frame| {
        frame
            .map(|f| SeenFrame {
                index: f.index,
                timestamp: f.timestamp,
                image: f.image,
            })
            .map_err(|e| format!("reading the sequence again: {e}"))
    })
}

/// What the overlay pass drew.
pub struct OverlayPass {
    pub frames_drawn: usize,
    pub draw_ms: Option<Summary>,
    pub executor: Option<String>,
}

/// Draws the elements over every tracked frame of the re-opened sequence, hidden where the
/// model is in front of them; writes `overlay/NNNNNN.png` and the animated
/// `overlay-preview.png`.
#[allow(clippy::too_many_arguments)]
pub fn overlay_pass(
    display: &mut DisplayHandle,
    frames: &mut dyn Iterator<Item = Result<SeenFrame, String>>,
    camera: &Camera,
    tracked: &[Option<Se3>],
    mesh: Option<&Mesh>,
    out: &Path,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<Result<OverlayPass, String>> {
    let overlay_dir = out.join("overlay");
    std::fs::create_dir_all(&overlay_dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", overlay_dir.display()))?;
    let lens = mesh.map(|_| LensDepth::new(camera));
    let mut first_timestamp = None;
    let mut draw_ms = Vec::new();
    let mut preview = Vec::new();
    let mut written = Vec::new();
    let mut span_s: Option<(f64, f64)> = None;
    for (here, frame) in frames.enumerate() {
        let frame = match frame {
            Ok(frame) => frame,
            Err(e) => return Ok(Err(e)),
        };
        bar.inc(1);
        let start_time = *first_timestamp.get_or_insert(frame.timestamp);
        let Some(world_from_camera) = tracked.get(here).copied().flatten() else {
            continue;
        };
        let depth = match (mesh, &lens) {
            (Some(mesh), Some(lens)) => Some(lens.render(
                &mesh.positions,
                &mesh.triangles,
                &world_from_camera.to_isometry().inverse(),
            )),
            _ => None,
        };
        let start = Instant::now();
        let drawn = display.draw_over_frame(
            &frame.image,
            camera,
            &world_from_camera,
            frame.timestamp - start_time,
            depth.as_ref(),
        );
        draw_ms.push(start.elapsed().as_secs_f64() * 1e3);
        let image = match drawn {
            Ok(image) => image,
            Err(e) => return Ok(Err(format!("frame {}: {e}", frame.index))),
        };
        let path = overlay_dir.join(format!("{:06}.png", frame.index));
        image.write_png(&path)?;
        written.push(path);
        let (first, _) = span_s.unwrap_or((frame.timestamp, frame.timestamp));
        span_s = Some((first, frame.timestamp));
        if here.is_multiple_of(PREVIEW_STEP) && preview.len() < PREVIEW_FRAMES {
            preview.push(apng::half_size(&image));
        }
    }
    if !preview.is_empty() {
        apng::write(&out.join("overlay-preview.png"), &preview, PREVIEW_FPS)?;
    }
    #[cfg(feature = "opencv")]
    if let (Some((first, last)), true) = (span_s, written.len() > 1) {
        let fps = (written.len() - 1) as f64 / (last - first).max(1e-3);
        write_overlay_video(&out.join("overlay.mp4"), &written, fps)?;
    }
    #[cfg(not(feature = "opencv"))]
    let _ = (written, span_s);
    let executor = match display.executor() {
        Ok(e) => Some(e).filter(|e| !e.is_empty()),
        Err(e) => return Ok(Err(e.to_string())),
    };
    Ok(Ok(OverlayPass {
        frames_drawn: draw_ms.len(),
        draw_ms: Summary::of(&draw_ms),
        executor,
    }))
}

/// The overlay frames (PNG files, in order) as an MP4 video at `fps` (feature `opencv`):
/// read back one at a time, so the sequence need not fit in memory twice.
#[cfg(feature = "opencv")]
pub fn write_overlay_video(
    path: &Path,
    frames: &[std::path::PathBuf],
    fps: f64,
) -> anyhow::Result<()> {
    let mut failed = None;
    let images = frames.iter().map_while(|p| match RgbImage::read(p) {
        Ok(image) => Some(image),
        Err(e) => {
            failed = Some(e);
            None
        }
    });
    let written = remar_core::formats::video::write_video(path, images, fps);
    if let Some(e) = failed {
        anyhow::bail!(
            "reading the overlay frames back for {}: {e}",
            path.display()
        );
    }
    Ok(written?)
}

/// The elements on the model, seen from a few keyframes spread over the map: one animated
/// `model-views/keyframe-ID.png` each, over one cycle of the slowest element (at most 6 s).
pub fn model_views(
    display: &mut DisplayHandle,
    ibr: &mut IbrHandle,
    keyframes: &[Keyframe],
    instructions: &Instructions,
    out: &Path,
) -> anyhow::Result<Result<usize, PluginError>> {
    if keyframes.is_empty() {
        return Ok(Ok(0));
    }
    let dir = out.join("model-views");
    std::fs::create_dir_all(&dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    let cycle_s = instructions
        .elements
        .iter()
        .map(|e| motion::period_s(&e.motion))
        .fold(0.0f64, f64::max)
        .clamp(0.1, 6.0);
    let steps = (cycle_s * f64::from(PREVIEW_FPS)).round().max(1.0) as usize;
    let count = MODEL_VIEWS.min(keyframes.len());
    let mut written = 0;
    for k in 0..count {
        // Spread over the keyframes: first, middle, last.
        let keyframe = &keyframes[if count == 1 {
            0
        } else {
            k * (keyframes.len() - 1) / (count - 1)
        }];
        let view = match ibr.render(&keyframe.camera, &keyframe.world_from_camera) {
            Ok(view) => view,
            Err(e) => return Ok(Err(e)),
        };
        let mut frames = Vec::with_capacity(steps);
        for i in 0..steps {
            let t = i as f64 / f64::from(PREVIEW_FPS);
            match display.draw_over_view(&view, &keyframe.camera, &keyframe.world_from_camera, t) {
                Ok(image) => frames.push(apng::half_size(&image)),
                Err(e) => return Ok(Err(e)),
            }
        }
        apng::write(
            &dir.join(format!("keyframe-{}.png", keyframe.id)),
            &frames,
            PREVIEW_FPS,
        )?;
        written += 1;
    }
    Ok(Ok(written))
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::{
        instructions::{Anchor, ControlElement, ElementTransform, Pivot, Repeat, Shape},
        nalgebra::{Isometry3, Translation3, UnitQuaternion},
    };

    #[test]
    fn elements_carried_by_a_similarity_land_where_the_world_went() {
        let element = ControlElement {
            id: "door".into(),
            label: None,
            shape: Shape::Rectangle,
            anchor: Anchor {
                position: [0.1, 0.0, 0.2],
                normal: [0.0, -1.0, 0.0],
                axis: [1.0, 0.0, 0.0],
            },
            width: 0.18,
            height: 0.12,
            pivot: Pivot::Left,
            texture: None,
            motion: Motion::Continuous {
                start: ElementTransform::default(),
                end: ElementTransform {
                    translation: [0.0, 0.0, 0.05],
                    rotation_axis: [0.0, 1.0, 0.0],
                    rotation_deg: -70.0,
                },
                duration_s: 2.0,
                repeat: Repeat::PingPong,
            },
        };
        let estimate_from_truth = Similarity3::from_isometry(
            Isometry3::from_parts(
                Translation3::new(1.0, -2.0, 0.5),
                UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            ),
            2.5,
        );
        let moved = into_slam_frame(
            &Instructions::new(vec![element.clone()]),
            &estimate_from_truth,
        );
        let carried = &moved.elements[0];
        // Every point of the moving element, at every time, is the similarity of the
        // original's.
        for t in [0.0, 0.7, 2.0, 3.1] {
            let before = motion::world_from_moved(&element, t);
            let after = motion::world_from_moved(carried, t);
            for p in [Point3::new(0.09, 0.06, 0.0), Point3::new(-0.09, -0.06, 0.0)] {
                let expected = estimate_from_truth * (before * p);
                let found = after * Point3::from(p.coords * 2.5);
                assert!(
                    (expected - found).norm() < 1e-9,
                    "t = {t}: {found} against {expected}"
                );
            }
        }
    }
}
