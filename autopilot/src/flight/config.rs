//! The parameters the flight core reads, resolved once per change into plain structs:
//! a lookup by name every tick would scan the table in the control loop.

use super::types::{FailsafeAction, LowBatteryAction, OffboardLossAction};
use crate::control::attitude::{AttitudeIntegrator, AttitudeWeights, WeightsError};
use crate::control::position::{PositionLimits, PositionWeights};
use crate::mission::MissionConfig;
use crate::safety::geofence::FenceConfig;
use crate::safety::SafetyConfig;
use crate::types::RcInput;
use nalgebra::Vector3;
use params::{Param, ParamSet};

/// The parameters whose change re-validates the attitude LQR over its flight envelope.
pub const ATTITUDE_WEIGHTS: [Param; 4] = [
    Param::ATT_LQR_Q_ANG,
    Param::ATT_LQR_Q_RATE,
    Param::ATT_LQR_Q_YAW,
    Param::ATT_LQR_R,
];

/// An attitude-weight change's flight-envelope check, made by
/// `FlightCore::begin_set_param`. [`ParamCheck::run`] is pure and takes milliseconds, so
/// the link runs it off the control thread.
#[derive(Clone, Debug)]
pub struct ParamCheck {
    pub param: Param,
    pub value: f64,
    pub(super) inertia_kg_m2: Vector3<f64>,
    pub(super) weights: AttitudeWeights,
    pub(super) verdict: Option<Result<(), WeightsError>>,
}

impl ParamCheck {
    pub fn run(&mut self) {
        self.verdict = Some(crate::control::attitude::validate_envelope(
            &self.inertia_kg_m2,
            &self.weights,
        ));
    }
}

pub fn attitude_weights(p: &ParamSet) -> AttitudeWeights {
    AttitudeWeights {
        q_ang: p.get(Param::ATT_LQR_Q_ANG),
        q_rate: p.get(Param::ATT_LQR_Q_RATE),
        q_yaw_scale: p.get(Param::ATT_LQR_Q_YAW),
        r: p.get(Param::ATT_LQR_R),
    }
}

pub fn attitude_integrator(p: &ParamSet) -> AttitudeIntegrator {
    AttitudeIntegrator {
        gain: p.get(Param::ATT_I_GAIN),
        limit_n_m: p.get(Param::ATT_I_LIM),
    }
}

pub fn position_weights(p: &ParamSet) -> PositionWeights {
    PositionWeights {
        q_pos: p.get(Param::POS_LQR_Q_POS),
        q_vel: p.get(Param::POS_LQR_Q_VEL),
        r: p.get(Param::POS_LQR_R),
    }
}

pub fn position_limits(p: &ParamSet) -> PositionLimits {
    PositionLimits {
        max_tilt_rad: p.get(Param::POS_MAX_TILT).to_radians(),
        max_acc_z_m_s2: p.get(Param::POS_MAX_ACC_Z),
        i_gain: p.get(Param::POS_I_GAIN),
    }
}

pub fn mission_config(p: &ParamSet) -> MissionConfig {
    MissionConfig {
        climb_speed_m_s: p.get(Param::MIS_CLIMB_SPEED),
        land_speed_m_s: p.get(Param::MIS_LAND_SPEED),
        cruise_speed_m_s: p.get(Param::MIS_CRUISE_SPEED),
        accel_m_s2: 1.0,
        jerk_m_s3: p.get(Param::MPC_JERK_AUTO),
        acceptance_m: p.get(Param::MIS_ACC_RAD),
        takeoff_tolerance_m: p.get(Param::MIS_TKO_ACC),
        yaw_rate_rad_s: p.get(Param::MIS_YAW_RATE).to_radians(),
        rtl_return_alt_m: p.get(Param::RTL_RETURN_ALT),
    }
}

/// Parameters the tick reads, resolved once per change: a lookup by name every tick
/// would scan the table in the control loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickParams {
    pub idle_pw_us: f64,
    pub gcs_loss_s: f64,
    pub yaw_rate_rad_s: f64,
    pub yaw_acc_rad_s2: f64,
    /// Scale motor commands by the learned thrust scale (MPC_USE_HTE).
    pub use_thrust_scale: bool,
    /// MC_BAT_SCALE_EN: scale the motor commands for the pack's voltage.
    pub battery_scale: bool,
    /// Ground auto-disarm delays; `None` when the parameter is 0 (never).
    pub disarm_prflt_us: Option<u64>,
    pub disarm_land_us: Option<u64>,
    /// COM_RC_IN_MODE: 0 receiver only, 1 MANUAL_CONTROL only, 2 both (a resting receiver
    /// yields), 3 both (the first keeps them).
    pub rc_in_mode: u8,
    /// MANUAL_CONTROL loss timeout, s (MAN_LOSS_T), wall clock.
    pub man_loss_s: f64,
    /// Manual modes' action on losing their sticks (NAV_RCL_ACT).
    pub rcl_act: FailsafeAction,
    /// Action on ground-station loss (NAV_DLL_ACT).
    pub dll_act: FailsafeAction,
    /// Action at a critical battery in flight (COM_LOW_BAT_ACT).
    pub low_bat_act: LowBatteryAction,
    /// Mode switch channel, 1-based (RC_MAP_FLTMODE); 0 none.
    pub fltmode_ch: usize,
    /// COM_FLTMODE1..3.
    pub fltmodes: [i32; 3],
    /// COM_RC_OVERRIDE bits: 1 automatic modes, 2 offboard.
    pub override_auto: bool,
    pub override_offboard: bool,
    /// A position fix older than this is no position source, s (COM_POS_FS_DELAY).
    pub pos_loss_s: f64,
    /// Level flight without a position source lasts this long before landing, µs.
    pub pos_land_us: u64,
    /// Offboard setpoints older than this are lost, s, wall clock (COM_OF_LOSS_T).
    pub of_loss_s: f64,
    /// What Offboard does when they are (COM_OBL_RC_ACT).
    pub obl_act: OffboardLossAction,
    /// GF_ACTION and the limits around home.
    pub fence: FenceConfig,
}

pub fn tick_params(p: &ParamSet) -> TickParams {
    TickParams {
        idle_pw_us: p.get(Param::MOT_PW_IDLE),
        gcs_loss_s: p.get(Param::GCS_LOSS_T),
        yaw_rate_rad_s: p.get(Param::MIS_YAW_RATE).to_radians(),
        yaw_acc_rad_s2: p.get(Param::MIS_YAW_ACC).to_radians(),
        use_thrust_scale: p.get(Param::MPC_USE_HTE) != 0.0,
        battery_scale: p.get(Param::MC_BAT_SCALE_EN) != 0.0,
        disarm_prflt_us: delay_us(p.get(Param::COM_DISARM_PRFLT)),
        disarm_land_us: delay_us(p.get(Param::COM_DISARM_LAND)),
        rc_in_mode: p.get(Param::COM_RC_IN_MODE) as u8,
        man_loss_s: p.get(Param::MAN_LOSS_T),
        rcl_act: FailsafeAction::from_param(p.get(Param::NAV_RCL_ACT)),
        dll_act: FailsafeAction::from_param(p.get(Param::NAV_DLL_ACT)),
        low_bat_act: LowBatteryAction::from_param(p.get(Param::COM_LOW_BAT_ACT)),
        // Channels 1-5 are the sticks and the arm switch: a switch there is no mode switch.
        fltmode_ch: Some(p.get(Param::RC_MAP_FLTMODE) as usize)
            .filter(|c| *c > RcInput::SWITCH + 1)
            .unwrap_or(0),
        fltmodes: [
            p.get(Param::COM_FLTMODE1) as i32,
            p.get(Param::COM_FLTMODE2) as i32,
            p.get(Param::COM_FLTMODE3) as i32,
        ],
        override_auto: (p.get(Param::COM_RC_OVERRIDE) as u32) & 1 != 0,
        override_offboard: (p.get(Param::COM_RC_OVERRIDE) as u32) & 2 != 0,
        pos_loss_s: p.get(Param::COM_POS_FS_DELAY),
        pos_land_us: (p.get(Param::COM_POS_LAND_T) * 1e6) as u64,
        of_loss_s: p.get(Param::COM_OF_LOSS_T),
        obl_act: OffboardLossAction::from_param(p.get(Param::COM_OBL_RC_ACT)),
        fence: FenceConfig::from_params(p),
    }
}

/// A delay parameter in s as µs; 0 (or less) disables it, as in PX4.
fn delay_us(s: f64) -> Option<u64> {
    (s > 0.0).then_some((s * 1e6) as u64)
}

pub fn safety_config(p: &ParamSet) -> SafetyConfig {
    SafetyConfig {
        rc_loss_s: p.get(Param::RC_LOSS_T),
        imu_loss_s: p.get(Param::IMU_LOSS_T),
        lidar_loss_s: p.get(Param::LIDAR_LOSS_T),
        rc_required: p.get(Param::COM_RC_REQ) != 0.0,
        rc_loss_kills: true,
    }
}
