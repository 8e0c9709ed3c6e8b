//! Sensor stand-ins shared by the Pi-backend loop tests.

use autopilot::hal::{HalError, ImuSource, RangeSource, RcSource};
use autopilot::{ImuSample, RcInput};
use nalgebra::Vector3;

/// A level vehicle at rest.
pub struct StillImu;
impl ImuSource for StillImu {
    fn sample(&mut self, _: bool) -> Result<ImuSample, HalError> {
        Ok(ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.80665),
            mag: None,
        })
    }
}

/// A receiver that never delivers a frame.
pub struct NoRc;
impl RcSource for NoRc {
    fn sample(&mut self, _: u64) -> Option<RcInput> {
        None
    }
    fn lost_mask(&self, _: u64) -> u8 {
        0x1f
    }
}

/// A LIDAR that never answers.
pub struct NoLidar;
impl RangeSource for NoLidar {
    fn range_m(&mut self, _: u64) -> Option<f64> {
        None
    }
    fn lost(&self, _: u64) -> bool {
        true
    }
}
