//! Missions as data: the items, the checks every mission passes, and the file formats
//! (`.toml`, QGC `.plan`, QGC WPL `.waypoints`) and MISSION_ITEM_INT conversion. The
//! executor that flies them is the autopilot's (`autopilot::mission::MissionRunner`).

pub mod file;
pub mod formats;
pub mod items;
pub mod plan;
mod wire_mission;
pub mod wpl;

use nalgebra::{Vector2, Vector3};

/// Where a hold flies to before it starts timing (MAV_CMD_NAV_LOITER_TIME's location).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoldAt {
    /// North, east of home, m; `None` holds over the point where the item starts.
    pub ne_m: Option<Vector2<f64>>,
    /// Down, m (negative above): of home when `z_from_home`, else of the local origin.
    pub down_m: f64,
    /// `down_m` is measured from home, the take-off point, as the altitudes of
    /// MAV_FRAME_GLOBAL_RELATIVE_ALT are; else from the local frame's origin (LOCAL_NED).
    pub z_from_home: bool,
}

impl HoldAt {
    /// The point to hold at, for a vehicle whose setpoint is `from_ned_m`, with home
    /// (the take-off point) at `home_ned_m`.
    pub fn resolve(&self, from_ned_m: &Vector3<f64>, home_ned_m: &Vector3<f64>) -> Vector3<f64> {
        let ne = self.ne_m.unwrap_or(from_ned_m.xy());
        let base = if self.z_from_home { home_ned_m.z } else { 0.0 };
        Vector3::new(ne.x, ne.y, base + self.down_m)
    }
}

/// One mission item in the local NED frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MissionItem {
    /// Climb straight up to `alt_m` above the take-off point.
    Takeoff { alt_m: f64 },
    /// Hold for `duration_s` (MAV_CMD_NAV_LOITER_TIME): where the vehicle is, or, with
    /// `at`, at that point once it has flown there.
    Hold { duration_s: f64, at: Option<HoldAt> },
    /// Fly to `ned_m` (z is down; of home when `z_from_home`, else of the local origin),
    /// turn to `yaw_rad` if given, wait `hold_s` once there.
    Waypoint {
        ned_m: Vector3<f64>,
        z_from_home: bool,
        yaw_rad: Option<f64>,
        hold_s: f64,
        acceptance_m: Option<f64>,
    },
    /// Descend at the landing speed until the vehicle reports touchdown.
    Land,
    /// Fly level to `ne_m` (north, east of the origin, m), then land there
    /// (MAV_CMD_NAV_LAND with a location); or, when `None`, return to launch
    /// (MAV_CMD_NAV_RETURN_TO_LAUNCH): climb straight up to RTL_RETURN_ALT above home if
    /// lower, fly level to home (the take-off point), land.
    LandAt { ne_m: Option<Vector2<f64>> },
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MissionError {
    #[error("the mission is empty")]
    Empty,
    #[error("item {index}: {why}")]
    BadItem { index: usize, why: String },
    #[error("the mission has {count} items; at most {max} fit")]
    TooLong { count: usize, max: usize },
}

/// Largest mission accepted; fixed so the vehicle's memory use is bounded.
pub const MAX_ITEMS: usize = 256;

/// A checked, immutable list of items.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mission {
    items: Vec<MissionItem>,
}

impl Mission {
    pub fn new(items: Vec<MissionItem>) -> Result<Self, MissionError> {
        if items.is_empty() {
            return Err(MissionError::Empty);
        }
        if items.len() > MAX_ITEMS {
            return Err(MissionError::TooLong {
                count: items.len(),
                max: MAX_ITEMS,
            });
        }
        for (index, item) in items.iter().enumerate() {
            let bad = |why: &str| {
                Err(MissionError::BadItem {
                    index,
                    why: why.to_string(),
                })
            };
            match *item {
                MissionItem::Takeoff { alt_m }
                    if !(alt_m.is_finite() && alt_m > 0.0 && alt_m <= 100.0) =>
                {
                    return bad("take-off altitude must be in (0, 100] m")
                }
                MissionItem::Hold { duration_s, at } => {
                    if !(duration_s.is_finite() && (0.0..=3600.0).contains(&duration_s)) {
                        return bad("hold duration must be in [0, 3600] s");
                    }
                    if let Some(at) = at {
                        let ne = at.ne_m.unwrap_or_else(Vector2::zeros);
                        let p = Vector3::new(ne.x, ne.y, at.down_m);
                        if !p.iter().all(|v| v.is_finite()) || p.norm() > 1000.0 {
                            return bad("hold point must be finite and within 1000 m of home");
                        }
                        if at.down_m > 0.0 {
                            return bad("hold point is below the ground (z down must be <= 0)");
                        }
                    }
                }
                MissionItem::Waypoint {
                    ned_m,
                    yaw_rad,
                    hold_s,
                    acceptance_m,
                    ..
                } => {
                    if !ned_m.iter().all(|v| v.is_finite()) || ned_m.norm() > 1000.0 {
                        return bad("waypoint must be finite and within 1000 m of home");
                    }
                    if ned_m.z > 0.0 {
                        return bad("waypoint is below the ground (z down must be <= 0)");
                    }
                    if yaw_rad.is_some_and(|y| !y.is_finite()) {
                        return bad("yaw must be finite");
                    }
                    if !(hold_s.is_finite() && (0.0..=3600.0).contains(&hold_s)) {
                        return bad("hold time must be in [0, 3600] s");
                    }
                    if acceptance_m.is_some_and(|a| !(a.is_finite() && a > 0.0)) {
                        return bad("acceptance radius must be positive");
                    }
                }
                MissionItem::LandAt { ne_m: Some(ne) }
                    if !(ne.iter().all(|v| v.is_finite()) && ne.norm() <= 1000.0) =>
                {
                    return bad("landing point must be finite and within 1000 m of home")
                }
                _ => {}
            }
        }
        Ok(Mission { items })
    }

    pub fn items(&self) -> &[MissionItem] {
        &self.items
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_missions_are_refused_by_item() {
        assert_eq!(Mission::new(vec![]), Err(MissionError::Empty));
        let e = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Takeoff { alt_m: f64::NAN },
        ]);
        assert!(
            matches!(e, Err(MissionError::BadItem { index: 1, .. })),
            "{e:?}"
        );
        let below = MissionItem::Waypoint {
            ned_m: Vector3::new(0.0, 0.0, 1.0),
            z_from_home: false,
            yaw_rad: None,
            hold_s: 0.0,
            acceptance_m: None,
        };
        assert!(matches!(
            Mission::new(vec![below]),
            Err(MissionError::BadItem { index: 0, .. })
        ));
        let long = vec![
            MissionItem::Hold {
                duration_s: 1.0,
                at: None
            };
            MAX_ITEMS + 1
        ];
        assert!(matches!(
            Mission::new(long),
            Err(MissionError::TooLong { .. })
        ));
    }
}
