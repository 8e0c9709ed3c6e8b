//! Missions as data: the items, the checks every mission passes, and the file formats
//! (`.toml`, QGC `.plan`, QGC WPL `.waypoints`) and MISSION_ITEM_INT conversion. The
//! executor that flies them is the autopilot's (`autopilot::mission::MissionRunner`).

pub mod fence;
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
    /// MAV_CMD_DO_CHANGE_SPEED: the speed of the legs after it. `speed_type` is MAVLink's
    /// SPEED_TYPE as sent (0 air, 1 ground: both set the horizontal speed; 2 climb,
    /// 3 descent), kept so a download gives back what was uploaded.
    ChangeSpeed { speed_type: u8, speed: SpeedChange },
    /// MAV_CMD_NAV_DELAY: hold where the vehicle is for `delay_s`.
    Delay { delay_s: f64 },
    /// MAV_CMD_NAV_LOITER_UNLIM: hold forever (until the mode changes), at `at` once there,
    /// or where the item starts.
    LoiterUnlimited { at: Option<HoldAt> },
    /// MAV_CMD_CONDITION_YAW: turn in place to a heading (or by an angle when `relative`)
    /// at `rate_rad_s` (`None`: MIS_YAW_RATE).
    Yaw {
        angle_rad: f64,
        rate_rad_s: Option<f64>,
        direction: YawDirection,
        relative: bool,
    },
    /// MAV_CMD_DO_JUMP: go on at item `target`, `repeat` times, then go on past it.
    Jump { target: usize, repeat: u16 },
}

/// What a DO_CHANGE_SPEED does to the speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpeedChange {
    /// -1: no change.
    Keep,
    /// -2 (or 0): back to the default (the MIS_* parameter).
    Default,
    /// This speed, m/s.
    Set(f64),
}

impl SpeedChange {
    /// MAVLink's param2 (-1 no change, -2 default; 0 is read as default too, as MAVSDK and
    /// QGC leave it when the speed is cleared).
    pub fn from_param(v: f64) -> Self {
        if v == -1.0 {
            SpeedChange::Keep
        } else if v == -2.0 || v == 0.0 {
            SpeedChange::Default
        } else {
            SpeedChange::Set(v)
        }
    }

    pub fn to_param(self) -> f64 {
        match self {
            SpeedChange::Keep => -1.0,
            SpeedChange::Default => -2.0,
            SpeedChange::Set(v) => v,
        }
    }
}

/// SPEED_TYPE 2 and 3 set the climb and descent speed; 0 and 1 (and anything else a
/// planner sends) the horizontal speed.
pub const SPEED_TYPE_CLIMB: u8 = 2;
pub const SPEED_TYPE_DESCENT: u8 = 3;

/// Fastest speed a mission or a DO_CHANGE_SPEED may ask for, m/s.
pub const MAX_SPEED_M_S: f64 = 10.0;

/// Most repeats a DO_JUMP may ask for (PX4 has no bound; a bound keeps a mission finite).
pub const MAX_JUMP_REPEAT: u16 = 1000;

/// Which way CONDITION_YAW turns (its param3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum YawDirection {
    /// 0: the short way round (relative turns: the angle's sign).
    Shortest,
    /// 1: clockwise seen from above (heading increasing).
    Clockwise,
    /// -1: counter-clockwise.
    CounterClockwise,
}

impl YawDirection {
    pub fn from_param(v: f64) -> Option<Self> {
        match v {
            _ if v == 0.0 => Some(YawDirection::Shortest),
            _ if v == 1.0 => Some(YawDirection::Clockwise),
            _ if v == -1.0 => Some(YawDirection::CounterClockwise),
            _ => None,
        }
    }

    pub fn to_param(self) -> f64 {
        match self {
            YawDirection::Shortest => 0.0,
            YawDirection::Clockwise => 1.0,
            YawDirection::CounterClockwise => -1.0,
        }
    }
}

/// The signed turn, rad, from heading `from_rad` for a CONDITION_YAW of `angle_rad`.
pub fn yaw_turn(from_rad: f64, angle_rad: f64, direction: YawDirection, relative: bool) -> f64 {
    use std::f64::consts::{PI, TAU};
    if relative {
        return match direction {
            YawDirection::Shortest => angle_rad,
            YawDirection::Clockwise => angle_rad.abs(),
            YawDirection::CounterClockwise => -angle_rad.abs(),
        };
    }
    let cw = (angle_rad - from_rad).rem_euclid(TAU);
    match direction {
        YawDirection::Clockwise => cw,
        YawDirection::CounterClockwise if cw > 0.0 => cw - TAU,
        YawDirection::CounterClockwise => 0.0,
        YawDirection::Shortest if cw > PI => cw - TAU,
        YawDirection::Shortest => cw,
    }
}

/// Why a hold point cannot be flown, if it cannot.
fn hold_point_problem(at: &HoldAt) -> Option<&'static str> {
    let ne = at.ne_m.unwrap_or_else(Vector2::zeros);
    let p = Vector3::new(ne.x, ne.y, at.down_m);
    if !p.iter().all(|v| v.is_finite()) || p.norm() > 1000.0 {
        return Some("hold point must be finite and within 1000 m of home");
    }
    if at.down_m > 0.0 {
        return Some("hold point is below the ground (z down must be <= 0)");
    }
    None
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
                    if let Some(why) = at.as_ref().and_then(hold_point_problem) {
                        return bad(why);
                    }
                }
                MissionItem::LoiterUnlimited { at: Some(at) } => {
                    if let Some(why) = hold_point_problem(&at) {
                        return bad(why);
                    }
                }
                MissionItem::ChangeSpeed {
                    speed: SpeedChange::Set(v),
                    ..
                } if !(v.is_finite() && v > 0.0 && v <= MAX_SPEED_M_S) => {
                    return bad("speed must be in (0, 10] m/s, or -1 (no change) or -2 (default)")
                }
                MissionItem::Delay { delay_s }
                    if !(delay_s.is_finite() && (0.0..=3600.0).contains(&delay_s)) =>
                {
                    return bad("delay must be in [0, 3600] s")
                }
                MissionItem::Yaw {
                    angle_rad,
                    rate_rad_s,
                    ..
                } => {
                    if !(angle_rad.is_finite() && angle_rad.abs() <= std::f64::consts::TAU) {
                        return bad("yaw angle must be finite and within 360 deg");
                    }
                    if rate_rad_s.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
                        return bad("yaw rate must be positive (0 means the default)");
                    }
                }
                MissionItem::Jump { target, repeat } => {
                    if target >= items.len() {
                        return Err(MissionError::BadItem {
                            index,
                            why: format!(
                                "jump target {target} is past the last item ({})",
                                items.len() - 1
                            ),
                        });
                    }
                    if repeat > MAX_JUMP_REPEAT {
                        return bad("jump repeat count must be at most 1000");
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
