//! The `[dataset]` table of a config: which reader, where, and what it cannot find out itself.
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::{
    camera::{Camera, CameraModel, Fov, Pinhole},
    synthetic::SyntheticOptions,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    Synthetic,
    Tum,
    Euroc,
    Kitti,
    /// Middlebury multi-view stereo: images and a `*_par.txt` of K, R, t per image.
    Middlebury,
    Images,
    Video,
    Camera,
    /// A COLMAP text model: a map (posed images and points), not a frame sequence.
    Colmap,
}

impl DatasetKind {
    pub fn as_str(self) -> &'static str {
        match self {
            DatasetKind::Synthetic => "synthetic",
            DatasetKind::Tum => "tum",
            DatasetKind::Euroc => "euroc",
            DatasetKind::Kitti => "kitti",
            DatasetKind::Middlebury => "middlebury",
            DatasetKind::Images => "images",
            DatasetKind::Video => "video",
            DatasetKind::Camera => "camera",
            DatasetKind::Colmap => "colmap",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    pub kind: DatasetKind,
    /// Folder (tum, euroc, kitti, middlebury, images) or file (video, or a Middlebury
    /// `_par.txt`); relative to the config's folder.
    /// Not used by `synthetic`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// Frames `[start, end)` of the sequence.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range: Option<[usize; 2]>,
    /// Intrinsics: required for images, video and camera; overrides what a dataset ships.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraSpec>,
    /// A ground-truth trajectory file (TUM format, or EuRoC CSV) in place of the dataset's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<PathBuf>,
    /// Frames per second for an image folder (timestamps = index / fps); default 30.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// KITTI: the image folder of the sequence to read (`image_0` grey left, `image_2` colour left).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub images: Option<String>,
    /// Live camera: the device index (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<i32>,
    /// Live camera or video: stop after this many frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_frames: Option<usize>,
    /// The synthetic scene's options (`kind = "synthetic"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synthetic: Option<SyntheticOptions>,
}

impl DatasetSpec {
    pub fn new(kind: DatasetKind, path: impl Into<PathBuf>) -> Self {
        DatasetSpec {
            kind,
            path: Some(path.into()),
            range: None,
            camera: None,
            ground_truth: None,
            fps: None,
            images: None,
            device: None,
            max_frames: None,
            synthetic: None,
        }
    }
}

/// Intrinsics as a config writes them: `model = "pinhole"` with fx fy cx cy and optional
/// k1 k2 p1 p2 k3, or `model = "fov"` with omega (radians). Pixels; size in pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    #[serde(default = "default_model")]
    pub model: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k3: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega: Option<f64>,
}

fn default_model() -> String {
    "pinhole".to_string()
}

impl CameraSpec {
    pub fn to_camera(&self) -> Result<Camera, String> {
        let model = match self.model.as_str() {
            "pinhole" => {
                if self.omega.is_some() {
                    return Err("`omega` belongs to model = \"fov\", not \"pinhole\"".into());
                }
                CameraModel::Pinhole(Pinhole {
                    fx: self.fx,
                    fy: self.fy,
                    cx: self.cx,
                    cy: self.cy,
                    k1: self.k1.unwrap_or(0.0),
                    k2: self.k2.unwrap_or(0.0),
                    p1: self.p1.unwrap_or(0.0),
                    p2: self.p2.unwrap_or(0.0),
                    k3: self.k3.unwrap_or(0.0),
                })
            }
            "fov" => {
                if [self.k1, self.k2, self.p1, self.p2, self.k3]
                    .iter()
                    .any(Option::is_some)
                {
                    return Err("k1 k2 p1 p2 k3 belong to model = \"pinhole\", not \"fov\"".into());
                }
                let omega = self
                    .omega
                    .ok_or("model = \"fov\" needs `omega` (radians)")?;
                CameraModel::Fov(Fov {
                    fx: self.fx,
                    fy: self.fy,
                    cx: self.cx,
                    cy: self.cy,
                    omega,
                })
            }
            other => {
                return Err(format!(
                    "model = {other:?}; expected \"pinhole\" or \"fov\""
                ))
            }
        };
        let camera = Camera {
            width: self.width,
            height: self.height,
            model,
        };
        camera.validate().map_err(|e| e.to_string())?;
        Ok(camera)
    }

    pub fn from_camera(camera: &Camera) -> Self {
        let (fx, fy, cx, cy) = camera.intrinsics();
        let mut spec = CameraSpec {
            model: default_model(),
            width: camera.width,
            height: camera.height,
            fx,
            fy,
            cx,
            cy,
            k1: None,
            k2: None,
            p1: None,
            p2: None,
            k3: None,
            omega: None,
        };
        match camera.model {
            CameraModel::Pinhole(p) => {
                spec.k1 = Some(p.k1);
                spec.k2 = Some(p.k2);
                spec.p1 = Some(p.p1);
                spec.p2 = Some(p.p2);
                spec.k3 = Some(p.k3);
            }
            CameraModel::Fov(f) => {
                spec.model = "fov".into();
                spec.omega = Some(f.omega);
            }
        }
        spec
    }
}
