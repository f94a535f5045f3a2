//! Map initialisation from two views: FAST corners of a first frame followed as trails
//! frame to frame, and once they show enough parallax (or on the user's command) the
//! relative pose from a homography or essential matrix, the trails triangulated and the
//! scale fixed by the baseline.
use remar_core::{
    camera::{turn_jacobian, turned_pixel},
    features::fast,
    image::RgbImage,
    nalgebra::{Isometry3, Matrix2, Point2, UnitQuaternion, Vector2},
    Camera,
};

use crate::{
    frame::TrackingFrame,
    options::Options,
    search::{Source, Template, Warp},
    two_view::{self, TwoViewOptions, TwoViewPose},
};

pub struct Trail {
    pub start: Point2<f64>,
    pub current: Point2<f64>,
}

pub struct FirstView {
    pub index: u64,
    pub timestamp: f64,
    pub frame: TrackingFrame,
    pub image: RgbImage,
    pub trails: Vec<Trail>,
    /// The camera's turn since the first view, summed from the rotation estimator's
    /// frame-to-frame turns; it predicts where trails go and how their patches warp.
    pub current_from_first: UnitQuaternion<f64>,
    /// Whether `frame` and `image` are a global shutter's (see `Ptam::initialise`).
    pub rectified: bool,
    /// Whether the trails have followed any frame yet.
    pub followed: bool,
}

/// Whether a frame may complete the pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Attempt {
    /// Manual mode before the second command: follow the trails only.
    FollowOnly,
    /// Auto mode: once the median trail is long enough.
    WhenDisparity,
    /// The user's second command: this frame.
    Now,
}

/// What a tracked frame gave the initialiser.
pub enum Step {
    Waiting,
    Ready(Box<(FirstView, TwoViewPose)>),
}

#[derive(Default)]
pub struct Initialiser {
    pub first: Option<FirstView>,
    /// The last attempt's outcome, for the report.
    pub last_attempt: Option<String>,
}

impl Initialiser {
    pub fn start(
        &mut self,
        index: u64,
        timestamp: f64,
        frame: TrackingFrame,
        image: RgbImage,
        rectified: bool,
    ) -> bool {
        let level = frame.level(0);
        let corners: Vec<fast::Corner> = level
            .corners
            .iter()
            .map(|&(x, y)| fast::Corner { x, y, score: 1 })
            .collect();
        let spread = fast::spread(&corners, level.image.width(), level.image.height(), 10, 1);
        let trails: Vec<Trail> = spread
            .iter()
            .map(|c| {
                let p = Point2::new(f64::from(c.x), f64::from(c.y));
                Trail {
                    start: p,
                    current: p,
                }
            })
            .collect();
        if trails.len() < 50 {
            self.first = None;
            return false;
        }
        self.first = Some(FirstView {
            index,
            timestamp,
            frame,
            image,
            trails,
            current_from_first: UnitQuaternion::identity(),
            rectified,
            followed: false,
        });
        true
    }

    /// Follows the trails into `frame`, then tries the pair as `attempt` says.
    pub fn track(
        &mut self,
        camera: &Camera,
        frame: &TrackingFrame,
        options: &Options,
        attempt: Attempt,
        frame_from_last: Option<UnitQuaternion<f64>>,
    ) -> Step {
        let Some(first) = &mut self.first else {
            return Step::Waiting;
        };
        first.followed = true;
        let identity = Isometry3::identity();
        let turn = frame_from_last.unwrap_or_else(UnitQuaternion::identity);
        first.current_from_first = turn * first.current_from_first;
        let first_from_current = first.current_from_first.inverse();
        let max = (options.max_zmssd_per_sample * 64.0) as f32;
        // Each trail keeps the first frame's patch: matching it (not the previous frame's)
        // lets no drift build up along the trail.
        let first_image = &first.frame.level(0).image;
        first.trails.retain_mut(|trail| {
            let source = Source {
                image: first_image,
                level: 0,
                pixel: trail.start,
                camera_from_world: &identity,
            };
            let predicted =
                turned_pixel(camera, camera, &turn, &trail.current).unwrap_or(trail.current);
            let warp = Warp {
                source_from_current: turn_jacobian(camera, camera, &first_from_current, &predicted)
                    .unwrap_or_else(Matrix2::identity),
                search_level: 0,
            };
            let Some(template) = Template::new(&source, &warp) else {
                return false;
            };
            match template.find(frame.level(0), predicted, options.init_trail_radius_px, max) {
                Some((p, _)) => {
                    trail.current = p;
                    true
                }
                None => false,
            }
        });
        if first.trails.len() < options.init_min_trails {
            self.last_attempt = Some(format!(
                "only {} corner trails survived",
                first.trails.len()
            ));
            self.first = None;
            return Step::Waiting;
        }
        let mut disparities: Vec<f64> = first
            .trails
            .iter()
            .map(|t| (t.current - t.start).norm())
            .collect();
        disparities.sort_by(f64::total_cmp);
        let median = disparities[disparities.len() / 2];
        if attempt == Attempt::FollowOnly
            || (attempt == Attempt::WhenDisparity && median < options.init_min_disparity_px)
        {
            return Step::Waiting;
        }
        let mut q1 = Vec::new();
        let mut q2 = Vec::new();
        let mut kept = Vec::new();
        for (i, t) in first.trails.iter().enumerate() {
            if let (Some(a), Some(b)) = (
                camera.pixel_to_normalised(&t.start),
                camera.pixel_to_normalised(&t.current),
            ) {
                q1.push(Vector2::new(a.x, a.y));
                q2.push(Vector2::new(b.x, b.y));
                kept.push(i);
            }
        }
        let (fx, _, _, _) = camera.intrinsics();
        let estimate = two_view::estimate(
            &q1,
            &q2,
            &TwoViewOptions {
                threshold: 2.0 / fx,
                iterations: 300,
                seed: options.seed,
            },
        );
        let weak = estimate
            .as_ref()
            .and_then(|pose| weak_fit(pose, q1.len(), options.init_min_inlier_share));
        match estimate {
            Some(_) if weak.is_some() => {
                self.last_attempt = weak;
                Step::Waiting
            }
            Some(mut pose) if pose.median_parallax_deg >= options.init_min_parallax_deg => {
                // Back from the kept list to trail indices.
                for (i, _) in pose.points.iter_mut() {
                    *i = kept[*i];
                }
                let Some(first) = self.first.take() else {
                    return Step::Waiting;
                };
                self.last_attempt = Some(format!(
                    "initialised by the {:?} model ({} homography, {} essential inliers of {} trails), median parallax {:.2}°",
                    pose.model, pose.homography_inliers, pose.essential_inliers, q1.len(), pose.median_parallax_deg
                ));
                Step::Ready(Box::new((first, pose)))
            }
            Some(pose) => {
                self.last_attempt = Some(format!(
                    "median parallax {:.2}° of the {:?} model is under init_min_parallax_deg = {}",
                    pose.median_parallax_deg, pose.model, options.init_min_parallax_deg
                ));
                Step::Waiting
            }
            None => {
                self.last_attempt = Some(format!(
                    "no unambiguous two-view pose from {} trails (median disparity {median:.1} px)",
                    q1.len()
                ));
                Step::Waiting
            }
        }
    }
}

/// Why a two-view fit of `trails` trails is too weak to initialise from: its model explains
/// under `min_share` of them (`None`: it is not).
fn weak_fit(pose: &TwoViewPose, trails: usize, min_share: f64) -> Option<String> {
    let inliers = match pose.model {
        two_view::Model::Homography => pose.homography_inliers,
        two_view::Model::Essential => pose.essential_inliers,
    };
    let share = inliers as f64 / trails.max(1) as f64;
    (share < min_share).then(|| {
        format!(
            "the {:?} model explains {:.0} % of {trails} trails, under init_min_inlier_share = {min_share}",
            pose.model,
            100.0 * share,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::{
        nalgebra::{Point3, Vector3},
        rng::Pcg32,
    };

    /// Matches of 60 points between two views 10 cm and 6° apart, 1 px of noise, of which
    /// all but `consistent` are moved at random in the second view.
    fn matches(consistent: usize) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let motion = Isometry3::new(
            Vector3::new(0.09, -0.04, 0.02),
            Vector3::new(0.03, 0.09, -0.02),
        );
        let mut rng = Pcg32::new(21, 5);
        let (mut q1, mut q2) = (Vec::new(), Vec::new());
        for i in 0..60 {
            let p = Point3::new(
                rng.range(-1.0, 1.0),
                rng.range(-0.8, 0.8),
                rng.range(1.5, 4.0),
            );
            let seen = motion * p;
            let noise = |rng: &mut Pcg32| Vector2::new(rng.gaussian(), rng.gaussian()) / 500.0;
            q1.push(Vector2::new(p.x / p.z, p.y / p.z) + noise(&mut rng));
            let mut q = Vector2::new(seen.x / seen.z, seen.y / seen.z) + noise(&mut rng);
            if i >= consistent {
                q += Vector2::new(rng.range(-0.3, 0.3), rng.range(-0.3, 0.3));
            }
            q2.push(q);
        }
        (q1, q2)
    }

    #[test]
    fn a_fit_that_explains_too_few_trails_is_refused_and_says_why() {
        let options = TwoViewOptions {
            threshold: 2.0 / 500.0,
            iterations: 300,
            seed: 1,
        };
        let (q1, q2) = matches(27);
        let pose = two_view::estimate(&q1, &q2, &options).expect("a pose from 27 good matches");
        let reason = weak_fit(&pose, q1.len(), 0.5).expect("45 % is under half");
        assert!(reason.contains("init_min_inlier_share = 0.5"), "{reason}");
        assert_eq!(weak_fit(&pose, q1.len(), 0.0), None);

        let (q1, q2) = matches(48);
        let pose = two_view::estimate(&q1, &q2, &options).expect("a pose from 48 good matches");
        assert_eq!(weak_fit(&pose, q1.len(), 0.5), None);
    }
}
