//! The pilot: where the sticks come from (receiver or MANUAL_CONTROL), the mode switch,
//! the stick override of the automatic modes, and the manual modes' setpoints.

use super::types::{wrap_pi, Event, IgnoredWhy, Mode, Setpoint, StickSource, Vertical};
use crate::manual::{slew2, switch_position, tilt_attitude, ManualConfig, Sticks};
use crate::mission::{NavState, PositionTarget};
use crate::types::RcInput;
use nalgebra::{Vector2, Vector3};

/// The manual modes' own setpoint state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ManualState {
    /// Heading setpoint, rad.
    yaw_rad: f64,
    /// Height setpoint, NED down, m.
    z_sp_m: f64,
    /// Position mode's horizontal position and velocity setpoints, NED.
    pos_sp_ne_m: Vector2<f64>,
    vel_sp_ne_m_s: Vector2<f64>,
    /// Climb-rate setpoint after the acceleration limits, m/s, up positive.
    climb_m_s: f64,
}

impl ManualState {
    pub fn at(nav: &NavState) -> Self {
        ManualState {
            yaw_rad: nav.yaw_rad,
            z_sp_m: nav.pos_ned_m.z,
            pos_sp_ne_m: nav.pos_ned_m.xy(),
            vel_sp_ne_m_s: nav.vel_ned_m_s.xy(),
            climb_m_s: -nav.vel_ned_m_s.z,
        }
    }
}

/// The height setpoint stays this close to the vehicle, m: a climb the rotors cannot
/// follow does not wind up a jump for later.
const Z_LEASH_M: f64 = 0.5;
/// Position mode's horizontal setpoint stays this close to the vehicle, m.
const XY_LEASH_M: f64 = 1.0;
/// The heading setpoint leads the heading by at most this, rad.
const YAW_LEAD_RAD: f64 = 0.5;
/// Throttle at or below this is "low" for arming and stays idle on the ground (0..1).
pub const THROTTLE_LOW: f64 = 0.1;

pub struct Pilot {
    pub cfg: ManualConfig,
    pub man: ManualState,
    /// The sticks of the source in use this tick.
    pub sticks: Option<Sticks>,
    pub stick_source: Option<StickSource>,
    /// The last MANUAL_CONTROL sticks and their wall-clock age, s (from the link).
    pub gcs_sticks: Option<Sticks>,
    pub gcs_sticks_age_s: Option<f64>,
    /// The automatic mode and the sticks when it began: an override compares with these.
    override_base: Option<(Mode, Sticks)>,
    /// The mode switch's last position (1..3).
    switch_pos: Option<u8>,
    /// A manual mode lost its sticks and NAV_RCL_ACT acted; cleared when sticks return.
    pub failsafe: bool,
    /// Both sources live: the receiver's sticks when MANUAL_CONTROL came, and why the
    /// receiver keeps them, if it does (moved since, or flying a manual mode then).
    rest: Option<(Sticks, Option<IgnoredWhy>)>,
    /// The live source not flown, and why (announced when it changes).
    ignored: Option<(StickSource, IgnoredWhy)>,
}

/// What decides the stick source: which sources are live, COM_RC_IN_MODE, the flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sources {
    pub rc_fresh: bool,
    pub gcs_fresh: bool,
    pub rc_in_mode: u8,
    /// In a manual mode, armed and in the air.
    pub manual_flying: bool,
}

impl Pilot {
    pub fn new(cfg: ManualConfig) -> Self {
        Pilot {
            cfg,
            man: ManualState {
                yaw_rad: 0.0,
                z_sp_m: 0.0,
                pos_sp_ne_m: Vector2::zeros(),
                vel_sp_ne_m_s: Vector2::zeros(),
                climb_m_s: 0.0,
            },
            sticks: None,
            stick_source: None,
            gcs_sticks: None,
            gcs_sticks_age_s: None,
            override_base: None,
            switch_pos: None,
            failsafe: false,
            rest: None,
            ignored: None,
        }
    }

    /// Whether MANUAL_CONTROL is younger than MAN_LOSS_T.
    pub fn gcs_fresh(&self, man_loss_s: f64) -> bool {
        self.gcs_sticks.is_some() && self.gcs_sticks_age_s.is_some_and(|a| a <= man_loss_s)
    }

    /// Picks this tick's stick source; the events when it, or the source ignored, changed.
    ///
    /// COM_RC_IN_MODE 2 (the default) lets MANUAL_CONTROL fly while the receiver's sticks
    /// rest where they were when it came: a simulator's or a parked transmitter then does not
    /// hold the vehicle's throttle low against a script. A stick moved more than
    /// COM_RC_STICK_OV takes the receiver back until MANUAL_CONTROL stops; a receiver flying
    /// a manual mode keeps the sticks. The kill switch is read whatever the source.
    pub fn select(&mut self, rc: Option<RcInput>, src: Sources) -> [Option<Event>; 2] {
        use IgnoredWhy::*;
        use StickSource::{Gcs, Rc};
        let rc_sticks = rc.filter(|_| src.rc_fresh).map(|rc| Sticks::from_rc(&rc));
        let both = rc_sticks.is_some() && src.gcs_fresh;
        if !both {
            self.rest = None;
        }
        let (source, ignored) = match src.rc_in_mode {
            0 => (
                rc_sticks.map(|_| Rc),
                src.gcs_fresh.then_some((Gcs, ReceiverOnly)),
            ),
            1 => (
                src.gcs_fresh.then_some(Gcs),
                rc_sticks.map(|_| (Rc, ManualControlOnly)),
            ),
            _ if !both => (rc_sticks.map(|_| Rc).or(src.gcs_fresh.then_some(Gcs)), None),
            3 => {
                let first = self.stick_source.unwrap_or(Rc);
                let other = if first == Rc { Gcs } else { Rc };
                (Some(first), Some((other, KeptFirst)))
            }
            _ => {
                let s = rc_sticks.unwrap_or(Sticks::CENTRED);
                let flying = src.manual_flying && self.stick_source == Some(Rc);
                let (base, mut kept) = *self
                    .rest
                    .get_or_insert((s, flying.then_some(ReceiverFlying)));
                if kept.is_none() && s.moved_from(&base) > self.cfg.override_deflection {
                    kept = Some(ReceiverMoved);
                }
                self.rest = Some((base, kept));
                match kept {
                    Some(why) => (Some(Rc), Some((Gcs, why))),
                    None => (Some(Gcs), Some((Rc, ReceiverResting))),
                }
            }
        };
        self.sticks = match source {
            Some(Rc) => rc_sticks,
            Some(Gcs) => self.gcs_sticks,
            None => None,
        };
        let mut out = [None, None];
        if source != self.stick_source {
            self.stick_source = source;
            self.override_base = None;
            out[0] = Some(Event::StickSource(source));
        }
        if ignored != self.ignored {
            self.ignored = ignored;
            out[1] = ignored.map(|(s, why)| Event::SticksIgnored(s, why));
        }
        out
    }

    /// The mode switch's new position (1..3) when it moved: it acts when it moves (PX4),
    /// so DO_SET_MODE still works around it.
    pub fn switch_moved(
        &mut self,
        rc: Option<RcInput>,
        rc_live: bool,
        channel: usize,
    ) -> Option<u8> {
        let pos = rc
            .filter(|_| rc_live && channel != 0)
            .and_then(|rc| rc.channel_us(channel))
            .map(switch_position)?;
        if self.switch_pos == Some(pos) {
            return None;
        }
        self.switch_pos = Some(pos);
        Some(pos)
    }

    /// Whether the sticks moved far enough from where they were when automatic `mode`
    /// began to take over (COM_RC_OVERRIDE); `overridable` and `flying` gate it.
    pub fn overrides(&mut self, mode: Mode, overridable: bool, flying: bool) -> bool {
        if !overridable {
            self.override_base = None;
            return false;
        }
        let Some(s) = self.sticks.filter(|_| flying) else {
            return false;
        };
        match self.override_base {
            Some((m, base)) if m == mode => self.cfg.overrides(&s, &base),
            _ => {
                self.override_base = Some((mode, s));
                false
            }
        }
    }

    /// Whether a manual mode in flight (`manual_flying`) has just lost its sticks: the
    /// failsafe fires once, and is cleared when sticks return.
    pub fn sticks_lost(&mut self, manual_flying: bool) -> bool {
        if self.sticks.is_some() {
            self.failsafe = false;
            return false;
        }
        if manual_flying && !self.failsafe {
            self.failsafe = true;
            return true;
        }
        false
    }

    /// Enters a manual mode from wherever the vehicle is: setpoints start at the vehicle,
    /// the horizontal velocity setpoint at its velocity so Position brakes smoothly.
    pub fn enter(&mut self, nav: &NavState) {
        self.man = ManualState::at(nav);
        self.override_base = None;
    }

    /// The pilot asks to descend: lets the land detector end a manual flight.
    pub fn descending(&self, mode: Mode) -> bool {
        let s = self.sticks.unwrap_or(Sticks::CENTRED);
        match mode {
            Mode::Stabilized => s.throttle < 0.5 - 0.5 * self.cfg.deadzone,
            Mode::Altitude | Mode::Position => self.cfg.climb_rate_m_s(&s) < 0.0,
            _ => false,
        }
    }

    /// Position mode's setpoint after the geofence's limit: the stick state follows it, so
    /// a release does not spring back out.
    pub fn fence_limited(&mut self, t: &PositionTarget) {
        self.man.pos_sp_ne_m = t.pos_ned_m.xy();
        self.man.vel_sp_ne_m_s = t.vel_ned_m_s.xy();
        self.man.z_sp_m = t.pos_ned_m.z;
        self.man.climb_m_s = -t.vel_ned_m_s.z;
    }

    /// The manual modes' setpoint from the sticks.
    pub fn setpoint(
        &mut self,
        mode: Mode,
        landed: bool,
        nav: &NavState,
        dt_s: f64,
        hover_n: f64,
        max_n: f64,
    ) -> Option<Setpoint> {
        let s = self.sticks.unwrap_or(Sticks::CENTRED);
        let c = self.cfg;
        let climb = c.climb_rate_m_s(&s);
        if landed {
            // On the ground: idle until the pilot asks to go up, setpoints at the vehicle.
            self.man = ManualState::at(nav);
            let up = match mode {
                Mode::Stabilized => s.throttle > THROTTLE_LOW,
                _ => climb > 0.0,
            };
            if !up {
                return None;
            }
        }
        let yaw_rate = c.yaw_rate_rad_s(&s);
        let lead = wrap_pi(self.man.yaw_rad + yaw_rate * dt_s - nav.yaw_rad)
            .clamp(-YAW_LEAD_RAD, YAW_LEAD_RAD);
        self.man.yaw_rad = wrap_pi(nav.yaw_rad + lead);
        let mut climb_acc = 0.0;
        if mode != Mode::Stabilized {
            // The climb setpoint speeds up and brakes within MPC_ACC_UP_MAX / _DOWN_MAX, so
            // the height loop tracks it instead of lagging and catching up.
            let dv = if climb > self.man.climb_m_s {
                c.acc_up_m_s2
            } else {
                c.acc_down_m_s2
            } * dt_s;
            let climb = self.man.climb_m_s + (climb - self.man.climb_m_s).clamp(-dv, dv);
            climb_acc = (climb - self.man.climb_m_s) / dt_s;
            self.man.climb_m_s = climb;
            let z = self.man.z_sp_m - climb * dt_s;
            self.man.z_sp_m = z.clamp(nav.pos_ned_m.z - Z_LEASH_M, nav.pos_ned_m.z + Z_LEASH_M);
        }
        match mode {
            Mode::Stabilized => Some(Setpoint::Manual {
                q_ref: tilt_attitude(&c.tilt_rad(&s), self.man.yaw_rad),
                yaw_rate_rad_s: yaw_rate,
                vertical: Vertical::Thrust(c.stabilized_thrust_n(&s, hover_n, max_n)),
            }),
            Mode::Altitude => Some(Setpoint::Manual {
                q_ref: tilt_attitude(&c.tilt_rad(&s), self.man.yaw_rad),
                yaw_rate_rad_s: yaw_rate,
                vertical: Vertical::Climb {
                    z_sp_m: self.man.z_sp_m,
                    climb_m_s: self.man.climb_m_s,
                    climb_acc_m_s2: climb_acc,
                },
            }),
            _ => {
                let wanted = c.velocity_ned_m_s(&s, self.man.yaw_rad);
                let v = slew2(&self.man.vel_sp_ne_m_s, &wanted, c.acc_hor_m_s2 * dt_s);
                let acc = (v - self.man.vel_sp_ne_m_s) / dt_s;
                self.man.vel_sp_ne_m_s = v;
                let here = nav.pos_ned_m.xy();
                let mut p = self.man.pos_sp_ne_m + v * dt_s;
                let off = p - here;
                if off.norm() > XY_LEASH_M {
                    p = here + off * (XY_LEASH_M / off.norm());
                }
                self.man.pos_sp_ne_m = p;
                Some(Setpoint::Position(PositionTarget {
                    pos_ned_m: Vector3::new(p.x, p.y, self.man.z_sp_m),
                    vel_ned_m_s: Vector3::new(v.x, v.y, -self.man.climb_m_s),
                    acc_ned_m_s2: Vector3::new(acc.x, acc.y, -climb_acc),
                    yaw_rad: self.man.yaw_rad,
                }))
            }
        }
    }
}
