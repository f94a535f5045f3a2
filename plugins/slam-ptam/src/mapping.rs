//! Where map making runs: in step with tracking (`deterministic = true`, exact repeats), or
//! on its own thread as in PTAM, taking keyframes from a queue. The thread holds the shared
//! map's lock only to insert a keyframe with its new points and to copy a bundle
//! adjustment's inputs out and its results back; the solves run unlocked, and the global
//! adjustment it runs when idle gives way as soon as a keyframe waits.
use std::{
    sync::{
        atomic::{AtomicUsize, Ordering},
        mpsc, Arc, Mutex, MutexGuard, PoisonError,
    },
    thread::JoinHandle,
    time::Instant,
};

use remar_core::{Camera, PluginError};

use crate::{
    map::{KeyframeData, Map},
    mapper::{self, BundleJob},
    options::Options,
};

/// The tracker and the mapper's map.
pub type SharedMap = Arc<Mutex<Map>>;

/// A panic on the mapping thread is reported by [`Mapping::drain`]; the map it leaves is
/// still whole (every change is made under the lock in one piece), so the lock is taken
/// even when poisoned.
pub fn lock(map: &Mutex<Map>) -> MutexGuard<'_, Map> {
    map.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Bundle-adjustment times (milliseconds).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BaTimings {
    /// Per keyframe: the local bundle adjustment, the solve only.
    pub local_ba_ms: Vec<f64>,
    /// Each global adjustment: run when idle, and the one at the end.
    pub global_ba_ms: Vec<f64>,
    /// Idle global adjustments cut short because a keyframe arrived.
    pub global_ba_aborted: usize,
}

enum Job {
    Keyframe(Box<KeyframeData>),
    /// Reply once every keyframe sent before has been inserted.
    Drain(mpsc::Sender<()>),
}

struct Worker {
    sender: mpsc::Sender<Job>,
    handle: JoinHandle<()>,
}

pub struct Mapping {
    /// Shared with the thread, when there is one.
    context: Arc<Context>,
    worker: Option<Worker>,
}

impl Mapping {
    /// In step when `options.deterministic`, else on a new thread.
    pub fn new(map: SharedMap, camera: Camera, options: Options) -> Result<Mapping, PluginError> {
        let threaded = !options.deterministic;
        let context = Arc::new(Context {
            map,
            camera,
            options,
            queued: AtomicUsize::new(0),
            timings: Mutex::default(),
        });
        let mut mapping = Mapping {
            context,
            worker: None,
        };
        if threaded {
            let (sender, receiver) = mpsc::channel();
            let context = mapping.context.clone();
            let handle = std::thread::Builder::new()
                .name("ptam-mapping".into())
                .spawn(move || context.run(&receiver))
                .map_err(|e| {
                    PluginError::internal(format!("cannot start the mapping thread: {e}"))
                })?;
            mapping.worker = Some(Worker { sender, handle });
        }
        Ok(mapping)
    }

    /// Keyframes waiting for the mapping thread (always 0 in step).
    pub fn queued(&self) -> usize {
        self.context.queued.load(Ordering::SeqCst)
    }

    /// Hands a keyframe to mapping: inserted now in step, queued for the thread otherwise.
    /// The caller must not hold the map's lock.
    pub fn add(&self, keyframe: KeyframeData) -> Result<(), PluginError> {
        match &self.worker {
            None => {
                self.context.insert(keyframe, true);
                Ok(())
            }
            Some(worker) => {
                self.context.queued.fetch_add(1, Ordering::SeqCst);
                worker
                    .sender
                    .send(Job::Keyframe(Box::new(keyframe)))
                    .map_err(|_| thread_gone())
            }
        }
    }

    /// Waits until every queued keyframe is in the map.
    pub fn drain(&self) -> Result<(), PluginError> {
        let Some(worker) = &self.worker else {
            return Ok(());
        };
        let (reply, done) = mpsc::channel();
        worker
            .sender
            .send(Job::Drain(reply))
            .map_err(|_| thread_gone())?;
        done.recv().map_err(|_| thread_gone())
    }

    /// A global bundle adjustment of `iterations`, here and now (the caller must not hold
    /// the map's lock; in threaded mode, after [`Mapping::drain`]).
    pub fn global_bundle_adjust(&self, iterations: usize) {
        let context = &self.context;
        let clock = Instant::now();
        mapper::bundle_adjust(&mut lock(&context.map), &context.camera, None, iterations);
        context.record(|t| t.global_ba_ms.push(ms_since(clock)));
    }

    pub fn timings(&self) -> BaTimings {
        self.context
            .timings
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

fn thread_gone() -> PluginError {
    PluginError::internal("the mapping thread stopped (it panicked); the map is as it left it")
}

impl Drop for Mapping {
    fn drop(&mut self) {
        if let Some(worker) = self.worker.take() {
            drop(worker.sender);
            let _ = worker.handle.join();
        }
    }
}

fn ms_since(clock: Instant) -> f64 {
    clock.elapsed().as_secs_f64() * 1e3
}

/// What the mapping side works with, on whichever thread it runs.
struct Context {
    map: SharedMap,
    camera: Camera,
    options: Options,
    /// Keyframes sent to the thread and not yet inserted.
    queued: AtomicUsize,
    timings: Mutex<BaTimings>,
}

impl Context {
    fn record(&self, update: impl FnOnce(&mut BaTimings)) {
        update(&mut self.timings.lock().unwrap_or_else(PoisonError::into_inner));
    }

    /// The thread's loop: keyframes first; when none waits and the map changed since,
    /// a global adjustment that stops as soon as one arrives.
    fn run(&self, receiver: &mpsc::Receiver<Job>) {
        let mut adjusted_since_last_keyframe = true;
        loop {
            let job = if adjusted_since_last_keyframe || !self.options.global_ba_when_idle {
                match receiver.recv() {
                    Ok(job) => job,
                    Err(_) => return,
                }
            } else {
                match receiver.try_recv() {
                    Ok(job) => job,
                    Err(mpsc::TryRecvError::Empty) => {
                        self.idle_global_bundle_adjust();
                        adjusted_since_last_keyframe = true;
                        continue;
                    }
                    Err(mpsc::TryRecvError::Disconnected) => return,
                }
            };
            match job {
                Job::Keyframe(keyframe) => {
                    self.insert(*keyframe, false);
                    self.queued.fetch_sub(1, Ordering::SeqCst);
                    adjusted_since_last_keyframe = false;
                }
                Job::Drain(reply) => {
                    let _ = reply.send(());
                }
            }
        }
    }

    /// A new keyframe joins: new points along epipolar curves, re-finding them in the
    /// local window, local bundle adjustment, retirement. `in_step` also runs the global
    /// adjustment (when `global_ba_when_idle`) before retirement, as the in-step mode
    /// always has; the thread runs it when idle instead.
    fn insert(&self, keyframe: KeyframeData, in_step: bool) {
        let (search, index, frame_index) = {
            let mut map = lock(&self.map);
            let mut keyframe = keyframe;
            let frame_index = keyframe.id;
            // Frame indices restart in a later run over a loaded map; keyframe ids must not.
            if let Some(last) = map.keyframes.last() {
                keyframe.id = keyframe.id.max(last.id + 1);
            }
            keyframe.revision = map.bump();
            let index = map.keyframes.len();
            map.keyframes.push(keyframe);
            (
                mapper::NewPointSearch::plan(&map, index, &self.options),
                index,
                frame_index,
            )
        };
        // Only this thread changes keyframes and poses, so the search may run unlocked:
        // the tracker goes on meanwhile (it only counts points' inliers and outliers).
        let found = search.map(|search| search.run(&self.camera, &self.options));
        let job = {
            let mut map = lock(&self.map);
            let first_new = map.points.len();
            if let Some(found) = found {
                mapper::add_points(&mut map, found);
            }
            let new_points: Vec<usize> = (first_new..map.points.len()).collect();
            let window = mapper::local_window(&map, index, self.options.local_ba_neighbours);
            mapper::refind(&mut map, &self.camera, &new_points, &window, &self.options);
            BundleJob::new(&map, Some(&window))
        };
        let clock = Instant::now();
        if let Some(mut job) = job {
            job.solve(&self.camera, self.options.ba_iterations);
            self.record(|t| t.local_ba_ms.push(ms_since(clock)));
            job.apply(&mut lock(&self.map));
        } else {
            self.record(|t| t.local_ba_ms.push(0.0));
        }
        if in_step && self.options.global_ba_when_idle {
            let clock = Instant::now();
            mapper::bundle_adjust(
                &mut lock(&self.map),
                &self.camera,
                None,
                self.options.ba_iterations,
            );
            self.record(|t| t.global_ba_ms.push(ms_since(clock)));
        }
        let mut map = lock(&self.map);
        let retired = mapper::retire_missed_points(&mut map, &self.options);
        crate::verbose(|| {
            format!(
                "ptam: keyframe {} at frame {frame_index}: {} good points, {retired} retired",
                map.keyframes.len(),
                map.good_points(),
            )
        });
    }

    /// Global adjustment on a copy, two iterations at a time, written back after each pair
    /// so that a keyframe arriving costs at most two iterations' wait.
    fn idle_global_bundle_adjust(&self) {
        let clock = Instant::now();
        let mut done = 0;
        while done < self.options.ba_iterations {
            if self.queued.load(Ordering::SeqCst) > 0 {
                self.record(|t| t.global_ba_aborted += 1);
                return;
            }
            let Some(mut job) = BundleJob::new(&lock(&self.map), None) else {
                return;
            };
            let step = 2.min(self.options.ba_iterations - done);
            job.solve(&self.camera, step);
            job.apply(&mut lock(&self.map));
            done += step;
        }
        self.record(|t| t.global_ba_ms.push(ms_since(clock)));
    }
}
