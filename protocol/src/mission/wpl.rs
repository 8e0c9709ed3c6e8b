//! `QGC WPL 110` waypoint files, as pymavlink's `mavwp`, MAVProxy and Mission Planner
//! write them: a `QGC WPL 110` line, then one item per line,
//! `seq current frame command p1 p2 p3 p4 x y z autocontinue`, tab-separated (any
//! whitespace is read). x, y are degrees in global frames and metres in local ones. `#`
//! lines are comments.
//!
//! ArduPilot keeps home as item 0; a first row in `MAV_FRAME_GLOBAL` (AMSL) with
//! NAV_WAYPOINT is read as that home, not as an item (this vehicle flies no AMSL items).

use super::file::MissionFileError;
use super::wire_mission::{error_at, f32_value, file_xy, item_from_numbers, Place, WireMission};
use crate::GeoOrigin;
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;

const HEADER: &str = "QGC WPL 110";

pub fn parse(text: &str, origin: &str) -> Result<WireMission, MissionFileError> {
    let at = |line: usize, msg: String| error_at(origin, Some(&Place::Line(line)), msg);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    let (first_no, first) = lines
        .find(|(_, l)| !l.is_empty())
        .ok_or_else(|| error_at(origin, None, "the file is empty".into()))?;
    if first != HEADER {
        return Err(at(
            first_no,
            format!("'{first}': only the '{HEADER}' waypoint format is read"),
        ));
    }
    let mut wire = WireMission {
        items: Vec::new(),
        places: Vec::new(),
        home: None,
        list_place: Some(Place::Line(first_no)),
        fence: Vec::new(),
        rally: Vec::new(),
    };
    for (no, line) in lines {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 12 {
            return Err(at(
                no,
                format!(
                    "expected 12 fields (seq current frame command p1 p2 p3 p4 x y z autocontinue), found {}",
                    fields.len()
                ),
            ));
        }
        const NAMES: [&str; 12] = [
            "seq",
            "current",
            "frame",
            "command",
            "param1",
            "param2",
            "param3",
            "param4",
            "x",
            "y",
            "z",
            "autocontinue",
        ];
        let mut v = [0.0f64; 12];
        for (k, f) in fields.iter().enumerate() {
            v[k] = f
                .parse::<f64>()
                .map_err(|_| at(no, format!("{}: '{f}' is not a number", NAMES[k])))?;
        }
        let index = wire.items.len();
        if index == 0 && wire.home.is_none() && v[2] == 0.0 && v[3] == 16.0 {
            wire.home = Some(GeoOrigin {
                lat_deg: v[8],
                lon_deg: v[9],
                alt_m: v[10],
            });
            continue;
        }
        if v[0] != wire.items.len() as f64 + wire.home.is_some() as u8 as f64 {
            return Err(at(
                no,
                format!(
                    "seq {} out of order: expected {}",
                    v[0],
                    index + wire.home.is_some() as usize
                ),
            ));
        }
        let params = [v[4], v[5], v[6], v[7], v[8], v[9], v[10]];
        let item = item_from_numbers(index as u16, v[2], v[3], params, v[11] != 0.0, v[1] != 0.0)
            .map_err(|e| at(no, format!("item {index}: {e}")))?;
        wire.items.push(item);
        wire.places.push(Place::Line(no));
    }
    Ok(wire)
}

fn num(v: f32) -> String {
    if v.is_nan() {
        "nan".into()
    } else {
        f32_value(v).to_string()
    }
}

/// The items as a WPL 110 file, numbered from 0 with no home row (as for PX4).
pub fn write(items: &[MISSION_ITEM_INT_DATA]) -> String {
    let mut s = format!("{HEADER}\n");
    for (i, m) in items.iter().enumerate() {
        let (x, y) = file_xy(m);
        s.push_str(&format!(
            "{i}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{x}\t{y}\t{}\t{}\n",
            m.current,
            m.frame as u32,
            m.command as u32,
            num(m.param1),
            num(m.param2),
            num(m.param3),
            num(m.param4),
            num(m.z),
            m.autocontinue,
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::formats::check;
    use crate::mission::MissionItem;

    /// As `mavwp.MAVWPLoader.save` writes it (`%f`).
    const MAVWP: &str = "QGC WPL 110\n\
0\t1\t3\t22\t0.000000\t0.000000\t0.000000\tnan\t47.397742\t8.545594\t1.000000\t1\n\
1\t0\t3\t16\t0.000000\t0.250000\t0.000000\t90.000000\t47.397752\t8.545594\t1.500000\t1\n\
2\t0\t3\t19\t3.000000\t0.000000\t0.000000\t0.000000\t47.397752\t8.545594\t1.200000\t1\n\
3\t0\t2\t21\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1\n";

    #[test]
    fn reads_mavwp_files_and_writes_them_back_exactly() {
        let w = parse(MAVWP, "m.waypoints").unwrap();
        assert_eq!(w.items.len(), 4);
        assert_eq!((w.items[1].x, w.items[1].y), (473977520, 85455940));
        assert_eq!(w.items[1].param2, 0.25);
        assert_eq!(w.items[1].z, 1.5);
        assert!(w.items[0].param4.is_nan());
        assert_eq!(w.places[2], Place::Line(4));
        let again = parse(&write(&w.items), "again").unwrap();
        for (a, b) in w.items.iter().zip(&again.items) {
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        assert!(
            write(&w.items).contains("1\t0\t3\t16\t0\t0.25\t0\t90\t47.397752\t8.545594\t1.5\t1\n")
        );
        let m = check(&w, None, "m.waypoints").unwrap();
        let MissionItem::Hold {
            duration_s,
            at: Some(at),
        } = m.items()[2]
        else {
            panic!("{:?}", m.items()[2])
        };
        assert_eq!(duration_s, 3.0);
        assert!((at.ne_m.unwrap().x - 1.112).abs() < 1e-3 && (at.down_m + 1.2).abs() < 1e-6);
    }

    #[test]
    fn ardupilot_home_row_is_the_home() {
        let text = "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1\n\
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t1.0\t1\n";
        let w = parse(text, "ap.waypoints").unwrap();
        assert_eq!(w.items.len(), 1);
        assert_eq!(w.home.unwrap().alt_m, 488.0);
        assert_eq!(w.items[0].seq, 0);
    }

    #[test]
    fn refusals_name_the_line_and_reason() {
        let e = |text: &str| {
            let r = parse(text, "f.txt").and_then(|w| check(&w, None, "f.txt").map(|_| ()));
            r.unwrap_err().to_string()
        };
        let h = "QGC WPL 110\n";
        assert_eq!(
            e(&format!("{h}0\t0\t3\t22\t0\t0\t0\t0\t0\t0\n")),
            "f.txt:2: expected 12 fields (seq current frame command p1 p2 p3 p4 x y z autocontinue), found 10"
        );
        assert_eq!(
            e(&format!(
                "{h}0\t0\t3\t22\t0\t0\t0\t0\t0\t0\t1\t1\n1\t0\t3\t4242\t0\t0\t0\t0\t0\t0\t1\t1\n"
            )),
            "f.txt:3: item 1: unknown command 4242"
        );
        assert_eq!(
            e(&format!("{h}0\t0\t3\t183\t0\t0\t0\t0\t0\t0\t1\t1\n")),
            format!("f.txt:2: item 0: DO_SET_SERVO (183) is not a command this vehicle flies; it flies {}", crate::mission::formats::FLOWN_COMMANDS)
        );
        assert!(e(&format!(
            "{h}0\t0\t3\t22\t0\t0\t0\t0\t0\t0\t1\t1\n1\t0\t0\t16\t0\t0\t0\t0\t47.3\t8.5\t500\t1\n"
        ))
        .starts_with("f.txt:3: item 1: NAV_WAYPOINT in MAV_FRAME_GLOBAL (0): frame not supported"));
        assert_eq!(
            e(&format!("{h}0\t0\t3\t16\t0\t0\t0\t0\t47.3\t181.5\t5\t1\n")),
            "f.txt:2: item 0: coordinate out of range: longitude 181.5 is outside [-180, 180] degrees"
        );
        assert_eq!(
            e(&format!("{h}0\t0\t3\t16\t0\t0\t0\t0\t47.3\t8.5\t5\t1\n1\t0\t3\t16\t0\t0\t0\t0\t47.4\t8.5\t5\t1\n")),
            "f.txt:3: item 1: waypoint must be finite and within 1000 m of home"
        );
        assert_eq!(e(h), "f.txt:1: the mission is empty: no items to fly");
        assert_eq!(
            e("QGC WPL 100\n"),
            "f.txt:1: 'QGC WPL 100': only the 'QGC WPL 110' waypoint format is read"
        );
        assert_eq!(
            e(&format!("{h}0\t0\t3\t16\t0\t0\t0\t0\tabc\t8.5\t5\t1\n")),
            "f.txt:2: x: 'abc' is not a number"
        );
    }
}
