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
pub mod mapper;
pub mod options;
pub mod pose;
pub mod search;
pub mod tracker;
pub mod two_view;

use remar_core::{
    abi::Describe,
    abi_stable::std_types::{RArc, ROption},
    map::{Frame, SceneMap},
    nalgebra::{Isometry3, Point3, Translation3, Vector6},
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackingState},
    Camera, PluginError, Se3,
};

use crate::{
    frame::TrackingFrame,
    init::{Attempt, Initialiser, Step},
    map::{KeyframeData, Map, Measurement, PointData},
    options::{Initialisation, Options},
};
pub use options::Options as PtamOptions;

/// Timings of the tracker's stages over the run, for the benchmark.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// Per tracked frame: pyramid + FAST, coarse, fine, pose (milliseconds).
    pub frames: Vec<[f64; 4]>,
    /// Per keyframe: the local bundle adjustment (milliseconds).
    pub local_ba_ms: Vec<f64>,
    pub global_ba_ms: Vec<f64>,
}

pub struct Ptam {
    options: Options,
    camera: Option<Camera>,
    map: Map,
    initialiser: Initialiser,
    /// Manual initialisation: what the next frame is for.
    pending: Option<SlamCommand>,
    state: TrackingState,
    camera_from_world: Option<Isometry3<f64>>,
    velocity: Vector6<f64>,
    last_keyframe_frame: u64,
    pub relocalisations: usize,
    pub timings: Timings,
}

impl Describe for Ptam {
    const ID: &'static str = "ptam";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["relocalise", "manual-init"];
}

impl Plugin for Ptam {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        options.validate()?;
        Ok(Ptam {
            options,
            camera: None,
            map: Map::default(),
            initialiser: Initialiser::default(),
            pending: None,
            state: TrackingState::Initialising,
            camera_from_world: None,
            velocity: Vector6::zeros(),
            last_keyframe_frame: 0,
            relocalisations: 0,
            timings: Timings::default(),
        })
    }
}

impl Ptam {
    fn camera(&self) -> Result<Camera, PluginError> {
        self.camera
            .ok_or_else(|| PluginError::input("track was called before start"))
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    /// Why the map is not there yet, when it is not.
    pub fn initialisation_status(&self) -> Option<&str> {
        self.initialiser.last_attempt.as_deref()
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
    ) -> Result<TrackOutput, PluginError> {
        let manual = self.options.initialisation == Initialisation::Manual;
        let first_requested = self.pending == Some(SlamCommand::InitialiseFirst);
        if self.initialiser.first.is_none() || first_requested {
            if manual && !first_requested {
                return Ok(self.output(false, false));
            }
            self.pending = None;
            self.initialiser
                .start(frame.index, frame.timestamp, tracking, &frame.image);
            return Ok(self.output(false, false));
        }
        let attempt = if self.pending == Some(SlamCommand::InitialiseSecond) {
            self.pending = None;
            Attempt::Now
        } else if manual {
            Attempt::FollowOnly
        } else {
            Attempt::WhenDisparity
        };
        let step = self
            .initialiser
            .track(camera, &tracking, &self.options, attempt);
        let Step::Ready(ready) = step else {
            verbose(&format!(
                "ptam: frame {}: {}",
                frame.index,
                self.initialiser
                    .last_attempt
                    .as_deref()
                    .unwrap_or("following trails")
            ));
            return Ok(self.output(false, false));
        };
        let (first, pose) = *ready;
        let scale = self.options.init_baseline;
        let second_from_first = Isometry3::from_parts(
            Translation3::from(pose.camera2_from_camera1.translation.vector * scale),
            pose.camera2_from_camera1.rotation,
        );
        let revision = self.map.bump();
        let first_colour = RArc::new(first.image.clone());
        let mut kf0 = KeyframeData {
            id: first.index,
            timestamp: first.timestamp,
            camera_from_world: Isometry3::identity(),
            frame: first.frame,
            image: first_colour,
            revision,
            measurements: Default::default(),
        };
        let mut kf1 = KeyframeData {
            id: frame.index,
            timestamp: frame.timestamp,
            camera_from_world: second_from_first,
            frame: tracking,
            image: RArc::new(frame.image.clone()),
            revision,
            measurements: Default::default(),
        };
        for (trail_index, point_in_first) in &pose.points {
            let trail = &first.trails[*trail_index];
            let index = self.map.points.len();
            let colour = *kf0
                .image
                .get(trail.start.x.round() as u32, trail.start.y.round() as u32)
                .unwrap_or(&[0, 0, 0]);
            self.map.points.push(PointData {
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
        self.map.keyframes.push(kf0);
        self.map.keyframes.push(kf1);
        mapper::bundle_adjust(&mut self.map, camera, None, self.options.ba_iterations * 2);
        mapper::add_new_points(&mut self.map, camera, 1, &self.options);
        mapper::bundle_adjust(&mut self.map, camera, None, self.options.ba_iterations);
        verbose(&format!(
            "ptam: {}",
            self.initialiser.last_attempt.as_deref().unwrap_or("")
        ));
        self.state = TrackingState::Good;
        self.camera_from_world = Some(self.map.keyframes[1].camera_from_world);
        self.velocity = Vector6::zeros();
        self.last_keyframe_frame = frame.index;
        Ok(self.output(true, false))
    }

    fn needs_keyframe(
        &self,
        frame_index: u64,
        camera_from_world: &Isometry3<f64>,
        found: &[(usize, Measurement)],
    ) -> bool {
        if self.state != TrackingState::Good
            || frame_index < self.last_keyframe_frame + self.options.keyframe_min_frames
        {
            return false;
        }
        let mut depths: Vec<f64> = found
            .iter()
            .map(|(p, _)| (camera_from_world * Point3::from(self.map.points[*p].position)).z)
            .filter(|z| *z > 0.0)
            .collect();
        if depths.is_empty() {
            return false;
        }
        depths.sort_by(f64::total_cmp);
        let depth = depths[depths.len() / 2];
        let centre = camera_from_world.inverse().translation.vector;
        let nearest = self
            .map
            .keyframes
            .iter()
            .map(|kf| (kf.centre() - centre).norm())
            .fold(f64::INFINITY, f64::min);
        nearest / depth > self.options.keyframe_distance_ratio
    }

    fn add_keyframe(
        &mut self,
        camera: &Camera,
        frame: &Frame,
        tracking: TrackingFrame,
        camera_from_world: Isometry3<f64>,
        found: &[(usize, Measurement)],
    ) {
        let revision = self.map.bump();
        let index = self.map.keyframes.len();
        self.map.keyframes.push(KeyframeData {
            id: frame.index,
            timestamp: frame.timestamp,
            camera_from_world,
            frame: tracking,
            image: RArc::new(frame.image.clone()),
            revision,
            measurements: found.iter().copied().collect(),
        });
        let first_new = self.map.points.len();
        mapper::add_new_points(&mut self.map, camera, index, &self.options);
        let new_points: Vec<usize> = (first_new..self.map.points.len()).collect();
        let window = mapper::local_window(&self.map, index, self.options.local_ba_neighbours);
        mapper::refind(&mut self.map, camera, &new_points, &window, &self.options);
        let clock = std::time::Instant::now();
        mapper::bundle_adjust(
            &mut self.map,
            camera,
            Some(&window),
            self.options.ba_iterations,
        );
        self.timings
            .local_ba_ms
            .push(clock.elapsed().as_secs_f64() * 1e3);
        // What PTAM's mapper does when idle, which for a small map is most of the time.
        if self.options.global_ba_when_idle {
            let clock = std::time::Instant::now();
            mapper::bundle_adjust(&mut self.map, camera, None, self.options.ba_iterations);
            self.timings
                .global_ba_ms
                .push(clock.elapsed().as_secs_f64() * 1e3);
        }
        let retired = mapper::retire_missed_points(&mut self.map, &self.options);
        self.last_keyframe_frame = frame.index;
        verbose(&format!(
            "ptam: keyframe {} at frame {}: {} new points, {} good, {retired} retired, local BA {:.0} ms, global BA {:.0} ms",
            self.map.keyframes.len(),
            frame.index,
            new_points.len(),
            self.map.good_points(),
            self.timings.local_ba_ms.last().copied().unwrap_or(0.0),
            self.timings.global_ba_ms.last().copied().unwrap_or(0.0)
        ));
    }
}

/// Progress messages go to stderr only when asked for (`REMAR_PTAM_VERBOSE=1`).
fn verbose(message: &str) {
    if std::env::var_os("REMAR_PTAM_VERBOSE").is_some() {
        eprintln!("{message}");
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
        Ok(())
    }

    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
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
        let clock = std::time::Instant::now();
        let tracking = TrackingFrame::new(&frame.image, &self.options.fast_thresholds);
        let pyramid_ms = clock.elapsed().as_secs_f64() * 1e3;
        if self.map.is_empty() {
            return self.initialise(&camera, frame, tracking);
        }
        let previous = self.camera_from_world.unwrap_or_else(Isometry3::identity);
        let lost = self.state == TrackingState::Lost;
        let (prior, radius_scale) = if lost {
            match tracker::relocalisation_prior(&self.map, &camera, &tracking, &self.options) {
                Some(prior) => (prior, 1.5),
                None => return Ok(self.output(false, false)),
            }
        } else {
            (lie::exp(&self.velocity) * previous, 1.0)
        };
        let tracked = tracker::track(
            &self.map,
            &camera,
            &tracking,
            prior,
            radius_scale,
            &self.options,
        );
        let Some(tracked) = tracked.filter(|t| t.quality >= self.options.quality_lost) else {
            if !lost {
                verbose(&format!("ptam: lost at frame {}", frame.index));
            }
            self.state = TrackingState::Lost;
            self.velocity = Vector6::zeros();
            return Ok(self.output(false, false));
        };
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
            self.velocity = tracker::update_velocity(
                &self.velocity,
                &previous,
                &tracked.camera_from_world,
                self.options.velocity_decay,
            );
        }
        for (p, _) in &tracked.found {
            self.map.points[*p].inliers += 1;
        }
        for p in &tracked.missed {
            self.map.points[*p].outliers += 1;
        }
        self.camera_from_world = Some(tracked.camera_from_world);
        let keyframe_added =
            self.needs_keyframe(frame.index, &tracked.camera_from_world, &tracked.found);
        if keyframe_added {
            self.add_keyframe(
                &camera,
                frame,
                tracking,
                tracked.camera_from_world,
                &tracked.found,
            );
        }
        if lost {
            self.relocalisations += 1;
        }
        Ok(self.output(keyframe_added, lost))
    }

    fn command(&mut self, command: SlamCommand) -> Result<(), PluginError> {
        match command {
            SlamCommand::Reset => {
                self.map = Map {
                    revision: self.map.revision + 1,
                    ..Map::default()
                };
                self.initialiser = Initialiser::default();
                self.state = TrackingState::Initialising;
                self.camera_from_world = None;
                self.velocity = Vector6::zeros();
            }
            SlamCommand::InitialiseFirst | SlamCommand::InitialiseSecond => {
                self.pending = Some(command)
            }
            SlamCommand::Finish => {
                if let Some(camera) = self.camera {
                    if self.map.keyframes.len() > 2 {
                        let clock = std::time::Instant::now();
                        mapper::bundle_adjust(
                            &mut self.map,
                            &camera,
                            None,
                            self.options.ba_iterations * 2,
                        );
                        self.timings
                            .global_ba_ms
                            .push(clock.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
        }
        Ok(())
    }

    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        let camera = self.camera()?;
        if self.map.is_empty() {
            return Err(PluginError::input(format!(
                "ptam could not initialise a map: {}",
                self.initialiser
                    .last_attempt
                    .as_deref()
                    .unwrap_or("the camera never moved enough for two views with parallax")
            )));
        }
        Ok(self.map.snapshot(&camera))
    }
}

remar_core::export_plugin!(Slam, Ptam);
