//! The flight core: one synchronous tick in a fixed order,
//! sanitize → navigate → setpoint → control → guard → safety → mix → telemetry.
//! The same `FlightCore::step` runs on the Pi, in SITL and in the in-process tests.
//!
//! `FlightCore` is the facade the link and the loops use. Each stage lives in its own
//! module with its own state: `sense` (the estimator and the sources' ages), `pilot`
//! (sticks and manual setpoints), `control` (controllers, mixer, thrust scale), `land`
//! (land detector, auto-disarm), `guard` (non-finite and position-loss handling),
//! `offboard` (the offboard setpoint stream, its gate and loss), `fence` (the geofence's
//! stick limit and breach action, rally points). The
//! decisions that read the whole vehicle are `commander` (modes, arming, missions,
//! failsafes), `tuning` (parameter changes) and `bringup` (calibration, bench output).

pub(crate) mod bringup;
mod commander;
pub mod config;
mod control;
mod fence;
mod guard;
mod land;
mod offboard;
mod pilot;
mod sense;
mod tuning;
pub mod types;

#[cfg(test)]
mod tests;

pub use config::{ParamCheck, ATTITUDE_WEIGHTS};
pub use guard::NONFINITE_KILL_S;
pub use offboard::OffboardSetpoint;
pub use types::{
    AutoDisarm, Command, Event, FailsafeAction, IgnoredWhy, LandedState, LowBatteryAction, Mode,
    OffboardLossAction, Refusal, RefusalKind, SetParamError, Setpoint, StickSource, Telemetry,
    Vertical,
};

use crate::bringup::battery::{BatteryConfig, BatteryEstimator, BatteryState};
use crate::bringup::calibration::Calibration;
use crate::bringup::motor_test::Bench;
use crate::control::attitude::{AttitudeLqr, SolveConfig};
use crate::control::care::CareError;
use crate::control::mixer::Mixer;
use crate::control::position::PositionLqr;
use crate::estimator::sources::{FlowSample, SourceConfig, VisionSample};
use crate::manual::{ManualConfig, Sticks};
use crate::mission::{
    Mission, MissionProgress, MissionRunner, MissionState, NavState, PositionTarget, Speeds,
};
use crate::nav::{EstimatorHealth, SourcesStatus};
use crate::safety::finite::{self, Stage};
use crate::safety::{SafetyConfig, SourceAges};
use crate::types::{Actuators, PositionFix, RcInput, Sensors};
use config::TickParams;
use control::{Control, ControlInput, ControlOutput, Mixed, ScaleAlarm};
use guard::{NonFiniteGuard, PositionLoss};
use land::{LandDetector, LandEvent, LandInput};
use nalgebra::{UnitQuaternion, Vector3};
use offboard::Offboard;
use params::{ParamSet, Vehicle, GRAVITY_M_S2};
use pilot::Pilot;
use sense::Sensing;
use types::yaw_of;

/// The thrust scale learns only this far above the ground, m (the range finder's height).
const LEARN_MIN_ALT_M: f64 = 0.1;
/// Events held between two drains; a link that stops draining cannot grow the memory.
const EVENT_CAPACITY: usize = 32;

pub struct FlightCore {
    vehicle: Vehicle,
    params: ParamSet,
    tick: TickParams,
    safety: SafetyConfig,
    sense: Sensing,
    pilot: Pilot,
    ctl: Control,
    land: LandDetector,
    non_finite: NonFiniteGuard,
    pos_loss: PositionLoss,
    // The commander's state.
    mode: Mode,
    armed: bool,
    mission: Option<Mission>,
    /// The stored mission's item and state (resumed after a pause).
    progress: MissionProgress,
    runner: Option<MissionRunner>,
    /// Offboard's stream and what it flies (offboard.rs).
    offboard: Offboard,
    /// The geofence, rally points and breach episode (fence.rs).
    fences: fence::FenceState,
    /// Speeds set by the DO_CHANGE_SPEED command: repositions and missions fly them.
    speeds: Speeds,
    home_ned_m: Vector3<f64>,
    hold_target: PositionTarget,
    /// Wall-clock age of the last ground-station heartbeat, s; `None` until one is seen.
    gcs_age_s: Option<f64>,
    gcs_failsafe: bool,
    battery: BatteryEstimator,
    // Bring-up (bringup.rs).
    /// Motor test or ESC calibration output while disarmed (motor_test.rs).
    bench: Option<Bench>,
    /// The power monitor's last reading: when, and the pack voltage, V.
    pack_seen: Option<(u64, f64)>,
    /// The sensor calibration running, fed every tick (calibration/).
    calibration: Option<Calibration>,
    /// Pre-arm refuses sensors never calibrated (CAL_*_ID = 0); the vehicle binaries set it.
    calibration_required: bool,
    /// After a mag or accel calibration: still ticks counted towards restarting the filter.
    nav_reset_still_ticks: Option<u32>,
    last_us: Option<u64>,
    events: Vec<Event>,
    tel: Telemetry,
}

impl FlightCore {
    /// Refuses parameters whose attitude weights fail anywhere on the validation grid
    /// (reported as that point's solver error) or whose position weights do not solve.
    pub fn new(vehicle: Vehicle, params: ParamSet) -> Result<Self, CareError> {
        let inertia = Vector3::from(vehicle.inertia_kg_m2);
        let mut att = AttitudeLqr::new(
            inertia,
            config::attitude_weights(&params),
            config::attitude_integrator(&params),
        )
        .map_err(|e| e.source)?;
        att.set_solve(SolveConfig::from_params(&params));
        let mut pos = PositionLqr::new(
            vehicle.mass_kg,
            config::position_weights(&params),
            config::position_limits(&params),
        )?;
        pos.set_drag(vehicle.drag.linear_n_per_m_s);
        let tick = config::tick_params(&params);
        let mixer = Mixer::new(&vehicle, tick.idle_pw_us);
        let hold = PositionTarget::hold(Vector3::zeros(), 0.0);
        Ok(FlightCore {
            safety: config::safety_config(&params),
            pilot: Pilot::new(ManualConfig::from_params(&params)),
            sense: Sensing::new(&params),
            battery: BatteryEstimator::new(BatteryConfig::from_params(&params)),
            ctl: Control::new(att, pos, mixer),
            land: LandDetector::default(),
            non_finite: NonFiniteGuard::default(),
            pos_loss: PositionLoss::default(),
            tick,
            vehicle,
            mode: Mode::Idle,
            armed: false,
            mission: None,
            progress: MissionProgress::default(),
            runner: None,
            offboard: Offboard::default(),
            fences: fence::FenceState::default(),
            speeds: Speeds::default(),
            home_ned_m: Vector3::zeros(),
            hold_target: hold,
            gcs_age_s: None,
            gcs_failsafe: false,
            bench: None,
            pack_seen: None,
            params,
            calibration: None,
            calibration_required: false,
            nav_reset_still_ticks: None,
            last_us: None,
            events: Vec::with_capacity(EVENT_CAPACITY),
            tel: Telemetry::at_rest(hold),
        })
    }

    pub fn step(&mut self, sensors: &Sensors, now_us: u64) -> Actuators {
        // Sanitize: NaN, infinite and out-of-range fields are dropped here, once.
        let (clean, rejected) = finite::sanitize(sensors);
        let rejected_samples = self.tel.rejected_samples + u64::from(rejected.count());
        let dt_s = self.tick_dt_s(now_us);
        if let Some(c) = self.calibration.as_mut() {
            c.feed(clean.imu.as_ref(), now_us);
        }
        self.nav_reset_when_still(clean.imu.as_ref());

        // Navigate.
        let mut non_finite = self.sense.update(&clean, dt_s, now_us, &self.params);
        self.learn_thrust_scale(dt_s, now_us);

        // Setpoint: the pilot, then the commander's mode, then the guards on it.
        self.update_pilot(now_us);
        self.offboard_loss(now_us);
        let nav = self.nav_state();
        let setpoint = self.setpoint(&nav, now_us, dt_s);
        let setpoint = self.fence_setpoint(setpoint, &nav, now_us);
        let setpoint = self.without_position(setpoint, now_us);
        let (setpoint, bad_setpoint) = self.guard_setpoint(setpoint, &nav);
        non_finite = non_finite.or(bad_setpoint);

        // Control.
        let input = self.control_input(dt_s);
        let mut out = self.ctl.run(setpoint.as_ref(), &input, &self.tick);
        self.after_control(setpoint.as_ref(), &input, &out);

        // Guard the controller outputs before mixing, then the named failsafe.
        let hover_n = self.hover_thrust_n();
        non_finite = non_finite.or(self.ctl.guard_output(&mut out, hover_n));
        self.non_finite_failsafe(non_finite, now_us);

        // Safety last: it can always force the motors off.
        self.safety_check(now_us);

        // Mix and output.
        let (act, mixed) = self.mix(&out, setpoint.is_some(), now_us);
        let sp_below = matches!(setpoint, Some(Setpoint::Position(t))
            if t.pos_ned_m.z > nav.pos_ned_m.z + land::SETPOINT_BELOW_M);
        self.detect_landing(out.thrust_n, setpoint.is_some(), sp_below, now_us);

        // Telemetry.
        self.tel = self.snapshot(
            &nav,
            &input,
            &out,
            &act,
            mixed,
            non_finite,
            rejected_samples,
        );
        act
    }

    /// What the control output tells the rest of the core: the position-holding trim that a
    /// position loss keeps, and the planned acceleration the attitude filter takes out.
    fn after_control(
        &mut self,
        setpoint: Option<&Setpoint>,
        input: &ControlInput,
        out: &ControlOutput,
    ) {
        let position_sp = matches!(setpoint, Some(Setpoint::Position(_)));
        self.pos_loss
            .track_trim(input.airborne, position_sp, &out.q_ref, input.dt_s);
        let planned = (position_sp && input.airborne).then_some(out.target.acc_ned_m_s2);
        self.sense.nav.expect_accel(planned);
    }

    /// The tick's time step, s, bounded so a stall or a repeated stamp cannot blow up the
    /// integrators; 1 ms on the first tick.
    fn tick_dt_s(&mut self, now_us: u64) -> f64 {
        let dt_s = match self.last_us {
            Some(t) => (now_us.saturating_sub(t) as f64 * 1e-6).clamp(1e-5, 0.05),
            None => 1e-3,
        };
        self.last_us = Some(now_us);
        dt_s
    }

    fn control_input(&self, dt_s: f64) -> ControlInput {
        let nav = &self.sense.nav;
        ControlInput {
            attitude: nav.attitude(),
            rate_rad_s: nav.rate_rad_s(),
            pos_ned_m: nav.pos_ned_m(),
            vel_ned_m_s: nav.vel_ned_m_s(),
            dt_s,
            airborne: self.armed && !self.land.landed,
            mass_kg: self.vehicle.mass_kg,
            accel_bias_ne_m_s2: nav.accel_bias_ne_m_s2(),
            last_target: self.tel.target,
        }
    }

    /// The motor pulses: mixed while armed with a setpoint, idle while armed without,
    /// the bench's (motor test, ESC calibration) while disarmed, else off.
    fn mix(&mut self, out: &ControlOutput, flying: bool, now_us: u64) -> (Actuators, bool) {
        let mut act = Actuators::off();
        self.ctl.no_thrust_command();
        if self.armed {
            act.armed = true;
            if !flying {
                act.motor_pw_us = [self.tick.idle_pw_us; 4];
                return (act, false);
            }
            let volts = control::voltage_thrust_scale(
                self.battery.state(),
                self.tick.battery_scale,
                self.vehicle.battery.thrust_ref_v,
            );
            let Mixed { pw_us, saturated } = self.ctl.mix(out, &self.tick, volts);
            act.motor_pw_us = pw_us;
            return (act, saturated);
        }
        if let Some(pw) = self.bench_pulses(now_us) {
            act.armed = true;
            act.motor_pw_us = pw;
        }
        (act, false)
    }

    /// `sp_below`: a position setpoint under the vehicle (a hold or reposition aimed into
    /// the ground) asks it down as a landing does.
    fn detect_landing(
        &mut self,
        thrust_n: f64,
        flying_setpoint: bool,
        sp_below: bool,
        now_us: u64,
    ) {
        let descending = matches!(self.mode, Mode::Land)
            || sp_below
            || (self.runner.is_some() && matches!(self.mode, Mode::Mission | Mode::Rtl))
            || self.pilot.descending(self.mode);
        let input = LandInput {
            armed: self.armed,
            alt_m: self.sense.nav.alt_m(),
            vz_m_s: self.sense.nav.vel_ned_m_s().z,
            thrust_n,
            hover_n: self.hover_thrust_n(),
            flying_setpoint,
            descending,
            disarm_prflt_us: self.tick.disarm_prflt_us,
            disarm_land_us: self.tick.disarm_land_us,
        };
        match self.land.update(&input, now_us) {
            None => {}
            Some(LandEvent::TookOff) => self.push(Event::TookOff),
            Some(LandEvent::Landed) => {
                self.ctl.reset_integrators();
                self.push(Event::Landed);
            }
            Some(LandEvent::AutoDisarm(why)) => {
                self.push(Event::AutoDisarmed(why));
                self.disarm();
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn snapshot(
        &mut self,
        nav: &NavState,
        input: &ControlInput,
        out: &ControlOutput,
        act: &Actuators,
        mixer_saturated: bool,
        non_finite: Option<Stage>,
        rejected_samples: u64,
    ) -> Telemetry {
        Telemetry {
            time_us: self.last_us.unwrap_or(0),
            attitude: input.attitude,
            rate_rad_s: input.rate_rad_s,
            pos_ned_m: nav.pos_ned_m,
            vel_ned_m_s: nav.vel_ned_m_s,
            alt_m: -nav.pos_ned_m.z,
            armed: self.armed,
            mode: self.mode,
            landed: self.land.landed,
            motor_pw_us: act.motor_pw_us,
            thrust_n: out.thrust_n,
            torque_n_m: out.torque_n_m,
            q_ref: out.q_ref,
            target: out.target,
            mission_current: self.progress.current,
            mission_state: self.progress.state,
            last_kill: self.tel.last_kill,
            estimator_converged: self.sense.nav.converged(),
            gyro_bias_rad_s: self.sense.nav.gyro_bias(),
            mixer_saturated,
            thrust_scale: self.ctl.thrust_scale.scale(),
            non_finite_ticks: self.tel.non_finite_ticks + u64::from(non_finite.is_some()),
            last_non_finite: non_finite.or(self.tel.last_non_finite),
            rejected_samples,
            att_solve_failures: self.ctl.att.solve_failures(),
            att_gain_age_s: self.ctl.attitude_gain_age_s(self.last_us.unwrap_or(0)),
            stick_source: self.pilot.stick_source,
            sticks: self.pilot.sticks,
        }
    }

    /// The thrust scale learns from last tick's command and this tick's specific force.
    fn learn_thrust_scale(&mut self, dt_s: f64, now_us: u64) {
        // In flight, and clear of the ground by the range finder: a touchdown the land
        // detector missed (it looks only in descending modes) must not teach g/command.
        let alt_m = self.sense.nav.alt_m();
        let airborne = self.armed && !self.land.landed && alt_m > LEARN_MIN_ALT_M;
        let force_z = self.sense.nav.specific_force_body_m_s2().z;
        let saturated = self.tel.mixer_saturated;
        let mass_kg = self.vehicle.mass_kg;
        let alarm = self
            .ctl
            .learn_thrust_scale(force_z, mass_kg, dt_s, airborne, saturated);
        self.thrust_scale_alarm(alarm, now_us);
    }

    /// The thrust scale out of its band is the named failsafe: land. A drop is announced.
    fn thrust_scale_alarm(&mut self, alarm: Option<ScaleAlarm>, now_us: u64) {
        match alarm {
            None => {}
            Some(ScaleAlarm::OutOfBand(wanted)) => {
                self.push(Event::ThrustScaleOutOfBand(wanted));
                if self.mode != Mode::Land {
                    self.start_land(now_us);
                }
            }
            Some(ScaleAlarm::Dropped) => self.push(Event::ThrustDropped),
        }
    }

    fn hover_thrust_n(&self) -> f64 {
        self.vehicle.mass_kg * GRAVITY_M_S2
    }

    fn nav_state(&self) -> NavState {
        let nav = &self.sense.nav;
        NavState {
            pos_ned_m: nav.pos_ned_m(),
            vel_ned_m_s: nav.vel_ned_m_s(),
            yaw_rad: yaw_of(&nav.attitude()),
            landed: self.land.landed,
        }
    }

    fn push(&mut self, e: Event) {
        if self.events.len() < EVENT_CAPACITY {
            self.events.push(e);
        }
    }

    /// Events since the last call, oldest first.
    pub fn drain_events(&mut self) -> std::vec::Drain<'_, Event> {
        self.events.drain(..)
    }

    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    pub fn telemetry(&self) -> &Telemetry {
        &self.tel
    }

    pub fn mission(&self) -> Option<&Mission> {
        self.mission.as_ref()
    }

    /// The stored mission's current item and state (MISSION_CURRENT).
    pub fn mission_progress(&self) -> MissionProgress {
        self.progress
    }

    pub fn attitude_controller(&self) -> &AttitudeLqr {
        &self.ctl.att
    }

    pub fn last_rc(&self) -> Option<RcInput> {
        self.sense.last_rc
    }

    /// The receiver's last frame as it came, before calibration and mapping.
    pub fn last_rc_raw(&self) -> Option<RcInput> {
        self.sense.last_rc_raw
    }

    /// Ages of the sensor sources, for health reporting.
    pub fn ages(&self, now_us: u64) -> SourceAges {
        self.sense.ages(now_us)
    }

    /// Whether a position fix has started the horizontal filter.
    pub fn position_valid(&self) -> bool {
        self.sense.nav.position_valid()
    }

    /// The take-off point in the local frame.
    pub fn home_ned_m(&self) -> Vector3<f64> {
        self.home_ned_m
    }

    /// The battery estimate, once a power-monitor reading has arrived.
    pub fn battery(&self) -> Option<&BatteryState> {
        self.battery.state()
    }

    pub fn gcs_failsafe(&self) -> bool {
        self.gcs_failsafe
    }

    /// MANUAL_CONTROL arrived (the link calls this on every message).
    pub fn set_manual_control(&mut self, sticks: Sticks) {
        self.pilot.gcs_sticks = Some(sticks.clamped());
    }

    /// Wall-clock age of the last MANUAL_CONTROL, s, measured by the link as the heartbeat's
    /// is; older than MAN_LOSS_T it no longer counts as a stick source.
    /// Whether the GPS is still averaging its first fixes into home (arming waits for it).
    pub fn set_home_survey(&mut self, surveying: bool) {
        self.sense.home_survey = surveying;
    }

    pub fn set_manual_control_age(&mut self, age_s: Option<f64>) {
        self.pilot.gcs_sticks_age_s = age_s;
    }

    /// Whether a horizontal source was fused within COM_POS_FS_DELAY.
    pub fn position_source_ok(&self, now_us: u64) -> bool {
        self.sense.nav.position_ok(now_us, self.tick.pos_loss_s)
    }

    /// What is missing for a horizontal position ("vision lost", ...), `None` when good.
    pub fn position_problem(&self, now_us: u64) -> Option<&'static str> {
        self.sense
            .nav
            .position_problem(now_us, self.tick.pos_loss_s)
    }

    /// The estimator's flags, test ratios and uncertainties (ESTIMATOR_STATUS), a source
    /// counting as lost after COM_POS_FS_DELAY as for the position failsafe.
    pub fn estimator_health(&self, now_us: u64) -> EstimatorHealth {
        self.sense.nav.health(now_us, self.tick.pos_loss_s)
    }

    /// The horizontal sources' state (SYS_STATUS, the log).
    pub fn position_sources(&self) -> &SourcesStatus {
        self.sense.nav.sources()
    }

    /// The last GPS fix as received (GPS_RAW_INT).
    pub fn last_gps_fix(&self) -> Option<&PositionFix> {
        self.sense.nav.last_gps()
    }

    pub fn position_source_config(&self) -> &SourceConfig {
        self.sense.nav.source_config()
    }

    /// A vision / motion-capture sample from the link, fused at the next step. Arrival is
    /// `now_us` (the vehicle clock); when the slots are full the oldest is dropped.
    pub fn vision_sample(&mut self, s: VisionSample, now_us: u64) {
        self.sense.vision_sample(s, now_us);
    }

    /// An optical-flow sample (OPTICAL_FLOW_RAD or the PMW3901), fused at the next step.
    pub fn flow_sample(&mut self, s: FlowSample, now_us: u64) {
        self.sense.flow_sample(s, now_us);
    }
}

impl Telemetry {
    /// Disarmed on the ground, before the first tick.
    fn at_rest(target: PositionTarget) -> Self {
        Telemetry {
            time_us: 0,
            attitude: UnitQuaternion::identity(),
            rate_rad_s: Vector3::zeros(),
            pos_ned_m: Vector3::zeros(),
            vel_ned_m_s: Vector3::zeros(),
            alt_m: 0.0,
            armed: false,
            mode: Mode::Idle,
            landed: true,
            motor_pw_us: [Actuators::OFF_US; 4],
            thrust_n: 0.0,
            torque_n_m: Vector3::zeros(),
            q_ref: UnitQuaternion::identity(),
            target,
            mission_current: 0,
            mission_state: MissionState::NotStarted,
            last_kill: None,
            estimator_converged: false,
            gyro_bias_rad_s: Vector3::zeros(),
            mixer_saturated: false,
            thrust_scale: 1.0,
            non_finite_ticks: 0,
            last_non_finite: None,
            rejected_samples: 0,
            att_solve_failures: 0,
            att_gain_age_s: 0.0,
            stick_source: None,
            sticks: None,
        }
    }
}
