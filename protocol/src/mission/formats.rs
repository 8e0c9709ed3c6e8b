//! Mission files in the three formats users have: our TOML ([`super::file`]), QGroundControl
//! `.plan` JSON ([`super::plan`]) and `QGC WPL 110` text ([`super::wpl`]).
//!
//! A file is read into MAVLink items exactly as it states them (frame, command, params,
//! x/y/z), so an upload sends what the file says and a download writes what the vehicle
//! holds. [`check`] then refuses, before anything is sent, what the vehicle would refuse,
//! naming the line or JSON path and the reason. The format is chosen by content (a
//! `QGC WPL` first line, a JSON object) and, for writing, by the file's extension.

use super::file::MissionFileError;
use super::{Mission, MissionError};
use crate as protocol;
use crate::GeoOrigin;
use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
use num_traits::FromPrimitive;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Toml,
    /// QGroundControl's JSON plan (`fileType` "Plan", mission version 2).
    Plan,
    /// `QGC WPL 110`: MAVProxy, Mission Planner and pymavlink's `mavwp`.
    Wpl,
}

impl Format {
    /// The format a file name asks for: `.toml`, `.plan`, `.waypoints` or `.txt`.
    pub fn from_path(path: &std::path::Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "toml" => Some(Format::Toml),
            "plan" => Some(Format::Plan),
            "waypoints" | "txt" => Some(Format::Wpl),
            _ => None,
        }
    }

    /// The format of a file's text: WPL by its first line, a plan by its `{`, else TOML.
    pub fn detect(text: &str) -> Format {
        let first = text.lines().map(str::trim).find(|l| !l.is_empty());
        match first {
            Some(l) if l.starts_with("QGC WPL") => Format::Wpl,
            Some(l) if l.starts_with('{') => Format::Plan,
            _ => Format::Toml,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Format::Toml => "TOML",
            Format::Plan => "QGC plan",
            Format::Wpl => "QGC WPL 110",
        }
    }
}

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
}

impl WireMission {
    /// Items without a file behind them (a download, a converted TOML mission).
    pub fn from_items(items: Vec<MISSION_ITEM_INT_DATA>, home: Option<GeoOrigin>) -> Self {
        WireMission {
            items,
            places: Vec::new(),
            home,
            list_place: None,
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

/// Reads a mission file in any of the three formats, chosen by its content.
pub fn parse(text: &str, origin: &str) -> Result<(WireMission, Format), MissionFileError> {
    let format = Format::detect(text);
    let wire = match format {
        Format::Wpl => super::wpl::parse(text, origin)?,
        Format::Plan => super::plan::parse(text, origin)?,
        Format::Toml => {
            let m = super::file::parse(text, origin)?;
            let places = (0..m.len())
                .map(|i| Place::Line(super::file::item_line(text, i)))
                .collect();
            WireMission {
                items: protocol::mission_to_items(&m),
                places,
                home: None,
                list_place: None,
            }
        }
    };
    Ok((wire, format))
}

/// Writes `wire` in `format`. `home` is the vehicle's home: a `.plan` needs it for its
/// `plannedHomePosition`, and TOML (local NED only) for global-frame items.
pub fn write(
    format: Format,
    wire: &WireMission,
    home: Option<&GeoOrigin>,
) -> Result<String, String> {
    match format {
        Format::Wpl => Ok(super::wpl::write(&wire.items)),
        Format::Plan => {
            let home = home.or(wire.home.as_ref()).ok_or(
                "the vehicle's home is not known yet, and a .plan needs it (plannedHomePosition)",
            )?;
            Ok(super::plan::write(&wire.items, home))
        }
        Format::Toml => {
            let m = protocol::items_to_mission(&wire.items, home).map_err(|r| {
                format!(
                    "item {}: {} (TOML holds only what the vehicle flies, in local NED)",
                    r.seq, r.why
                )
            })?;
            Ok(super::file::to_toml(&m))
        }
    }
}

/// `items` with their LOCAL_NED positions in MAV_FRAME_GLOBAL_RELATIVE_ALT (degrees ×1e7,
/// altitude above home), as QGroundControl and MAVProxy plan them. A take-off gets home's
/// position so a map shows it there; a loiter "here" (x = y = 0) stays here. Heights from
/// the local origin become heights above home: the same for a take-off at the origin.
pub fn globalize(items: &[MISSION_ITEM_INT_DATA], home: &GeoOrigin) -> Vec<MISSION_ITEM_INT_DATA> {
    items
        .iter()
        .map(|m| {
            let mut g = m.clone();
            if m.frame != MavFrame::MAV_FRAME_LOCAL_NED {
                return g;
            }
            #[allow(deprecated)]
            let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
            g.frame = frame;
            g.z = -m.z;
            let here = m.command == MavCmd::MAV_CMD_NAV_LOITER_TIME && m.x == 0 && m.y == 0;
            if !here {
                let ned = nalgebra::Vector3::new(m.x as f64 * 1e-4, m.y as f64 * 1e-4, 0.0);
                let (lat, lon, _) = home.to_global(&ned);
                g.x = (lat * 1e7).round() as i32;
                g.y = (lon * 1e7).round() as i32;
            }
            g
        })
        .collect()
}

/// Origin for checking global items when neither the vehicle's nor the file's home is
/// known: the first global item's position (relative altitudes need no home altitude).
fn stand_in_home(items: &[MISSION_ITEM_INT_DATA]) -> GeoOrigin {
    items
        .iter()
        .find(|m| is_global(m.frame) && (m.x != 0 || m.y != 0))
        .map_or(GeoOrigin::ZERO, |m| GeoOrigin {
            lat_deg: m.x as f64 * 1e-7,
            lon_deg: m.y as f64 * 1e-7,
            alt_m: 0.0,
        })
}

/// What the vehicle would make of `wire`, refusing it as the vehicle would, with the file
/// place and reason. `home` is the vehicle's home when known; otherwise the file's, else
/// the first global item stands in (distances from home are then checked once connected).
pub fn check(
    wire: &WireMission,
    home: Option<&GeoOrigin>,
    origin: &str,
) -> Result<Mission, MissionFileError> {
    let stand_in;
    let home = match home.or(wire.home.as_ref()) {
        Some(h) => h,
        None => {
            stand_in = stand_in_home(&wire.items);
            &stand_in
        }
    };
    let place = |i: usize| wire.places.get(i);
    let mut items = Vec::with_capacity(wire.items.len());
    for (i, m) in wire.items.iter().enumerate() {
        let item = protocol::item_from_mavlink(m, Some(home)).map_err(|r| {
            let what = command_name(m.command);
            let why = if r.why == protocol::UNSUPPORTED_COMMAND {
                format!(
                    "{what} ({}) is not a command this vehicle flies; it flies {}",
                    m.command as u32, FLOWN_COMMANDS
                )
            } else if r.result
                == mavlink::dialects::common::MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
            {
                format!(
                    "{what} in {} ({}): {}",
                    frame_name(m.frame),
                    m.frame as u32,
                    r.why
                )
            } else {
                format!("{what}: {}", r.why)
            };
            error_at(origin, place(i), format!("item {i}: {why}"))
        })?;
        items.push(item);
    }
    Mission::new(items).map_err(|e| match e {
        MissionError::BadItem { index, why } => {
            error_at(origin, place(index), format!("item {index}: {why}"))
        }
        MissionError::Empty => error_at(
            origin,
            wire.list_place.as_ref(),
            "the mission is empty: no items to fly".into(),
        ),
        other => error_at(origin, None, other.to_string()),
    })
}

/// The commands [`protocol::item_from_mavlink`] accepts, for messages.
pub const FLOWN_COMMANDS: &str =
    "NAV_WAYPOINT 16, NAV_LOITER_TIME 19, NAV_RETURN_TO_LAUNCH 20, NAV_LAND 21, NAV_TAKEOFF 22";

/// `NAV_WAYPOINT` for `MAV_CMD_NAV_WAYPOINT`.
pub fn command_name(c: MavCmd) -> String {
    let s = format!("{c:?}");
    s.strip_prefix("MAV_CMD_").unwrap_or(&s).to_string()
}

pub fn frame_name(f: MavFrame) -> String {
    format!("{f:?}")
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
    fn formats_by_content_and_extension() {
        assert_eq!(Format::detect("\n QGC WPL 110\n0\t0"), Format::Wpl);
        assert_eq!(Format::detect("{\"fileType\": \"Plan\"}"), Format::Plan);
        assert_eq!(Format::detect("[[items]]\nkind = \"land\"\n"), Format::Toml);
        let p = |s: &str| Format::from_path(std::path::Path::new(s));
        assert_eq!(p("a/x.PLAN"), Some(Format::Plan));
        assert_eq!(p("x.waypoints"), Some(Format::Wpl));
        assert_eq!(p("x.txt"), Some(Format::Wpl));
        assert_eq!(p("x.toml"), Some(Format::Toml));
        assert_eq!(p("x.json"), None);
    }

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

    #[test]
    fn local_missions_globalize_to_the_same_points() {
        use crate::mission::{HoldAt, MissionItem};
        let home = GeoOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        };
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Waypoint {
                ned_m: nalgebra::Vector3::new(3.0, -2.0, -1.5),
                z_from_home: false,
                yaw_rad: None,
                hold_s: 0.0,
                acceptance_m: None,
            },
            MissionItem::Hold {
                duration_s: 2.0,
                at: Some(HoldAt {
                    ne_m: None,
                    down_m: -1.2,
                    z_from_home: false,
                }),
            },
            MissionItem::Land,
        ])
        .unwrap();
        let g = globalize(&protocol::mission_to_items(&m), &home);
        assert!(g[..3].iter().all(|i| is_global(i.frame)));
        assert_eq!((g[2].x, g[2].y, g[2].z), (0, 0, 1.2));
        let back = check(&WireMission::from_items(g, None), Some(&home), "g").unwrap();
        let MissionItem::Waypoint { ned_m, .. } = back.items()[1] else {
            panic!()
        };
        // 1e-7 degrees of latitude is 1.1 cm.
        assert!(
            (ned_m - nalgebra::Vector3::new(3.0, -2.0, -1.5)).norm() < 0.01,
            "{ned_m}"
        );
        // z travels as f32.
        let MissionItem::Hold { at: Some(at), .. } = back.items()[2] else {
            panic!()
        };
        assert_eq!((at.ne_m, at.down_m), (None, -1.2f32 as f64));
        assert_eq!(back.items()[0], MissionItem::Takeoff { alt_m: 1.0 });
    }
}
