//! The roles' mirror traits in abi_stable's form: what actually crosses the boundary.
#![allow(clippy::too_many_arguments)]
use abi_stable::{
    sabi_trait,
    std_types::{RBox, ROption, RResult, RSlice, RStr, RString, RVec},
};

use crate::{
    camera::Camera,
    error::PluginError,
    geometry::Se3,
    image::{DepthImage, RgbImage},
    map::{Frame, Keyframe, SceneMap},
    mesh::{Mesh, TexturedMesh},
    roles::{RenderedView, SlamCommand, TrackOutput, TrackedFeature},
};

#[sabi_trait]
pub trait FfiSlam: Send {
    fn start(&mut self, camera: &Camera) -> RResult<(), PluginError>;
    fn track(&mut self, frame: &Frame) -> RResult<TrackOutput, PluginError>;
    fn command(&mut self, command: SlamCommand) -> RResult<(), PluginError>;
    fn snapshot(&mut self) -> RResult<SceneMap, PluginError>;
    fn save_map(&mut self, dir: RStr<'_>) -> RResult<(), PluginError>;
    #[sabi(last_prefix_field)]
    fn load_map(&mut self, dir: RStr<'_>) -> RResult<(), PluginError>;
    /// Appended in ABI 1.0.2: the last frame's features (`SlamBackend::tracked_features`).
    fn tracked_features(&self) -> RResult<RVec<TrackedFeature>, PluginError> {
        RResult::ROk(RVec::new())
    }
}

#[sabi_trait]
pub trait FfiReconstruction: Send {
    fn build(&mut self, map: &SceneMap) -> RResult<Mesh, PluginError>;
    #[sabi(last_prefix_field)]
    fn update(&mut self, map: &SceneMap) -> RResult<Mesh, PluginError>;
}

#[sabi_trait]
pub trait FfiIbr: Send {
    fn set_scene(&mut self, mesh: &Mesh, views: RSlice<'_, Keyframe>) -> RResult<(), PluginError>;
    fn update(&mut self, mesh: &Mesh, views: RSlice<'_, Keyframe>) -> RResult<(), PluginError>;
    fn render(
        &mut self,
        camera: &Camera,
        world_from_camera: &Se3,
    ) -> RResult<RenderedView, PluginError>;
    #[sabi(last_prefix_field)]
    fn bake(&mut self) -> RResult<TexturedMesh, PluginError>;
    /// Appended in ABI 1.0.1: which executor rendered last (`IbrBackend::executor`). A 1.0.0
    /// plugin has no entry for it, and the default here answers for it.
    fn executor(&self) -> RResult<RString, PluginError> {
        RResult::ROk(RString::new())
    }
}

#[sabi_trait]
pub trait FfiDisplay: Send {
    /// The instructions as `remar-instructions/1` JSON text.
    fn set_instructions(&mut self, json: RStr<'_>) -> RResult<(), PluginError>;
    fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
        depth: ROption<&DepthImage>,
    ) -> RResult<RgbImage, PluginError>;
    #[sabi(last_prefix_field)]
    fn draw_over_view(
        &mut self,
        view: &RenderedView,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
    ) -> RResult<RgbImage, PluginError>;
    /// Appended in ABI 1.0.1: which executor drew last (`DisplayBackend::executor`).
    fn executor(&self) -> RResult<RString, PluginError> {
        RResult::ROk(RString::new())
    }
}

pub type FfiSlamBox = FfiSlam_TO<'static, RBox<()>>;
pub type FfiReconstructionBox = FfiReconstruction_TO<'static, RBox<()>>;
pub type FfiIbrBox = FfiIbr_TO<'static, RBox<()>>;
pub type FfiDisplayBox = FfiDisplay_TO<'static, RBox<()>>;
