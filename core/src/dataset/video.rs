//! Video files and live cameras through OpenCV's `VideoCapture` (feature `opencv`).
use std::path::Path;

use abi_stable::std_types::ROption;
use opencv::{
    core::Mat,
    imgproc,
    prelude::*,
    videoio::{self, VideoCapture},
};

use super::{
    associate_ground_truth, Dataset, DatasetError, DatasetInfo, DatasetKind, DatasetSpec,
    FrameSource,
};
use nalgebra::Isometry3;

use crate::{camera::Camera, formats::tum::read_tum, geometry::Se3, image::RgbImage, map::Frame};

fn video_error(e: opencv::Error) -> DatasetError {
    DatasetError::Video(e.to_string())
}

struct CaptureSource {
    ground_truth: Vec<Option<Isometry3<f64>>>,
    capture: VideoCapture,
    camera: Camera,
    fps: f64,
    next_index: u64,
    /// Frames to skip first (the range's start) and the end of the range.
    skip: u64,
    end: Option<u64>,
    origin: String,
}

impl CaptureSource {
    fn read(&mut self) -> Result<Option<Frame>, DatasetError> {
        let mut bgr = Mat::default();
        if !self.capture.read(&mut bgr).map_err(video_error)? || bgr.empty() {
            return Ok(None);
        }
        let mut rgb = Mat::default();
        imgproc::cvt_color_def(&bgr, &mut rgb, imgproc::COLOR_BGR2RGB).map_err(video_error)?;
        let (width, height) = (rgb.cols() as u32, rgb.rows() as u32);
        if (width, height) != (self.camera.width, self.camera.height) {
            return Err(DatasetError::Malformed {
                path: self.origin.clone(),
                message: format!(
                    "frames are {width}×{height}, but the camera is {}×{}",
                    self.camera.width, self.camera.height
                ),
            });
        }
        let bytes = rgb.data_bytes().map_err(video_error)?;
        let pixels: Vec<[u8; 3]> = bytemuck::cast_slice::<u8, [u8; 3]>(bytes).to_vec();
        let image = RgbImage::from_vec(width, height, pixels)?;
        let index = self.next_index;
        self.next_index += 1;
        let position_ms = self.capture.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0);
        let timestamp = if position_ms > 0.0 {
            position_ms / 1000.0
        } else {
            index as f64 / self.fps
        };
        Ok(Some(Frame {
            index,
            timestamp,
            image,
            depth: ROption::RNone,
            ground_truth: index
                .checked_sub(self.skip)
                .and_then(|i| self.ground_truth.get(i as usize).copied().flatten())
                .map(|g| Se3::from_isometry(&g))
                .into(),
        }))
    }
}

impl FrameSource for CaptureSource {
    fn next_frame(&mut self) -> Option<Result<Frame, DatasetError>> {
        loop {
            if self.end.is_some_and(|end| self.next_index >= end) {
                return None;
            }
            match self.read() {
                Ok(Some(frame)) if frame.index < self.skip => continue,
                Ok(Some(frame)) => return Some(Ok(frame)),
                Ok(None) => return None,
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

fn range_of(spec: &DatasetSpec) -> (u64, Option<u64>) {
    let (start, end) = match spec.range {
        Some([start, end]) => (start as u64, Some(end as u64)),
        None => (0, None),
    };
    let end = match (end, spec.max_frames) {
        (Some(end), Some(max)) => Some(end.min(start + max as u64)),
        (None, Some(max)) => Some(start + max as u64),
        (end, None) => end,
    };
    (start, end)
}

pub(super) fn open_file(
    spec: &DatasetSpec,
    path: &Path,
    camera: Option<Camera>,
    ground_truth: Option<&Path>,
) -> Result<Dataset, DatasetError> {
    let camera = camera.ok_or_else(|| {
        DatasetError::Camera("a video needs [dataset.camera] with its intrinsics".into())
    })?;
    let origin = path.display().to_string();
    let capture = VideoCapture::from_file(&origin, videoio::CAP_ANY).map_err(video_error)?;
    if !capture.is_opened().map_err(video_error)? {
        return Err(DatasetError::Malformed {
            path: origin,
            message: "OpenCV cannot open this video".into(),
        });
    }
    let fps = capture
        .get(videoio::CAP_PROP_FPS)
        .ok()
        .filter(|f| *f > 0.0)
        .unwrap_or(30.0);
    let count = capture
        .get(videoio::CAP_PROP_FRAME_COUNT)
        .ok()
        .filter(|c| *c > 0.0)
        .map(|c| c as u64);
    let (start, end) = range_of(spec);
    let end = match (end, count) {
        (Some(e), Some(c)) => Some(e.min(c)),
        (e, c) => e.or(c),
    };
    let frame_count = end.map(|e| e.saturating_sub(start) as usize);
    if frame_count == Some(0) {
        return Err(DatasetError::EmptyRange {
            start: start as usize,
            end: end.unwrap_or(0) as usize,
            frames: count.unwrap_or(0) as usize,
        });
    }
    let timestamps: Vec<f64> = frame_count
        .map(|n| (0..n).map(|i| (start as usize + i) as f64 / fps).collect())
        .unwrap_or_default();
    let ground_truth = match ground_truth {
        Some(file) => associate_ground_truth(&timestamps, &read_tum(file)?),
        None => vec![None; timestamps.len()],
    };
    let info = DatasetInfo {
        kind: DatasetKind::Video,
        path: path.to_path_buf(),
        camera,
        frame_count,
        timestamps,
        ground_truth,
        has_depth: false,
        truth: None,
    };
    let source = CaptureSource {
        ground_truth: info.ground_truth.clone(),
        capture,
        camera,
        fps,
        next_index: 0,
        skip: start,
        end,
        origin,
    };
    Ok(Dataset {
        info,
        source: Box::new(source),
    })
}

pub(super) fn open_camera(
    spec: &DatasetSpec,
    camera: Option<Camera>,
) -> Result<Dataset, DatasetError> {
    let camera = camera.ok_or_else(|| {
        DatasetError::Camera("a live camera needs [dataset.camera] with its intrinsics".into())
    })?;
    let device = spec.device.unwrap_or(0);
    let origin = format!("camera device {device}");
    let mut capture = VideoCapture::new(device, videoio::CAP_ANY).map_err(video_error)?;
    if !capture.is_opened().map_err(video_error)? {
        return Err(DatasetError::Malformed {
            path: origin,
            message: "OpenCV cannot open this camera".into(),
        });
    }
    let _ = capture.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(camera.width));
    let _ = capture.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(camera.height));
    let fps = capture
        .get(videoio::CAP_PROP_FPS)
        .ok()
        .filter(|f| *f > 0.0)
        .unwrap_or(30.0);
    let (start, end) = range_of(spec);
    let info = DatasetInfo {
        kind: DatasetKind::Camera,
        path: origin.clone().into(),
        camera,
        frame_count: end.map(|e| e.saturating_sub(start) as usize),
        timestamps: Vec::new(),
        ground_truth: Vec::new(),
        has_depth: false,
        truth: None,
    };
    let source = CaptureSource {
        ground_truth: info.ground_truth.clone(),
        capture,
        camera,
        fps,
        next_index: 0,
        skip: start,
        end,
        origin,
    };
    Ok(Dataset {
        info,
        source: Box::new(source),
    })
}
