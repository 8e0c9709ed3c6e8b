//! The calibration "dance": a disarmed vehicle on the ground turned by hand through the
//! motions a calibration needs, as kinematics (the body is set to the pose each step, the
//! ground holds it and the accelerometer reads gravity). Mag: a tumble about three axes at
//! incommensurate rates, which sweeps the body-frame field over the whole sphere. Accel:
//! the six sides PX4 asks for, each turned to in 1.5 s and held still 3.5 s.

use autopilot::bringup::calibration::Side;
use nalgebra::{UnitQuaternion, Vector3};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DanceKind {
    Mag,
    Accel,
}

/// Longest mag tumble, s (the calibration stops it when done).
pub const MAG_DANCE_S: f64 = 90.0;
const SIDE_TURN_S: f64 = 1.5;
const SIDE_HOLD_S: f64 = 3.5;
/// The sides in the order the dance shows them.
const SIDES: [Side; 6] = Side::ALL;

/// The attitude resting on `side` (yaw 0), body→NED.
pub fn side_attitude(side: Side) -> UnitQuaternion<f64> {
    use std::f64::consts::FRAC_PI_2;
    let (roll, pitch) = match side {
        Side::Down => (0.0, 0.0),
        Side::Up => (std::f64::consts::PI, 0.0),
        Side::Front => (0.0, -FRAC_PI_2),
        Side::Back => (0.0, FRAC_PI_2),
        Side::Left => (-FRAC_PI_2, 0.0),
        Side::Right => (FRAC_PI_2, 0.0),
    };
    UnitQuaternion::from_euler_angles(roll, pitch, 0.0)
}

#[derive(Clone, Copy, Debug)]
pub struct Dance {
    pub kind: DanceKind,
    start_s: f64,
    /// The heading it started from, kept through the dance and restored after.
    yaw: UnitQuaternion<f64>,
}

impl Dance {
    pub fn new(kind: DanceKind, start_s: f64, attitude: &UnitQuaternion<f64>) -> Self {
        let (_, _, yaw) = attitude.euler_angles();
        Dance {
            kind,
            start_s,
            yaw: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        }
    }

    /// The heading to come back to.
    pub fn home_attitude(&self) -> UnitQuaternion<f64> {
        self.yaw
    }

    fn local(&self, t: f64) -> Option<UnitQuaternion<f64>> {
        match self.kind {
            DanceKind::Mag => (t <= MAG_DANCE_S).then(|| {
                // Starts level (all angles 0) so the hand-off from the ground is smooth.
                UnitQuaternion::from_euler_angles(0.9 * t, 0.61 * t, 1.3 * t)
            }),
            DanceKind::Accel => {
                let period = SIDE_TURN_S + SIDE_HOLD_S;
                let k = (t / period) as usize;
                let side = *SIDES.get(k)?;
                let prev = if k == 0 { Side::Down } else { SIDES[k - 1] };
                let u = ((t - k as f64 * period) / SIDE_TURN_S).clamp(0.0, 1.0);
                // Smoothstep: starts and stops the turn without a jerk.
                let s = u * u * (3.0 - 2.0 * u);
                Some(side_attitude(prev).slerp(&side_attitude(side), s))
            }
        }
    }

    /// The pose at simulated time `t_s`: attitude body→NED and body rate (rad/s); `None`
    /// once the dance is over.
    pub fn pose(&self, t_s: f64) -> Option<(UnitQuaternion<f64>, Vector3<f64>)> {
        let t = (t_s - self.start_s).max(0.0);
        let h = 1e-3;
        let q0 = self.yaw * self.local(t)?;
        let q1 = self.yaw * self.local(t + h).unwrap_or_else(|| self.local(t).unwrap());
        let rate = (q0.inverse() * q1).scaled_axis() / h;
        Some((q0, rate))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use params::GRAVITY_M_S2;

    #[test]
    fn the_accel_dance_rests_on_each_side_as_px4_names_it() {
        let d = Dance::new(
            DanceKind::Accel,
            10.0,
            &UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
        );
        for (k, side) in SIDES.into_iter().enumerate() {
            let t = 10.0 + k as f64 * 5.0 + 3.0;
            let (q, rate) = d.pose(t).unwrap();
            assert!(rate.norm() < 1e-6, "{side:?} {rate}");
            let f = q.inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
            assert_eq!(
                autopilot::bringup::calibration::accel::detect_side(&f),
                Some(side)
            );
        }
        assert!(d.pose(10.0 + 30.5).is_none());
    }

    #[test]
    fn the_mag_dance_turns_at_a_hand_s_pace_and_starts_level() {
        let d = Dance::new(DanceKind::Mag, 0.0, &UnitQuaternion::identity());
        let (q, _) = d.pose(0.0).unwrap();
        assert!(q.angle() < 1e-12);
        let fastest = (0..9000)
            .map(|i| d.pose(i as f64 * 0.01).unwrap().1.norm())
            .fold(0.0, f64::max);
        assert!(fastest < 3.0, "{fastest} rad/s");
    }
}
