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
    real("ATT_LQR_Q_ANG", 100.0, 0.001, 1.0e6, "1", "Attitude LQR weight on each error-quaternion component (the report's 100·CᵀC)."),
    real("ATT_LQR_Q_RATE", 0.5, 0.0, 1.0e4, "1", "Attitude LQR weight on each body-rate error component."),
    real("ATT_LQR_R", 0.1, 0.0001, 1.0e3, "1", "Attitude LQR weight on each torque input (report: 0.1 in simulation, 0.2 in flight)."),
    real("ATT_LQR_Q_YAW", 0.25, 0.0, 10.0, "1", "Scale of the yaw (z) error-quaternion weight relative to ATT_LQR_Q_ANG; yaw authority is small."),
    real("ATT_I_GAIN", 0.3, 0.0, 10.0, "N·m/(rad·s)", "Attitude integrator gain on the roll/pitch/yaw error."),
    real("ATT_I_LIM", 0.15, 0.0, 2.0, "N·m", "Attitude integrator limit per axis."),
    // Position LQR on a double integrator per axis; output is acceleration.
    real("POS_LQR_Q_POS", 4.0, 0.001, 1.0e4, "1", "Position LQR weight on position error (each axis)."),
    real("POS_LQR_Q_VEL", 4.0, 0.0, 1.0e4, "1", "Position LQR weight on velocity error (each axis); raise it for less overshoot."),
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
    // Estimation. Cut-offs are the report's (section 6.4).
    real("IMU_ACC_CUTOFF", 30.0, 1.0, 500.0, "Hz", "Accelerometer and magnetometer low-pass cut-off before the FQA (report: 30 Hz)."),
    real("ALT_LPF_CUTOFF", 1.0, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the LIDAR altitude (report: 1 Hz)."),
    real("VZ_LPF_CUTOFF", 1.5, 0.05, 100.0, "Hz", "Report altitude filter: low-pass cut-off on the differentiated climb rate (report: 1.5 Hz)."),
    int("ALT_EST_MODE", 0.0, 0.0, 1.0, "enum", "Altitude estimator: 0 Kalman filter fusing the accelerometer, 1 the report's two low-pass filters."),
    real("EKF_GYRO_NOISE", 0.005, 0.00001, 1.0, "rad/s", "EKF gyro noise density used for the process model."),
    real("EKF_BIAS_NOISE", 0.00005, 0.0, 0.1, "rad/s²", "EKF gyro-bias random walk."),
    real("EKF_TILT_NOISE", 0.05, 0.0001, 10.0, "rad", "EKF measurement noise of the FQA tilt (roll/pitch)."),
    real("EKF_HEAD_NOISE", 0.1, 0.0001, 10.0, "rad", "EKF measurement noise of the FQA heading."),
];
