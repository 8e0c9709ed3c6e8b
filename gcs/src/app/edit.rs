//! The one-line text form of a mission item, for the mission editor's prompt:
//! `takeoff ALT_M` · `hold S [at N E D [home] | alt ALT_M]` ·
//! `waypoint N E D [yaw DEG] [hold S] [acc M] [home]` · `land [at N E]` · `rtl` ·
//! `speed M_S [climb|descent]` (-1 no change, -2 default) · `delay S` · `loiter` ·
//! `yaw DEG [rate DEG_S] [cw|ccw] [rel]` · `jump ITEM TIMES`
//! (N, E, D in metres, NED: D is negative above the ground; `home` measures D from the
//! take-off point, as global-frame altitudes are, instead of the local origin).

use link_protocol::mission::{
    HoldAt, Mission, MissionError, MissionItem, SpeedChange, YawDirection, SPEED_TYPE_CLIMB,
    SPEED_TYPE_DESCENT,
};

pub const HINT: &str =
    "takeoff 0.4 | hold 2 [at 1 0 -1 | alt 1] | waypoint 1 0 -1 [yaw 90] [hold 1] [acc 0.1] | land [at 1 0] | rtl | speed 1 | delay 2 | loiter | yaw 90 [rate 20] [cw|ccw] [rel] | jump 1 2";

fn num(tok: Option<&str>, what: &str) -> Result<f64, String> {
    let t = tok.ok_or_else(|| format!("{what} is missing"))?;
    t.parse::<f64>()
        .map_err(|_| format!("{what}: '{t}' is not a number"))
}

/// Parses and checks one item (the same checks as a whole mission's).
pub fn parse_item(text: &str) -> Result<MissionItem, String> {
    let mut toks = text.split_whitespace();
    let kind = toks
        .next()
        .ok_or_else(|| format!("empty; write one of: {HINT}"))?
        .to_ascii_lowercase();
    let item = match kind.as_str() {
        "takeoff" | "t" => MissionItem::Takeoff {
            alt_m: num(toks.next(), "altitude")?,
        },
        "hold" | "h" => {
            let duration_s = num(toks.next(), "duration")?;
            let at = match toks.next() {
                None => None,
                Some("at") => {
                    let n = num(toks.next(), "north")?;
                    let e = num(toks.next(), "east")?;
                    let d = num(toks.next(), "down")?;
                    let z_from_home = match toks.next() {
                        None => false,
                        Some("home") => true,
                        Some(other) => return Err(format!("unexpected '{other}' (home)")),
                    };
                    Some(HoldAt {
                        ne_m: Some([n, e].into()),
                        down_m: d,
                        z_from_home,
                    })
                }
                Some("alt") => Some(HoldAt {
                    ne_m: None,
                    down_m: -num(toks.next(), "altitude")?,
                    z_from_home: true,
                }),
                Some(other) => {
                    return Err(format!("unknown hold option '{other}' (at N E D, alt A)"))
                }
            };
            MissionItem::Hold { duration_s, at }
        }
        "land" | "l" => match toks.next() {
            None => MissionItem::Land,
            Some("at") => MissionItem::LandAt {
                ne_m: Some([num(toks.next(), "north")?, num(toks.next(), "east")?].into()),
            },
            Some(other) => return Err(format!("unexpected '{other}' (land [at N E])")),
        },
        "rtl" | "r" => MissionItem::LandAt { ne_m: None },
        "waypoint" | "wp" | "w" => {
            let n = num(toks.next(), "north")?;
            let e = num(toks.next(), "east")?;
            let d = num(toks.next(), "down")?;
            let (mut yaw_rad, mut hold_s, mut acceptance_m) = (None, 0.0, None);
            let mut z_from_home = false;
            while let Some(key) = toks.next() {
                match key {
                    "home" => z_from_home = true,
                    "yaw" => yaw_rad = Some(num(toks.next(), "yaw")?.to_radians()),
                    "hold" => hold_s = num(toks.next(), "hold")?,
                    "acc" => acceptance_m = Some(num(toks.next(), "acceptance")?),
                    other => {
                        return Err(format!(
                            "unknown waypoint option '{other}' (yaw, hold, acc, home)"
                        ))
                    }
                }
            }
            MissionItem::Waypoint {
                ned_m: [n, e, d].into(),
                z_from_home,
                yaw_rad,
                hold_s,
                acceptance_m,
            }
        }
        "speed" => {
            let speed = SpeedChange::from_param(num(toks.next(), "speed")?);
            let speed_type = match toks.next() {
                None => 1,
                Some("climb") => SPEED_TYPE_CLIMB,
                Some("descent") => SPEED_TYPE_DESCENT,
                Some(other) => return Err(format!("unexpected '{other}' (climb, descent)")),
            };
            MissionItem::ChangeSpeed { speed_type, speed }
        }
        "delay" => MissionItem::Delay {
            delay_s: num(toks.next(), "delay")?,
        },
        "loiter" => MissionItem::LoiterUnlimited { at: None },
        "yaw" => {
            let angle_rad = num(toks.next(), "yaw")?.to_radians();
            let (mut rate_rad_s, mut direction, mut relative) =
                (None, YawDirection::Shortest, false);
            while let Some(key) = toks.next() {
                match key {
                    "rate" => rate_rad_s = Some(num(toks.next(), "rate")?.to_radians()),
                    "cw" => direction = YawDirection::Clockwise,
                    "ccw" => direction = YawDirection::CounterClockwise,
                    "rel" => relative = true,
                    other => {
                        return Err(format!("unknown yaw option '{other}' (rate, cw, ccw, rel)"))
                    }
                }
            }
            MissionItem::Yaw {
                angle_rad,
                rate_rad_s,
                direction,
                relative,
            }
        }
        "jump" => {
            let target = num(toks.next(), "target item")?;
            let repeat = num(toks.next(), "repeat count")?;
            if !(target >= 0.0 && target.fract() == 0.0 && repeat >= 0.0 && repeat.fract() == 0.0) {
                return Err("jump takes an item number and a repeat count".into());
            }
            // The target is checked against the whole mission when it is saved or sent.
            return Ok(MissionItem::Jump {
                target: target as usize,
                repeat: repeat.min(f64::from(u16::MAX)) as u16,
            });
        }
        other => return Err(format!("unknown item '{other}'; write one of: {HINT}")),
    };
    if let Some(extra) = toks
        .next()
        .filter(|_| !matches!(item, MissionItem::Waypoint { .. } | MissionItem::Yaw { .. }))
    {
        return Err(format!("unexpected '{extra}'"));
    }
    Mission::new(vec![item]).map_err(|e| match e {
        MissionError::BadItem { why, .. } => why,
        other => other.to_string(),
    })?;
    Ok(item)
}

/// The text [`parse_item`] reads back.
pub fn format_item(item: &MissionItem) -> String {
    match *item {
        MissionItem::Takeoff { alt_m } => format!("takeoff {alt_m}"),
        MissionItem::Hold { duration_s, at } => match at {
            None => format!("hold {duration_s}"),
            Some(HoldAt {
                ne_m: Some(ne),
                down_m,
                z_from_home,
            }) => format!(
                "hold {duration_s} at {} {} {down_m}{}",
                ne.x,
                ne.y,
                if z_from_home { " home" } else { "" }
            ),
            Some(HoldAt {
                ne_m: None, down_m, ..
            }) => format!("hold {duration_s} alt {}", -down_m),
        },
        MissionItem::Land => "land".into(),
        MissionItem::LandAt { ne_m: None } => "rtl".into(),
        MissionItem::LandAt { ne_m: Some(ne) } => format!("land at {} {}", ne.x, ne.y),
        MissionItem::Waypoint {
            ned_m,
            z_from_home,
            yaw_rad,
            hold_s,
            acceptance_m,
        } => {
            let mut s = format!("waypoint {} {} {}", ned_m.x, ned_m.y, ned_m.z);
            if z_from_home {
                s.push_str(" home");
            }
            if let Some(y) = yaw_rad {
                s.push_str(&format!(" yaw {}", (y.to_degrees() * 1e6).round() / 1e6));
            }
            if hold_s != 0.0 {
                s.push_str(&format!(" hold {hold_s}"));
            }
            if let Some(a) = acceptance_m {
                s.push_str(&format!(" acc {a}"));
            }
            s
        }
        MissionItem::ChangeSpeed { speed_type, speed } => format!(
            "speed {}{}",
            speed.to_param(),
            match speed_type {
                SPEED_TYPE_CLIMB => " climb",
                SPEED_TYPE_DESCENT => " descent",
                _ => "",
            }
        ),
        MissionItem::Delay { delay_s } => format!("delay {delay_s}"),
        MissionItem::LoiterUnlimited { .. } => "loiter".into(),
        MissionItem::Yaw {
            angle_rad,
            rate_rad_s,
            direction,
            relative,
        } => {
            let mut s = format!("yaw {}", (angle_rad.to_degrees() * 1e6).round() / 1e6);
            if let Some(r) = rate_rad_s {
                s.push_str(&format!(" rate {}", (r.to_degrees() * 1e6).round() / 1e6));
            }
            s.push_str(match direction {
                YawDirection::Shortest => "",
                YawDirection::Clockwise => " cw",
                YawDirection::CounterClockwise => " ccw",
            });
            if relative {
                s.push_str(" rel");
            }
            s
        }
        MissionItem::Jump { target, repeat } => format!("jump {target} {repeat}"),
    }
}

/// A short description for the list.
pub fn describe(item: &MissionItem) -> String {
    match *item {
        MissionItem::Takeoff { alt_m } => format!("take off to {alt_m:.2} m"),
        MissionItem::Hold { duration_s, at } => match at {
            None => format!("hold {duration_s:.1} s"),
            Some(HoldAt {
                ne_m: Some(ne),
                down_m,
                ..
            }) => format!(
                "hold {duration_s:.1} s at N {:.2} E {:.2} alt {:.2} m",
                ne.x, ne.y, -down_m
            ),
            Some(HoldAt {
                ne_m: None, down_m, ..
            }) => {
                format!("hold {duration_s:.1} s at alt {:.2} m", -down_m)
            }
        },
        MissionItem::Land => "land".into(),
        MissionItem::LandAt { ne_m: None } => "return home and land".into(),
        MissionItem::LandAt { ne_m: Some(ne) } => {
            format!("land at N {:.2} E {:.2}", ne.x, ne.y)
        }
        MissionItem::Waypoint {
            ned_m,
            yaw_rad,
            hold_s,
            ..
        } => {
            let mut s = format!(
                "waypoint N {:.2} E {:.2} alt {:.2} m",
                ned_m.x, ned_m.y, -ned_m.z
            );
            if let Some(y) = yaw_rad {
                s.push_str(&format!(" yaw {:.0}°", y.to_degrees()));
            }
            if hold_s > 0.0 {
                s.push_str(&format!(" hold {hold_s:.1} s"));
            }
            s
        }
        MissionItem::ChangeSpeed { speed, .. } => match speed {
            SpeedChange::Keep => "speed unchanged".into(),
            SpeedChange::Default => "speed back to default".into(),
            SpeedChange::Set(v) => format!("speed {v:.1} m/s"),
        },
        MissionItem::Delay { delay_s } => format!("wait {delay_s:.1} s"),
        MissionItem::LoiterUnlimited { .. } => "hold until the mode changes".into(),
        MissionItem::Yaw {
            angle_rad,
            relative,
            ..
        } => {
            let what = if relative { "turn by" } else { "turn to" };
            format!("{what} {:.0}°", angle_rad.to_degrees())
        }
        MissionItem::Jump { target, repeat } => format!("jump to item {target}, {repeat} times"),
    }
}

/// Why a mission cannot be uploaded, for the list's marker: the item at fault.
pub fn mission_problem(items: &[MissionItem]) -> Option<(Option<usize>, String)> {
    match Mission::new(items.to_vec()) {
        Ok(_) => None,
        Err(MissionError::BadItem { index, why }) => Some((Some(index), why)),
        Err(e) => Some((None, e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_and_land_locations_round_trip_through_the_text_form() {
        for text in [
            "hold 2 at 1 0 -1",
            "hold 2 at 1 0 -1 home",
            "hold 3 alt 1.2",
            "waypoint 1 2 -1.5 home yaw 90",
            "land at 1.5 -2",
            "rtl",
        ] {
            let item = parse_item(text).unwrap();
            assert_eq!(parse_item(&format_item(&item)).unwrap(), item, "{text}");
        }
        assert_eq!(parse_item("rtl"), Ok(MissionItem::LandAt { ne_m: None }));
        assert!(parse_item("hold 2 at 1 0 -1 there")
            .unwrap_err()
            .contains("unexpected 'there'"));
    }

    #[test]
    fn items_round_trip_through_text() {
        for text in [
            "takeoff 0.4",
            "hold 2",
            "land",
            "waypoint 1 -2 -1.5 yaw 90 hold 1 acc 0.2",
            "waypoint 0 0 -1",
            "speed 2.5",
            "speed -2 climb",
            "delay 3",
            "loiter",
            "yaw 90 rate 20 ccw rel",
            "jump 1 2",
        ] {
            let item = parse_item(text).unwrap();
            assert_eq!(format_item(&item), text);
        }
        assert_eq!(
            parse_item("T 1").unwrap(),
            MissionItem::Takeoff { alt_m: 1.0 }
        );
    }

    #[test]
    fn bad_items_say_why() {
        assert!(parse_item("hold -1").unwrap_err().contains("hold duration"));
        assert!(parse_item("waypoint 1 0 1")
            .unwrap_err()
            .contains("below the ground"));
        assert!(parse_item("takeoff x")
            .unwrap_err()
            .contains("not a number"));
        assert!(parse_item("flip 3").unwrap_err().contains("unknown item"));
        assert!(parse_item("jump 3")
            .unwrap_err()
            .contains("repeat count is missing"));
        assert!(parse_item("speed 11")
            .unwrap_err()
            .contains("speed must be in (0, 10]"));
        assert!(parse_item("yaw 90 fast")
            .unwrap_err()
            .contains("unknown yaw option"));
        assert!(parse_item("land now").unwrap_err().contains("unexpected"));
        assert!(parse_item("").is_err());
    }
}
