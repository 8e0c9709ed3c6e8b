//! Take-off / hold / waypoint / land sequencing, as a pure state machine: each tick it takes
//! the time and the estimated state and returns the position setpoint (with velocity and
//! acceleration feed-forward) and any progress events.
//!
//! Every move is a straight line flown on a trapezoidal velocity profile, so the setpoint
//! itself never steps: with the overdamped position loop this gives take-offs and landings
//! without overshoot. A move with a horizontal part has its acceleration ramped as well
//! (MPC_JERK_AUTO), because the thrust has to be tilted to follow it.

// The data types and file formats live in the protocol crate, shared with the ground station.
pub use link_protocol::mission::{
    file, formats, plan, wpl, yaw_turn, HoldAt, Mission, MissionError, MissionItem, SpeedChange,
    YawDirection, MAX_ITEMS, MAX_SPEED_M_S, SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT,
};

use nalgebra::Vector3;

/// A turn in place is reached when the heading is this close to its end, rad (5°).
pub const YAW_ACCEPT_RAD: f64 = 0.087;

/// Where a mission is, as MISSION_CURRENT reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MissionState {
    /// Loaded, not flown yet (or started again from the beginning).
    NotStarted,
    /// Being flown in Mission mode.
    Active,
    /// Left mid-mission (Hold, another mode, a failsafe): a start resumes `current`.
    Paused,
    /// The last item is done.
    Complete,
}

/// The stored mission's progress: the item flown or to resume, and the state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MissionProgress {
    pub current: usize,
    pub state: MissionState,
}

impl Default for MissionProgress {
    fn default() -> Self {
        MissionProgress {
            current: 0,
            state: MissionState::NotStarted,
        }
    }
}

/// Speeds set by DO_CHANGE_SPEED (mission items or the command), m/s; `None` flies the
/// MIS_* default.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Speeds {
    pub cruise_m_s: Option<f64>,
    pub climb_m_s: Option<f64>,
    pub descent_m_s: Option<f64>,
}

impl Speeds {
    /// A DO_CHANGE_SPEED of SPEED_TYPE `speed_type` (0 air and 1 ground both set the
    /// horizontal speed: there is no airspeed sensor).
    pub fn apply(&mut self, speed_type: u8, change: SpeedChange) {
        let slot = match speed_type {
            SPEED_TYPE_CLIMB => &mut self.climb_m_s,
            SPEED_TYPE_DESCENT => &mut self.descent_m_s,
            _ => &mut self.cruise_m_s,
        };
        match change {
            SpeedChange::Keep => {}
            SpeedChange::Default => *slot = None,
            SpeedChange::Set(v) => *slot = Some(v.min(MAX_SPEED_M_S)),
        }
    }

    /// The speeds in force at item `index`: `self` changed by the speed items before it,
    /// so a resumed mission flies what it would have flown.
    pub fn at_item(mut self, mission: &Mission, index: usize) -> Self {
        for item in mission.items().iter().take(index) {
            if let MissionItem::ChangeSpeed { speed_type, speed } = *item {
                self.apply(speed_type, speed);
            }
        }
        self
    }
}

/// How a mission starts: at which item, after which automatic take-off, at which speeds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StartAt {
    pub index: usize,
    /// On the ground with a waypoint first: climb straight up this high above home first.
    pub takeoff_alt_m: Option<f64>,
    pub speeds: Speeds,
}

/// Speeds and tolerances (parameters MIS_*).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionConfig {
    pub climb_speed_m_s: f64,
    pub land_speed_m_s: f64,
    pub cruise_speed_m_s: f64,
    pub accel_m_s2: f64,
    /// Jerk of horizontal legs, m/s³ (MPC_JERK_AUTO): their acceleration ramps over
    /// `accel_m_s2 / jerk_m_s3`; 0 steps it.
    pub jerk_m_s3: f64,
    pub acceptance_m: f64,
    /// A take-off is reached when the altitude is this close, m (the report's 2 cm).
    pub takeoff_tolerance_m: f64,
    pub yaw_rate_rad_s: f64,
    /// A return to launch first climbs to this height above home if lower, m (RTL_RETURN_ALT).
    pub rtl_return_alt_m: f64,
}

impl MissionConfig {
    /// A slow, tight profile (0.5 m/s, 1 m/s², 5 cm acceptance, 2 cm take-off tolerance)
    /// that the sequencer's tests and its benchmark fly.
    pub const SLOW: MissionConfig = MissionConfig {
        climb_speed_m_s: 0.5,
        land_speed_m_s: 0.2,
        cruise_speed_m_s: 0.5,
        accel_m_s2: 1.0,
        jerk_m_s3: 2.0,
        acceptance_m: 0.05,
        takeoff_tolerance_m: 0.02,
        yaw_rate_rad_s: 1.0,
        rtl_return_alt_m: 1.0,
    };
}

/// The setpoint handed to the position controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionTarget {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub acc_ned_m_s2: Vector3<f64>,
    pub yaw_rad: f64,
}

impl PositionTarget {
    pub fn hold(pos_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        PositionTarget {
            pos_ned_m,
            vel_ned_m_s: Vector3::zeros(),
            acc_ned_m_s2: Vector3::zeros(),
            yaw_rad,
        }
    }
}

/// Estimated state the sequencer needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub yaw_rad: f64,
    /// The land detector's verdict.
    pub landed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionStatus {
    pub target: PositionTarget,
    /// Index of the item being flown.
    pub current: usize,
    /// Set on the tick an item is reached (MISSION_ITEM_REACHED).
    pub reached: Option<usize>,
    /// Descending to land: the caller disarms on touchdown.
    pub landing: bool,
    /// Every item is done.
    pub finished: bool,
}

/// Distance, speed and acceleration along a trapezoidal (or triangular) profile at time t.
pub fn trapezoid(dist_m: f64, v_max: f64, a_max: f64, t_s: f64) -> (f64, f64, f64) {
    if dist_m <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let (t_acc, v_peak, t_cruise, t_total) = trapezoid_times(dist_m, v_max, a_max);
    let d_acc = 0.5 * a_max * t_acc * t_acc;
    let t = t_s.max(0.0);
    if t < t_acc {
        (0.5 * a_max * t * t, a_max * t, a_max)
    } else if t < t_acc + t_cruise {
        (d_acc + v_peak * (t - t_acc), v_peak, 0.0)
    } else if t < t_total {
        let r = t_total - t;
        (dist_m - 0.5 * a_max * r * r, a_max * r, -a_max)
    } else {
        (dist_m, 0.0, 0.0)
    }
}

/// The trapezoid's timing: (acceleration time, peak speed, cruise time, total time).
fn trapezoid_times(dist_m: f64, v_max: f64, a_max: f64) -> (f64, f64, f64, f64) {
    let t_acc = v_max / a_max;
    let (t_acc, v_peak) = if a_max * t_acc * t_acc > dist_m {
        let t = (dist_m / a_max).sqrt();
        (t, a_max * t)
    } else {
        (t_acc, v_max)
    };
    let t_cruise = (dist_m - a_max * t_acc * t_acc) / v_peak;
    (t_acc, v_peak, t_cruise, 2.0 * t_acc + t_cruise)
}

/// The time integral of [`trapezoid`]'s distance from 0 to `t_s`, m·s.
fn trapezoid_integral(dist_m: f64, v_max: f64, a_max: f64, t_s: f64) -> f64 {
    if dist_m <= 0.0 || t_s <= 0.0 {
        return 0.0;
    }
    let (t_acc, v_peak, t_cruise, t_total) = trapezoid_times(dist_m, v_max, a_max);
    let d_acc = 0.5 * a_max * t_acc * t_acc;
    let s_acc = |t: f64| a_max * t * t * t / 6.0;
    let s_cruise = |t: f64| s_acc(t_acc) + d_acc * (t - t_acc) + 0.5 * v_peak * (t - t_acc).powi(2);
    let t_dec = t_acc + t_cruise;
    let s_dec = |t: f64| {
        let r = t_total - t;
        s_cruise(t_dec) + dist_m * (t - t_dec) - a_max / 6.0 * (t_acc.powi(3) - r.powi(3))
    };
    if t_s < t_acc {
        s_acc(t_s)
    } else if t_s < t_dec {
        s_cruise(t_s)
    } else if t_s < t_total {
        s_dec(t_s)
    } else {
        s_dec(t_total) + dist_m * (t_s - t_total)
    }
}

/// [`trapezoid`] averaged over the last `window_s`: the same distance with the
/// acceleration ramped over `window_s` (jerk a_max / window_s), so the tilt is asked to
/// change at a rate the attitude loop can follow. Ends `window_s` later than the trapezoid.
pub fn smooth_trapezoid(
    dist_m: f64,
    v_max: f64,
    a_max: f64,
    window_s: f64,
    t_s: f64,
) -> (f64, f64, f64) {
    if window_s <= 0.0 {
        return trapezoid(dist_m, v_max, a_max, t_s);
    }
    let (_, _, _, t_total) = if dist_m > 0.0 {
        trapezoid_times(dist_m, v_max, a_max)
    } else {
        (0.0, 0.0, 0.0, 0.0)
    };
    if t_s >= t_total + window_s {
        return (dist_m.max(0.0), 0.0, 0.0);
    }
    let now = trapezoid(dist_m, v_max, a_max, t_s);
    let then = trapezoid(dist_m, v_max, a_max, t_s - window_s);
    let then = if t_s - window_s < 0.0 {
        (0.0, 0.0, 0.0)
    } else {
        then
    };
    let s = (trapezoid_integral(dist_m, v_max, a_max, t_s)
        - trapezoid_integral(dist_m, v_max, a_max, t_s - window_s))
        / window_s;
    (s, (now.0 - then.0) / window_s, (now.1 - then.1) / window_s)
}

/// A straight move from `from` to `to` started at `t0`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Leg {
    from: Vector3<f64>,
    to: Vector3<f64>,
    speed_m_s: f64,
    t0_us: u64,
    yaw_from: f64,
    yaw_to: f64,
}

impl Leg {
    fn target(&self, now_us: u64, accel: f64, jerk: f64, yaw_rate: f64) -> (PositionTarget, bool) {
        let t = now_us.saturating_sub(self.t0_us) as f64 * 1e-6;
        let delta = self.to - self.from;
        let dist = delta.norm();
        let dir = if dist > 1e-9 {
            delta / dist
        } else {
            Vector3::zeros()
        };
        // A horizontal move needs the thrust tilted, which the attitude loop does in about
        // 0.1 s: a stepped acceleration would leave the vehicle late into each phase and
        // carry it past the end. A vertical one is thrust alone and keeps the steps.
        let window_s = if delta.xy().norm() > 1e-6 && jerk > 0.0 {
            accel / jerk
        } else {
            0.0
        };
        let (s, v, a) = smooth_trapezoid(dist, self.speed_m_s, accel, window_s, t);
        let dyaw = wrap_pi(self.yaw_to - self.yaw_from);
        let yaw_done = (yaw_rate * t).min(dyaw.abs());
        let yaw = wrap_pi(self.yaw_from + yaw_done * dyaw.signum());
        let done = s >= dist && yaw_done >= dyaw.abs();
        (
            PositionTarget {
                pos_ned_m: self.from + dir * s,
                vel_ned_m_s: dir * v,
                acc_ned_m_s2: dir * a,
                yaw_rad: yaw,
            },
            done,
        )
    }
}

fn wrap_pi(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

/// A turn in place (CONDITION_YAW) started at `t0_us`: `delta_rad` signed, at `rate_rad_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Turn {
    pub yaw_from: f64,
    pub delta_rad: f64,
    pub rate_rad_s: f64,
    pub t0_us: u64,
}

impl Turn {
    /// The heading at `now_us`, and whether the turn is done.
    fn at(&self, now_us: u64) -> (f64, bool) {
        let t = now_us.saturating_sub(self.t0_us) as f64 * 1e-6;
        let done = (self.rate_rad_s * t).min(self.delta_rad.abs());
        (
            wrap_pi(self.yaw_from + done * self.delta_rad.signum()),
            done >= self.delta_rad.abs(),
        )
    }

    fn end(&self) -> f64 {
        wrap_pi(self.yaw_from + self.delta_rad)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Flying the leg toward the item's target.
    Moving(Leg),
    /// Target reached; holding until `until_us`.
    Holding {
        target: PositionTarget,
        until_us: u64,
    },
    /// Descending below the ground until touchdown is reported.
    Landing(Leg),
    /// A return to launch climbing to its return altitude before it flies home.
    Climbing(Leg),
    /// The automatic take-off of a mission started on the ground at a waypoint.
    TakingOff(Leg),
    /// Turning in place at `target`'s position (CONDITION_YAW).
    Turning {
        target: PositionTarget,
        turn: Turn,
    },
    /// An item done as it is entered (DO_CHANGE_SPEED, DO_JUMP): reached on the next
    /// tick, so each tick reports at most one item.
    Done(PositionTarget),
    Finished(PositionTarget),
}

/// Runs a mission (or a single take-off or land command) item by item.
#[derive(Clone, Debug)]
pub struct MissionRunner {
    mission: Mission,
    index: usize,
    phase: Phase,
    cfg: MissionConfig,
    /// Where the take-off started: altitudes are above it.
    home_ned_m: Vector3<f64>,
    speeds: Speeds,
    /// Jumps made so far by each DO_JUMP item (fixed size: the tick does not allocate).
    jumps_done: [u16; MAX_ITEMS],
    /// A CONDITION_YAW command's turn, flown over the current item's heading until the
    /// next item.
    yaw_override: Option<Turn>,
    /// The override began in an item before this one: it is dropped once done.
    override_carried: bool,
}

impl MissionRunner {
    /// Starts `mission` from the current state; `home_ned_m` is the take-off point.
    pub fn start(
        mission: Mission,
        cfg: MissionConfig,
        nav: &NavState,
        home_ned_m: Vector3<f64>,
        now_us: u64,
    ) -> Self {
        Self::start_at(mission, StartAt::default(), cfg, nav, home_ned_m, now_us)
    }

    /// Starts `mission` at `at.index`, after an automatic take-off when asked.
    pub fn start_at(
        mission: Mission,
        at: StartAt,
        cfg: MissionConfig,
        nav: &NavState,
        home_ned_m: Vector3<f64>,
        now_us: u64,
    ) -> Self {
        let hold = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
        let mut runner = MissionRunner {
            mission,
            index: at.index,
            phase: Phase::Finished(hold),
            cfg,
            home_ned_m,
            speeds: at.speeds,
            jumps_done: [0; MAX_ITEMS],
            yaw_override: None,
            override_carried: false,
        };
        match at.takeoff_alt_m {
            Some(alt_m) => {
                let to = Vector3::new(hold.pos_ned_m.x, hold.pos_ned_m.y, home_ned_m.z - alt_m);
                runner.phase = Phase::TakingOff(Leg {
                    from: hold.pos_ned_m,
                    to,
                    speed_m_s: runner.climb_speed(),
                    t0_us: now_us,
                    yaw_from: hold.yaw_rad,
                    yaw_to: hold.yaw_rad,
                });
            }
            None => runner.enter(at.index, hold, now_us),
        }
        runner
    }

    pub fn set_config(&mut self, cfg: MissionConfig) {
        self.cfg = cfg;
    }

    /// A DO_CHANGE_SPEED command: the legs started from now on fly at it.
    pub fn set_speed(&mut self, speed_type: u8, change: SpeedChange) {
        self.speeds.apply(speed_type, change);
    }

    pub fn speeds(&self) -> Speeds {
        self.speeds
    }

    /// A CONDITION_YAW command: turn by `delta_rad` from the heading now at `rate_rad_s`,
    /// over the current item (its position is still flown).
    pub fn command_turn(&mut self, heading_now: f64, delta_rad: f64, rate_rad_s: f64, now_us: u64) {
        self.override_carried = false;
        self.yaw_override = Some(Turn {
            yaw_from: heading_now,
            delta_rad,
            rate_rad_s,
            t0_us: now_us,
        });
    }

    fn climb_speed(&self) -> f64 {
        self.speeds.climb_m_s.unwrap_or(self.cfg.climb_speed_m_s)
    }

    fn cruise_speed(&self) -> f64 {
        self.speeds.cruise_m_s.unwrap_or(self.cfg.cruise_speed_m_s)
    }

    pub fn current(&self) -> usize {
        self.index
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    fn enter(&mut self, index: usize, mut from: PositionTarget, now_us: u64) {
        self.index = index;
        // A commanded turn carries on into the next item, which starts from its end heading:
        // taking the heading it had reached cut a CONDITION_YAW short when the item it came
        // in finished a moment later (a goto settling: the turn stopped at 0.2° of 90°).
        if let Some(turn) = self.yaw_override.take() {
            let (yaw, done) = turn.at(now_us);
            from.yaw_rad = if done { yaw } else { turn.end() };
            if !done {
                self.yaw_override = Some(turn);
                self.override_carried = true;
            }
        }
        let Some(item) = self.mission.items().get(index).copied() else {
            self.phase = Phase::Finished(PositionTarget::hold(from.pos_ned_m, from.yaw_rad));
            return;
        };
        let leg = |to: Vector3<f64>, speed: f64, yaw_to: f64| Leg {
            from: from.pos_ned_m,
            to,
            speed_m_s: speed,
            t0_us: now_us,
            yaw_from: from.yaw_rad,
            yaw_to,
        };
        self.phase = match item {
            MissionItem::Takeoff { alt_m } => {
                let to = Vector3::new(
                    from.pos_ned_m.x,
                    from.pos_ned_m.y,
                    self.home_ned_m.z - alt_m,
                );
                Phase::Moving(leg(to, self.climb_speed(), from.yaw_rad))
            }
            MissionItem::Hold { at: Some(at), .. }
            | MissionItem::LoiterUnlimited { at: Some(at) } => {
                let to = at.resolve(&from.pos_ned_m, &self.home_ned_m);
                Phase::Moving(leg(to, self.leg_speed(&from.pos_ned_m, &to), from.yaw_rad))
            }
            MissionItem::LoiterUnlimited { at: None } => Phase::Holding {
                target: PositionTarget::hold(from.pos_ned_m, from.yaw_rad),
                until_us: u64::MAX,
            },
            MissionItem::Delay { delay_s } => Phase::Holding {
                target: PositionTarget::hold(from.pos_ned_m, from.yaw_rad),
                until_us: now_us + (delay_s * 1e6) as u64,
            },
            MissionItem::ChangeSpeed { speed_type, speed } => {
                self.speeds.apply(speed_type, speed);
                Phase::Done(from)
            }
            MissionItem::Jump { .. } => Phase::Done(from),
            MissionItem::Yaw {
                angle_rad,
                rate_rad_s,
                direction,
                relative,
            } => Phase::Turning {
                target: PositionTarget::hold(from.pos_ned_m, from.yaw_rad),
                turn: Turn {
                    yaw_from: from.yaw_rad,
                    delta_rad: yaw_turn(from.yaw_rad, angle_rad, direction, relative),
                    rate_rad_s: rate_rad_s.unwrap_or(self.cfg.yaw_rate_rad_s),
                    t0_us: now_us,
                },
            },
            MissionItem::Hold {
                duration_s,
                at: None,
            } => Phase::Holding {
                target: PositionTarget::hold(from.pos_ned_m, from.yaw_rad),
                until_us: now_us + (duration_s * 1e6) as u64,
            },
            MissionItem::Waypoint {
                ned_m,
                yaw_rad,
                z_from_home,
                ..
            } => {
                let base = if z_from_home { self.home_ned_m.z } else { 0.0 };
                let ned_m = Vector3::new(ned_m.x, ned_m.y, base + ned_m.z);
                let speed = self.leg_speed(&from.pos_ned_m, &ned_m);
                Phase::Moving(leg(ned_m, speed, yaw_rad.unwrap_or(from.yaw_rad)))
            }
            MissionItem::Land => self.landing(from, now_us),
            MissionItem::LandAt { ne_m: None }
                if from.pos_ned_m.z > self.home_ned_m.z - self.cfg.rtl_return_alt_m + 1e-6 =>
            {
                let mut to = from.pos_ned_m;
                to.z = self.home_ned_m.z - self.cfg.rtl_return_alt_m;
                Phase::Climbing(leg(to, self.climb_speed(), from.yaw_rad))
            }
            MissionItem::LandAt { ne_m } => {
                let ne = ne_m.unwrap_or(self.home_ned_m.xy());
                let to = Vector3::new(ne.x, ne.y, from.pos_ned_m.z);
                Phase::Moving(leg(to, self.cruise_speed(), from.yaw_rad))
            }
        };
    }

    /// The descent from `from` straight down until touchdown.
    fn landing(&self, from: PositionTarget, now_us: u64) -> Phase {
        // Aim 1 m below the ground: touchdown, not the setpoint, ends the descent.
        let to = Vector3::new(from.pos_ned_m.x, from.pos_ned_m.y, self.home_ned_m.z + 1.0);
        Phase::Landing(Leg {
            from: from.pos_ned_m,
            to,
            speed_m_s: self.cfg.land_speed_m_s,
            t0_us: now_us,
            yaw_from: from.yaw_rad,
            yaw_to: from.yaw_rad,
        })
    }

    /// Speed of a straight leg from `from` to `to`, m/s.
    fn leg_speed(&self, from: &Vector3<f64>, to: &Vector3<f64>) -> f64 {
        let horizontal_m = (to - from).xy().norm();
        let vertical_m = (to.z - from.z).abs();
        let cruise = self.cruise_speed();
        // Down is +z: a descent flies the descent speed when one was set.
        let vertical_speed = match self.speeds.descent_m_s {
            Some(v) if to.z > from.z => v,
            _ => self.climb_speed(),
        };
        // The slower of cruise and climb speed sets the pace of a slanted leg.
        if vertical_m > 1e-6 && horizontal_m > 1e-6 {
            let len = (horizontal_m * horizontal_m + vertical_m * vertical_m).sqrt();
            (cruise * len / horizontal_m).min(vertical_speed * len / vertical_m)
        } else if vertical_m > 1e-6 {
            vertical_speed
        } else {
            cruise
        }
    }

    /// After item `index` is done: the item after it, or a DO_JUMP's target while it has
    /// repeats left.
    fn next_index(&mut self) -> usize {
        if let Some(MissionItem::Jump { target, repeat }) = self.mission.items().get(self.index) {
            let done = &mut self.jumps_done[self.index];
            if *done < *repeat {
                *done += 1;
                return *target;
            }
        }
        self.index + 1
    }

    pub fn update(&mut self, nav: &NavState, now_us: u64) -> MissionStatus {
        let mut reached = None;
        let (a, j, yr) = (
            self.cfg.accel_m_s2,
            self.cfg.jerk_m_s3,
            self.cfg.yaw_rate_rad_s,
        );
        let target = match self.phase {
            Phase::Moving(leg) => {
                let (target, done) = leg.target(now_us, a, j, yr);
                let arrived = match self.mission.items()[self.index] {
                    MissionItem::Takeoff { .. } => {
                        (nav.pos_ned_m.z - leg.to.z).abs() <= self.cfg.takeoff_tolerance_m
                    }
                    MissionItem::Waypoint {
                        acceptance_m: Some(r),
                        ..
                    } => (nav.pos_ned_m - leg.to).norm() <= r,
                    _ => (nav.pos_ned_m - leg.to).norm() <= self.cfg.acceptance_m,
                };
                let over_landing_point =
                    matches!(self.mission.items()[self.index], MissionItem::LandAt { .. });
                if done && arrived && over_landing_point {
                    self.phase = self.landing(target, now_us);
                } else if done && arrived {
                    let (hold_s, is_hold) = match self.mission.items()[self.index] {
                        MissionItem::Waypoint { hold_s, .. } => (hold_s, false),
                        MissionItem::Hold { duration_s, .. } => (duration_s, true),
                        MissionItem::LoiterUnlimited { .. } => (f64::INFINITY, true),
                        _ => (0.0, false),
                    };
                    // A located hold is reached when its time is up, as one in place.
                    if !is_hold {
                        reached = Some(self.index);
                    }
                    if is_hold || hold_s > 0.0 {
                        let until_us = if hold_s.is_finite() {
                            now_us + (hold_s * 1e6) as u64
                        } else {
                            u64::MAX
                        };
                        self.phase = Phase::Holding { target, until_us };
                    } else {
                        self.enter(self.index + 1, target, now_us);
                    }
                }
                target
            }
            Phase::Holding { target, until_us } => {
                if now_us >= until_us {
                    if matches!(
                        self.mission.items()[self.index],
                        MissionItem::Hold { .. } | MissionItem::Delay { .. }
                    ) {
                        reached = Some(self.index);
                    }
                    self.enter(self.index + 1, target, now_us);
                }
                target
            }
            Phase::TakingOff(leg) => {
                let (target, done) = leg.target(now_us, a, j, yr);
                if done && (nav.pos_ned_m.z - leg.to.z).abs() <= self.cfg.takeoff_tolerance_m {
                    self.enter(self.index, target, now_us);
                }
                target
            }
            Phase::Turning { mut target, turn } => {
                let (yaw, done) = turn.at(now_us);
                target.yaw_rad = yaw;
                if done && wrap_pi(nav.yaw_rad - turn.end()).abs() <= YAW_ACCEPT_RAD {
                    reached = Some(self.index);
                    self.enter(self.index + 1, target, now_us);
                }
                target
            }
            Phase::Done(target) => {
                reached = Some(self.index);
                let next = self.next_index();
                self.enter(next, target, now_us);
                target
            }
            Phase::Landing(leg) => {
                let (mut target, _) = leg.target(now_us, a, j, yr);
                if nav.landed {
                    reached = Some(self.index);
                    target = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
                    self.enter(self.index + 1, target, now_us);
                }
                target
            }
            Phase::Climbing(leg) => {
                let (target, done) = leg.target(now_us, a, j, yr);
                if done && (nav.pos_ned_m - leg.to).norm() <= self.cfg.acceptance_m {
                    let home = Vector3::new(self.home_ned_m.x, self.home_ned_m.y, leg.to.z);
                    self.phase = Phase::Moving(Leg {
                        from: target.pos_ned_m,
                        to: home,
                        speed_m_s: self.cruise_speed(),
                        t0_us: now_us,
                        yaw_from: target.yaw_rad,
                        yaw_to: target.yaw_rad,
                    });
                }
                target
            }
            Phase::Finished(target) => target,
        };
        let mut target = target;
        let mut turning = false;
        if let Some(turn) = self.yaw_override {
            let (yaw, done) = turn.at(now_us);
            target.yaw_rad = yaw;
            turning = !done;
            if done && self.override_carried {
                // The item it was carried into already holds the end heading.
                self.yaw_override = None;
                self.override_carried = false;
            }
        }
        MissionStatus {
            target,
            current: self.index.min(self.mission.len().saturating_sub(1)),
            reached,
            landing: matches!(self.phase, Phase::Landing(_)),
            // A commanded turn still going keeps the runner: its owner holds the heading
            // it is handed when the runner finishes.
            finished: matches!(self.phase, Phase::Finished(_)) && !turning,
        }
    }
}

#[cfg(test)]
mod tests;
