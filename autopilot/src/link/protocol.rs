//! The vehicle's MAVLink conventions, pure and shared with the ground station: identity,
//! PX4 mode encoding, parameter encoding, and mission items to and from MISSION_ITEM_INT.
//!
//! The vehicle identifies as MAV_AUTOPILOT_PX4 and encodes its modes as PX4 does. MAVSDK
//! and QGroundControl then take their PX4 paths (arm, take-off, land, missions, mode
//! changes); with MAV_AUTOPILOT_GENERIC QGC blocks guided actions and mission start.

use crate::flight::Mode;
use crate::mission::{HoldAt, Mission, MissionItem};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MavParamType, MISSION_ITEM_INT_DATA,
};
use nalgebra::Vector3;
use params::ParamKind;

pub const VEHICLE_SYSTEM_ID: u8 = 1;
pub const VEHICLE_COMPONENT_ID: u8 = 1;
/// The ground station's own ids (QGC uses 255/190).
pub const GCS_SYSTEM_ID: u8 = 255;
pub const GCS_COMPONENT_ID: u8 = 190;
/// Force value of COMPONENT_ARM_DISARM param2: an emergency kill in flight.
pub const FORCE_ARM_DISARM: f32 = 21196.0;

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
}

/// The request behind a PX4 (main, sub) pair; `None` for modes this vehicle cannot fly
/// (MANUAL without stabilisation, ACRO, OFFBOARD without a setpoint stream).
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
        _ => None,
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
        _ => return None,
    })
}

/// The mode names `mode_by_name` knows, for help and errors.
pub const MODE_NAMES: &str = "hold, mission, land, takeoff, return, stabilized, altitude, position";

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

/// MAV_PARAM_TYPE of a table row.
pub fn param_type(kind: ParamKind) -> MavParamType {
    match kind {
        ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
    }
}

/// PARAM_VALUE.param_value, PX4's bytewise encoding (PARAM_ENCODE_BYTEWISE): integers
/// travel as their bit pattern in the float field.
pub fn encode_param(kind: ParamKind, value: f64) -> f32 {
    match kind {
        ParamKind::Real32 => value as f32,
        ParamKind::Int32 => f32::from_bits((value as i32) as u32),
    }
}

/// The inverse of [`encode_param`]; the sender's `param_type` decides how to read it.
pub fn decode_param(param_type: MavParamType, raw: f32) -> f64 {
    match param_type {
        MavParamType::MAV_PARAM_TYPE_INT32 => raw.to_bits() as i32 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT32 => raw.to_bits() as f64,
        MavParamType::MAV_PARAM_TYPE_INT16 => raw.to_bits() as i16 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT16 => raw.to_bits() as u16 as f64,
        MavParamType::MAV_PARAM_TYPE_INT8 => raw.to_bits() as i8 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT8 => raw.to_bits() as u8 as f64,
        _ => raw as f64,
    }
}

/// A NUL-padded 16-character param_id.
pub fn param_id(name: &str) -> mavlink::types::CharArray<16> {
    name.into()
}

/// The name in a param_id (up to the first NUL).
pub fn param_name(id: &mavlink::types::CharArray<16>) -> String {
    let bytes: [u8; 16] = (*id).into();
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(16);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The local frame's origin on the globe, for the global mission frames and
/// GLOBAL_POSITION_INT. A flat-earth projection is exact enough over a flying field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above mean sea level, m.
    pub alt_m: f64,
}

const EARTH_RADIUS_M: f64 = 6_371_000.0;

impl GeoOrigin {
    /// A stand-in origin where only relative altitudes matter.
    pub const ZERO: GeoOrigin = GeoOrigin {
        lat_deg: 0.0,
        lon_deg: 0.0,
        alt_m: 0.0,
    };

    /// NED position of a point with altitude above the origin (`rel_alt_m`, up).
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, rel_alt_m: f64) -> Vector3<f64> {
        let n = (lat_deg - self.lat_deg).to_radians() * EARTH_RADIUS_M;
        let e = (lon_deg - self.lon_deg).to_radians()
            * EARTH_RADIUS_M
            * self.lat_deg.to_radians().cos();
        Vector3::new(n, e, -rel_alt_m)
    }

    /// (lat, lon, altitude above the origin) of a NED position.
    pub fn to_global(&self, ned: &Vector3<f64>) -> (f64, f64, f64) {
        let lat = self.lat_deg + (ned.x / EARTH_RADIUS_M).to_degrees();
        let lon = self.lon_deg
            + (ned.y / (EARTH_RADIUS_M * self.lat_deg.to_radians().cos())).to_degrees();
        (lat, lon, -ned.z)
    }
}

fn item(seq: u16, command: MavCmd, frame: MavFrame) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        seq,
        command,
        frame,
        target_system: VEHICLE_SYSTEM_ID,
        target_component: VEHICLE_COMPONENT_ID,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..MISSION_ITEM_INT_DATA::DEFAULT
    }
}

/// A mission as MISSION_ITEM_INT, in MAV_FRAME_LOCAL_NED (x, y in 1e-4 m).
pub fn mission_to_items(mission: &Mission) -> Vec<MISSION_ITEM_INT_DATA> {
    mission
        .items()
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let seq = i as u16;
            let local = MavFrame::MAV_FRAME_LOCAL_NED;
            match *it {
                MissionItem::Takeoff { alt_m } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_TAKEOFF, local);
                    m.param4 = f32::NAN;
                    m.z = -alt_m as f32;
                    m
                }
                MissionItem::Hold { duration_s, at } => {
                    let frame = if at.is_some() {
                        local
                    } else {
                        MavFrame::MAV_FRAME_MISSION
                    };
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_LOITER_TIME, frame);
                    m.param1 = duration_s as f32;
                    if let Some(at) = at {
                        // x = y = 0 is "here" (see `item_from_mavlink`).
                        if let Some(ne) = at.ne_m {
                            m.x = (ne.x * 1e4).round() as i32;
                            m.y = (ne.y * 1e4).round() as i32;
                        }
                        m.z = at.down_m as f32;
                    }
                    m
                }
                // LOCAL_NED has no "above home": such heights go as from the origin.
                MissionItem::Waypoint {
                    ned_m,
                    yaw_rad,
                    hold_s,
                    acceptance_m,
                    ..
                } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_WAYPOINT, local);
                    m.param1 = hold_s as f32;
                    m.param2 = acceptance_m.unwrap_or(0.0) as f32;
                    m.param4 = yaw_rad.map_or(f32::NAN, |y| y.to_degrees() as f32);
                    m.x = (ned_m.x * 1e4).round() as i32;
                    m.y = (ned_m.y * 1e4).round() as i32;
                    m.z = ned_m.z as f32;
                    m
                }
                MissionItem::Land => {
                    item(seq, MavCmd::MAV_CMD_NAV_LAND, MavFrame::MAV_FRAME_MISSION)
                }
                MissionItem::LandAt { ne_m: None } => item(
                    seq,
                    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
                    MavFrame::MAV_FRAME_MISSION,
                ),
                MissionItem::LandAt { ne_m: Some(ne) } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_LAND, local);
                    m.param4 = f32::NAN;
                    m.x = (ne.x * 1e4).round() as i32;
                    m.y = (ne.y * 1e4).round() as i32;
                    m
                }
            }
        })
        .collect()
}

/// The refusal of a command the vehicle does not fly in missions.
pub const UNSUPPORTED_COMMAND: &str = "command not supported in missions";

/// Why an uploaded item cannot be flown, as the MISSION_ACK type to answer with.
#[derive(Clone, Debug, PartialEq)]
pub struct ItemRefusal {
    pub seq: u16,
    pub result: MavMissionResult,
    pub why: std::borrow::Cow<'static, str>,
}

/// Position of an item's x, y, z in local NED, for the frames the vehicle flies.
fn item_position(
    m: &MISSION_ITEM_INT_DATA,
    home: Option<&GeoOrigin>,
) -> Result<Vector3<f64>, ItemRefusal> {
    let refuse = |result, why: &'static str| ItemRefusal {
        seq: m.seq,
        result,
        why: why.into(),
    };
    #[allow(deprecated)]
    match m.frame {
        MavFrame::MAV_FRAME_LOCAL_NED => Ok(Vector3::new(
            m.x as f64 * 1e-4,
            m.y as f64 * 1e-4,
            m.z as f64,
        )),
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
            let home = home.ok_or(refuse(
                MavMissionResult::MAV_MISSION_DENIED,
                "global frame but home is not known yet",
            ))?;
            Ok(home.to_ned(m.x as f64 * 1e-7, m.y as f64 * 1e-7, m.z as f64))
        }
        _ => Err(refuse(
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            "frame not supported (use LOCAL_NED or GLOBAL_RELATIVE_ALT)",
        )),
    }
}

/// Global frames give altitudes above home (the take-off point), local NED from its origin.
fn z_from_home(frame: MavFrame) -> bool {
    frame != MavFrame::MAV_FRAME_LOCAL_NED
}

/// Where a NAV_LOITER_TIME item holds. x = y = 0 means over the point where the item
/// starts (MAVLink's "0 = here"), at altitude z; x = y = z = 0 and `MAV_FRAME_MISSION`
/// mean in place.
fn loiter_at(
    m: &MISSION_ITEM_INT_DATA,
    home: Option<&GeoOrigin>,
) -> Result<Option<HoldAt>, ItemRefusal> {
    if m.frame == MavFrame::MAV_FRAME_MISSION || (m.x == 0 && m.y == 0 && m.z == 0.0) {
        return Ok(None);
    }
    if m.x == 0 && m.y == 0 {
        // Only the altitude: checks the frame, and needs no home.
        let down_m = item_position(m, Some(&GeoOrigin::ZERO))?.z;
        return Ok(Some(HoldAt {
            ne_m: None,
            down_m,
            z_from_home: z_from_home(m.frame),
        }));
    }
    let p = item_position(m, home)?;
    Ok(Some(HoldAt {
        ne_m: Some(p.xy()),
        down_m: p.z,
        z_from_home: z_from_home(m.frame),
    }))
}

/// One uploaded MISSION_ITEM_INT as a mission item. Take-off and land items ignore their
/// horizontal position (they act where the vehicle is); `MAV_FRAME_MISSION` is accepted
/// for them and for loiter-time items, which otherwise fly to their location first.
pub fn item_from_mavlink(
    m: &MISSION_ITEM_INT_DATA,
    home: Option<&GeoOrigin>,
) -> Result<MissionItem, ItemRefusal> {
    let refuse = |result, why: &'static str| ItemRefusal {
        seq: m.seq,
        result,
        why: why.into(),
    };
    let positional = m.frame != MavFrame::MAV_FRAME_MISSION;
    match m.command {
        MavCmd::MAV_CMD_NAV_TAKEOFF => {
            let alt = if positional {
                -item_position(m, home)?.z
            } else {
                m.z as f64
            };
            if !(alt.is_finite() && alt > 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM7,
                    "take-off altitude must be above 0",
                ));
            }
            Ok(MissionItem::Takeoff { alt_m: alt })
        }
        MavCmd::MAV_CMD_NAV_WAYPOINT => {
            if !positional {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                    "a waypoint needs a position frame",
                ));
            }
            let ned_m = item_position(m, home)?;
            let hold_s = if m.param1.is_finite() {
                m.param1.max(0.0) as f64
            } else {
                0.0
            };
            let acceptance_m = (m.param2.is_finite() && m.param2 > 0.0).then_some(m.param2 as f64);
            let yaw_rad = m.param4.is_finite().then(|| (m.param4 as f64).to_radians());
            Ok(MissionItem::Waypoint {
                ned_m,
                z_from_home: z_from_home(m.frame),
                yaw_rad,
                hold_s,
                acceptance_m,
            })
        }
        MavCmd::MAV_CMD_NAV_LOITER_TIME => {
            if !(m.param1.is_finite() && m.param1 >= 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    "loiter time must be 0 s or more",
                ));
            }
            Ok(MissionItem::Hold {
                duration_s: m.param1 as f64,
                at: loiter_at(m, home)?,
            })
        }
        // A location (x, y not 0 = "here") is flown to before the descent.
        MavCmd::MAV_CMD_NAV_LAND if positional && (m.x != 0 || m.y != 0) => {
            Ok(MissionItem::LandAt {
                ne_m: Some(item_position(m, home)?.xy()),
            })
        }
        MavCmd::MAV_CMD_NAV_LAND => Ok(MissionItem::Land),
        MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => Ok(MissionItem::LandAt { ne_m: None }),
        _ => Err(refuse(
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
            UNSUPPORTED_COMMAND,
        )),
    }
}

/// A whole uploaded list as a checked mission; the first refusal wins.
pub fn items_to_mission(
    items: &[MISSION_ITEM_INT_DATA],
    home: Option<&GeoOrigin>,
) -> Result<Mission, ItemRefusal> {
    let parsed = items
        .iter()
        .map(|m| item_from_mavlink(m, home))
        .collect::<Result<Vec<_>, _>>()?;
    Mission::new(parsed).map_err(|e| {
        let seq = match e {
            crate::mission::MissionError::BadItem { index, .. } => index as u16,
            _ => 0,
        };
        let result = match e {
            crate::mission::MissionError::TooLong { .. } => MavMissionResult::MAV_MISSION_NO_SPACE,
            _ => MavMissionResult::MAV_MISSION_INVALID,
        };
        let why = match e {
            crate::mission::MissionError::BadItem { why, .. } => why,
            other => other.to_string(),
        };
        ItemRefusal {
            seq,
            result,
            why: why.into(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(mode_request(px4::MAIN_ACRO, 0), None);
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
        assert_eq!(fltmode_request(8), Some(ModeRequest::Stabilized));
        assert_eq!(fltmode_request(2), Some(ModeRequest::Position));
        assert_eq!(fltmode_request(-1), None);
        assert_eq!(fltmode_request(0), None);
        assert_eq!(mode_by_name("Position"), Some(ModeRequest::Position));
        assert_eq!(mode_by_name("RTL"), Some(ModeRequest::Return));
        assert_eq!(mode_by_name("acro"), None);
    }

    #[test]
    fn params_are_bytewise_encoded() {
        let raw = encode_param(ParamKind::Int32, 1.0);
        assert_eq!(raw.to_bits(), 1);
        assert_eq!(decode_param(MavParamType::MAV_PARAM_TYPE_INT32, raw), 1.0);
        assert_eq!(
            decode_param(
                MavParamType::MAV_PARAM_TYPE_REAL32,
                encode_param(ParamKind::Real32, 0.25)
            ),
            0.25
        );
        assert_eq!(param_name(&param_id("ATT_LQR_R")), "ATT_LQR_R");
        assert_eq!(
            param_name(&param_id("SIXTEEN_CHARS_AB")),
            "SIXTEEN_CHARS_AB"
        );
    }

    #[test]
    fn mission_round_trips_through_mavlink() {
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 0.4 },
            MissionItem::Hold {
                duration_s: 2.0,
                at: None,
            },
            MissionItem::Waypoint {
                ned_m: Vector3::new(1.0, -2.0, -1.5),
                z_from_home: false,
                yaw_rad: Some(0.5),
                hold_s: 1.0,
                acceptance_m: Some(0.2),
            },
            MissionItem::Land,
        ])
        .unwrap();
        let items = mission_to_items(&m);
        let back = items_to_mission(&items, None).unwrap();
        let MissionItem::Waypoint { ned_m, yaw_rad, .. } = back.items()[2] else {
            panic!()
        };
        assert!((ned_m - Vector3::new(1.0, -2.0, -1.5)).norm() < 1e-6);
        assert!((yaw_rad.unwrap() - 0.5).abs() < 1e-6);
        assert_eq!(
            back.items()[0],
            MissionItem::Takeoff {
                alt_m: 0.4000000059604645
            }
        );
    }

    #[test]
    fn global_items_need_home_and_convert() {
        let home = GeoOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        let mut wp = item(
            0,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        );
        let (lat, lon, _) = home.to_global(&Vector3::new(10.0, 5.0, 0.0));
        wp.x = (lat * 1e7).round() as i32;
        wp.y = (lon * 1e7).round() as i32;
        wp.z = 3.0;
        assert_eq!(
            item_from_mavlink(&wp, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_DENIED
        );
        let MissionItem::Waypoint { ned_m, .. } = item_from_mavlink(&wp, Some(&home)).unwrap()
        else {
            panic!()
        };
        assert!(
            (ned_m - Vector3::new(10.0, 5.0, -3.0)).norm() < 0.02,
            "{ned_m}"
        );
    }

    #[test]
    fn land_with_a_location_and_rtl_convert() {
        let home = GeoOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        let mut land = item(
            0,
            MavCmd::MAV_CMD_NAV_LAND,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        );
        let (lat, lon, _) = home.to_global(&Vector3::new(-3.0, 4.0, 0.0));
        (land.x, land.y) = ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32);
        let MissionItem::LandAt { ne_m: Some(ne) } = item_from_mavlink(&land, Some(&home)).unwrap()
        else {
            panic!()
        };
        assert!(
            (ne - nalgebra::Vector2::new(-3.0, 4.0)).norm() < 0.02,
            "{ne}"
        );
        (land.x, land.y) = (0, 0);
        assert_eq!(item_from_mavlink(&land, Some(&home)), Ok(MissionItem::Land));
        let rtl = item(
            1,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            MavFrame::MAV_FRAME_MISSION,
        );
        assert_eq!(
            item_from_mavlink(&rtl, None),
            Ok(MissionItem::LandAt { ne_m: None })
        );
        let m = Mission::new(vec![
            MissionItem::LandAt { ne_m: None },
            MissionItem::LandAt {
                ne_m: Some(nalgebra::Vector2::new(1.5, -2.0)),
            },
        ])
        .unwrap();
        assert_eq!(items_to_mission(&mission_to_items(&m), None), Ok(m));
    }

    #[test]
    fn unflyable_items_are_refused_with_the_right_code() {
        let mut m = item(3, MavCmd::MAV_CMD_DO_SET_SERVO, MavFrame::MAV_FRAME_MISSION);
        assert_eq!(
            item_from_mavlink(&m, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_UNSUPPORTED
        );
        m.command = MavCmd::MAV_CMD_NAV_WAYPOINT;
        m.frame = MavFrame::MAV_FRAME_BODY_FRD;
        let e = item_from_mavlink(&m, None).unwrap_err();
        assert_eq!(
            (e.seq, e.result),
            (3, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME)
        );
        let mut t = item(
            0,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            MavFrame::MAV_FRAME_LOCAL_NED,
        );
        t.z = 1.0;
        assert_eq!(
            item_from_mavlink(&t, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_INVALID_PARAM7
        );
    }
}
