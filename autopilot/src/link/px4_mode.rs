//! The flight mode as a PX4 custom mode: the one MAVLink mapping that needs the flight
//! stack (the rest of the conventions live in the `link-protocol` crate).

use crate::flight::Mode;
use link_protocol::px4;

/// The PX4 custom mode that describes `mode`. On the ground the vehicle reports
/// AUTO.LOITER ("Hold"), as PX4 does after boot.
pub fn custom_mode(mode: Mode) -> u32 {
    use px4::*;
    match mode {
        Mode::Idle | Mode::Hold => custom_mode(MAIN_AUTO, AUTO_LOITER),
        Mode::Takeoff => custom_mode(MAIN_AUTO, AUTO_TAKEOFF),
        Mode::Mission => custom_mode(MAIN_AUTO, AUTO_MISSION),
        Mode::Land => custom_mode(MAIN_AUTO, AUTO_LAND),
        Mode::Rtl => custom_mode(MAIN_AUTO, AUTO_RTL),
        Mode::Offboard => custom_mode(MAIN_OFFBOARD, 0),
        Mode::Stabilized => custom_mode(MAIN_STABILIZED, 0),
        Mode::Altitude => custom_mode(MAIN_ALTCTL, 0),
        Mode::Position => custom_mode(MAIN_POSCTL, 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use link_protocol::{mode_name, mode_request, request_custom_mode, ModeRequest};

    #[test]
    fn px4_modes_round_trip() {
        assert_eq!(custom_mode(Mode::Mission), 0x0404_0000);
        assert_eq!(
            px4::split(custom_mode(Mode::Land)),
            (px4::MAIN_AUTO, px4::AUTO_LAND)
        );
        assert_eq!(mode_name(custom_mode(Mode::Idle)), "Hold");
        assert_eq!(
            mode_request(px4::MAIN_AUTO, px4::AUTO_MISSION),
            Some(ModeRequest::Mission)
        );
        assert_eq!(mode_request(px4::MAIN_MANUAL, 0), None);
        // Each manual mode and RTL round-trips through its own number.
        for (mode, req) in [
            (Mode::Stabilized, ModeRequest::Stabilized),
            (Mode::Altitude, ModeRequest::Altitude),
            (Mode::Position, ModeRequest::Position),
            (Mode::Rtl, ModeRequest::Return),
        ] {
            let (main, sub) = px4::split(custom_mode(mode));
            assert_eq!(mode_request(main, sub), Some(req));
            assert_eq!(request_custom_mode(req), custom_mode(mode));
        }
        assert_eq!(px4::split(custom_mode(Mode::Stabilized)), (7, 0));
        assert_eq!(px4::split(custom_mode(Mode::Altitude)), (2, 0));
        assert_eq!(px4::split(custom_mode(Mode::Position)), (3, 0));
        assert_eq!(mode_name(custom_mode(Mode::Rtl)), "Return");
    }
}
