//! Geofence and rally points as the mission protocol carries them (mission_type FENCE and
//! RALLY), read into the local NED frame against the local origin on the globe:
//! - MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION / _EXCLUSION: a circle, param1 its radius, m;
//! - MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION: param1 the vertex count, the
//!   polygon's vertices in that many consecutive items;
//! - MAV_CMD_NAV_FENCE_RETURN_POINT: where a return from a breach may go (stored, returned);
//! - MAV_CMD_NAV_RALLY_POINT: a place a return may land instead of home.
//!
//! Fence items take GLOBAL (altitude unused, as QGroundControl sends them),
//! GLOBAL_RELATIVE_ALT or LOCAL_NED; rally points GLOBAL_RELATIVE_ALT or LOCAL_NED.

use super::items::ItemRefusal;
use crate::frame::FrameKind;
use crate::geo::GeoOrigin;
use mavlink::dialects::common::{MavCmd, MavMissionResult, MISSION_ITEM_INT_DATA};
use nalgebra::{Vector2, Vector3};

/// At most this many fence items and rally points are stored.
pub const MAX_FENCE_ITEMS: usize = 64;
pub const MAX_RALLY_POINTS: usize = 16;
/// Every fence point and rally point lies within this of the local origin, m.
pub const MAX_FENCE_DISTANCE_M: f64 = 1000.0;

/// Whether the vehicle must stay inside an area or out of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AreaKind {
    Inclusion,
    Exclusion,
}

/// An area's outline in the local frame, north-east, m.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    Circle {
        center_ne_m: Vector2<f64>,
        radius_m: f64,
    },
    /// A simple polygon (no edge crosses another), at least three vertices.
    Polygon { vertices_ne_m: Vec<Vector2<f64>> },
}

/// One fence area, with its number among the areas of its kind and shape (from 1), for
/// the names a breach is reported by: "inclusion circle 1".
#[derive(Clone, Debug, PartialEq)]
pub struct FenceArea {
    pub kind: AreaKind,
    pub shape: Shape,
    pub number: usize,
}

impl std::fmt::Display for FenceArea {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match self.kind {
            AreaKind::Inclusion => "inclusion",
            AreaKind::Exclusion => "exclusion",
        };
        let shape = match self.shape {
            Shape::Circle { .. } => "circle",
            Shape::Polygon { .. } => "polygon",
        };
        write!(f, "{kind} {shape} {}", self.number)
    }
}

/// An uploaded fence in the local frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FencePlan {
    pub areas: Vec<FenceArea>,
    /// The breach return point, north-east-down of the local origin (down of home), m.
    pub return_ned_m: Option<Vector3<f64>>,
}

/// A rally point: north, east of the local origin and height above home, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RallyPoint {
    pub ne_m: Vector2<f64>,
    pub alt_m: f64,
}

fn refusal(m: &MISSION_ITEM_INT_DATA, result: MavMissionResult, why: String) -> ItemRefusal {
    ItemRefusal {
        seq: m.seq,
        result,
        why: why.into(),
    }
}

/// North, east of the origin and height above home of an item's x, y, z.
fn item_point(
    m: &MISSION_ITEM_INT_DATA,
    origin: Option<&GeoOrigin>,
    amsl_ok: bool,
) -> Result<(Vector2<f64>, f64), ItemRefusal> {
    let frames = if amsl_ok {
        "fence items use GLOBAL, GLOBAL_RELATIVE_ALT or LOCAL_NED"
    } else {
        "rally points use GLOBAL_RELATIVE_ALT or LOCAL_NED"
    };
    let unsupported = || {
        refusal(
            m,
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            format!("frame not supported: {:?}: {frames}", m.frame),
        )
    };
    let kind = FrameKind::of(m.frame).map_err(|_| unsupported())?;
    let (x, y) = kind.int_xy(m.x, m.y);
    let (ne, alt_m) = match kind {
        FrameKind::LocalNed => (Vector2::new(x, y), -(m.z as f64)),
        FrameKind::GlobalAboveHome | FrameKind::GlobalAmsl
            if amsl_ok || kind == FrameKind::GlobalAboveHome =>
        {
            let o = origin.ok_or_else(|| {
                refusal(
                    m,
                    MavMissionResult::MAV_MISSION_DENIED,
                    "global frame but home is not known yet".into(),
                )
            })?;
            (o.to_ned(x, y, 0.0).xy(), m.z as f64)
        }
        _ => return Err(unsupported()),
    };
    if !(ne.iter().all(|v| v.is_finite()) && ne.norm() <= MAX_FENCE_DISTANCE_M) {
        return Err(refusal(
            m,
            MavMissionResult::MAV_MISSION_INVALID,
            format!("point must be within {MAX_FENCE_DISTANCE_M} m of home"),
        ));
    }
    Ok((ne, alt_m))
}

fn invalid(m: &MISSION_ITEM_INT_DATA, why: impl Into<String>) -> ItemRefusal {
    refusal(m, MavMissionResult::MAV_MISSION_INVALID, why.into())
}

/// Whether segments a-b and c-d cross (touching ends of neighbours excluded by the caller).
fn segments_cross(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>, d: Vector2<f64>) -> bool {
    let cross = |o: Vector2<f64>, p: Vector2<f64>, q: Vector2<f64>| (p - o).perp(&(q - o)).signum();
    cross(a, b, c) * cross(a, b, d) < 0.0 && cross(c, d, a) * cross(c, d, b) < 0.0
}

/// An uploaded fence list as areas in the local frame; the first refusal wins.
pub fn fence_from_items(
    items: &[MISSION_ITEM_INT_DATA],
    origin: Option<&GeoOrigin>,
) -> Result<FencePlan, ItemRefusal> {
    let mut plan = FencePlan::default();
    let mut counts = [0usize; 4];
    let mut i = 0;
    while i < items.len() {
        let m = &items[i];
        let kind = match m.command {
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION => AreaKind::Inclusion,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => AreaKind::Exclusion,
            MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT => {
                if plan.return_ned_m.is_some() {
                    return Err(invalid(m, "a second fence return point"));
                }
                let (ne, alt) = item_point(m, origin, true)?;
                plan.return_ned_m = Some(Vector3::new(ne.x, ne.y, -alt));
                i += 1;
                continue;
            }
            _ => {
                return Err(refusal(
                    m,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    format!("{:?} is not a fence item", m.command),
                ))
            }
        };
        let circle = matches!(
            m.command,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION | MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        );
        let slot = 2 * (kind == AreaKind::Exclusion) as usize + circle as usize;
        counts[slot] += 1;
        let shape = if circle {
            let radius_m = m.param1 as f64;
            if !(radius_m.is_finite() && radius_m > 0.0 && radius_m <= MAX_FENCE_DISTANCE_M) {
                return Err(invalid(
                    m,
                    format!("circle radius {radius_m} m must be above 0 and at most {MAX_FENCE_DISTANCE_M} m"),
                ));
            }
            i += 1;
            Shape::Circle {
                center_ne_m: item_point(m, origin, true)?.0,
                radius_m,
            }
        } else {
            let n = m.param1;
            if !(n >= 3.0 && n.fract() == 0.0 && n as usize <= items.len() - i) {
                return Err(invalid(
                    m,
                    format!("polygon vertex count {n} must be a whole number of at least 3, the items that follow"),
                ));
            }
            let n = n as usize;
            let mut vertices = Vec::with_capacity(n);
            for v in &items[i..i + n] {
                if v.command != m.command || v.param1 != m.param1 {
                    return Err(invalid(
                        v,
                        format!(
                            "polygon of {n} vertices starting at item {} ends early",
                            m.seq
                        ),
                    ));
                }
                vertices.push(item_point(v, origin, true)?.0);
            }
            for a in 0..n {
                for b in a + 2..n {
                    if a == 0 && b == n - 1 {
                        continue;
                    }
                    let (p, q) = (vertices[a], vertices[(a + 1) % n]);
                    let (r, s) = (vertices[b], vertices[(b + 1) % n]);
                    if segments_cross(p, q, r, s) {
                        return Err(invalid(m, "polygon edges cross each other"));
                    }
                }
            }
            let twice_area: f64 = (0..n)
                .map(|k| vertices[k].perp(&vertices[(k + 1) % n]))
                .sum();
            if twice_area.abs() < 1e-6 {
                return Err(invalid(m, "polygon has no area"));
            }
            i += n;
            Shape::Polygon {
                vertices_ne_m: vertices,
            }
        };
        plan.areas.push(FenceArea {
            kind,
            shape,
            number: counts[slot],
        });
    }
    Ok(plan)
}

/// An uploaded rally list as points in the local frame; the first refusal wins.
pub fn rally_from_items(
    items: &[MISSION_ITEM_INT_DATA],
    origin: Option<&GeoOrigin>,
) -> Result<Vec<RallyPoint>, ItemRefusal> {
    items
        .iter()
        .map(|m| {
            if m.command != MavCmd::MAV_CMD_NAV_RALLY_POINT {
                return Err(refusal(
                    m,
                    MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    format!("{:?} is not a rally point", m.command),
                ));
            }
            let (ne_m, alt_m) = item_point(m, origin, false)?;
            if !(alt_m.is_finite() && (0.0..=100.0).contains(&alt_m)) {
                return Err(invalid(
                    m,
                    format!("rally altitude {alt_m} m must be 0 to 100 m above home"),
                ));
            }
            Ok(RallyPoint { ne_m, alt_m })
        })
        .collect()
}

/// One stored item's numbers: frame, command, param1-4, x, y, z (NaN as null).
fn item_json(m: &MISSION_ITEM_INT_DATA) -> serde_json::Value {
    let f = |v: f32| {
        if v.is_finite() {
            serde_json::json!(super::formats::f32_value(v))
        } else {
            serde_json::Value::Null
        }
    };
    serde_json::json!([
        m.frame as u32,
        m.command as u32,
        f(m.param1),
        f(m.param2),
        f(m.param3),
        f(m.param4),
        m.x,
        m.y,
        f(m.z)
    ])
}

/// The stored fence and rally lists as the vehicle keeps them across restarts: each item's
/// frame, command, params and x/y/z exactly as uploaded.
pub fn lists_to_json(fence: &[MISSION_ITEM_INT_DATA], rally: &[MISSION_ITEM_INT_DATA]) -> String {
    let v = serde_json::json!({
        "fence": fence.iter().map(item_json).collect::<Vec<_>>(),
        "rally": rally.iter().map(item_json).collect::<Vec<_>>(),
    });
    let mut s = serde_json::to_string_pretty(&v).expect("numbers always serialize");
    s.push('\n');
    s
}

type Lists = (Vec<MISSION_ITEM_INT_DATA>, Vec<MISSION_ITEM_INT_DATA>);

/// [`lists_to_json`]'s text back as (fence, rally) items; the error names the problem.
pub fn lists_from_json(text: &str) -> Result<Lists, String> {
    use mavlink::dialects::common::{MavFrame, MavMissionType};
    use num_traits::FromPrimitive;
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))?;
    let list = |key: &str, mission_type| -> Result<Vec<MISSION_ITEM_INT_DATA>, String> {
        let Some(a) = v.get(key).and_then(|a| a.as_array()) else {
            return Err(format!("{key}: expected an array of items"));
        };
        a.iter()
            .enumerate()
            .map(|(i, it)| {
                let bad =
                    || format!("{key}[{i}]: expected [frame, command, p1, p2, p3, p4, x, y, z]");
                let n = it.as_array().filter(|n| n.len() == 9).ok_or_else(bad)?;
                let num = |k: usize| -> Result<f64, String> {
                    match &n[k] {
                        serde_json::Value::Null => Ok(f64::NAN),
                        x => x.as_f64().ok_or_else(bad),
                    }
                };
                let int = |k: usize| n[k].as_i64().ok_or_else(bad);
                Ok(MISSION_ITEM_INT_DATA {
                    seq: i as u16,
                    frame: MavFrame::from_i64(int(0)?).ok_or_else(bad)?,
                    command: MavCmd::from_i64(int(1)?).ok_or_else(bad)?,
                    param1: num(2)? as f32,
                    param2: num(3)? as f32,
                    param3: num(4)? as f32,
                    param4: num(5)? as f32,
                    x: i32::try_from(int(6)?).map_err(|_| bad())?,
                    y: i32::try_from(int(7)?).map_err(|_| bad())?,
                    z: num(8)? as f32,
                    autocontinue: 1,
                    mission_type,
                    ..MISSION_ITEM_INT_DATA::DEFAULT
                })
            })
            .collect()
    };
    Ok((
        list("fence", MavMissionType::MAV_MISSION_TYPE_FENCE)?,
        list("rally", MavMissionType::MAV_MISSION_TYPE_RALLY)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavFrame, MavMissionType};

    const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;

    fn item(
        seq: u16,
        command: MavCmd,
        p1: f32,
        north_m: f64,
        east_m: f64,
    ) -> MISSION_ITEM_INT_DATA {
        let (lat, lon, _) = HOME.to_global(&Vector3::new(north_m, east_m, 0.0));
        MISSION_ITEM_INT_DATA {
            seq,
            command,
            param1: p1,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            x: (lat * 1e7).round() as i32,
            y: (lon * 1e7).round() as i32,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
            ..MISSION_ITEM_INT_DATA::DEFAULT
        }
    }

    #[test]
    fn circles_and_polygons_read_into_the_local_frame_with_their_names() {
        use MavCmd::*;
        let v = MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION;
        let items = [
            item(0, MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 5.0, 1.0, 2.0),
            item(1, v, 3.0, 0.0, 0.0),
            item(2, v, 3.0, 2.0, 0.0),
            item(3, v, 3.0, 0.0, 2.0),
            item(4, MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 7.5, 0.0, 0.0),
            item(5, MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, -1.0, 0.0),
        ];
        let plan = fence_from_items(&items, Some(&HOME)).unwrap();
        assert_eq!(plan.areas.len(), 3);
        let Shape::Circle {
            center_ne_m,
            radius_m,
        } = plan.areas[0].shape
        else {
            panic!()
        };
        assert!(
            (center_ne_m - Vector2::new(1.0, 2.0)).norm() < 0.02,
            "{center_ne_m}"
        );
        assert_eq!(radius_m, 5.0);
        assert_eq!(plan.areas[1].to_string(), "exclusion polygon 1");
        assert_eq!(plan.areas[2].to_string(), "inclusion circle 2");
        assert!((plan.return_ned_m.unwrap().x + 1.0).abs() < 0.02);
    }

    #[test]
    fn bad_fences_are_refused_at_the_item_with_the_reason() {
        use MavCmd::*;
        let v = MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION;
        let short = [item(0, v, 3.0, 0.0, 0.0), item(1, v, 3.0, 2.0, 0.0)];
        let e = fence_from_items(&short, Some(&HOME)).unwrap_err();
        assert_eq!(
            (e.seq, e.result),
            (0, MavMissionResult::MAV_MISSION_INVALID)
        );
        // A bow tie: edges 0-1 and 2-3 cross.
        let bow = [
            item(0, v, 4.0, 0.0, 0.0),
            item(1, v, 4.0, 2.0, 2.0),
            item(2, v, 4.0, 2.0, 0.0),
            item(3, v, 4.0, 0.0, 2.0),
        ];
        let e = fence_from_items(&bow, Some(&HOME)).unwrap_err();
        assert!(e.why.contains("cross"), "{}", e.why);
        let e = fence_from_items(
            &[item(0, MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0.0, 0.0, 0.0)],
            Some(&HOME),
        )
        .unwrap_err();
        assert!(e.why.contains("radius"), "{}", e.why);
        let e = fence_from_items(&[item(0, MAV_CMD_NAV_WAYPOINT, 1.0, 0.0, 0.0)], Some(&HOME))
            .unwrap_err();
        assert_eq!(e.result, MavMissionResult::MAV_MISSION_UNSUPPORTED);
        let e = fence_from_items(
            &[item(0, MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 5.0, 0.0, 0.0)],
            None,
        )
        .unwrap_err();
        assert_eq!(e.result, MavMissionResult::MAV_MISSION_DENIED);
        let far = [item(
            3,
            MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            5.0,
            1500.0,
            0.0,
        )];
        assert_eq!(fence_from_items(&far, Some(&HOME)).unwrap_err().seq, 3);
    }

    #[test]
    fn stored_lists_read_back_exactly() {
        let mut c = item(0, MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 5.1, 1.0, 2.0);
        c.param2 = f32::NAN;
        c.frame = MavFrame::MAV_FRAME_LOCAL_NED;
        let mut r = item(0, MavCmd::MAV_CMD_NAV_RALLY_POINT, 0.0, 3.0, -4.0);
        r.mission_type = MavMissionType::MAV_MISSION_TYPE_RALLY;
        r.z = 2.3;
        let text = lists_to_json(&[c.clone()], &[r.clone()]);
        let (f, ra) = lists_from_json(&text).unwrap();
        c.autocontinue = 1;
        r.autocontinue = 1;
        assert_eq!(format!("{:?}", f), format!("{:?}", [c]));
        assert_eq!(format!("{:?}", ra), format!("{:?}", [r]));
        assert!(lists_from_json("{\"fence\": [[1]], \"rally\": []}")
            .unwrap_err()
            .starts_with("fence[0]: expected"));
    }

    #[test]
    fn rally_points_take_heights_above_home() {
        let mut r = item(0, MavCmd::MAV_CMD_NAV_RALLY_POINT, 0.0, 3.0, -4.0);
        r.frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
        r.z = 2.5;
        let pts = rally_from_items(&[r.clone()], Some(&HOME)).unwrap();
        assert!((pts[0].ne_m - Vector2::new(3.0, -4.0)).norm() < 0.02);
        assert_eq!(pts[0].alt_m, 2.5);
        r.frame = MavFrame::MAV_FRAME_GLOBAL;
        let e = rally_from_items(&[r], Some(&HOME)).unwrap_err();
        assert_eq!(e.result, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    }
}
