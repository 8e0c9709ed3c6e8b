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

/// What a requested PX4 mode (DO_SET_MODE param2/param3, a custom mode, or the RC mode
/// switch) asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeRequest {
    Hold,
    Mission,
    Land,
    Takeoff,
    /// AUTO.RTL, MAV_CMD_NAV_RETURN_TO_LAUNCH.
    Return,
    /// PX4 STABILIZED (7): sticks set tilt and yaw rate, throttle sets thrust.
    Stabilized,
    /// PX4 ALTCTL (2): as Stabilized, with the throttle stick setting a climb rate.
    Altitude,
    /// PX4 POSCTL (3): sticks set horizontal velocity and climb rate.
    Position,
    /// PX4 OFFBOARD (6): an external setpoint stream (the vehicle checks the stream).
    Offboard,
}

/// The request behind a PX4 (main, sub) pair; `None` for modes this vehicle cannot fly
/// (MANUAL without stabilisation, ACRO). OFFBOARD is a request; the vehicle refuses it
/// without a setpoint stream.
pub fn mode_request(main: u8, sub: u8) -> Option<ModeRequest> {
    use px4::*;
    match (main, sub) {
        (MAIN_AUTO, AUTO_LOITER) | (MAIN_AUTO, AUTO_READY) => Some(ModeRequest::Hold),
        (MAIN_AUTO, AUTO_MISSION) => Some(ModeRequest::Mission),
        (MAIN_AUTO, AUTO_LAND) => Some(ModeRequest::Land),
        (MAIN_AUTO, AUTO_TAKEOFF) => Some(ModeRequest::Takeoff),
        (MAIN_AUTO, AUTO_RTL) => Some(ModeRequest::Return),
        (MAIN_STABILIZED, _) => Some(ModeRequest::Stabilized),
        (MAIN_ALTCTL, _) => Some(ModeRequest::Altitude),
        (MAIN_POSCTL, _) => Some(ModeRequest::Position),
        (MAIN_OFFBOARD, _) => Some(ModeRequest::Offboard),
        _ => None,
    }
}

/// The request behind a DO_SET_MODE whose base mode lacks MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
/// as PX4's commander reads it: AUTO is Mission; MANUAL_INPUT with GUIDED is Position, with
/// STABILIZE Stabilized. MAVProxy's `mode 4` sends this form.
pub fn base_mode_request(base_mode: u8) -> Option<ModeRequest> {
    const MANUAL_INPUT: u8 = 64;
    const STABILIZE: u8 = 16;
    const GUIDED: u8 = 8;
    const AUTO: u8 = 4;
    if base_mode & AUTO != 0 {
        Some(ModeRequest::Mission)
    } else if base_mode & MANUAL_INPUT != 0 && base_mode & GUIDED != 0 {
        Some(ModeRequest::Position)
    } else if base_mode & MANUAL_INPUT != 0 && base_mode & STABILIZE != 0 {
        Some(ModeRequest::Stabilized)
    } else {
        None
    }
}

/// The mode a COM_FLTMODE1..3 value selects, in PX4's numbering of that parameter
/// (`commander_params.yaml`): 1 Altitude, 2 Position, 3 Mission, 4 Hold, 5 Return,
/// 8 Stabilized, 10 Takeoff, 11 Land; −1 (unassigned) and the modes this vehicle does
/// not fly (0 Manual, 6 Acro, 7 Offboard, ...) select nothing.
pub fn fltmode_request(value: i32) -> Option<ModeRequest> {
    Some(match value {
        1 => ModeRequest::Altitude,
        2 => ModeRequest::Position,
        3 => ModeRequest::Mission,
        4 => ModeRequest::Hold,
        5 => ModeRequest::Return,
        8 => ModeRequest::Stabilized,
        10 => ModeRequest::Takeoff,
        11 => ModeRequest::Land,
        _ => return None,
    })
}

/// The custom mode a request flies, for its name in STATUSTEXT.
pub fn request_custom_mode(req: ModeRequest) -> u32 {
    use px4::*;
    match req {
        ModeRequest::Hold => custom_mode(MAIN_AUTO, AUTO_LOITER),
        ModeRequest::Mission => custom_mode(MAIN_AUTO, AUTO_MISSION),
        ModeRequest::Land => custom_mode(MAIN_AUTO, AUTO_LAND),
        ModeRequest::Takeoff => custom_mode(MAIN_AUTO, AUTO_TAKEOFF),
        ModeRequest::Return => custom_mode(MAIN_AUTO, AUTO_RTL),
        ModeRequest::Stabilized => custom_mode(MAIN_STABILIZED, 0),
        ModeRequest::Altitude => custom_mode(MAIN_ALTCTL, 0),
        ModeRequest::Position => custom_mode(MAIN_POSCTL, 0),
        ModeRequest::Offboard => custom_mode(MAIN_OFFBOARD, 0),
    }
}

/// The request a mode name stands for (`gcs mode NAME`; QGC's names, any case).
pub fn mode_by_name(name: &str) -> Option<ModeRequest> {
    Some(match name.to_ascii_lowercase().as_str() {
        "hold" | "loiter" => ModeRequest::Hold,
        "mission" => ModeRequest::Mission,
        "land" => ModeRequest::Land,
        "takeoff" => ModeRequest::Takeoff,
        "return" | "rtl" => ModeRequest::Return,
        "stabilized" | "stab" => ModeRequest::Stabilized,
        "altitude" | "altctl" | "alt" => ModeRequest::Altitude,
        "position" | "posctl" | "pos" => ModeRequest::Position,
        "offboard" => ModeRequest::Offboard,
        _ => return None,
    })
}

/// The mode names `mode_by_name` knows, for help and errors.
pub const MODE_NAMES: &str =
    "hold, mission, land, takeoff, return, stabilized, altitude, position, offboard";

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
    fn base_modes_without_the_custom_flag_read_as_px4_reads_them() {
        assert_eq!(base_mode_request(4), Some(ModeRequest::Mission));
        assert_eq!(base_mode_request(64 | 8), Some(ModeRequest::Position));
        assert_eq!(base_mode_request(64 | 16 | 8), Some(ModeRequest::Position));
        assert_eq!(base_mode_request(64 | 16), Some(ModeRequest::Stabilized));
        // MANUAL (no stabilisation) and nothing at all are not flown.
        assert_eq!(base_mode_request(64), None);
        assert_eq!(base_mode_request(0), None);
    }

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
        // POSCTL is Position mode, not Hold in disguise.
        assert_eq!(
            mode_request(px4::MAIN_POSCTL, 0),
            Some(ModeRequest::Position)
        );
        assert_eq!(mode_request(px4::MAIN_MANUAL, 0), None);
        assert_eq!(mode_request(px4::MAIN_ACRO, 0), None);
        assert_eq!(
            mode_request(px4::MAIN_OFFBOARD, 0),
            Some(ModeRequest::Offboard)
        );
        assert_eq!(
            request_custom_mode(ModeRequest::Offboard),
            px4::custom_mode(px4::MAIN_OFFBOARD, 0)
        );
        assert_eq!(mode_by_name("offboard"), Some(ModeRequest::Offboard));
        assert_eq!(fltmode_request(8), Some(ModeRequest::Stabilized));
        assert_eq!(fltmode_request(2), Some(ModeRequest::Position));
        assert_eq!(fltmode_request(-1), None);
        assert_eq!(fltmode_request(0), None);
        assert_eq!(mode_by_name("Position"), Some(ModeRequest::Position));
        assert_eq!(mode_by_name("RTL"), Some(ModeRequest::Return));
        assert_eq!(mode_by_name("acro"), None);
    }
}
