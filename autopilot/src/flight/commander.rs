//! The commander: modes, arming, the mission runner, the hold target, pre-arm checks and
//! the failsafe decisions. Methods of [`FlightCore`] because each decision reads the whole
//! vehicle; the state they change is the core's own (mode, armed, runner, hold target).

use super::config::mission_config;
use super::guard::{self, command_problem, NonFiniteAction};
use super::pilot::{Sources, THROTTLE_LOW};
use super::types::{
    yaw_of, Command, Event, FailsafeAction, LandedState, LowBatteryAction, Mode, Refusal, Setpoint,
    StickSource,
};
use super::FlightCore;
use crate::bringup::battery::{BatteryLevel, BatterySample};
use crate::bringup::calibration::CalKind;
use crate::mission::{
    yaw_turn, Mission, MissionItem, MissionProgress, MissionRunner, MissionState, NavState,
    PositionTarget, SpeedChange, StartAt, MAX_SPEED_M_S,
};
use crate::safety::finite::Stage;
use crate::safety::{autoarm_failure, KillReason};
use link_protocol::{fltmode_request, ModeRequest, RefusalReason as R};
use nalgebra::Vector3;
use params::Param;

/// The pre-arm failure of a vehicle outside its geofence (the refusal adds which boundary).
const FENCE_PREARM: &str = "outside the geofence";

/// Whether a mission flies anywhere horizontally (waypoints, a hold or landing at a point,
/// return to launch): without a position source only take-off, hold-here and land fly.
fn needs_horizontal_position(m: &Mission) -> bool {
    m.items().iter().any(|i| {
        matches!(
            i,
            MissionItem::Waypoint { .. }
                | MissionItem::Hold { at: Some(_), .. }
                | MissionItem::LandAt { .. }
        )
    })
}

impl FlightCore {
    pub fn landed_state(&self) -> LandedState {
        match (self.land.landed, self.mode) {
            (true, _) => LandedState::OnGround,
            (false, Mode::Takeoff) => LandedState::Takeoff,
            (false, Mode::Land) => LandedState::Landing,
            (false, Mode::Rtl)
                if self.runner.as_ref().is_some_and(|r| {
                    r.current() + 1 >= r.mission().len() && self.tel.target.vel_ned_m_s.z > 0.0
                }) =>
            {
                LandedState::Landing
            }
            (false, _) => LandedState::InAir,
        }
    }

    /// The ground station's heartbeat age, measured by the link on the wall clock (the
    /// vehicle's own clock may run faster in SITL). Losing it in flight lands the vehicle.
    pub fn set_gcs_heartbeat_age(&mut self, age_s: Option<f64>, now_us: u64) {
        self.gcs_age_s = age_s;
        let lost = age_s.is_some_and(|a| a > self.tick.gcs_loss_s);
        if lost && !self.gcs_failsafe && self.armed && !self.land.landed {
            self.gcs_failsafe = true;
            // A pilot flying a manual mode on a live transmitter needs no ground station.
            let pilot_flies =
                self.mode.is_manual() && self.pilot.stick_source == Some(StickSource::Rc);
            let action = if pilot_flies {
                FailsafeAction::None
            } else {
                self.failsafe(self.tick.dll_act, KillReason::Commanded, now_us)
            };
            self.push(Event::GcsLost(action));
        } else if !lost && self.gcs_failsafe {
            self.gcs_failsafe = false;
            self.push(Event::GcsRegained);
        }
    }

    /// A power-monitor reading (the loop passes each one before the step). In flight,
    /// Critical runs COM_LOW_BAT_ACT (return where a position source allows, else land)
    /// and Emergency lands where the vehicle is.
    pub fn battery_sample(&mut self, sample: &BatterySample, now_us: u64) {
        self.pack_seen = Some((now_us, sample.voltage_v));
        // No pack on the monitor (a Pi powered apart, the ESC calibration's disconnected
        // battery): nothing to estimate, and no empty-battery failsafe.
        if sample.voltage_v < crate::bringup::esc_cal::CONNECTED_V {
            return;
        }
        let Some(level) = self.battery.update(sample, now_us) else {
            return;
        };
        let flying = self.armed && !self.land.landed;
        let action = match level {
            _ if !flying => FailsafeAction::None,
            BatteryLevel::Ok | BatteryLevel::Low => FailsafeAction::None,
            BatteryLevel::Critical => match self.tick.low_bat_act {
                LowBatteryAction::Warn => FailsafeAction::None,
                // Already going down: a return would climb again on a nearly empty pack.
                _ if self.mode == Mode::Land => FailsafeAction::Land,
                LowBatteryAction::Land => {
                    self.failsafe(FailsafeAction::Land, KillReason::Commanded, now_us)
                }
                LowBatteryAction::Return => {
                    self.failsafe(FailsafeAction::Return, KillReason::Commanded, now_us)
                }
            },
            BatteryLevel::Emergency => {
                self.failsafe(FailsafeAction::Land, KillReason::Commanded, now_us)
            }
        };
        self.push(Event::Battery(level, action));
    }

    /// Runs a failsafe action; returns what it did (a return or hold without a position
    /// source lands).
    pub(super) fn failsafe(
        &mut self,
        action: FailsafeAction,
        kill: KillReason,
        now_us: u64,
    ) -> FailsafeAction {
        let positioned = self.position_source_ok(now_us);
        match action {
            FailsafeAction::None => FailsafeAction::None,
            FailsafeAction::Kill => {
                self.kill(kill);
                FailsafeAction::Kill
            }
            FailsafeAction::Hold if positioned => {
                self.hold_target = PositionTarget::hold(
                    self.sense.nav.pos_ned_m(),
                    yaw_of(&self.sense.nav.attitude()),
                );
                self.runner = None;
                self.offboard.stop();
                self.mode = Mode::Hold;
                FailsafeAction::Hold
            }
            FailsafeAction::Return if positioned => {
                if self.mode != Mode::Rtl {
                    self.start_rtl(now_us);
                }
                FailsafeAction::Return
            }
            _ => {
                if self.mode != Mode::Land {
                    self.start_land(now_us);
                }
                FailsafeAction::Land
            }
        }
    }

    pub(super) fn no_position_refusal(&self, what: &str, now_us: u64) -> Refusal {
        Refusal::not_now(
            R::Other,
            format!(
                "{what} denied: no position source: {}",
                self.position_problem(now_us).unwrap_or("none")
            ),
        )
    }

    pub(super) fn start_land(&mut self, now_us: u64) {
        let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
        self.start_runner(mission, Mode::Land, now_us);
    }

    fn start_rtl(&mut self, now_us: u64) {
        // The nearest rally point when nearer than home: flown to level, landed at.
        let ne_m = self.return_rally();
        let mission =
            Mission::new(vec![MissionItem::LandAt { ne_m }]).expect("an RTL item is valid");
        self.start_runner(mission, Mode::Rtl, now_us);
    }

    /// Enters a manual mode from wherever the vehicle is: setpoints start at the vehicle,
    /// the horizontal velocity setpoint at its velocity so Position brakes smoothly.
    pub(super) fn enter_manual(&mut self, mode: Mode) {
        let nav = self.nav_state();
        self.pilot.enter(&nav);
        self.runner = None;
        self.offboard.stop();
        self.mode = mode;
    }

    /// DO_SET_MODE, the mode switch and RETURN_TO_LAUNCH.
    fn request_mode(&mut self, req: ModeRequest, now_us: u64) -> Result<(), Refusal> {
        let manual = match req {
            ModeRequest::Hold => {
                // Hold on the ground is where the vehicle already is (PX4 reports Hold).
                if (!self.armed || self.land.landed) && self.runner.is_none() {
                    if self.mode.is_manual() || self.mode == Mode::Offboard {
                        self.mode = Mode::Idle;
                    }
                    return Ok(());
                }
                return self.command(Command::Hold, now_us);
            }
            ModeRequest::Mission => return self.command(Command::StartMission, now_us),
            ModeRequest::Land => return self.command(Command::Land, now_us),
            ModeRequest::Takeoff => return self.command(Command::Takeoff { alt_m: None }, now_us),
            ModeRequest::Return => {
                if !self.armed || self.land.landed {
                    return Err(Refusal::not_now(R::NotFlying, "Return denied: not flying"));
                }
                if !self.position_source_ok(now_us) {
                    if self.mode != Mode::Land {
                        self.start_land(now_us);
                    }
                    self.push(Event::RtlLandingInPlace);
                } else if self.mode != Mode::Rtl {
                    self.start_rtl(now_us);
                }
                return Ok(());
            }
            ModeRequest::Stabilized => Mode::Stabilized,
            ModeRequest::Altitude => Mode::Altitude,
            ModeRequest::Position => Mode::Position,
            ModeRequest::Offboard => return self.start_offboard(now_us),
        };
        if manual == Mode::Position && !self.position_source_ok(now_us) {
            return Err(Refusal::not_now(
                R::Other,
                format!(
                    "Position mode denied: no position source: {} (Altitude flies without one)",
                    self.position_problem(now_us).unwrap_or("none")
                ),
            ));
        }
        if self.mode != manual {
            self.enter_manual(manual);
        }
        Ok(())
    }

    /// Stick source, mode switch, stick override, Position's fallback and the manual
    /// modes' stick-loss failsafe, before the setpoint is made.
    pub(super) fn update_pilot(&mut self, now_us: u64) {
        let rc_fresh = self
            .sense
            .last_rc_us
            .is_some_and(|t| now_us.saturating_sub(t) as f64 * 1e-6 <= self.safety.rc_loss_s);
        let rc_live = self.tick.rc_in_mode != 1 && rc_fresh;
        let sources = Sources {
            rc_fresh,
            gcs_fresh: self.pilot.gcs_fresh(self.tick.man_loss_s),
            rc_in_mode: self.tick.rc_in_mode,
            manual_flying: self.mode.is_manual() && self.armed && !self.land.landed,
        };
        for e in self
            .pilot
            .select(self.sense.last_rc, sources)
            .into_iter()
            .flatten()
        {
            self.push(e);
        }
        let moved = self
            .pilot
            .switch_moved(self.sense.last_rc, rc_live, self.tick.fltmode_ch);
        if let Some(pos) = moved {
            self.mode_switch_moved(pos, now_us);
        }
        if self.mode == Mode::Position && !self.position_source_ok(now_us) {
            self.enter_manual(Mode::Altitude);
            self.push(Event::PositionFallback);
        }
        // Stick override of the automatic modes (COM_RC_OVERRIDE).
        let overridable = match self.mode {
            Mode::Hold | Mode::Mission | Mode::Takeoff | Mode::Rtl | Mode::Land => {
                self.tick.override_auto
            }
            Mode::Offboard => self.tick.override_offboard,
            _ => false,
        };
        let flying = self.armed && !self.land.landed;
        if self.pilot.overrides(self.mode, overridable, flying) {
            let to = if self.position_source_ok(now_us) {
                Mode::Position
            } else {
                Mode::Altitude
            };
            self.enter_manual(to);
            self.push(Event::StickOverride(to));
        }
        // A manual mode in flight without sticks: NAV_RCL_ACT.
        if self.pilot.sticks_lost(self.mode.is_manual() && flying) {
            let kill = if self.safety.rc_required {
                KillReason::RcLost
            } else {
                KillReason::ManualControlLost
            };
            let action = self.failsafe(self.tick.rcl_act, kill, now_us);
            self.push(Event::PilotLost(action));
        }
    }

    /// The mode switch moved to `pos` (1..3): COM_FLTMODE<pos>'s mode, Altitude for
    /// Position without a position source.
    fn mode_switch_moved(&mut self, pos: u8, now_us: u64) {
        let Some(mut req) = fltmode_request(self.tick.fltmodes[usize::from(pos) - 1]) else {
            return;
        };
        if req == ModeRequest::Position && !self.position_source_ok(now_us) {
            req = ModeRequest::Altitude;
            self.push(Event::PositionFallback);
        }
        if self.request_mode(req, now_us).is_err() {
            self.push(Event::SwitchRefused(req));
        }
    }

    /// The reasons arming is refused now, first one first; empty when it may arm.
    pub fn prearm_failures(&self, now_us: u64) -> Vec<&'static str> {
        let mut out = Vec::new();
        if let Some(k) = autoarm_failure(&self.safety, &self.ages(now_us)) {
            out.push(k.as_str());
        }
        if self.safety.rc_required
            && self
                .sense
                .last_rc
                .is_some_and(|rc| rc.channels_us[crate::types::RcInput::THROTTLE] > 1100)
        {
            out.push("RC throttle not low");
        }
        if self.mode.is_manual() {
            match self.pilot.sticks {
                None => out.push("no stick input for a manual mode (RC or MANUAL_CONTROL)"),
                Some(s) if s.throttle > THROTTLE_LOW => {
                    out.push("throttle not low (a manual mode arms with the throttle down)")
                }
                Some(_) => {}
            }
            if self.mode == Mode::Position && !self.position_source_ok(now_us) {
                out.push("no position source for Position mode");
                if let Some(p) = self.position_problem(now_us) {
                    out.push(p);
                }
            }
        }
        if self.sense.home_survey {
            // A mission or take-off would be refused until the first fix is passed on.
            out.push("GPS home survey under way (the first good fixes are averaged)");
        }
        if self.battery.level() >= BatteryLevel::Critical {
            out.push("battery critical");
        }
        if self.fence_arm_breach(now_us).is_some() {
            out.push(FENCE_PREARM);
        }
        if self.safety.rc_required || self.sense.last_rc.is_some() {
            out.extend(self.sense.rc_cfg.prearm_problem());
        }
        if self.power_monitor_stale(now_us) {
            out.push("power monitor stale (no reading for BAT_STALE_T)");
        }
        if let Some(c) = &self.calibration {
            out.push(match c.kind() {
                CalKind::Gyro => "gyro calibration running",
                CalKind::Mag => "magnetometer calibration running",
                CalKind::Accel => "accelerometer calibration running",
                CalKind::Level => "level calibration running",
            });
        }
        if self.calibration_required {
            out.extend(crate::bringup::calibration::uncalibrated(&self.params));
        }
        if !self.sense.nav.converged() {
            out.push("attitude estimator not converged");
        } else if !self.sense.nav.gyro_bias_settled() {
            out.push("gyro bias still being learned (keep the vehicle still)");
        }
        let tilt = (self.sense.nav.attitude() * Vector3::z())
            .z
            .clamp(-1.0, 1.0)
            .acos();
        if tilt > 10f64.to_radians() {
            out.push("not level (tilt over 10 deg)");
        }
        out
    }

    pub fn command(&mut self, cmd: Command, now_us: u64) -> Result<(), Refusal> {
        if let Some(problem) = command_problem(&cmd) {
            return Err(Refusal::denied(
                R::BadParameter,
                format!("Command denied: {problem}"),
            ));
        }
        // An arming request or a kill ends a motor test or an ESC calibration's output.
        if matches!(cmd, Command::Arm | Command::Kill) {
            self.bench = None;
        }
        match cmd {
            Command::Arm => {
                if self.armed {
                    return Ok(());
                }
                let failures = self.prearm_failures(now_us);
                if !failures.is_empty() {
                    let mut text = format!("Arming denied: {}", failures.join(", "));
                    if let Some(b) = self.fence_arm_breach(now_us) {
                        // The pre-arm list is static text: the boundary is named here.
                        text = text.replacen(FENCE_PREARM, &format!("{FENCE_PREARM}: {b}"), 1);
                    }
                    return Err(Refusal::not_now(R::PrearmFailed, text));
                }
                self.arm(now_us);
                Ok(())
            }
            Command::Disarm => {
                if !self.armed {
                    return Ok(());
                }
                if !self.land.landed {
                    return Err(Refusal::denied(
                        R::InFlight,
                        "Disarm denied: in flight (use kill)",
                    ));
                }
                self.disarm();
                Ok(())
            }
            Command::Kill => {
                self.kill(KillReason::Commanded);
                Ok(())
            }
            Command::Takeoff { alt_m } => {
                if !self.armed {
                    return Err(Refusal::not_now(R::Disarmed, "Takeoff denied: disarmed"));
                }
                if !self.land.landed {
                    return Err(Refusal::not_now(
                        R::InFlight,
                        "Takeoff denied: already flying",
                    ));
                }
                let alt_m = alt_m.unwrap_or(self.params.get(Param::MIS_TAKEOFF_ALT));
                let mission = Mission::new(vec![
                    MissionItem::Takeoff { alt_m },
                    MissionItem::Hold {
                        duration_s: 0.0,
                        at: None,
                    },
                ])
                .map_err(|e| Refusal::denied(R::BadParameter, format!("Takeoff denied: {e}")))?;
                self.start_runner(mission, Mode::Takeoff, now_us);
                Ok(())
            }
            Command::Land => {
                if !self.armed || self.land.landed {
                    return Err(Refusal::not_now(R::NotFlying, "Land denied: not flying"));
                }
                let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
                self.start_runner(mission, Mode::Land, now_us);
                Ok(())
            }
            Command::Hold => {
                if !self.armed || self.land.landed {
                    return Err(Refusal::not_now(R::NotFlying, "Hold denied: not flying"));
                }
                if !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Hold", now_us));
                }
                self.hold_target = PositionTarget::hold(
                    self.sense.nav.pos_ned_m(),
                    yaw_of(&self.sense.nav.attitude()),
                );
                self.runner = None;
                self.mode = Mode::Hold;
                Ok(())
            }
            Command::ClearMission => {
                if self.mode == Mode::Mission {
                    return Err(Refusal::not_now(
                        R::MissionRunning,
                        "Mission clear denied: mission running",
                    ));
                }
                self.mission = None;
                self.progress = MissionProgress::default();
                Ok(())
            }
            Command::Reposition(target) => {
                if !self.armed || self.land.landed {
                    return Err(Refusal::not_now(
                        R::NotFlying,
                        "Reposition denied: not flying",
                    ));
                }
                if !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Reposition", now_us));
                }
                self.hold_target = target;
                self.runner = None;
                self.mode = Mode::Hold;
                // After a DO_CHANGE_SPEED the move is flown as a leg at that speed; without
                // one the position loop flies the step, as before.
                if self.speeds.cruise_m_s.is_some() {
                    let leg = Mission::new(vec![MissionItem::Waypoint {
                        ned_m: target.pos_ned_m,
                        z_from_home: false,
                        yaw_rad: Some(target.yaw_rad),
                        hold_s: 0.0,
                        acceptance_m: None,
                    }]);
                    if let Ok(leg) = leg {
                        self.start_runner_at(leg, self.start_speeds(), Mode::Hold, now_us);
                    }
                }
                Ok(())
            }
            Command::SetMission(m) => {
                if self.mode == Mode::Mission {
                    return Err(Refusal::not_now(
                        R::MissionRunning,
                        "Mission upload denied: mission running",
                    ));
                }
                self.mission = Some(m);
                self.progress = MissionProgress::default();
                Ok(())
            }
            Command::SetFence(f) => {
                self.fences.set_fence(f);
                Ok(())
            }
            Command::SetRally(r) => {
                self.fences.rally = r;
                Ok(())
            }
            Command::StartMission => {
                let Some(m) = self.mission.clone() else {
                    return Err(Refusal::denied(
                        R::NoMission,
                        "Mission start denied: no mission",
                    ));
                };
                if !self.armed {
                    return Err(Refusal::not_now(
                        R::Disarmed,
                        "Mission start denied: disarmed",
                    ));
                }
                // Already flying it: a second start (MAVSDK resends) changes nothing.
                if self.mode == Mode::Mission && self.runner.is_some() {
                    return Ok(());
                }
                // A paused mission resumes its item; a finished one starts again.
                let index = match self.progress.state {
                    MissionState::Paused | MissionState::NotStarted => {
                        self.progress.current.min(m.len() - 1)
                    }
                    MissionState::Active | MissionState::Complete => 0,
                };
                let takeoff_alt_m = if self.land.landed {
                    Some(self.mission_takeoff(&m, index)?)
                } else {
                    None
                };
                if needs_horizontal_position(&m) && !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Mission start", now_us));
                }
                let mut at = self.start_speeds();
                at.index = index;
                at.speeds = at.speeds.at_item(&m, index);
                at.takeoff_alt_m = takeoff_alt_m.flatten();
                if let Some(alt_m) = at.takeoff_alt_m {
                    self.push(Event::MissionTakeoff {
                        alt_m,
                        before: index,
                    });
                }
                self.start_runner_at(m, at, Mode::Mission, now_us);
                self.progress = MissionProgress {
                    current: index,
                    state: MissionState::Active,
                };
                Ok(())
            }
            Command::ChangeSpeed { speed_type, speed } => {
                if let SpeedChange::Set(v) = speed {
                    if !(v.is_finite() && v > 0.0 && v <= MAX_SPEED_M_S) {
                        return Err(Refusal::denied(
                            R::BadParameter,
                            format!(
                                "Speed change denied: {v} m/s is outside (0, {MAX_SPEED_M_S}] (-1 no change, -2 default)"
                            ),
                        ));
                    }
                }
                self.speeds.apply(speed_type, speed);
                if let Some(r) = self.runner.as_mut() {
                    r.set_speed(speed_type, speed);
                }
                Ok(())
            }
            Command::Yaw {
                angle_rad,
                rate_rad_s,
                direction,
                relative,
            } => {
                if !self.armed || self.land.landed {
                    return Err(Refusal::not_now(R::NotFlying, "Yaw denied: not flying"));
                }
                if !matches!(self.mode, Mode::Hold | Mode::Mission) {
                    return Err(Refusal::not_now(
                        R::Other,
                        format!(
                            "Yaw denied: turns only in Hold or Mission (now {:?})",
                            self.mode
                        ),
                    ));
                }
                let rate = rate_rad_s.unwrap_or(mission_config(&self.params).yaw_rate_rad_s);
                let heading = self.tel.target.yaw_rad;
                let delta = yaw_turn(heading, angle_rad, direction, relative);
                match self.runner.as_mut() {
                    Some(r) => r.command_turn(heading, delta, rate, now_us),
                    None => {
                        let turn = Mission::new(vec![MissionItem::Yaw {
                            angle_rad: delta,
                            rate_rad_s: Some(rate),
                            direction,
                            relative: true,
                        }])
                        .map_err(|e| {
                            Refusal::denied(R::BadParameter, format!("Yaw denied: {e}"))
                        })?;
                        self.start_runner(turn, Mode::Hold, now_us);
                    }
                }
                Ok(())
            }
            Command::SetMissionCurrent(seq) => {
                let Some(m) = self.mission.clone() else {
                    return Err(Refusal::denied(
                        R::NoMission,
                        "Set current denied: no mission",
                    ));
                };
                if seq >= m.len() {
                    return Err(Refusal::denied(
                        R::BadParameter,
                        format!(
                            "Set current denied: item {seq} is past the last ({})",
                            m.len() - 1
                        ),
                    ));
                }
                if self.mode == Mode::Mission && self.runner.is_some() {
                    let mut at = self.start_speeds();
                    at.index = seq;
                    at.speeds = at.speeds.at_item(&m, seq);
                    self.start_runner_at(m, at, Mode::Mission, now_us);
                    self.progress.current = seq;
                } else {
                    // The next start begins there.
                    self.progress = MissionProgress {
                        current: seq,
                        state: MissionState::NotStarted,
                    };
                }
                Ok(())
            }
            Command::PauseContinue { resume: false } => match self.mode {
                Mode::Hold if self.armed && !self.land.landed => Ok(()),
                _ => self.command(Command::Hold, now_us),
            },
            Command::PauseContinue { resume: true } => {
                if self.mode == Mode::Mission {
                    return Ok(());
                }
                if self.progress.state != MissionState::Paused || self.mode != Mode::Hold {
                    return Err(Refusal::not_now(
                        R::Other,
                        "Continue denied: no mission paused in Hold",
                    ));
                }
                self.command(Command::StartMission, now_us)
            }
            Command::Mode(req) => self.request_mode(req, now_us),
            Command::Offboard(sp) => {
                if !self.armed {
                    return Err(Refusal::not_now(R::Disarmed, "Offboard denied: disarmed"));
                }
                self.offboard.set_internal(sp);
                self.runner = None;
                self.mode = Mode::Offboard;
                Ok(())
            }
        }
    }

    /// The automatic take-off before item `index` of a mission started on the ground:
    /// `None` when that item is a take-off; the altitude (the first waypoint's, at least
    /// MIS_TAKEOFF_ALT) when it is a waypoint after any speed changes; else refused.
    fn mission_takeoff(&self, m: &Mission, index: usize) -> Result<Option<f64>, Refusal> {
        let first = m.items()[index..]
            .iter()
            .position(|i| !matches!(i, MissionItem::ChangeSpeed { .. }))
            .map(|k| (index + k, m.items()[index + k]));
        match first {
            _ if matches!(m.items()[index], MissionItem::Takeoff { .. }) => Ok(None),
            Some((
                _,
                MissionItem::Waypoint {
                    ned_m, z_from_home, ..
                },
            )) => {
                let ground_z = self.sense.nav.pos_ned_m().z;
                let above_home = if z_from_home {
                    -ned_m.z
                } else {
                    ground_z - ned_m.z
                };
                Ok(Some(above_home.max(self.params.get(Param::MIS_TAKEOFF_ALT))))
            }
            _ => Err(Refusal::denied(
                R::FirstItemNotTakeoff,
                format!(
                    "Mission start denied: on the ground and item {index} is neither a take-off nor a waypoint"
                ),
            )),
        }
    }

    /// A mission runner's start with the commanded speeds.
    fn start_speeds(&self) -> StartAt {
        StartAt {
            speeds: self.speeds,
            ..StartAt::default()
        }
    }

    pub(super) fn start_runner(&mut self, mission: Mission, mode: Mode, now_us: u64) {
        let at = self.start_speeds();
        self.start_runner_at(mission, at, mode, now_us);
    }

    fn start_runner_at(&mut self, mission: Mission, at: StartAt, mode: Mode, now_us: u64) {
        let nav = self.nav_state();
        if self.land.landed {
            self.home_ned_m = nav.pos_ned_m;
        }
        // Start from the current setpoint in the air so a new mission does not jump.
        let mut from = nav;
        if !self.land.landed {
            from.pos_ned_m = self.tel.target.pos_ned_m;
            from.yaw_rad = self.tel.target.yaw_rad;
        }
        self.runner = Some(MissionRunner::start_at(
            mission,
            at,
            mission_config(&self.params),
            &from,
            self.home_ned_m,
            now_us,
        ));
        self.offboard.stop();
        self.mode = mode;
    }

    fn arm(&mut self, now_us: u64) {
        self.armed = true;
        self.ctl.restart_yaw_slew();
        self.ctl.arm();
        self.land.armed(now_us);
        // Home is where it arms (PX4); a take-off from an automatic mode sets it again.
        self.home_ned_m = self.sense.nav.pos_ned_m();
        // A manual mode or Offboard chosen on the ground is flown (PX4 arms into
        // Offboard); anything else waits at idle.
        if !(self.mode.is_manual() || self.mode == Mode::Offboard) {
            self.mode = Mode::Idle;
        }
        self.ctl.reset_integrators();
        self.push(Event::Armed);
    }

    pub(super) fn disarm(&mut self) {
        self.armed = false;
        if !self.mode.is_manual() {
            self.mode = Mode::Idle;
        }
        self.pilot.failsafe = false;
        self.runner = None;
        self.offboard.stop();
        self.push(Event::Disarmed);
    }

    /// The loop's watchdog fired (the Pi's watchdog thread, or SITL's wall-clock check):
    /// cut the motors under KillReason::Watchdog and say for how long the loop stood
    /// still, when known. It stays disarmed until someone arms it again.
    pub fn watchdog_kill(&mut self, stalled_s: Option<f64>) {
        if self.armed {
            if let Some(s) = stalled_s {
                self.push(Event::LoopStalled((s * 1e3).min(u32::MAX as f64) as u32));
            }
            self.kill(KillReason::Watchdog);
        }
    }

    pub(super) fn kill(&mut self, reason: KillReason) {
        self.tel.last_kill = Some(reason);
        if self.armed {
            self.push(Event::Killed(reason));
            self.disarm();
        }
    }

    pub(super) fn setpoint(&mut self, nav: &NavState, now_us: u64, dt_s: f64) -> Option<Setpoint> {
        // Left mid-mission by any path (Hold, a mode change, a failsafe, disarm): paused.
        if self.progress.state == MissionState::Active
            && (self.mode != Mode::Mission || self.runner.is_none())
        {
            self.progress.state = MissionState::Paused;
        }
        if !self.armed {
            return None;
        }
        match self.mode {
            Mode::Idle => None,
            Mode::Stabilized | Mode::Altitude | Mode::Position => {
                let hover_n = self.hover_thrust_n();
                let max_n = 4.0 * self.ctl.mixer.max_rotor_thrust_n();
                self.pilot
                    .setpoint(self.mode, self.land.landed, nav, dt_s, hover_n, max_n)
            }
            // Held into the ground until the detector said landed: on the ground, idle
            // (COM_DISARM_LAND disarms, and a take-off is accepted again).
            Mode::Hold if self.land.landed => {
                self.runner = None;
                self.mode = Mode::Idle;
                None
            }
            // A reposition at a commanded speed or a turn in place runs as a runner in Hold.
            Mode::Hold => match self.runner.as_mut() {
                None => Some(Setpoint::Position(self.hold_target)),
                Some(runner) => {
                    let st = runner.update(nav, now_us);
                    if st.finished {
                        self.hold_target = st.target;
                        self.runner = None;
                    }
                    Some(Setpoint::Position(st.target))
                }
            },
            Mode::Offboard => {
                let max_n = self.max_thrust_n();
                let attitude = self.sense.nav.attitude();
                self.offboard.setpoint(nav, &attitude, dt_s, max_n)
            }
            Mode::Takeoff | Mode::Mission | Mode::Land | Mode::Rtl => {
                let runner = self.runner.as_mut()?;
                let st = runner.update(nav, now_us);
                // MAVSDK counts a mission with a return to launch as finished at the item
                // before it and hears no reached for it (PX4 changes to RTL there).
                let rtl = |i: usize| {
                    matches!(
                        runner.mission().items()[i],
                        MissionItem::LandAt { ne_m: None }
                    )
                };
                let mission = self.mode == Mode::Mission;
                if mission {
                    self.progress.current = st.current;
                }
                if let Some(i) = st.reached.filter(|i| mission && !rtl(*i)) {
                    self.push(Event::MissionItemReached(i));
                }
                if st.finished {
                    if mission {
                        self.progress.state = MissionState::Complete;
                        self.push(Event::MissionFinished);
                    }
                    self.runner = None;
                    if self.land.landed {
                        self.mode = Mode::Idle;
                        return None;
                    }
                    // A finished take-off or mission that did not land holds where it is.
                    self.hold_target = st.target;
                    self.mode = Mode::Hold;
                }
                Some(Setpoint::Position(st.target))
            }
        }
    }

    /// An automatic mode in flight without a horizontal position flies its setpoint's
    /// vertical part level, and lands after COM_POS_LAND_T (`guard::PositionLoss`).
    pub(super) fn without_position(
        &mut self,
        sp: Option<Setpoint>,
        now_us: u64,
    ) -> Option<Setpoint> {
        let flying = self.armed && !self.land.landed && !self.mode.is_manual();
        let ok = flying && self.position_source_ok(now_us);
        let nav = &self.sense.nav;
        let pos_loss_s = self.tick.pos_loss_s;
        let step = self.pos_loss.update(
            sp,
            flying,
            ok,
            || nav.position_problem(now_us, pos_loss_s).unwrap_or("none"),
            self.mode == Mode::Land,
            self.tick.pos_land_us,
            now_us,
        );
        let [first, landing] = step.events;
        if let Some(e) = first {
            self.push(e);
        }
        if step.land {
            self.start_land(now_us);
        }
        if let Some(e) = landing {
            self.push(e);
        }
        step.setpoint
    }

    /// A setpoint that got past the command checks (a runner bug, memory corruption) is
    /// replaced by a hold here; `Some(Stage::Setpoint)` names it for the failsafe.
    pub(super) fn guard_setpoint(
        &mut self,
        sp: Option<Setpoint>,
        nav: &NavState,
    ) -> (Option<Setpoint>, Option<Stage>) {
        if sp.is_none_or(|sp| guard::setpoint_problem(&sp).is_none()) {
            return (sp, None);
        }
        self.runner = None;
        self.offboard.stop();
        self.hold_target = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
        self.mode = Mode::Hold;
        (
            Some(Setpoint::Position(self.hold_target)),
            Some(Stage::Setpoint),
        )
    }

    /// The named failsafe for a non-finite stage: in flight, land (announced once per
    /// episode); armed on the ground, or for NONFINITE_KILL_S without a clean tick, cut.
    pub(super) fn non_finite_failsafe(&mut self, stage: Option<Stage>, now_us: u64) {
        let action = self
            .non_finite
            .update(stage, self.armed, self.land.landed, now_us);
        match (action, stage) {
            (NonFiniteAction::Kill, _) => self.kill(KillReason::NonFinite),
            (NonFiniteAction::Land { first }, Some(stage)) => {
                if first {
                    self.push(Event::NonFiniteLanding(stage));
                }
                if self.mode != Mode::Land {
                    self.start_land(now_us);
                }
            }
            _ => {}
        }
    }

    /// Safety last: it can always force the motors off. Receiver loss in a manual mode (or
    /// its failsafe) is NAV_RCL_ACT's to handle unless that is terminate.
    pub(super) fn safety_check(&mut self, now_us: u64) {
        if !self.armed {
            return;
        }
        let mut safety = self.safety;
        safety.rc_loss_kills = self.tick.rcl_act == FailsafeAction::Kill
            || !(self.mode.is_manual() || self.pilot.failsafe);
        if let Some(reason) = autoarm_failure(&safety, &self.sense.ages(now_us)) {
            self.kill(reason);
        }
    }
}
