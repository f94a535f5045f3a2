//! Where a control element is at time t (DESIGN §7): its rest frame on the model and the
//! motion that moves it, shared by the display, the glTF export and the authoring tools.
//!
//! The element frame has x along the anchor's axis, z along the normal and y = z × x. A
//! transform moves the element in that frame as `T · T_r · R · T_r⁻¹ · S_c`: the translation
//! `T`, the rotation `R` about the pivot `r`, and the pulse's uniform scale `S_c` about the
//! element's centre. The result is a similarity `anchor_from_moved`.
use nalgebra::{
    Isometry3, Point3, Rotation3, Similarity3, Translation3, Unit, UnitQuaternion, Vector3,
};

use crate::instructions::{Anchor, ControlElement, ElementTransform, Motion, Pivot, Repeat};

/// The element's rest frame on the model: `world_from_anchor`.
pub fn world_from_anchor(anchor: &Anchor) -> Isometry3<f64> {
    let z = Vector3::from(anchor.normal).normalize();
    let axis = Vector3::from(anchor.axis);
    // The axis made orthogonal to the normal; validation refuses an axis along the normal.
    let x = (axis - z * z.dot(&axis)).normalize();
    let y = z.cross(&x);
    let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(Vector3::from(anchor.position)),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The pivot in the element frame: the centre, or the middle of an edge.
pub fn pivot_in_anchor(pivot: Pivot, width: f64, height: f64) -> Vector3<f64> {
    match pivot {
        Pivot::Centre => Vector3::zeros(),
        Pivot::Top => Vector3::new(0.0, height / 2.0, 0.0),
        Pivot::Bottom => Vector3::new(0.0, -height / 2.0, 0.0),
        Pivot::Left => Vector3::new(-width / 2.0, 0.0, 0.0),
        Pivot::Right => Vector3::new(width / 2.0, 0.0, 0.0),
    }
}

fn unit_axis(transform: &ElementTransform) -> Unit<Vector3<f64>> {
    Unit::try_new(Vector3::from(transform.rotation_axis), 1e-12)
        .unwrap_or_else(|| Unit::new_unchecked(Vector3::z()))
}

/// The rotation of a transform.
pub fn rotation_of(transform: &ElementTransform) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&unit_axis(transform), transform.rotation_deg.to_radians())
}

/// The rotation a fraction `u` of the way from `start` to `end`. About one axis the angle is
/// interpolated, so a turn of 360° or more turns (a quaternion slerp would take the short
/// way, or none at all); about different axes, quaternion slerp.
pub fn interpolate_rotation(
    start: &ElementTransform,
    end: &ElementTransform,
    u: f64,
) -> UnitQuaternion<f64> {
    let (a, b) = (unit_axis(start), unit_axis(end));
    let along = a.dot(&b);
    let (a_deg, b_deg) = (start.rotation_deg, end.rotation_deg);
    if along > 1.0 - 1e-9 {
        return UnitQuaternion::from_axis_angle(&a, (a_deg + (b_deg - a_deg) * u).to_radians());
    }
    if along < -1.0 + 1e-9 {
        return UnitQuaternion::from_axis_angle(&a, (a_deg + (-b_deg - a_deg) * u).to_radians());
    }
    // Either rotation may be the identity, whose axis says nothing.
    if a_deg == 0.0 {
        return UnitQuaternion::from_axis_angle(&b, (b_deg * u).to_radians());
    }
    if b_deg == 0.0 {
        return UnitQuaternion::from_axis_angle(&a, (a_deg * (1.0 - u)).to_radians());
    }
    rotation_of(start).slerp(&rotation_of(end), u)
}

/// `T · T_r · R · T_r⁻¹ · S_c` as a similarity (S_c about the centre, the frame's origin).
pub fn compose(
    translation: &Vector3<f64>,
    rotation: &UnitQuaternion<f64>,
    pivot: &Vector3<f64>,
    scale: f64,
) -> Similarity3<f64> {
    let moved_origin = translation + pivot - rotation * pivot;
    Similarity3::from_parts(Translation3::from(moved_origin), *rotation, scale)
}

/// Cubic ease-out: fast start, gentle arrival.
fn ease_out(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    1.0 - (1.0 - x).powi(3)
}

/// How long one cycle of the motion lasts, in seconds; viewers repeat the cycle. A `once`
/// motion's cycle is its play plus its hold; `none` has no cycle (0).
pub fn period_s(motion: &Motion) -> f64 {
    match motion {
        Motion::None => 0.0,
        Motion::Continuous {
            duration_s, repeat, ..
        } => match repeat {
            Repeat::PingPong => 2.0 * duration_s,
            Repeat::Loop => *duration_s,
            Repeat::Once { hold_s } => duration_s + hold_s,
        },
        Motion::Steps { steps, .. } => steps.iter().map(|s| s.hold_s).sum(),
    }
}

/// The fraction of the way from start to end of a continuous motion at time `t_s`.
fn continuous_phase(duration_s: f64, repeat: &Repeat, t_s: f64) -> f64 {
    if duration_s <= 0.0 {
        return 1.0;
    }
    match repeat {
        Repeat::Loop => t_s.rem_euclid(duration_s) / duration_s,
        Repeat::PingPong => {
            let tau = t_s.rem_euclid(2.0 * duration_s) / duration_s;
            if tau <= 1.0 {
                tau
            } else {
                2.0 - tau
            }
        }
        Repeat::Once { hold_s } => {
            let tau = t_s.rem_euclid(duration_s + hold_s.max(0.0));
            ease_out(tau / duration_s)
        }
    }
}

/// The index of the step shown at `t_s` and how long it has been shown.
pub fn step_at(hold_s: &[f64], t_s: f64) -> Option<(usize, f64)> {
    let total: f64 = hold_s.iter().sum();
    if hold_s.is_empty() {
        return None;
    }
    if total <= 0.0 {
        return Some((0, 0.0));
    }
    let mut tau = t_s.rem_euclid(total);
    for (i, hold) in hold_s.iter().enumerate() {
        if tau < *hold {
            return Some((i, tau));
        }
        tau -= hold;
    }
    // Rounding at the very end of the cycle.
    Some((hold_s.len() - 1, *hold_s.last().unwrap_or(&0.0)))
}

/// The pulse's scale `since_s` into a step: up to `scale` and back to 1 along half a sine.
fn pulse_scale(scale: f64, duration_s: f64, since_s: f64) -> f64 {
    if duration_s <= 0.0 || since_s >= duration_s {
        return 1.0;
    }
    1.0 + (scale - 1.0) * (std::f64::consts::PI * since_s / duration_s).sin()
}

/// The element's motion at time `t_s` (seconds since the instructions started), in its rest
/// frame: `anchor_from_moved`.
pub fn anchor_from_moved(element: &ControlElement, t_s: f64) -> Similarity3<f64> {
    let pivot = pivot_in_anchor(element.pivot, element.width, element.height);
    match &element.motion {
        Motion::None => Similarity3::identity(),
        Motion::Continuous {
            start,
            end,
            duration_s,
            repeat,
        } => {
            let u = continuous_phase(*duration_s, repeat, t_s);
            let (a, b) = (
                Vector3::from(start.translation),
                Vector3::from(end.translation),
            );
            let rotation = interpolate_rotation(start, end, u);
            compose(&(a + (b - a) * u), &rotation, &pivot, 1.0)
        }
        Motion::Steps { steps, pulse } => {
            let holds: Vec<f64> = steps.iter().map(|s| s.hold_s).collect();
            let Some((index, since_s)) = step_at(&holds, t_s) else {
                return Similarity3::identity();
            };
            let transform = &steps[index].transform;
            let scale = pulse
                .as_ref()
                .map_or(1.0, |p| pulse_scale(p.scale, p.duration_s, since_s));
            compose(
                &Vector3::from(transform.translation),
                &rotation_of(transform),
                &pivot,
                scale,
            )
        }
    }
}

/// `world_from_moved`: where the element's own coordinates (its shape in the x–y plane)
/// are in the world at time `t_s`.
pub fn world_from_moved(element: &ControlElement, t_s: f64) -> Similarity3<f64> {
    let rest = world_from_anchor(&element.anchor);
    Similarity3::from_isometry(rest, 1.0) * anchor_from_moved(element, t_s)
}

/// The anchor (the element's centre) in the world at time `t_s`.
pub fn centre_at(element: &ControlElement, t_s: f64) -> Point3<f64> {
    world_from_moved(element, t_s) * Point3::origin()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::instructions::{Pulse, Shape, Step};

    fn transform(translation: [f64; 3], axis: [f64; 3], deg: f64) -> ElementTransform {
        ElementTransform {
            translation,
            rotation_axis: axis,
            rotation_deg: deg,
        }
    }

    fn element(pivot: Pivot, motion: Motion) -> ControlElement {
        ControlElement {
            id: "e".into(),
            label: None,
            shape: Shape::Rectangle,
            anchor: Anchor {
                position: [1.0, 2.0, 3.0],
                normal: [0.0, -1.0, 0.0],
                axis: [1.0, 0.0, 0.0],
            },
            width: 0.2,
            height: 0.1,
            pivot,
            texture: None,
            motion,
        }
    }

    fn close(a: &Similarity3<f64>, b: &Similarity3<f64>) -> bool {
        (a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-9
    }

    #[test]
    fn rest_frame_is_right_handed_with_z_along_the_normal() {
        let anchor = element(Pivot::Centre, Motion::None).anchor;
        let frame = world_from_anchor(&anchor);
        let z = frame.rotation * Vector3::z();
        let x = frame.rotation * Vector3::x();
        assert!((z - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((x - Vector3::x()).norm() < 1e-12);
        // y = z × x: up, for an element on a front face.
        assert!((frame.rotation * Vector3::y() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn quarter_turn_about_the_top_edge_returns_after_a_full_ping_pong() {
        let e = element(
            Pivot::Top,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0; 3], [1.0, 0.0, 0.0], -90.0),
                duration_s: 1.5,
                repeat: Repeat::PingPong,
            },
        );
        assert!(close(&anchor_from_moved(&e, 0.0), &Similarity3::identity()));
        assert!(close(&anchor_from_moved(&e, 3.0), &Similarity3::identity()));
        // Half way through the cycle it is at the end: a quarter turn that keeps the top
        // edge where it was and brings the bottom edge out of the surface.
        let half = anchor_from_moved(&e, 1.5);
        let top = Point3::new(0.0, 0.05, 0.0);
        assert!((half * top - top).norm() < 1e-12);
        let bottom = half * Point3::new(0.0, -0.05, 0.0);
        assert!(
            (bottom - Point3::new(0.0, 0.05, 0.1)).norm() < 1e-12,
            "{bottom}"
        );
        // Symmetric about the turning point.
        assert!(close(
            &anchor_from_moved(&e, 1.0),
            &anchor_from_moved(&e, 2.0)
        ));
    }

    #[test]
    fn composition_applies_the_pivot_rotation_then_the_translation() {
        let pivot = Vector3::new(0.3, -0.2, 0.0);
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
        let translation = Vector3::new(0.05, 0.1, -0.02);
        let scale = 1.3;
        let moved = compose(&translation, &rotation, &pivot, scale);
        let p = Point3::new(0.11, 0.07, 0.0);
        // T · T_r · R · T_r⁻¹ · S_c, written out.
        let expected = translation + pivot + rotation * (p.coords * scale - pivot);
        assert!(((moved * p).coords - expected).norm() < 1e-12);
    }

    #[test]
    fn full_turns_turn_and_loops_wrap() {
        let e = element(
            Pivot::Centre,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0; 3], [0.0, 0.0, 1.0], 360.0),
                duration_s: 3.0,
                repeat: Repeat::Loop,
            },
        );
        let half = anchor_from_moved(&e, 1.5);
        assert!((half.isometry.rotation.angle() - std::f64::consts::PI).abs() < 1e-9);
        assert!(close(
            &anchor_from_moved(&e, 0.75),
            &anchor_from_moved(&e, 3.75)
        ));
    }

    #[test]
    fn once_eases_out_holds_and_starts_again() {
        let e = element(
            Pivot::Left,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0, 0.0, 0.1], [0.0, 1.0, 0.0], -70.0),
                duration_s: 2.0,
                repeat: Repeat::Once { hold_s: 1.0 },
            },
        );
        let at = |t| {
            anchor_from_moved(&e, t)
                .isometry
                .rotation
                .angle()
                .to_degrees()
        };
        // Ease-out: more than half the turn in the first half of the time.
        assert!(at(1.0) > 35.0, "{}", at(1.0));
        assert!((at(2.0) - 70.0).abs() < 1e-9);
        assert!((at(2.9) - 70.0).abs() < 1e-9, "held");
        assert!(at(3.0).abs() < 1e-9, "the next cycle starts at the start");
        assert_eq!(period_s(&e.motion), 3.0);
    }

    #[test]
    fn step_times_add_up_and_each_step_is_held() {
        let steps: Vec<Step> = [0.5, 0.25, 1.0]
            .iter()
            .enumerate()
            .map(|(i, &hold_s)| Step {
                transform: transform([0.1 * i as f64, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0),
                hold_s,
            })
            .collect();
        let motion = Motion::Steps { steps, pulse: None };
        assert_eq!(period_s(&motion), 1.75);
        let e = element(Pivot::Centre, motion);
        let x = |t| anchor_from_moved(&e, t).isometry.translation.vector.x;
        assert_eq!(x(0.0), 0.0);
        assert_eq!(x(0.49), 0.0);
        assert!((x(0.5) - 0.1).abs() < 1e-12);
        assert!((x(0.74) - 0.1).abs() < 1e-12);
        assert!((x(0.75) - 0.2).abs() < 1e-12);
        assert!((x(1.74) - 0.2).abs() < 1e-12);
        assert_eq!(x(1.75), 0.0, "the cycle repeats");
        assert_eq!(
            step_at(&[0.5, 0.25, 1.0], 0.6),
            Some((1, 0.09999999999999998))
        );
    }

    #[test]
    fn a_pulse_grows_and_ends_at_scale_one() {
        let e = element(
            Pivot::Centre,
            Motion::Steps {
                steps: vec![
                    Step {
                        transform: ElementTransform::default(),
                        hold_s: 0.6,
                    },
                    Step {
                        transform: ElementTransform::default(),
                        hold_s: 0.6,
                    },
                ],
                pulse: Some(Pulse {
                    scale: 1.2,
                    duration_s: 0.2,
                }),
            },
        );
        let scale = |t| anchor_from_moved(&e, t).scaling();
        assert!((scale(0.1) - 1.2).abs() < 1e-12, "peak at half the pulse");
        assert!((scale(0.2) - 1.0).abs() < 1e-12);
        assert!((scale(0.5) - 1.0).abs() < 1e-12);
        // The second press of the same key pulses again.
        assert!((scale(0.7) - 1.2).abs() < 1e-12);
        let grown = (0..100)
            .map(|i| scale(f64::from(i) * 0.002))
            .all(|s| s >= 1.0);
        assert!(grown);
    }

    #[test]
    fn no_motion_stays_at_the_anchor() {
        let e = element(Pivot::Right, Motion::None);
        assert!((centre_at(&e, 12.3) - Point3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        assert_eq!(period_s(&e.motion), 0.0);
    }
}
