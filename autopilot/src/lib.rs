//! The flight stack. Estimation, control, safety and missions are pure: they take numbers
//! and time and return numbers. I/O lives in `link` and `hal`.

pub mod bringup;
pub mod control;
pub mod estimator;
pub mod flight;
pub mod hal;
pub mod link;
pub mod log;
pub mod manual;
pub mod mission;
pub mod nav;
pub mod safety;
pub mod sitl;
pub mod types;

pub use types::{Actuators, ImuSample, PositionFix, RcInput, Sensors};
