//! Sensor stand-ins and messages shared by the integration tests.
// Each test crate compiles this module and uses only part of it.
#![allow(dead_code)]

use autopilot::hal::{HalError, ImuSource, RangeSource, RcSource};
use autopilot::{ImuSample, RcInput};
use mavlink::dialects::common::{MavMessage, MavMissionType, MISSION_COUNT_DATA};

/// The Pi-backend loop tests' tick at 400 Hz, µs.
pub const PERIOD_US: u64 = 2500;

/// A level vehicle at rest.
pub struct StillImu;
impl ImuSource for StillImu {
    fn sample(&mut self, _: bool) -> Result<ImuSample, HalError> {
        Ok(ImuSample::level(None))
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

/// The LIDAR on the ground, a reading every 10 ms.
pub struct GroundLidar;
impl RangeSource for GroundLidar {
    fn range_m(&mut self, now_us: u64) -> Option<f64> {
        (now_us % 10_000 < PERIOD_US).then_some(0.05)
    }
    fn lost(&self, _: u64) -> bool {
        false
    }
}

/// The start of a mission upload of `count` items to the vehicle.
pub fn mission_count(count: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
}
