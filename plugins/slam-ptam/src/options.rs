//! The `[slam.ptam]` table: PTAM's thresholds, with its defaults where it has them.
use remar_core::{error::checks, PluginError};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Initialisation {
    /// The second frame is chosen once the tracked corners show enough parallax.
    Auto,
    /// The frames the `initialise-first` and `initialise-second` commands name (PTAM's
    /// space bar; a run gives them by `pipeline.commands`). Without them no map is made.
    Manual,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// FAST thresholds (grey levels) of pyramid levels 0–3.
    pub fast_thresholds: [u8; 4],
    pub initialisation: Initialisation,
    /// Auto initialisation tries a pair once the median corner trail is this long (pixels).
    pub init_min_disparity_px: f64,
    /// …and accepts it when the median angle between the two rays of a point reaches this
    /// (degrees; ORB-SLAM's initialiser asks for 1°). On fr1_rpy over 30 start frames, 1°
    /// against 1.5° gave a mean rotation error of 1.95° against 2.28° (rolling shutter not
    /// rectified), 1.46° against 1.65° (rectified). 0.5° initialises sooner: rectified,
    /// 96.3 % of the frames tracked against 94.6 %, ATE 2.52 cm against 2.53 and rotation
    /// 1.48° against 1.45°; not rectified, 95.9 % against 93.2 %, but 3.77 cm against 3.51
    /// and 2.07° against 1.99°. It is not the default: the run from frame 1 tracks 58 % of
    /// its frames (93.5 % with 1°), as it initialises from the 46 trails left at its ninth
    /// frame and that map of 217 points loses the camera at frame 24.
    pub init_min_parallax_deg: f64,
    /// …and when the chosen model explains at least this share of the trails (a weak fit,
    /// as from a nearly pure rotation, makes a map that is lost within frames).
    pub init_min_inlier_share: f64,
    /// Length (map units) given to the baseline of the first two keyframes; PTAM's 0.1.
    pub init_baseline: f64,
    /// Trails are searched this far (pixels) from where they were in the previous frame,
    /// moved by the turn the rotation estimator measured (when it is on).
    pub init_trail_radius_px: f64,
    /// Fewer live trails than this restart initialisation from the current frame.
    pub init_min_trails: usize,
    /// Coarse stage: points searched, from pyramid levels 2–3, and the search radius
    /// (level-0 pixels).
    pub coarse_points: usize,
    pub coarse_radius_px: f64,
    /// Fine stage: points searched, and the radius (level-0 pixels).
    pub fine_points: usize,
    pub fine_radius_px: f64,
    /// Largest zero-mean SSD per sample of an accepted patch match (grey levels²).
    pub max_zmssd_per_sample: f64,
    /// Tracking quality: the share of searched points found; good above, lost below.
    pub quality_good: f64,
    pub quality_lost: f64,
    /// Motion model: the velocity is multiplied by this every frame.
    pub velocity_decay: f64,
    /// PTAM's rotation estimator: the prior's rotation is measured between the small
    /// blurry images of the last frame and this one instead of taken from the velocity.
    pub rotation_estimator: bool,
    /// Motion prior in the pose refinement: how far (map units per axis; the first two
    /// views are `init_baseline` apart) the camera may be from where the motion model
    /// predicts it. PTAM uses the prediction only as the start (0). A prior holds the
    /// directions the matches hardly see, such as a turn against a sideways move before a
    /// shallow scene, and so steadies the pose from frame to frame: on fr1_rpy over its
    /// first 30 start frames (30 ms rolling shutter), 0.005 lowers the frame-to-frame
    /// error from 14.3 mm and 0.90° to 6.3 mm and 0.63° (0.0025 to 0.01: 5.3–9.0 mm,
    /// 0.63–0.71°), while rotation error and ATE move only as much as any change moves
    /// this chaotic run (1.33–1.64° and 2.45–2.95 cm against 1.46° and 2.59 cm).
    pub motion_prior_translation_m: f64,
    /// The same for rotation (rad per axis; 0: none).
    pub motion_prior_rotation_rad: f64,
    /// A keyframe needs this many frames since the last one…
    pub keyframe_min_frames: u64,
    /// …and the camera this far from every keyframe, relative to the mean scene depth.
    pub keyframe_distance_ratio: f64,
    /// A turning camera leaves its map before it has moved far: a keyframe is also wanted
    /// once the points found fall under this share of the most found since the last
    /// keyframe (as ORB-SLAM's 90 % of its reference keyframe's; 0 turns the rule off)…
    /// On fr1_rpy (where every RANSAC seed now gives the same run), 0.8 after 3 frames
    /// tracks 191 frames with a rotation error of 1.56°; 0.5 after 5 tracks 191 with 3.87°,
    /// its sparser keyframes (9 against 22) holding too few points to pin their poses.
    pub keyframe_coverage_ratio: f64,
    /// …and at least this many frames have passed since the last one.
    pub keyframe_coverage_min_frames: u64,
    /// New points: FAST corners at most one per this many pixels of each level, with at
    /// least this Shi–Tomasi score (smaller eigenvalue of the 8×8 structure tensor / 64).
    /// More points do not help on fr1_rpy (rotation error against 1.56° with the
    /// defaults): a cell of 6 px gives 2.02°, a score of 15 1.81°.
    pub new_point_cell_px: u32,
    pub min_shi_tomasi: f64,
    /// Largest zero-mean SSD per sample (grey levels²) of an epipolar match for a new
    /// point. Stricter than the tracker's: on fr1_rpy the tracker's 400 makes twice the
    /// points (1,733 against 876) and a rotation error of 2.11° against 1.56°. (Before
    /// the two-view fit was refined, it also lost tracking on three RANSAC seeds of eight.)
    pub new_point_max_zmssd_per_sample: f64,
    /// The epipolar search for new points warps each corner's patch by the turn between
    /// the keyframes first (PTAM compares unwarped patches). On fr1_rpy, whose camera
    /// rolls, it finds 49 % more points (1,306 against 876) but a rotation error of 1.77°
    /// against 1.56°.
    pub new_point_warp_by_rotation: bool,
    /// New points are searched in the nearest keyframe (as PTAM does) and then in at most
    /// this many more, those that share the most points with the new one (under rotation
    /// the nearest may not see the same part of the scene; 0 is PTAM's rule, 2.21° on
    /// fr1_rpy; 4 gives 2.78°, against 1.56° with 2)…
    pub new_point_partners: usize,
    /// …with a baseline of at least this share of the scene depth.
    pub new_point_min_baseline_ratio: f64,
    /// Local bundle adjustment: the new keyframe and this many nearest ones move.
    pub local_ba_neighbours: usize,
    /// Iterations of each bundle adjustment, local and global, at most. A larger local
    /// window or more iterations fit fr1_rpy worse, not better (8 neighbours: 1.75°, 20
    /// iterations: 1.87°, against 1.56°): what is left there is not for want of
    /// optimisation.
    pub ba_iterations: usize,
    /// After each keyframe's local adjustment, adjust the whole map, as PTAM's mapper does
    /// whenever it is idle.
    pub global_ba_when_idle: bool,
    /// Points are retired once missed or rejected by the tracker more than this many times,
    /// and more often than found. PTAM's rule counts only the pose estimator's rejections
    /// of points found; counting the searches that found nothing as well retires the
    /// points that can no longer be found. On fr1_rpy's 30 start frames (30 ms rolling
    /// shutter), rejections alone give a mean ATE of 3.45 cm and rotation error of 2.02°
    /// against 2.59 cm and 1.46°; with a global shutter, 4.08 cm and 2.64° against 3.44 cm
    /// and 1.95°.
    pub retire_min_outliers: u32,
    /// Apply that rule at every tracked frame to the points it missed, as PTAM's mapper
    /// does on every pass of its loop, rather than when the next keyframe joins the map.
    /// On fr1_rpy's 30 start frames, means: with a 30 ms rolling shutter, ATE 2.59 → 2.39
    /// cm (better on 19 of 30), rotation error 1.46° → 1.37° (21 of 30), keyframe ATE
    /// 2.20 → 1.83 cm; with a global shutter (the default), ATE 3.44 → 3.43 cm and rotation
    /// 1.95° → 2.00°, no gain; synthetic default: ATE 2.60 → 2.66 mm, 2,804 → 2,416 points.
    /// Off, as the gain holds with the rectified shutter only.
    pub retire_each_frame: bool,
    /// Relocalisation: a lost frame is tracked from the keyframe whose small blurry image
    /// differs least (mean squared, zero mean, grey levels²), and only when it differs by
    /// at most this much. PTAM sets no limit, and on real video none works: blur and
    /// exposure put the right keyframe at 1,000–3,600 on fr1_rpy, about what a blank frame
    /// scores; the tracking check that follows decides. Unset: no limit.
    pub relocalise_max_sbi_difference: Option<f64>,
    /// Run mapping in step with tracking, so runs repeat exactly; `false` runs it on its
    /// own thread as PTAM does (keyframes queue for it; global bundle adjustment when idle).
    pub deterministic: bool,
    /// RANSAC seed of the initialisation.
    pub seed: u64,
    /// Rolling shutter: the time (s) from the exposure of the first image row to the
    /// last, the frame's timestamp being the middle row's. Above 0, each frame is first
    /// resampled to what a global shutter would have seen, turning at the rate the rotation
    /// estimator measures (`remar_core::rolling_shutter`), from the initialisation's trails
    /// on (so the two views it triangulates from are sheared by no turn). PTAM assumes a
    /// global shutter: 0. TUM freiburg1's Kinect: about 0.03 (20–40 ms all did about as
    /// well).
    pub rolling_shutter_readout_s: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            fast_thresholds: [10, 15, 15, 10],
            initialisation: Initialisation::Auto,
            init_min_disparity_px: 10.0,
            init_min_parallax_deg: 1.0,
            init_min_inlier_share: 0.5,
            init_baseline: 0.1,
            init_trail_radius_px: 20.0,
            init_min_trails: 40,
            coarse_points: 50,
            coarse_radius_px: 40.0,
            fine_points: 1000,
            fine_radius_px: 8.0,
            max_zmssd_per_sample: 400.0,
            quality_good: 0.3,
            quality_lost: 0.13,
            velocity_decay: 0.9,
            rotation_estimator: true,
            motion_prior_translation_m: 0.0,
            motion_prior_rotation_rad: 0.0,
            keyframe_min_frames: 20,
            keyframe_distance_ratio: 0.1,
            keyframe_coverage_ratio: 0.8,
            keyframe_coverage_min_frames: 3,
            new_point_cell_px: 10,
            min_shi_tomasi: 30.0,
            new_point_max_zmssd_per_sample: 100.0,
            new_point_warp_by_rotation: false,
            new_point_partners: 2,
            new_point_min_baseline_ratio: 0.02,
            local_ba_neighbours: 4,
            ba_iterations: 10,
            global_ba_when_idle: true,
            retire_min_outliers: 20,
            retire_each_frame: false,
            relocalise_max_sbi_difference: None,
            deterministic: true,
            seed: 1,
            rolling_shutter_readout_s: 0.0,
        }
    }
}

impl Options {
    /// The motion prior's standard deviations in twist order (translation, rotation).
    pub fn motion_prior_sigmas(&self) -> remar_core::nalgebra::Vector6<f64> {
        let (t, r) = (
            self.motion_prior_translation_m,
            self.motion_prior_rotation_rad,
        );
        remar_core::nalgebra::Vector6::new(t, t, t, r, r, r)
    }

    pub fn validate(&self) -> Result<(), PluginError> {
        checks::positive(&[
            ("init_min_disparity_px", self.init_min_disparity_px),
            ("init_min_parallax_deg", self.init_min_parallax_deg),
            ("init_baseline", self.init_baseline),
            ("init_trail_radius_px", self.init_trail_radius_px),
            ("coarse_radius_px", self.coarse_radius_px),
            ("fine_radius_px", self.fine_radius_px),
            ("max_zmssd_per_sample", self.max_zmssd_per_sample),
            (
                "new_point_max_zmssd_per_sample",
                self.new_point_max_zmssd_per_sample,
            ),
            ("keyframe_distance_ratio", self.keyframe_distance_ratio),
        ])?;
        checks::non_negative(&[
            ("rolling_shutter_readout_s", self.rolling_shutter_readout_s),
            (
                "motion_prior_translation_m",
                self.motion_prior_translation_m,
            ),
            ("motion_prior_rotation_rad", self.motion_prior_rotation_rad),
        ])?;
        if let Some(limit) = self.relocalise_max_sbi_difference {
            checks::positive(&[("relocalise_max_sbi_difference", limit)])?;
        }
        checks::unit_interval(&[
            ("quality_good", self.quality_good),
            ("quality_lost", self.quality_lost),
            ("velocity_decay", self.velocity_decay),
            ("init_min_inlier_share", self.init_min_inlier_share),
            ("keyframe_coverage_ratio", self.keyframe_coverage_ratio),
            (
                "new_point_min_baseline_ratio",
                self.new_point_min_baseline_ratio,
            ),
        ])?;
        if self.quality_lost > self.quality_good {
            return Err(PluginError::config(format!(
                "quality_lost = {} must not exceed quality_good = {}",
                self.quality_lost, self.quality_good
            )));
        }
        if self.fine_points == 0 || self.new_point_cell_px == 0 || self.init_min_trails < 8 {
            return Err(PluginError::config(
                "fine_points and new_point_cell_px must be at least 1, init_min_trails at least 8",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_negative_or_nan_readout_is_refused_by_name() {
        assert!(Options::default().validate().is_ok());
        for readout in [-0.01, f64::NAN, f64::INFINITY] {
            let options = Options {
                rolling_shutter_readout_s: readout,
                ..Options::default()
            };
            let error = options.validate().unwrap_err();
            assert!(
                error.message().starts_with("rolling_shutter_readout_s = "),
                "{}",
                error.message()
            );
        }
    }

    #[test]
    fn a_negative_or_nan_motion_prior_is_refused_by_name() {
        for (key, options) in [
            (
                "motion_prior_translation_m = ",
                Options {
                    motion_prior_translation_m: -0.005,
                    ..Options::default()
                },
            ),
            (
                "motion_prior_rotation_rad = ",
                Options {
                    motion_prior_rotation_rad: f64::NAN,
                    ..Options::default()
                },
            ),
        ] {
            let error = options.validate().unwrap_err();
            assert!(error.message().starts_with(key), "{}", error.message());
        }
        let sigmas = Options {
            motion_prior_translation_m: 0.005,
            motion_prior_rotation_rad: 0.01,
            ..Options::default()
        }
        .motion_prior_sigmas();
        assert_eq!(sigmas.as_slice(), &[0.005, 0.005, 0.005, 0.01, 0.01, 0.01]);
    }
}
