//! A mission as the MAVLink items a file states (frame, command, params, x/y/z), where
//! each came from, and the numbers both file readers ([`super::plan`], [`super::wpl`])
//! convert. It sits below the readers and [`super::formats`], which picks one, so no
//! reader imports the module that calls it.

use super::file::MissionFileError;
use crate as protocol;
use crate::GeoOrigin;
use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
use num_traits::FromPrimitive;

/// Where an item sits in its file, for error messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Place {
    /// 1-based line.
    Line(usize),
    /// A JSON path such as `mission.items[2]`.
    Path(String),
}

/// A mission as MAVLink items, as a file states them or the vehicle returns them.
#[derive(Clone, Debug, PartialEq)]
pub struct WireMission {
    pub items: Vec<MISSION_ITEM_INT_DATA>,
    /// Where each item came from (same length as `items`; empty when not from a file).
    pub places: Vec<Place>,
    /// The file's planned home (a `.plan`'s `plannedHomePosition`, a WPL home row).
    pub home: Option<GeoOrigin>,
    /// Where the item list itself is, for "empty".
    pub list_place: Option<Place>,
    /// The geofence's items (mission_type FENCE), as stated; only a `.plan` holds them.
    pub fence: Vec<MISSION_ITEM_INT_DATA>,
    /// The rally points (mission_type RALLY), as stated; only a `.plan` holds them.
    pub rally: Vec<MISSION_ITEM_INT_DATA>,
}

impl WireMission {
    /// Items without a file behind them (a download, a converted TOML mission).
    pub fn from_items(items: Vec<MISSION_ITEM_INT_DATA>, home: Option<GeoOrigin>) -> Self {
        WireMission {
            items,
            places: Vec::new(),
            home,
            list_place: None,
            fence: Vec::new(),
            rally: Vec::new(),
        }
    }
}

/// A file error at `place`.
pub(crate) fn error_at(origin: &str, place: Option<&Place>, message: String) -> MissionFileError {
    match place {
        Some(Place::Line(line)) => MissionFileError {
            origin: origin.to_string(),
            line: *line,
            path: String::new(),
            message,
        },
        Some(Place::Path(p)) => MissionFileError {
            origin: origin.to_string(),
            line: 0,
            path: p.clone(),
            message,
        },
        None => MissionFileError {
            origin: origin.to_string(),
            line: 0,
            path: String::new(),
            message,
        },
    }
}

/// Frames whose x, y are latitude and longitude (degrees, ×1e7 in MISSION_ITEM_INT).
#[allow(deprecated)]
pub fn is_global(frame: MavFrame) -> bool {
    use MavFrame::*;
    matches!(
        frame,
        MAV_FRAME_GLOBAL
            | MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MAV_FRAME_GLOBAL_INT
            | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// Frames whose x, y are metres (×1e4 in MISSION_ITEM_INT).
#[allow(deprecated)]
pub fn is_local(frame: MavFrame) -> bool {
    use MavFrame::*;
    matches!(
        frame,
        MAV_FRAME_LOCAL_NED
            | MAV_FRAME_LOCAL_ENU
            | MAV_FRAME_LOCAL_OFFSET_NED
            | MAV_FRAME_BODY_NED
            | MAV_FRAME_BODY_OFFSET_NED
            | MAV_FRAME_BODY_FRD
            | MAV_FRAME_LOCAL_FRD
            | MAV_FRAME_LOCAL_FLU
    )
}

/// One item from a file's numbers: `params` are param1–4, then x/lat, y/lon, z/alt as a
/// file writes them (degrees for global frames, metres for local ones). Errors are the
/// reason alone; the caller adds the place.
pub fn item_from_numbers(
    seq: u16,
    frame: f64,
    command: f64,
    params: [f64; 7],
    autocontinue: bool,
    current: bool,
) -> Result<MISSION_ITEM_INT_DATA, String> {
    let frame = as_u32(frame)
        .and_then(MavFrame::from_u32)
        .ok_or_else(|| format!("unknown frame {frame}"))?;
    let command = as_u32(command)
        .and_then(MavCmd::from_u32)
        .ok_or_else(|| format!("unknown command {command}"))?;
    let [p1, p2, p3, p4, x, y, z] = params;
    let (x, y) = if is_global(frame) {
        for (v, name, lim) in [(x, "latitude", 90.0), (y, "longitude", 180.0)] {
            if !v.is_finite() {
                return Err(format!("{name} is missing (not a number)"));
            }
            if v.abs() > lim {
                return Err(format!(
                    "coordinate out of range: {name} {v} is outside [-{lim}, {lim}] degrees"
                ));
            }
        }
        ((x * 1e7).round() as i32, (y * 1e7).round() as i32)
    } else {
        let scale = if is_local(frame) { 1e4 } else { 1.0 };
        let to_int = |v: f64, name: &str| -> Result<i32, String> {
            let s = if v.is_finite() { v * scale } else { 0.0 };
            if s.abs() > i32::MAX as f64 {
                return Err(format!("coordinate out of range: {name} {v}"));
            }
            Ok(s.round() as i32)
        };
        (to_int(x, "x")?, to_int(y, "y")?)
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: p1 as f32,
        param2: p2 as f32,
        param3: p3 as f32,
        param4: p4 as f32,
        x,
        y,
        z: z as f32,
        seq,
        command,
        target_system: protocol::VEHICLE_SYSTEM_ID,
        target_component: protocol::VEHICLE_COMPONENT_ID,
        frame,
        current: current as u8,
        autocontinue: autocontinue as u8,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn as_u32(v: f64) -> Option<u32> {
    (v.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&v)).then_some(v as u32)
}

/// x, y as a file writes them: degrees for global frames, metres for local ones.
pub fn file_xy(m: &MISSION_ITEM_INT_DATA) -> (f64, f64) {
    if is_global(m.frame) {
        (m.x as f64 / 1e7, m.y as f64 / 1e7)
    } else if is_local(m.frame) {
        (m.x as f64 / 1e4, m.y as f64 / 1e4)
    } else {
        (m.x as f64, m.y as f64)
    }
}

/// The shortest decimal that reads back as the same f32 (`0.4`, not `0.4000000059604645`).
pub fn f32_value(v: f32) -> f64 {
    let short: f64 = v.to_string().parse().unwrap_or(v as f64);
    if short as f32 == v || v.is_nan() {
        short
    } else {
        v as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_convert_exactly() {
        let m = item_from_numbers(
            3,
            3.0,
            16.0,
            [0.0, 0.25, 0.0, f64::NAN, 47.397742, 8.5455939, 1.2],
            true,
            false,
        )
        .unwrap();
        assert_eq!(
            (m.x, m.y, m.frame),
            (473977420, 85455939, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
        );
        assert!(m.param4.is_nan());
        assert_eq!(file_xy(&m), (47.397742, 8.5455939));
        assert_eq!(f32_value(m.z), 1.2);
        assert_eq!(f32_value(0.1f32), 0.1);
        let local = item_from_numbers(
            0,
            1.0,
            16.0,
            [0.0, 0.0, 0.0, 0.0, 1.5, -2.25, -1.0],
            true,
            false,
        )
        .unwrap();
        assert_eq!((local.x, local.y), (15000, -22500));
        assert_eq!(file_xy(&local), (1.5, -2.25));
        let e = item_from_numbers(
            0,
            3.0,
            16.0,
            [0.0, 0.0, 0.0, 0.0, 95.0, 8.0, 1.0],
            true,
            false,
        );
        assert!(e.unwrap_err().contains("latitude 95 is outside"));
        let e = item_from_numbers(0, 3.0, 99999.0, [0.0; 7], true, false);
        assert_eq!(e.unwrap_err(), "unknown command 99999");
        let e = item_from_numbers(0, 77.0, 16.0, [0.0; 7], true, false);
        assert_eq!(e.unwrap_err(), "unknown frame 77");
    }
}
