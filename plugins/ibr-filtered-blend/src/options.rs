//! The `[ibr.filtered-blend]` table: which blending, how many views, and how uncertain the
//! geometry is.
use remar_core::PluginError;
use serde::{Deserialize, Serialize};

/// How the input views are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Each pixel from the single best view (the baseline without blending).
    Nearest,
    /// The best views blended by weight, each sampled at its ordinary texture footprint.
    Linear,
    /// Linear blending where each view is low-pass filtered just enough that the
    /// geometry's uncertainty moves its sample by at most half a texel (Eisemann et al.).
    Filtered,
}

/// The shape of the filter that covers the projected depth uncertainty.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Footprint {
    /// One trilinear sample at the mip level where the whole segment fits in half a texel.
    Isotropic,
    /// Several samples along the projected segment at a finer level: blurs along the
    /// direction the uncertainty moves the sample (the epipolar line), not across it. The
    /// default: sharper than isotropic at the same ghost suppression.
    Anisotropic,
}

/// Which executor runs the algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Executor {
    /// The GPU when an adapter is found and the input views share one size, else the CPU.
    /// A software rasteriser (Mesa's lavapipe) is passed over for the CPU, which is faster
    /// than it, unless `REMAR_REQUIRE_GPU=1`, which also makes a missing adapter an error.
    Auto,
    /// The CPU reference (rayon).
    Cpu,
    /// wgpu; an error where it cannot run.
    Gpu,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    pub mode: Mode,
    pub executor: Executor,
    /// Views blended per pixel (k of unstructured lumigraph rendering); 1 in nearest mode.
    pub views_per_pixel: usize,
    /// Views considered per frame: those whose penalty at the scene centre is smallest
    /// (0: all). Bounds the per-pixel cost when a map has many keyframes.
    pub candidate_views: usize,
    /// Weight of the resolution penalty against the angle penalty (0 to 1).
    pub resolution_weight: f64,
    /// Added to the penalty (radians) before it divides the weight, so an input view seen
    /// from its own pose takes nearly all the weight without dividing by zero.
    pub weight_epsilon_rad: f64,
    /// The geometry's depth uncertainty as a share of the depth along the viewing ray.
    pub depth_uncertainty_ratio: f64,
    /// A further depth uncertainty in map units, added to the relative part.
    pub depth_uncertainty: f64,
    /// A depth uncertainty of this many times the mean edge length of the triangle a pixel
    /// shows: a surface interpolated between sparse points can be off by about their
    /// spacing, and large triangles are where it bridges gaps or smooths over detail.
    pub edge_uncertainty: f64,
    pub footprint: Footprint,
    /// Anisotropic footprint: at most this many samples along the segment.
    pub max_taps: usize,
    /// A view sees a point when its depth map agrees within this share of the depth.
    pub visibility_tolerance: f64,
    /// Weights fade to zero over this many pixels at an input image's border, so seams do
    /// not show where a view's coverage ends.
    pub border_fade_px: f64,
    /// Bake: the cost of a neighbouring triangle textured from another view, against a
    /// triangle's loss of projected area (0: each triangle its best view; more: fewer seams).
    pub bake_smoothness: f64,
    /// Bake: pixels of the view kept around each chart, so filtering does not bleed.
    pub bake_padding_px: u32,
    /// Bake: the width (view pixels) of the band along a seam where the two views blend.
    pub bake_seam_band_px: f64,
    /// Bake: the largest atlas side (texels); crops are scaled down to fit.
    pub bake_max_atlas_px: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            mode: Mode::Filtered,
            executor: Executor::Auto,
            views_per_pixel: 4,
            candidate_views: 8,
            resolution_weight: 0.1,
            weight_epsilon_rad: 1e-3,
            depth_uncertainty_ratio: 0.01,
            depth_uncertainty: 0.0,
            edge_uncertainty: 0.0,
            footprint: Footprint::Anisotropic,
            max_taps: 8,
            visibility_tolerance: 0.01,
            border_fade_px: 8.0,
            bake_smoothness: 0.5,
            bake_padding_px: 2,
            bake_seam_band_px: 4.0,
            bake_max_atlas_px: 8192,
        }
    }
}

impl Options {
    pub fn validate(&self) -> Result<(), PluginError> {
        if self.views_per_pixel == 0 || self.views_per_pixel > MAX_VIEWS_PER_PIXEL {
            return Err(PluginError::config(format!(
                "views_per_pixel = {} must be 1 to {MAX_VIEWS_PER_PIXEL}",
                self.views_per_pixel
            )));
        }
        if self.max_taps == 0 || self.max_taps > 64 {
            return Err(PluginError::config(format!(
                "max_taps = {} must be 1 to 64",
                self.max_taps
            )));
        }
        if !(0.0..=1.0).contains(&self.resolution_weight) {
            return Err(PluginError::config(format!(
                "resolution_weight = {} must be between 0 and 1",
                self.resolution_weight
            )));
        }
        for (name, value) in [
            ("weight_epsilon_rad", self.weight_epsilon_rad),
            ("visibility_tolerance", self.visibility_tolerance),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(PluginError::config(format!(
                    "{name} = {value} must be greater than zero"
                )));
            }
        }
        for (name, value) in [
            ("depth_uncertainty_ratio", self.depth_uncertainty_ratio),
            ("depth_uncertainty", self.depth_uncertainty),
            ("edge_uncertainty", self.edge_uncertainty),
            ("border_fade_px", self.border_fade_px),
            ("bake_smoothness", self.bake_smoothness),
            ("bake_seam_band_px", self.bake_seam_band_px),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(PluginError::config(format!(
                    "{name} = {value} must be zero or more"
                )));
            }
        }
        if !(64..=16384).contains(&self.bake_max_atlas_px) {
            return Err(PluginError::config(format!(
                "bake_max_atlas_px = {} must be 64 to 16384",
                self.bake_max_atlas_px
            )));
        }
        Ok(())
    }

    /// Views blended per pixel in the chosen mode.
    pub fn blended_views(&self) -> usize {
        match self.mode {
            Mode::Nearest => 1,
            Mode::Linear | Mode::Filtered => self.views_per_pixel,
        }
    }
}

/// Per-pixel view lists live on the stack; this bounds their length.
pub const MAX_VIEWS_PER_PIXEL: usize = 8;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_the_key() {
        assert!(Options::default().validate().is_ok());
        let bad = Options {
            views_per_pixel: 0,
            ..Options::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .message()
            .contains("views_per_pixel"));
        let bad = Options {
            depth_uncertainty_ratio: f64::NAN,
            ..Options::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .message()
            .contains("depth_uncertainty_ratio"));
        let nearest = Options {
            mode: Mode::Nearest,
            ..Options::default()
        };
        assert_eq!(nearest.blended_views(), 1);
    }
}
