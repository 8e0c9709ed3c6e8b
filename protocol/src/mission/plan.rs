//! QGroundControl `.plan` files (JSON): `fileType` "Plan", file `version` 1, a `mission`
//! object of `version` 2 with `items`, `plannedHomePosition` ([lat°, lon°, AMSL m]) and
//! `firmwareType`. Simple items (`"type": "SimpleItem"`) carry `command`, `frame`,
//! `params` (7 numbers, `null` for NaN; params 5–6 are degrees in global frames) and
//! `autoContinue`. Complex items (surveys, corridor and structure scans) are refused by
//! name, as are geofences and rally points, which this vehicle has no use for: flying a
//! plan without the fence its author drew would lose it silently.

use super::file::MissionFileError;
use super::wire_mission::{
    error_at, f32_value, file_xy, is_global, item_from_numbers, Place, WireMission,
};
use crate::GeoOrigin;
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;
use serde_json::{json, Map, Value};

/// MAV_AUTOPILOT_PX4 and MAV_TYPE_QUADROTOR, as QGC records the vehicle.
const FIRMWARE_PX4: u32 = 12;
const VEHICLE_QUADROTOR: u32 = 2;
/// QGC's altitude mode "relative to launch".
const ALT_MODE_RELATIVE: u32 = 1;

struct Ctx<'a> {
    origin: &'a str,
}

impl Ctx<'_> {
    fn err(&self, path: &str, msg: impl Into<String>) -> MissionFileError {
        error_at(
            self.origin,
            Some(&Place::Path(path.to_string())),
            msg.into(),
        )
    }

    fn get<'v>(
        &self,
        obj: &'v Map<String, Value>,
        path: &str,
        key: &str,
    ) -> Result<&'v Value, MissionFileError> {
        obj.get(key)
            .ok_or_else(|| self.err(&join(path, key), "missing field"))
    }

    fn object<'v>(
        &self,
        v: &'v Value,
        path: &str,
    ) -> Result<&'v Map<String, Value>, MissionFileError> {
        v.as_object()
            .ok_or_else(|| self.err(path, format!("expected an object, found {}", kind(v))))
    }

    fn number(&self, v: &Value, path: &str) -> Result<f64, MissionFileError> {
        v.as_f64()
            .ok_or_else(|| self.err(path, format!("expected a number, found {}", kind(v))))
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn non_empty(v: Option<&Value>) -> bool {
    v.and_then(Value::as_array).is_some_and(|a| !a.is_empty())
}

pub fn parse(text: &str, origin: &str) -> Result<WireMission, MissionFileError> {
    let c = Ctx { origin };
    let root: Value = serde_json::from_str(text).map_err(|e| {
        let mut err = error_at(
            origin,
            Some(&Place::Line(e.line())),
            format!("not valid JSON: {e}"),
        );
        if e.line() == 0 {
            err.path = "(file)".into();
        }
        err
    })?;
    let root = c.object(&root, "(root)")?;
    match c.get(root, "", "fileType")? {
        Value::String(s) if s == "Plan" => {}
        other => return Err(c.err("fileType", format!("expected \"Plan\", found {other}"))),
    }
    let version = c.number(c.get(root, "", "version")?, "version")?;
    if version != 1.0 {
        return Err(c.err(
            "version",
            format!("plan file version {version} is not read (QGroundControl writes 1)"),
        ));
    }
    if let Some(fence) = root.get("geoFence").and_then(Value::as_object) {
        for key in ["polygons", "circles", "polygon"] {
            if non_empty(fence.get(key)) {
                return Err(c.err(
                    &format!("geoFence.{key}"),
                    "this vehicle has no geofence: remove the fence from the plan to fly it without one",
                ));
            }
        }
    }
    if let Some(rally) = root.get("rallyPoints").and_then(Value::as_object) {
        if non_empty(rally.get("points")) {
            return Err(c.err(
                "rallyPoints.points",
                "this vehicle has no rally points: remove them from the plan",
            ));
        }
    }
    let mission = c.object(c.get(root, "", "mission")?, "mission")?;
    let mversion = c.number(c.get(mission, "mission", "version")?, "mission.version")?;
    if mversion != 2.0 {
        return Err(c.err(
            "mission.version",
            format!("mission version {mversion} is not read: open and save the plan in a current QGroundControl (version 2)"),
        ));
    }
    let home = match c.get(mission, "mission", "plannedHomePosition")? {
        Value::Array(a) if a.len() == 3 => {
            let p = "mission.plannedHomePosition";
            let v: Vec<f64> = a
                .iter()
                .enumerate()
                .map(|(i, x)| c.number(x, &format!("{p}[{i}]")))
                .collect::<Result<_, _>>()?;
            if v[0].abs() > 90.0 || v[1].abs() > 180.0 {
                return Err(c.err(
                    p,
                    format!("coordinate out of range: home at {}, {}", v[0], v[1]),
                ));
            }
            GeoOrigin {
                lat_deg: v[0],
                lon_deg: v[1],
                alt_m: v[2],
            }
        }
        other => {
            return Err(c.err(
                "mission.plannedHomePosition",
                format!("expected [latitude, longitude, altitude], found {other}"),
            ))
        }
    };
    let items_path = "mission.items";
    let Value::Array(items) = c.get(mission, "mission", "items")? else {
        return Err(c.err(items_path, "expected an array of mission items"));
    };
    let mut wire = WireMission {
        items: Vec::with_capacity(items.len()),
        places: Vec::with_capacity(items.len()),
        home: Some(home),
        list_place: Some(Place::Path(items_path.into())),
    };
    for (i, v) in items.iter().enumerate() {
        let path = format!("{items_path}[{i}]");
        let it = c.object(v, &path)?;
        match c.get(it, &path, "type")? {
            Value::String(t) if t == "SimpleItem" => {}
            Value::String(t) if t == "ComplexItem" => {
                let name = it
                    .get("complexItemType")
                    .and_then(Value::as_str)
                    .unwrap_or("unnamed");
                return Err(c.err(
                    &path,
                    format!("complex item '{name}' is not supported: only simple mission items are flown"),
                ));
            }
            other => return Err(c.err(&join(&path, "type"), format!("unknown item type {other}"))),
        }
        let command = c.number(c.get(it, &path, "command")?, &join(&path, "command"))?;
        let frame = c.number(c.get(it, &path, "frame")?, &join(&path, "frame"))?;
        let auto = match c.get(it, &path, "autoContinue")? {
            Value::Bool(b) => *b,
            other => {
                return Err(c.err(
                    &join(&path, "autoContinue"),
                    format!("expected true or false, found {other}"),
                ))
            }
        };
        let ppath = join(&path, "params");
        let params = match c.get(it, &path, "params")? {
            Value::Array(a) if a.len() == 7 => {
                let mut p = [0.0; 7];
                for (k, x) in a.iter().enumerate() {
                    p[k] = match x {
                        Value::Null => f64::NAN,
                        x => c.number(x, &format!("{ppath}[{k}]"))?,
                    };
                }
                p
            }
            other => {
                return Err(c.err(
                    &ppath,
                    format!("expected 7 numbers (null for none), found {other}"),
                ))
            }
        };
        let item = item_from_numbers(wire.items.len() as u16, frame, command, params, auto, false)
            .map_err(|e| c.err(&path, format!("item {i}: {e}")))?;
        wire.items.push(item);
        wire.places.push(Place::Path(path));
    }
    Ok(wire)
}

fn number(v: f32) -> Value {
    if v.is_finite() {
        json!(f32_value(v))
    } else {
        Value::Null
    }
}

/// The items as a QGroundControl plan, with `home` as its planned home.
pub fn write(items: &[MISSION_ITEM_INT_DATA], home: &GeoOrigin) -> String {
    let items: Vec<Value> = items
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let (x, y) = file_xy(m);
            let mut it = json!({
                "type": "SimpleItem",
                "autoContinue": m.autocontinue != 0,
                "command": m.command as u32,
                "doJumpId": i + 1,
                "frame": m.frame as u32,
                "params": [number(m.param1), number(m.param2), number(m.param3), number(m.param4), x, y, number(m.z)],
            });
            if is_global(m.frame) {
                // What QGC's editor shows: the altitude relative to launch.
                let o = it.as_object_mut().expect("an object");
                o.insert("Altitude".into(), number(m.z));
                o.insert("AltitudeMode".into(), json!(ALT_MODE_RELATIVE));
                o.insert("AMSLAltAboveTerrain".into(), Value::Null);
            }
            it
        })
        .collect();
    let plan = json!({
        "fileType": "Plan",
        "groundStation": "quadpilot gcs",
        "version": 1,
        "geoFence": { "circles": [], "polygons": [], "version": 2 },
        "rallyPoints": { "points": [], "version": 2 },
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_PX4,
            "vehicleType": VEHICLE_QUADROTOR,
            "globalPlanAltitudeMode": ALT_MODE_RELATIVE,
            "cruiseSpeed": params::Param::MIS_CRUISE_SPEED.def().default,
            "hoverSpeed": params::Param::MIS_CRUISE_SPEED.def().default,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_m],
            "items": items,
        },
    });
    let mut s = serde_json::to_string_pretty(&plan).expect("a plan always serializes");
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mission::formats::check;
    use crate::mission::MissionItem;

    /// Written by QGroundControl 4.4 for a PX4 quadrotor (trimmed to the fields it writes).
    const QGC: &str = r#"{
    "fileType": "Plan",
    "geoFence": { "circles": [], "polygons": [], "version": 2 },
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 12,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            { "AMSLAltAboveTerrain": null, "Altitude": 1, "AltitudeMode": 1, "autoContinue": true,
              "command": 22, "doJumpId": 1, "frame": 3,
              "params": [0, 0, 0, null, 47.397742, 8.545594, 1], "type": "SimpleItem" },
            { "AMSLAltAboveTerrain": null, "Altitude": 1.5, "AltitudeMode": 1, "autoContinue": true,
              "command": 16, "doJumpId": 2, "frame": 3,
              "params": [0, 0, 0, null, 47.3977519, 8.5456, 1.5], "type": "SimpleItem" },
            { "autoContinue": true, "command": 19, "doJumpId": 3, "frame": 3,
              "params": [2, 0, 0, 1, 47.3977519, 8.5456, 1.2], "type": "SimpleItem" },
            { "autoContinue": true, "command": 21, "doJumpId": 4, "frame": 2,
              "params": [0, 0, 0, null, 0, 0, 0], "type": "SimpleItem" }
        ],
        "plannedHomePosition": [47.397742, 8.545594, 488.0],
        "vehicleType": 2,
        "version": 2
    },
    "rallyPoints": { "points": [], "version": 2 },
    "version": 1
}"#;

    #[test]
    fn reads_a_qgc_plan_and_writes_it_back_exactly() {
        let w = parse(QGC, "m.plan").unwrap();
        assert_eq!(w.items.len(), 4);
        assert_eq!(
            (w.items[1].x, w.items[1].y, w.items[1].z),
            (473977519, 85456000, 1.5)
        );
        assert!(w.items[1].param4.is_nan());
        assert_eq!(w.home.unwrap().alt_m, 488.0);
        let text = write(&w.items, &w.home.unwrap());
        let again = parse(&text, "again.plan").unwrap();
        for (a, b) in w.items.iter().zip(&again.items) {
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
        }
        assert_eq!(again.home, w.home);
        let v: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["mission"]["items"][1]["params"][4], json!(47.3977519));
        assert_eq!(v["mission"]["items"][1]["params"][3], Value::Null);
        assert_eq!(v["mission"]["items"][2]["params"][6], json!(1.2));
        let m = check(&w, None, "m.plan").unwrap();
        assert!(matches!(
            m.items()[2],
            MissionItem::Hold {
                duration_s: 2.0,
                at: Some(_)
            }
        ));
        assert!(matches!(m.items()[0], MissionItem::Takeoff { alt_m: 1.0 }));
    }

    #[test]
    fn refusals_name_the_json_path_and_reason() {
        let e = |text: &str| {
            parse(text, "p.plan")
                .and_then(|w| check(&w, None, "p.plan").map(|_| ()))
                .unwrap_err()
                .to_string()
        };
        let edit = |from: &str, to: &str| {
            assert!(QGC.contains(from), "{from}");
            e(&QGC.replacen(from, to, 1))
        };
        assert_eq!(
            edit(r#""command": 16,"#, r#""command": 4242,"#),
            "p.plan: mission.items[1]: item 1: unknown command 4242"
        );
        assert_eq!(
            edit(r#""command": 16,"#, r#""command": 183,"#),
            format!("p.plan: mission.items[1]: item 1: DO_SET_SERVO (183) is not a command this vehicle flies; it flies {}", crate::mission::formats::FLOWN_COMMANDS)
        );
        assert!(edit(r#""doJumpId": 2, "frame": 3,"#, r#""doJumpId": 2, "frame": 10,"#)
            .starts_with("p.plan: mission.items[1]: item 1: NAV_WAYPOINT in MAV_FRAME_GLOBAL_TERRAIN_ALT (10): frame not supported"));
        assert_eq!(
            edit(r#""command": 16, "doJumpId": 2,"#, r#""doJumpId": 2,"#),
            "p.plan: mission.items[1].command: missing field"
        );
        assert_eq!(
            edit("47.3977519, 8.5456, 1.5", "97.3977519, 8.5456, 1.5"),
            "p.plan: mission.items[1]: item 1: coordinate out of range: latitude 97.3977519 is outside [-90, 90] degrees"
        );
        assert_eq!(
            edit("47.3977519, 8.5456, 1.5", "47.4977519, 8.5456, 1.5"),
            "p.plan: mission.items[1]: item 1: waypoint must be finite and within 1000 m of home"
        );
        let items_start = QGC.find("\"items\": [").unwrap() + "\"items\": [".len();
        let items_end = QGC.find("\n        ],").unwrap();
        let empty = format!("{}{}", &QGC[..items_start], &QGC[items_end..]);
        assert_eq!(
            e(&empty),
            "p.plan: mission.items: the mission is empty: no items to fly"
        );
        assert_eq!(
            edit(r#""type": "SimpleItem" },
            { "autoContinue": true, "command": 21"#, r#""type": "ComplexItem", "complexItemType": "survey" },
            { "autoContinue": true, "command": 21"#),
            "p.plan: mission.items[2]: complex item 'survey' is not supported: only simple mission items are flown"
        );
        assert_eq!(
            edit(r#""fileType": "Plan""#, r#""fileType": "GeoFence""#),
            "p.plan: fileType: expected \"Plan\", found \"GeoFence\""
        );
        assert!(edit(
            r#""version": 2
    },"#,
            r#""version": 1
    },"#
        )
        .starts_with("p.plan: mission.version: mission version 1 is not read"));
        assert_eq!(
            edit(
                r#""plannedHomePosition": [47.397742, 8.545594, 488.0],"#,
                ""
            ),
            "p.plan: mission.plannedHomePosition: missing field"
        );
        assert!(edit(
            r#""polygons": []"#,
            r#""polygons": [{"polygon": [[1, 2]]}]"#
        )
        .starts_with("p.plan: geoFence.polygons: this vehicle has no geofence"));
        assert!(e("{ \"fileType\": \"Plan\",\n  \"version\": 1,\n  oops }")
            .starts_with("p.plan:3: not valid JSON"));
    }
}
