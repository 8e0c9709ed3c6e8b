//! The mission TOML format shared by `sim-bridge --mission` and the ground station:
//!
//! ```toml
//! [[items]]
//! kind = "takeoff"    # takeoff | hold | waypoint | land | rtl
//! alt_m = 0.4
//! [[items]]
//! kind = "hold"
//! duration_s = 2.0
//! # ned_m = [1.0, 0.0, -1.0]   optional: fly there first
//! # alt_m = 1.0                optional instead: climb or descend to it (above home) here
//! # z_from_home = true         ned_m's down is from home (the take-off point), as the
//! #                            altitudes of global-frame items are; else from the origin
//! [[items]]
//! kind = "waypoint"
//! ned_m = [1.0, 0.0, -1.0]
//! yaw_deg = 90.0      # optional
//! # z_from_home = true   optional, as for hold
//! [[items]]
//! kind = "land"       # ne_m = [1.0, 0.0] optional: fly level there first
//! ```
//!
//! `rtl` flies level back over home (the take-off point) and lands. Also:
//! `kind = "speed"` (`speed_m_s`, -1 no change, -2 default; `speed_type` 0 air, 1 ground
//! (the default), 2 climb, 3 descent), `"delay"` (`delay_s`), `"loiter"` (hold until the
//! mode changes; `ned_m` or `alt_m` as for hold), `"yaw"` (`yaw_deg`, optional `rate_deg_s`,
//! `direction` -1/0/1, `relative`) and `"jump"` (`target` item, `repeat` times).
//!
//! Errors name the line of the offending item and the problem.

use super::{HoldAt, Mission, MissionError, MissionItem, SpeedChange, YawDirection};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
enum FileItem {
    Takeoff {
        alt_m: f64,
    },
    Hold {
        duration_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ned_m: Option<[f64; 3]>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        alt_m: Option<f64>,
        #[serde(default, skip_serializing_if = "is_false")]
        z_from_home: bool,
    },
    Waypoint {
        ned_m: [f64; 3],
        #[serde(default, skip_serializing_if = "is_false")]
        z_from_home: bool,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        yaw_deg: Option<f64>,
        #[serde(default, skip_serializing_if = "is_zero")]
        hold_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        acceptance_m: Option<f64>,
    },
    Land {
        /// Fly level to this north, east point first, m.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ne_m: Option<[f64; 2]>,
    },
    /// Return to home (the take-off point) at the altitude flown, and land there.
    Rtl,
    Speed {
        speed_m_s: f64,
        #[serde(default = "ground_speed")]
        speed_type: u8,
    },
    Delay {
        delay_s: f64,
    },
    Loiter {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        ned_m: Option<[f64; 3]>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        alt_m: Option<f64>,
        #[serde(default, skip_serializing_if = "is_false")]
        z_from_home: bool,
    },
    Yaw {
        yaw_deg: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rate_deg_s: Option<f64>,
        #[serde(default, skip_serializing_if = "is_zero")]
        direction: f64,
        #[serde(default, skip_serializing_if = "is_false")]
        relative: bool,
    },
    Jump {
        target: usize,
        repeat: u16,
    },
}

fn ground_speed() -> u8 {
    1
}

/// A hold or loiter point from the file's `ned_m` or `alt_m`.
fn hold_at(
    ned_m: Option<[f64; 3]>,
    alt_m: Option<f64>,
    z_from_home: bool,
) -> Result<Option<HoldAt>, &'static str> {
    match (ned_m, alt_m) {
        (Some(_), Some(_)) => Err("takes ned_m or alt_m, not both"),
        (Some(p), None) => Ok(Some(HoldAt {
            ne_m: Some([p[0], p[1]].into()),
            down_m: p[2],
            z_from_home,
        })),
        (None, Some(a)) => Ok(Some(HoldAt {
            ne_m: None,
            down_m: -a,
            z_from_home: true,
        })),
        (None, None) => Ok(None),
    }
}

/// The file's `ned_m`, `alt_m`, `z_from_home` for a hold or loiter point.
fn file_at(at: Option<HoldAt>) -> (Option<[f64; 3]>, Option<f64>, bool) {
    (
        at.and_then(|a| a.ne_m.map(|ne| [ne.x, ne.y, a.down_m])),
        at.filter(|a| a.ne_m.is_none()).map(|a| -a.down_m),
        at.is_some_and(|a| a.ne_m.is_some() && a.z_from_home),
    )
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_false(v: &bool) -> bool {
    !*v
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileMission {
    items: Vec<FileItem>,
}

/// A refused mission file: where (file, line or JSON path) and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", self.describe())]
pub struct MissionFileError {
    pub origin: String,
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// JSON path (`mission.items[2].command`), empty when the line says where.
    pub path: String,
    pub message: String,
}

impl MissionFileError {
    fn describe(&self) -> String {
        if self.line > 0 {
            format!("{}:{}: {}", self.origin, self.line, self.message)
        } else if !self.path.is_empty() {
            format!("{}: {}: {}", self.origin, self.path, self.message)
        } else {
            format!("{}: {}", self.origin, self.message)
        }
    }
}

/// Line of the `index`-th `[[items]]` header, 1-based.
pub(crate) fn item_line(text: &str, index: usize) -> usize {
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with("[[items]]"))
        .nth(index)
        .map_or(0, |(i, _)| i + 1)
}

pub fn parse(text: &str, origin: &str) -> Result<Mission, MissionFileError> {
    let err = |line: usize, message: String| MissionFileError {
        origin: origin.to_string(),
        line,
        path: String::new(),
        message,
    };
    let file: FileMission = toml::from_str(text).map_err(|e| {
        let line = e.span().map_or(0, |s| {
            text[..s.start.min(text.len())].matches('\n').count() + 1
        });
        err(line, e.message().to_string())
    })?;
    let mut items = Vec::with_capacity(file.items.len());
    for (index, item) in file.items.into_iter().enumerate() {
        items.push(match item {
            FileItem::Takeoff { alt_m } => MissionItem::Takeoff { alt_m },
            FileItem::Hold {
                duration_s,
                ned_m,
                alt_m,
                z_from_home,
            } => {
                let at = hold_at(ned_m, alt_m, z_from_home).map_err(|why| {
                    err(
                        item_line(text, index),
                        format!("item {index}: a hold {why}"),
                    )
                })?;
                MissionItem::Hold { duration_s, at }
            }
            FileItem::Waypoint {
                ned_m,
                z_from_home,
                yaw_deg,
                hold_s,
                acceptance_m,
            } => MissionItem::Waypoint {
                ned_m: Vector3::from(ned_m),
                z_from_home,
                yaw_rad: yaw_deg.map(f64::to_radians),
                hold_s,
                acceptance_m,
            },
            FileItem::Land { ne_m: None } => MissionItem::Land,
            FileItem::Land { ne_m: Some(ne) } => MissionItem::LandAt {
                ne_m: Some(ne.into()),
            },
            FileItem::Rtl => MissionItem::LandAt { ne_m: None },
            FileItem::Speed {
                speed_m_s,
                speed_type,
            } => MissionItem::ChangeSpeed {
                speed_type,
                speed: SpeedChange::from_param(speed_m_s),
            },
            FileItem::Delay { delay_s } => MissionItem::Delay { delay_s },
            FileItem::Loiter {
                ned_m,
                alt_m,
                z_from_home,
            } => MissionItem::LoiterUnlimited {
                at: hold_at(ned_m, alt_m, z_from_home).map_err(|why| {
                    err(
                        item_line(text, index),
                        format!("item {index}: a loiter {why}"),
                    )
                })?,
            },
            FileItem::Yaw {
                yaw_deg,
                rate_deg_s,
                direction,
                relative,
            } => MissionItem::Yaw {
                angle_rad: yaw_deg.to_radians(),
                rate_rad_s: rate_deg_s.filter(|r| *r != 0.0).map(f64::to_radians),
                direction: YawDirection::from_param(direction).ok_or_else(|| {
                    err(
                        item_line(text, index),
                        format!("item {index}: yaw direction must be -1, 0 or 1"),
                    )
                })?,
                relative,
            },
            FileItem::Jump { target, repeat } => MissionItem::Jump { target, repeat },
        });
    }
    Mission::new(items).map_err(|e| match e {
        MissionError::BadItem { index, why } => {
            err(item_line(text, index), format!("item {index}: {why}"))
        }
        other => err(0, other.to_string()),
    })
}

pub fn to_toml(mission: &Mission) -> String {
    let items = mission
        .items()
        .iter()
        .map(|item| match *item {
            MissionItem::Takeoff { alt_m } => FileItem::Takeoff { alt_m },
            // A height "here" is written above home (the take-off point), which is where
            // the origin is unless the vehicle took off elsewhere.
            MissionItem::Hold { duration_s, at } => {
                let (ned_m, alt_m, z_from_home) = file_at(at);
                FileItem::Hold {
                    duration_s,
                    ned_m,
                    alt_m,
                    z_from_home,
                }
            }
            MissionItem::Waypoint {
                ned_m,
                z_from_home,
                yaw_rad,
                hold_s,
                acceptance_m,
            } => FileItem::Waypoint {
                ned_m: ned_m.into(),
                z_from_home,
                yaw_deg: yaw_rad.map(f64::to_degrees),
                hold_s,
                acceptance_m,
            },
            MissionItem::Land => FileItem::Land { ne_m: None },
            MissionItem::LandAt { ne_m: Some(ne) } => FileItem::Land {
                ne_m: Some(ne.into()),
            },
            MissionItem::LandAt { ne_m: None } => FileItem::Rtl,
            MissionItem::ChangeSpeed { speed_type, speed } => FileItem::Speed {
                speed_m_s: speed.to_param(),
                speed_type,
            },
            MissionItem::Delay { delay_s } => FileItem::Delay { delay_s },
            MissionItem::LoiterUnlimited { at } => {
                let (ned_m, alt_m, z_from_home) = file_at(at);
                FileItem::Loiter {
                    ned_m,
                    alt_m,
                    z_from_home,
                }
            }
            MissionItem::Yaw {
                angle_rad,
                rate_rad_s,
                direction,
                relative,
            } => FileItem::Yaw {
                yaw_deg: angle_rad.to_degrees(),
                rate_deg_s: rate_rad_s.map(f64::to_degrees),
                direction: direction.to_param(),
                relative,
            },
            MissionItem::Jump { target, repeat } => FileItem::Jump { target, repeat },
        })
        .collect();
    toml::to_string(&FileMission { items }).expect("a mission always serializes")
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEED: &str = include_str!("../../../missions/seed-hover.toml");

    #[test]
    fn seed_mission_parses_and_round_trips() {
        let m = parse(SEED, "seed-hover.toml").unwrap();
        assert_eq!(
            m.items(),
            &[
                MissionItem::Takeoff { alt_m: 0.4 },
                MissionItem::Hold {
                    duration_s: 2.0,
                    at: None
                },
                MissionItem::Land
            ]
        );
        assert_eq!(parse(&to_toml(&m), "round-trip").unwrap(), m);
    }

    #[test]
    fn waypoint_yaw_in_degrees() {
        let m = parse(
            "[[items]]\nkind = \"waypoint\"\nned_m = [1.0, 0.0, -1.0]\nyaw_deg = 90.0\n",
            "t",
        )
        .unwrap();
        let MissionItem::Waypoint { yaw_rad, ned_m, .. } = m.items()[0] else {
            panic!()
        };
        assert!((yaw_rad.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(ned_m, Vector3::new(1.0, 0.0, -1.0));
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse(
            "[[items]]\nkind = \"takeoff\"\nalt_m = 0.4\n[[items]]\nkind = \"somersault\"\n",
            "m.toml",
        )
        .unwrap_err();
        assert_eq!((e.origin.as_str(), e.line), ("m.toml", 5), "{e}");
        let e = parse("[[items]]\nkind = \"takeoff\"\nalt_m = 0.4\n\n[[items]]\nkind = \"hold\"\nduration_s = -1.0\n", "m.toml").unwrap_err();
        assert_eq!(e.line, 5, "{e}");
        assert!(e.message.contains("hold duration"), "{e}");
        let e = parse("[[items]]\nkind = \"takeoff\"\naltitude = 3\n", "m.toml").unwrap_err();
        assert!(e.message.contains("altitude") && e.line > 0, "{e}");
        assert!(parse("items = []\n", "m.toml")
            .unwrap_err()
            .message
            .contains("empty"));
    }

    #[test]
    fn speed_delay_loiter_yaw_and_jump_round_trip_through_toml() {
        let text = "[[items]]\nkind = \"takeoff\"\nalt_m = 1.0\n\
            [[items]]\nkind = \"speed\"\nspeed_m_s = 1.5\n\
            [[items]]\nkind = \"yaw\"\nyaw_deg = 90.0\nrate_deg_s = 30.0\ndirection = -1.0\n\
            [[items]]\nkind = \"delay\"\ndelay_s = 2.0\n\
            [[items]]\nkind = \"jump\"\ntarget = 2\nrepeat = 1\n\
            [[items]]\nkind = \"loiter\"\nalt_m = 2.0\n";
        let m = parse(text, "t").unwrap();
        assert_eq!(
            m.items()[1],
            MissionItem::ChangeSpeed {
                speed_type: 1,
                speed: SpeedChange::Set(1.5)
            }
        );
        assert!(matches!(
            m.items()[2],
            MissionItem::Yaw {
                direction: YawDirection::CounterClockwise,
                relative: false,
                ..
            }
        ));
        assert_eq!(
            m.items()[4],
            MissionItem::Jump {
                target: 2,
                repeat: 1
            }
        );
        assert_eq!(parse(&to_toml(&m), "t").unwrap(), m);
        let e = parse(
            "[[items]]\nkind = \"jump\"\ntarget = 3\nrepeat = 1\n",
            "j.toml",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "j.toml:1: item 0: jump target 3 is past the last item (0)"
        );
    }
}
