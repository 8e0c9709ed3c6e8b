//! Mission items to and from MISSION_ITEM_INT, and why an uploaded item is refused.

use super::{HoldAt, Mission, MissionError, MissionItem, SpeedChange, YawDirection};
use crate::frame::{self, FrameError, FrameKind};
use crate::geo::GeoOrigin;
use crate::ids::{VEHICLE_COMPONENT_ID, VEHICLE_SYSTEM_ID};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MISSION_ITEM_INT_DATA,
};
use nalgebra::Vector3;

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
            let mission_frame = MavFrame::MAV_FRAME_MISSION;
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
                MissionItem::ChangeSpeed { speed_type, speed } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_DO_CHANGE_SPEED, mission_frame);
                    m.param1 = f32::from(speed_type);
                    m.param2 = speed.to_param() as f32;
                    // No throttle change, absolute speed (as MAVSDK writes it).
                    m.param3 = -1.0;
                    m.z = f32::NAN;
                    m
                }
                MissionItem::Delay { delay_s } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_DELAY, mission_frame);
                    m.param1 = delay_s as f32;
                    (m.param2, m.param3, m.param4) = (-1.0, -1.0, -1.0);
                    m
                }
                MissionItem::LoiterUnlimited { at } => {
                    let frame = if at.is_some() { local } else { mission_frame };
                    let mut m = item(seq, MavCmd::MAV_CMD_NAV_LOITER_UNLIM, frame);
                    m.param4 = f32::NAN;
                    if let Some(at) = at {
                        if let Some(ne) = at.ne_m {
                            m.x = (ne.x * 1e4).round() as i32;
                            m.y = (ne.y * 1e4).round() as i32;
                        }
                        m.z = at.down_m as f32;
                    }
                    m
                }
                MissionItem::Yaw {
                    angle_rad,
                    rate_rad_s,
                    direction,
                    relative,
                } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_CONDITION_YAW, mission_frame);
                    m.param1 = angle_rad.to_degrees() as f32;
                    m.param2 = rate_rad_s.map_or(0.0, |r| r.to_degrees() as f32);
                    m.param3 = direction.to_param() as f32;
                    m.param4 = f32::from(u8::from(relative));
                    m
                }
                MissionItem::Jump { target, repeat } => {
                    let mut m = item(seq, MavCmd::MAV_CMD_DO_JUMP, mission_frame);
                    m.param1 = target as f32;
                    m.param2 = f32::from(repeat);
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

/// The frames missions fly. An item is flown later, from wherever the vehicle then is, so
/// frames measured from the vehicle mean nothing at upload; MSL altitudes stay refused as
/// before (the `.waypoints` reader relies on it for ArduPilot's home row).
const MISSION_FRAMES: &str = "missions use LOCAL_NED or GLOBAL_RELATIVE_ALT";

/// Position of an item's x, y, z in local NED, through the one frame conversion
/// ([`crate::frame`]); above-home heights are from the origin, resolved in flight.
fn item_position(
    m: &MISSION_ITEM_INT_DATA,
    home: Option<&GeoOrigin>,
) -> Result<Vector3<f64>, ItemRefusal> {
    let refuse = |result, why: String| ItemRefusal {
        seq: m.seq,
        result,
        why: why.into(),
    };
    let unsupported = |why: String| {
        refuse(
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            format!("frame not supported: {why}"),
        )
    };
    let kind = FrameKind::of(m.frame).map_err(|e| unsupported(e.to_string()))?;
    if !is_mission_frame(m.frame) {
        return Err(unsupported(format!("{:?}: {MISSION_FRAMES}", m.frame)));
    }
    let (x, y) = kind.int_xy(m.x, m.y);
    frame::to_local_ned(
        m.frame,
        x,
        y,
        m.z as f64,
        &frame::Reference::fixed(home.copied()),
    )
    .map_err(|e| match e {
        FrameError::NoHome(_) => refuse(
            MavMissionResult::MAV_MISSION_DENIED,
            "global frame but home is not known yet".into(),
        ),
        other => unsupported(other.to_string()),
    })
}

/// LOCAL_NED and GLOBAL_RELATIVE_ALT(_INT); BODY_NED converts as LOCAL_NED but is not
/// a name planners use, so it stays refused as before.
#[allow(deprecated)]
fn is_mission_frame(frame: MavFrame) -> bool {
    matches!(
        frame,
        MavFrame::MAV_FRAME_LOCAL_NED
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    )
}

/// Global frames give altitudes above home (the take-off point), local NED from its origin.
fn z_from_home(frame: MavFrame) -> bool {
    FrameKind::of(frame) == Ok(FrameKind::GlobalAboveHome)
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
        MavCmd::MAV_CMD_DO_CHANGE_SPEED => {
            if !m.param2.is_finite() {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                    "speed is NaN (-1 is no change, -2 the default)",
                ));
            }
            let speed_type = if m.param1.is_finite() && (0.0..=3.0).contains(&m.param1) {
                m.param1 as u8
            } else {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    "speed type must be 0 (air), 1 (ground), 2 (climb) or 3 (descent)",
                ));
            };
            let speed = SpeedChange::from_param(m.param2 as f64);
            if matches!(speed, SpeedChange::Set(v) if !(v > 0.0 && v <= super::MAX_SPEED_M_S)) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                    "speed must be in (0, 10] m/s, or -1 (no change) or -2 (default)",
                ));
            }
            Ok(MissionItem::ChangeSpeed { speed_type, speed })
        }
        MavCmd::MAV_CMD_NAV_DELAY => {
            // param2..4 are a time of day (hour, minute, second), -1 when unused.
            let time_of_day = [m.param2, m.param3, m.param4]
                .iter()
                .any(|v| v.is_finite() && *v >= 0.0);
            if time_of_day || !(m.param1.is_finite() && m.param1 >= 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    "delay must be param1 seconds (a time of day in param2..4 is not supported)",
                ));
            }
            Ok(MissionItem::Delay {
                delay_s: m.param1 as f64,
            })
        }
        MavCmd::MAV_CMD_NAV_LOITER_UNLIM => Ok(MissionItem::LoiterUnlimited {
            at: loiter_at(m, home)?,
        }),
        MavCmd::MAV_CMD_CONDITION_YAW => {
            if !(m.param1.is_finite() && m.param1.abs() <= 360.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    "yaw angle must be within 360 deg",
                ));
            }
            // NaN or 0 is the default rate; a negative one means nothing.
            let rate = (m.param2.is_finite() && m.param2 != 0.0).then_some(m.param2 as f64);
            if rate.is_some_and(|r| r < 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                    "yaw rate must be 0 (default) or positive",
                ));
            }
            let direction = if m.param3.is_finite() {
                YawDirection::from_param(m.param3 as f64)
            } else {
                Some(YawDirection::Shortest)
            };
            let Some(direction) = direction else {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM3,
                    "yaw direction must be -1, 0 or 1",
                ));
            };
            Ok(MissionItem::Yaw {
                angle_rad: (m.param1 as f64).to_radians(),
                rate_rad_s: rate.map(f64::to_radians),
                direction,
                relative: m.param4 == 1.0,
            })
        }
        MavCmd::MAV_CMD_DO_JUMP => {
            if !(m.param1.is_finite() && m.param1 >= 0.0 && m.param1.fract() == 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                    "jump target must be an item number",
                ));
            }
            if !(m.param2.is_finite() && m.param2 >= 0.0 && m.param2.fract() == 0.0) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                    "jump repeat count must be 0 or more (-1, forever, is not supported)",
                ));
            }
            if m.param2 > f32::from(super::MAX_JUMP_REPEAT) {
                return Err(refuse(
                    MavMissionResult::MAV_MISSION_INVALID_PARAM2,
                    "jump repeat count must be at most 1000",
                ));
            }
            Ok(MissionItem::Jump {
                target: m.param1 as usize,
                repeat: m.param2 as u16,
            })
        }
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
            MissionError::BadItem { index, .. } => index as u16,
            _ => 0,
        };
        let result = match e {
            MissionError::TooLong { .. } => MavMissionResult::MAV_MISSION_NO_SPACE,
            _ => MavMissionResult::MAV_MISSION_INVALID,
        };
        let why = match e {
            MissionError::BadItem { why, .. } => why,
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
        let home = GeoOrigin::PX4_SITL_HOME;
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
        let home = GeoOrigin::PX4_SITL_HOME;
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
    #[allow(deprecated)]
    fn refused_frames_name_the_item_and_the_frame() {
        let home = GeoOrigin::PX4_SITL_HOME;
        for (frame, why) in [
            (
                MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                "frame not supported: MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: no terrain source",
            ),
            (
                MavFrame::MAV_FRAME_GLOBAL,
                "frame not supported: MAV_FRAME_GLOBAL: missions use LOCAL_NED or GLOBAL_RELATIVE_ALT",
            ),
            (
                MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
                "frame not supported: MAV_FRAME_LOCAL_OFFSET_NED: missions use LOCAL_NED or GLOBAL_RELATIVE_ALT",
            ),
            (
                MavFrame::MAV_FRAME_LOCAL_ENU,
                "frame not supported: MAV_FRAME_LOCAL_ENU: frame not supported",
            ),
        ] {
            let mut wp = item(4, MavCmd::MAV_CMD_NAV_WAYPOINT, frame);
            (wp.x, wp.y, wp.z) = (473_977_420, 85_455_940, 3.0);
            let e = item_from_mavlink(&wp, Some(&home)).unwrap_err();
            assert_eq!(
                (e.seq, e.result, e.why.as_ref()),
                (4, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME, why)
            );
        }
        // Above home, through the same conversion: z = 3 is 3 m up.
        let mut wp = item(
            0,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        );
        (wp.x, wp.y, wp.z) = (473_977_420, 85_455_940, 3.0);
        let MissionItem::Waypoint {
            ned_m, z_from_home, ..
        } = item_from_mavlink(&wp, Some(&home)).unwrap()
        else {
            panic!()
        };
        assert!(z_from_home && (ned_m - Vector3::new(0.0, 0.0, -3.0)).norm() < 1e-6);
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

    #[test]
    fn mavsdk_speed_delay_and_rtl_items_convert() {
        // As MAVSDK's Mission plugin writes them (mission_impl.cpp).
        let mut speed = item(
            1,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavFrame::MAV_FRAME_MISSION,
        );
        (speed.param1, speed.param2, speed.param3, speed.z) = (1.0, 2.5, -1.0, f32::NAN);
        assert_eq!(
            item_from_mavlink(&speed, None),
            Ok(MissionItem::ChangeSpeed {
                speed_type: 1,
                speed: SpeedChange::Set(2.5)
            })
        );
        let mut delay = item(2, MavCmd::MAV_CMD_NAV_DELAY, MavFrame::MAV_FRAME_MISSION);
        (delay.param1, delay.param2, delay.param3, delay.param4) = (3.0, -1.0, -1.0, -1.0);
        assert_eq!(
            item_from_mavlink(&delay, None),
            Ok(MissionItem::Delay { delay_s: 3.0 })
        );
        // A time of day is refused by name.
        delay.param2 = 14.0;
        let e = item_from_mavlink(&delay, None).unwrap_err();
        assert_eq!(
            (e.seq, e.result, e.why.as_ref()),
            (
                2,
                MavMissionResult::MAV_MISSION_INVALID_PARAM1,
                "delay must be param1 seconds (a time of day in param2..4 is not supported)"
            )
        );
        // -1 (no change) and -2 (default) are kept apart; 20 m/s is refused.
        speed.param2 = -1.0;
        assert!(matches!(
            item_from_mavlink(&speed, None),
            Ok(MissionItem::ChangeSpeed {
                speed: SpeedChange::Keep,
                ..
            })
        ));
        speed.param2 = 20.0;
        assert_eq!(
            item_from_mavlink(&speed, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_INVALID_PARAM2
        );
        speed.param1 = 7.0;
        assert_eq!(
            item_from_mavlink(&speed, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_INVALID_PARAM1
        );
    }

    #[test]
    fn yaw_jump_and_loiter_items_convert_and_round_trip() {
        let mut jump = item(0, MavCmd::MAV_CMD_DO_JUMP, MavFrame::MAV_FRAME_MISSION);
        (jump.param1, jump.param2) = (0.0, -1.0);
        let e = item_from_mavlink(&jump, None).unwrap_err();
        assert_eq!(
            e.why,
            "jump repeat count must be 0 or more (-1, forever, is not supported)"
        );
        let mut yaw = item(
            0,
            MavCmd::MAV_CMD_CONDITION_YAW,
            MavFrame::MAV_FRAME_MISSION,
        );
        (yaw.param1, yaw.param2, yaw.param3, yaw.param4) = (90.0, 0.0, 1.0, 1.0);
        assert_eq!(
            item_from_mavlink(&yaw, None),
            Ok(MissionItem::Yaw {
                angle_rad: 90f64.to_radians(),
                rate_rad_s: None,
                direction: YawDirection::Clockwise,
                relative: true,
            })
        );
        yaw.param3 = 2.0;
        assert_eq!(
            item_from_mavlink(&yaw, None).unwrap_err().result,
            MavMissionResult::MAV_MISSION_INVALID_PARAM3
        );
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::ChangeSpeed {
                speed_type: 2,
                speed: SpeedChange::Default,
            },
            MissionItem::Yaw {
                angle_rad: -0.5,
                rate_rad_s: Some(0.25),
                direction: YawDirection::CounterClockwise,
                relative: false,
            },
            MissionItem::Delay { delay_s: 1.5 },
            MissionItem::LoiterUnlimited { at: None },
            MissionItem::LoiterUnlimited {
                at: Some(HoldAt {
                    ne_m: Some(nalgebra::Vector2::new(1.0, 2.0)),
                    down_m: -1.5,
                    z_from_home: false,
                }),
            },
            MissionItem::Jump {
                target: 2,
                repeat: 3,
            },
        ])
        .unwrap();
        let back = items_to_mission(&mission_to_items(&m), None).unwrap();
        for (a, b) in m.items().iter().zip(back.items()) {
            match (a, b) {
                (
                    MissionItem::Yaw {
                        angle_rad: x,
                        rate_rad_s: Some(r),
                        ..
                    },
                    MissionItem::Yaw {
                        angle_rad: y,
                        rate_rad_s: Some(s),
                        ..
                    },
                ) => assert!((x - y).abs() < 1e-6 && (r - s).abs() < 1e-6),
                _ => assert_eq!(a, b),
            }
        }
        // A jump past the end is refused naming the item.
        let mut items = mission_to_items(&m);
        items[6].param1 = 7.0;
        let e = items_to_mission(&items, None).unwrap_err();
        assert_eq!(
            (e.seq, e.why.as_ref()),
            (6, "jump target 7 is past the last item (6)")
        );
    }

    #[test]
    fn yaw_turns_go_the_way_they_are_told() {
        use super::super::yaw_turn;
        use YawDirection::*;
        let d = f64::to_radians;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(
            yaw_turn(d(170.0), d(-170.0), Shortest, false),
            d(20.0)
        ));
        assert!(close(
            yaw_turn(d(170.0), d(-170.0), CounterClockwise, false),
            d(-340.0)
        ));
        assert!(close(
            yaw_turn(d(10.0), d(350.0), Clockwise, false),
            d(340.0)
        ));
        assert!(close(yaw_turn(d(10.0), d(10.0), Clockwise, false), 0.0));
        assert!(close(
            yaw_turn(d(10.0), d(30.0), CounterClockwise, true),
            d(-30.0)
        ));
        assert!(close(yaw_turn(d(10.0), d(-30.0), Shortest, true), d(-30.0)));
    }
}
