//! Plugin side of the boundary: the safe role traits wrapped into the mirror traits, every
//! call guarded so that a panic becomes a `PluginError` instead of crossing the boundary.
use std::panic::{catch_unwind, AssertUnwindSafe};

use abi_stable::{
    prefix_type::PrefixTypeTrait,
    sabi_trait::TD_Opaque,
    std_types::{RBox, ROption, RResult, RSlice, RStr, RString, RVec},
};

use super::{
    config::parse_plugin_config,
    mirror::{FfiDisplay, FfiIbr, FfiReconstruction, FfiSlam},
    Describe, FfiDisplayBox, FfiDisplay_TO, FfiIbrBox, FfiIbr_TO, FfiReconstructionBox,
    FfiReconstruction_TO, FfiSlamBox, FfiSlam_TO, PluginHeader, PluginModule, PluginModuleRef,
    ABI_VERSION,
};
use crate::{
    camera::Camera,
    error::{ErrorKind, PluginError},
    geometry::Se3,
    image::{DepthImage, RgbImage},
    instructions::Instructions,
    map::{Frame, Keyframe, SceneMap},
    mesh::{Mesh, TexturedMesh},
    roles::{
        DisplayBackend, IbrBackend, Plugin, ReconstructionBackend, RenderedView, Role, SlamBackend,
        SlamCommand, TrackOutput, TrackedFeature,
    },
};

/// Runs a plugin call, turning a panic into an error value.
fn guard<T>(call: impl FnOnce() -> Result<T, PluginError>) -> RResult<T, PluginError> {
    match catch_unwind(AssertUnwindSafe(call)) {
        Ok(result) => result.into(),
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic with a non-text payload".to_string());
            RResult::RErr(PluginError::new(
                ErrorKind::Panic,
                format!("the plugin panicked: {message}"),
            ))
        }
    }
}

fn header<B: Describe>(role: Role) -> PluginHeader {
    PluginHeader {
        id: B::ID.into(),
        role,
        version: B::VERSION.into(),
        abi_version: ABI_VERSION.into(),
        capabilities: B::CAPABILITIES
            .iter()
            .map(|c| RString::from(*c))
            .collect::<RVec<_>>(),
    }
}

/// The plugin's defaults as TOML text.
pub fn default_config<B: Plugin>() -> RResult<RString, PluginError> {
    guard(|| {
        toml::to_string(&B::Config::default())
            .map(RString::from)
            .map_err(|e| {
                PluginError::internal(format!("cannot write the default config as TOML: {e}"))
            })
    })
}

fn construct<B: Plugin + Describe>(config: RStr<'_>) -> Result<B, PluginError> {
    let config = parse_plugin_config::<B::Config>(config.as_str(), B::ID)?;
    B::new(config)
}

fn wrong_role<T>(id: &str, asked: Role) -> RResult<T, PluginError> {
    RResult::RErr(PluginError::config(format!(
        "plugin `{id}` is not a {asked} plugin"
    )))
}

struct SlamAdapter<B>(B);
struct ReconstructionAdapter<B>(B);
struct IbrAdapter<B>(B);
struct DisplayAdapter<B>(B);

impl<B: SlamBackend> FfiSlam for SlamAdapter<B> {
    fn start(&mut self, camera: &Camera) -> RResult<(), PluginError> {
        guard(|| self.0.start(camera))
    }
    fn track(&mut self, frame: &Frame) -> RResult<TrackOutput, PluginError> {
        guard(|| self.0.track(frame))
    }
    fn command(&mut self, command: SlamCommand) -> RResult<(), PluginError> {
        guard(|| self.0.command(command))
    }
    fn snapshot(&mut self) -> RResult<SceneMap, PluginError> {
        guard(|| self.0.snapshot())
    }
    fn save_map(&mut self, dir: RStr<'_>) -> RResult<(), PluginError> {
        guard(|| self.0.save_map(dir.as_str()))
    }
    fn load_map(&mut self, dir: RStr<'_>) -> RResult<(), PluginError> {
        guard(|| self.0.load_map(dir.as_str()))
    }
    fn tracked_features(&self) -> RResult<RVec<TrackedFeature>, PluginError> {
        guard(|| Ok(self.0.tracked_features().into()))
    }
}

impl<B: ReconstructionBackend> FfiReconstruction for ReconstructionAdapter<B> {
    fn build(&mut self, map: &SceneMap) -> RResult<Mesh, PluginError> {
        guard(|| self.0.build(map))
    }
    fn update(&mut self, map: &SceneMap) -> RResult<Mesh, PluginError> {
        guard(|| self.0.update(map))
    }
}

impl<B: IbrBackend> FfiIbr for IbrAdapter<B> {
    fn set_scene(&mut self, mesh: &Mesh, views: RSlice<'_, Keyframe>) -> RResult<(), PluginError> {
        guard(|| self.0.set_scene(mesh, views.as_slice()))
    }
    fn update(&mut self, mesh: &Mesh, views: RSlice<'_, Keyframe>) -> RResult<(), PluginError> {
        guard(|| self.0.update(mesh, views.as_slice()))
    }
    fn render(
        &mut self,
        camera: &Camera,
        world_from_camera: &Se3,
    ) -> RResult<RenderedView, PluginError> {
        guard(|| self.0.render(camera, world_from_camera))
    }
    fn bake(&mut self) -> RResult<TexturedMesh, PluginError> {
        guard(|| self.0.bake())
    }
    fn executor(&self) -> RResult<RString, PluginError> {
        guard(|| Ok(self.0.executor().into()))
    }
}

impl<B: DisplayBackend> FfiDisplay for DisplayAdapter<B> {
    fn set_instructions(&mut self, json: RStr<'_>) -> RResult<(), PluginError> {
        guard(|| {
            let instructions =
                Instructions::parse(json.as_str(), "instructions passed by the host")
                    .map_err(|e| PluginError::input(e.to_string()))?;
            self.0.set_instructions(&instructions)
        })
    }
    fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
        depth: ROption<&DepthImage>,
    ) -> RResult<RgbImage, PluginError> {
        guard(|| {
            self.0.draw_over_frame(
                image,
                camera,
                world_from_camera,
                time_s,
                depth.into_option(),
            )
        })
    }
    fn draw_over_view(
        &mut self,
        view: &RenderedView,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
    ) -> RResult<RgbImage, PluginError> {
        guard(|| {
            self.0
                .draw_over_view(view, camera, world_from_camera, time_s)
        })
    }
    fn executor(&self) -> RResult<RString, PluginError> {
        guard(|| Ok(self.0.executor().into()))
    }
}

extern "C" fn new_slam<B: SlamBackend + Describe>(
    config: RStr<'_>,
) -> RResult<FfiSlamBox, PluginError> {
    guard(|| {
        construct::<B>(config).map(|b| FfiSlam_TO::from_ptr(RBox::new(SlamAdapter(b)), TD_Opaque))
    })
}
extern "C" fn new_reconstruction<B: ReconstructionBackend + Describe>(
    config: RStr<'_>,
) -> RResult<FfiReconstructionBox, PluginError> {
    guard(|| {
        construct::<B>(config)
            .map(|b| FfiReconstruction_TO::from_ptr(RBox::new(ReconstructionAdapter(b)), TD_Opaque))
    })
}
extern "C" fn new_ibr<B: IbrBackend + Describe>(
    config: RStr<'_>,
) -> RResult<FfiIbrBox, PluginError> {
    guard(|| {
        construct::<B>(config).map(|b| FfiIbr_TO::from_ptr(RBox::new(IbrAdapter(b)), TD_Opaque))
    })
}
extern "C" fn new_display<B: DisplayBackend + Describe>(
    config: RStr<'_>,
) -> RResult<FfiDisplayBox, PluginError> {
    guard(|| {
        construct::<B>(config)
            .map(|b| FfiDisplay_TO::from_ptr(RBox::new(DisplayAdapter(b)), TD_Opaque))
    })
}

extern "C" fn header_of<B: Describe, const ROLE: u8>() -> PluginHeader {
    header::<B>(role_from_index(ROLE))
}

extern "C" fn default_config_of<B: Plugin>() -> RResult<RString, PluginError> {
    default_config::<B>()
}

const fn role_index(role: Role) -> u8 {
    role as u8
}

fn role_from_index(index: u8) -> Role {
    Role::ALL
        .into_iter()
        .find(|r| *r as u8 == index)
        .unwrap_or(Role::Slam)
}

macro_rules! refuse {
    ($name:ident, $ret:ty, $role:expr) => {
        extern "C" fn $name<B: Describe>(_config: RStr<'_>) -> RResult<$ret, PluginError> {
            wrong_role(B::ID, $role)
        }
    };
}
refuse!(refuse_slam, FfiSlamBox, Role::Slam);
refuse!(
    refuse_reconstruction,
    FfiReconstructionBox,
    Role::Reconstruction
);
refuse!(refuse_ibr, FfiIbrBox, Role::Ibr);
refuse!(refuse_display, FfiDisplayBox, Role::Display);

/// The root module of a SLAM plugin; also how test support runs one in-process.
pub fn slam_module<B: SlamBackend + Describe>() -> PluginModuleRef {
    PluginModule {
        header: header_of::<B, { role_index(Role::Slam) }>,
        default_config: default_config_of::<B>,
        new_slam: new_slam::<B>,
        new_reconstruction: refuse_reconstruction::<B>,
        new_ibr: refuse_ibr::<B>,
        new_display: refuse_display::<B>,
    }
    .leak_into_prefix()
}

pub fn reconstruction_module<B: ReconstructionBackend + Describe>() -> PluginModuleRef {
    PluginModule {
        header: header_of::<B, { role_index(Role::Reconstruction) }>,
        default_config: default_config_of::<B>,
        new_slam: refuse_slam::<B>,
        new_reconstruction: new_reconstruction::<B>,
        new_ibr: refuse_ibr::<B>,
        new_display: refuse_display::<B>,
    }
    .leak_into_prefix()
}

pub fn ibr_module<B: IbrBackend + Describe>() -> PluginModuleRef {
    PluginModule {
        header: header_of::<B, { role_index(Role::Ibr) }>,
        default_config: default_config_of::<B>,
        new_slam: refuse_slam::<B>,
        new_reconstruction: refuse_reconstruction::<B>,
        new_ibr: new_ibr::<B>,
        new_display: refuse_display::<B>,
    }
    .leak_into_prefix()
}

pub fn display_module<B: DisplayBackend + Describe>() -> PluginModuleRef {
    PluginModule {
        header: header_of::<B, { role_index(Role::Display) }>,
        default_config: default_config_of::<B>,
        new_slam: refuse_slam::<B>,
        new_reconstruction: refuse_reconstruction::<B>,
        new_ibr: refuse_ibr::<B>,
        new_display: new_display::<B>,
    }
    .leak_into_prefix()
}
