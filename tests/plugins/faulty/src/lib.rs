//! A SLAM plugin built to fail on request, for the loader and pipeline tests: it panics
//! while tracking a chosen frame or while starting, and rejects a bad option. It never
//! builds a map, so it always reports "initialising".
use remar_core::{
    abi::Describe,
    map::{Frame, SceneMap},
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackingState},
    Camera, PluginError,
};
use serde::{Deserialize, Serialize};

#[derive(Serialize, Deserialize, Default)]
#[serde(default)]
pub struct Options {
    /// Panic inside `track` on the frame with this index.
    pub panic_at_frame: Option<u64>,
    /// Panic inside the constructor.
    pub panic_in_new: bool,
    /// Must be zero or more; a negative value is refused with a config error.
    pub min_parallax_deg: f64,
}

pub struct Faulty {
    options: Options,
}

impl Describe for Faulty {
    const ID: &'static str = "faulty";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["test-only"];
}

impl Plugin for Faulty {
    type Config = Options;
    fn new(options: Options) -> Result<Self, PluginError> {
        if options.panic_in_new {
            panic!("deliberate panic in the constructor");
        }
        if options.min_parallax_deg < 0.0 {
            return Err(PluginError::config(format!(
                "min_parallax_deg = {} must be zero or more",
                options.min_parallax_deg
            )));
        }
        Ok(Faulty { options })
    }
}

impl SlamBackend for Faulty {
    fn start(&mut self, _camera: &Camera) -> Result<(), PluginError> {
        Ok(())
    }
    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        if self.options.panic_at_frame == Some(frame.index) {
            panic!("deliberate panic at frame {}", frame.index);
        }
        Ok(TrackOutput {
            state: TrackingState::Initialising,
            world_from_camera: None.into(),
            keyframe_added: false,
            relocalised: false,
        })
    }
    fn command(&mut self, _command: SlamCommand) -> Result<(), PluginError> {
        Ok(())
    }
    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        Ok(SceneMap::default())
    }
}

remar_core::export_plugin!(Slam, Faulty);
