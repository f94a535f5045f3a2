//! SLAM plugin `ptam`: keyframe-based monocular SLAM after Klein & Murray, "Parallel
//! Tracking and Mapping for Small AR Workspaces" (ISMAR 2007). Tracking finds map points by
//! warped patch search on a four-level pyramid and solves the pose robustly; mapping adds
//! keyframes, triangulates new points along epipolar curves and bundle-adjusts. Keyframes
//! keep their colour image for the reconstruction and rendering stages.
pub use remar_core::bundle;
pub mod five_point;
pub mod frame;
pub mod init;
pub mod lie;
pub mod map;
pub mod map_io;
pub mod mapper;
pub mod mapping;
pub mod motion_model;
pub mod options;
pub mod pose;
pub mod search;
pub mod tracker;
pub mod two_view;

use remar_core::{
    abi::Describe,
    abi_stable::std_types::{RArc, ROption},
    features::sbi,
    image::{GrayImage, RgbImage},
    map::{Frame, SceneMap},
    nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion},
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackedFeature, TrackingState},
    rolling_shutter::{Rectifier, SourceMap},
    Camera, PluginError, Se3,
};

use crate::{
    frame::TrackingFrame,
    init::{Attempt, Initialiser, Step},
    map::{KeyframeData, Map, Measurement, PointData},
    mapping::{lock, BaTimings, Mapping, SharedMap},
    motion_model::MotionModel,
    options::{Initialisation, Options},
};
pub use options::Options as PtamOptions;

/// Timings of the tracker's stages over the run, for the benchmark.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// Per tracked frame: pyramid + FAST, coarse, fine, pose (milliseconds).
    pub frames: Vec<[f64; 4]>,
    pub bundle_adjustment: BaTimings,
    /// Frames that wanted a keyframe while the mapping thread's queue was full.
    pub keyframes_deferred: usize,
    /// The longest the mapping thread's queue grew.
    pub max_queue: usize,
}

/// Keyframes the tracker may have waiting for the mapping thread (PTAM's limit).
const MAX_QUEUED_KEYFRAMES: usize = 3;

pub struct Ptam {
    options: Options,
    camera: Option<Camera>,
    /// Made by `start` where the options give a rolling-shutter readout.
    rectifier: Option<Rectifier>,
    map: SharedMap,
    /// Made by `start`, with the camera.
    mapping: Option<Mapping>,
    initialiser: Initialiser,
    /// Manual initialisation: what the next frame is for.
    pending: Option<SlamCommand>,
    /// Whether the second view was asked for since the first one was taken.
    second_asked: bool,
    /// The map points the last frame tracked found (`tracked_features`).
    last_features: Vec<TrackedFeature>,
    state: TrackingState,
    camera_from_world: Option<Isometry3<f64>>,
    /// The sequence time of `camera_from_world`, s.
    tracked_at: f64,
    motion: MotionModel,
    /// The last frame's small blurry image and its size, for the rotation estimator.
    last_sbi: Option<(Vec<f32>, (u32, u32))>,
    /// The tracker's templates, kept between frames.
    templates: tracker::Templates,
    last_keyframe_frame: u64,
    /// The most points found in a frame since the last keyframe, for the coverage rule.
    peak_found: usize,
    pub relocalisations: usize,
    timings: Timings,
}

impl Describe for Ptam {
    const ID: &'static str = "ptam";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] =
        &["relocalise", "manual-init", "map-save", "tracked-features"];
}

impl Plugin for Ptam {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        options.validate()?;
        let motion = MotionModel::new(options.velocity_decay);
        Ok(Ptam {
            options,
            camera: None,
            rectifier: None,
            map: SharedMap::default(),
            mapping: None,
            initialiser: Initialiser::default(),
            pending: None,
            second_asked: false,
            last_features: Vec::new(),
            state: TrackingState::Initialising,
            camera_from_world: None,
            tracked_at: 0.0,
            motion,
            last_sbi: None,
            templates: tracker::Templates::default(),
            last_keyframe_frame: 0,
            peak_found: 0,
            relocalisations: 0,
            timings: Timings::default(),
        })
    }
}

impl Ptam {
    /// Where a global shutter's pixels lie in `frame` (whose grey image is `gray`), where the
    /// options give a readout and the camera is tracked or initialising. The turn rate is the
    /// rotation estimator's measurement of this very turn, from the last frame's small blurry
    /// image to this raw one's; without the estimator, the motion model's (which lags the
    /// turn: on fr1_rpy, over ten start frames, its rotation error was 1.72° on average
    /// against 1.44°).
    fn rectification(&self, camera: &Camera, frame: &Frame, gray: &GrayImage) -> Option<SourceMap> {
        let rectifier = self.rectifier.as_ref()?;
        // While initialising, the trails follow consecutive frames, which the last small
        // blurry image is; once lost, nothing says how the camera turns.
        let initialising = lock(&self.map).is_empty();
        if self.state == TrackingState::Lost || (!initialising && self.camera_from_world.is_none())
        {
            return None;
        }
        let measured = self
            .last_sbi
            .as_ref()
            .filter(|_| self.options.rotation_estimator)
            .and_then(|(last, size)| {
                let (sbi, sbi_size) = sbi::small_blurry_image(gray);
                (sbi_size == *size && sbi.len() == last.len())
                    .then(|| sbi::rotation(camera, last, &sbi, *size))
            });
        let turn_rate = match (measured, self.motion.frame_interval()) {
            (Some(turn), Some(interval)) => {
                let steps = if initialising {
                    1.0
                } else {
                    self.motion.steps(self.tracked_at, frame.timestamp)
                };
                turn.scaled_axis() / (steps * interval)
            }
            _ => self.motion.angular_velocity()?,
        };
        rectifier.source_map(frame.image.width(), frame.image.height(), &turn_rate)
    }

    fn camera(&self) -> Result<Camera, PluginError> {
        self.camera
            .ok_or_else(|| PluginError::input("track was called before start"))
    }

    /// The map, locked: while the guard lives the mapping thread waits.
    pub fn map(&self) -> std::sync::MutexGuard<'_, Map> {
        lock(&self.map)
    }

    fn mapping(&self) -> Result<&Mapping, PluginError> {
        self.mapping
            .as_ref()
            .ok_or_else(|| PluginError::input("track was called before start"))
    }

    /// A new, empty map (or `map`) and mapping for it; the old mapping thread finishes its
    /// queue into the old map first.
    fn replace_map(&mut self, map: Map) -> Result<(), PluginError> {
        let camera = self.camera()?;
        self.mapping = None;
        // Point ids restart with the map: no template may carry over.
        self.templates = tracker::Templates::default();
        self.map = std::sync::Arc::new(std::sync::Mutex::new(map));
        self.mapping = Some(Mapping::new(
            self.map.clone(),
            camera,
            self.options.clone(),
        )?);
        Ok(())
    }

    /// The tracker's stage times and the mapping's bundle-adjustment times so far.
    pub fn timings(&self) -> Timings {
        let mut timings = self.timings.clone();
        if let Some(mapping) = &self.mapping {
            timings.bundle_adjustment = mapping.timings();
        }
        timings
    }

    /// Why the map is not there yet, when it is not.
    pub fn initialisation_status(&self) -> Option<&str> {
        self.initialiser.last_attempt.as_deref()
    }

    /// Why there is no map yet, for the errors that say so.
    fn why_no_map(&self) -> String {
        let manual = self.options.initialisation == Initialisation::Manual;
        let first_view = self.initialiser.first.is_some();
        match (manual, first_view, self.initialisation_status()) {
            (true, false, None) => {
                "initialisation = \"manual\" and no initialise-first command came".into()
            }
            // The trails from the first view died: the user has to start again.
            (true, false, Some(why)) => format!(
                "{why}, and initialisation = \"manual\" waits for another initialise-first command"
            ),
            (true, true, _) if !self.second_asked => {
                "initialisation = \"manual\" and no initialise-second command came after the first view".into()
            }
            (_, _, Some(why)) => why.into(),
            (_, _, None) => "the camera never moved enough for two views with parallax".into(),
        }
    }

    fn output(&self, keyframe_added: bool, relocalised: bool) -> TrackOutput {
        TrackOutput {
            state: self.state,
            world_from_camera: match (self.state.is_tracked(), self.camera_from_world) {
                (true, Some(pose)) => ROption::RSome(Se3::from_isometry(&pose.inverse())),
                _ => ROption::RNone,
            },
            keyframe_added,
            relocalised,
        }
    }

    fn initialise(
        &mut self,
        camera: &Camera,
        frame: &Frame,
        tracking: TrackingFrame,
        turned: Option<UnitQuaternion<f64>>,
        rectification: Option<&SourceMap>,
    ) -> Result<TrackOutput, PluginError> {
        let colour = || {
            rectification
                .and_then(|map| map.rgb(&frame.image))
                .unwrap_or_else(|| frame.image.clone())
        };
        let manual = self.options.initialisation == Initialisation::Manual;
        let first_requested = self.pending == Some(SlamCommand::InitialiseFirst);
        if self.initialiser.first.is_none() || first_requested {
            if manual && !first_requested {
                return Ok(self.output(false, false));
            }
            self.pending = None;
            self.second_asked = false;
            self.initialiser.start(
                frame.index,
                frame.timestamp,
                tracking,
                colour(),
                rectification.is_some(),
            );
            return Ok(self.output(false, false));
        }
        // A sequence's first frame has no turn measured for it: it is made a global
        // shutter's at the next frame's turn, before any trail follows it, so that both
        // views of the pair are.
        if let (Some(map), Some(first)) = (rectification, self.initialiser.first.as_ref()) {
            if !first.rectified && !first.followed {
                let (index, timestamp) = (first.index, first.timestamp);
                let rectified = map.gray(&first.image.to_gray()).zip(map.rgb(&first.image));
                if let Some((gray, colour)) = rectified {
                    let view = TrackingFrame::from_gray(gray, &self.options.fast_thresholds);
                    self.initialiser.start(index, timestamp, view, colour, true);
                }
            }
        }
        let attempt = if self.pending == Some(SlamCommand::InitialiseSecond) {
            self.pending = None;
            self.second_asked = true;
            Attempt::Now
        } else if manual {
            Attempt::FollowOnly
        } else {
            Attempt::WhenDisparity
        };
        let step = self
            .initialiser
            .track(camera, &tracking, &self.options, attempt, turned);
        let Step::Ready(ready) = step else {
            verbose(|| {
                format!(
                    "ptam: frame {}: {}",
                    frame.index,
                    self.initialiser
                        .last_attempt
                        .as_deref()
                        .unwrap_or("following trails")
                )
            });
            return Ok(self.output(false, false));
        };
        let (first, pose) = *ready;
        let shared = self.map.clone();
        let mut map = lock(&shared);
        let scale = self.options.init_baseline;
        let second_from_first = Isometry3::from_parts(
            Translation3::from(pose.camera2_from_camera1.translation.vector * scale),
            pose.camera2_from_camera1.rotation,
        );
        let revision = map.bump();
        let first_colour = RArc::new(first.image.clone());
        let mut kf0 = KeyframeData {
            id: first.index,
            timestamp: first.timestamp,
            camera_from_world: Isometry3::identity(),
            frame: std::sync::Arc::new(first.frame),
            image: first_colour,
            revision,
            measurements: Default::default(),
        };
        let mut kf1 = KeyframeData {
            id: frame.index,
            timestamp: frame.timestamp,
            camera_from_world: second_from_first,
            frame: std::sync::Arc::new(tracking),
            image: RArc::new(colour()),
            revision,
            measurements: Default::default(),
        };
        for (trail_index, point_in_first) in &pose.points {
            let trail = &first.trails[*trail_index];
            let index = map.points.len();
            let colour = *kf0
                .image
                .get(trail.start.x.round() as u32, trail.start.y.round() as u32)
                .unwrap_or(&[0, 0, 0]);
            map.points.push(PointData {
                id: index as u64,
                position: point_in_first.coords * scale,
                source: 0,
                source_level: 0,
                source_pixel: trail.start,
                colour,
                inliers: 0,
                outliers: 0,
                created_at: frame.timestamp,
                revision,
                bad: false,
            });
            kf0.measurements.insert(
                index,
                Measurement {
                    pixel: trail.start,
                    level: 0,
                },
            );
            kf1.measurements.insert(
                index,
                Measurement {
                    pixel: trail.current,
                    level: 0,
                },
            );
        }
        map.keyframes.push(kf0);
        map.keyframes.push(kf1);
        mapper::bundle_adjust(&mut map, camera, None, self.options.ba_iterations * 2);
        mapper::add_new_points(&mut map, camera, 1, &self.options);
        mapper::bundle_adjust(&mut map, camera, None, self.options.ba_iterations);
        verbose(|| {
            format!(
                "ptam: {}",
                self.initialiser.last_attempt.as_deref().unwrap_or("")
            )
        });
        // This frame's features are those of the second view.
        self.last_features = features(&map, map.keyframes[1].measurements.iter());
        self.state = TrackingState::Good;
        self.camera_from_world = Some(map.keyframes[1].camera_from_world);
        self.tracked_at = frame.timestamp;
        self.motion.stop();
        self.last_keyframe_frame = frame.index;
        Ok(self.output(true, false))
    }

    fn needs_keyframe(
        &self,
        map: &Map,
        frame_index: u64,
        camera_from_world: &Isometry3<f64>,
        found: &[(usize, Measurement)],
    ) -> bool {
        let since = frame_index.saturating_sub(self.last_keyframe_frame);
        if self.state.is_tracked()
            && since >= self.options.keyframe_coverage_min_frames
            && (found.len() as f64) < self.options.keyframe_coverage_ratio * self.peak_found as f64
        {
            return true;
        }
        if self.state != TrackingState::Good || since < self.options.keyframe_min_frames {
            return false;
        }
        let mut depths: Vec<f64> = found
            .iter()
            .map(|(p, _)| (camera_from_world * Point3::from(map.points[*p].position)).z)
            .filter(|z| *z > 0.0)
            .collect();
        if depths.is_empty() {
            return false;
        }
        depths.sort_by(f64::total_cmp);
        let depth = depths[depths.len() / 2];
        let centre = camera_from_world.inverse().translation.vector;
        let nearest = map
            .keyframes
            .iter()
            .map(|kf| (kf.centre() - centre).norm())
            .fold(f64::INFINITY, f64::min);
        nearest / depth > self.options.keyframe_distance_ratio
    }

    /// The frame becomes a keyframe: inserted now in step, queued for the mapping thread
    /// otherwise (its id and revision are set when it joins the map).
    fn add_keyframe(
        &mut self,
        frame: &Frame,
        image: RgbImage,
        tracking: TrackingFrame,
        camera_from_world: Isometry3<f64>,
        found: &[(usize, Measurement)],
    ) -> Result<(), PluginError> {
        self.mapping()?.add(KeyframeData {
            id: frame.index,
            timestamp: frame.timestamp,
            camera_from_world,
            frame: std::sync::Arc::new(tracking),
            image: RArc::new(image),
            revision: 0,
            measurements: found.iter().copied().collect(),
        })?;
        self.last_keyframe_frame = frame.index;
        self.peak_found = 0;
        Ok(())
    }
}

/// Progress messages go to stderr only when asked for (`REMAR_PTAM_VERBOSE=1`); the
/// message is made only then, as some are per frame.
pub(crate) fn verbose(message: impl FnOnce() -> String) {
    if std::env::var_os("REMAR_PTAM_VERBOSE").is_some() {
        eprintln!("{}", message());
    }
}

impl SlamBackend for Ptam {
    fn start(&mut self, camera: &Camera) -> Result<(), PluginError> {
        camera
            .validate()
            .map_err(|e| PluginError::input(e.to_string()))?;
        if camera.width < 64 || camera.height < 48 {
            return Err(PluginError::input(format!(
                "image size {}×{} is too small for a four-level pyramid (at least 64×48)",
                camera.width, camera.height
            )));
        }
        self.camera = Some(*camera);
        let readout = self.options.rolling_shutter_readout_s;
        self.rectifier = (readout > 0.0).then(|| Rectifier::new(camera, readout));
        let map = std::mem::take(&mut *lock(&self.map));
        self.replace_map(map)
    }

    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        self.last_features.clear();
        let camera = self.camera()?;
        if frame.image.width() != camera.width || frame.image.height() != camera.height {
            return Err(PluginError::input(format!(
                "frame {}: image is {}×{}, the camera {}×{}",
                frame.index,
                frame.image.width(),
                frame.image.height(),
                camera.width,
                camera.height
            )));
        }
        self.motion.frame_at(frame.timestamp);
        let clock = std::time::Instant::now();
        // Under a rolling shutter the frame is first made a global shutter's (the colour
        // only where it becomes a keyframe).
        let gray = frame.image.to_gray();
        let rectification = self.rectification(&camera, frame, &gray);
        let gray = match &rectification {
            Some(map) => map.gray(&gray).unwrap_or(gray),
            None => gray,
        };
        let tracking = TrackingFrame::from_gray(gray, &self.options.fast_thresholds);
        let pyramid_ms = clock.elapsed().as_secs_f64() * 1e3;
        let last_sbi = self
            .last_sbi
            .replace((tracking.sbi.clone(), tracking.sbi_size));
        // The rotation estimator: the turn from the last frame to this one by aligning
        // their small blurred images (not needed while lost).
        let rotation_estimator = self.options.rotation_estimator;
        let turned = |tracking: &TrackingFrame| {
            last_sbi
                .as_ref()
                .filter(|(sbi, size)| {
                    rotation_estimator
                        && *size == tracking.sbi_size
                        && sbi.len() == tracking.sbi.len()
                })
                .map(|(sbi, size)| sbi::rotation(&camera, sbi, &tracking.sbi, *size))
        };
        let shared = self.map.clone();
        let mut map = lock(&shared);
        if map.is_empty() {
            drop(map);
            let turn = turned(&tracking);
            return self.initialise(&camera, frame, tracking, turn, rectification.as_ref());
        }
        let previous = self.camera_from_world.unwrap_or_else(Isometry3::identity);
        let lost = self.state == TrackingState::Lost;
        let steps = self.motion.steps(self.tracked_at, frame.timestamp);
        let (priors, radius_scale) = if lost {
            match tracker::relocalisation_prior(&map, &camera, &tracking, &self.options) {
                Some(prior) => (vec![prior], 1.5),
                None => return Ok(self.output(false, false)),
            }
        } else {
            let moved = match turned(&tracking) {
                Some(rotation) => self.motion.predict_turned(&previous, steps, &rotation),
                None => self.motion.predict(&previous, steps),
            };
            // Across dropped frames or a gap the speed may have changed. As DSO tries
            // several motions, the predicted one competes with a camera that stopped; the
            // better tracked wins, the predicted one on a tie.
            if steps > 1.0 {
                (vec![moved, previous], 1.0)
            } else {
                (vec![moved], 1.0)
            }
        };
        let mut tracked: Option<tracker::Tracked> = None;
        for prior in priors {
            let attempt = tracker::track(
                &map,
                &mut self.templates,
                &camera,
                &tracking,
                prior,
                radius_scale,
                (!lost).then_some(steps),
                &self.options,
            );
            if let Some(attempt) = attempt {
                if tracked
                    .as_ref()
                    .is_none_or(|best| attempt.quality > best.quality)
                {
                    tracked = Some(attempt);
                }
            }
        }
        let Some(tracked) = tracked.filter(|t| t.quality >= self.options.quality_lost) else {
            if !lost {
                verbose(|| format!("ptam: lost at frame {}", frame.index));
            }
            self.state = TrackingState::Lost;
            self.motion.stop();
            return Ok(self.output(false, false));
        };
        if lost {
            verbose(|| {
                format!(
                    "ptam: frame {}: relocalisation tracked with quality {:.2}",
                    frame.index, tracked.quality
                )
            });
        }
        if lost && tracked.quality < self.options.quality_good {
            // A relocalisation must be convincing before tracking resumes.
            return Ok(self.output(false, false));
        }
        self.timings.frames.push([
            pyramid_ms,
            tracked.timings_ms[0],
            tracked.timings_ms[1],
            tracked.timings_ms[2],
        ]);
        self.state = if tracked.quality >= self.options.quality_good {
            TrackingState::Good
        } else {
            TrackingState::Poor
        };
        if !lost {
            self.motion
                .update(&previous, &tracked.camera_from_world, steps);
        }
        self.last_features = features(&map, tracked.found.iter().map(|(p, m)| (p, m)));
        map.count_searches(tracked.found.iter().map(|(p, _)| *p), &tracked.missed);
        let retired = if self.options.retire_each_frame {
            map.retire_condemned(
                tracked.missed.iter().copied(),
                self.options.retire_min_outliers,
            )
        } else {
            0
        };
        self.camera_from_world = Some(tracked.camera_from_world);
        self.tracked_at = frame.timestamp;
        self.peak_found = self.peak_found.max(tracked.found.len());
        let wanted = self.needs_keyframe(
            &map,
            frame.index,
            &tracked.camera_from_world,
            &tracked.found,
        );
        verbose(|| {
            format!(
                "ptam: frame {}: quality {:.2}, {} found, {} missed ({retired} retired), {} good points in the map{}",
                frame.index,
                tracked.quality,
                tracked.found.len(),
                tracked.missed.len(),
                map.good_points(),
                if wanted { ", wants a keyframe" } else { "" }
            )
        });
        drop(map);
        let queued = self.mapping()?.queued();
        self.timings.max_queue = self.timings.max_queue.max(queued);
        let keyframe_added = wanted && queued < MAX_QUEUED_KEYFRAMES;
        if wanted && !keyframe_added {
            self.timings.keyframes_deferred += 1;
        }
        if keyframe_added {
            let image = rectification
                .and_then(|map| map.rgb(&frame.image))
                .unwrap_or_else(|| frame.image.clone());
            self.add_keyframe(
                frame,
                image,
                tracking,
                tracked.camera_from_world,
                &tracked.found,
            )?;
        }
        if lost {
            self.relocalisations += 1;
        }
        Ok(self.output(keyframe_added, lost))
    }

    fn command(&mut self, command: SlamCommand) -> Result<(), PluginError> {
        match command {
            SlamCommand::Reset => {
                let revision = lock(&self.map).revision + 1;
                self.replace_map(Map {
                    revision,
                    ..Map::default()
                })?;
                self.initialiser = Initialiser::default();
                self.state = TrackingState::Initialising;
                self.camera_from_world = None;
                self.motion.stop();
            }
            SlamCommand::InitialiseFirst | SlamCommand::InitialiseSecond => {
                self.pending = Some(command)
            }
            SlamCommand::Finish => {
                let mapping = self.mapping()?;
                mapping.drain()?;
                if lock(&self.map).keyframes.len() > 2 {
                    mapping.global_bundle_adjust(self.options.ba_iterations * 2);
                }
            }
        }
        Ok(())
    }

    fn save_map(&mut self, dir: &str) -> Result<(), PluginError> {
        let camera = self.camera()?;
        self.mapping()?.drain()?;
        let map = lock(&self.map);
        if map.is_empty() {
            return Err(PluginError::input(format!(
                "there is no map to save yet: {}",
                self.why_no_map()
            )));
        }
        map_io::save(std::path::Path::new(dir), &camera, &map)
    }

    /// Replaces the map with a saved one; the next frames relocalise into it.
    fn load_map(&mut self, dir: &str) -> Result<(), PluginError> {
        let camera = self.camera()?;
        let mut map = map_io::load(
            std::path::Path::new(dir),
            &camera,
            &self.options.fast_thresholds,
        )?;
        map.revision = map.revision.max(lock(&self.map).revision) + 1;
        self.replace_map(map)?;
        self.initialiser = Initialiser::default();
        self.pending = None;
        self.state = TrackingState::Lost;
        self.camera_from_world = None;
        self.motion.stop();
        self.last_keyframe_frame = 0;
        Ok(())
    }

    fn tracked_features(&self) -> Vec<TrackedFeature> {
        self.last_features.clone()
    }

    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        let camera = self.camera()?;
        let map = lock(&self.map);
        if map.is_empty() {
            return Err(PluginError::input(format!(
                "ptam could not initialise a map: {}",
                self.why_no_map()
            )));
        }
        Ok(map.snapshot(&camera))
    }
}

/// Measurements (point index, where) as the features `tracked_features` gives.
fn features<'a>(
    map: &Map,
    found: impl Iterator<Item = (&'a usize, &'a Measurement)>,
) -> Vec<TrackedFeature> {
    found
        .map(|(p, m)| TrackedFeature {
            pixel: [m.pixel.x as f32, m.pixel.y as f32],
            level: m.level as u8,
            point_id: map.points[*p].id,
        })
        .collect()
}

remar_core::export_plugin!(Slam, Ptam);
