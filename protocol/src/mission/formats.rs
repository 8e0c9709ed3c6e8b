//! Mission files in the three formats users have: our TOML ([`super::file`]), QGroundControl
//! `.plan` JSON ([`super::plan`]) and `QGC WPL 110` text ([`super::wpl`]).
//!
//! A file is read into MAVLink items exactly as it states them (frame, command, params,
//! x/y/z), so an upload sends what the file says and a download writes what the vehicle
//! holds. [`check`] then refuses, before anything is sent, what the vehicle would refuse,
//! naming the line or JSON path and the reason. The format is chosen by content (a
//! `QGC WPL` first line, a JSON object) and, for writing, by the file's extension.

use super::file::MissionFileError;
use super::wire_mission::error_at;
// The items a file states, named here too, where the gcs and sim-bridge import them from.
pub use super::wire_mission::{
    f32_value, file_xy, is_global, is_local, item_from_numbers, Place, WireMission,
};
use super::{fence, Mission, MissionError};
use crate as protocol;
use crate::GeoOrigin;
use mavlink::dialects::common::{MavCmd, MavFrame, MISSION_ITEM_INT_DATA};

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
                fence: Vec::new(),
                rally: Vec::new(),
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
    if format != Format::Plan && !(wire.fence.is_empty() && wire.rally.is_empty()) {
        return Err(format!(
            "{} files hold no geofence or rally points: download to a .plan to keep them",
            format.name()
        ));
    }
    match format {
        Format::Wpl => Ok(super::wpl::write(&wire.items)),
        Format::Plan => {
            let home = home.or(wire.home.as_ref()).ok_or(
                "the vehicle's home is not known yet, and a .plan needs it (plannedHomePosition)",
            )?;
            Ok(super::plan::write_plan(
                &wire.items,
                &wire.fence,
                &wire.rally,
                home,
            ))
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
            let loiter = matches!(
                m.command,
                MavCmd::MAV_CMD_NAV_LOITER_TIME | MavCmd::MAV_CMD_NAV_LOITER_UNLIM
            );
            let here = loiter && m.x == 0 && m.y == 0;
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
    check_fence(wire, home, origin)?;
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

/// Refuses a fence or rally list the vehicle would refuse, naming the section and item.
fn check_fence(wire: &WireMission, home: &GeoOrigin, origin: &str) -> Result<(), MissionFileError> {
    let at = |section: &str, what: &str, r: protocol::ItemRefusal| {
        error_at(
            origin,
            Some(&Place::Path(section.into())),
            format!("{what} {}: {}", r.seq, r.why),
        )
    };
    fence::fence_from_items(&wire.fence, Some(home))
        .map_err(|r| at("geoFence", "fence item", r))?;
    fence::rally_from_items(&wire.rally, Some(home))
        .map_err(|r| at("rallyPoints", "rally point", r))?;
    Ok(())
}

/// The commands [`protocol::item_from_mavlink`] accepts, for messages.
pub const FLOWN_COMMANDS: &str = "NAV_WAYPOINT 16, NAV_LOITER_UNLIM 17, NAV_LOITER_TIME 19, \
NAV_RETURN_TO_LAUNCH 20, NAV_LAND 21, NAV_TAKEOFF 22, NAV_DELAY 93, CONDITION_YAW 115, \
DO_JUMP 177, DO_CHANGE_SPEED 178";

/// `NAV_WAYPOINT` for `MAV_CMD_NAV_WAYPOINT`.
pub fn command_name(c: MavCmd) -> String {
    let s = format!("{c:?}");
    s.strip_prefix("MAV_CMD_").unwrap_or(&s).to_string()
}

pub fn frame_name(f: MavFrame) -> String {
    format!("{f:?}")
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
    fn local_missions_globalize_to_the_same_points() {
        use crate::mission::{HoldAt, MissionItem};
        let home = GeoOrigin::PX4_SITL_HOME;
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
