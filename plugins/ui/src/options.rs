//! The `[display.overlay]` table: how elements look and how the model hides them.
use serde::{Deserialize, Serialize};

/// What becomes of the part of an element that lies behind the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Occluded {
    /// Not drawn.
    Hide,
    /// Drawn at `faint_opacity` of its opacity, so the person knows it is there.
    Faint,
}

/// Which path draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Executor {
    /// The GPU where wgpu finds a hardware adapter, else the CPU (a software rasteriser
    /// such as Mesa's lavapipe is slower than the CPU path).
    Auto,
    Cpu,
    /// The GPU or an error.
    Gpu,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    pub executor: Executor,
    /// Width of the outline, in pixels.
    pub outline_px: f64,
    /// Colour of the outline, sRGB.
    pub outline_colour: [u8; 3],
    /// Fill of an element that has no texture, sRGB.
    pub fill_colour: [u8; 3],
    /// Opacity of the fill (texture or colour), 0..1.
    pub fill_opacity: f64,
    pub occluded: Occluded,
    /// Share of the opacity left to an occluded element with `occluded = "faint"`, 0..1.
    pub faint_opacity: f64,
    /// An element point is behind the model when it is deeper than the model's depth by
    /// more than this share of that depth…
    pub depth_tolerance_ratio: f64,
    /// …plus this much, in map units.
    pub depth_tolerance: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            executor: Executor::Auto,
            outline_px: 2.0,
            outline_colour: [255, 40, 40],
            fill_colour: [255, 90, 90],
            fill_opacity: 0.85,
            occluded: Occluded::Faint,
            faint_opacity: 0.3,
            depth_tolerance_ratio: 0.03,
            depth_tolerance: 0.005,
        }
    }
}

impl Options {
    /// Checks ranges; the message names the key and the value.
    pub fn validate(&self) -> Result<(), String> {
        let unit = |key: &str, value: f64| {
            if (0.0..=1.0).contains(&value) {
                Ok(())
            } else {
                Err(format!("{key} = {value} must lie in 0..=1"))
            }
        };
        unit("fill_opacity", self.fill_opacity)?;
        unit("faint_opacity", self.faint_opacity)?;
        if !(self.outline_px.is_finite() && (0.0..=64.0).contains(&self.outline_px)) {
            return Err(format!(
                "outline_px = {} must lie in 0..=64 pixels",
                self.outline_px
            ));
        }
        for (key, value) in [
            ("depth_tolerance_ratio", self.depth_tolerance_ratio),
            ("depth_tolerance", self.depth_tolerance),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(format!("{key} = {value} must be zero or more"));
            }
        }
        Ok(())
    }
}
