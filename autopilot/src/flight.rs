//! One synchronous tick, in a fixed order:
//! sense → estimate → mission/setpoint → control → safety → mix → output.
//! The same `FlightCore::step` runs on the Pi, in SITL and in the in-process tests.

use crate::battery::{BatteryConfig, BatteryEstimator, BatteryLevel, BatterySample, BatteryState};
use crate::calibration::{CalConfig, CalFailure, CalKind, CalValues, Calibration};
use crate::control::attitude::{AttitudeIntegrator, AttitudeLqr, AttitudeWeights, WeightsError};
use crate::control::care::CareError;
use crate::control::mixer::Mixer;
use crate::control::position::{PositionLimits, PositionLqr, PositionWeights};
use crate::control::thrust_scale::ThrustScale;
use crate::estimator::sources::{FlowSample, VisionSample};
use crate::manual::{slew2, switch_position, tilt_attitude, ManualConfig, Sticks};
use crate::mission::{
    Mission, MissionConfig, MissionItem, MissionRunner, NavState, PositionTarget,
};
use crate::nav::{Navigator, NavigatorConfig};
use crate::safety::finite::{self, Stage};
use crate::safety::{autoarm_failure, KillReason, SafetyConfig, SourceAges};
use crate::types::{Actuators, RcInput, Sensors};
use link_protocol::{fltmode_request, ModeRequest};
use nalgebra::{UnitQuaternion, Vector2, Vector3};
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
    /// Return to launch: climb to RTL_RETURN_ALT, fly home, land (PX4 AUTO.RTL).
    Rtl,
    /// Sticks set tilt and yaw rate, the throttle collective thrust (PX4 STABILIZED).
    Stabilized,
    /// As Stabilized, with the LIDAR holding height and the throttle setting a climb rate
    /// (PX4 ALTCTL).
    Altitude,
    /// Sticks set horizontal velocity and climb rate; released, it brakes and holds
    /// (PX4 POSCTL). Needs a position source.
    Position,
}

impl Mode {
    /// Flown by the pilot's sticks.
    pub fn is_manual(self) -> bool {
        matches!(self, Mode::Stabilized | Mode::Altitude | Mode::Position)
    }
}

/// Where the sticks come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StickSource {
    /// The receiver (a live transmitter wins).
    Rc,
    /// MANUAL_CONTROL from a ground station or API.
    Gcs,
}

/// What a failsafe does (NAV_RCL_ACT, NAV_DLL_ACT; PX4's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailsafeAction {
    /// Nothing (0), or nothing needed.
    None,
    /// Hold where it is (1); lands without a position source.
    Hold,
    /// Return to launch (2); lands in place without a position source.
    Return,
    /// Land in place (3).
    Land,
    /// Cut the motors (5, "terminate"): the report's rule.
    Kill,
}

/// What a critical battery does in flight (COM_LOW_BAT_ACT; PX4's numbering). An
/// emergency battery always lands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LowBatteryAction {
    /// Warn only (0).
    Warn,
    /// Land where it is (2).
    Land,
    /// Return to launch where a position source allows, else land (3; 1 is PX4's retired
    /// "return" and means the same).
    Return,
}

impl LowBatteryAction {
    pub fn from_param(v: f64) -> Self {
        match v as i32 {
            0 => LowBatteryAction::Warn,
            2 => LowBatteryAction::Land,
            _ => LowBatteryAction::Return,
        }
    }
}

impl FailsafeAction {
    /// PX4's NAV_*_ACT value; values without a meaning here land.
    pub fn from_param(v: f64) -> Self {
        match v as i32 {
            0 => FailsafeAction::None,
            1 => FailsafeAction::Hold,
            2 => FailsafeAction::Return,
            5 => FailsafeAction::Kill,
            _ => FailsafeAction::Land,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            FailsafeAction::None => "no action",
            FailsafeAction::Hold => "holding",
            FailsafeAction::Return => "returning",
            FailsafeAction::Land => "landing",
            FailsafeAction::Kill => "motors cut",
        }
    }
}

/// How a manual mode sets the collective thrust.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Vertical {
    /// Straight from the throttle stick, N (Stabilized).
    Thrust(f64),
    /// Hold `z_sp_m` (NED down, m) moving at `climb_m_s` and accelerating at
    /// `climb_acc_m_s2` (both up positive) (Altitude).
    Climb {
        z_sp_m: f64,
        climb_m_s: f64,
        climb_acc_m_s2: f64,
    },
}

/// The manual modes' own setpoint state.
#[derive(Clone, Copy, Debug, PartialEq)]
struct ManualState {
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
    fn at(nav: &NavState) -> Self {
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
const THROTTLE_LOW: f64 = 0.1;

/// An external setpoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    Position(PositionTarget),
    /// Attitude held directly with altitude control (the report's step experiments).
    AttitudeAltitude {
        q_ref: UnitQuaternion<f64>,
        alt_m: f64,
    },
    /// Stabilized and Altitude: an attitude and yaw rate from the sticks, and the thrust.
    Manual {
        q_ref: UnitQuaternion<f64>,
        yaw_rate_rad_s: f64,
        vertical: Vertical,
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
    /// A mode by PX4's encoding (DO_SET_MODE, the mode switch, RETURN_TO_LAUNCH).
    Mode(ModeRequest),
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

impl Refusal {
    /// The shared refusal code for COMMAND_ACK.result_param2 (`link_protocol::codes`), from
    /// the texts written in [`FlightCore::command`]; `refusal_codes_cover_every_refusal`
    /// pins the two together.
    pub fn code(&self) -> link_protocol::RefusalReason {
        use link_protocol::RefusalReason as R;
        let (Refusal::Denied(t) | Refusal::NotNow(t)) = self;
        let why = t.split_once(": ").map_or("", |(_, why)| why);
        match why {
            _ if t.starts_with("Command denied") => R::BadParameter,
            _ if t.starts_with("Arming denied") => R::PrearmFailed,
            "disarmed" => R::Disarmed,
            "armed" => R::Armed,
            "RC switch at ARM" => R::RcSwitchAtArm,
            "not flying" => R::NotFlying,
            "mission running" => R::MissionRunning,
            "no mission" => R::NoMission,
            _ if why.starts_with("in flight") || why == "already flying" => R::InFlight,
            _ if why.ends_with("item 0 is not a take-off") => R::FirstItemNotTakeoff,
            _ if t.starts_with("Takeoff denied") => R::BadParameter,
            _ => R::Other,
        }
    }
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
    /// The ground station went quiet for GCS_LOSS_T in flight; NAV_DLL_ACT's action (none
    /// when a pilot flies a manual mode on a live transmitter).
    GcsLost(FailsafeAction),
    /// The stick source changed (None: no sticks).
    StickSource(Option<StickSource>),
    /// A manual mode lost its sticks in flight: NAV_RCL_ACT's action.
    PilotLost(FailsafeAction),
    /// The sticks moved in an automatic mode: the pilot took over in this mode.
    StickOverride(Mode),
    /// Position mode without a valid position source: flying Altitude instead.
    PositionFallback,
    /// Return to launch without a position source: landing where it is.
    RtlLandingInPlace,
    /// An automatic mode lost its horizontal position in flight (what is missing): flying
    /// level at its height, landing after COM_POS_LAND_T.
    PositionLost(&'static str),
    /// COM_POS_LAND_T ran out without a position source: landing.
    PositionLossLanding,
    /// The horizontal position is back after a loss.
    PositionRegained,
    /// The mode switch asked for a mode that was refused.
    SwitchRefused(ModeRequest),
    GcsRegained,
    /// A stage produced a NaN or infinite value in flight: its state was reset, the tick
    /// flew zero torque at hover thrust, and the vehicle is landing.
    NonFiniteLanding(Stage),
    /// The control loop did not tick for this long (ms), wall clock: the watchdog cut the
    /// motors.
    LoopStalled(u32),
    /// The battery estimate fell to this level, and what the vehicle did about it: Low
    /// warns; Critical runs COM_LOW_BAT_ACT in flight; Emergency lands at once.
    Battery(BatteryLevel, FailsafeAction),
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
    /// Where the sticks come from this tick, if anywhere.
    pub stick_source: Option<StickSource>,
    /// The pilot's sticks this tick.
    pub sticks: Option<Sticks>,
}

const EVENT_CAPACITY: usize = 32;
/// Still IMU samples (0.5 s at 1 kHz) before the filter restarts after a calibration.
const NAV_RESET_STILL_TICKS: u32 = 500;
/// Consecutive non-finite ticks for this long cut the motors, s: landing on zero torque
/// is only safe for a moment.
pub const NONFINITE_KILL_S: f64 = 0.25;
/// Vision and flow samples held between two ticks (each source sends at most one or two).
const PENDING_SLOTS: usize = 4;

/// Puts `v` in the first free slot, or over the oldest arrival.
fn push_slot<T: Copy>(slots: &mut [Option<(T, u64)>], v: (T, u64)) {
    let i = slots.iter().position(|s| s.is_none()).unwrap_or_else(|| {
        (0..slots.len())
            .min_by_key(|&i| slots[i].map_or(0, |s| s.1))
            .unwrap_or(0)
    });
    slots[i] = Some(v);
}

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
    manual_cfg: ManualConfig,
    man: ManualState,
    /// The sticks of the source in use this tick.
    sticks: Option<Sticks>,
    stick_source: Option<StickSource>,
    /// The last MANUAL_CONTROL sticks and their wall-clock age, s (from the link).
    gcs_sticks: Option<Sticks>,
    gcs_sticks_age_s: Option<f64>,
    /// The automatic mode and the sticks when it began: an override compares with these.
    override_base: Option<(Mode, Sticks)>,
    /// The mode switch's last position (1..3).
    switch_pos: Option<u8>,
    /// Vision and flow samples from the link (arrival µs), fused at the next step; fixed
    /// slots so nothing allocates.
    pending_vision: [Option<(VisionSample, u64)>; PENDING_SLOTS],
    pending_flow: [Option<(FlowSample, u64)>; PENDING_SLOTS],
    /// Since when an automatic mode in flight has had no position source, µs.
    pos_lost_since_us: Option<u64>,
    /// Roll and pitch the position controller held on average, rad (position_loss.rs).
    trim_tilt_rad: [f64; 2],
    /// A manual mode lost its sticks and NAV_RCL_ACT acted; cleared when sticks return.
    pilot_failsafe: bool,
    battery: BatteryEstimator,
    /// RC set-up (rcmotor): calibration and mapping, the receiver's frame before it.
    rc_cfg: crate::rc::RcConfig,
    last_rc_raw: Option<crate::types::RcInput>,
    /// Motor test or ESC calibration output while disarmed (motor_test.rs).
    bench: Option<crate::motor_test::Bench>,
    /// The power monitor's last reading: when, and the pack voltage, V.
    pack_seen: Option<(u64, f64)>,
    /// The sensor calibration running, fed every tick (calibration/).
    calibration: Option<Calibration>,
    /// Pre-arm refuses sensors never calibrated (CAL_*_ID = 0); the vehicle binaries set it.
    calibration_required: bool,
    /// After a mag or accel calibration: still ticks counted towards restarting the filter.
    nav_reset_still_ticks: Option<u32>,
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
        rtl_return_alt_m: p.get(params::Param::RTL_RETURN_ALT),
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
    /// MC_BAT_SCALE_EN: scale the motor commands for the pack's voltage.
    battery_scale: bool,
    /// Ground auto-disarm delays; `None` when the parameter is 0 (never).
    disarm_prflt_us: Option<u64>,
    disarm_land_us: Option<u64>,
    /// COM_RC_IN_MODE: 0 receiver only, 1 MANUAL_CONTROL only, 2 both (receiver wins).
    rc_in_mode: u8,
    /// MANUAL_CONTROL loss timeout, s (MAN_LOSS_T), wall clock.
    man_loss_s: f64,
    /// Manual modes' action on losing their sticks (NAV_RCL_ACT).
    rcl_act: FailsafeAction,
    /// Action on ground-station loss (NAV_DLL_ACT).
    dll_act: FailsafeAction,
    /// Action at a critical battery in flight (COM_LOW_BAT_ACT).
    low_bat_act: LowBatteryAction,
    /// Mode switch channel, 1-based (RC_MAP_FLTMODE); 0 none.
    fltmode_ch: usize,
    /// COM_FLTMODE1..3.
    fltmodes: [i32; 3],
    /// COM_RC_OVERRIDE bits: 1 automatic modes, 2 offboard.
    override_auto: bool,
    override_offboard: bool,
    /// A position fix older than this is no position source, s (COM_POS_FS_DELAY).
    pos_loss_s: f64,
    /// Level flight without a position source lasts this long before landing, µs.
    pos_land_us: u64,
}

fn tick_params(p: &ParamSet) -> TickParams {
    TickParams {
        idle_pw_us: p.get(params::Param::MOT_PW_IDLE),
        gcs_loss_s: p.get(params::Param::GCS_LOSS_T),
        yaw_rate_rad_s: p.get(params::Param::MIS_YAW_RATE).to_radians(),
        yaw_acc_rad_s2: p.get(params::Param::MIS_YAW_ACC).to_radians(),
        use_thrust_scale: p.get(params::Param::MPC_USE_HTE) != 0.0,
        battery_scale: p.get(params::Param::MC_BAT_SCALE_EN) != 0.0,
        disarm_prflt_us: delay_us(p.get(params::Param::COM_DISARM_PRFLT)),
        disarm_land_us: delay_us(p.get(params::Param::COM_DISARM_LAND)),
        rc_in_mode: p.get(params::Param::COM_RC_IN_MODE) as u8,
        man_loss_s: p.get(params::Param::MAN_LOSS_T),
        rcl_act: FailsafeAction::from_param(p.get(params::Param::NAV_RCL_ACT)),
        dll_act: FailsafeAction::from_param(p.get(params::Param::NAV_DLL_ACT)),
        low_bat_act: LowBatteryAction::from_param(p.get(params::Param::COM_LOW_BAT_ACT)),
        // Channels 1-5 are the sticks and the arm switch: a switch there is no mode switch.
        fltmode_ch: Some(p.get(params::Param::RC_MAP_FLTMODE) as usize)
            .filter(|c| *c > RcInput::SWITCH + 1)
            .unwrap_or(0),
        fltmodes: [
            p.get(params::Param::COM_FLTMODE1) as i32,
            p.get(params::Param::COM_FLTMODE2) as i32,
            p.get(params::Param::COM_FLTMODE3) as i32,
        ],
        override_auto: (p.get(params::Param::COM_RC_OVERRIDE) as u32) & 1 != 0,
        override_offboard: (p.get(params::Param::COM_RC_OVERRIDE) as u32) & 2 != 0,
        pos_loss_s: p.get(params::Param::COM_POS_FS_DELAY),
        pos_land_us: (p.get(params::Param::COM_POS_LAND_T) * 1e6) as u64,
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
        rc_loss_kills: true,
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
        let mut att_ctl = att_ctl;
        att_ctl.set_solve(crate::control::attitude::SolveConfig::from_params(&params)); // issue 16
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
            stick_source: None,
            sticks: None,
        };
        Ok(FlightCore {
            safety: safety_config(&params),
            manual_cfg: ManualConfig::from_params(&params),
            tick,
            vehicle,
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
            pending_vision: [None; PENDING_SLOTS],
            pending_flow: [None; PENDING_SLOTS],
            pos_lost_since_us: None,
            trim_tilt_rad: [0.0; 2],
            pilot_failsafe: false,
            battery,
            rc_cfg: crate::rc::RcConfig::from_params(&params),
            last_rc_raw: None,
            bench: None,
            pack_seen: None,
            params,
            calibration: None,
            calibration_required: false,
            nav_reset_still_ticks: None,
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

    /// The receiver's last frame as it came, before calibration and mapping.
    pub fn last_rc_raw(&self) -> Option<crate::types::RcInput> {
        self.last_rc_raw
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
        if lost && !self.gcs_failsafe && self.armed && !self.landed {
            self.gcs_failsafe = true;
            // A pilot flying a manual mode on a live transmitter needs no ground station.
            let pilot_flies = self.mode.is_manual() && self.stick_source == Some(StickSource::Rc);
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
        if sample.voltage_v < crate::esc_cal::CONNECTED_V {
            return;
        }
        let Some(level) = self.battery.update(sample, now_us) else {
            return;
        };
        let flying = self.armed && !self.landed;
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

    /// The battery estimate, once a power-monitor reading has arrived.
    pub fn battery(&self) -> Option<&BatteryState> {
        self.battery.state()
    }

    pub fn gcs_failsafe(&self) -> bool {
        self.gcs_failsafe
    }

    /// MANUAL_CONTROL arrived (the link calls this on every message).
    pub fn set_manual_control(&mut self, sticks: Sticks) {
        self.gcs_sticks = Some(sticks.clamped());
    }

    /// Wall-clock age of the last MANUAL_CONTROL, s, measured by the link as the heartbeat's
    /// is; older than MAN_LOSS_T it no longer counts as a stick source.
    pub fn set_manual_control_age(&mut self, age_s: Option<f64>) {
        self.gcs_sticks_age_s = age_s;
    }

    /// Whether a horizontal source was fused within COM_POS_FS_DELAY.
    pub fn position_source_ok(&self, now_us: u64) -> bool {
        self.nav.position_ok(now_us, self.tick.pos_loss_s)
    }

    /// What is missing for a horizontal position ("vision lost", ...), `None` when good.
    pub fn position_problem(&self, now_us: u64) -> Option<&'static str> {
        self.nav.position_problem(now_us, self.tick.pos_loss_s)
    }

    /// The estimator's flags, test ratios and uncertainties (ESTIMATOR_STATUS), a source
    /// counting as lost after COM_POS_FS_DELAY as for the position failsafe.
    pub fn estimator_health(&self, now_us: u64) -> crate::nav::EstimatorHealth {
        self.nav.health(now_us, self.tick.pos_loss_s)
    }

    /// The horizontal sources' state (SYS_STATUS, the log).
    pub fn position_sources(&self) -> &crate::nav::SourcesStatus {
        self.nav.sources()
    }

    /// The last GPS fix as received (GPS_RAW_INT).
    pub fn last_gps_fix(&self) -> Option<&crate::types::PositionFix> {
        self.nav.last_gps()
    }

    pub fn position_source_config(&self) -> &crate::estimator::sources::SourceConfig {
        self.nav.source_config()
    }

    /// A vision / motion-capture sample from the link, fused at the next step. Arrival is
    /// `now_us` (the vehicle clock); when the slots are full the oldest is dropped.
    pub fn vision_sample(&mut self, s: VisionSample, now_us: u64) {
        push_slot(&mut self.pending_vision, (s, now_us));
    }

    /// An optical-flow sample (OPTICAL_FLOW_RAD or the PMW3901), fused at the next step.
    pub fn flow_sample(&mut self, s: FlowSample, now_us: u64) {
        push_slot(&mut self.pending_flow, (s, now_us));
    }

    /// Runs a failsafe action; returns what it did (a return or hold without a position
    /// source lands).
    fn failsafe(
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
                self.hold_target =
                    PositionTarget::hold(self.nav.pos_ned_m(), yaw_of(&self.nav.attitude()));
                self.runner = None;
                self.offboard = None;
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

    fn no_position_refusal(&self, what: &str, now_us: u64) -> Refusal {
        Refusal::NotNow(format!(
            "{what} denied: no position source: {}",
            self.position_problem(now_us).unwrap_or("none")
        ))
    }

    /// An automatic mode in flight without a horizontal position flies its setpoint's
    /// vertical part level (no fly-away on a stale estimate), and lands after
    /// COM_POS_LAND_T (crate::position_loss).
    fn without_position(&mut self, sp: Option<Setpoint>, now_us: u64) -> Option<Setpoint> {
        let flying = self.armed && !self.landed && !self.mode.is_manual();
        let Some(Setpoint::Position(t)) = sp.filter(|_| flying) else {
            if !flying {
                self.pos_lost_since_us = None;
            }
            return sp;
        };
        if self.position_source_ok(now_us) {
            if self.pos_lost_since_us.take().is_some() {
                self.push(Event::PositionRegained);
            }
            return sp;
        }
        let since = match self.pos_lost_since_us {
            Some(t) => t,
            None => {
                self.pos_lost_since_us = Some(now_us);
                let why = self.position_problem(now_us).unwrap_or("none");
                self.push(Event::PositionLost(why));
                now_us
            }
        };
        if self.mode != Mode::Land && now_us.saturating_sub(since) >= self.tick.pos_land_us {
            self.start_land(now_us);
            self.push(Event::PositionLossLanding);
        }
        Some(crate::position_loss::level_setpoint(&t, self.trim_tilt_rad))
    }

    fn start_land(&mut self, now_us: u64) {
        let mission = Mission::new(vec![MissionItem::Land]).expect("a land item is valid");
        self.start_runner(mission, Mode::Land, now_us);
    }

    fn start_rtl(&mut self, now_us: u64) {
        let mission =
            Mission::new(vec![MissionItem::LandAt { ne_m: None }]).expect("an RTL item is valid");
        self.start_runner(mission, Mode::Rtl, now_us);
    }

    /// Enters a manual mode from wherever the vehicle is: setpoints start at the vehicle,
    /// the horizontal velocity setpoint at its velocity so Position brakes smoothly.
    fn enter_manual(&mut self, mode: Mode) {
        self.man = ManualState::at(&self.nav_state());
        self.runner = None;
        self.offboard = None;
        self.override_base = None;
        self.mode = mode;
    }

    /// DO_SET_MODE, the mode switch and RETURN_TO_LAUNCH.
    fn request_mode(&mut self, req: ModeRequest, now_us: u64) -> Result<(), Refusal> {
        let manual = match req {
            ModeRequest::Hold => {
                // Hold on the ground is where the vehicle already is (PX4 reports Hold).
                if (!self.armed || self.landed) && self.runner.is_none() {
                    if self.mode.is_manual() {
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
                if !self.armed || self.landed {
                    return Err(Refusal::NotNow("Return denied: not flying".into()));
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
        };
        if manual == Mode::Position && !self.position_source_ok(now_us) {
            return Err(Refusal::NotNow(format!(
                "Position mode denied: no position source: {} (Altitude flies without one)",
                self.position_problem(now_us).unwrap_or("none")
            )));
        }
        if self.mode != manual {
            self.enter_manual(manual);
        }
        Ok(())
    }

    /// Stick source, mode switch, stick override, Position's fallback and the manual
    /// modes' stick-loss failsafe, before the setpoint is made.
    fn update_pilot(&mut self, now_us: u64) {
        let age = |t: Option<u64>| t.map(|t| now_us.saturating_sub(t) as f64 * 1e-6);
        let rc_live = self.tick.rc_in_mode != 1
            && age(self.last_rc_us).is_some_and(|a| a <= self.safety.rc_loss_s);
        let gcs_live = self.tick.rc_in_mode != 0
            && self.gcs_sticks.is_some()
            && self
                .gcs_sticks_age_s
                .is_some_and(|a| a <= self.tick.man_loss_s);
        let (source, sticks) = match (rc_live, gcs_live) {
            (true, _) => (
                Some(StickSource::Rc),
                self.last_rc.map(|rc| Sticks::from_rc(&rc)),
            ),
            (false, true) => (Some(StickSource::Gcs), self.gcs_sticks),
            _ => (None, None),
        };
        if source != self.stick_source {
            self.stick_source = source;
            self.override_base = None;
            self.push(Event::StickSource(source));
        }
        self.sticks = sticks;

        // The mode switch acts when it moves (PX4), so DO_SET_MODE still works around it.
        let switch = self
            .last_rc
            .filter(|_| rc_live && self.tick.fltmode_ch != 0)
            .and_then(|rc| rc.channel_us(self.tick.fltmode_ch))
            .map(switch_position);
        if let Some(pos) = switch {
            if self.switch_pos != Some(pos) {
                self.switch_pos = Some(pos);
                if let Some(mut req) = fltmode_request(self.tick.fltmodes[usize::from(pos) - 1]) {
                    if req == ModeRequest::Position && !self.position_source_ok(now_us) {
                        req = ModeRequest::Altitude;
                        self.push(Event::PositionFallback);
                    }
                    if self.request_mode(req, now_us).is_err() {
                        self.push(Event::SwitchRefused(req));
                    }
                }
            }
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
        if overridable && self.armed && !self.landed {
            if let Some(s) = sticks {
                match self.override_base {
                    Some((m, base)) if m == self.mode => {
                        if self.manual_cfg.overrides(&s, &base) {
                            let to = if self.position_source_ok(now_us) {
                                Mode::Position
                            } else {
                                Mode::Altitude
                            };
                            self.enter_manual(to);
                            self.push(Event::StickOverride(to));
                        }
                    }
                    _ => self.override_base = Some((self.mode, s)),
                }
            }
        } else if !overridable {
            self.override_base = None;
        }

        // A manual mode in flight without sticks: NAV_RCL_ACT.
        if sticks.is_some() {
            self.pilot_failsafe = false;
        } else if self.mode.is_manual() && self.armed && !self.landed && !self.pilot_failsafe {
            self.pilot_failsafe = true;
            let kill = if self.safety.rc_required {
                KillReason::RcLost
            } else {
                KillReason::ManualControlLost
            };
            let action = self.failsafe(self.tick.rcl_act, kill, now_us);
            self.push(Event::PilotLost(action));
        }
    }

    /// The manual modes' setpoint from the sticks.
    fn manual_setpoint(&mut self, nav: &NavState, dt_s: f64) -> Option<Setpoint> {
        let s = self.sticks.unwrap_or(Sticks::CENTRED);
        let c = self.manual_cfg;
        let climb = c.climb_rate_m_s(&s);
        if self.landed {
            // On the ground: idle until the pilot asks to go up, setpoints at the vehicle.
            self.man = ManualState::at(nav);
            let up = match self.mode {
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
        if self.mode != Mode::Stabilized {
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
        match self.mode {
            Mode::Stabilized => {
                let hover_n = self.vehicle.mass_kg * GRAVITY_M_S2;
                let max_n = 4.0 * self.mixer.max_rotor_thrust_n();
                Some(Setpoint::Manual {
                    q_ref: tilt_attitude(&c.tilt_rad(&s), self.man.yaw_rad),
                    yaw_rate_rad_s: yaw_rate,
                    vertical: Vertical::Thrust(c.stabilized_thrust_n(&s, hover_n, max_n)),
                })
            }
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

    /// The pilot asks to descend: lets the land detector end a manual flight.
    fn pilot_descending(&self) -> bool {
        let s = self.sticks.unwrap_or(Sticks::CENTRED);
        match self.mode {
            Mode::Stabilized => s.throttle < 0.5 - 0.5 * self.manual_cfg.deadzone,
            Mode::Altitude | Mode::Position => self.manual_cfg.climb_rate_m_s(&s) < 0.0,
            _ => false,
        }
    }

    /// Starts a sensor calibration (MAV_CMD_PREFLIGHT_CALIBRATION): refused while armed or
    /// while another runs. Its buffers are allocated here, not in the tick.
    pub fn start_calibration(&mut self, kind: CalKind) -> Result<(), Refusal> {
        if self.armed {
            return Err(Refusal::NotNow("Calibration denied: armed".into()));
        }
        if let Some(c) = &self.calibration {
            return Err(Refusal::NotNow(format!(
                "Calibration denied: {} calibration running",
                c.kind()
            )));
        }
        self.calibration = Some(Calibration::new(kind, CalConfig::from_params(&self.params)));
        Ok(())
    }

    /// Cancels the running calibration, keeping every old value; which one it was.
    pub fn cancel_calibration(&mut self) -> Option<CalKind> {
        self.calibration.take().map(|c| c.kind())
    }

    /// The running calibration (its progress events), if any.
    pub fn calibration_mut(&mut self) -> Option<&mut Calibration> {
        self.calibration.as_mut()
    }

    /// Pre-arm refuses a sensor whose CAL_*_ID is 0 (the vehicle binaries turn this on;
    /// in-process tests fly the table's defaults).
    pub fn set_calibration_required(&mut self, required: bool) {
        self.calibration_required = required;
    }

    /// Once the running calibration has ended: fits (the mag's ellipsoid), checks, and on
    /// success writes its CAL_* values together (all or none). Call it outside the tick.
    pub fn finish_calibration(&mut self) -> Option<(CalKind, Result<CalValues, CalFailure>)> {
        let result = self.calibration.as_ref()?.finish()?;
        let kind = self.calibration.take()?.kind();
        let result = result.and_then(|values| {
            self.set_params(values.as_slice())
                .map(|()| values)
                .map_err(|_| CalFailure::OutOfRange(kind))
        });
        if result.is_ok() && kind != CalKind::Gyro {
            // The filter learned its field reference (norm, dip) and tilt from the old
            // corrections (and a mag or accel calibration turned it over by hand): it starts
            // again from the corrected sensors once the vehicle is still (PX4 resets its EKF
            // too); left alone it takes tens of seconds to walk a 3° level change out.
            self.nav_reset_still_ticks = Some(0);
        }
        Some((kind, result))
    }

    /// Restarts the navigation filter after NAV_RESET_STILL_TICKS still samples (raw gyro
    /// within 0.05 rad/s of its calibrated offset), disarmed only.
    fn nav_reset_when_still(&mut self, imu: Option<&crate::types::ImuSample>) {
        let (Some(n), Some(imu)) = (self.nav_reset_still_ticks, imu) else {
            return;
        };
        let off = nalgebra::Vector3::new(
            self.params.get(Param::CAL_GYRO_XOFF),
            self.params.get(Param::CAL_GYRO_YOFF),
            self.params.get(Param::CAL_GYRO_ZOFF),
        );
        let still = (imu.gyro_rad_s - off).norm() < 0.05;
        let n = if still { n + 1 } else { 0 };
        if self.armed {
            self.nav_reset_still_ticks = None;
        } else if n >= NAV_RESET_STILL_TICKS {
            self.nav = Navigator::new(NavigatorConfig::from_params(&self.params));
            self.nav_reset_still_ticks = None;
        } else {
            self.nav_reset_still_ticks = Some(n);
        }
    }

    /// Sets several parameters at once, applied together; any refusal changes none.
    pub fn set_params(&mut self, values: &[(Param, f64)]) -> Result<(), SetParamError> {
        let old = self.params.clone();
        for (p, v) in values {
            if let Err(e) = self.params.set(*p, *v) {
                self.params = old;
                return Err(e.into());
            }
        }
        if let Err(source) = self.apply_params() {
            let name = values.first().map_or("", |(p, _)| p.name()).to_string();
            self.params = old;
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(SetParamError::Unsolvable {
                name,
                value: values.first().map_or(0.0, |(_, v)| *v),
                source: Box::new(source),
            });
        }
        Ok(())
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

    /// Rotor thrust at the measured pack voltage relative to the vehicle file's
    /// (`battery.thrust_ref_v`): thrust goes with the square of the voltage. 1 without a
    /// power monitor or with MC_BAT_SCALE_EN off; bounded so a bad reading cannot run away.
    fn voltage_thrust_scale(&self) -> f64 {
        match self.battery.state() {
            Some(b) if self.tick.battery_scale && b.voltage_v.is_finite() && b.voltage_v > 0.0 => {
                (b.voltage_v / self.vehicle.battery.thrust_ref_v)
                    .powi(2)
                    .clamp(0.5, 1.5)
            }
            _ => 1.0,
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
        self.att_ctl
            .set_solve(crate::control::attitude::SolveConfig::from_params(p)); // issue 16
        self.pos_ctl.set_limits(position_limits(p));
        self.safety = safety_config(p);
        self.tick = tick_params(p);
        self.manual_cfg = ManualConfig::from_params(p);
        self.nav.set_config(NavigatorConfig::from_params(p));
        self.battery.set_config(BatteryConfig::from_params(p));
        self.rc_cfg = crate::rc::RcConfig::from_params(p);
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
        if self.mode.is_manual() {
            match self.sticks {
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
        if self.battery.level() >= BatteryLevel::Critical {
            out.push("battery critical");
        }
        if self.safety.rc_required || self.last_rc.is_some() {
            out.extend(self.rc_cfg.prearm_problem());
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
            out.extend(crate::calibration::uncalibrated(&self.params));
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
                if !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Hold", now_us));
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
                if !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Reposition", now_us));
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
                if needs_horizontal_position(&m) && !self.position_source_ok(now_us) {
                    return Err(self.no_position_refusal("Mission start", now_us));
                }
                self.start_runner(m, Mode::Mission, now_us);
                Ok(())
            }
            Command::Mode(req) => self.request_mode(req, now_us),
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
        // Home is where it arms (PX4); a take-off from an automatic mode sets it again.
        self.home_ned_m = self.nav.pos_ned_m();
        // A manual mode chosen on the ground is flown; anything else waits at idle.
        if !self.mode.is_manual() {
            self.mode = Mode::Idle;
        }
        self.att_ctl.reset_integrator();
        self.pos_ctl.reset_integrator();
        self.push(Event::Armed);
    }

    fn disarm(&mut self) {
        self.armed = false;
        if !self.mode.is_manual() {
            self.mode = Mode::Idle;
        }
        self.pilot_failsafe = false;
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
        if let Some(c) = self.calibration.as_mut() {
            c.feed(sensors.imu.as_ref(), now_us);
        }
        self.nav_reset_when_still(sensors.imu.as_ref());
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
            now_us,
        );
        for slot in self.pending_vision.iter_mut() {
            if let Some((v, at)) = slot.take() {
                self.nav.vision(&v, at);
            }
        }
        for slot in self.pending_flow.iter_mut() {
            if let Some((f, at)) = slot.take() {
                self.nav.flow(&f, at);
            }
        }
        if sensors.imu.is_some() {
            self.last_imu_us = Some(now_us);
        }
        if sensors.lidar_range_m.is_some() {
            self.last_lidar_us = Some(now_us);
        }
        if let Some(raw) = &sensors.rc {
            // Calibration and mapping first: everything after reads the normalised frame.
            self.last_rc_raw = Some(*raw);
            let rc = &self.rc_cfg.normalise(raw);
            self.last_rc_us = Some(now_us);
            self.rc_switch_armed = rc.switch_armed();
            self.last_rc = Some(*rc);
        }
        if !self.nav_finite() {
            // A poisoned filter never recovers by itself: start it again from the sensors.
            non_finite = Some(Stage::Estimator);
            self.nav = Navigator::new(NavigatorConfig::from_params(&self.params));
        }
        self.thrust_scale.update(
            self.last_thrust_cmd_n,
            self.nav.specific_force_body_m_s2().z,
            self.vehicle.mass_kg,
            dt_s,
            self.armed && !self.landed,
            self.tel.mixer_saturated,
        );

        // Pilot, then mission or setpoint.
        self.update_pilot(now_us);
        let nav = self.nav_state();
        let mut setpoint = self.setpoint(&nav, now_us, dt_s);
        setpoint = self.without_position(setpoint, now_us);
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
            Some(Setpoint::Manual {
                q_ref,
                yaw_rate_rad_s,
                vertical,
            }) => {
                // The heading slew belongs to the position path; start it afresh from here.
                self.yaw_sp_rad = None;
                let yaw_rate_ref = q_ref.inverse() * Vector3::new(0.0, 0.0, yaw_rate_rad_s);
                let torque = self
                    .att_ctl
                    .update(&q, &rate, &q_ref, &yaw_rate_ref, dt_s, airborne);
                let mut t = PositionTarget::hold(nav.pos_ned_m, yaw_of(&q_ref));
                let thrust = match vertical {
                    Vertical::Thrust(n) => n,
                    Vertical::Climb {
                        z_sp_m,
                        climb_m_s,
                        climb_acc_m_s2,
                    } => {
                        let z_err = Vector3::new(0.0, 0.0, nav.pos_ned_m.z - z_sp_m);
                        let vz_err = Vector3::new(0.0, 0.0, nav.vel_ned_m_s.z + climb_m_s);
                        let acc = self.pos_ctl.accel_command(
                            &z_err,
                            &vz_err,
                            &Vector3::new(0.0, 0.0, -climb_acc_m_s2),
                            dt_s,
                            airborne,
                        );
                        t.pos_ned_m.z = z_sp_m;
                        t.vel_ned_m_s.z = -climb_m_s;
                        let body_down_z = (q * Vector3::z()).z.max(0.5);
                        self.vehicle.mass_kg * (GRAVITY_M_S2 - acc.z) / body_down_z
                    }
                };
                (thrust, torque, q_ref, t)
            }
        };

        if airborne && matches!(setpoint, Some(Setpoint::Position(_))) {
            crate::position_loss::update_trim(&mut self.trim_tilt_rad, &q_ref, dt_s);
        } else if !airborne {
            self.trim_tilt_rad = [0.0; 2];
        }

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

        // Safety last: it can always force the motors off. Receiver loss in a manual mode
        // (or its failsafe) is NAV_RCL_ACT's to handle unless that is terminate.
        if self.armed {
            let mut safety = self.safety;
            safety.rc_loss_kills = self.tick.rcl_act == FailsafeAction::Kill
                || !(self.mode.is_manual() || self.pilot_failsafe);
            if let Some(reason) = autoarm_failure(&safety, &self.ages(now_us)) {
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
                let learned = if self.tick.use_thrust_scale {
                    self.thrust_scale.scale()
                } else {
                    1.0
                };
                let volts = self.voltage_thrust_scale();
                let scale = learned * volts;
                let cmd_n = thrust_n / scale;
                // The learner sees what the rotors should give at this voltage, so it
                // learns only what the voltage does not explain.
                self.last_thrust_cmd_n = cmd_n * volts;
                let out = self.mixer.mix(cmd_n, &(torque / scale));
                act.motor_pw_us = out.pw_us;
                saturated = out.saturated;
            } else {
                act.motor_pw_us = [self.tick.idle_pw_us; 4];
            }
        } else if let Some(pw) = self.bench_pulses(now_us) {
            act.armed = true;
            act.motor_pw_us = pw;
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
            stick_source: self.stick_source,
            sticks: self.sticks,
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

    fn setpoint(&mut self, nav: &NavState, now_us: u64, dt_s: f64) -> Option<Setpoint> {
        if !self.armed {
            return None;
        }
        match self.mode {
            Mode::Idle => None,
            Mode::Stabilized | Mode::Altitude | Mode::Position => self.manual_setpoint(nav, dt_s),
            Mode::Hold => Some(Setpoint::Position(self.hold_target)),
            Mode::Offboard => self.offboard,
            Mode::Takeoff | Mode::Mission | Mode::Land | Mode::Rtl => {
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
                .is_some_and(|_| matches!(self.mode, Mode::Mission | Mode::Rtl))
            || self.pilot_descending();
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
            rc: Some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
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

#[cfg(test)]
#[path = "flight_manual_tests.rs"]
mod manual_tests;

// Motor test and ESC calibration output (rcmotor): FlightCore methods in their own file.
#[path = "flight_bench.rs"]
mod bench;
