//! The `[slam.direct]` table: LSD-SLAM's thresholds, with the paper's and its code's
//! defaults where they have them. Inverse depths are in keyframe units (each keyframe's
//! mean inverse depth is one); intensities in grey levels; distances on the image in pixels.
use remar_core::{error::checks, PluginError};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Pyramid levels tracking uses, coarsest first ends here (0 is full resolution).
    pub track_finest_level: usize,
    pub track_coarsest_level: usize,
    /// Gauss-Newton iterations per level at most.
    pub track_iterations: usize,
    /// A level is done once a step lowers the error by less than this factor (1 − ε).
    pub track_convergence: f64,
    /// A level is also done once a step that failed to lower the error has this squared
    /// norm or less (in the chart `[t; w; ln s]`, keyframe units): the paper's code's
    /// `stepSizeMin`. Without it a converged level spent its remaining iterations on
    /// ever more damped steps that rounding keeps from helping.
    pub track_min_step_sq: f64,
    /// Start tracking from the last frame's pose moved on by the last frame-to-frame
    /// motion; off, from the last pose itself (the paper's code).
    pub constant_velocity: bool,
    /// PTAM's rotation estimator as the motion prior: the turn since the last frame,
    /// measured by aligning the two frames' small blurry images, replaces the prior's
    /// rotation (and its sideways translation, which that image shift was taken to be).
    /// Rotation needs no depth, so it holds while the first keyframe's random depth is
    /// still converging. Off by default: on fr1_rpy over seeds 1–8, with the first
    /// keyframe's hand-over (`init_handover_usage`), it lowers the rotation error from
    /// 2.84° to 2.33° on average but tracks 143.0 frames (64–186) against 174.5 (161–186),
    /// two seeds losing track for over 100 frames; and on 60 synthetic frames its merged
    /// cloud misses the depth bounds the default meets (median 2.5 %, p90 6 %).
    pub rotation_prior: bool,
    /// Huber threshold on the variance-normalised photometric residual.
    pub huber: f64,
    /// Image noise σ_I² (grey levels²) in the residual's variance `2σ_I² + (∂r/∂d)² V`.
    pub image_noise_var: f64,
    /// Tracking is lost when fewer than this share of the projected points fit (residual
    /// inside the Huber threshold), and good above `quality_good`.
    pub quality_lost: f64,
    pub quality_good: f64,
    /// Pixels with a smaller intensity gradient (grey levels per pixel) get no depth.
    pub min_gradient: f64,
    /// Stereo: the epipolar line's length (pixels per unit of inverse depth change…) and
    /// the gradient along it must reach these (squared, as in the paper's code).
    pub min_epipolar_length_sq: f64,
    pub min_epipolar_gradient_sq: f64,
    /// cos² of the angle between gradient and epipolar line at least this.
    pub min_epipolar_angle_sq: f64,
    /// The search along the line is cut to this many pixels.
    pub max_search_px: f64,
    /// Best SSD of the five samples (grey levels²) at most this, and the second best (away
    /// from it) at least `min_match_uniqueness` times it.
    pub max_match_ssd: f64,
    pub min_match_uniqueness: f64,
    /// Positioning error of the epipolar line (pixels²): the geometric disparity error is
    /// this over ⟨g, l⟩² for the normalised gradient g and line direction l.
    pub epipolar_position_var: f64,
    /// Variance of a fresh random inverse depth (initialisation, filled holes).
    pub init_var: f64,
    /// Larger variances are dropped.
    pub max_var: f64,
    /// Predicted growth of a variance between frames (×).
    pub var_growth: f64,
    /// Growth of a variance when an observation conflicts with it (×; the paper's code
    /// has 1.1).
    pub conflict_var_growth: f64,
    /// Validity counter: start, gain on agreement, loss on conflict, cap; the random
    /// first keyframe starts at `init_validity`.
    pub validity_start: f64,
    pub init_validity: f64,
    pub validity_gain: f64,
    pub validity_loss: f64,
    pub validity_max: f64,
    /// Regularisation: a pixel whose 5×5 neighbourhood sums less validity than this is
    /// removed as an outlier; an empty pixel with gradient whose neighbourhood sums at least
    /// `create_min_validity_sum` is filled from it.
    pub keep_min_validity_sum: f64,
    pub create_min_validity_sum: f64,
    /// Regularisation: weight of the distance between pixels (inverse depth² per pixel²).
    pub regularisation_distance_var: f64,
    /// Keyframe selection after the paper: a new keyframe when
    /// `(dist_weight·|t|·d̄)² + (usage_weight·(1 − usage))² > 1`.
    pub keyframe_distance_weight: f64,
    pub keyframe_usage_weight: f64,
    /// Initialised once this share of the first keyframe's depth pixels has been confirmed
    /// by `init_min_observations` stereo matches each, with σ below `init_max_std`
    /// (relative inverse depth).
    pub init_min_converged_share: f64,
    /// …or once converged pixels cover this share of the image (real sequences, where
    /// much of the gradient never meets a useful baseline while the map is young). Sooner is
    /// worse on fr1_rpy, seeds 1–16 (means): 0.02 tracks 88.2 % of the frames, ATE 3.02 cm,
    /// rotation error 2.72°; 0.01, 86.3 %, 3.32 cm, 4.25° (seed 1 tracks 45 %); 0.005,
    /// 87.5 %, 3.72 cm, 6.48° (one seed 30.6°).
    pub init_min_converged_area: f64,
    pub init_min_observations: u32,
    pub init_max_std: f64,
    /// While the first keyframe's depth converges, a camera that turns away leaves it: once
    /// the share of its depth pixels a frame still sees falls under this, that frame
    /// becomes the first keyframe, starting from the estimates moved into it (as LSD-SLAM
    /// hands depth to each new keyframe), where the map would otherwise start again from
    /// random depth once tracking fails. 0 turns it off. On fr1_rpy, seeds 1–8 (mean, least
    /// to most): off, 158.6 frames tracked, rotation error 4.81°; 0.3: 175.5 (169–186),
    /// 3.79° (1.30–11.12); 0.4: 161.9 (70–186), 2.69°; 0.5: 174.5 (161–186), 2.84°
    /// (1.79–3.90); 0.6: 170.8 (132–186), 4.60°; 0.7: 143.0 (73–177), 2.46°.
    pub init_handover_usage: f64,
    /// While the first keyframe's random depth converges, it is refined twice over: on the
    /// first pyramid level at most this wide (pixels) and at full resolution, and the map
    /// that has converged further decides (a deviation from the paper, which has the
    /// full-resolution one only). The coarse map was meant to tolerate the poses that
    /// tracking against a random map gives, but at 80 px each of its matches has a
    /// variance above `max_var` and is dropped: on fr1_rpy (seed 1, frames 1–16) and on the
    /// synthetic default (frames 1–7) it took none, and initialisation came from the
    /// full-resolution map alone. Allowing it 16 times `max_var` lets it take some, but most
    /// of its searches fail and seed 1 still initialised at frame 16 (64 times: frame 25).
    pub init_width_px: u32,
    /// Then this many rounds of re-tracking the frames seen so far and redoing the first
    /// keyframe's full-resolution depth from them.
    pub init_bootstrap_rounds: usize,
    /// Seed of the random inverse depths of the first keyframe.
    pub seed: u64,
    /// Pose graph: candidates for a loop constraint lie within this distance, relative to
    /// the mean depth, and the mutual Sim(3) alignments must agree to `loop_max_error`
    /// (norm of the chart of their composition).
    pub loop_max_distance: f64,
    pub loop_max_error: f64,
    pub pose_graph_iterations: usize,
    /// Snapshot: a depth pixel becomes a point when its σ is below this share of its
    /// inverse depth; one pixel of every `snapshot_stride`² block is taken.
    pub snapshot_max_rel_std: f64,
    /// …and when stereo confirmed it at least this many times.
    pub snapshot_min_observations: u16,
    pub snapshot_stride: u32,
    /// Frames kept beside each keyframe as observers (refining frames before and after).
    pub observers_per_keyframe: usize,
    /// An observer sees a point when their intensities differ by at most this (grey
    /// levels) plus `observer_gradient_factor` times the point's gradient.
    pub observer_max_difference: f64,
    pub observer_gradient_factor: f64,
    /// Snapshot refinement (`refine.rs`): each observation found again by a
    /// `(2·refine_patch_half + 1)²` patch of the point's first camera, by Lucas–Kanade of at
    /// most `refine_lk_iterations` steps that may move at most `refine_max_shift_px` from
    /// where the map projects it and must end with a zero-mean normalised correlation of
    /// `refine_min_ncc`; a direction whose patch gradient energy is below
    /// `refine_corner_ratio` of the strongest stays where it was predicted. Then at most
    /// `refine_max_points` points found as corners in three cameras adjust the cameras
    /// (`refine_iterations` Levenberg–Marquardt steps; 0 turns the refinement off), and
    /// every point is triangulated anew.
    pub refine_iterations: usize,
    pub refine_max_points: usize,
    pub refine_patch_half: u32,
    pub refine_lk_iterations: usize,
    pub refine_max_shift_px: f64,
    pub refine_min_ncc: f64,
    pub refine_corner_ratio: f64,
    /// Run pose-graph optimisation in step with tracking, so runs repeat exactly; with
    /// `false` it runs on its own thread and its result is taken when ready.
    pub deterministic: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            track_finest_level: 1,
            track_coarsest_level: 4,
            track_iterations: 20,
            track_convergence: 0.999,
            track_min_step_sq: 1e-8,
            constant_velocity: false,
            rotation_prior: false,
            huber: 3.0,
            image_noise_var: 16.0,
            quality_lost: 0.5,
            quality_good: 0.75,
            min_gradient: 5.0,
            min_epipolar_length_sq: 1.0,
            min_epipolar_gradient_sq: 4.0,
            min_epipolar_angle_sq: 0.09,
            max_search_px: 30.0,
            max_match_ssd: 1300.0,
            min_match_uniqueness: 1.5,
            epipolar_position_var: 1.0,
            init_var: 0.125,
            max_var: 0.25,
            var_growth: 1.01,
            conflict_var_growth: 1.1,
            validity_start: 5.0,
            init_validity: 20.0,
            validity_gain: 5.0,
            validity_loss: 5.0,
            validity_max: 250.0,
            keep_min_validity_sum: 24.0,
            create_min_validity_sum: 30.0,
            regularisation_distance_var: 0.075 * 0.075,
            keyframe_distance_weight: 4.0,
            keyframe_usage_weight: 3.0,
            init_min_converged_share: 0.5,
            init_min_converged_area: 0.02,
            init_min_observations: 5,
            init_max_std: 0.1,
            init_handover_usage: 0.5,
            init_width_px: 80,
            init_bootstrap_rounds: 2,
            seed: 1,
            loop_max_distance: 0.5,
            loop_max_error: 0.05,
            pose_graph_iterations: 10,
            snapshot_max_rel_std: 0.1,
            snapshot_stride: 2,
            snapshot_min_observations: 1,
            observers_per_keyframe: 4,
            observer_max_difference: 12.0,
            observer_gradient_factor: 0.3,
            refine_iterations: 10,
            refine_max_points: 8000,
            refine_patch_half: 2,
            refine_lk_iterations: 10,
            refine_max_shift_px: 3.0,
            refine_min_ncc: 0.8,
            refine_corner_ratio: 0.1,
            deterministic: true,
        }
    }
}

impl Options {
    /// The pyramid level initialisation works on for images `width` pixels wide.
    pub fn init_level(&self, width: usize) -> usize {
        let mut level = 0;
        while level + 1 < crate::frame::PYRAMID_LEVELS
            && (width >> level) > self.init_width_px as usize
        {
            level += 1;
        }
        level
    }

    pub fn validate(&self) -> Result<(), PluginError> {
        checks::positive(&[
            ("huber", self.huber),
            ("image_noise_var", self.image_noise_var),
            ("min_gradient", self.min_gradient),
            ("max_search_px", self.max_search_px),
            ("max_match_ssd", self.max_match_ssd),
            ("min_match_uniqueness", self.min_match_uniqueness),
            ("epipolar_position_var", self.epipolar_position_var),
            ("init_var", self.init_var),
            ("max_var", self.max_var),
            ("var_growth", self.var_growth),
            ("conflict_var_growth", self.conflict_var_growth),
            ("validity_start", self.validity_start),
            ("validity_max", self.validity_max),
            ("init_validity", self.init_validity),
            (
                "regularisation_distance_var",
                self.regularisation_distance_var,
            ),
            ("keyframe_distance_weight", self.keyframe_distance_weight),
            ("keyframe_usage_weight", self.keyframe_usage_weight),
            ("init_max_std", self.init_max_std),
            ("loop_max_distance", self.loop_max_distance),
            ("loop_max_error", self.loop_max_error),
            ("snapshot_max_rel_std", self.snapshot_max_rel_std),
            ("observer_max_difference", self.observer_max_difference),
            ("refine_max_shift_px", self.refine_max_shift_px),
        ])?;
        checks::non_negative(&[
            ("min_epipolar_length_sq", self.min_epipolar_length_sq),
            ("min_epipolar_gradient_sq", self.min_epipolar_gradient_sq),
            ("track_min_step_sq", self.track_min_step_sq),
            ("validity_gain", self.validity_gain),
            ("validity_loss", self.validity_loss),
            ("keep_min_validity_sum", self.keep_min_validity_sum),
            ("create_min_validity_sum", self.create_min_validity_sum),
            ("observer_gradient_factor", self.observer_gradient_factor),
        ])?;
        checks::unit_interval(&[
            ("quality_lost", self.quality_lost),
            ("quality_good", self.quality_good),
            ("min_epipolar_angle_sq", self.min_epipolar_angle_sq),
            ("init_min_converged_share", self.init_min_converged_share),
            ("init_min_converged_area", self.init_min_converged_area),
            ("init_handover_usage", self.init_handover_usage),
            ("track_convergence", self.track_convergence),
            ("refine_min_ncc", self.refine_min_ncc),
            ("refine_corner_ratio", self.refine_corner_ratio),
        ])?;
        if self.quality_lost > self.quality_good {
            return Err(PluginError::config(format!(
                "quality_lost = {} must not exceed quality_good = {}",
                self.quality_lost, self.quality_good
            )));
        }
        if self.init_var > self.max_var {
            return Err(PluginError::config(format!(
                "init_var = {} must not exceed max_var = {}",
                self.init_var, self.max_var
            )));
        }
        if self.track_finest_level > self.track_coarsest_level || self.track_coarsest_level > 5 {
            return Err(PluginError::config(format!(
                "track_finest_level = {} and track_coarsest_level = {} must satisfy finest ≤ coarsest ≤ 5",
                self.track_finest_level, self.track_coarsest_level
            )));
        }
        if self.init_width_px < 32 {
            return Err(PluginError::config(format!(
                "init_width_px = {} must be at least 32",
                self.init_width_px
            )));
        }
        if self.refine_patch_half == 0 || self.refine_patch_half > 8 {
            return Err(PluginError::config(format!(
                "refine_patch_half = {} must lie in 1..=8",
                self.refine_patch_half
            )));
        }
        if self.refine_iterations > 0 && self.refine_lk_iterations == 0 {
            return Err(PluginError::config(
                "refine_lk_iterations must be at least 1 while refine_iterations is",
            ));
        }
        if self.track_iterations == 0 || self.snapshot_stride == 0 {
            return Err(PluginError::config(
                "track_iterations and snapshot_stride must be at least 1",
            ));
        }
        Ok(())
    }
}
