//! The four plugin roles as safe Rust traits. A plugin author implements one of these and
//! `Plugin`, then calls `remar_core::export_plugin!`; the host sees every plugin, loaded or
//! in-process, through the same traits.
use abi_stable::{std_types::ROption, StableAbi};
use serde::{de::DeserializeOwned, Serialize};

use crate::{
    camera::Camera,
    error::PluginError,
    geometry::Se3,
    image::{DepthImage, GrayImage, RgbImage},
    instructions::Instructions,
    map::{Frame, Keyframe, SceneMap},
    mesh::{Mesh, TexturedMesh},
};

/// The stage a plugin fills.
#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    Slam,
    Reconstruction,
    Ibr,
    Display,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Slam, Role::Reconstruction, Role::Ibr, Role::Display];

    /// The name used in configs (`[pipeline] slam = …`, `[slam.<id>]`).
    pub fn key(self) -> &'static str {
        match self {
            Role::Slam => "slam",
            Role::Reconstruction => "reconstruction",
            Role::Ibr => "ibr",
            Role::Display => "display",
        }
    }

    pub fn from_key(key: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.key() == key)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

/// Construction from the plugin's own config table.
pub trait Plugin: Sized + Send + 'static {
    /// The plugin's options; `Default` gives the documented defaults that
    /// `remar plugins --defaults ID` prints.
    type Config: Serialize + DeserializeOwned + Default;

    fn new(config: Self::Config) -> Result<Self, PluginError>;
}

#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrackingState {
    /// No map yet: waiting for enough motion to initialise.
    Initialising,
    Good,
    Poor,
    Lost,
}

impl TrackingState {
    pub fn is_tracked(self) -> bool {
        matches!(self, TrackingState::Good | TrackingState::Poor)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TrackingState::Initialising => "initialising",
            TrackingState::Good => "good",
            TrackingState::Poor => "poor",
            TrackingState::Lost => "lost",
        }
    }
}

/// What tracking one frame gave.
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct TrackOutput {
    pub state: TrackingState,
    /// The frame's pose, when the tracker has one.
    pub world_from_camera: ROption<Se3>,
    pub keyframe_added: bool,
    /// True when this frame ended a lost spell by relocalising.
    pub relocalised: bool,
}

/// A map point the tracker found in the last frame it tracked, for a debug overlay (PTAM
/// draws them coloured by pyramid level).
#[repr(C)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq)]
pub struct TrackedFeature {
    /// Where it was found, in pixels of the image tracked (after the plugin's own
    /// rectification, where it makes one).
    pub pixel: [f32; 2],
    /// The pyramid level it was found at (0: full resolution).
    pub level: u8,
    /// The map point's id, as in the snapshot.
    pub point_id: u64,
}

/// Commands a user or the host gives a SLAM system besides frames.
#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlamCommand {
    /// Drop the map and start over.
    Reset,
    /// Manual initialisation: the next frame is the first of the stereo pair.
    InitialiseFirst,
    /// Manual initialisation: the next frame is the second of the stereo pair.
    InitialiseSecond,
    /// The sequence ended: finish pending mapping work before the final snapshot.
    Finish,
}

impl SlamCommand {
    pub const ALL: [SlamCommand; 4] = [
        SlamCommand::Reset,
        SlamCommand::InitialiseFirst,
        SlamCommand::InitialiseSecond,
        SlamCommand::Finish,
    ];

    /// The name configs use (`pipeline.commands`).
    pub fn key(self) -> &'static str {
        match self {
            SlamCommand::Reset => "reset",
            SlamCommand::InitialiseFirst => "initialise-first",
            SlamCommand::InitialiseSecond => "initialise-second",
            SlamCommand::Finish => "finish",
        }
    }

    pub fn from_key(key: &str) -> Option<SlamCommand> {
        SlamCommand::ALL.into_iter().find(|c| c.key() == key)
    }
}

pub trait SlamBackend: Plugin {
    /// Called once before the first frame.
    fn start(&mut self, camera: &Camera) -> Result<(), PluginError>;
    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError>;
    fn command(&mut self, command: SlamCommand) -> Result<(), PluginError>;
    /// The map as it is now; keyframe images are shared, not copied.
    fn snapshot(&mut self) -> Result<SceneMap, PluginError>;
    /// Capability `map-save`.
    fn save_map(&mut self, _dir: &str) -> Result<(), PluginError> {
        Err(PluginError::unsupported("map-save"))
    }
    /// Capability `map-save`: load a map saved by `save_map`, then relocalise into it.
    fn load_map(&mut self, _dir: &str) -> Result<(), PluginError> {
        Err(PluginError::unsupported("map-save"))
    }
    /// The map points found in the last frame tracked (none where it was not tracked), for a
    /// debug overlay; empty where the plugin does not say.
    fn tracked_features(&self) -> Vec<TrackedFeature> {
        Vec::new()
    }
}

pub trait ReconstructionBackend: Plugin {
    fn build(&mut self, map: &SceneMap) -> Result<Mesh, PluginError>;
    /// Refine from a newer snapshot of the same map; by default a rebuild.
    fn update(&mut self, map: &SceneMap) -> Result<Mesh, PluginError> {
        self.build(map)
    }
}

/// A rendered novel view: colour and which pixels the model covered (255) or not (0).
#[repr(C)]
#[derive(StableAbi, Clone, Debug)]
pub struct RenderedView {
    pub image: RgbImage,
    pub coverage: GrayImage,
    /// Depth of the model along the optical axis (metres of the map), 0 where uncovered.
    pub depth: DepthImage,
}

pub trait IbrBackend: Plugin {
    fn set_scene(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError>;
    /// Replace the mesh and add views without starting over; by default a new scene.
    fn update(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        self.set_scene(mesh, views)
    }
    fn render(
        &mut self,
        camera: &Camera,
        world_from_camera: &Se3,
    ) -> Result<RenderedView, PluginError>;
    /// Capability `bake`.
    fn bake(&mut self) -> Result<TexturedMesh, PluginError> {
        Err(PluginError::unsupported("bake"))
    }
    /// Which executor rendered the last view, for the report: `cpu (…)`, `gpu (ADAPTER)`;
    /// empty when the plugin has one executor and nothing to say.
    fn executor(&self) -> String {
        String::new()
    }
}

pub trait DisplayBackend: Plugin {
    fn set_instructions(&mut self, instructions: &Instructions) -> Result<(), PluginError>;
    /// Draw the elements at time `time_s` over a video frame seen with `camera` from
    /// `world_from_camera`; `depth`, where given, hides elements behind the model.
    fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
        depth: Option<&DepthImage>,
    ) -> Result<RgbImage, PluginError>;
    /// Draw the elements over a view of the model rendered by the IBR stage.
    fn draw_over_view(
        &mut self,
        view: &RenderedView,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
    ) -> Result<RgbImage, PluginError> {
        self.draw_over_frame(
            &view.image,
            camera,
            world_from_camera,
            time_s,
            Some(&view.depth),
        )
    }
    /// Which executor drew the last frame, for the report, as `IbrBackend::executor`.
    fn executor(&self) -> String {
        String::new()
    }
}
