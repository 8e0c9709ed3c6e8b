//! The parameter table. Names follow PX4 where PX4 has the same idea (MIS_TAKEOFF_ALT,
//! which MAVSDK writes), so existing tools find them.

use crate::{ParamDef, ParamKind::*};

const fn real(
    name: &'static str,
    default: f64,
    min: f64,
    max: f64,
    unit: &'static str,
    doc: &'static str,
) -> ParamDef {
    ParamDef { name, kind: Real32, default, min, max, unit, doc }
}

const fn int(
    name: &'static str,
    default: f64,
    min: f64,
    max: f64,
    unit: &'static str,
    doc: &'static str,
) -> ParamDef {
    ParamDef { name, kind: Int32, default, min, max, unit, doc }
}

pub static TABLE: &[ParamDef] = &[
    // Attitude LQR. The state is the body-frame error quaternion (w, x, y, z) and the rate
    // error; Q = diag(Q_ANG·I4, Q_RATE·I3), R = R·I4 (three torques and the virtual input).
    real("ATT_LQR_Q_ANG", 40.0, 0.001, 1.0e6, "1", "Attitude LQR weight on each error-quaternion component (the report's 100·CᵀC)."),
    real("ATT_LQR_Q_RATE", 0.05, 0.0, 1.0e4, "1", "Attitude LQR weight on each body-rate error component."),
    real("ATT_LQR_R", 0.1, 0.0001, 1.0e3, "1", "Attitude LQR weight on each torque input (report: 0.1 in simulation, 0.2 in flight)."),
    real("ATT_LQR_Q_YAW", 0.25, 0.0, 10.0, "1", "Scale of the yaw (z) error-quaternion weight relative to ATT_LQR_Q_ANG; yaw authority is small."),
    real("ATT_I_GAIN", 0.3, 0.0, 10.0, "N·m/(rad·s)", "Attitude integrator gain on the roll/pitch/yaw error."),
    real("ATT_I_LIM", 0.15, 0.0, 2.0, "N·m", "Attitude integrator limit per axis."),
    // Position LQR on a double integrator per axis; output is acceleration.
    real("POS_LQR_Q_POS", 9.0, 0.001, 1.0e4, "1", "Position LQR weight on position error (each axis)."),
    real("POS_LQR_Q_VEL", 10.0, 0.0, 1.0e4, "1", "Position LQR weight on velocity error (each axis); raise it for less overshoot."),
    real("POS_LQR_R", 1.0, 0.0001, 1.0e3, "1", "Position LQR weight on each force input."),
    real("POS_I_GAIN", 0.2, 0.0, 10.0, "1/s", "Position integrator gain (per axis), on the LQR's acceleration output."),
    real("POS_MAX_TILT", 25.0, 5.0, 60.0, "deg", "Largest tilt the position controller asks for."),
    real("POS_MAX_ACC_Z", 4.0, 0.5, 10.0, "m/s²", "Largest vertical acceleration the position controller asks for."),
    // Missions.
    real("MIS_TAKEOFF_ALT", 0.4, 0.1, 50.0, "m", "Take-off altitude when the command gives none (MAVSDK writes this)."),
    real("MIS_CLIMB_SPEED", 0.5, 0.05, 3.0, "m/s", "Climb speed on take-off and between waypoints."),
    real("MIS_LAND_SPEED", 0.2, 0.05, 1.0, "m/s", "Descent speed on landing; touchdown is at or below it."),
    real("MIS_CRUISE_SPEED", 0.5, 0.05, 5.0, "m/s", "Horizontal speed between waypoints."),
    real("MIS_ACC_RAD", 0.05, 0.01, 10.0, "m", "Default waypoint acceptance radius."),
    real("MIS_YAW_RATE", 45.0, 5.0, 180.0, "deg/s", "Yaw rate of the setpoint when a waypoint changes heading."),
    // Safety: the report's ARM/AUTOARM rules.
    real("RC_LOSS_T", 0.5, 0.05, 5.0, "s", "Receiver loss timeout: no valid pulses this long cuts the motors (PX4 COM_RC_LOSS_T)."),
    real("IMU_LOSS_T", 0.05, 0.005, 1.0, "s", "IMU loss timeout: no sample this long cuts the motors."),
    real("LIDAR_LOSS_T", 0.1, 0.01, 2.0, "s", "LIDAR loss timeout: no range this long cuts the motors."),
    real("GCS_LOSS_T", 5.0, 1.0, 60.0, "s", "Ground-station loss timeout, counted after the first heartbeat; it lands the vehicle."),
    int("COM_RC_REQ", 1.0, 0.0, 1.0, "bool", "Require the receiver: motors run only with the switch at ARM (report rule). 0 for RC-less scripts."),
    real("COM_DISARM_LAND", 1.0, 0.0, 20.0, "s", "Disarm this long after touchdown; 0 disarms at once."),
    real("MOT_PW_IDLE", 1080.0, 1000.0, 1300.0, "us", "ESC pulse while armed at idle, so rotors keep spinning and respond at once."),
    // Estimation. Cut-offs are the report's (section 6.4).
    real("IMU_ACC_CUTOFF", 30.0, 1.0, 500.0, "Hz", "Accelerometer and magnetometer low-pass cut-off before the FQA (report: 30 Hz)."),
    real("ALT_LPF_CUTOFF", 1.0, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the LIDAR altitude (report: 1 Hz)."),
    real("VZ_LPF_CUTOFF", 1.5, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the differentiated climb rate (report: 1.5 Hz)."),
    int("ALT_EST_MODE", 0.0, 0.0, 1.0, "enum", "Altitude estimator: 0 Kalman filter fusing the accelerometer, 1 the report's two low-pass filters."),
    real("EKF_GYRO_NOISE", 0.0002, 0.00001, 0.1, "rad/√s", "EKF gyro angle random walk (white rate noise density); also the rate noise of the zero-rate update at rest."),
    real("EKF_GYRO_SCALE", 0.01, 0.0, 0.2, "1", "EKF gyro rate error as a fraction of the rate (scale factor, misalignment); extra process noise with a 1 s correlation."),
    real("EKF_BIAS_NOISE", 0.0001, 0.0, 0.1, "rad/s/√s", "EKF gyro-bias random walk."),
    real("EKF_TILT_NOISE", 0.02, 0.0001, 10.0, "rad·√s", "EKF noise density of the tilt measured by the filtered accelerometer (FQA elevation and roll)."),
    real("EKF_HEAD_NOISE", 0.05, 0.0001, 10.0, "rad·√s", "EKF noise density of the heading measured by the magnetometer (FQA azimuth)."),
    real("EKF_ACC_TAU", 2.0, 0.0, 30.0, "s", "Time constant of the accelerometer low-pass in the gyro-propagated frame, which averages out external acceleration; 0 disables it."),
    real("EKF_ACC_GATE", 1.0, 0.05, 20.0, "m/s²", "EKF skips the tilt update while the filtered specific force departs from g by more than this."),
    real("EKF_MAG_NORM_TOL", 0.1, 0.01, 1.0, "1", "EKF skips the heading update while the field norm departs from its reference by more than this fraction."),
    real("EKF_MAG_DIP_TOL", 10.0, 0.5, 90.0, "deg", "EKF skips the heading update while the field dip departs from its reference by more than this."),
    real("EKF_REST_GYRO", 2.0, 0.05, 20.0, "deg/s", "Rest detection: largest gyro spread about its 0.5 s mean (and mean minus bias); at rest the gyro reads its bias."),
    real("EKF_REST_ACC", 0.5, 0.01, 10.0, "m/s²", "Rest detection: largest accelerometer spread about its 0.5 s mean."),
];
