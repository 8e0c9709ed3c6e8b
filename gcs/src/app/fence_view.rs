//! The mission screen's geofence and rally points, as the vehicle holds them: each area
//! by the name a breach reports it by, with its size and place from home.

use link_protocol::mission::fence::{fence_from_items, rally_from_items, Shape};
use link_protocol::GeoOrigin;
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;

/// One line per fence area, the return point and the rally points; placed from `home`
/// when it is known, else counted.
pub fn fence_lines(
    fence: &[MISSION_ITEM_INT_DATA],
    rally: &[MISSION_ITEM_INT_DATA],
    home: Option<&GeoOrigin>,
) -> Vec<String> {
    let mut lines = Vec::new();
    let Some(home) = home else {
        lines.push(format!(
            "geofence: {} items, rally: {} points (placed once home is known)",
            fence.len(),
            rally.len()
        ));
        return lines;
    };
    let at = |n: f64, e: f64| format!("{n:.1} m N {e:.1} m E of home");
    match fence_from_items(fence, Some(home)) {
        Ok(plan) if plan.areas.is_empty() && plan.return_ned_m.is_none() => {
            lines.push("geofence: none".into())
        }
        Ok(plan) => {
            for a in &plan.areas {
                lines.push(match &a.shape {
                    Shape::Circle {
                        center_ne_m,
                        radius_m,
                    } => format!(
                        "{a}: radius {radius_m:.1} m at {}",
                        at(center_ne_m.x, center_ne_m.y)
                    ),
                    Shape::Polygon { vertices_ne_m } => {
                        format!("{a}: {} vertices", vertices_ne_m.len())
                    }
                });
            }
            if let Some(r) = plan.return_ned_m {
                lines.push(format!("fence return point at {}", at(r.x, r.y)));
            }
        }
        Err(r) => lines.push(format!("geofence item {}: {}", r.seq, r.why)),
    }
    match rally_from_items(rally, Some(home)) {
        Ok(points) => {
            for (i, p) in points.iter().enumerate() {
                lines.push(format!(
                    "rally point {}: {} at {:.1} m",
                    i + 1,
                    at(p.ne_m.x, p.ne_m.y),
                    p.alt_m
                ));
            }
        }
        Err(r) => lines.push(format!("rally point {}: {}", r.seq, r.why)),
    }
    lines
}
