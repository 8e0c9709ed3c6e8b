//! Offboard (PX4 OFFBOARD): a companion computer or API (MAVSDK's Offboard plugin, MAVROS)
//! streams setpoints, and the vehicle flies the last one. [`Offboard`] owns the stream
//! (last setpoint, its arrival on the wall clock, the rate), the gate into the mode and
//! the loss test; the `impl FlightCore` below decides the mode changes.
//!
//! A velocity is flown as PX4's Position mode and ours fly the sticks: a position target
//! moved by the velocity each tick from where the vehicle is, with the velocity as the
//! controller's feed-forward. The position LQR then needs no second (velocity-only) law,
//! a velocity of zero holds the point where it stopped instead of drifting, and the
//! target is kept within a leash of the vehicle so a velocity it cannot follow does not
//! wind up a jump for later. An axis with a position flies it (with the velocity and
//! acceleration as feed-forward); an axis with an acceleration alone integrates it into a
//! velocity and a position target; an axis with none keeps its last target.
//!
//! Body rates (MAVSDK's `set_attitude_rate`) are flown as an attitude: a reference
//! integrated from the rates, starting at the vehicle's attitude and kept within
//! [`RATE_LEAD_RAD`] of it, so the attitude LQR tracks the rates (steady state: the
//! commanded rates, the reference a constant lag ahead) and a rate the vehicle cannot
//! follow does not wind up a flip for later.
//!
//! Arrival and loss are timed on the wall clock, as MANUAL_CONTROL's are: the sender runs
//! on it, and in SITL the vehicle's clock may run faster.

use super::types::{
    wrap_pi, Event, FailsafeAction, Mode, OffboardLossAction, Refusal, Setpoint, Vertical,
};
use super::FlightCore;
use crate::mission::{NavState, PositionTarget};
use crate::safety::KillReason;
use link_protocol::setpoint::{AttitudeSetpoint, RateSetpoint, TargetSetpoint};
use link_protocol::RefusalReason as R;
use nalgebra::{UnitQuaternion, Vector3};

/// A stream slower than this cannot start Offboard, Hz (PX4's documented requirement).
pub const MIN_RATE_HZ: f64 = 2.0;
/// The moving target stays this close to the vehicle, m (per axis).
const LEASH_M: f64 = 1.0;
/// An acceleration's velocity target stays this close to the vehicle's velocity, m/s.
const LEASH_M_S: f64 = 1.0;
/// A yaw-rate setpoint's heading leads the heading by at most this, rad.
const YAW_LEAD_RAD: f64 = 0.5;
/// A rate setpoint's reference attitude leads the vehicle's by at most this, rad.
pub const RATE_LEAD_RAD: f64 = 0.1;
/// Largest body rate a rate setpoint flies, rad/s (220°/s, PX4's MC_ROLLRATE_MAX default;
/// within the attitude LQR's validated 290°/s).
pub const MAX_RATE_RAD_S: f64 = 3.84;

/// The body rates a rate setpoint flies (and ATTITUDE_TARGET echoes): each within the bound.
fn flown_rates(r: &RateSetpoint) -> Vector3<f64> {
    r.rate_rad_s
        .map(|w| w.clamp(-MAX_RATE_RAD_S, MAX_RATE_RAD_S))
}
/// Weight of the newest interval in the stream's mean interval.
const RATE_SMOOTHING: f64 = 0.3;

/// One streamed setpoint, already in the local NED frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OffboardSetpoint {
    /// SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT.
    Target(TargetSetpoint),
    /// SET_ATTITUDE_TARGET.
    Attitude(AttitudeSetpoint),
    /// SET_ATTITUDE_TARGET with the attitude ignored: body rates.
    Rates(RateSetpoint),
}

impl OffboardSetpoint {
    /// Whether flying it needs a horizontal position estimate.
    pub fn needs_position(&self) -> bool {
        match self {
            OffboardSetpoint::Target(t) => t.needs_position(),
            OffboardSetpoint::Attitude(_) | OffboardSetpoint::Rates(_) => false,
        }
    }
}

/// The offboard state: the stream and what it flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Offboard {
    /// The last streamed setpoint and its arrival, wall clock µs.
    last: Option<(OffboardSetpoint, u64)>,
    /// Mean interval between setpoints, s; `None` until two have come in one stream.
    interval_s: Option<f64>,
    /// The link's wall clock at its last poll, µs.
    wall_us: u64,
    /// A setpoint from inside the vehicle (sim-bridge's experiments): flown as it is,
    /// never lost.
    internal: Option<Setpoint>,
    /// The target flown last tick: velocity axes move it, held axes keep it.
    pos_sp_ned_m: Vector3<f64>,
    /// The velocity an acceleration-alone axis has reached; NaN where the axis flew
    /// something else last tick.
    vel_sp_ned_m_s: Vector3<f64>,
    yaw_sp_rad: f64,
    /// A rate setpoint's reference attitude (body to NED); `None` when the last tick flew
    /// something else, so the next rates start from the vehicle.
    rate_ref: Option<UnitQuaternion<f64>>,
}

impl Default for Offboard {
    fn default() -> Self {
        Offboard {
            last: None,
            interval_s: None,
            wall_us: 0,
            internal: None,
            pos_sp_ned_m: Vector3::zeros(),
            vel_sp_ned_m_s: Vector3::repeat(f64::NAN),
            yaw_sp_rad: 0.0,
            rate_ref: None,
        }
    }
}

impl Offboard {
    /// A streamed setpoint arrived at `wall_us`. A gap longer than `loss_s` starts a new
    /// stream (its rate is measured afresh).
    pub fn receive(&mut self, sp: OffboardSetpoint, wall_us: u64, loss_s: f64) {
        if let Some((_, t)) = self.last {
            let dt_s = wall_us.saturating_sub(t) as f64 * 1e-6;
            self.interval_s = match self.interval_s {
                _ if dt_s > loss_s => None,
                None => Some(dt_s),
                Some(i) => Some(i + RATE_SMOOTHING * (dt_s - i)),
            };
        }
        self.last = Some((sp, wall_us));
        self.wall_us = self.wall_us.max(wall_us);
    }

    /// The link's wall clock now.
    pub fn set_clock(&mut self, wall_us: u64) {
        self.wall_us = self.wall_us.max(wall_us);
    }

    /// Age of the last setpoint, s.
    pub fn age_s(&self) -> Option<f64> {
        self.last
            .map(|(_, t)| self.wall_us.saturating_sub(t) as f64 * 1e-6)
    }

    /// The stream's measured rate, Hz, once two setpoints have come.
    pub fn rate_hz(&self) -> Option<f64> {
        self.interval_s.map(|i| 1.0 / i.max(1e-6))
    }

    pub fn last(&self) -> Option<OffboardSetpoint> {
        self.last.map(|(sp, _)| sp)
    }

    /// Whether the stream may start Offboard: the last setpoint younger than `loss_s`
    /// and than a 2 Hz period (PX4 checks its age against COM_OF_LOSS_T), and the rate,
    /// once measured, above 2 Hz.
    pub fn stream_ok(&self, loss_s: f64) -> bool {
        let fresh = self
            .age_s()
            .is_some_and(|a| a <= loss_s.min(1.0 / MIN_RATE_HZ));
        fresh && self.rate_hz().is_none_or(|r| r > MIN_RATE_HZ)
    }

    /// Whether the stream has been lost: nothing for `loss_s`. An internal setpoint is
    /// never lost.
    pub fn lost(&self, loss_s: f64) -> bool {
        self.internal.is_none() && self.age_s().is_none_or(|a| a > loss_s)
    }

    /// Starts flying the stream from `from` (the target flown so far, or the vehicle).
    pub fn start(&mut self, from: &PositionTarget) {
        self.internal = None;
        self.pos_sp_ned_m = from.pos_ned_m;
        self.vel_sp_ned_m_s = Vector3::repeat(f64::NAN);
        self.yaw_sp_rad = from.yaw_rad;
        self.rate_ref = None;
    }

    /// Flies `sp` from inside the vehicle instead of the stream.
    pub fn set_internal(&mut self, sp: Setpoint) {
        self.internal = Some(sp);
    }

    pub fn is_internal(&self) -> bool {
        self.internal.is_some()
    }

    /// Another mode took over: drop the internal setpoint (the stream is kept, so the
    /// sender can switch back).
    pub fn stop(&mut self) {
        self.internal = None;
    }

    /// This tick's setpoint, the vehicle at `attitude` (body to NED); `max_thrust_n` scales
    /// an attitude or rate setpoint's 0..1 thrust. No allocation: everything is on the
    /// stack.
    pub fn setpoint(
        &mut self,
        nav: &NavState,
        attitude: &UnitQuaternion<f64>,
        dt_s: f64,
        max_thrust_n: f64,
    ) -> Option<Setpoint> {
        if let Some(sp) = self.internal {
            return Some(sp);
        }
        let sp = self.last()?;
        if !matches!(sp, OffboardSetpoint::Target(_)) {
            // The next position setpoint starts from where the vehicle is.
            self.pos_sp_ned_m = nav.pos_ned_m;
            self.vel_sp_ned_m_s = Vector3::repeat(f64::NAN);
            self.yaw_sp_rad = nav.yaw_rad;
        }
        if !matches!(sp, OffboardSetpoint::Rates(_)) {
            self.rate_ref = None;
        }
        match sp {
            OffboardSetpoint::Attitude(a) => Some(Setpoint::Manual {
                q_ref: a.q,
                yaw_rate_rad_s: a.yaw_rate_rad_s,
                vertical: Vertical::Thrust(a.thrust * max_thrust_n),
            }),
            OffboardSetpoint::Rates(r) => {
                let (q_ref, yaw_rate_rad_s) = self.fly_rates(&r, attitude, dt_s);
                Some(Setpoint::Manual {
                    q_ref,
                    yaw_rate_rad_s,
                    vertical: Vertical::Thrust(r.thrust * max_thrust_n),
                })
            }
            OffboardSetpoint::Target(t) => Some(Setpoint::Position(self.fly_target(&t, nav, dt_s))),
        }
    }

    /// The rate setpoint's reference attitude this tick, and its heading rate (NED down,
    /// rad/s: the LQR's feed-forward as the manual modes give it).
    fn fly_rates(
        &mut self,
        r: &RateSetpoint,
        attitude: &UnitQuaternion<f64>,
        dt_s: f64,
    ) -> (UnitQuaternion<f64>, f64) {
        let rate = flown_rates(r);
        let from = self.rate_ref.unwrap_or(*attitude);
        let q = from * UnitQuaternion::from_scaled_axis(rate * dt_s.max(0.0));
        // Within the leash of the vehicle: slerp back onto it when the vehicle lags.
        let lead = attitude.angle_to(&q);
        let q = if lead > RATE_LEAD_RAD {
            attitude
                .try_slerp(&q, RATE_LEAD_RAD / lead, 1e-9)
                .unwrap_or(*attitude)
        } else {
            q
        };
        self.rate_ref = Some(q);
        (q, (q * rate).z)
    }

    fn fly_target(&mut self, t: &TargetSetpoint, nav: &NavState, dt_s: f64) -> PositionTarget {
        let or0 = |v: f64| if v.is_nan() { 0.0 } else { v };
        let mut out = PositionTarget::hold(self.pos_sp_ned_m, self.yaw_sp_rad);
        let mut vel_sp = Vector3::repeat(f64::NAN);
        for i in 0..3 {
            let (p, v, a) = (t.pos_ned_m[i], t.vel_ned_m_s[i], t.acc_ned_m_s2[i]);
            out.vel_ned_m_s[i] = or0(v);
            out.acc_ned_m_s2[i] = or0(a);
            if !p.is_nan() {
                out.pos_ned_m[i] = p;
            } else if !v.is_nan() {
                let here = nav.pos_ned_m[i];
                out.pos_ned_m[i] =
                    (self.pos_sp_ned_m[i] + v * dt_s).clamp(here - LEASH_M, here + LEASH_M);
            } else if !a.is_nan() {
                // Acceleration alone (MAVSDK's set_acceleration_ned): integrated into a
                // velocity and a position target, from the vehicle's own when it starts, so
                // the loop makes the acceleration good against the drag and the thrust
                // model (open-loop, 0.5 m/s² came out 0.38 and the height sank 0.3 m) and
                // zero holds the velocity reached. Both stay within a leash of the vehicle.
                let (p0, v0) = if self.vel_sp_ned_m_s[i].is_nan() {
                    (nav.pos_ned_m[i], nav.vel_ned_m_s[i])
                } else {
                    (self.pos_sp_ned_m[i], self.vel_sp_ned_m_s[i])
                };
                let (here, moving) = (nav.pos_ned_m[i], nav.vel_ned_m_s[i]);
                let v = (v0 + a * dt_s).clamp(moving - LEASH_M_S, moving + LEASH_M_S);
                out.pos_ned_m[i] = (p0 + v * dt_s).clamp(here - LEASH_M, here + LEASH_M);
                out.vel_ned_m_s[i] = v;
                vel_sp[i] = v;
            }
        }
        self.yaw_sp_rad = match (t.yaw_rad, t.yaw_rate_rad_s) {
            (Some(y), _) => wrap_pi(y),
            (None, Some(rate)) => {
                let lead = wrap_pi(self.yaw_sp_rad + rate * dt_s - nav.yaw_rad)
                    .clamp(-YAW_LEAD_RAD, YAW_LEAD_RAD);
                wrap_pi(nav.yaw_rad + lead)
            }
            (None, None) => self.yaw_sp_rad,
        };
        out.yaw_rad = self.yaw_sp_rad;
        self.pos_sp_ned_m = out.pos_ned_m;
        self.vel_sp_ned_m_s = vel_sp;
        out
    }
}

impl FlightCore {
    /// A setpoint from the stream (the link has put it in the local frame). It is flown in
    /// Offboard; before that it counts toward the stream that lets Offboard start.
    pub fn offboard_setpoint(&mut self, sp: OffboardSetpoint, wall_us: u64) {
        self.offboard.receive(sp, wall_us, self.tick.of_loss_s);
    }

    /// The link's wall clock, each poll: the stream's loss is timed on it.
    pub fn set_offboard_clock(&mut self, wall_us: u64) {
        self.offboard.set_clock(wall_us);
    }

    /// The offboard stream: (age of the last setpoint s, rate Hz once measured).
    pub fn offboard_stream(&self) -> Option<(f64, Option<f64>)> {
        Some((self.offboard.age_s()?, self.offboard.rate_hz()))
    }

    /// Whether Offboard flies an attitude setpoint now (ATTITUDE_TARGET echoes it).
    pub fn offboard_flies_attitude(&self) -> bool {
        let attitude = match (self.offboard.internal, self.offboard.last()) {
            (Some(sp), _) => !matches!(sp, Setpoint::Position(_)),
            (None, sp) => matches!(
                sp,
                Some(OffboardSetpoint::Attitude(_) | OffboardSetpoint::Rates(_))
            ),
        };
        self.mode == Mode::Offboard && self.armed && attitude
    }

    /// The body rates Offboard flies now, rad/s (FRD, within ±MAX_RATE_RAD_S as flown),
    /// while it flies a rate setpoint; ATTITUDE_TARGET echoes them.
    pub fn offboard_rates(&self) -> Option<Vector3<f64>> {
        match (
            self.offboard_flies_attitude(),
            self.offboard.internal,
            self.offboard.last(),
        ) {
            (true, None, Some(OffboardSetpoint::Rates(r))) => Some(flown_rates(&r)),
            _ => None,
        }
    }

    /// The rotors' full collective thrust, N: an attitude setpoint's thrust 1.
    pub fn max_thrust_n(&self) -> f64 {
        4.0 * self.ctl.mixer.max_rotor_thrust_n()
    }

    /// DO_SET_MODE to OFFBOARD: only on a live stream, and with a position estimate when
    /// the setpoint needs one (PX4). On the ground it may be chosen before arming.
    pub(super) fn start_offboard(&mut self, now_us: u64) -> Result<(), Refusal> {
        if self.mode == Mode::Offboard && !self.offboard.is_internal() {
            return Ok(());
        }
        if !self.offboard.stream_ok(self.tick.of_loss_s) {
            return Err(Refusal::not_now(
                R::NoSetpointStream,
                "Offboard denied: no setpoint stream (send setpoints faster than 2 Hz first)",
            ));
        }
        let needs_position = self.offboard.last().is_some_and(|sp| sp.needs_position());
        if needs_position && !self.position_source_ok(now_us) {
            return Err(Refusal::not_now(
                R::Other,
                format!(
                    "Offboard denied: no position estimate: {}",
                    self.position_problem(now_us).unwrap_or("none")
                ),
            ));
        }
        let nav = self.nav_state();
        let from = if self.armed && !self.land.landed {
            self.tel.target
        } else {
            PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad)
        };
        self.offboard.start(&from);
        self.runner = None;
        self.mode = Mode::Offboard;
        Ok(())
    }

    /// Offboard without a setpoint for COM_OF_LOSS_T: COM_OBL_RC_ACT. The manual modes
    /// need sticks; without them it holds (and Hold lands without a position source).
    pub(super) fn offboard_loss(&mut self, now_us: u64) {
        if self.mode != Mode::Offboard || !self.offboard.lost(self.tick.of_loss_s) {
            return;
        }
        let wanted = self.tick.obl_act;
        if !self.armed || self.land.landed {
            self.mode = Mode::Idle;
            self.push(Event::OffboardLost(wanted, Mode::Idle));
            return;
        }
        let sticks = self.pilot.sticks.is_some();
        let manual = match wanted {
            OffboardLossAction::Position if self.position_source_ok(now_us) => Some(Mode::Position),
            OffboardLossAction::Position | OffboardLossAction::Altitude => Some(Mode::Altitude),
            OffboardLossAction::Stabilized => Some(Mode::Stabilized),
            _ => None,
        };
        match (manual, wanted) {
            (Some(mode), _) if sticks => self.enter_manual(mode),
            (_, OffboardLossAction::Return) => {
                self.failsafe(FailsafeAction::Return, KillReason::Commanded, now_us);
            }
            (_, OffboardLossAction::Land) => {
                self.failsafe(FailsafeAction::Land, KillReason::Commanded, now_us);
            }
            _ => {
                self.failsafe(FailsafeAction::Hold, KillReason::Commanded, now_us);
            }
        }
        self.offboard.stop();
        self.push(Event::OffboardLost(wanted, self.mode));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nav(pos: Vector3<f64>, yaw: f64) -> NavState {
        NavState {
            pos_ned_m: pos,
            vel_ned_m_s: Vector3::zeros(),
            yaw_rad: yaw,
            landed: false,
        }
    }

    fn target(pos: [f64; 3], vel: [f64; 3]) -> OffboardSetpoint {
        OffboardSetpoint::Target(TargetSetpoint {
            pos_ned_m: Vector3::from(pos),
            vel_ned_m_s: Vector3::from(vel),
            acc_ned_m_s2: Vector3::repeat(f64::NAN),
            yaw_rad: None,
            yaw_rate_rad_s: None,
        })
    }

    const N: f64 = f64::NAN;

    fn position(sp: Option<Setpoint>) -> PositionTarget {
        match sp {
            Some(Setpoint::Position(t)) => t,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_stream_gate_needs_a_fresh_setpoint_and_more_than_2_hz() {
        let mut o = Offboard::default();
        assert!(!o.stream_ok(1.0), "nothing sent");
        // One setpoint, just now: PX4 checks only its age.
        o.receive(target([0.0; 3], [N; 3]), 1_000_000, 1.0);
        assert!(o.stream_ok(1.0));
        // 0.6 s old: older than a 2 Hz period.
        o.set_clock(1_600_000);
        assert!(!o.stream_ok(1.0));
        // A 1 Hz stream, its last setpoint fresh: too slow.
        let mut slow = Offboard::default();
        for k in 0..5 {
            slow.receive(target([0.0; 3], [N; 3]), k * 1_000_000, 2.0);
        }
        assert!((slow.rate_hz().unwrap() - 1.0).abs() < 1e-9);
        assert!(!slow.stream_ok(2.0));
        // 2.5 Hz passes, 1.8 Hz does not, its last setpoint as fresh.
        let mut ok = Offboard::default();
        let mut under = Offboard::default();
        for k in 0..20 {
            ok.receive(target([0.0; 3], [N; 3]), k * 400_000, 1.0);
            under.receive(target([0.0; 3], [N; 3]), k * 550_000, 1.0);
        }
        assert!(ok.stream_ok(1.0));
        assert!(!under.stream_ok(1.0));
        // A gap longer than COM_OF_LOSS_T starts a new stream: the old rate is forgotten.
        slow.receive(target([0.0; 3], [N; 3]), 10_000_000, 2.0);
        assert_eq!(slow.rate_hz(), None);
        // Loss is its age past COM_OF_LOSS_T; an internal setpoint is never lost.
        assert!(!ok.lost(1.0));
        ok.set_clock(19 * 400_000 + 1_000_001);
        assert!(ok.lost(1.0));
        ok.set_internal(Setpoint::Position(PositionTarget::hold(
            Vector3::zeros(),
            0.0,
        )));
        assert!(!ok.lost(1.0));
        assert!(Offboard::default().lost(1.0));
    }

    #[test]
    fn a_velocity_moves_the_target_from_where_it_was_within_the_leash() {
        let mut o = Offboard::default();
        o.start(&PositionTarget::hold(Vector3::new(1.0, 2.0, -2.5), 0.3));
        o.receive(target([N, N, N], [1.0, -0.5, 0.0]), 0, 1.0);
        let here = nav(Vector3::new(1.0, 2.0, -2.5), 0.3);
        let mut t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        assert!((t.pos_ned_m - Vector3::new(1.1, 1.95, -2.5)).norm() < 1e-12);
        assert_eq!(t.vel_ned_m_s, Vector3::new(1.0, -0.5, 0.0));
        assert_eq!(t.acc_ned_m_s2, Vector3::zeros());
        assert_eq!(t.yaw_rad, 0.3, "no yaw given: the heading is kept");
        // A vehicle that does not follow: the target stops a leash ahead of it.
        for _ in 0..100 {
            t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        }
        assert!((t.pos_ned_m.x - 2.0).abs() < 1e-12 && (t.pos_ned_m.y - 1.0).abs() < 1e-12);
        // Velocity with a height: z flies the position, x and y the velocity.
        o.receive(target([N, N, -3.0], [0.5, 0.0, N]), 0, 1.0);
        let t = position(o.setpoint(
            &nav(Vector3::new(2.0, 1.0, -2.5), 0.3),
            &UnitQuaternion::identity(),
            0.1,
            20.0,
        ));
        assert_eq!(t.pos_ned_m.z, -3.0);
        assert_eq!(t.vel_ned_m_s.z, 0.0);
        assert!((t.pos_ned_m.x - 2.05).abs() < 1e-12);
    }

    #[test]
    fn positions_velocity_feed_forward_and_held_axes() {
        let mut o = Offboard::default();
        o.start(&PositionTarget::hold(Vector3::new(0.0, 0.0, -1.0), 0.0));
        let here = nav(Vector3::new(0.0, 0.0, -1.0), 0.0);
        // Position only.
        o.receive(target([2.0, 0.0, -2.5], [N; 3]), 0, 1.0);
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.01, 20.0));
        assert_eq!(t.pos_ned_m, Vector3::new(2.0, 0.0, -2.5));
        assert_eq!(t.vel_ned_m_s, Vector3::zeros());
        // Position, velocity and acceleration feed-forward, yaw.
        let mut full = TargetSetpoint {
            pos_ned_m: Vector3::new(3.0, 1.0, -2.0),
            vel_ned_m_s: Vector3::new(0.5, 0.0, 0.1),
            acc_ned_m_s2: Vector3::new(0.2, 0.0, 0.0),
            yaw_rad: Some(1.0),
            yaw_rate_rad_s: None,
        };
        o.receive(OffboardSetpoint::Target(full), 0, 1.0);
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.01, 20.0));
        assert_eq!(t.pos_ned_m, full.pos_ned_m);
        assert_eq!(t.vel_ned_m_s, full.vel_ned_m_s);
        assert_eq!(t.acc_ned_m_s2, full.acc_ned_m_s2);
        assert_eq!(t.yaw_rad, 1.0);
        // z alone: x and y keep their last target.
        o.receive(target([N, N, -4.0], [N; 3]), 0, 1.0);
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.01, 20.0));
        assert_eq!(t.pos_ned_m, Vector3::new(3.0, 1.0, -4.0));
        // Yaw rate: the heading setpoint turns at it, leading the heading by at most 0.5 rad.
        full.yaw_rad = None;
        full.yaw_rate_rad_s = Some(1.0);
        o.receive(OffboardSetpoint::Target(full), 0, 1.0);
        let t = position(o.setpoint(
            &nav(here.pos_ned_m, 1.0),
            &UnitQuaternion::identity(),
            0.1,
            20.0,
        ));
        assert!((t.yaw_rad - 1.1).abs() < 1e-12, "{}", t.yaw_rad);
        for _ in 0..50 {
            o.setpoint(
                &nav(here.pos_ned_m, 1.0),
                &UnitQuaternion::identity(),
                0.1,
                20.0,
            );
        }
        let t = position(o.setpoint(
            &nav(here.pos_ned_m, 1.0),
            &UnitQuaternion::identity(),
            0.1,
            20.0,
        ));
        assert!((t.yaw_rad - 1.5).abs() < 1e-12, "{}", t.yaw_rad);
    }

    #[test]
    fn an_acceleration_alone_is_integrated_from_where_the_vehicle_is_and_how_it_moves() {
        let mut o = Offboard::default();
        o.start(&PositionTarget::hold(Vector3::new(0.0, 0.0, -2.0), 0.4));
        // x and y an acceleration alone, z a height.
        o.receive(
            OffboardSetpoint::Target(TargetSetpoint {
                pos_ned_m: Vector3::new(N, N, -2.0),
                vel_ned_m_s: Vector3::repeat(N),
                acc_ned_m_s2: Vector3::new(0.5, -0.2, N),
                yaw_rad: None,
                yaw_rate_rad_s: None,
            }),
            0,
            1.0,
        );
        assert!(o.last().unwrap().needs_position());
        let mut here = nav(Vector3::new(0.3, -0.1, -2.1), 0.4);
        here.vel_ned_m_s = Vector3::new(0.8, -0.3, 0.05);
        // The first tick starts from the vehicle's position and velocity, not the old target.
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        let v1 = Vector3::new(0.85, -0.32, 0.0);
        assert!((t.vel_ned_m_s - v1).norm() < 1e-12, "{:?}", t.vel_ned_m_s);
        let p1 = Vector3::new(0.3 + 0.085, -0.1 - 0.032, -2.0);
        assert!((t.pos_ned_m - p1).norm() < 1e-12, "{:?}", t.pos_ned_m);
        assert_eq!(t.acc_ned_m_s2, Vector3::new(0.5, -0.2, 0.0));
        assert_eq!(t.yaw_rad, 0.4);
        // Then from its own target: the velocity climbs by the acceleration...
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        assert!((t.vel_ned_m_s.x - 0.9).abs() < 1e-12 && (t.vel_ned_m_s.y + 0.34).abs() < 1e-12);
        // ...but no further than 1 m/s from the vehicle's, nor the target 1 m from it.
        for _ in 0..100 {
            o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0);
        }
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        assert!((t.vel_ned_m_s.x - 1.8).abs() < 1e-12, "{:?}", t.vel_ned_m_s);
        assert!((t.pos_ned_m.x - 1.3).abs() < 1e-12, "{:?}", t.pos_ned_m);
        // A velocity next starts from where the acceleration's target was.
        o.receive(target([N, N, -2.0], [0.0, 0.0, N]), 0, 1.0);
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        assert!((t.pos_ned_m.x - 1.3).abs() < 1e-12);
        // Back to an acceleration: it starts again from the vehicle.
        o.receive(
            OffboardSetpoint::Target(TargetSetpoint {
                pos_ned_m: Vector3::repeat(N),
                vel_ned_m_s: Vector3::repeat(N),
                acc_ned_m_s2: Vector3::zeros(),
                yaw_rad: None,
                yaw_rate_rad_s: None,
            }),
            0,
            1.0,
        );
        let t = position(o.setpoint(&here, &UnitQuaternion::identity(), 0.1, 20.0));
        assert!((t.vel_ned_m_s - here.vel_ned_m_s).norm() < 1e-12);
    }

    #[test]
    fn an_attitude_flies_with_its_thrust_scaled_to_the_rotors() {
        let mut o = Offboard::default();
        let q = nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.0, 0.5);
        o.receive(
            OffboardSetpoint::Attitude(AttitudeSetpoint {
                q,
                thrust: 0.5,
                yaw_rate_rad_s: 0.2,
            }),
            0,
            1.0,
        );
        assert!(!o.last().unwrap().needs_position());
        let sp = o.setpoint(
            &nav(Vector3::new(1.0, 0.0, -2.0), 0.5),
            &UnitQuaternion::identity(),
            0.01,
            30.0,
        );
        assert_eq!(
            sp,
            Some(Setpoint::Manual {
                q_ref: q,
                yaw_rate_rad_s: 0.2,
                vertical: Vertical::Thrust(15.0),
            })
        );
        // An internal setpoint wins and is flown unchanged.
        let hold = Setpoint::Position(PositionTarget::hold(Vector3::zeros(), 0.0));
        o.set_internal(hold);
        assert_eq!(
            o.setpoint(
                &nav(Vector3::zeros(), 0.0),
                &UnitQuaternion::identity(),
                0.01,
                30.0
            ),
            Some(hold)
        );
        o.stop();
        assert!(matches!(
            o.setpoint(
                &nav(Vector3::zeros(), 0.0),
                &UnitQuaternion::identity(),
                0.01,
                30.0
            ),
            Some(Setpoint::Manual { .. })
        ));
    }

    fn manual(sp: Option<Setpoint>) -> (UnitQuaternion<f64>, f64, Vertical) {
        match sp {
            Some(Setpoint::Manual {
                q_ref,
                yaw_rate_rad_s,
                vertical,
            }) => (q_ref, yaw_rate_rad_s, vertical),
            other => panic!("{other:?}"),
        }
    }

    fn rates(n: f64, e: f64, d: f64) -> OffboardSetpoint {
        OffboardSetpoint::Rates(RateSetpoint {
            rate_rad_s: Vector3::new(n, e, d),
            thrust: 0.5,
        })
    }

    #[test]
    fn body_rates_integrate_a_reference_from_the_vehicles_attitude_within_a_leash() {
        let mut o = Offboard::default();
        let here = nav(Vector3::new(0.0, 0.0, -2.0), 0.3);
        let q0 = UnitQuaternion::from_euler_angles(0.1, -0.05, 0.3);
        o.receive(rates(0.5, 0.0, 0.0), 0, 1.0);
        assert!(!o.last().unwrap().needs_position());
        // A vehicle that tracks the reference: after 1 s it has rolled 0.5 rad in its body.
        let mut q = q0;
        for _ in 0..100 {
            let (q_ref, _, vertical) = manual(o.setpoint(&here, &q, 0.01, 30.0));
            assert_eq!(vertical, Vertical::Thrust(15.0));
            q = q_ref;
        }
        let want = q0 * UnitQuaternion::from_scaled_axis(Vector3::new(0.5, 0.0, 0.0));
        assert!(q.angle_to(&want) < 1e-9, "{}", q.angle_to(&want));
        // A vehicle that does not follow: the reference stops RATE_LEAD_RAD ahead of it.
        o.receive(rates(2.0, 0.0, 0.0), 0, 1.0);
        let mut q_ref = q;
        for _ in 0..100 {
            q_ref = manual(o.setpoint(&here, &q, 0.01, 30.0)).0;
        }
        assert!((q.angle_to(&q_ref) - RATE_LEAD_RAD).abs() < 1e-9);
        // An attitude setpoint between: the next rates start from the vehicle again.
        o.receive(
            OffboardSetpoint::Attitude(AttitudeSetpoint {
                q: q0,
                thrust: 0.5,
                yaw_rate_rad_s: 0.0,
            }),
            0,
            1.0,
        );
        manual(o.setpoint(&here, &q, 0.01, 30.0));
        o.receive(rates(0.0, 0.0, 0.0), 0, 1.0);
        assert!(manual(o.setpoint(&here, &q, 0.01, 30.0)).0.angle_to(&q) < 1e-12);
    }

    #[test]
    fn a_body_yaw_rate_is_the_heading_rate_when_level_and_rates_are_bounded() {
        let mut o = Offboard::default();
        let here = nav(Vector3::zeros(), 0.0);
        let level = UnitQuaternion::identity();
        o.receive(rates(0.0, 0.0, 0.3), 0, 1.0);
        let (q_ref, yaw_rate, _) = manual(o.setpoint(&here, &level, 0.01, 30.0));
        assert!((yaw_rate - 0.3).abs() < 1e-12, "{yaw_rate}");
        assert!((q_ref.angle() - 0.003).abs() < 1e-12);
        // 100 rad/s is flown as 220°/s.
        let mut o = Offboard::default();
        o.receive(rates(100.0, 0.0, 0.0), 0, 1.0);
        let (q_ref, _, _) = manual(o.setpoint(&here, &level, 0.01, 30.0));
        assert!((q_ref.angle() - MAX_RATE_RAD_S * 0.01).abs() < 1e-12);
    }
}
