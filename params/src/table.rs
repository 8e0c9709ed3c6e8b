//! The parameter table. Names follow PX4 where PX4 has the same idea (MIS_TAKEOFF_ALT,
//! which MAVSDK writes), so existing tools find them.

use crate::{Param, ParamDef, ParamKind::*};

const fn real(
    name: &'static str,
    default: f64,
    min: f64,
    max: f64,
    unit: &'static str,
    doc: &'static str,
) -> ParamDef {
    ParamDef {
        name,
        kind: Real32,
        default,
        min,
        max,
        unit,
        doc,
    }
}

const fn int(
    name: &'static str,
    default: f64,
    min: f64,
    max: f64,
    unit: &'static str,
    doc: &'static str,
) -> ParamDef {
    ParamDef {
        name,
        kind: Int32,
        default,
        min,
        max,
        unit,
        doc,
    }
}

/// Declares the table once: the rows of [`TABLE`] and, for each, a typed handle
/// `Param::NAME`, so a misspelt name is a compile error (PX4's DEFINE_PARAMETERS).
macro_rules! table {
    ($($kind:ident($name:ident, $($arg:expr),* $(,)?)),* $(,)?) => {
        #[allow(non_camel_case_types, clippy::upper_case_acronyms)]
        #[repr(usize)]
        enum Row {
            $($name),*
        }

        pub static TABLE: &[ParamDef] = &[$($kind(stringify!($name), $($arg),*)),*];

        #[allow(missing_docs)]
        impl Param {
            $(pub const $name: Param = Param(Row::$name as usize);)*
        }
    };
}

table! {
    // Attitude LQR. The state is the body-frame error quaternion (w, x, y, z) and the rate
    // error; Q = diag(Q_ANG·I4, Q_RATE·I3), R = R·I4 (three torques and the virtual input).
    real(ATT_LQR_Q_ANG, 40.0, 0.001, 1.0e6, "1", "Attitude LQR weight on each error-quaternion component (the report's 100·CᵀC)."),
    real(ATT_LQR_Q_RATE, 0.1, 0.0, 1.0e4, "1", "Attitude LQR weight on each body-rate error component. 0.1 keeps a 10° step under 1 % overshoot over the rotor lags (20–60 ms), inertias and thrust errors the report's flight leaves open; 0.05 overshoots 9 % at a 60 ms lag."),
    real(ATT_LQR_R, 0.1, 0.0001, 1.0e3, "1", "Attitude LQR weight on each torque input (report: 0.1 in simulation, 0.2 in flight)."),
    real(ATT_LQR_Q_YAW, 0.25, 0.0, 10.0, "1", "Scale of the yaw (z) error-quaternion weight relative to ATT_LQR_Q_ANG; yaw authority is small."),
    int(ATT_LQR_SOLVE, 1.0, 0.0, 1.0, "enum", "How the attitude gain follows the relinearization point: 0 the exact ordered-Schur re-solve every tick; 1 keep the gain while the error quaternion and body rate stay within ATT_LQR_REUSE_Q / ATT_LQR_REUSE_W of the point it was solved at, else re-solve by warm-started Newton–Kleinman (exact solve if that fails)."),
    real(ATT_LQR_REUSE_Q, 0.005, 0.0, 0.1, "1", "ATT_LQR_SOLVE = 1: distance of the error quaternion (w, x, y, z) from the solved point within which the gain is kept (0.005 ≈ 0.57°); with ATT_LQR_REUSE_W at the defaults the kept gain is within 1 % of the exact re-solve's."),
    real(ATT_LQR_REUSE_W, 0.1, 0.0, 2.0, "rad/s", "ATT_LQR_SOLVE = 1: distance of the body rate from the solved point within which the gain is kept."),
    real(ATT_I_GAIN, 0.3, 0.0, 10.0, "N·m/(rad·s)", "Attitude integrator gain on the roll/pitch/yaw error."),
    real(ATT_I_LIM, 0.15, 0.0, 2.0, "N·m", "Attitude integrator limit per axis."),
    // Position LQR on a double integrator per axis; output is acceleration.
    real(POS_LQR_Q_POS, 9.0, 0.001, 1.0e4, "1", "Position LQR weight on position error (each axis)."),
    real(POS_LQR_Q_VEL, 10.0, 0.0, 1.0e4, "1", "Position LQR weight on velocity error (each axis); raise it for less overshoot."),
    real(POS_LQR_R, 1.0, 0.0001, 1.0e3, "1", "Position LQR weight on each force input."),
    real(POS_I_GAIN, 0.5, 0.0, 10.0, "1/s", "Position integrator gain (per axis), on the LQR's acceleration output."),
    real(POS_MAX_TILT, 25.0, 5.0, 60.0, "deg", "Largest tilt the position controller asks for."),
    real(POS_MAX_ACC_Z, 4.0, 0.5, 10.0, "m/s²", "Largest vertical acceleration the position controller asks for."),
    int(MPC_USE_HTE, 1.0, 0.0, 1.0, "bool", "Learn in flight how much thrust the rotors really give (battery sag, propellers) from the accelerometer, and scale the motor commands by it (PX4 MPC_USE_HTE). 0 trusts the vehicle file's thrust slope."),
    int(MC_BAT_SCALE_EN, 1.0, 0.0, 1.0, "bool", "Scale the motor commands by (battery.thrust_ref_v / measured pack voltage)² (PX4 MC_BAT_SCALE_EN): rotor thrust falls with the square of the voltage, and a take-off punch sags the pack faster than MPC_USE_HTE learns. Needs a power monitor; without one nothing changes."),
    // Missions.
    real(MIS_TAKEOFF_ALT, 0.4, 0.1, 50.0, "m", "Take-off altitude when the command gives none (MAVSDK writes this)."),
    real(MIS_CLIMB_SPEED, 0.5, 0.05, 3.0, "m/s", "Climb speed on take-off and between waypoints."),
    real(MIS_LAND_SPEED, 0.2, 0.05, 1.0, "m/s", "Descent speed on landing; touchdown is at or below it."),
    real(MIS_CRUISE_SPEED, 0.5, 0.05, 5.0, "m/s", "Horizontal speed between waypoints."),
    real(MIS_ACC_RAD, 0.05, 0.01, 10.0, "m", "Default waypoint acceptance radius."),
    real(MIS_TKO_ACC, 0.02, 0.005, 1.0, "m", "A take-off is complete when the altitude is within this of its target (the report's 2 cm)."),
    real(MIS_YAW_RATE, 45.0, 5.0, 180.0, "deg/s", "Largest yaw rate of the setpoint (missions, hold, offboard): a heading step is slewed at this rate."),
    real(MIS_YAW_ACC, 30.0, 5.0, 360.0, "deg/s²", "Largest yaw acceleration of the setpoint; keep it below the vehicle's yaw authority (about 50 deg/s² for the Phantom)."),
    // Safety: the report's ARM/AUTOARM rules.
    real(RC_LOSS_T, 0.5, 0.05, 5.0, "s", "Receiver loss timeout: no valid pulses this long cuts the motors (PX4 COM_RC_LOSS_T)."),
    real(IMU_LOSS_T, 0.05, 0.005, 1.0, "s", "IMU loss timeout: no sample this long cuts the motors."),
    real(LIDAR_LOSS_T, 0.1, 0.01, 2.0, "s", "LIDAR loss timeout: no range this long cuts the motors."),
    real(GCS_LOSS_T, 5.0, 1.0, 60.0, "s", "Ground-station loss timeout, counted after the first heartbeat; it lands the vehicle."),
    // Battery (PX4 names). Thresholds are fractions of the remaining charge.
    int(BAT_N_CELLS, 3.0, 1.0, 14.0, "cells", "Cells in series in the flight battery (the report's Phantom 1: a 3S LiPo)."),
    real(BAT_V_EMPTY, 3.5, 2.5, 4.0, "V", "Cell voltage at rest, load-sag compensated, that counts as empty (0 %)."),
    real(BAT_V_CHARGED, 4.05, 3.6, 4.5, "V", "Cell voltage at rest that counts as full (100 %); below the 4.2 V of a fresh LiPo, as PX4 sets it."),
    real(BAT_CAPACITY, 2200.0, -1.0, 100000.0, "mAh", "Battery capacity for the charge count; -1: unknown, the remaining charge comes from the voltage alone."),
    real(BAT_R_INTERNAL, -1.0, -1.0, 0.2, "Ω", "Internal resistance of the whole pack for the load-sag compensation; -1 estimates it in flight from voltage against current."),
    real(BAT_LOW_THR, 0.15, 0.12, 0.5, "1", "Remaining charge at which the vehicle warns (PX4 BAT_LOW_THR)."),
    real(BAT_CRIT_THR, 0.07, 0.05, 0.25, "1", "Remaining charge at which arming is refused and a flying vehicle lands (PX4 BAT_CRIT_THR)."),
    real(BAT_EMERGEN_THR, 0.05, 0.03, 0.1, "1", "Remaining charge at which the vehicle lands at once wherever it is (PX4 BAT_EMERGEN_THR)."),
    int(COM_RC_REQ, 1.0, 0.0, 1.0, "bool", "Require the receiver: motors run only with the switch at ARM (report rule). 0 for RC-less scripts."),
    real(COM_DISARM_PRFLT, 10.0, 0.0, 60.0, "s", "Disarm an armed vehicle that has not taken off this long after arming (PX4 COM_DISARM_PRFLT); 0 never."),
    real(COM_DISARM_LAND, 2.0, 0.0, 20.0, "s", "Disarm this long after a detected landing (PX4 COM_DISARM_LAND); 0 never."),
    real(MOT_PW_IDLE, 1080.0, 1000.0, 1300.0, "us", "ESC pulse while armed at idle, so rotors keep spinning and respond at once."),
    real(MPC_HOLD_DZ, 0.1, 0.0, 0.5, "1", "Stick deadzone of the velocity sticks (Altitude's throttle, Position's sticks, yaw), fraction of half the travel (PX4 MPC_HOLD_DZ)."),
    real(MPC_XY_MAN_EXPO, 0.6, 0.0, 1.0, "1", "Expo of the horizontal sticks in Position: (1-e)·x + e·x³ (PX4 MPC_XY_MAN_EXPO)."),
    real(MPC_Z_MAN_EXPO, 0.6, 0.0, 1.0, "1", "Expo of the throttle stick's climb rate in Altitude and Position (PX4 MPC_Z_MAN_EXPO)."),
    real(MPC_YAW_EXPO, 0.6, 0.0, 1.0, "1", "Expo of the yaw stick in the manual modes (PX4 MPC_YAW_EXPO)."),
    real(MPC_MAN_TILT_MAX, 20.0, 5.0, 45.0, "deg", "Tilt at full roll or pitch stick in Stabilized and Altitude, linear in the stick (PX4 MPC_MAN_TILT_MAX)."),
    real(MPC_MAN_Y_MAX, 45.0, 5.0, 180.0, "deg/s", "Yaw rate at full yaw stick in the manual modes (PX4 MPC_MAN_Y_MAX); in Position MIS_YAW_RATE also limits it."),
    real(MPC_Z_VEL_MAX_UP, 1.0, 0.1, 3.0, "m/s", "Climb rate at full throttle in Altitude and Position (PX4 MPC_Z_VEL_MAX_UP)."),
    real(MPC_Z_VEL_MAX_DN, 0.5, 0.1, 2.0, "m/s", "Descent rate at low throttle in Altitude and Position (PX4 MPC_Z_VEL_MAX_DN)."),
    real(MPC_VEL_MANUAL, 2.0, 0.1, 10.0, "m/s", "Horizontal speed at full stick in Position (PX4 MPC_VEL_MANUAL)."),
    real(MPC_ACC_HOR, 2.0, 0.5, 10.0, "m/s²", "Acceleration and braking of Position's velocity setpoint: released at 1 m/s it stops in about 0.25 m plus the loop's lag (PX4 MPC_ACC_HOR)."),
    real(MPC_ACC_UP_MAX, 2.0, 0.5, 8.0, "m/s²", "Largest change of the climb-rate setpoint toward up in Altitude and Position (PX4 MPC_ACC_UP_MAX)."),
    real(MPC_ACC_DOWN_MAX, 2.0, 0.5, 8.0, "m/s²", "Largest change of the climb-rate setpoint toward down in Altitude and Position (PX4 MPC_ACC_DOWN_MAX)."),
    real(MPC_MANTHR_MIN, 0.08, 0.0, 0.5, "1", "Lowest collective thrust in Stabilized, fraction of the rotors' full thrust; the throttle curve passes hover at the stick's centre (PX4 MPC_MANTHR_MIN, MPC_THR_CURVE 0)."),
    int(RC_MAP_FLTMODE, 6.0, 0.0, 8.0, "channel", "Receiver channel of the 3-position mode switch (PX4 RC_MAP_FLTMODE); 0 or 1-5 (the sticks and arm switch) for none. The switch acts when it moves."),
    int(COM_FLTMODE1, 8.0, -1.0, 11.0, "mode", "Mode of switch position 1 (below 1333 us), PX4's numbering: 1 Altitude, 2 Position, 3 Mission, 4 Hold, 5 Return, 8 Stabilized, 10 Takeoff, 11 Land, -1 none (PX4 COM_FLTMODE1)."),
    int(COM_FLTMODE2, 1.0, -1.0, 11.0, "mode", "Mode of switch position 2 (1334-1666 us), numbered as COM_FLTMODE1."),
    int(COM_FLTMODE3, 2.0, -1.0, 11.0, "mode", "Mode of switch position 3 (above 1666 us), numbered as COM_FLTMODE1; Position falls back to Altitude without a position source."),
    int(COM_RC_OVERRIDE, 1.0, 0.0, 3.0, "bitmask", "Stick movement takes over: bit 0 in Hold, Mission, Takeoff, Return and Land; bit 1 in Offboard. It flies Position, or Altitude without a position source (PX4 COM_RC_OVERRIDE)."),
    real(COM_RC_STICK_OV, 30.0, 5.0, 80.0, "%", "Stick movement, % of half the travel since the automatic mode began, that takes over (PX4 COM_RC_STICK_OV)."),
    int(COM_RC_IN_MODE, 2.0, 0.0, 2.0, "enum", "Stick sources: 0 receiver only, 1 MANUAL_CONTROL only, 2 both, a live receiver winning (PX4 COM_RC_IN_MODE). The source in use is in SYS_STATUS's RC bits and a STATUSTEXT on every change."),
    real(MAN_LOSS_T, 1.0, 0.1, 10.0, "s", "MANUAL_CONTROL loss timeout, wall clock: older sticks are no stick source (QGC and MAVSDK send at 10-50 Hz)."),
    int(NAV_RCL_ACT, 3.0, 1.0, 5.0, "enum", "A manual mode in flight that loses its sticks (receiver for RC_LOSS_T, MANUAL_CONTROL for MAN_LOSS_T): 1 hold, 2 return, 3 land, 5 terminate (cut the motors, the report's rule). Hold and return land without a position source. The automatic modes keep the report's rule: with COM_RC_REQ, receiver loss cuts."),
    int(NAV_DLL_ACT, 3.0, 0.0, 3.0, "enum", "Ground-station loss (GCS_LOSS_T) in flight: 0 nothing, 1 hold, 2 return, 3 land (PX4 NAV_DLL_ACT). Nothing while a pilot flies a manual mode on a live receiver."),
    real(RTL_RETURN_ALT, 2.0, 0.3, 50.0, "m", "Return to launch first climbs to this height above home if lower, then flies home and lands (PX4 RTL_RETURN_ALT)."),
    real(COM_POS_FS_DELAY, 1.0, 0.1, 10.0, "s", "A position fix older than this is no position source: Position falls back to Altitude, Return lands in place (PX4 COM_POS_FS_DELAY)."),
    // Accelerometer calibration: subtracted from every sample (PX4 CAL_ACC0_*OFF).
    real(CAL_ACC_XOFF, 0.0, -5.0, 5.0, "m/s²", "Accelerometer offset, body x; a 0.05 m/s² offset alone tilts the estimate 0.3°."),
    real(CAL_ACC_YOFF, 0.0, -5.0, 5.0, "m/s²", "Accelerometer offset, body y."),
    real(CAL_ACC_ZOFF, 0.0, -5.0, 5.0, "m/s²", "Accelerometer offset, body z."),
    // Magnetometer calibration (report eqs. 31-32): m_cal = S·(m_raw − offset), S symmetric.
    // `autopilot` fits these with estimator::magcal from a rotation of the vehicle.
    real(CAL_MAG_XOFF, 0.0, -1.0e4, 1.0e4, "sensor", "Magnetometer hard-iron offset, body x, in the sensor's unit."),
    real(CAL_MAG_YOFF, 0.0, -1.0e4, 1.0e4, "sensor", "Magnetometer hard-iron offset, body y."),
    real(CAL_MAG_ZOFF, 0.0, -1.0e4, 1.0e4, "sensor", "Magnetometer hard-iron offset, body z."),
    real(CAL_MAG_XX, 1.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, row x column x."),
    real(CAL_MAG_YY, 1.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, row y column y."),
    real(CAL_MAG_ZZ, 1.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, row z column z."),
    real(CAL_MAG_XY, 0.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, x-y (symmetric)."),
    real(CAL_MAG_XZ, 0.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, x-z (symmetric)."),
    real(CAL_MAG_YZ, 0.0, -10.0, 10.0, "1", "Magnetometer soft-iron matrix S, y-z (symmetric)."),
    // Sensor calibration (MAV_CMD_PREFLIGHT_CALIBRATION; autopilot/src/calibration/). An _ID of
    // 0 means never calibrated, and pre-arm refuses (PX4 CAL_GYRO0_ID, CAL_ACC0_ID, CAL_MAG0_ID).
    int(CAL_GYRO_ID, 0.0, 0.0, 16777215.0, "id", "Gyro calibration: the device that was calibrated; 0 never calibrated (pre-arm refuses)."),
    int(CAL_ACC_ID, 0.0, 0.0, 16777215.0, "id", "Accelerometer calibration (six orientations): the device calibrated; 0 never calibrated (pre-arm refuses)."),
    int(CAL_MAG_ID, 0.0, 0.0, 16777215.0, "id", "Magnetometer calibration (ellipsoid fit over a rotation): the device calibrated; 0 never calibrated (pre-arm refuses)."),
    real(CAL_GYRO_XOFF, 0.0, -0.5, 0.5, "rad/s", "Gyro offset, sensor x, subtracted from every sample (PX4 CAL_GYRO0_XOFF)."),
    real(CAL_GYRO_YOFF, 0.0, -0.5, 0.5, "rad/s", "Gyro offset, sensor y."),
    real(CAL_GYRO_ZOFF, 0.0, -0.5, 0.5, "rad/s", "Gyro offset, sensor z."),
    real(SENS_BOARD_X_OFF, 0.0, -30.0, 30.0, "deg", "IMU board roll relative to the airframe, removed from gyro, accelerometer and magnetometer (PX4 SENS_BOARD_X_OFF); set by the level calibration."),
    real(SENS_BOARD_Y_OFF, 0.0, -30.0, 30.0, "deg", "IMU board pitch relative to the airframe (PX4 SENS_BOARD_Y_OFF); set by the level calibration."),
    real(CAL_TIMEOUT, 60.0, 5.0, 600.0, "s", "A calibration not finished in this long fails with a timeout (the old values are kept)."),
    // Navigation: north/east from a position fix fused with the accelerometer.
    real(NAV_POS_NOISE, 0.03, 0.001, 50.0, "m", "One-sigma noise of the position fix (simulator, motion capture or GPS)."),
    real(NAV_VEL_NOISE, 0.03, 0.001, 10.0, "m/s", "One-sigma noise of the velocity fix."),
    // Estimation. Cut-offs are the report's (section 6.4).
    real(IMU_ACC_CUTOFF, 30.0, 1.0, 500.0, "Hz", "Accelerometer and magnetometer low-pass cut-off before the FQA, applied in the gyro-propagated frame so it adds no attitude lag (report: 30 Hz)."),
    real(ALT_LPF_CUTOFF, 1.0, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the LIDAR altitude (report: 1 Hz)."),
    real(VZ_LPF_CUTOFF, 1.5, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the differentiated climb rate (report: 1.5 Hz)."),
    int(ALT_EST_MODE, 0.0, 0.0, 1.0, "enum", "Altitude estimator: 0 Kalman filter fusing the accelerometer, 1 the report's two low-pass filters."),
    real(ALT_MAX_TILT, 40.0, 0.0, 80.0, "deg", "LIDAR readings are ignored while body z is further than this from the vertical."),
    real(ALT_MAX_RANGE, 40.0, 0.1, 200.0, "m", "LIDAR readings beyond this range are ignored (LIDAR-Lite v3: 40 m)."),
    real(ALT_LIDAR_NOISE, 0.02, 0.001, 1.0, "m", "Altitude Kalman filter: one-sigma LIDAR noise (LIDAR-Lite v3: ±2.5 cm)."),
    real(ALT_ACC_NOISE, 0.05, 0.001, 5.0, "m/s²/√Hz", "Altitude Kalman filter: vertical accelerometer noise density, rotor vibration included."),
    real(ALT_BIAS_NOISE, 0.01, 0.0, 1.0, "m/s²/√s", "Altitude Kalman filter: vertical accelerometer bias random walk."),
    real(EKF_GYRO_NOISE, 0.002, 0.00001, 0.1, "rad/√s", "EKF gyro angle random walk in flight (white rate noise density, rotor vibration included); with EKF_TILT_NOISE it sets the tilt time constant at low rates."),
    real(EKF_GYRO_SCALE, 0.005, 0.0, 0.2, "1", "EKF gyro rate error as a fraction of the rate (scale factor, misalignment); extra process noise with a 1 s correlation."),
    real(EKF_BIAS_NOISE, 0.00003, 0.0, 0.1, "rad/s/√s", "EKF gyro-bias random walk."),
    real(EKF_TILT_NOISE, 0.02, 0.0001, 10.0, "rad·√s", "EKF noise density of the tilt measured by the filtered accelerometer (FQA elevation and roll): ~0.01 rad of residual motion correlated over ~2 s."),
    real(EKF_HEAD_NOISE, 0.4, 0.0001, 10.0, "rad·√s", "EKF noise density of the heading measured by the magnetometer in motion (FQA azimuth): indoor field errors of ~3° that persist for ~30 s, 0.052·√(2·30 s)."),
    real(EKF_HEAD_REST, 0.1, 0.0001, 10.0, "rad·√s", "EKF noise density of the magnetometer heading at rest, where the tilt is exact and the field cannot change; heading variance is then held at (3°)² or more, so a 3° error carried out of motion is taken out in ~5 s."),
    real(EKF_ACC_TAU, 2.0, 0.0, 30.0, "s", "Time constant of the accelerometer low-pass in the gyro-propagated frame, which averages out external acceleration; 0 disables it."),
    real(EKF_ACC_GATE, 1.0, 0.05, 20.0, "m/s²", "EKF skips the tilt update while the filtered specific force departs from g by more than this."),
    real(EKF_MAG_NORM_TOL, 0.1, 0.01, 1.0, "1", "EKF skips the heading update while the field norm departs from its reference by more than this fraction."),
    real(EKF_MAG_DIP_TOL, 10.0, 0.5, 90.0, "deg", "EKF skips the heading update while the field dip departs from its reference by more than this."),
    real(EKF_REST_GYRO, 2.0, 0.05, 20.0, "deg/s", "Rest detection: largest gyro deviation from its 0.5 s mean, and of that mean from the bias; at rest the gyro reads its bias."),
    real(EKF_REST_ACC, 0.5, 0.01, 10.0, "m/s²", "Rest detection: largest accelerometer spread about its 0.5 s mean."),
    // Raspberry Pi backend (autopilot --hal pi): MPU-9250 set-up, sensor mounting, buses,
    // ESC board and the control loop's timing. See autopilot/src/hal/.
    int(IMU_GYRO_RANGE, 1000.0, 250.0, 2000.0, "deg/s", "MPU-9250 gyro full scale: 250, 500, 1000 or 2000 (report: 250, the reset default; a flip exceeds it)."),
    int(IMU_DLPF_CFG, 1.0, 0.0, 6.0, "enum", "MPU-9250 DLPF_CFG and A_DLPFCFG: gyro bandwidth/delay 0 250 Hz/0.97 ms (8 kHz, report), 1 184 Hz/2.9 ms, 2 92 Hz/3.9 ms, 3 41 Hz/5.9 ms, 4 20 Hz/9.9 ms, 5 10 Hz/17.9 ms, 6 5 Hz/33.5 ms."),
    real(SENS_QS_W, 1.0, -1.0, 1.0, "1", "Sensor mounting q_static (report eq. 56), w: maps body vectors into the sensor frame, applied to gyro/accel/mag before estimation. The report measured [0.57444037, -0.8178944, 0.01441685, 0.02727644]."),
    real(SENS_QS_X, 0.0, -1.0, 1.0, "1", "Sensor mounting q_static, x (see SENS_QS_W)."),
    real(SENS_QS_Y, 0.0, -1.0, 1.0, "1", "Sensor mounting q_static, y (see SENS_QS_W)."),
    real(SENS_QS_Z, 0.0, -1.0, 1.0, "1", "Sensor mounting q_static, z (see SENS_QS_W)."),
    int(SENS_REST_N, 500.0, 0.0, 5000.0, "samples", "IMU samples (1 ms apart) averaged at start-up for the gyro offset; the vehicle must be still. 0 skips it."),
    int(SENS_REST_ACC, 0.0, 0.0, 1.0, "bool", "1: also remove the accelerometer offset at start-up, assuming the vehicle stands level (the report's routine); 0: leave it to CAL_ACC_*."),
    real(PI_SPI_REG_HZ, 1.0e6, 1.0e5, 1.0e6, "Hz", "SPI clock for MPU-9250 register access (datasheet limit 1 MHz)."),
    real(PI_SPI_DATA_HZ, 1.0e7, 1.0e6, 2.0e7, "Hz", "SPI clock for MPU-9250 sensor-data reads (datasheet limit 20 MHz; long jumper wires may need less)."),
    real(PI_PCA_OSC_HZ, 25.0e6, 2.0e7, 3.0e7, "Hz", "PCA9685 oscillator as measured: old value x 1000 / (measured width of the 1000 us off pulse, us). Chips vary by several percent."),
    int(PI_RT_PRIO, 80.0, 0.0, 98.0, "1", "SCHED_FIFO priority of the control thread (the watchdog gets one more); 0 keeps the normal scheduler."),
    int(LOOP_RATE_HZ, 0.0, 0.0, 2000.0, "Hz", "Control loop rate on the Pi; 0 picks 1000 Hz with the IMU on SPI and 400 Hz on I2C at 400 kHz."),
    real(LOOP_WDOG_T, 0.05, 0.005, 1.0, "s", "Watchdog: the motors are cut when the control loop has not ticked, or the motors have not taken a write, for this long."),
    // Flight logs (ULog).
    int(SDLOG_MODE, 0.0, -1.0, 1.0, "enum", "When the vehicle writes a ULog flight log (PX4 SDLOG_MODE): 0 from arming until disarming, one file per flight; 1 from boot until the autopilot stops; -1 never."),
    real(SDLOG_RATE, 100.0, 0.0, 2000.0, "Hz", "Rate of the fast log topics (IMU, attitude, rates, setpoints, motors, loop timing); position, estimator, LQR and RC go at a quarter of it. 0 logs every control tick (for tuning: ~460 kB/s at 1 kHz; ~47 kB/s at the default)."),
    int(SDLOG_MAX_MB, 1024.0, 1.0, 1048576.0, "MB", "Size limit of the log folder: the oldest logs are deleted to stay under it, and a log that alone reaches it stops with a warning."),
}
