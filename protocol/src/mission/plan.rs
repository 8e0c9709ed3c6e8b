//! QGroundControl `.plan` files (JSON): `fileType` "Plan", file `version` 1, a `mission`
//! object of `version` 2 with `items`, `plannedHomePosition` ([lat°, lon°, AMSL m]) and
//! `firmwareType`. Simple items (`"type": "SimpleItem"`) carry `command`, `frame`,
//! `params` (7 numbers, `null` for NaN; params 5–6 are degrees in global frames) and
//! `autoContinue`. Complex items (surveys, corridor and structure scans) are refused by
//! name. `geoFence` (circles, polygons, `breachReturn`) and `rallyPoints` are read into
//! fence and rally items as QGroundControl uploads them, and written back from them.

use super::file::MissionFileError;
use super::wire_mission::{
    error_at, f32_value, file_xy, is_global, item_from_numbers, Place, WireMission,
};
use crate::GeoOrigin;
use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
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
        fence: Vec::new(),
        rally: Vec::new(),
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
    if let Some(fence) = root.get("geoFence") {
        wire.fence = read_fence(&c, c.object(fence, "geoFence")?)?;
    }
    if let Some(rally) = root.get("rallyPoints") {
        wire.rally = read_rally(&c, c.object(rally, "rallyPoints")?)?;
    }
    Ok(wire)
}

/// A fence or rally item at `lat`, `lon` (degrees) in `frame`.
fn geo_item(
    command: MavCmd,
    frame: MavFrame,
    mission_type: MavMissionType,
    lat_lon: [f64; 2],
) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        command,
        frame,
        mission_type,
        autocontinue: 1,
        x: (lat_lon[0] * 1e7).round() as i32,
        y: (lat_lon[1] * 1e7).round() as i32,
        ..MISSION_ITEM_INT_DATA::DEFAULT
    }
}

/// `n` numbers at `path`, latitude and longitude in range.
fn coordinates<const N: usize>(
    c: &Ctx,
    v: &Value,
    path: &str,
) -> Result<[f64; N], MissionFileError> {
    let Value::Array(a) = v else {
        return Err(c.err(
            path,
            format!(
                "expected [latitude, longitude{}], found {}",
                if N == 3 { ", altitude" } else { "" },
                kind(v)
            ),
        ));
    };
    if a.len() != N {
        return Err(c.err(path, format!("expected {N} numbers, found {}", a.len())));
    }
    let mut out = [0.0; N];
    for (i, x) in a.iter().enumerate() {
        out[i] = c.number(x, &format!("{path}[{i}]"))?;
    }
    if out[0].abs() > 90.0 || out[1].abs() > 180.0 {
        return Err(c.err(
            path,
            format!("coordinate out of range: {}, {}", out[0], out[1]),
        ));
    }
    Ok(out)
}

fn inclusion(c: &Ctx, obj: &Map<String, Value>, path: &str) -> Result<bool, MissionFileError> {
    match c.get(obj, path, "inclusion")? {
        Value::Bool(b) => Ok(*b),
        other => Err(c.err(
            &join(path, "inclusion"),
            format!("expected true or false, found {other}"),
        )),
    }
}

/// QGC's `geoFence` (version 2) as fence items, in the order QGC uploads them: polygons,
/// circles, then the breach return point.
fn read_fence(
    c: &Ctx,
    fence: &Map<String, Value>,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionFileError> {
    use MavCmd::*;
    let mut items = Vec::new();
    #[allow(deprecated)]
    let global = MavFrame::MAV_FRAME_GLOBAL;
    let fence_type = MavMissionType::MAV_MISSION_TYPE_FENCE;
    let list = |key: &str| -> Result<Vec<Value>, MissionFileError> {
        match fence.get(key) {
            None => Ok(Vec::new()),
            Some(Value::Array(a)) => Ok(a.clone()),
            Some(other) => Err(c.err(
                &format!("geoFence.{key}"),
                format!("expected an array, found {}", kind(other)),
            )),
        }
    };
    for (i, p) in list("polygons")?.iter().enumerate() {
        let path = format!("geoFence.polygons[{i}]");
        let obj = c.object(p, &path)?;
        let command = if inclusion(c, obj, &path)? {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        } else {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
        };
        let vpath = join(&path, "polygon");
        let Value::Array(vertices) = c.get(obj, &path, "polygon")? else {
            return Err(c.err(&vpath, "expected an array of [latitude, longitude]"));
        };
        if vertices.len() < 3 {
            return Err(c.err(
                &vpath,
                format!(
                    "a polygon needs at least 3 vertices, found {}",
                    vertices.len()
                ),
            ));
        }
        for (k, v) in vertices.iter().enumerate() {
            let ll = coordinates::<2>(c, v, &format!("{vpath}[{k}]"))?;
            let mut it = geo_item(command, global, fence_type, ll);
            it.param1 = vertices.len() as f32;
            items.push(it);
        }
    }
    for (i, p) in list("circles")?.iter().enumerate() {
        let path = format!("geoFence.circles[{i}]");
        let obj = c.object(p, &path)?;
        let command = if inclusion(c, obj, &path)? {
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
        } else {
            MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        };
        let cpath = join(&path, "circle");
        let circle = c.object(c.get(obj, &path, "circle")?, &cpath)?;
        let ll = coordinates::<2>(c, c.get(circle, &cpath, "center")?, &join(&cpath, "center"))?;
        let radius = c.number(c.get(circle, &cpath, "radius")?, &join(&cpath, "radius"))?;
        let mut it = geo_item(command, global, fence_type, ll);
        it.param1 = radius as f32;
        items.push(it);
    }
    if let Some(r) = fence.get("breachReturn") {
        let p = coordinates::<3>(c, r, "geoFence.breachReturn")?;
        #[allow(deprecated)]
        let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
        let mut it = geo_item(
            MAV_CMD_NAV_FENCE_RETURN_POINT,
            rel,
            fence_type,
            [p[0], p[1]],
        );
        it.z = p[2] as f32;
        items.push(it);
    }
    for (i, it) in items.iter_mut().enumerate() {
        it.seq = i as u16;
    }
    Ok(items)
}

/// QGC's `rallyPoints` (version 2): [latitude, longitude, altitude above home] each.
fn read_rally(
    c: &Ctx,
    rally: &Map<String, Value>,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionFileError> {
    let points = match rally.get("points") {
        None => return Ok(Vec::new()),
        Some(Value::Array(a)) => a,
        Some(other) => {
            return Err(c.err(
                "rallyPoints.points",
                format!("expected an array, found {}", kind(other)),
            ))
        }
    };
    #[allow(deprecated)]
    let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    points
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let p = coordinates::<3>(c, v, &format!("rallyPoints.points[{i}]"))?;
            let mut it = geo_item(
                MavCmd::MAV_CMD_NAV_RALLY_POINT,
                rel,
                MavMissionType::MAV_MISSION_TYPE_RALLY,
                [p[0], p[1]],
            );
            it.seq = i as u16;
            it.z = p[2] as f32;
            Ok(it)
        })
        .collect()
}

/// Fence items as QGC's `geoFence` object: polygons (consecutive vertex runs), circles and
/// the breach return point.
fn fence_json(fence: &[MISSION_ITEM_INT_DATA]) -> Value {
    use MavCmd::*;
    let (mut polygons, mut circles, mut ret) = (vec![], vec![], None);
    let mut i = 0;
    while i < fence.len() {
        let m = &fence[i];
        let (lat, lon) = file_xy(m);
        match m.command {
            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                let n = (m.param1.max(1.0) as usize).min(fence.len() - i);
                let vertices: Vec<Value> = fence[i..i + n]
                    .iter()
                    .map(|v| {
                        let (a, b) = file_xy(v);
                        json!([a, b])
                    })
                    .collect();
                polygons.push(json!({
                    "inclusion": m.command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                    "polygon": vertices,
                    "version": 1,
                }));
                i += n;
                continue;
            }
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION | MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => circles
                .push(json!({
                    "circle": { "center": [lat, lon], "radius": number(m.param1) },
                    "inclusion": m.command == MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                    "version": 1,
                })),
            _ => ret = Some(json!([lat, lon, number(m.z)])),
        }
        i += 1;
    }
    let mut obj = json!({ "circles": circles, "polygons": polygons, "version": 2 });
    if let Some(r) = ret {
        obj.as_object_mut()
            .expect("an object")
            .insert("breachReturn".into(), r);
    }
    obj
}

fn rally_json(rally: &[MISSION_ITEM_INT_DATA]) -> Value {
    let points: Vec<Value> = rally
        .iter()
        .map(|m| {
            let (lat, lon) = file_xy(m);
            json!([lat, lon, number(m.z)])
        })
        .collect();
    json!({ "points": points, "version": 2 })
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
    write_plan(items, &[], &[], home)
}

/// The mission, fence and rally items as a QGroundControl plan, `home` its planned home.
pub fn write_plan(
    items: &[MISSION_ITEM_INT_DATA],
    fence: &[MISSION_ITEM_INT_DATA],
    rally: &[MISSION_ITEM_INT_DATA],
    home: &GeoOrigin,
) -> String {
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
        "geoFence": fence_json(fence),
        "rallyPoints": rally_json(rally),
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
        assert_eq!(
            edit(
                r#""polygons": []"#,
                r#""polygons": [{"inclusion": true, "polygon": [[1, 2]]}]"#
            ),
            "p.plan: geoFence.polygons[0].polygon: a polygon needs at least 3 vertices, found 1"
        );
        assert!(e("{ \"fileType\": \"Plan\",\n  \"version\": 1,\n  oops }")
            .starts_with("p.plan:3: not valid JSON"));
    }

    #[test]
    fn a_fence_and_rally_points_read_as_qgc_uploads_them_and_write_back_exactly() {
        let fenced = QGC
            .replace(
                r#""geoFence": { "circles": [], "polygons": [], "version": 2 },"#,
                r#""geoFence": { "circles": [ { "circle": { "center": [47.3977, 8.5456], "radius": 5.5 }, "inclusion": true, "version": 1 } ],
                  "polygons": [ { "inclusion": false, "polygon": [[47.39775, 8.5455], [47.39776, 8.5455], [47.39776, 8.5456]], "version": 1 } ],
                  "breachReturn": [47.39774, 8.54559, 2.5], "version": 2 },"#,
            )
            .replace(
                r#""rallyPoints": { "points": [], "version": 2 },"#,
                r#""rallyPoints": { "points": [[47.3978, 8.5457, 1.5], [47.3976, 8.5455, 3]], "version": 2 },"#,
            );
        let w = parse(&fenced, "f.plan").unwrap();
        use MavCmd::*;
        let cmds: Vec<_> = w
            .fence
            .iter()
            .map(|m| (m.seq, m.command, m.param1))
            .collect();
        let v = MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION;
        assert_eq!(
            cmds,
            [
                (0, v, 3.0),
                (1, v, 3.0),
                (2, v, 3.0),
                (3, MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 5.5),
                (4, MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0)
            ]
        );
        assert_eq!((w.fence[3].x, w.fence[3].y), (473977000, 85456000));
        assert_eq!(w.rally.len(), 2);
        assert_eq!((w.rally[1].x, w.rally[1].z), (473976000, 3.0));
        assert!(w
            .fence
            .iter()
            .all(|m| m.mission_type == MavMissionType::MAV_MISSION_TYPE_FENCE));
        let text = write_plan(&w.items, &w.fence, &w.rally, &w.home.unwrap());
        let again = parse(&text, "again.plan").unwrap();
        assert_eq!(format!("{:?}", again.fence), format!("{:?}", w.fence));
        assert_eq!(format!("{:?}", again.rally), format!("{:?}", w.rally));
        assert_eq!(
            write_plan(
                &again.items,
                &again.fence,
                &again.rally,
                &again.home.unwrap()
            ),
            text
        );
        // A fence item the vehicle would refuse is named before anything is sent.
        let bad = fenced.replace(r#""radius": 5.5"#, r#""radius": -1"#);
        let e = check(&parse(&bad, "b.plan").unwrap(), None, "b.plan").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("b.plan: geoFence: fence item 3: circle radius -1 m"),
            "{e}"
        );
    }
}
