//! PX4's mode encoding (`px4_custom_mode.h`): the vehicle identifies as MAV_AUTOPILOT_PX4 and
//! encodes its modes as PX4 does. MAVSDK and QGroundControl then take their PX4 paths (arm,
//! take-off, land, missions, mode changes); with MAV_AUTOPILOT_GENERIC QGC blocks guided
//! actions and mission start.

/// PX4's main modes (`px4_custom_mode.h`).
pub mod px4 {
    pub const MAIN_MANUAL: u8 = 1;
    pub const MAIN_ALTCTL: u8 = 2;
    pub const MAIN_POSCTL: u8 = 3;
    pub const MAIN_AUTO: u8 = 4;
    pub const MAIN_ACRO: u8 = 5;
    pub const MAIN_OFFBOARD: u8 = 6;
    pub const MAIN_STABILIZED: u8 = 7;
    pub const AUTO_READY: u8 = 1;
    pub const AUTO_TAKEOFF: u8 = 2;
    pub const AUTO_LOITER: u8 = 3;
    pub const AUTO_MISSION: u8 = 4;
    pub const AUTO_RTL: u8 = 5;
    pub const AUTO_LAND: u8 = 6;

    /// HEARTBEAT.custom_mode: `main << 16 | sub << 24`.
    pub const fn custom_mode(main: u8, sub: u8) -> u32 {
        (main as u32) << 16 | (sub as u32) << 24
    }

    /// (main, sub) of a custom mode.
    pub const fn split(custom: u32) -> (u8, u8) {
        ((custom >> 16) as u8, (custom >> 24) as u8)
    }
}

/// What a requested PX4 mode (DO_SET_MODE param2/param3, or a custom mode) asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeRequest {
    Hold,
    Mission,
    Land,
    Takeoff,
}

/// The request behind a PX4 (main, sub) pair; `None` for modes this vehicle cannot fly
/// (manual, stabilized, acro, offboard without a setpoint stream, RTL).
pub fn mode_request(main: u8, sub: u8) -> Option<ModeRequest> {
    use px4::*;
    match (main, sub) {
        (MAIN_AUTO, AUTO_LOITER) | (MAIN_AUTO, AUTO_READY) | (MAIN_POSCTL, _) => {
            Some(ModeRequest::Hold)
        }
        (MAIN_AUTO, AUTO_MISSION) => Some(ModeRequest::Mission),
        (MAIN_AUTO, AUTO_LAND) => Some(ModeRequest::Land),
        (MAIN_AUTO, AUTO_TAKEOFF) => Some(ModeRequest::Takeoff),
        _ => None,
    }
}

/// The name QGC shows for a custom mode.
pub fn mode_name(custom: u32) -> &'static str {
    use px4::*;
    match split(custom) {
        (MAIN_MANUAL, _) => "Manual",
        (MAIN_ALTCTL, _) => "Altitude",
        (MAIN_POSCTL, _) => "Position",
        (MAIN_AUTO, AUTO_READY) => "Ready",
        (MAIN_AUTO, AUTO_TAKEOFF) => "Takeoff",
        (MAIN_AUTO, AUTO_LOITER) => "Hold",
        (MAIN_AUTO, AUTO_MISSION) => "Mission",
        (MAIN_AUTO, AUTO_RTL) => "Return",
        (MAIN_AUTO, AUTO_LAND) => "Land",
        (MAIN_ACRO, _) => "Acro",
        (MAIN_OFFBOARD, _) => "Offboard",
        (MAIN_STABILIZED, _) => "Stabilized",
        _ => "Unknown",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_modes_encode_split_and_name() {
        let mission = px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_MISSION);
        assert_eq!(mission, 0x0404_0000);
        assert_eq!(px4::split(mission), (px4::MAIN_AUTO, px4::AUTO_MISSION));
        assert_eq!(mode_name(mission), "Mission");
        assert_eq!(
            mode_name(px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_LOITER)),
            "Hold"
        );
        assert_eq!(
            mode_name(px4::custom_mode(px4::MAIN_OFFBOARD, 0)),
            "Offboard"
        );
        assert_eq!(
            mode_request(px4::MAIN_AUTO, px4::AUTO_MISSION),
            Some(ModeRequest::Mission)
        );
        assert_eq!(mode_request(px4::MAIN_POSCTL, 0), Some(ModeRequest::Hold));
        assert_eq!(mode_request(px4::MAIN_MANUAL, 0), None);
    }
}
