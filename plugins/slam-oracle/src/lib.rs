//! SLAM plugin `oracle`: the upper bound every real SLAM system is compared against, and
//! the way to test the later stages on real data. It replays the dataset's ground-truth
//! poses, takes a keyframe whenever the camera has moved far enough from all keyframes, and
//! maps points with those poses: from depth where the dataset has it, each point observed
//! by every keyframe whose depth agrees; otherwise by triangulating FAST corners matched
//! along epipolar curves, each point then searched for in every other keyframe.
use remar_core::{
    abi::Describe,
    abi_stable::std_types::{RArc, ROption},
    error::checks,
    features::{
        epipolar::{self, EpipolarOptions},
        fast,
        patch::Patch,
        triangulate,
    },
    image::{DepthImage, GrayImage},
    map::{Frame, Keyframe, MapPoint, Observation, SceneMap},
    nalgebra::{Isometry3, Point2, Point3},
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackingState},
    Camera, PluginError, Se3,
};
use serde::{Deserialize, Serialize};

/// The `[slam.oracle]` table.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// A new keyframe once the camera is this far (map units) from every keyframe…
    pub keyframe_translation_m: f64,
    /// …or turned this far (degrees) from every keyframe.
    pub keyframe_rotation_deg: f64,
    /// Depth datasets: one candidate point per this many pixels in x and y.
    pub depth_step_px: u32,
    /// Depth datasets: a keyframe observes a point when its depth agrees within this share.
    pub depth_tolerance: f64,
    /// Points only where the image gradient reaches this (grey levels per pixel).
    pub min_gradient: f64,
    /// Triangulation: FAST threshold (grey levels).
    pub fast_threshold: u8,
    /// Triangulation: at most this many corners per 16×16 cell.
    pub corners_per_cell: usize,
    /// Triangulation: smallest angle between the two rays (degrees).
    pub min_parallax_deg: f64,
    /// Largest reprojection error of an accepted observation (pixels).
    pub max_reprojection_px: f64,
    /// Triangulation: depth range searched along the epipolar curve (map units).
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Triangulation: how many earlier keyframes a new one is matched against.
    pub match_neighbours: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            keyframe_translation_m: 0.04,
            keyframe_rotation_deg: 5.0,
            depth_step_px: 4,
            depth_tolerance: 0.01,
            min_gradient: 8.0,
            fast_threshold: 15,
            corners_per_cell: 2,
            min_parallax_deg: 1.0,
            max_reprojection_px: 2.0,
            min_depth_m: 0.2,
            max_depth_m: 8.0,
            match_neighbours: 4,
        }
    }
}

struct Stored {
    keyframe: Keyframe,
    gray: GrayImage,
    depth: Option<DepthImage>,
    camera_from_world: Isometry3<f64>,
}

pub struct Oracle {
    options: Options,
    camera: Option<Camera>,
    keyframes: Vec<Stored>,
    points: Vec<MapPoint>,
    revision: u64,
    frames_with_ground_truth: usize,
    frames: usize,
    first_pose: Option<Isometry3<f64>>,
    max_translation: f64,
    max_rotation_deg: f64,
    has_depth: bool,
}

impl Describe for Oracle {
    const ID: &'static str = "oracle";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["ground-truth"];
}

impl Plugin for Oracle {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        checks::positive(&[
            ("keyframe_translation_m", options.keyframe_translation_m),
            ("keyframe_rotation_deg", options.keyframe_rotation_deg),
            ("depth_tolerance", options.depth_tolerance),
            ("max_reprojection_px", options.max_reprojection_px),
            ("min_depth_m", options.min_depth_m),
        ])?;
        if options.max_depth_m <= options.min_depth_m {
            return Err(PluginError::config(format!(
                "max_depth_m = {} must exceed min_depth_m = {}",
                options.max_depth_m, options.min_depth_m
            )));
        }
        if options.depth_step_px == 0 {
            return Err(PluginError::config("depth_step_px must be at least 1"));
        }
        Ok(Oracle {
            options,
            camera: None,
            keyframes: Vec::new(),
            points: Vec::new(),
            revision: 0,
            frames_with_ground_truth: 0,
            frames: 0,
            first_pose: None,
            max_translation: 0.0,
            max_rotation_deg: 0.0,
            has_depth: false,
        })
    }
}

fn gradient(image: &GrayImage, x: u32, y: u32) -> f64 {
    if x == 0 || y == 0 || x + 1 >= image.width() || y + 1 >= image.height() {
        return 0.0;
    }
    let at = |x: u32, y: u32| f64::from(*image.get(x, y).unwrap_or(&0));
    let gx = (at(x + 1, y) - at(x - 1, y)) / 2.0;
    let gy = (at(x, y + 1) - at(x, y - 1)) / 2.0;
    (gx * gx + gy * gy).sqrt()
}

const PATCH: usize = 8;

impl Oracle {
    fn camera(&self) -> Result<Camera, PluginError> {
        self.camera
            .ok_or_else(|| PluginError::input("track was called before start"))
    }

    fn needs_keyframe(&self, world_from_camera: &Isometry3<f64>) -> bool {
        self.keyframes.iter().all(|k| {
            let world_from_keyframe = k.camera_from_world.inverse();
            let translation = (world_from_keyframe.translation.vector
                - world_from_camera.translation.vector)
                .norm();
            let rotation = world_from_keyframe
                .rotation
                .angle_to(&world_from_camera.rotation)
                .to_degrees();
            translation > self.options.keyframe_translation_m
                || rotation > self.options.keyframe_rotation_deg
        })
    }

    /// Where `keyframe` sees `point`, if it projects inside its image with room for a patch.
    fn predict(
        camera: &Camera,
        stored: &Stored,
        position: &[f64; 3],
    ) -> Option<(Point2<f64>, f64)> {
        let in_camera = stored.camera_from_world * Point3::from(*position);
        let pixel = camera.project(&in_camera.coords)?;
        let margin = PATCH as f64;
        let inside = pixel.x >= margin
            && pixel.y >= margin
            && pixel.x < f64::from(camera.width) - margin
            && pixel.y < f64::from(camera.height) - margin;
        inside.then_some((pixel, in_camera.z))
    }

    /// Depth datasets: does the keyframe's depth agree with the point there?
    fn depth_agrees(&self, stored: &Stored, pixel: Point2<f64>, z: f64) -> bool {
        let Some(depth) = &stored.depth else {
            return false;
        };
        let Some(&measured) = depth.get(pixel.x.round() as u32, pixel.y.round() as u32) else {
            return false;
        };
        measured > 0.0
            && (f64::from(measured) - z).abs() <= self.options.depth_tolerance * z + 0.002
    }

    /// Triangulation datasets: find the point in a keyframe by patch search near its
    /// prediction, with the patch of the keyframe that made it.
    fn find_by_patch(
        &self,
        point: &MapPoint,
        stored: &Stored,
        predicted: Point2<f64>,
    ) -> Option<Point2<f64>> {
        let first = point.observations.first()?;
        let source = self
            .keyframes
            .iter()
            .find(|k| k.keyframe.id == first.keyframe_id)?;
        let reference = Patch::sample(&source.gray, first.pixel[0], first.pixel[1], PATCH)?;
        let (found, score) = epipolar::refine(&reference, &stored.gray, predicted, PATCH)?;
        let per_sample = score / (PATCH * PATCH) as f64;
        (per_sample < EpipolarOptions::default().max_score_per_sample
            && (found - predicted).norm() <= self.options.max_reprojection_px)
            .then_some(found)
    }

    fn add_keyframe(
        &mut self,
        frame: &Frame,
        world_from_camera: Isometry3<f64>,
    ) -> Result<(), PluginError> {
        let camera = self.camera()?;
        self.revision += 1;
        let keyframe = Keyframe {
            id: frame.index,
            timestamp: frame.timestamp,
            world_from_camera: Se3::from_isometry(&world_from_camera),
            camera,
            image: RArc::new(frame.image.clone()),
            revision: self.revision,
        };
        let stored = Stored {
            keyframe,
            gray: frame.image.to_gray(),
            depth: frame.depth.clone().into_option(),
            camera_from_world: world_from_camera.inverse(),
        };
        let revision = self.revision;
        let keyframe_id = stored.keyframe.id;

        // Existing points seen by the new keyframe.
        let mut occupied = std::collections::HashSet::new();
        let cell = self.options.depth_step_px.max(4);
        for i in 0..self.points.len() {
            let Some((pixel, z)) = Self::predict(&camera, &stored, &self.points[i].position) else {
                continue;
            };
            let found = if stored.depth.is_some() {
                self.depth_agrees(&stored, pixel, z).then_some(pixel)
            } else {
                self.find_by_patch(&self.points[i], &stored, pixel)
            };
            let point = &mut self.points[i];
            match found {
                Some(p) => {
                    point.observations.push(Observation {
                        keyframe_id,
                        pixel: [p.x, p.y],
                    });
                    point.inliers += 1;
                    point.revision = revision;
                    occupied.insert((p.x as u32 / cell, p.y as u32 / cell));
                }
                None => point.outliers += 1,
            }
        }
        self.keyframes.push(stored);
        if frame.depth.is_some() {
            self.map_from_depth(&camera, &occupied, frame.timestamp)?;
        } else {
            self.map_by_triangulation(&camera, &occupied, frame.timestamp);
        }
        Ok(())
    }

    fn map_from_depth(
        &mut self,
        camera: &Camera,
        occupied: &std::collections::HashSet<(u32, u32)>,
        time: f64,
    ) -> Result<(), PluginError> {
        let Some(newest) = self.keyframes.last() else {
            return Ok(());
        };
        let depth = newest
            .depth
            .as_ref()
            .ok_or_else(|| PluginError::input("a depth frame without depth"))?;
        let step = self.options.depth_step_px;
        let cell = step.max(4);
        let world_from_camera = newest.camera_from_world.inverse();
        let mut new_points = Vec::new();
        for y in (step / 2..camera.height).step_by(step as usize) {
            for x in (step / 2..camera.width).step_by(step as usize) {
                if occupied.contains(&(x / cell, y / cell))
                    || gradient(&newest.gray, x, y) < self.options.min_gradient
                {
                    continue;
                }
                let Some(&z) = depth.get(x, y) else { continue };
                if z <= 0.0 {
                    continue;
                }
                let Some(ray) = camera.unproject(&Point2::new(f64::from(x), f64::from(y))) else {
                    continue;
                };
                let position = world_from_camera * Point3::from(ray * f64::from(z));
                let colour = *newest.keyframe.image.get(x, y).unwrap_or(&[0, 0, 0]);
                new_points.push((position, colour, Point2::new(f64::from(x), f64::from(y))));
            }
        }
        let newest_id = newest.keyframe.id;
        for (position, colour, pixel) in new_points {
            let position: [f64; 3] = position.coords.into();
            let mut observations = Vec::new();
            for stored in &self.keyframes {
                if stored.keyframe.id == newest_id {
                    observations.push(Observation {
                        keyframe_id: newest_id,
                        pixel: [pixel.x, pixel.y],
                    });
                    continue;
                }
                if let Some((p, z)) = Self::predict(camera, stored, &position) {
                    if self.depth_agrees(stored, p, z) {
                        observations.push(Observation {
                            keyframe_id: stored.keyframe.id,
                            pixel: [p.x, p.y],
                        });
                    }
                }
            }
            observations.sort_by_key(|o| o.keyframe_id);
            self.push_point(position, colour, observations, time);
        }
        Ok(())
    }

    fn map_by_triangulation(
        &mut self,
        camera: &Camera,
        occupied: &std::collections::HashSet<(u32, u32)>,
        time: f64,
    ) {
        let Some(newest) = self.keyframes.last() else {
            return;
        };
        let corners = fast::detect(&newest.gray, self.options.fast_threshold);
        let corners = fast::spread(
            &corners,
            camera.width,
            camera.height,
            16,
            self.options.corners_per_cell,
        );
        let cell = self.options.depth_step_px.max(4);
        let search = EpipolarOptions {
            min_depth: self.options.min_depth_m,
            max_depth: self.options.max_depth_m,
            patch_size: PATCH,
            ..Default::default()
        };
        let newest_index = self.keyframes.len() - 1;
        let mut made = Vec::new();
        for corner in corners {
            if occupied.contains(&(corner.x / cell, corner.y / cell))
                || gradient(&newest.gray, corner.x, corner.y) < self.options.min_gradient
            {
                continue;
            }
            let source_pixel = Point2::new(f64::from(corner.x), f64::from(corner.y));
            let world_from_source = newest.camera_from_world.inverse();
            let Some(ray_source) = camera.unproject(&source_pixel) else {
                continue;
            };
            for other_index in (0..newest_index).rev().take(self.options.match_neighbours) {
                let other = &self.keyframes[other_index];
                let target_from_source = other.camera_from_world * world_from_source;
                let Some(found) = epipolar::search(
                    &newest.gray,
                    camera,
                    source_pixel,
                    &other.gray,
                    camera,
                    &target_from_source,
                    &search,
                ) else {
                    continue;
                };
                let Some(ray_other) = camera.unproject(&found.pixel) else {
                    continue;
                };
                let world_from_other = other.camera_from_world.inverse();
                let centre_source = Point3::from(world_from_source.translation.vector);
                let centre_other = Point3::from(world_from_other.translation.vector);
                let Some(t) = triangulate::midpoint(
                    &centre_source,
                    &(world_from_source.rotation * ray_source),
                    &centre_other,
                    &(world_from_other.rotation * ray_other),
                ) else {
                    continue;
                };
                if t.parallax_deg < self.options.min_parallax_deg {
                    continue;
                }
                let position: [f64; 3] = t.point.coords.into();
                let reprojects = |stored: &Stored, measured: Point2<f64>| {
                    Self::predict(camera, stored, &position).is_some_and(|(p, _)| {
                        (p - measured).norm() <= self.options.max_reprojection_px
                    })
                };
                if !reprojects(newest, source_pixel) || !reprojects(other, found.pixel) {
                    continue;
                }
                let colour = *newest
                    .keyframe
                    .image
                    .get(corner.x, corner.y)
                    .unwrap_or(&[0, 0, 0]);
                made.push((
                    position,
                    colour,
                    vec![
                        Observation {
                            keyframe_id: other.keyframe.id,
                            pixel: [found.pixel.x, found.pixel.y],
                        },
                        Observation {
                            keyframe_id: newest.keyframe.id,
                            pixel: [source_pixel.x, source_pixel.y],
                        },
                    ],
                    other_index,
                ));
                break;
            }
        }
        // Each new point is then looked for in the remaining keyframes.
        for (position, colour, mut observations, matched_index) in made {
            let probe = MapPoint {
                id: 0,
                position,
                colour,
                observations: vec![observations[1]].into(),
                inliers: 0,
                outliers: 0,
                created_at: time,
                revision: 0,
            };
            for (index, stored) in self.keyframes.iter().enumerate() {
                if index == newest_index || index == matched_index {
                    continue;
                }
                if let Some((predicted, _)) = Self::predict(camera, stored, &position) {
                    if let Some(found) = self.find_by_patch(&probe, stored, predicted) {
                        observations.push(Observation {
                            keyframe_id: stored.keyframe.id,
                            pixel: [found.x, found.y],
                        });
                    }
                }
            }
            observations.sort_by_key(|o| o.keyframe_id);
            self.push_point(position, colour, observations, time);
        }
    }

    fn push_point(
        &mut self,
        position: [f64; 3],
        colour: [u8; 3],
        observations: Vec<Observation>,
        time: f64,
    ) {
        let id = self.points.len() as u64;
        let inliers = observations.len() as u32;
        self.points.push(MapPoint {
            id,
            position,
            colour,
            observations: observations.into(),
            inliers,
            outliers: 0,
            created_at: time,
            revision: self.revision,
        });
    }
}

impl SlamBackend for Oracle {
    fn start(&mut self, camera: &Camera) -> Result<(), PluginError> {
        camera
            .validate()
            .map_err(|e| PluginError::input(e.to_string()))?;
        self.camera = Some(*camera);
        Ok(())
    }

    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        self.frames += 1;
        self.has_depth |= frame.depth.is_some();
        let Some(ground_truth) = frame.ground_truth.into_option() else {
            let state = if self.keyframes.is_empty() {
                TrackingState::Initialising
            } else {
                TrackingState::Lost
            };
            return Ok(TrackOutput {
                state,
                world_from_camera: ROption::RNone,
                keyframe_added: false,
                relocalised: false,
            });
        };
        if !ground_truth.is_valid() {
            return Err(PluginError::input(format!(
                "frame {}: the ground-truth pose is not finite",
                frame.index
            )));
        }
        self.frames_with_ground_truth += 1;
        let world_from_camera = ground_truth.to_isometry();
        let first = *self.first_pose.get_or_insert(world_from_camera);
        self.max_translation = self
            .max_translation
            .max((world_from_camera.translation.vector - first.translation.vector).norm());
        self.max_rotation_deg = self.max_rotation_deg.max(
            world_from_camera
                .rotation
                .angle_to(&first.rotation)
                .to_degrees(),
        );
        let keyframe_added = self.needs_keyframe(&world_from_camera);
        if keyframe_added {
            self.add_keyframe(frame, world_from_camera)?;
        }
        Ok(TrackOutput {
            state: TrackingState::Good,
            world_from_camera: ROption::RSome(ground_truth),
            keyframe_added,
            relocalised: false,
        })
    }

    fn command(&mut self, command: SlamCommand) -> Result<(), PluginError> {
        if command == SlamCommand::Reset {
            self.keyframes.clear();
            self.points.clear();
            self.revision += 1;
        }
        Ok(())
    }

    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        if self.frames > 0 && self.frames_with_ground_truth == 0 {
            return Err(PluginError::input(format!("none of the {} frames has ground truth: the oracle replays ground truth and cannot run without it", self.frames)));
        }
        if !self.has_depth && self.keyframes.len() < 2 && self.frames_with_ground_truth > 0 {
            return Err(PluginError::input(format!(
                "no parallax: over {} frames with ground truth the camera moved at most {:.4} m and {:.2}°, less than the keyframe thresholds ({} m, {}°); without depth nothing can be triangulated",
                self.frames_with_ground_truth, self.max_translation, self.max_rotation_deg, self.options.keyframe_translation_m, self.options.keyframe_rotation_deg
            )));
        }
        let points: Vec<MapPoint> = self
            .points
            .iter()
            .filter(|p| p.observations.len() >= if self.has_depth { 1 } else { 2 })
            .cloned()
            .collect();
        Ok(SceneMap {
            revision: self.revision,
            keyframes: self.keyframes.iter().map(|k| k.keyframe.clone()).collect(),
            points: points.into(),
            removed: Default::default(),
        })
    }
}

remar_core::export_plugin!(Slam, Oracle);
