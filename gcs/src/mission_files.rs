//! Mission files for the command line and the TUI, in any of the three formats (TOML,
//! QGroundControl `.plan`, `QGC WPL 110`): read by content, written by extension. Pure:
//! text in, text out; the callers read and write the files.

use link_protocol::mission::file::MissionFileError;
use link_protocol::mission::formats::{self, Format, WireMission};
use link_protocol::mission::Mission;
use link_protocol::{mission_to_items, GeoOrigin};
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;
use std::path::Path;

/// A read and checked mission file.
#[derive(Clone, Debug)]
pub struct Loaded {
    /// The items exactly as the file states them: what an upload sends.
    pub wire: WireMission,
    pub format: Format,
    /// What the vehicle will fly, as checked against `home`.
    pub mission: Mission,
}

/// Reads a mission file's `text` and refuses what the vehicle would refuse, naming the
/// line or JSON path. `home` is the vehicle's home when known (global items are checked
/// against it; else against the file's own home or first global point).
pub fn load(
    text: &str,
    origin: &str,
    home: Option<&GeoOrigin>,
) -> Result<Loaded, MissionFileError> {
    let (wire, format) = formats::parse(text, origin)?;
    let mission = formats::check(&wire, home, origin)?;
    Ok(Loaded {
        wire,
        format,
        mission,
    })
}

/// What the vehicle will fly from a file's `text` (for the TUI's editor, in local NED).
pub fn read(
    text: &str,
    origin: &str,
    home: Option<&GeoOrigin>,
) -> Result<Mission, MissionFileError> {
    load(text, origin, home).map(|l| l.mission)
}

/// The format `path`'s extension names, or a message listing the ones known.
pub fn format_for(path: &Path) -> Result<Format, String> {
    Format::from_path(path).ok_or_else(|| {
        format!(
            "{}: name the format by the extension: .toml, .plan, .waypoints or .txt (QGC WPL 110)",
            path.display()
        )
    })
}

/// The vehicle's mission, geofence and rally items, exactly as downloaded, in the format
/// `path` names (only a `.plan` holds the last two).
pub fn download_text(
    path: &Path,
    items: Vec<MISSION_ITEM_INT_DATA>,
    fence: Vec<MISSION_ITEM_INT_DATA>,
    rally: Vec<MISSION_ITEM_INT_DATA>,
    home: Option<&GeoOrigin>,
) -> Result<String, String> {
    let format = format_for(path)?;
    let mut wire = WireMission::from_items(items, None);
    (wire.fence, wire.rally) = (fence, rally);
    formats::write(format, &wire, home)
}

/// A mission edited in local NED (the TUI's), in the format `path` names. `.plan` and
/// WPL files get global relative-altitude frames when home is known, as QGC and MAVProxy
/// plan them; a `.plan` needs home.
pub fn mission_text(
    path: &Path,
    mission: &Mission,
    home: Option<&GeoOrigin>,
) -> Result<String, String> {
    let format = format_for(path)?;
    let items = mission_to_items(mission);
    let items = match (format, home) {
        (Format::Plan | Format::Wpl, Some(h)) => formats::globalize(&items, h),
        _ => items,
    };
    formats::write(format, &WireMission::from_items(items, None), home)
}

/// Metres between the file's planned home and the vehicle's, when both are known.
pub fn home_offset_m(file: Option<&GeoOrigin>, vehicle: Option<&GeoOrigin>) -> Option<f64> {
    let (f, v) = (file?, vehicle?);
    Some(v.to_ned(f.lat_deg, f.lon_deg, 0.0).xy().norm())
}

#[cfg(test)]
mod tests {
    use super::*;
    use link_protocol::mission::MissionItem;

    const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;

    #[test]
    fn the_seed_mission_is_the_same_in_all_three_formats() {
        let read = |name: &str| {
            let path = format!("{}/../missions/{name}", env!("CARGO_MANIFEST_DIR"));
            let text = std::fs::read_to_string(&path).unwrap();
            load(&text, name, Some(&HOME)).unwrap()
        };
        let toml = read("seed-hover.toml");
        let plan = read("seed-hover.plan");
        let wpl = read("seed-hover.waypoints");
        assert_eq!(
            (toml.format, plan.format, wpl.format),
            (Format::Toml, Format::Plan, Format::Wpl)
        );
        // NaN params compare equal by their text.
        assert_eq!(
            format!("{:?}", plan.wire.items),
            format!("{:?}", wpl.wire.items)
        );
        assert_eq!(plan.mission, wpl.mission);
        // The QGC files hold over the take-off point at 0.4 m; the TOML holds in place.
        let [MissionItem::Takeoff { alt_m }, MissionItem::Hold {
            duration_s: 2.0,
            at: Some(at),
        }, MissionItem::LandAt { ne_m: Some(land) }] = *plan.mission.items()
        else {
            panic!("{:?}", plan.mission)
        };
        // Heights travel as f32, as they do on the link.
        assert_eq!(alt_m, 0.4f32 as f64);
        assert!(at.ne_m.unwrap().norm() < 1e-9 && at.down_m == -alt_m);
        // ... and land at home's point, where the vehicle took off.
        assert!(land.norm() < 1e-9);
        assert_eq!(
            toml.mission.items(),
            &[
                MissionItem::Takeoff { alt_m },
                MissionItem::Hold {
                    duration_s: 2.0,
                    at: None
                },
                MissionItem::Land
            ]
        );
    }

    #[test]
    fn tui_missions_save_in_every_format_and_read_back() {
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Waypoint {
                ned_m: [2.0, 1.0, -1.0].into(),
                z_from_home: false,
                yaw_rad: None,
                hold_s: 1.0,
                acceptance_m: None,
            },
            MissionItem::Land,
        ])
        .unwrap();
        for name in ["m.toml", "m.plan", "m.waypoints", "m.txt"] {
            let text = mission_text(Path::new(name), &m, Some(&HOME)).unwrap();
            let back = load(&text, name, Some(&HOME)).unwrap();
            assert_eq!(back.format, Format::from_path(Path::new(name)).unwrap());
            let MissionItem::Waypoint { ned_m, hold_s, .. } = back.mission.items()[1] else {
                panic!("{name}")
            };
            assert!(
                (ned_m.x - 2.0).abs() + (ned_m.y - 1.0).abs() + (ned_m.z + 1.0).abs() < 0.01,
                "{name}: {ned_m}"
            );
            assert_eq!(hold_s, 1.0);
        }
        assert!(mission_text(Path::new("m.plan"), &m, None)
            .unwrap_err()
            .contains("home is not known"));
        assert!(mission_text(Path::new("m.json"), &m, None)
            .unwrap_err()
            .contains(".toml, .plan, .waypoints or .txt"));
        // Without home, WPL keeps the local frame.
        let local = mission_text(Path::new("m.txt"), &m, None).unwrap();
        assert!(
            local.lines().nth(2).unwrap().starts_with("1\t0\t1\t16\t"),
            "{local}"
        );
    }

    #[test]
    fn home_offset() {
        let moved = GeoOrigin {
            lat_deg: HOME.lat_deg + 1e-4,
            ..HOME
        };
        let d = home_offset_m(Some(&moved), Some(&HOME)).unwrap();
        assert!((d - 11.12).abs() < 0.01, "{d}");
        assert_eq!(home_offset_m(None, Some(&HOME)), None);
    }
}
