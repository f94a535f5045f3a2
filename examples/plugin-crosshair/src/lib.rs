//! A complete remar plugin: a display that marks where each control element is anchored
//! with a crosshair, drawn with the frame's camera (distortion included) and pose.
use remar_core::{
    abi::Describe,
    instructions::Instructions,
    roles::{DisplayBackend, Plugin},
    Camera, DepthImage, PluginError, RgbImage, Se3,
};
use serde::{Deserialize, Serialize};

/// The `[display.crosshair]` table.
#[derive(Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Colour of the mark, sRGB.
    pub colour: [u8; 3],
    /// Length of each arm of the cross, in pixels.
    pub arm_px: u32,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            colour: [255, 32, 32],
            arm_px: 8,
        }
    }
}

pub struct Crosshair {
    options: Options,
    anchors_in_world: Vec<[f64; 3]>,
}

impl Describe for Crosshair {
    const ID: &'static str = "crosshair";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
}

impl Plugin for Crosshair {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        if options.arm_px == 0 || options.arm_px > 256 {
            return Err(PluginError::config(format!(
                "arm_px = {} must lie in 1..=256",
                options.arm_px
            )));
        }
        Ok(Crosshair {
            options,
            anchors_in_world: Vec::new(),
        })
    }
}

impl DisplayBackend for Crosshair {
    fn set_instructions(&mut self, instructions: &Instructions) -> Result<(), PluginError> {
        self.anchors_in_world = instructions
            .elements
            .iter()
            .map(|e| e.anchor.position)
            .collect();
        Ok(())
    }

    fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        _time_s: f64,
        _depth: Option<&DepthImage>,
    ) -> Result<RgbImage, PluginError> {
        if (image.width(), image.height()) != (camera.width, camera.height) {
            return Err(PluginError::input(format!(
                "frame is {}×{}, camera is {}×{}",
                image.width(),
                image.height(),
                camera.width,
                camera.height
            )));
        }
        let camera_from_world = world_from_camera.to_isometry().inverse();
        let mut out = image.clone();
        for anchor in &self.anchors_in_world {
            let point_in_camera = camera_from_world * remar_core::nalgebra::Point3::from(*anchor);
            let Some(pixel) = camera.project(&point_in_camera.coords) else {
                continue;
            };
            let (x, y) = (pixel.x.round() as i64, pixel.y.round() as i64);
            let arm = i64::from(self.options.arm_px);
            for d in -arm..=arm {
                for (px, py) in [(x + d, y), (x, y + d)] {
                    if px >= 0 && py >= 0 {
                        out.set(px as u32, py as u32, self.options.colour);
                    }
                }
            }
        }
        Ok(out)
    }
}

remar_core::export_plugin!(Display, Crosshair);
