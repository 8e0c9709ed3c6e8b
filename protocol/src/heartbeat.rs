//! The ground station's heartbeat: MAV_TYPE_GCS with MAV_AUTOPILOT_INVALID, as QGC sends it,
//! so the vehicle's ground-station-loss failsafe sees a ground station and no peer takes it
//! for a vehicle.

use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};

/// The HEARTBEAT a ground station sends every [`crate::timing::GCS_HEARTBEAT_PERIOD_US`].
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Whether a HEARTBEAT comes from a vehicle (not another ground station).
pub fn is_vehicle(hb: &HEARTBEAT_DATA) -> bool {
    hb.mavtype != MavType::MAV_TYPE_GCS && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gcs_heartbeat_is_not_a_vehicle() {
        let MavMessage::HEARTBEAT(hb) = gcs_heartbeat() else {
            panic!()
        };
        assert!(!is_vehicle(&hb));
        let px4 = HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            ..HEARTBEAT_DATA::DEFAULT
        };
        assert!(is_vehicle(&px4));
    }
}
