//! remar-core: the value types every stage exchanges, camera models and geometry, the four
//! plugin roles with their stable ABI, dataset readers and file formats.
pub mod abi;
pub mod bundle;
pub mod camera;
pub mod dataset;
pub mod delaunay;
pub mod densify;
pub mod element_texture;
pub mod error;
pub mod features;
pub mod filters;
pub mod formats;
pub mod geometry;
pub mod image;
pub mod instructions;
pub mod lie;
pub mod map;
pub mod maxflow;
pub mod mesh;
pub mod metrics;
pub mod motion;
pub mod rng;
pub mod roles;
pub mod rolling_shutter;
pub mod shapes;
pub mod simd;
pub mod spatial;
pub mod synthetic;

pub use abi_stable;
pub use camera::{Camera, CameraModel, Fov, Pinhole};
pub use error::{ErrorKind, PluginError};
pub use geometry::Se3;
pub use image::{DepthImage, GrayImage, Image, RgbImage};
pub use map::{Frame, Keyframe, MapPoint, Observation, SceneMap, SceneMapDelta};
pub use mesh::{Mesh, TexturedMesh};
pub use nalgebra;
