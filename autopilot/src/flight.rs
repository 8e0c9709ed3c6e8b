//! One synchronous tick, in a fixed order:
//! sense → estimate → mission/setpoint → control → safety → mix → output.
//! The same `FlightCore::step` runs on the Pi, in SITL and in the in-process tests.

use crate::battery::{BatteryConfig, BatteryEstimator, BatteryLevel, BatterySample, BatteryState};
use crate::control::attitude::{AttitudeIntegrator, AttitudeLqr, AttitudeWeights, WeightsError};
use crate::control::care::CareError;
use crate::control::mixer::Mixer;
use crate::control::position::{PositionLimits, PositionLqr, PositionWeights};
use crate::control::thrust_scale::ThrustScale;
use crate::mission::{
    Mission, MissionConfig, MissionItem, MissionRunner, NavState, PositionTarget,
};
use crate::nav::{Navigator, NavigatorConfig};
use crate::safety::finite::{self, Stage};
use crate::safety::{autoarm_failure, KillReason, SafetyConfig, SourceAges};
use crate::types::{Actuators, Sensors};
use nalgebra::{UnitQuaternion, Vector3};
use params::Param;
use params::{ParamError, ParamSet, Vehicle, GRAVITY_M_S2};

/// What the vehicle is doing; the link maps these onto PX4's custom modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// On the ground (armed at idle or disarmed), or nothing to fly.
    Idle,
    Takeoff,
    /// Holding the current position (PX4 AUTO.LOITER).
    Hold,
    Mission,
    Land,
    /// An external setpoint (tests, PX4 OFFBOARD).
    Offboard,
}

/// An external setpoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    Position(PositionTarget),
    /// Attitude held directly with altitude control (the report's step experiments).
    AttitudeAltitude {
        q_ref: UnitQuaternion<f64>,
        alt_m: f64,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    Arm,
    Disarm,
    /// Motors off now, in flight too (MAVLink param2 = 21196).
    Kill,
    /// Take off to `alt_m` above the current point; `None` uses MIS_TAKEOFF_ALT.
    Takeoff {
        alt_m: Option<f64>,
    },
    Land,
    Hold,
    /// Replace the stored mission (not while flying it).
    SetMission(Mission),
    ClearMission,
    /// Fly to and hold a point (MAV_CMD_DO_REPOSITION).
    Reposition(PositionTarget),
    StartMission,
    Offboard(Setpoint),
}

/// Why a command was refused; the text goes into STATUSTEXT and COMMAND_ACK.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// Cannot ever run in this state (MAV_RESULT_DENIED).
    #[error("{0}")]
    Denied(String),
    /// May run later (MAV_RESULT_TEMPORARILY_REJECTED).
    #[error("{0}")]
    NotNow(String),
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SetParamError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("{name} = {value} refused: {source}")]
    Unsolvable {
        name: String,
        value: f64,
        source: Box<WeightsError>,
    },
    #[error(
        "{0} refused: another attitude weight changed while it was being checked; send it again"
    )]
    Stale(&'static str),
}

/// The parameters whose change re-validates the attitude LQR over its flight envelope.
pub const ATTITUDE_WEIGHTS: [Param; 4] = [
    Param::ATT_LQR_Q_ANG,
    Param::ATT_LQR_Q_RATE,
    Param::ATT_LQR_Q_YAW,
    Param::ATT_LQR_R,
];

/// An attitude-weight change's flight-envelope check, made by
/// [`FlightCore::begin_set_param`]. [`ParamCheck::run`] is pure and takes milliseconds, so
/// the link runs it off the control thread.
#[derive(Clone, Debug)]
pub struct ParamCheck {
    pub param: Param,
    pub value: f64,
    inertia_kg_m2: Vector3<f64>,
    weights: AttitudeWeights,
    verdict: Option<Result<(), WeightsError>>,
}

impl ParamCheck {
    pub fn run(&mut self) {
        self.verdict = Some(crate::control::attitude::validate_envelope(
            &self.inertia_kg_m2,
            &self.weights,
        ));
    }
}

/// Things that happened during a tick, for STATUSTEXT and mission messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    Armed,
    Disarmed,
    Killed(KillReason),
    TookOff,
    Landed,
    /// Disarmed by itself on the ground: COM_DISARM_PRFLT (never took off) or
    /// COM_DISARM_LAND (after a landing) ran out.
    AutoDisarmed(AutoDisarm),
    MissionItemReached(usize),
    MissionFinished,
    /// The ground station went quiet for GCS_LOSS_T in flight: landing.
    GcsLostLanding,
    GcsRegained,
    /// A stage produced a NaN or infinite value in flight: its state was reset, the tick
    /// flew zero torque at hover thrust, and the vehicle is landing.
    NonFiniteLanding(Stage),
    /// The control loop did not tick for this long (ms), wall clock: the watchdog cut the
    /// motors.
    LoopStalled(u32),
    /// The battery estimate fell to this level (Low warns; Critical and Emergency land a
    /// flying vehicle).
    Battery(BatteryLevel),
}

/// Which ground timer disarmed the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AutoDisarm {
    /// Armed but never took off within COM_DISARM_PRFLT.
    Preflight,
    /// Landed for COM_DISARM_LAND.
    Landed,
}

/// Landed state as EXTENDED_SYS_STATE reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LandedState {
    OnGround,
    Takeoff,
    InAir,
    Landing,
}

/// A snapshot of the vehicle after each tick, for telemetry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    pub time_us: u64,
    pub attitude: UnitQuaternion<f64>,
    pub rate_rad_s: Vector3<f64>,
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    /// Height above ground from the LIDAR filter, m.
    pub alt_m: f64,
    pub armed: bool,
    pub mode: Mode,
    pub landed: bool,
    pub motor_pw_us: [f64; 4],
    pub thrust_n: f64,
    pub torque_n_m: Vector3<f64>,
    pub q_ref: UnitQuaternion<f64>,
    pub target: PositionTarget,
    pub mission_current: usize,
    pub last_kill: Option<KillReason>,
    pub estimator_converged: bool,
    pub gyro_bias_rad_s: Vector3<f64>,
    pub mixer_saturated: bool,
    /// Real rotor thrust per commanded thrust, learned in flight (MPC_USE_HTE).
    pub thrust_scale: f64,
    /// Ticks on which some stage's output was non-finite, since start.
    pub non_finite_ticks: u64,
    /// The stage that was non-finite most recently.
    pub last_non_finite: Option<Stage>,
    /// Sensor fields dropped as NaN, infinite or beyond full scale, since start.
    pub rejected_samples: u64,
    /// Ticks whose attitude re-solve failed (the last good gain was flown), since start.
    pub att_solve_failures: u64,
    /// Age of the attitude gain in use, s: 0 while every tick re-solves.
    pub att_gain_age_s: f64,
}

const EVENT_CAPACITY: usize = 32;
/// Consecutive non-finite ticks for this long cut the motors, s: landing on zero torque
/// is only safe for a moment.
pub const NONFINITE_KILL_S: f64 = 0.25;

pub struct FlightCore {
    vehicle: Vehicle,
    params: ParamSet,
    mixer: Mixer,
    nav: Navigator,
    att_ctl: AttitudeLqr,
    pos_ctl: PositionLqr,
    safety: SafetyConfig,
    tick: TickParams,
    mode: Mode,
    armed: bool,
    mission: Option<Mission>,
    runner: Option<MissionRunner>,
    offboard: Option<Setpoint>,
    home_ned_m: Vector3<f64>,
    hold_target: PositionTarget,
    last_us: Option<u64>,
    last_imu_us: Option<u64>,
    last_lidar_us: Option<u64>,
    last_rc_us: Option<u64>,
    rc_switch_armed: bool,
    last_rc: Option<crate::types::RcInput>,
    /// Wall-clock age of the last ground-station heartbeat, s; `None` until one is seen.
    gcs_age_s: Option<f64>,
    gcs_failsafe: bool,
    landed: bool,
    /// Heading of the setpoint after the slew limits and its rate, rad and rad/s.
    yaw_sp_rad: Option<(f64, f64)>,
    /// Since when the land detector has seen ground contact, µs.
    touchdown_since_us: Option<u64>,
    landed_since_us: Option<u64>,
    /// Lifted off since the last arming: picks COM_DISARM_LAND over COM_DISARM_PRFLT.
    flown_since_arm: bool,
    /// Real thrust per commanded thrust, learned in flight.
    thrust_scale: ThrustScale,
    /// The collective thrust sent to the mixer last tick, N.
    last_thrust_cmd_n: f64,
    events: Vec<Event>,
    tel: Telemetry,
    /// Since when every tick has had a non-finite stage, µs.
    non_finite_since_us: Option<u64>,
    /// When the attitude gain in use was solved, µs.
    att_gain_since_us: u64,
    battery: BatteryEstimator,
}

fn attitude_weights(p: &ParamSet) -> AttitudeWeights {
    AttitudeWeights {
        q_ang: p.get(params::Param::ATT_LQR_Q_ANG),
        q_rate: p.get(params::Param::ATT_LQR_Q_RATE),
        q_yaw_scale: p.get(params::Param::ATT_LQR_Q_YAW),
        r: p.get(params::Param::ATT_LQR_R),
    }
}

fn attitude_integrator(p: &ParamSet) -> AttitudeIntegrator {
    AttitudeIntegrator {
        gain: p.get(params::Param::ATT_I_GAIN),
        limit_n_m: p.get(params::Param::ATT_I_LIM),
    }
}

fn position_weights(p: &ParamSet) -> PositionWeights {
    PositionWeights {
        q_pos: p.get(params::Param::POS_LQR_Q_POS),
        q_vel: p.get(params::Param::POS_LQR_Q_VEL),
        r: p.get(params::Param::POS_LQR_R),
    }
}

fn position_limits(p: &ParamSet) -> PositionLimits {
    PositionLimits {
        max_tilt_rad: p.get(params::Param::POS_MAX_TILT).to_radians(),
        max_acc_z_m_s2: p.get(params::Param::POS_MAX_ACC_Z),
        i_gain: p.get(params::Param::POS_I_GAIN),
    }
}

fn mission_config(p: &ParamSet) -> MissionConfig {
    MissionConfig {
        climb_speed_m_s: p.get(params::Param::MIS_CLIMB_SPEED),
        land_speed_m_s: p.get(params::Param::MIS_LAND_SPEED),
        cruise_speed_m_s: p.get(params::Param::MIS_CRUISE_SPEED),
        accel_m_s2: 1.0,
        acceptance_m: p.get(params::Param::MIS_ACC_RAD),
        takeoff_tolerance_m: p.get(params::Param::MIS_TKO_ACC),
        yaw_rate_rad_s: p.get(params::Param::MIS_YAW_RATE).to_radians(),
    }
}

/// Parameters the tick reads, resolved once per change: a lookup by name every tick
/// would scan the table in the control loop.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TickParams {
    idle_pw_us: f64,
    gcs_loss_s: f64,
    yaw_rate_rad_s: f64,
    yaw_acc_rad_s2: f64,
    /// Scale motor commands by the learned thrust scale (MPC_USE_HTE).
    use_thrust_scale: bool,
    /// Ground auto-disarm delays; `None` when the parameter is 0 (never).
    disarm_prflt_us: Option<u64>,
    disarm_land_us: Option<u64>,
}

fn tick_params(p: &ParamSet) -> TickParams {
    TickParams {
        idle_pw_us: p.get(params::Param::MOT_PW_IDLE),
        gcs_loss_s: p.get(params::Param::GCS_LOSS_T),
        yaw_rate_rad_s: p.get(params::Param::MIS_YAW_RATE).to_radians(),
        yaw_acc_rad_s2: p.get(params::Param::MIS_YAW_ACC).to_radians(),
        use_thrust_scale: p.get(params::Param::MPC_USE_HTE) != 0.0,
        disarm_prflt_us: delay_us(p.get(params::Param::COM_DISARM_PRFLT)),
        disarm_land_us: delay_us(p.get(params::Param::COM_DISARM_LAND)),
    }
}

/// A delay parameter in s as µs; 0 (or less) disables it, as in PX4.
fn delay_us(s: f64) -> Option<u64> {
    (s > 0.0).then_some((s * 1e6) as u64)
}

fn safety_config(p: &ParamSet) -> SafetyConfig {
    SafetyConfig {
        rc_loss_s: p.get(params::Param::RC_LOSS_T),
        imu_loss_s: p.get(params::Param::IMU_LOSS_T),
        lidar_loss_s: p.get(params::Param::LIDAR_LOSS_T),
        rc_required: p.get(params::Param::COM_RC_REQ) != 0.0,
    }
}

/// Why a command's numbers cannot be flown (NaN, infinite or absurd), or `None`.
fn command_problem(cmd: &Command) -> Option<&'static str> {
    match cmd {
        Command::Takeoff { alt_m: Some(a) } if !a.is_finite() => {
            Some("take-off altitude is NaN or infinite")
        }
        Command::Reposition(t) => finite::position_target_problem(t),
        Command::Offboard(sp) => setpoint_problem(sp),
        _ => None,
    }
}

fn setpoint_problem(sp: &Setpoint) -> Option<&'static str> {
    match sp {
        Setpoint::Position(t) => finite::position_target_problem(t),
        Setpoint::AttitudeAltitude { q_ref, alt_m } => {
            finite::attitude_target_problem(q_ref, *alt_m)
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

impl FlightCore {
    /// Refuses parameters whose attitude weights fail anywhere on the validation grid
    /// (reported as that point's solver error) or whose position weights do not solve.
    pub fn new(vehicle: Vehicle, params: ParamSet) -> Result<Self, CareError> {
        let inertia = Vector3::from(vehicle.inertia_kg_m2);
        let att_ctl = AttitudeLqr::new(
            inertia,
            attitude_weights(&params),
            attitude_integrator(&params),
        )
        .map_err(|e| e.source)?;
        let pos_ctl = PositionLqr::new(
            vehicle.mass_kg,
            position_weights(&params),
            position_limits(&params),
        )?;
        let tick = tick_params(&params);
        let battery = BatteryEstimator::new(BatteryConfig::from_params(&params));
        let mixer = Mixer::new(&vehicle, tick.idle_pw_us);
        let nav = Navigator::new(NavigatorConfig::from_params(&params));
        let hold = PositionTarget::hold(Vector3::zeros(), 0.0);
        let tel = Telemetry {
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
            target: hold,
            mission_current: 0,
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
        };
        Ok(FlightCore {
            safety: safety_config(&params),
            tick,
            vehicle,
            params,
            mixer,
            nav,
            att_ctl,
            pos_ctl,
            mode: Mode::Idle,
            armed: false,
            mission: None,
            runner: None,
            offboard: None,
            home_ned_m: Vector3::zeros(),
            hold_target: hold,
            last_us: None,
            last_imu_us: None,
            last_lidar_us: None,
            last_rc_us: None,
            rc_switch_armed: false,
            last_rc: None,
            gcs_age_s: None,
            gcs_failsafe: false,
            landed: true,
            yaw_sp_rad: None,
            touchdown_since_us: None,
            landed_since_us: None,
            flown_since_arm: false,
            thrust_scale: ThrustScale::default(),
            last_thrust_cmd_n: 0.0,
            events: Vec::with_capacity(EVENT_CAPACITY),
            tel,
            non_finite_since_us: None,
            att_gain_since_us: 0,
            battery,
        })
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

    pub fn last_rc(&self) -> Option<crate::types::RcInput> {
        self.last_rc
    }

    /// Whether a position fix has started the horizontal filter.
    pub fn position_valid(&self) -> bool {
        self.nav.position_valid()
    }

    /// The take-off point in the local frame.
    pub fn home_ned_m(&self) -> Vector3<f64> {
        self.home_ned_m
    }

    pub fn landed_state(&self) -> LandedState {
        match (self.landed, self.mode) {
            (true, _) => LandedState::OnGround,
            (false, Mode::Takeoff) => LandedState::Takeoff,
            (false, Mode::Land) => LandedState::Landing,
            (false, _) => LandedState::InAir,
        }
    }

    /// The ground station's heartbeat age, measured by the link on the wall clock (the
    /// vehicle's own clock may run faster in SITL). Losing it in flight lands the vehicle.
    pub fn set_gcs_heartbeat_age(&mut self, age_s: Option<f64>, now_us: u64) {
        self.gcs_age_s = age_s;
        let lost = age_s.is_some_and(|a| a > self.tick.gcs_loss_s);
        if lost && !self.gcs_failsafe && self.armed && !self.landed {
            self.gcs_failsafe = true;
            if self.mode != Mode::Land {
                let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
                self.start_runner(mission, Mode::Land, now_us);
            }
            self.push(Event::GcsLostLanding);
        } else if !lost && self.gcs_failsafe {
            self.gcs_failsafe = false;
            self.push(Event::GcsRegained);
        }
    }

    /// A power-monitor reading (the loop passes each one before the step). Critical and
    /// Emergency land a flying vehicle; both land where it is until the return-to-launch
    /// of the manual-modes work gives Critical somewhere better to go.
    pub fn battery_sample(&mut self, sample: &BatterySample, now_us: u64) {
        let Some(level) = self.battery.update(sample, now_us) else {
            return;
        };
        self.push(Event::Battery(level));
        let flying = self.armed && !self.landed;
        if level >= BatteryLevel::Critical && flying && self.mode != Mode::Land {
            let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
            self.start_runner(mission, Mode::Land, now_us);
        }
    }

    /// The battery estimate, once a power-monitor reading has arrived.
    pub fn battery(&self) -> Option<&BatteryState> {
        self.battery.state()
    }

    pub fn gcs_failsafe(&self) -> bool {
        self.gcs_failsafe
    }

    pub fn attitude_controller(&self) -> &AttitudeLqr {
        &self.att_ctl
    }

    /// Events since the last call, oldest first.
    pub fn drain_events(&mut self) -> std::vec::Drain<'_, Event> {
        self.events.drain(..)
    }

    fn push(&mut self, e: Event) {
        // Bounded so a link that stops draining cannot grow the vehicle's memory.
        if self.events.len() < EVENT_CAPACITY {
            self.events.push(e);
        }
    }

    /// Sets a parameter and applies it at once: new LQR weights re-solve the gains. A value
    /// out of range, or weights that leave the Riccati equation unsolvable, change nothing.
    pub fn set_param(&mut self, param: Param, value: f64) -> Result<f64, SetParamError> {
        let old = self.params.set(param, value)?;
        if let Err(source) = self.apply_params() {
            self.params
                .set(param, old)
                .expect("the old value was valid");
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(SetParamError::Unsolvable {
                name: param.name().to_string(),
                value,
                source: Box::new(source),
            });
        }
        Ok(old)
    }

    /// The first half of [`FlightCore::set_param`] for a caller on the control thread: the
    /// cheap range check now, and, for an attitude LQR weight, the flight-envelope check (a
    /// few hundred Riccati solves) as a [`ParamCheck`] to run on another thread and hand to
    /// [`FlightCore::finish_set_param`]. `Ok(None)`: nothing costly to check, so call
    /// `set_param`.
    pub fn begin_set_param(
        &self,
        param: Param,
        value: f64,
    ) -> Result<Option<ParamCheck>, SetParamError> {
        param.def().check(value)?;
        if !ATTITUDE_WEIGHTS.contains(&param) {
            return Ok(None);
        }
        let mut candidate = self.params.clone();
        candidate.set(param, value)?;
        Ok(Some(ParamCheck {
            param,
            value,
            inertia_kg_m2: Vector3::from(self.vehicle.inertia_kg_m2),
            weights: attitude_weights(&candidate),
            verdict: None,
        }))
    }

    /// Applies a change whose [`ParamCheck::run`] has run: refused if the check failed, or
    /// if the attitude weights changed since it began (then begin again).
    pub fn finish_set_param(&mut self, check: &ParamCheck) -> Result<f64, SetParamError> {
        let unsolvable = |source: WeightsError| SetParamError::Unsolvable {
            name: check.param.name().to_string(),
            value: check.value,
            source: Box::new(source),
        };
        match check.verdict {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(unsolvable(e)),
            None => panic!("finish_set_param before ParamCheck::run"),
        }
        let mut candidate = self.params.clone();
        candidate.set(check.param, check.value)?;
        if attitude_weights(&candidate) != check.weights {
            return Err(SetParamError::Stale(check.param.name()));
        }
        let old = self.params.set(check.param, check.value)?;
        if let Err(source) = self.apply_params_checked(true) {
            self.params
                .set(check.param, old)
                .expect("the old value was valid");
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(unsolvable(source));
        }
        Ok(old)
    }

    fn apply_params(&mut self) -> Result<(), WeightsError> {
        self.apply_params_checked(false)
    }

    /// `envelope_checked`: the attitude weights already passed `validate_envelope`.
    fn apply_params_checked(&mut self, envelope_checked: bool) -> Result<(), WeightsError> {
        let p = &self.params;
        // Solve both before committing either, so a refusal leaves both loops untouched.
        let att = attitude_weights(p);
        let pos = position_weights(p);
        crate::control::position::axis_gains(self.vehicle.mass_kg, &pos)?;
        if envelope_checked {
            self.att_ctl.set_weights_envelope_checked(att)?;
        } else {
            self.att_ctl.set_weights(att)?;
        }
        self.pos_ctl.set_weights(pos)?;
        self.att_ctl.set_integrator(attitude_integrator(p));
        self.pos_ctl.set_limits(position_limits(p));
        self.safety = safety_config(p);
        self.tick = tick_params(p);
        self.nav.set_config(NavigatorConfig::from_params(p));
        self.battery.set_config(BatteryConfig::from_params(p));
        self.mixer = Mixer::new(&self.vehicle, self.tick.idle_pw_us);
        if let Some(r) = self.runner.as_mut() {
            r.set_config(mission_config(p));
        }
        Ok(())
    }

    /// Ages of the sensor sources, for health reporting.
    pub fn ages(&self, now_us: u64) -> SourceAges {
        let age = |t: Option<u64>| t.map(|t| now_us.saturating_sub(t) as f64 * 1e-6);
        SourceAges {
            imu_s: age(self.last_imu_us),
            lidar_s: age(self.last_lidar_us),
            rc_s: age(self.last_rc_us),
            rc_switch_armed: self.rc_switch_armed,
        }
    }

    fn nav_state(&self) -> NavState {
        NavState {
            pos_ned_m: self.nav.pos_ned_m(),
            vel_ned_m_s: self.nav.vel_ned_m_s(),
            yaw_rad: yaw_of(&self.nav.attitude()),
            landed: self.landed,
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
                .last_rc
                .is_some_and(|rc| rc.channels_us[crate::types::RcInput::THROTTLE] > 1100)
        {
            out.push("RC throttle not low");
        }
        if self.battery.level() >= BatteryLevel::Critical {
            out.push("battery critical");
        }
        if !self.nav.converged() {
            out.push("attitude estimator not converged");
        }
        let tilt = (self.nav.attitude() * Vector3::z())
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
            return Err(Refusal::Denied(format!("Command denied: {problem}")));
        }
        match cmd {
            Command::Arm => {
                if self.armed {
                    return Ok(());
                }
                let failures = self.prearm_failures(now_us);
                if !failures.is_empty() {
                    return Err(Refusal::NotNow(format!(
                        "Arming denied: {}",
                        failures.join(", ")
                    )));
                }
                self.arm(now_us);
                Ok(())
            }
            Command::Disarm => {
                if !self.armed {
                    return Ok(());
                }
                if !self.landed {
                    return Err(Refusal::Denied(
                        "Disarm denied: in flight (use kill)".into(),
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
                    return Err(Refusal::NotNow("Takeoff denied: disarmed".into()));
                }
                if !self.landed {
                    return Err(Refusal::NotNow("Takeoff denied: already flying".into()));
                }
                let alt_m = alt_m.unwrap_or(self.params.get(params::Param::MIS_TAKEOFF_ALT));
                let mission = Mission::new(vec![
                    MissionItem::Takeoff { alt_m },
                    MissionItem::Hold {
                        duration_s: 0.0,
                        at: None,
                    },
                ])
                .map_err(|e| Refusal::Denied(format!("Takeoff denied: {e}")))?;
                self.start_runner(mission, Mode::Takeoff, now_us);
                Ok(())
            }
            Command::Land => {
                if !self.armed || self.landed {
                    return Err(Refusal::NotNow("Land denied: not flying".into()));
                }
                let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
                self.start_runner(mission, Mode::Land, now_us);
                Ok(())
            }
            Command::Hold => {
                if !self.armed || self.landed {
                    return Err(Refusal::NotNow("Hold denied: not flying".into()));
                }
                self.hold_target =
                    PositionTarget::hold(self.nav.pos_ned_m(), yaw_of(&self.nav.attitude()));
                self.runner = None;
                self.mode = Mode::Hold;
                Ok(())
            }
            Command::ClearMission => {
                if self.mode == Mode::Mission {
                    return Err(Refusal::NotNow(
                        "Mission clear denied: mission running".into(),
                    ));
                }
                self.mission = None;
                Ok(())
            }
            Command::Reposition(target) => {
                if !self.armed || self.landed {
                    return Err(Refusal::NotNow("Reposition denied: not flying".into()));
                }
                self.hold_target = target;
                self.runner = None;
                self.mode = Mode::Hold;
                Ok(())
            }
            Command::SetMission(m) => {
                if self.mode == Mode::Mission {
                    return Err(Refusal::NotNow(
                        "Mission upload denied: mission running".into(),
                    ));
                }
                self.mission = Some(m);
                Ok(())
            }
            Command::StartMission => {
                let Some(m) = self.mission.clone() else {
                    return Err(Refusal::Denied("Mission start denied: no mission".into()));
                };
                if !self.armed {
                    return Err(Refusal::NotNow("Mission start denied: disarmed".into()));
                }
                if self.landed && !matches!(m.items()[0], MissionItem::Takeoff { .. }) {
                    return Err(Refusal::Denied(
                        "Mission start denied: on the ground and item 0 is not a take-off".into(),
                    ));
                }
                self.start_runner(m, Mode::Mission, now_us);
                Ok(())
            }
            Command::Offboard(sp) => {
                if !self.armed {
                    return Err(Refusal::NotNow("Offboard denied: disarmed".into()));
                }
                self.offboard = Some(sp);
                self.runner = None;
                self.mode = Mode::Offboard;
                Ok(())
            }
        }
    }

    fn start_runner(&mut self, mission: Mission, mode: Mode, now_us: u64) {
        let nav = self.nav_state();
        if self.landed {
            self.home_ned_m = nav.pos_ned_m;
        }
        // Start from the current setpoint in the air so a new mission does not jump.
        let mut from = nav;
        if !self.landed {
            from.pos_ned_m = self.tel.target.pos_ned_m;
            from.yaw_rad = self.tel.target.yaw_rad;
        }
        self.runner = Some(MissionRunner::start(
            mission,
            mission_config(&self.params),
            &from,
            self.home_ned_m,
            now_us,
        ));
        self.offboard = None;
        self.mode = mode;
    }

    fn arm(&mut self, now_us: u64) {
        self.armed = true;
        self.yaw_sp_rad = None;
        self.landed = true;
        self.landed_since_us = Some(now_us);
        self.flown_since_arm = false;
        self.mode = Mode::Idle;
        self.att_ctl.reset_integrator();
        self.pos_ctl.reset_integrator();
        self.push(Event::Armed);
    }

    fn disarm(&mut self) {
        self.armed = false;
        self.mode = Mode::Idle;
        self.runner = None;
        self.offboard = None;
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

    fn kill(&mut self, reason: KillReason) {
        self.tel.last_kill = Some(reason);
        if self.armed {
            self.push(Event::Killed(reason));
            self.disarm();
        }
    }

    pub fn step(&mut self, sensors: &Sensors, now_us: u64) -> Actuators {
        let (clean, rejected) = finite::sanitize(sensors);
        let sensors = &clean;
        let rejected_samples = self.tel.rejected_samples + u64::from(rejected.count());
        let mut non_finite: Option<Stage> = None;
        let dt_s = match self.last_us {
            Some(t) => (now_us.saturating_sub(t) as f64 * 1e-6).clamp(1e-5, 0.05),
            None => 1e-3,
        };
        self.last_us = Some(now_us);

        // Sense and estimate.
        self.nav.update(
            sensors.imu.as_ref(),
            sensors.lidar_range_m,
            sensors.position.as_ref(),
            dt_s,
        );
        if sensors.imu.is_some() {
            self.last_imu_us = Some(now_us);
        }
        if sensors.lidar_range_m.is_some() {
            self.last_lidar_us = Some(now_us);
        }
        if let Some(rc) = &sensors.rc {
            self.last_rc_us = Some(now_us);
            self.rc_switch_armed = rc.switch_armed();
            self.last_rc = Some(*rc);
        }
        if !self.nav_finite() {
            // A poisoned filter never recovers by itself: start it again from the sensors.
            non_finite = Some(Stage::Estimator);
            self.nav = Navigator::new(NavigatorConfig::from_params(&self.params));
        }
        let nav = self.nav_state();
        self.thrust_scale.update(
            self.last_thrust_cmd_n,
            self.nav.specific_force_body_m_s2().z,
            self.vehicle.mass_kg,
            dt_s,
            self.armed && !self.landed,
            self.tel.mixer_saturated,
        );

        // Mission or setpoint.
        let mut setpoint = self.setpoint(&nav, now_us);
        if setpoint.is_some_and(|sp| setpoint_problem(&sp).is_some()) {
            non_finite = non_finite.or(Some(Stage::Setpoint));
            self.runner = None;
            self.offboard = None;
            self.hold_target = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
            self.mode = Mode::Hold;
            setpoint = Some(Setpoint::Position(self.hold_target));
        }

        // Control.
        let q = self.nav.attitude();
        let rate = self.nav.rate_rad_s();
        let airborne = self.armed && !self.landed;
        let (mut thrust_n, mut torque, q_ref, target) = match setpoint {
            None => (0.0, Vector3::zeros(), q, self.tel.target),
            Some(Setpoint::Position(mut t)) => {
                // Slew the heading with rate and acceleration limits: a yaw step would saturate
                // the small yaw authority, lag, and overshoot.
                let (yaw_sp, yaw_rate) = self.slew_yaw(t.yaw_rad, yaw_of(&q), dt_s);
                t.yaw_rad = yaw_sp;
                let acc = self.pos_ctl.accel_command(
                    &(nav.pos_ned_m - t.pos_ned_m),
                    &(nav.vel_ned_m_s - t.vel_ned_m_s),
                    &t.acc_ned_m_s2,
                    dt_s,
                    airborne,
                );
                let ts = self.pos_ctl.thrust_setpoint(&acc, t.yaw_rad, &q);
                let yaw_rate_ref = ts.q_ref.inverse() * Vector3::new(0.0, 0.0, yaw_rate);
                let torque =
                    self.att_ctl
                        .update(&q, &rate, &ts.q_ref, &yaw_rate_ref, dt_s, airborne);
                (ts.thrust_n, torque, ts.q_ref, t)
            }
            Some(Setpoint::AttitudeAltitude { q_ref, alt_m }) => {
                let z_err = Vector3::new(0.0, 0.0, nav.pos_ned_m.z + alt_m);
                let vz_err = Vector3::new(0.0, 0.0, nav.vel_ned_m_s.z);
                let acc =
                    self.pos_ctl
                        .accel_command(&z_err, &vz_err, &Vector3::zeros(), dt_s, airborne);
                let body_down_z = (q * Vector3::z()).z.max(0.5);
                let thrust = self.vehicle.mass_kg * (GRAVITY_M_S2 - acc.z) / body_down_z;
                let torque =
                    self.att_ctl
                        .update(&q, &rate, &q_ref, &Vector3::zeros(), dt_s, airborne);
                let mut t = PositionTarget::hold(nav.pos_ned_m, yaw_of(&q_ref));
                t.pos_ned_m.z = -alt_m;
                (thrust, torque, q_ref, t)
            }
        };

        // Guard the controller outputs before mixing: reset the integrators they may have
        // stored and fly this tick level-neutral at hover thrust.
        let thrust_bad = !thrust_n.is_finite();
        let torque_bad = !finite::finite3(&torque);
        if thrust_bad || torque_bad {
            non_finite = non_finite.or(Some(if thrust_bad {
                Stage::Thrust
            } else {
                Stage::Torque
            }));
            self.att_ctl.reset_integrator();
            self.pos_ctl.reset_integrator();
            torque = Vector3::zeros();
            if thrust_bad {
                thrust_n = self.vehicle.mass_kg * GRAVITY_M_S2;
            }
        }
        self.non_finite_failsafe(non_finite, now_us);
        if self.att_ctl.stale_ticks() == 0 {
            self.att_gain_since_us = now_us;
        }

        // Safety last: it can always force the motors off.
        if self.armed {
            if let Some(reason) = autoarm_failure(&self.safety, &self.ages(now_us)) {
                self.kill(reason);
            }
        }

        // Mix and output.
        let mut act = Actuators::off();
        let mut saturated = false;
        self.last_thrust_cmd_n = 0.0;
        if self.armed {
            act.armed = true;
            if setpoint.is_some() {
                // Thrust and torques both come from the rotors' thrust: both get the scale.
                let scale = if self.tick.use_thrust_scale {
                    self.thrust_scale.scale()
                } else {
                    1.0
                };
                let cmd_n = thrust_n / scale;
                self.last_thrust_cmd_n = cmd_n;
                let out = self.mixer.mix(cmd_n, &(torque / scale));
                act.motor_pw_us = out.pw_us;
                saturated = out.saturated;
            } else {
                act.motor_pw_us = [self.tick.idle_pw_us; 4];
            }
        }
        self.detect_landing(thrust_n, setpoint.is_some(), now_us);

        self.tel = Telemetry {
            time_us: now_us,
            attitude: q,
            rate_rad_s: rate,
            pos_ned_m: nav.pos_ned_m,
            vel_ned_m_s: nav.vel_ned_m_s,
            alt_m: -nav.pos_ned_m.z,
            armed: self.armed,
            mode: self.mode,
            landed: self.landed,
            motor_pw_us: act.motor_pw_us,
            thrust_n,
            torque_n_m: torque,
            q_ref,
            target,
            mission_current: self
                .runner
                .as_ref()
                .map_or(self.tel.mission_current, |r| r.current()),
            last_kill: self.tel.last_kill,
            estimator_converged: self.nav.converged(),
            gyro_bias_rad_s: self.nav.gyro_bias(),
            mixer_saturated: saturated,
            thrust_scale: self.thrust_scale.scale(),
            non_finite_ticks: self.tel.non_finite_ticks + u64::from(non_finite.is_some()),
            last_non_finite: non_finite.or(self.tel.last_non_finite),
            rejected_samples,
            att_solve_failures: self.att_ctl.solve_failures(),
            att_gain_age_s: now_us.saturating_sub(self.att_gain_since_us) as f64 * 1e-6,
        };
        act
    }

    fn nav_finite(&self) -> bool {
        let q = self.nav.attitude();
        q.coords.iter().all(|v| v.is_finite())
            && finite::finite3(&self.nav.rate_rad_s())
            && finite::finite3(&self.nav.pos_ned_m())
            && finite::finite3(&self.nav.vel_ned_m_s())
            && finite::finite3(&self.nav.gyro_bias())
    }

    /// The named failsafe for a non-finite stage: in flight, land (announced once per
    /// episode); armed on the ground, or for NONFINITE_KILL_S without a clean tick, cut.
    fn non_finite_failsafe(&mut self, stage: Option<Stage>, now_us: u64) {
        let Some(stage) = stage else {
            self.non_finite_since_us = None;
            return;
        };
        let first = self.non_finite_since_us.is_none();
        let since = *self.non_finite_since_us.get_or_insert(now_us);
        if !self.armed {
            return;
        }
        let persisted = now_us.saturating_sub(since) as f64 * 1e-6 >= NONFINITE_KILL_S;
        if self.landed || persisted {
            self.kill(KillReason::NonFinite);
            return;
        }
        if first {
            self.push(Event::NonFiniteLanding(stage));
        }
        if self.mode != Mode::Land {
            let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
            self.start_runner(mission, Mode::Land, now_us);
        }
    }

    fn setpoint(&mut self, nav: &NavState, now_us: u64) -> Option<Setpoint> {
        if !self.armed {
            return None;
        }
        match self.mode {
            Mode::Idle => None,
            Mode::Hold => Some(Setpoint::Position(self.hold_target)),
            Mode::Offboard => self.offboard,
            Mode::Takeoff | Mode::Mission | Mode::Land => {
                let runner = self.runner.as_mut()?;
                let st = runner.update(nav, now_us);
                if let Some(i) = st.reached {
                    if self.mode == Mode::Mission {
                        self.push(Event::MissionItemReached(i));
                    }
                }
                if st.finished {
                    if self.mode == Mode::Mission {
                        self.push(Event::MissionFinished);
                    }
                    self.runner = None;
                    if self.landed {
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

    /// Moves the heading setpoint toward `target_rad` at most at MIS_YAW_RATE, speeding up
    /// and braking at MIS_YAW_ACC, so it arrives without overshoot. Returns (yaw, rate).
    fn slew_yaw(&mut self, target_rad: f64, yaw_now_rad: f64, dt_s: f64) -> (f64, f64) {
        let (rate_max, acc_max) = (self.tick.yaw_rate_rad_s, self.tick.yaw_acc_rad_s2);
        let (yaw, rate) = self.yaw_sp_rad.unwrap_or((yaw_now_rad, 0.0));
        let err = wrap_pi(target_rad - yaw);
        // The fastest rate from which the setpoint can still stop at the target.
        let wanted = err.signum() * rate_max.min((2.0 * acc_max * err.abs()).sqrt());
        let dv = acc_max * dt_s;
        let rate = rate + (wanted - rate).clamp(-dv, dv);
        let step = rate * dt_s;
        // Land exactly on the target rather than dither around it.
        let (yaw, rate) = if step.abs() >= err.abs() && (wanted - rate).abs() <= dv {
            (target_rad, 0.0)
        } else {
            (wrap_pi(yaw + step), rate)
        };
        self.yaw_sp_rad = Some((yaw, rate));
        (yaw, rate)
    }

    /// Landed when the LIDAR reads the ground and the vehicle is still, or when the
    /// controller has throttled down far below hover without moving, for 0.3 s.
    fn detect_landing(&mut self, thrust_n: f64, flying_setpoint: bool, now_us: u64) {
        let alt = self.nav.alt_m();
        let vz = self.nav.vel_ned_m_s().z;
        let hover_n = self.vehicle.mass_kg * GRAVITY_M_S2;
        if !self.armed {
            self.landed = true;
            self.touchdown_since_us = None;
            return;
        }
        if self.landed {
            // Lift-off once the vehicle has climbed clear of the ground.
            if flying_setpoint && alt > 0.05 && vz < -0.05 {
                self.landed = false;
                self.landed_since_us = None;
                self.flown_since_arm = true;
                self.push(Event::TookOff);
            } else if !flying_setpoint {
                let (delay_us, why) = if self.flown_since_arm {
                    (self.tick.disarm_land_us, AutoDisarm::Landed)
                } else {
                    (self.tick.disarm_prflt_us, AutoDisarm::Preflight)
                };
                let since = *self.landed_since_us.get_or_insert(now_us);
                if delay_us.is_some_and(|d| now_us.saturating_sub(since) >= d) {
                    self.push(Event::AutoDisarmed(why));
                    self.disarm();
                }
            }
            return;
        }
        let still = vz.abs() < 0.1;
        let contact = still && (alt < 0.03 || thrust_n < 0.4 * hover_n);
        let descending = matches!(self.mode, Mode::Land)
            || self
                .runner
                .as_ref()
                .is_some_and(|_| self.mode == Mode::Mission);
        if contact && descending {
            let since = *self.touchdown_since_us.get_or_insert(now_us);
            if now_us.saturating_sub(since) >= 300_000 {
                self.landed = true;
                self.landed_since_us = Some(now_us);
                self.touchdown_since_us = None;
                self.att_ctl.reset_integrator();
                self.pos_ctl.reset_integrator();
                self.push(Event::Landed);
            }
        } else {
            self.touchdown_since_us = None;
        }
    }
}

#[cfg(test)]
mod non_finite_tests {
    use super::*;
    use crate::types::{ImuSample, PositionFix, RcInput};

    fn sensors(t_us: u64, lidar_m: f64) -> Sensors {
        let i = t_us / 1000;
        Sensors {
            imu: Some(ImuSample {
                gyro_rad_s: Vector3::zeros(),
                accel_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
                mag: i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
            }),
            lidar_range_m: i.is_multiple_of(10).then_some(lidar_m),
            position: i.is_multiple_of(100).then(PositionFix::default),
            rc: Some(RcInput {
                channels_us: [1500, 1500, 1500, 1000, 2000],
            }),
        }
    }

    /// A setpoint that got past the command checks (a runner bug, memory corruption) is
    /// caught before control: the named failsafe lands, and pulses stay finite.
    #[test]
    fn non_finite_setpoint_in_flight_is_the_named_landing_failsafe() {
        let mut c = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut t = 0u64;
        let mut lidar = 0.0;
        let step = |c: &mut FlightCore, t: &mut u64, lidar: f64| {
            *t += 1000;
            let act = c.step(&sensors(*t, lidar), *t);
            assert!(act.motor_pw_us.iter().all(|p| p.is_finite()), "{act:?}");
        };
        for _ in 0..4000 {
            step(&mut c, &mut t, 0.0);
        }
        c.command(Command::Arm, t).unwrap();
        c.command(Command::Takeoff { alt_m: Some(1.0) }, t).unwrap();
        for _ in 0..3000 {
            lidar = f64::min(lidar + 0.001, 1.0);
            step(&mut c, &mut t, lidar);
        }
        assert!(!c.landed);
        c.drain_events().for_each(drop);
        let mut bad = PositionTarget::hold(Vector3::zeros(), 0.0);
        bad.pos_ned_m.z = f64::NAN;
        c.offboard = Some(Setpoint::Position(bad));
        c.mode = Mode::Offboard;
        step(&mut c, &mut t, lidar);
        let events: Vec<_> = c.drain_events().collect();
        assert_eq!(events, vec![Event::NonFiniteLanding(Stage::Setpoint)]);
        assert_eq!(c.telemetry().mode, Mode::Land);
        assert_eq!(c.telemetry().last_non_finite, Some(Stage::Setpoint));
        assert_eq!(c.telemetry().non_finite_ticks, 1);
        assert!(c.telemetry().armed);
        // The land runner's setpoints are clean: no more non-finite ticks.
        for _ in 0..100 {
            step(&mut c, &mut t, lidar);
        }
        assert_eq!(c.telemetry().non_finite_ticks, 1);
        assert!(c.telemetry().target.pos_ned_m.iter().all(|v| v.is_finite()));
    }
}
