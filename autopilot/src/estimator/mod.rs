//! Attitude, altitude and position estimation (report section 4 and 6.4). Pure code: numbers
//! in, numbers out, no I/O and no allocation in the per-sample updates.
//!
//! - [`lowpass`]: the report's first-order low-pass (eqs. 57–58).
//! - [`fqa`]: the Factored Quaternion Algorithm (eqs. 19–23) in NED/FRD.
//! - [`ekf`]: the quaternion EKF (eqs. 24–30) with bias and disturbance handling.
//! - [`carried`]: the field of a magnet carried along, learned and taken out.
//! - [`steady`]: evidence that the field in motion is the Earth's, to follow it closely.
//! - [`magcal`]: ellipsoid magnetometer calibration (eqs. 31–32).
//! - [`altitude`]: tilt-compensated LIDAR altitude, the report's filter and a Kalman filter.
//! - [`horizontal`]: north/east position and velocity with delayed-measurement fusion.
//! - [`sources`]: vision, GPS and optical flow samples as measurements.
//! - [`motion`]: the acceleration the tilt update takes off, from the plan and the fixes.
//! - [`metrics`]: the BROAD error metric and the replay CSV formats.

pub mod altitude;
pub mod carried;
pub mod ekf;
pub mod fqa;
pub mod horizontal;
pub mod lowpass;
pub mod magcal;
pub mod metrics;
pub mod motion;
mod rest;
pub mod sources;
pub mod steady;

pub use altitude::{AltitudeConfig, AltitudeEstimate, AltitudeEstimator, AltitudeMode, AxisKf};
pub use ekf::{AttitudeEstimator, AttitudeEstimatorConfig};
pub use lowpass::LowPass;
pub use magcal::{MagCalError, MagCalibration};

/// Runs the attitude estimator over logged rows (time s, IMU sample) and returns one
/// attitude (body→NED) per row, for replays and benchmarks.
pub fn replay(
    cfg: AttitudeEstimatorConfig,
    rows: &[metrics::ImuRow],
) -> Vec<nalgebra::UnitQuaternion<f64>> {
    let mut est = AttitudeEstimator::new(cfg);
    let mut last_t = rows.first().map_or(0.0, |r| r.t_s);
    rows.iter()
        .map(|row| {
            let q = est.update(&row.imu, row.t_s - last_t);
            last_t = row.t_s;
            q
        })
        .collect()
}
