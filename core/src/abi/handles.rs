//! Host side of the boundary: a plugin instance behind safe methods that return `Result`.
//! The same handles run a loaded library and an in-process module (test support), so code
//! and tests above them do not care which.
use abi_stable::std_types::{ROption, RSlice, RStr};

use super::{
    FfiDisplayBox, FfiIbrBox, FfiReconstructionBox, FfiSlamBox, PluginHeader, PluginModuleRef,
};
use crate::{
    camera::Camera,
    error::PluginError,
    geometry::Se3,
    image::{DepthImage, RgbImage},
    instructions::Instructions,
    map::{Frame, Keyframe, SceneMap},
    mesh::{Mesh, TexturedMesh},
    roles::{RenderedView, SlamCommand, TrackOutput, TrackedFeature},
};

/// The header of a module (id, role, versions, capabilities).
pub fn module_header(module: PluginModuleRef) -> PluginHeader {
    (module.header())()
}

/// The module's default config as TOML text.
pub fn module_defaults(module: PluginModuleRef) -> Result<String, PluginError> {
    (module.default_config())()
        .into_result()
        .map(|s| s.into_string())
}

pub struct SlamHandle {
    inner: FfiSlamBox,
}

impl SlamHandle {
    pub fn new(module: PluginModuleRef, config_toml: &str) -> Result<Self, PluginError> {
        (module.new_slam())(RStr::from(config_toml))
            .into_result()
            .map(|inner| SlamHandle { inner })
    }
    pub fn start(&mut self, camera: &Camera) -> Result<(), PluginError> {
        self.inner.start(camera).into_result()
    }
    pub fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        self.inner.track(frame).into_result()
    }
    pub fn command(&mut self, command: SlamCommand) -> Result<(), PluginError> {
        self.inner.command(command).into_result()
    }
    pub fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        self.inner.snapshot().into_result()
    }
    pub fn save_map(&mut self, dir: &str) -> Result<(), PluginError> {
        self.inner.save_map(RStr::from(dir)).into_result()
    }
    pub fn load_map(&mut self, dir: &str) -> Result<(), PluginError> {
        self.inner.load_map(RStr::from(dir)).into_result()
    }
    /// The last frame's features; empty where the plugin does not say.
    pub fn tracked_features(&self) -> Result<Vec<TrackedFeature>, PluginError> {
        self.inner
            .tracked_features()
            .into_result()
            .map(|features| features.into_vec())
    }
}

pub struct ReconstructionHandle {
    inner: FfiReconstructionBox,
}

impl ReconstructionHandle {
    pub fn new(module: PluginModuleRef, config_toml: &str) -> Result<Self, PluginError> {
        (module.new_reconstruction())(RStr::from(config_toml))
            .into_result()
            .map(|inner| ReconstructionHandle { inner })
    }
    pub fn build(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        self.inner.build(map).into_result()
    }
    pub fn update(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        self.inner.update(map).into_result()
    }
}

pub struct IbrHandle {
    inner: FfiIbrBox,
}

impl IbrHandle {
    pub fn new(module: PluginModuleRef, config_toml: &str) -> Result<Self, PluginError> {
        (module.new_ibr())(RStr::from(config_toml))
            .into_result()
            .map(|inner| IbrHandle { inner })
    }
    pub fn set_scene(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        self.inner
            .set_scene(mesh, RSlice::from_slice(views))
            .into_result()
    }
    pub fn update(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        self.inner
            .update(mesh, RSlice::from_slice(views))
            .into_result()
    }
    pub fn render(
        &mut self,
        camera: &Camera,
        world_from_camera: &Se3,
    ) -> Result<RenderedView, PluginError> {
        self.inner.render(camera, world_from_camera).into_result()
    }
    pub fn bake(&mut self) -> Result<TexturedMesh, PluginError> {
        self.inner.bake().into_result()
    }
    /// Which executor rendered last; empty where the plugin does not say.
    pub fn executor(&self) -> Result<String, PluginError> {
        self.inner.executor().into_result().map(|s| s.into_string())
    }
}

pub struct DisplayHandle {
    inner: FfiDisplayBox,
}

impl DisplayHandle {
    pub fn new(module: PluginModuleRef, config_toml: &str) -> Result<Self, PluginError> {
        (module.new_display())(RStr::from(config_toml))
            .into_result()
            .map(|inner| DisplayHandle { inner })
    }
    pub fn set_instructions(&mut self, instructions: &Instructions) -> Result<(), PluginError> {
        self.inner
            .set_instructions(RStr::from(instructions.to_json().as_str()))
            .into_result()
    }
    pub fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
        depth: Option<&DepthImage>,
    ) -> Result<RgbImage, PluginError> {
        self.inner
            .draw_over_frame(
                image,
                camera,
                world_from_camera,
                time_s,
                ROption::from(depth),
            )
            .into_result()
    }
    pub fn draw_over_view(
        &mut self,
        view: &RenderedView,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
    ) -> Result<RgbImage, PluginError> {
        self.inner
            .draw_over_view(view, camera, world_from_camera, time_s)
            .into_result()
    }
    /// Which executor drew last; empty where the plugin does not say.
    pub fn executor(&self) -> Result<String, PluginError> {
        self.inner.executor().into_result().map(|s| s.into_string())
    }
}
