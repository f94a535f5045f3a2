//! Dataset readers: TUM RGB-D, EuRoC/ASL, KITTI odometry, Middlebury multi-view, a folder of
//! images, and (feature `opencv`) a video file or a live camera. Each gives frames with
//! timestamps, the camera, and ground truth (world_from_camera) for the frames it covers.
mod euroc;
mod images;
mod kitti;
mod middlebury;
mod spec;
mod synthetic;
mod tum;
#[cfg(feature = "opencv")]
mod video;

use std::path::{Path, PathBuf};

use abi_stable::std_types::ROption;
use nalgebra::Isometry3;

pub use spec::{CameraSpec, DatasetKind, DatasetSpec};

use crate::{
    camera::Camera,
    geometry::Se3,
    image::{DepthImage, RgbImage},
    map::Frame,
};

/// Ground truth is associated to a frame when a pose lies within this many seconds of it.
pub const MAX_ASSOCIATION_S: f64 = 0.020;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("dataset path {0} does not exist")]
    Missing(String),
    #[error("dataset {kind}: `path` is required")]
    NoPath { kind: &'static str },
    #[error("{path}: {message}")]
    Malformed { path: String, message: String },
    #[error("{path}: line {line}: {message}")]
    BadLine {
        path: String,
        line: usize,
        message: String,
    },
    #[error("dataset.camera: {0}")]
    Camera(String),
    #[error("dataset.range [{start}, {end}) selects no frames of the {frames} there are")]
    EmptyRange {
        start: usize,
        end: usize,
        frames: usize,
    },
    #[error("{0}")]
    Image(#[from] crate::image::ImageError),
    #[error("{0}")]
    Trajectory(#[from] crate::formats::tum::TrajectoryError),
    #[error("dataset kind `{0}` needs remar built with the `opencv` feature (cargo build --features opencv)")]
    NeedsOpencv(&'static str),
    #[error("video: {0}")]
    Video(String),
}

/// What is known about a sequence before reading its frames.
#[derive(Clone, Debug)]
pub struct DatasetInfo {
    pub kind: DatasetKind,
    pub path: PathBuf,
    pub camera: Camera,
    /// Known for file datasets; `None` for a live camera (and videos whose length is unknown).
    pub frame_count: Option<usize>,
    /// Per frame, where known in advance.
    pub timestamps: Vec<f64>,
    /// Per frame: the ground-truth world_from_camera associated to it.
    pub ground_truth: Vec<Option<Isometry3<f64>>>,
    pub has_depth: bool,
    /// What is known of the scene itself, in the ground truth's frame (synthetic data).
    pub truth: Option<std::sync::Arc<SceneTruth>>,
}

/// The scene's true surface and reference control elements, where a dataset knows them.
#[derive(Debug)]
pub struct SceneTruth {
    pub mesh: crate::mesh::Mesh,
    pub instructions: crate::instructions::Instructions,
    /// The box (min, max corners, metres) around what the sequence is about — the object,
    /// not the room around it; mesh completeness is counted inside it where given.
    pub focus: Option<[[f64; 3]; 2]>,
}

impl DatasetInfo {
    pub fn ground_truth_frames(&self) -> usize {
        self.ground_truth.iter().filter(|g| g.is_some()).count()
    }
}

/// Gives frames in order.
pub trait FrameSource: Send {
    fn next_frame(&mut self) -> Option<Result<Frame, DatasetError>>;
}

pub struct Dataset {
    pub info: DatasetInfo,
    source: Box<dyn FrameSource>,
}

impl Dataset {
    pub fn next_frame(&mut self) -> Option<Result<Frame, DatasetError>> {
        self.source.next_frame()
    }
}

impl Iterator for Dataset {
    type Item = Result<Frame, DatasetError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_frame()
    }
}

/// Opens the dataset a spec describes. Relative paths are taken from `base` (the folder the
/// config was read in, or the working directory).
pub fn open(spec: &DatasetSpec, base: &Path) -> Result<Dataset, DatasetError> {
    let path = spec.path.as_ref().map(|p| {
        if p.is_absolute() {
            p.clone()
        } else {
            base.join(p)
        }
    });
    let require_path = |kind: &'static str| -> Result<PathBuf, DatasetError> {
        let path = path.clone().ok_or(DatasetError::NoPath { kind })?;
        if !path.exists() {
            return Err(DatasetError::Missing(path.display().to_string()));
        }
        Ok(path)
    };
    let camera = spec
        .camera
        .as_ref()
        .map(|c| c.to_camera())
        .transpose()
        .map_err(DatasetError::Camera)?;
    let ground_truth = spec.ground_truth.as_ref().map(|p| {
        if p.is_absolute() {
            p.clone()
        } else {
            base.join(p)
        }
    });
    let listing = match spec.kind {
        DatasetKind::Synthetic => return synthetic::open(spec),
        DatasetKind::Colmap => {
            return Err(DatasetError::Malformed {
                path: "dataset.kind".into(),
                message: "a COLMAP model is a map, not a frame sequence: read it with formats::colmap::read_model (remar run does, in place of SLAM)".into(),
            })
        }
        DatasetKind::Tum => tum::list(&require_path("tum")?, camera, ground_truth.as_deref())?,
        DatasetKind::Euroc => {
            euroc::list(&require_path("euroc")?, camera, ground_truth.as_deref())?
        }
        DatasetKind::Kitti => kitti::list(
            &require_path("kitti")?,
            camera,
            ground_truth.as_deref(),
            spec.images.as_deref(),
        )?,
        DatasetKind::Middlebury => middlebury::list(
            &require_path("middlebury")?,
            camera,
            ground_truth.as_deref(),
            spec.fps,
        )?,
        DatasetKind::Images => images::list(
            &require_path("images")?,
            camera,
            ground_truth.as_deref(),
            spec.fps,
        )?,
        #[cfg(feature = "opencv")]
        DatasetKind::Video => {
            return video::open_file(
                spec,
                &require_path("video")?,
                camera,
                ground_truth.as_deref(),
            )
        }
        #[cfg(feature = "opencv")]
        DatasetKind::Camera => return video::open_camera(spec, camera),
        #[cfg(not(feature = "opencv"))]
        DatasetKind::Video => return Err(DatasetError::NeedsOpencv("video")),
        #[cfg(not(feature = "opencv"))]
        DatasetKind::Camera => return Err(DatasetError::NeedsOpencv("camera")),
    };
    listing.into_dataset(spec)
}

/// A sequence of image files with timestamps, before the range is applied.
pub(crate) struct FileListing {
    pub kind: DatasetKind,
    pub path: PathBuf,
    pub camera: Camera,
    pub entries: Vec<FileEntry>,
    pub ground_truth: Vec<Option<Isometry3<f64>>>,
}

#[derive(Clone, Debug)]
pub(crate) struct FileEntry {
    pub timestamp: f64,
    pub image: PathBuf,
    pub depth: Option<PathBuf>,
}

impl FileListing {
    fn into_dataset(mut self, spec: &DatasetSpec) -> Result<Dataset, DatasetError> {
        let total = self.entries.len();
        let (start, requested_end) = match spec.range {
            Some([start, end]) => (start, end),
            None => (0, total),
        };
        let end = requested_end.min(total);
        if start >= end {
            return Err(DatasetError::EmptyRange {
                start,
                end: requested_end,
                frames: total,
            });
        }
        self.entries = self.entries[start..end].to_vec();
        self.ground_truth = self.ground_truth[start..end].to_vec();
        let info = DatasetInfo {
            kind: self.kind,
            path: self.path,
            camera: self.camera,
            frame_count: Some(self.entries.len()),
            timestamps: self.entries.iter().map(|e| e.timestamp).collect(),
            ground_truth: self.ground_truth,
            has_depth: self.entries.iter().any(|e| e.depth.is_some()),
            truth: None,
        };
        let source = FileSource {
            entries: self.entries,
            ground_truth: info.ground_truth.clone(),
            next: 0,
            camera: info.camera,
            first_index: start as u64,
        };
        Ok(Dataset {
            info,
            source: Box::new(source),
        })
    }
}

struct FileSource {
    entries: Vec<FileEntry>,
    ground_truth: Vec<Option<Isometry3<f64>>>,
    next: usize,
    camera: Camera,
    first_index: u64,
}

impl FrameSource for FileSource {
    fn next_frame(&mut self) -> Option<Result<Frame, DatasetError>> {
        let entry = self.entries.get(self.next)?.clone();
        let index = self.first_index + self.next as u64;
        let ground_truth = self.ground_truth.get(self.next).copied().flatten();
        self.next += 1;
        Some(read_frame(index, &entry, &self.camera, ground_truth))
    }
}

fn read_frame(
    index: u64,
    entry: &FileEntry,
    camera: &Camera,
    ground_truth: Option<Isometry3<f64>>,
) -> Result<Frame, DatasetError> {
    let image = RgbImage::read(&entry.image)?;
    if (image.width(), image.height()) != (camera.width, camera.height) {
        return Err(DatasetError::Malformed {
            path: entry.image.display().to_string(),
            message: format!(
                "image is {}×{}, but the camera is {}×{}",
                image.width(),
                image.height(),
                camera.width,
                camera.height
            ),
        });
    }
    let depth = match &entry.depth {
        Some(path) => ROption::RSome(DepthImage::read_png16(path, 5000.0)?),
        None => ROption::RNone,
    };
    Ok(Frame {
        index,
        timestamp: entry.timestamp,
        image,
        depth,
        ground_truth: ground_truth.map(|g| Se3::from_isometry(&g)).into(),
    })
}

/// Associates ground-truth poses to frame times (nearest within `MAX_ASSOCIATION_S`).
pub(crate) fn associate_ground_truth(
    times: &[f64],
    poses: &[crate::formats::tum::StampedPose],
) -> Vec<Option<Isometry3<f64>>> {
    let mut sorted = poses.to_vec();
    sorted.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
    crate::formats::tum::associate(times, &sorted, MAX_ASSOCIATION_S)
        .into_iter()
        .map(|i| i.map(|i| sorted[i].world_from_camera))
        .collect()
}

/// The size of the first image of a listing, for datasets that do not state it.
pub(crate) fn image_size(path: &Path) -> Result<(u32, u32), DatasetError> {
    ::image::image_dimensions(path).map_err(|e| DatasetError::Malformed {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Reads a text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DatasetError::Missing(path.display().to_string())
        } else {
            DatasetError::Malformed {
                path: path.display().to_string(),
                message: e.to_string(),
            }
        }
    })
}
