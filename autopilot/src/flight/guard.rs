//! The guards: commands and setpoints whose numbers cannot be flown, the named failsafe
//! for a stage that went non-finite, and what an automatic mode flies when its horizontal
//! position is lost in flight: the setpoint's vertical part, heading held, at the trim tilt
//! the position controller needed while it still had a position (level, plus what the
//! estimator's tilt error and a steady wind required; PX4's altitude-only fallback flies
//! level), landing after COM_POS_LAND_T.

use super::types::{Command, Event, Setpoint, Vertical};
use crate::mission::PositionTarget;
use crate::safety::finite::{self, Stage};
use nalgebra::UnitQuaternion;

/// Consecutive non-finite ticks for this long cut the motors, s: landing on zero torque
/// is only safe for a moment.
pub const NONFINITE_KILL_S: f64 = 0.25;

/// Why a command's numbers cannot be flown (NaN, infinite or absurd), or `None`.
pub fn command_problem(cmd: &Command) -> Option<&'static str> {
    match cmd {
        Command::Takeoff { alt_m: Some(a) } if !a.is_finite() => {
            Some("take-off altitude is NaN or infinite")
        }
        Command::Reposition(t) => finite::position_target_problem(t),
        Command::Offboard(sp) => setpoint_problem(sp),
        _ => None,
    }
}

pub fn setpoint_problem(sp: &Setpoint) -> Option<&'static str> {
    match sp {
        Setpoint::Position(t) => finite::position_target_problem(t),
        Setpoint::AttitudeAltitude { q_ref, alt_m } => {
            finite::attitude_target_problem(q_ref, *alt_m)
        }
        Setpoint::Manual {
            q_ref,
            yaw_rate_rad_s,
            vertical,
        } => {
            let (a, b) = match *vertical {
                Vertical::Thrust(n) => (n, 0.0),
                Vertical::Climb {
                    z_sp_m,
                    climb_m_s,
                    climb_acc_m_s2,
                } => (z_sp_m, climb_m_s + climb_acc_m_s2),
            };
            if !(yaw_rate_rad_s.is_finite() && a.is_finite() && b.is_finite()) {
                Some("manual setpoint is NaN or infinite")
            } else {
                finite::attitude_target_problem(q_ref, 0.0)
            }
        }
    }
}

/// What the non-finite guard decided this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NonFiniteAction {
    /// Nothing is non-finite, or the vehicle is disarmed.
    None,
    /// In flight: land (`first` announces the episode once).
    Land { first: bool },
    /// Armed on the ground, or NONFINITE_KILL_S without a clean tick: cut the motors.
    Kill,
}

/// The episode timer of the non-finite failsafe.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NonFiniteGuard {
    /// Since when every tick has had a non-finite stage, µs.
    since_us: Option<u64>,
}

impl NonFiniteGuard {
    pub fn update(
        &mut self,
        stage: Option<Stage>,
        armed: bool,
        landed: bool,
        now_us: u64,
    ) -> NonFiniteAction {
        if stage.is_none() {
            self.since_us = None;
            return NonFiniteAction::None;
        }
        let first = self.since_us.is_none();
        let since = *self.since_us.get_or_insert(now_us);
        if !armed {
            return NonFiniteAction::None;
        }
        let persisted = now_us.saturating_sub(since) as f64 * 1e-6 >= NONFINITE_KILL_S;
        if landed || persisted {
            return NonFiniteAction::Kill;
        }
        NonFiniteAction::Land { first }
    }
}

/// What the position-loss guard decided this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionLossStep {
    /// The setpoint to fly: the one given, or its level, vertical-only form.
    pub setpoint: Option<Setpoint>,
    /// What to announce, in order: the loss or the regain, then the landing.
    pub events: [Option<Event>; 2],
    /// COM_POS_LAND_T ran out: start landing.
    pub land: bool,
}

/// The position-loss timer and the trim tilt the level fallback flies.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PositionLoss {
    /// Since when an automatic mode in flight has had no position source, µs.
    since_us: Option<u64>,
    /// Roll and pitch the position controller held on average, rad.
    trim_tilt_rad: [f64; 2],
}

impl PositionLoss {
    /// An automatic mode in flight (`flying`) without a horizontal position flies its
    /// setpoint's vertical part level (no fly-away on a stale estimate), and lands after
    /// `land_after_us` unless `landing` already.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        setpoint: Option<Setpoint>,
        flying: bool,
        position_ok: bool,
        problem: impl FnOnce() -> &'static str,
        landing: bool,
        land_after_us: u64,
        now_us: u64,
    ) -> PositionLossStep {
        let fly = |setpoint, first, land: bool| PositionLossStep {
            setpoint,
            events: [first, land.then_some(Event::PositionLossLanding)],
            land,
        };
        let Some(Setpoint::Position(t)) = setpoint.filter(|_| flying) else {
            if !flying {
                self.since_us = None;
            }
            return fly(setpoint, None, false);
        };
        if position_ok {
            let regained = self.since_us.take().map(|_| Event::PositionRegained);
            return fly(setpoint, regained, false);
        }
        let (since, lost) = match self.since_us {
            Some(t) => (t, None),
            None => {
                self.since_us = Some(now_us);
                (now_us, Some(Event::PositionLost(problem())))
            }
        };
        let land = !landing && now_us.saturating_sub(since) >= land_after_us;
        fly(Some(level_setpoint(&t, self.trim_tilt_rad)), lost, land)
    }

    /// Follows the average tilt while a position setpoint flies; forgets it on the ground.
    pub fn track_trim(
        &mut self,
        airborne: bool,
        position_setpoint: bool,
        q_ref: &UnitQuaternion<f64>,
        dt_s: f64,
    ) {
        if airborne && position_setpoint {
            update_trim(&mut self.trim_tilt_rad, q_ref, dt_s);
        } else if !airborne {
            self.trim_tilt_rad = [0.0; 2];
        }
    }
}

/// Time constant of the trim tilt's average, s: long beside the position loop's swings.
pub const TRIM_TAU_S: f64 = 2.0;
/// The trim is never more than this, rad (5°): a trim is small by definition.
pub const TRIM_MAX_RAD: f64 = 0.087;

/// Averages the attitude setpoint's roll and pitch while the position holds, rad.
pub fn update_trim(trim: &mut [f64; 2], q_ref: &UnitQuaternion<f64>, dt_s: f64) {
    let (r, p, _) = q_ref.euler_angles();
    let a = (dt_s / TRIM_TAU_S).clamp(0.0, 1.0);
    for (t, v) in trim.iter_mut().zip([r, p]) {
        if v.is_finite() {
            *t = (*t + a * (v - *t)).clamp(-TRIM_MAX_RAD, TRIM_MAX_RAD);
        }
    }
}

/// At the trim tilt and the target's heading, holding (or following) its height and
/// climb rate.
pub fn level_setpoint(t: &PositionTarget, trim: [f64; 2]) -> Setpoint {
    Setpoint::Manual {
        q_ref: UnitQuaternion::from_euler_angles(trim[0], trim[1], t.yaw_rad),
        yaw_rate_rad_s: 0.0,
        vertical: Vertical::Climb {
            z_sp_m: t.pos_ned_m.z,
            climb_m_s: -t.vel_ned_m_s.z,
            climb_acc_m_s2: -t.acc_ned_m_s2.z,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn keeps_the_vertical_and_the_heading_drops_the_horizontal() {
        let mut t = PositionTarget::hold(Vector3::new(5.0, -3.0, -2.0), 0.7);
        t.vel_ned_m_s = Vector3::new(1.0, 1.0, 0.3);
        match level_setpoint(&t, [0.0; 2]) {
            Setpoint::Manual {
                q_ref,
                yaw_rate_rad_s,
                vertical:
                    Vertical::Climb {
                        z_sp_m, climb_m_s, ..
                    },
            } => {
                let (r, p, y) = q_ref.euler_angles();
                assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 0.7).abs() < 1e-12);
                assert_eq!(yaw_rate_rad_s, 0.0);
                assert_eq!(z_sp_m, -2.0);
                assert!((climb_m_s + 0.3).abs() < 1e-12);
            }
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn the_trim_follows_the_average_tilt_within_its_limit() {
        let mut trim = [0.0; 2];
        let q = UnitQuaternion::from_euler_angles(0.02, -0.01, 1.0);
        for _ in 0..20_000 {
            update_trim(&mut trim, &q, 0.001);
        }
        assert!(
            (trim[0] - 0.02).abs() < 1e-4 && (trim[1] + 0.01).abs() < 1e-4,
            "{trim:?}"
        );
        let steep = UnitQuaternion::from_euler_angles(0.5, 0.0, 0.0);
        for _ in 0..20_000 {
            update_trim(&mut trim, &steep, 0.001);
        }
        assert_eq!(trim[0], TRIM_MAX_RAD);
    }
}
