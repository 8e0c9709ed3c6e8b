//! Bring-up: what a new vehicle needs before it flies. Sensor calibration (PX4's `[cal]`
//! protocol), the receiver's calibration and mapping, the ESC calibration, the motor test
//! and the battery estimate. Each is pure and fed by the tick or the link.

pub mod battery;
pub mod calibration;
pub mod esc_cal;
pub mod motor_test;
pub mod rc;
