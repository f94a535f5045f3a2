//! SLAM plugin `direct`: semi-dense direct monocular SLAM after Engel, Schöps & Cremers,
//! "LSD-SLAM: Large-Scale Direct Monocular SLAM" (ECCV 2014). Frames are tracked by direct
//! image alignment against the current keyframe's semi-dense inverse-depth map, which the
//! frames refine by small-baseline stereo; keyframes are linked by Sim(3) alignment in a
//! pose graph. The snapshot merges the keyframes' depth maps into one cloud of points each
//! seen from several cameras, which the paper's system does not have.
pub mod align;
pub mod depth;
pub mod frame;
pub mod graph;
pub mod keyframe;
pub mod map_io;
pub mod options;
pub mod refine;
pub mod snapshot;

use std::sync::mpsc;

use remar_core::{
    abi::Describe,
    features::sbi,
    lie::Sim3,
    map::{Frame, SceneMap},
    nalgebra::{Isometry3, Vector3},
    roles::{Plugin, SlamBackend, SlamCommand, TrackOutput, TrackingState},
    Camera, PluginError, Se3,
};

use crate::{
    align::{align, Alignment, Mode},
    depth::DepthMap,
    frame::{DirectFrame, Undistorter},
    graph::Constraint,
    keyframe::{Keyframe, Observer},
};
pub use options::Options as DirectOptions;

/// Timings of the stages over the run, for the benchmark (milliseconds).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Timings {
    /// Per tracked frame: undistortion and pyramid, alignment, depth-map update.
    pub frames: Vec<[f64; 3]>,
    /// Per keyframe: propagation and regularisation of the new depth map.
    pub keyframe_ms: Vec<f64>,
    /// Per finished keyframe: Sim(3) alignment to its parent and the loop candidates.
    pub constraint_ms: Vec<f64>,
    /// Per optimisation of the pose graph.
    pub pose_graph_ms: Vec<f64>,
}

/// A pose-graph optimisation running on its own thread: the poses it started from and
/// the channel its result arrives on.
struct Background {
    started_from: Vec<Sim3>,
    result: mpsc::Receiver<Vec<Sim3>>,
}

pub struct Direct {
    options: options::Options,
    camera: Option<Camera>,
    undistorter: Option<Undistorter>,
    keyframes: Vec<Keyframe>,
    current: usize,
    constraints: Vec<Constraint>,
    state: TrackingState,
    initialised: bool,
    /// The last tracked frame, relative to the current keyframe (its units).
    keyframe_from_frame: Isometry3<f64>,
    /// Motion model: the last frame-to-frame motion, `frame_from_previous`.
    velocity: Isometry3<f64>,
    /// The last frame's small blurry image, for `rotation_prior`.
    last_sbi: Option<(Vec<f32>, (u32, u32))>,
    revision: u64,
    background: Option<Background>,
    status: String,
    pub relocalisations: usize,
    pub loop_closures: usize,
    pub timings: Timings,
    /// What the last snapshot's refinement did.
    pub last_refinement: refine::Refinement,
}

impl Describe for Direct {
    const ID: &'static str = "direct";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["relocalise", "map-save"];
}

impl Plugin for Direct {
    type Config = options::Options;

    fn new(options: options::Options) -> Result<Self, PluginError> {
        options.validate()?;
        Ok(Direct {
            options,
            camera: None,
            undistorter: None,
            keyframes: Vec::new(),
            current: 0,
            constraints: Vec::new(),
            state: TrackingState::Initialising,
            initialised: false,
            keyframe_from_frame: Isometry3::identity(),
            velocity: Isometry3::identity(),
            last_sbi: None,
            revision: 0,
            background: None,
            status: "no frame yet".into(),
            relocalisations: 0,
            loop_closures: 0,
            timings: Timings::default(),
            last_refinement: refine::Refinement::default(),
        })
    }
}

/// Progress messages go to stderr only when asked for (`REMAR_DIRECT_VERBOSE=1`).
/// The first keyframe's depth while it initialises: the full-resolution estimates that
/// enough stereo matches confirmed, the coarse map's elsewhere.
fn initial_depth(
    coarse: &DepthMap,
    level: usize,
    fine: Option<&DepthMap>,
    finest: &frame::Level,
    options: &options::Options,
) -> DepthMap {
    let upsampled = coarse.upsample(level, finest, options);
    match fine {
        Some(fine) => fine.overlaid_on(&upsampled, options.init_min_observations as u16),
        None => upsampled,
    }
}

fn verbose(message: impl FnOnce() -> String) {
    if std::env::var_os("REMAR_DIRECT_VERBOSE").is_some() {
        eprintln!("{}", message());
    }
}

fn ms_since(start: std::time::Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

/// Keyframes nearest the one a relocalisation was found in that must confirm it.
const RELOCALISE_NEIGHBOURS: usize = 4;
/// How far a confirming neighbour may move the frame from where the relocalisation put
/// it: 5° of rotation, and a tenth of the found keyframe's mean depth (its unit).
const RELOCALISE_MAX_TURN_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;
const RELOCALISE_MAX_SHIFT: f64 = 0.1;

impl Direct {
    pub fn keyframes(&self) -> &[Keyframe] {
        &self.keyframes
    }

    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Why the map is not there yet, or what the last frame did.
    pub fn status(&self) -> &str {
        &self.status
    }

    fn bump(&mut self) -> u64 {
        self.revision += 1;
        self.revision
    }

    fn ideal(&self) -> Result<Camera, PluginError> {
        self.undistorter
            .as_ref()
            .map(|u| u.ideal)
            .ok_or_else(|| PluginError::input("track was called before start"))
    }

    fn output(&self, keyframe_added: bool, relocalised: bool) -> TrackOutput {
        let pose = (self.initialised && self.state.is_tracked())
            .then(|| self.keyframes.get(self.current))
            .flatten()
            .map(|k| {
                let world_from_frame =
                    k.world_from_keyframe * Sim3::from_isometry(&self.keyframe_from_frame);
                Se3::from_isometry(&world_from_frame.to_isometry())
            });
        TrackOutput {
            state: self.state,
            world_from_camera: pose.into(),
            keyframe_added,
            relocalised,
        }
    }

    /// The first keyframe, with random inverse depth, from `frame`.
    fn start_map(&mut self, frame: DirectFrame) {
        let level = self.options.init_level(frame.finest().width);
        let coarse = DepthMap::random(&frame.levels[level], &self.options);
        let depth = coarse.upsample(level, frame.finest(), &self.options);
        let revision = self.bump();
        let mut keyframe = Keyframe::new(frame, depth, Sim3::identity(), None, revision);
        keyframe.coarse = Some((level, coarse));
        self.keyframes = vec![keyframe];
        self.constraints.clear();
        self.current = 0;
        self.keyframe_from_frame = Isometry3::identity();
        self.velocity = Isometry3::identity();
        self.initialised = false;
        self.state = TrackingState::Initialising;
        self.status = "random inverse depth on the first keyframe, waiting for motion".into();
    }

    /// The camera is leaving the first keyframe before its depth has converged: this frame
    /// becomes the first keyframe, starting from the estimates moved into it (random depth
    /// where none lands), so what has converged so far is kept rather than thrown away.
    fn hand_over_initial_map(&mut self, frame: DirectFrame, new_from_old: &Isometry3<f64>) {
        let old = &self.keyframes[0];
        let Some((level, old_coarse)) = old.coarse.as_ref() else {
            return;
        };
        let level = *level;
        let options = &self.options;
        let moved = |depth: &DepthMap, from: &frame::Level, to: &frame::Level| {
            let mut moved = depth.propagate(from, to, new_from_old, options);
            moved.regularise(to, options);
            moved.overlaid_on(&DepthMap::random(to, options), 0)
        };
        let coarse = moved(old_coarse, &old.frame.levels[level], &frame.levels[level]);
        let fine = old
            .fine
            .as_ref()
            .map(|f| moved(f, old.frame.finest(), frame.finest()));
        let depth = initial_depth(&coarse, level, fine.as_ref(), frame.finest(), options);
        let revision = self.bump();
        let mut keyframe = Keyframe::new(frame, depth, Sim3::identity(), None, revision);
        keyframe.coarse = Some((level, coarse));
        keyframe.fine = fine;
        verbose(|| {
            format!(
                "direct: frame {}: the camera leaves the first keyframe; it hands its depth on",
                keyframe.id()
            )
        });
        self.keyframes = vec![keyframe];
        self.constraints.clear();
        self.current = 0;
        self.keyframe_from_frame = Isometry3::identity();
    }

    fn tracking_fits(&self, alignment: &Alignment) -> bool {
        alignment.good_share >= self.options.quality_lost && alignment.usage >= 0.05
    }

    /// Once the coarse map has converged: alternate re-tracking every frame seen so far
    /// against the first keyframe and redoing its full-resolution depth from them, so the
    /// map starts from poses tracked against depth rather than against random numbers.
    fn bootstrap(&mut self) {
        let Ok(ideal) = self.ideal() else {
            return;
        };
        let start = std::time::Instant::now();
        let (_, _, fine_converged) = self.initial_maps();
        let keyframe = &mut self.keyframes[0];
        let fine = keyframe.fine.take();
        let Some((level, coarse)) = keyframe.coarse.take() else {
            return;
        };
        if fine_converged {
            // Slow motion: the full-resolution map converged on its own and is kept.
            if let Some(fine) = fine {
                keyframe.depth = fine;
                keyframe.rebuild_levels();
            }
            return;
        }
        let frames: Vec<DirectFrame> = keyframe
            .observers
            .iter()
            .map(|o| {
                DirectFrame::new(
                    o.frame.index,
                    o.frame.timestamp,
                    (*o.frame.colour).clone(),
                    &ideal,
                )
            })
            .collect();
        for _ in 0..self.options.init_bootstrap_rounds {
            for (observer, frame) in keyframe.observers.iter_mut().zip(&frames) {
                let tracked = align(
                    &keyframe.levels,
                    frame,
                    None,
                    Sim3::from_isometry(&observer.keyframe_from_frame.inverse()),
                    Mode::Rigid,
                    self.options.track_finest_level,
                    &self.options,
                );
                if let Some(a) = tracked.filter(|a| a.good_share >= self.options.quality_lost) {
                    observer.keyframe_from_frame = a.target_from_source.to_isometry().inverse();
                }
            }
            let mut depth = coarse.upsample(level, keyframe.frame.finest(), &self.options);
            for (observer, frame) in keyframe.observers.iter().zip(&frames) {
                depth.observe(
                    keyframe.frame.finest(),
                    frame.finest(),
                    &observer.keyframe_from_frame.inverse(),
                    1.0,
                    &self.options,
                );
                depth.regularise(keyframe.frame.finest(), &self.options);
            }
            keyframe.depth = depth;
            keyframe.rebuild_levels();
        }
        if let Some(last) = keyframe.observers.last() {
            self.keyframe_from_frame = last.keyframe_from_frame;
        }
        verbose(|| {
            format!(
                "direct: bootstrap over {} frames in {:.0} ms",
                frames.len(),
                ms_since(start)
            )
        });
    }

    /// Share of the first keyframe's estimates confirmed by enough stereo matches with a
    /// small enough variance.
    fn converged_share(&self) -> (f64, usize) {
        let (share, converged, _) = self.initial_maps();
        (share, converged)
    }

    /// The converged share and count (full-resolution pixels) of whichever of the first
    /// keyframe's two initial maps leads, and whether that is the full-resolution one.
    fn initial_maps(&self) -> (f64, usize, bool) {
        let keyframe = &self.keyframes[0];
        let coarse = keyframe.coarse.as_ref().map_or(&keyframe.depth, |(_, d)| d);
        let (share, converged) = self.converged_share_of(coarse);
        let scale = 1usize << (2 * self.options.init_level(keyframe.frame.finest().width));
        if let Some(fine) = &keyframe.fine {
            let (fine_share, fine_converged) = self.converged_share_of(fine);
            if fine_converged >= 1000 && (fine_share > share || fine_converged > converged * scale)
            {
                return (fine_share, fine_converged, true);
            }
        }
        (share, converged * scale, false)
    }

    fn converged_share_of(&self, depth: &DepthMap) -> (f64, usize) {
        let valid = depth.valid_count();
        let mean = depth.mean_idepth().unwrap_or(1.0);
        let max_std = self.options.init_max_std * mean;
        let converged = depth
            .pixels
            .iter()
            .filter(|p| {
                p.valid
                    && u32::from(p.observations) >= self.options.init_min_observations
                    && f64::from(p.var).sqrt() <= max_std
            })
            .count();
        (converged as f64 / valid.max(1) as f64, converged)
    }

    fn needs_keyframe(&self, usage: f64) -> bool {
        let keyframe = &self.keyframes[self.current];
        let mean = keyframe.depth.mean_idepth().unwrap_or(1.0);
        let distance = self.keyframe_from_frame.translation.vector.norm() * mean;
        let score = (self.options.keyframe_distance_weight * distance).powi(2)
            + (self.options.keyframe_usage_weight * (1.0 - usage)).powi(2);
        // As the paper's code: the first few keyframes come sooner.
        let count = self.keyframes.len() as f64;
        let mut threshold = (0.2 + count * 0.8 / 5.0).min(1.0);
        if count < 5.0 {
            threshold *= 0.7;
        }
        verbose(|| {
            format!("direct: keyframe score {score:.3} (distance {distance:.3}, usage {usage:.2}) against {threshold:.2}")
        });
        score > threshold
    }

    /// Makes `frame` (tracked at `self.keyframe_from_frame`) the new current keyframe.
    fn add_keyframe(&mut self, frame: DirectFrame) -> bool {
        let start = std::time::Instant::now();
        let old = self.current;
        let new_from_old = self.keyframe_from_frame.inverse();
        let mut depth = self.keyframes[old].depth.propagate(
            self.keyframes[old].frame.finest(),
            frame.finest(),
            &new_from_old,
            &self.options,
        );
        depth.regularise(frame.finest(), &self.options);
        // Too little survives the move: keep tracking the old keyframe.
        if depth.valid_count() < self.keyframes[old].depth.valid_count() / 4 {
            verbose(|| {
                format!(
                    "direct: frame {}: too little depth to hand on ({} pixels); no keyframe",
                    frame.index,
                    depth.valid_count()
                )
            });
            return false;
        }
        let mean = depth.mean_idepth().unwrap_or(1.0).max(1e-6);
        depth.rescale(mean);
        let world_from_new = self.keyframes[old].world_from_keyframe
            * Sim3::from_isometry(&self.keyframe_from_frame)
            * Sim3 {
                scale: 1.0 / mean,
                ..Sim3::identity()
            };
        if !self.keyframes[old].finished {
            // The frame that becomes the keyframe is no observer of the old one.
            if self.keyframes[old].observers.last().map(|o| o.frame.index) == Some(frame.index) {
                self.keyframes[old].observers.pop();
            }
            self.finish_keyframe(old);
        }
        let revision = self.bump();
        self.keyframes.push(Keyframe::new(
            frame,
            depth,
            world_from_new,
            Some(old),
            revision,
        ));
        self.current = self.keyframes.len() - 1;
        self.keyframe_from_frame = Isometry3::identity();
        self.velocity.translation.vector *= mean;
        self.timings.keyframe_ms.push(ms_since(start));
        verbose(|| {
            format!(
                "direct: keyframe {} at frame {}: scale {:.4}, mean {mean:.3}, {} depth pixels",
                self.keyframes.len(),
                self.keyframes[self.current].id(),
                self.keyframes[self.current].world_from_keyframe.scale,
                self.keyframes[self.current].depth.valid_count()
            )
        });
        true
    }

    /// A keyframe is done being refined: keep its observers, link it to its parent by
    /// Sim(3) alignment, look for loop closures, optimise the pose graph.
    fn finish_keyframe(&mut self, index: usize) {
        let start = std::time::Instant::now();
        let keep =
            snapshot::kept_observers(&self.keyframes[index], self.options.observers_per_keyframe)
                .into_iter()
                .cloned()
                .collect::<Vec<Observer>>();
        self.keyframes[index].observers = keep;
        self.keyframes[index].finished = true;
        let finest = self.options.track_finest_level.max(1);
        if let Some(parent) = self.keyframes[index].parent {
            let initial = self.keyframes[parent].world_from_keyframe.inverse()
                * self.keyframes[index].world_from_keyframe;
            let aligned = self.align_keyframes(index, parent, initial, finest);
            let (a_from_b, information) = match aligned {
                Some(a) => (a.target_from_source, a.hessian),
                // Tracking's chain is all there is; weak, so loops can correct it.
                None => (initial, remar_core::nalgebra::SMatrix::identity() * 1e2),
            };
            self.constraints.push(Constraint {
                a: parent,
                b: index,
                a_from_b,
                information,
                loop_closure: false,
            });
        }
        self.find_loop_closures(index, finest);
        self.timings.constraint_ms.push(ms_since(start));
        self.optimise_pose_graph();
    }

    fn align_keyframes(
        &self,
        source: usize,
        target: usize,
        initial: Sim3,
        finest: usize,
    ) -> Option<Alignment> {
        let (s, t) = (&self.keyframes[source], &self.keyframes[target]);
        align(
            &s.levels,
            &t.frame,
            Some(&t.levels),
            initial,
            Mode::Similarity,
            finest,
            &self.options,
        )
        .filter(|a| a.good_share >= self.options.quality_good && a.usage >= 0.3)
    }

    /// Loop-closure candidates: earlier keyframes near this one that are not its parent,
    /// accepted when the alignments both ways agree.
    fn find_loop_closures(&mut self, index: usize, finest: usize) {
        let here = &self.keyframes[index];
        let reach = self.options.loop_max_distance * here.world_from_keyframe.scale;
        let parent = here.parent;
        let mut candidates: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .filter(|(j, k)| *j + 2 < index && Some(*j) != parent && k.parent != Some(index))
            .map(|(j, k)| ((k.centre() - here.centre()).norm(), j))
            .filter(|(d, _)| *d <= reach)
            .collect();
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (_, j) in candidates.into_iter().take(3) {
            let initial = self.keyframes[j].world_from_keyframe.inverse()
                * self.keyframes[index].world_from_keyframe;
            let (Some(forward), Some(backward)) = (
                self.align_keyframes(index, j, initial, finest),
                self.align_keyframes(j, index, initial.inverse(), finest),
            ) else {
                continue;
            };
            let round_trip = forward.target_from_source * backward.target_from_source;
            let error = round_trip
                .to_chart()
                .iter()
                .map(|v| v * v)
                .sum::<f64>()
                .sqrt();
            if error > self.options.loop_max_error {
                continue;
            }
            self.loop_closures += 1;
            verbose(|| format!("direct: loop closure {j} ↔ {index}, mutual error {error:.4}"));
            self.constraints.push(Constraint {
                a: j,
                b: index,
                a_from_b: forward.target_from_source,
                information: forward.hessian,
                loop_closure: true,
            });
        }
    }

    fn optimise_pose_graph(&mut self) {
        if self.constraints.is_empty() {
            return;
        }
        let poses: Vec<Sim3> = self
            .keyframes
            .iter()
            .map(|k| k.world_from_keyframe)
            .collect();
        let constraints = self.constraints.clone();
        let iterations = self.options.pose_graph_iterations;
        if self.options.deterministic {
            let start = std::time::Instant::now();
            let mut optimised = poses.clone();
            graph::optimise(&mut optimised, &constraints, iterations);
            self.timings.pose_graph_ms.push(ms_since(start));
            self.apply_poses(&poses, &optimised);
            return;
        }
        // One optimisation at a time; a newer one starts once the running one is taken.
        self.take_background_result(true);
        let (sender, receiver) = mpsc::channel();
        let started_from = poses.clone();
        std::thread::spawn(move || {
            let mut optimised = poses;
            graph::optimise(&mut optimised, &constraints, iterations);
            let _ = sender.send(optimised);
        });
        self.background = Some(Background {
            started_from,
            result: receiver,
        });
    }

    /// Takes a finished background optimisation's poses; with `wait`, waits for it.
    fn take_background_result(&mut self, wait: bool) {
        let Some(background) = self.background.take() else {
            return;
        };
        let result = if wait {
            background.result.recv().ok()
        } else {
            match background.result.try_recv() {
                Ok(poses) => Some(poses),
                Err(mpsc::TryRecvError::Empty) => {
                    self.background = Some(background);
                    return;
                }
                Err(mpsc::TryRecvError::Disconnected) => None,
            }
        };
        if let Some(optimised) = result {
            self.apply_poses(&background.started_from, &optimised);
        }
    }

    /// Moves keyframes to optimised poses; keyframes made after the optimisation started
    /// move with the last keyframe it knew.
    fn apply_poses(&mut self, before: &[Sim3], after: &[Sim3]) {
        let Some(last) = before.len().checked_sub(1) else {
            return;
        };
        let correction = after[last] * before[last].inverse();
        let revision = self.bump();
        for (i, keyframe) in self.keyframes.iter_mut().enumerate() {
            let moved = if i < after.len() {
                after[i]
            } else {
                correction * keyframe.world_from_keyframe
            };
            if moved != keyframe.world_from_keyframe {
                keyframe.world_from_keyframe = moved;
                keyframe.revision = revision;
            }
        }
    }

    /// Keyframe indices by the distance of their centres from `point`, nearest first (ties
    /// in index order).
    fn keyframes_nearest(&self, point: &Vector3<f64>) -> impl Iterator<Item = usize> {
        let mut order: Vec<(f64, usize)> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(i, k)| ((k.centre() - point).norm(), i))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        order.into_iter().map(|(_, i)| i)
    }

    /// After losing track: the frame aligned against the keyframes nearest the last
    /// known position, from each keyframe's own pose; the first that fits well wins.
    fn relocalise(&mut self, frame: &DirectFrame) -> Option<Alignment> {
        let last = self.keyframes[self.current].world_from_keyframe
            * Sim3::from_isometry(&self.keyframe_from_frame);
        for i in self.keyframes_nearest(&last.translation).take(8) {
            let attempt = align(
                &self.keyframes[i].levels,
                frame,
                None,
                Sim3::identity(),
                Mode::Rigid,
                self.options.track_finest_level,
                &self.options,
            );
            let Some(a) =
                attempt.filter(|a| a.good_share >= self.options.quality_good && a.usage >= 0.3)
            else {
                continue;
            };
            if self.neighbours_confirm(i, &a, frame) {
                self.current = i;
                return Some(a);
            }
        }
        None
    }

    /// LSD-SLAM's check of a relocalisation found against keyframe `found_in`: placed where
    /// that alignment puts it, the frame must also track against most of the keyframes
    /// nearest that one (fit as tracking must, the paper's code's `trackingWasGood`), and
    /// (our addition) stay near that placement. A wrong minimum of one alignment from the
    /// identity (fast rotation, blur) can fit a neighbour too, from where the neighbour's
    /// own alignment moves it 10–35° away (TUM fr1_rpy). A stricter fit for neighbours
    /// (0.6 of the residuals inside Huber, where tracking needs 0.5) kept fr1_rpy's seed 16
    /// lost from frame 101 to the end: its right relocalisation at frame 105 had a
    /// neighbour fit 0.57 and move the frame under 1°.
    fn neighbours_confirm(&self, found_in: usize, found: &Alignment, frame: &DirectFrame) -> bool {
        let keyframe = &self.keyframes[found_in];
        let frame_from_world =
            (keyframe.world_from_keyframe * found.target_from_source.inverse()).inverse();
        let near = self
            .keyframes_nearest(&keyframe.centre())
            .filter(|&j| j != found_in);
        let (mut agree, mut disagree) = (0usize, 0usize);
        for j in near.take(RELOCALISE_NEIGHBOURS) {
            let neighbour = &self.keyframes[j];
            let predicted = frame_from_world * neighbour.world_from_keyframe;
            let fits = align(
                &neighbour.levels,
                frame,
                None,
                predicted,
                Mode::Rigid,
                self.options.track_finest_level,
                &self.options,
            )
            .is_some_and(|a| {
                // It must fit, and where the prediction put it: a neighbour that pulls
                // the frame elsewhere contradicts the relocalisation.
                let moved = a.target_from_source * predicted.inverse();
                self.tracking_fits(&a)
                    && moved.rotation.angle() <= RELOCALISE_MAX_TURN_RAD
                    && moved.translation.norm() <= RELOCALISE_MAX_SHIFT
            });
            if fits {
                agree += 1;
            } else {
                disagree += 1;
            }
        }
        // As the paper's code: more agree than not; with no other keyframe, nothing to
        // check against.
        agree + disagree == 0 || agree > disagree
    }

    fn track_frame(&mut self, input: &Frame) -> Result<TrackOutput, PluginError> {
        let ideal = self.ideal()?;
        let start = std::time::Instant::now();
        let colour = match &self.undistorter {
            Some(u) => u.apply(&input.image),
            None => input.image.clone(),
        };
        let frame = DirectFrame::new(input.index, input.timestamp, colour, &ideal);
        let sbi = self
            .options
            .rotation_prior
            .then(|| frame.small_blurry_image())
            .flatten();
        let turn = match (self.last_sbi.take(), &sbi) {
            (Some((last, last_size)), Some((now, size))) if last_size == *size => {
                Some(sbi::rotation(&ideal, &last, now, *size))
            }
            _ => None,
        };
        self.last_sbi = sbi;
        let prepare_ms = ms_since(start);
        if self.keyframes.is_empty() {
            self.start_map(frame);
            return Ok(self.output(false, false));
        }
        self.take_background_result(false);
        let start = std::time::Instant::now();
        let lost_before = self.state == TrackingState::Lost;
        let velocity = match turn {
            Some(rotation) => {
                // Forwards only: the image shift the turn explains was the sideways motion.
                let forwards = if self.options.constant_velocity {
                    Vector3::new(0.0, 0.0, self.velocity.translation.z)
                } else {
                    Vector3::zeros()
                };
                Isometry3::from_parts(forwards.into(), rotation)
            }
            None if self.options.constant_velocity => self.velocity,
            None => Isometry3::identity(),
        };
        let prior = velocity * self.keyframe_from_frame.inverse();
        let tracked = if lost_before {
            None
        } else {
            align(
                &self.keyframes[self.current].levels,
                &frame,
                None,
                Sim3::from_isometry(&prior),
                Mode::Rigid,
                self.options.track_finest_level,
                &self.options,
            )
            .filter(|a| self.tracking_fits(a))
        };
        let mut relocalised = false;
        let alignment = match tracked {
            Some(a) => a,
            None if !self.initialised => {
                // The random first map could not follow the camera: start again here.
                self.status = format!(
                    "frame {}: tracking the initial map failed; restarting from this frame",
                    input.index
                );
                verbose(|| format!("direct: {}", self.status));
                self.start_map(frame);
                return Ok(self.output(false, false));
            }
            None => {
                if !lost_before {
                    verbose(|| format!("direct: lost at frame {}", input.index));
                }
                self.state = TrackingState::Lost;
                self.velocity = Isometry3::identity();
                match self.relocalise(&frame) {
                    Some(a) => {
                        relocalised = true;
                        self.relocalisations += 1;
                        a
                    }
                    None => {
                        self.status = format!("frame {}: lost", input.index);
                        return Ok(self.output(false, false));
                    }
                }
            }
        };
        let align_ms = ms_since(start);
        let frame_from_keyframe = alignment.target_from_source.to_isometry();
        let previous = self.keyframe_from_frame;
        self.keyframe_from_frame = frame_from_keyframe.inverse();
        // The motion model composes each pose with the last two, so a quaternion's rounding
        // error would grow geometrically (by about 2.4× a frame) without renormalising.
        self.keyframe_from_frame.rotation.renormalize();
        self.velocity = if relocalised {
            Isometry3::identity()
        } else {
            frame_from_keyframe * previous
        };
        self.velocity.rotation.renormalize();
        self.state = if alignment.good_share >= self.options.quality_good {
            TrackingState::Good
        } else {
            TrackingState::Poor
        };
        // Refine the keyframe's depth with this frame.
        let start = std::time::Instant::now();
        let current = self.current;
        let keyframe = &mut self.keyframes[current];
        if !keyframe.finished {
            keyframe.observers.push(Observer {
                frame: DirectFrame {
                    index: frame.index,
                    timestamp: frame.timestamp,
                    colour: frame.colour.clone(),
                    levels: Vec::new(),
                },
                keyframe_from_frame: self.keyframe_from_frame,
            });
        }
        if let Some((level, coarse)) = keyframe.coarse.as_mut() {
            coarse.observe(
                &keyframe.frame.levels[*level],
                &frame.levels[*level],
                &frame_from_keyframe,
                alignment.residual,
                &self.options,
            );
            coarse.regularise(&keyframe.frame.levels[*level], &self.options);
            let finest = keyframe.frame.finest();
            let fine = keyframe
                .fine
                .get_or_insert_with(|| DepthMap::random(finest, &self.options));
            fine.observe(
                finest,
                frame.finest(),
                &frame_from_keyframe,
                alignment.residual,
                &self.options,
            );
            fine.regularise(finest, &self.options);
            keyframe.depth = initial_depth(coarse, *level, Some(fine), finest, &self.options);
            keyframe.rebuild_levels();
        } else if !keyframe.finished {
            let stats = keyframe.depth.observe(
                keyframe.frame.finest(),
                frame.finest(),
                &frame_from_keyframe,
                alignment.residual,
                &self.options,
            );
            keyframe
                .depth
                .regularise(keyframe.frame.finest(), &self.options);
            keyframe.rebuild_levels();
            verbose(|| {
                format!(
                    "direct: frame {}: fits {:.2}, usage {:.2}, residual {:.1}; stereo {} searched, {} new, {} fused, {} conflicts, {} failed; {} depth pixels",
                    input.index,
                    alignment.good_share,
                    alignment.usage,
                    alignment.residual,
                    stats.searched,
                    stats.created,
                    stats.fused,
                    stats.conflicts,
                    stats.failed,
                    keyframe.depth.valid_count()
                )
            });
        }
        let depth_ms = ms_since(start);
        self.timings.frames.push([prepare_ms, align_ms, depth_ms]);
        if !self.initialised {
            let (share, converged) = self.converged_share();
            self.status = format!(
                "frame {}: {:.0} % of the first keyframe's depth converged ({converged} pixels), {:.0} % needed",
                input.index,
                100.0 * share,
                100.0 * self.options.init_min_converged_share
            );
            verbose(|| format!("direct: {}", self.status));
            let finest = self.keyframes[0].frame.finest();
            let area = (finest.width * finest.height) as f64;
            let enough = (share >= self.options.init_min_converged_share && converged >= 1000)
                || converged as f64 >= self.options.init_min_converged_area * area;
            if !enough {
                self.state = TrackingState::Initialising;
                if alignment.usage < self.options.init_handover_usage {
                    self.hand_over_initial_map(frame, &frame_from_keyframe);
                }
                return Ok(self.output(false, false));
            }
            // The map's scale: mean inverse depth one on the first keyframe.
            self.bootstrap();
            let keyframe = &mut self.keyframes[0];
            let mean = keyframe.depth.mean_idepth().unwrap_or(1.0).max(1e-6);
            keyframe.depth.rescale(mean);
            keyframe.rebuild_levels();
            for observer in &mut keyframe.observers {
                observer.keyframe_from_frame.translation.vector *= mean;
            }
            self.keyframe_from_frame.translation.vector *= mean;
            self.velocity.translation.vector *= mean;
            self.initialised = true;
            verbose(|| format!("direct: initialised at frame {}", input.index));
            return Ok(self.output(true, relocalised));
        }
        let keyframe_added = self.needs_keyframe(alignment.usage) && self.add_keyframe(frame);
        self.status = format!("frame {}: {}", input.index, self.state.as_str());
        Ok(self.output(keyframe_added, relocalised))
    }
}

impl SlamBackend for Direct {
    fn start(&mut self, camera: &Camera) -> Result<(), PluginError> {
        camera
            .validate()
            .map_err(|e| PluginError::input(e.to_string()))?;
        if camera.width < 128 || camera.height < 96 {
            return Err(PluginError::input(format!(
                "image size {}×{} is too small for a five-level pyramid (at least 128×96)",
                camera.width, camera.height
            )));
        }
        self.undistorter = Some(Undistorter::new(camera)?);
        self.camera = Some(*camera);
        Ok(())
    }

    fn track(&mut self, frame: &Frame) -> Result<TrackOutput, PluginError> {
        let camera = self
            .camera
            .ok_or_else(|| PluginError::input("track was called before start"))?;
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
        self.track_frame(frame)
    }

    fn command(&mut self, command: SlamCommand) -> Result<(), PluginError> {
        match command {
            SlamCommand::Reset => {
                self.take_background_result(true);
                self.keyframes.clear();
                self.constraints.clear();
                self.initialised = false;
                self.state = TrackingState::Initialising;
                self.bump();
            }
            SlamCommand::InitialiseFirst | SlamCommand::InitialiseSecond => {
                return Err(PluginError::unsupported("manual-init"));
            }
            SlamCommand::Finish => {
                self.take_background_result(true);
                if self.initialised {
                    let current = self.current;
                    if !self.keyframes[current].finished {
                        self.finish_keyframe(current);
                    }
                    self.take_background_result(true);
                }
            }
        }
        Ok(())
    }

    fn save_map(&mut self, dir: &str) -> Result<(), PluginError> {
        let camera = self.ideal()?;
        if !self.initialised {
            return Err(PluginError::input(format!(
                "there is no map to save yet: {}",
                self.status
            )));
        }
        self.take_background_result(true);
        map_io::save(
            std::path::Path::new(dir),
            &camera,
            &self.keyframes,
            &self.constraints,
            self.options.observers_per_keyframe,
        )
    }

    /// Replaces the map with a saved one; the next frames relocalise into it.
    fn load_map(&mut self, dir: &str) -> Result<(), PluginError> {
        let camera = self.ideal()?;
        let (keyframes, constraints) = map_io::load(std::path::Path::new(dir), &camera)?;
        if keyframes.is_empty() {
            return Err(PluginError::input(format!(
                "{dir}: the map has no keyframes"
            )));
        }
        self.take_background_result(true);
        let revision = self.bump();
        self.keyframes = keyframes;
        for keyframe in &mut self.keyframes {
            keyframe.revision = revision;
        }
        self.constraints = constraints;
        self.current = self.keyframes.len() - 1;
        self.keyframe_from_frame = Isometry3::identity();
        self.velocity = Isometry3::identity();
        self.initialised = true;
        self.state = TrackingState::Lost;
        self.status = format!("map loaded from {dir}; relocalising");
        Ok(())
    }

    fn snapshot(&mut self) -> Result<SceneMap, PluginError> {
        let camera = self.ideal()?;
        if !self.initialised {
            return Err(PluginError::input(format!(
                "direct could not initialise a map: {}",
                self.status
            )));
        }
        let mut map = snapshot::build(&self.keyframes, &camera, self.revision, &self.options);
        let refinement = refine::refine(&mut map, &camera, &self.options);
        verbose(|| format!("snapshot refinement: {refinement:?}"));
        self.last_refinement = refinement;
        Ok(map)
    }
}

remar_core::export_plugin!(Slam, Direct);
