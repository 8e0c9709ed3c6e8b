//! The flight core's vocabulary: modes, setpoints, commands, refusals (with their codes),
//! events and the telemetry snapshot. Everything else in `flight/` builds on these.

use crate::bringup::battery::BatteryLevel;
use crate::control::attitude::WeightsError;
use crate::manual::Sticks;
use crate::mission::{Mission, MissionState, PositionTarget, SpeedChange, YawDirection};
use crate::safety::finite::Stage;
use crate::safety::geofence::{Breach, FenceAction, Geofence};
use crate::safety::KillReason;
use link_protocol::mission::fence::RallyPoint;
use link_protocol::{ModeRequest, RefusalReason};
use nalgebra::{UnitQuaternion, Vector3};
use params::ParamError;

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
    /// The receiver.
    Rc,
    /// MANUAL_CONTROL from a ground station or API.
    Gcs,
}

/// Why a live stick source is not the one flown (said in a STATUSTEXT).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IgnoredWhy {
    /// COM_RC_IN_MODE 0: the receiver only.
    ReceiverOnly,
    /// COM_RC_IN_MODE 1: MANUAL_CONTROL only.
    ManualControlOnly,
    /// The receiver's sticks rest where they were when MANUAL_CONTROL came: it flies.
    ReceiverResting,
    /// The receiver's sticks moved since MANUAL_CONTROL came: the pilot has them.
    ReceiverMoved,
    /// The receiver was flying a manual mode when MANUAL_CONTROL came.
    ReceiverFlying,
    /// COM_RC_IN_MODE 3: the source that came first keeps the sticks.
    KeptFirst,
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

/// What losing the offboard setpoint stream does (COM_OBL_RC_ACT; PX4's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OffboardLossAction {
    /// Position mode (0); Altitude without a position source. Needs sticks.
    Position,
    /// Altitude mode (1). Needs sticks.
    Altitude,
    /// Stabilized (2, PX4's "Manual"). Needs sticks.
    Stabilized,
    /// Return to launch (3).
    Return,
    /// Land in place (4).
    Land,
    /// Hold where it is (5).
    Hold,
}

impl OffboardLossAction {
    /// PX4's COM_OBL_RC_ACT value; the values this vehicle lacks (6 terminate, 7 disarm)
    /// land.
    pub fn from_param(v: f64) -> Self {
        match v as i32 {
            0 => OffboardLossAction::Position,
            1 => OffboardLossAction::Altitude,
            2 => OffboardLossAction::Stabilized,
            3 => OffboardLossAction::Return,
            5 => OffboardLossAction::Hold,
            _ => OffboardLossAction::Land,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            OffboardLossAction::Position => "Position",
            OffboardLossAction::Altitude => "Altitude",
            OffboardLossAction::Stabilized => "Stabilized",
            OffboardLossAction::Return => "Return",
            OffboardLossAction::Land => "Land",
            OffboardLossAction::Hold => "Hold",
        }
    }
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
    /// Replace the geofence (an empty one clears it).
    SetFence(Geofence),
    /// Replace the rally points.
    SetRally(Vec<RallyPoint>),
    ClearMission,
    /// Fly to and hold a point (MAV_CMD_DO_REPOSITION).
    Reposition(PositionTarget),
    StartMission,
    Offboard(Setpoint),
    /// A mode by PX4's encoding (DO_SET_MODE, the mode switch, RETURN_TO_LAUNCH).
    Mode(ModeRequest),
    /// MAV_CMD_DO_CHANGE_SPEED: SPEED_TYPE (0 air, 1 ground, 2 climb, 3 descent) and speed.
    ChangeSpeed {
        speed_type: u8,
        speed: SpeedChange,
    },
    /// MAV_CMD_CONDITION_YAW: turn in place to a heading (or by an angle) at a rate
    /// (`None`: MIS_YAW_RATE), rad and rad/s.
    Yaw {
        angle_rad: f64,
        rate_rad_s: Option<f64>,
        direction: YawDirection,
        relative: bool,
    },
    /// MAV_CMD_DO_PAUSE_CONTINUE: pause (hold where it is) or continue the mission.
    PauseContinue {
        resume: bool,
    },
    /// MISSION_SET_CURRENT: fly item `seq` next (at once when flying the mission).
    SetMissionCurrent(usize),
}

/// Whether a refused command can never run in this state, or may run later.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefusalKind {
    /// Cannot ever run in this state (MAV_RESULT_DENIED).
    Denied,
    /// May run later (MAV_RESULT_TEMPORARILY_REJECTED).
    NotNow,
}

/// Why a command was refused: the code is decided where the refusal is, and the text
/// goes into STATUSTEXT and COMMAND_ACK; nothing parses the text back.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{text}")]
pub struct Refusal {
    pub kind: RefusalKind,
    /// The shared refusal code for COMMAND_ACK.result_param2 (`link_protocol::codes`).
    pub reason: RefusalReason,
    pub text: String,
}

impl Refusal {
    pub fn denied(reason: RefusalReason, text: impl Into<String>) -> Self {
        Refusal {
            kind: RefusalKind::Denied,
            reason,
            text: text.into(),
        }
    }

    pub fn not_now(reason: RefusalReason, text: impl Into<String>) -> Self {
        Refusal {
            kind: RefusalKind::NotNow,
            reason,
            text: text.into(),
        }
    }

    /// The refusal code for COMMAND_ACK.result_param2.
    pub fn code(&self) -> RefusalReason {
        self.reason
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
    /// A mission started on the ground at a waypoint: taking off to `alt_m` above home
    /// before item `before`.
    MissionTakeoff {
        alt_m: f64,
        before: usize,
    },
    /// The ground station went quiet for GCS_LOSS_T in flight; NAV_DLL_ACT's action (none
    /// when a pilot flies a manual mode on a live transmitter).
    GcsLost(FailsafeAction),
    /// The stick source changed (None: no sticks).
    StickSource(Option<StickSource>),
    /// A live stick source is not flown, and why.
    SticksIgnored(StickSource, IgnoredWhy),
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
    /// Offboard lost its setpoint stream for COM_OF_LOSS_T: COM_OBL_RC_ACT's action as
    /// set, and the mode the vehicle flies now.
    OffboardLost(OffboardLossAction, Mode),
    /// The mode switch asked for a mode that was refused.
    SwitchRefused(ModeRequest),
    GcsRegained,
    /// A stage produced a NaN or infinite value in flight: its state was reset, the tick
    /// flew zero torque at hover thrust, and the vehicle is landing.
    NonFiniteLanding(Stage),
    /// The control loop did not tick for this long (ms), wall clock: the watchdog cut the
    /// motors.
    LoopStalled(u32),
    /// The learned thrust scale asked for this ratio, outside its band: the named
    /// failsafe lands (a rotor, a prop or the thrust model is badly off).
    ThrustScaleOutOfBand(f64),
    /// The rotors' thrust fell away from the learned scale faster than a battery sags:
    /// the learner froze at its value from before the drop.
    ThrustDropped,
    /// A geofence breach, or one predicted at the current velocity and braking: GF_ACTION
    /// as set, and what the vehicle did (a hold or return without position lands).
    FenceBreach {
        breach: Breach,
        action: FenceAction,
        did: FailsafeAction,
    },
    /// Flying with a horizontal fence but no position estimate: only the height limit is
    /// checked until it is back (PX4 checks the fence only with position data).
    FenceUnchecked,
    /// A return flies to this rally point (0-based), nearer than home.
    ReturnToRally(usize),
    /// The battery estimate fell to this level, and what the vehicle did about it: Low
    /// warns; Critical runs COM_LOW_BAT_ACT in flight; Emergency lands at once.
    Battery(BatteryLevel, FailsafeAction),
}

impl Event {
    /// A fence breach as (boundary, predicted, what was done), the fields a test or log names.
    pub fn fence_breach(&self) -> Option<(String, bool, FailsafeAction)> {
        match self {
            Event::FenceBreach { breach, did, .. } => {
                Some((breach.boundary.to_string(), breach.predicted, *did))
            }
            _ => None,
        }
    }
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
    pub mission_state: MissionState,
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

/// `a` wrapped into [-π, π), rad.
pub fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The heading of `q` (3-2-1 yaw), rad.
pub fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}
