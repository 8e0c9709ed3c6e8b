//! Attitude, altitude and position estimation (report section 4 and 6.4). Pure code: numbers
//! in, numbers out, no I/O and no allocation in the per-sample updates.
//!
//! - [`lowpass`]: the report's first-order low-pass (eqs. 57–58).
//! - [`fqa`]: the Factored Quaternion Algorithm (eqs. 19–23) in NED/FRD.
//! - [`ekf`]: the quaternion EKF (eqs. 24–30) with bias and disturbance handling.
//! - [`metrics`]: the BROAD error metric and the replay CSV formats.

pub mod ekf;
pub mod fqa;
pub mod lowpass;
pub mod metrics;

pub use ekf::{AttitudeEstimator, AttitudeEstimatorConfig};
pub use lowpass::LowPass;
