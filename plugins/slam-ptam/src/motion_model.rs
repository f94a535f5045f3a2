//! PTAM's decaying-velocity motion model, counted in frame intervals: a dropped frame or a
//! gap in the stream is predicted as a longer step at the same speed.
use std::collections::VecDeque;

use remar_core::nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};

use crate::lie;

/// How many recent intervals between frames give the stream's frame interval.
const RECENT_INTERVALS: usize = 15;

#[derive(Clone, Debug)]
pub struct MotionModel {
    /// The camera's twist per frame interval (camera_from_world, left-multiplied).
    velocity: Vector6<f64>,
    /// The velocity is multiplied by this at every update.
    decay: f64,
    recent_intervals: VecDeque<f64>,
    last_frame_at: Option<f64>,
}

impl MotionModel {
    pub fn new(decay: f64) -> Self {
        MotionModel {
            velocity: Vector6::zeros(),
            decay,
            recent_intervals: VecDeque::with_capacity(RECENT_INTERVALS),
            last_frame_at: None,
        }
    }

    /// Forgets the motion (lost, reset, a new map); the stream's interval is kept.
    pub fn stop(&mut self) {
        self.velocity = Vector6::zeros();
    }

    /// Notes the sequence time of a frame given to the tracker, tracked or not.
    pub fn frame_at(&mut self, timestamp: f64) {
        if let Some(last) = self.last_frame_at {
            let interval = timestamp - last;
            // Repeated or out-of-order times say nothing about the rate.
            if interval > 0.0 && interval.is_finite() {
                if self.recent_intervals.len() == RECENT_INTERVALS {
                    self.recent_intervals.pop_front();
                }
                self.recent_intervals.push_back(interval);
            }
        }
        self.last_frame_at = Some(timestamp);
    }

    /// The stream's frame interval, s: the mean of the recent intervals near their median,
    /// so that a gap does not change it and timestamp jitter averages out.
    pub fn frame_interval(&self) -> Option<f64> {
        let mut intervals: Vec<f64> = self.recent_intervals.iter().copied().collect();
        intervals.sort_by(f64::total_cmp);
        let median = *intervals.get(intervals.len() / 2)?;
        let typical: Vec<f64> = intervals
            .into_iter()
            .filter(|i| (0.5 * median..=1.5 * median).contains(i))
            .collect();
        Some(typical.iter().sum::<f64>() / typical.len() as f64)
    }

    /// The camera's turn rate (rad/s, in the camera frame, camera_from_world
    /// left-multiplied); `None` until the stream's frame interval is known.
    pub fn angular_velocity(&self) -> Option<Vector3<f64>> {
        let interval = self.frame_interval()?;
        Some(self.velocity.fixed_rows::<3>(3).into_owned() / interval)
    }

    /// Frame intervals from sequence time `from` to `to`: 1 for the next frame of a steady
    /// stream, and 1 where the times or the rate are unknown.
    pub fn steps(&self, from: f64, to: f64) -> f64 {
        match self.frame_interval() {
            Some(interval) if to > from => ((to - from) / interval).round().max(1.0),
            _ => 1.0,
        }
    }

    /// The prior pose `steps` frame intervals after `previous`.
    pub fn predict(&self, previous: &Isometry3<f64>, steps: f64) -> Isometry3<f64> {
        lie::exp(&(self.velocity * steps)) * previous
    }

    /// PTAM's prior with its rotation estimator: the rotation measured between the last
    /// frame and this one (`rotation`, as `frame_from_last`) replaces the velocity's, and the
    /// sideways translation, which the image shift was already taken to be, is dropped.
    pub fn predict_turned(
        &self,
        previous: &Isometry3<f64>,
        steps: f64,
        rotation: &UnitQuaternion<f64>,
    ) -> Isometry3<f64> {
        let mut twist = self.velocity * steps;
        twist[0] = 0.0;
        twist[1] = 0.0;
        twist
            .fixed_rows_mut::<3>(3)
            .copy_from(&rotation.scaled_axis());
        lie::exp(&twist) * previous
    }

    /// PTAM's update: the motion per interval from `previous` to `current` (`steps`
    /// intervals apart), averaged with the previous velocity and decayed.
    pub fn update(&mut self, previous: &Isometry3<f64>, current: &Isometry3<f64>, steps: f64) {
        let motion = lie::log(&(current * previous.inverse())) / steps;
        self.velocity = (motion * 0.5 + self.velocity * 0.5) * self.decay;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::nalgebra::{Translation3, Vector3};

    fn stream(times: &[f64]) -> MotionModel {
        let mut model = MotionModel::new(0.9);
        for &t in times {
            model.frame_at(t);
        }
        model
    }

    #[test]
    fn jittered_timestamps_are_one_step_and_a_gap_is_many() {
        // 30 Hz with ±10 % jitter, as TUM's Kinect stamps arrive.
        let times: Vec<f64> = (0..20)
            .map(|i| f64::from(i) / 30.0 + if i % 2 == 0 { 0.003 } else { -0.003 })
            .collect();
        let model = stream(&times);
        assert_eq!(model.steps(times[18], times[19]), 1.0);
        assert_eq!(model.steps(times[3], times[4]), 1.0);
        // Frames 70 to 84 missing: frame 85 is 16 intervals after frame 69.
        assert_eq!(model.steps(69.0 / 30.0, 85.0 / 30.0), 16.0);
        // A gap that was seen does not become the rate.
        let mut gapped = model.clone();
        gapped.frame_at(times[19] + 0.5);
        assert_eq!(gapped.steps(0.0, 1.0 / 30.0), 1.0);
    }

    #[test]
    fn unknown_or_repeated_times_are_one_step() {
        assert_eq!(stream(&[]).steps(0.0, 5.0), 1.0);
        let still = stream(&[1.0, 1.0, 1.0]);
        assert_eq!(still.steps(1.0, 1.0), 1.0);
        let model = stream(&[0.0, 0.1, 0.2]);
        assert_eq!(model.steps(0.2, 0.1), 1.0, "out of order");
        assert_eq!(model.steps(0.2, 0.21), 1.0, "early");
    }

    #[test]
    fn a_steady_turn_is_predicted_over_a_gap_at_its_speed() {
        let turn = |degrees: f64| {
            Isometry3::from_parts(
                Translation3::new(0.0, 0.01 * degrees, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), degrees.to_radians()),
            )
        };
        let mut model = MotionModel::new(1.0);
        // Many updates of 1° per interval converge on that velocity (with no decay).
        for i in 0..40 {
            model.update(&turn(f64::from(i)), &turn(f64::from(i + 1)), 1.0);
        }
        // One update over two intervals at the same speed keeps it.
        model.update(&turn(40.0), &turn(42.0), 2.0);
        let predicted = model.predict(&turn(42.0), 10.0);
        let truth = turn(52.0);
        let error = (predicted * truth.inverse()).rotation.angle().to_degrees();
        assert!(error < 1e-6, "{error}°");
        model.stop();
        assert_eq!(model.predict(&turn(3.0), 10.0), turn(3.0));
    }
}
