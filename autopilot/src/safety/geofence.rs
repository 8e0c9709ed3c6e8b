//! The geofence, pure: the uploaded areas (inclusion and exclusion circles and polygons,
//! in the local NED frame) and PX4's GF_MAX_HOR_DIST / GF_MAX_VER_DIST limits around home.
//! [`Geofence::check`] finds a breach, or a breach predicted where the vehicle would stop
//! braking at `brake_m_s2` from its velocity; [`Geofence::limit`] keeps Position mode's
//! setpoint inside, so a pilot's sticks cannot push the vehicle through. Allocation-free.

use crate::mission::PositionTarget;
use link_protocol::mission::fence::{AreaKind, FencePlan, RallyPoint, Shape};
use nalgebra::{Vector2, Vector3};
use params::{Param, ParamSet};

/// Position mode stops this far inside a boundary, m: the braking lag lands inside it.
pub const STICK_MARGIN_M: f64 = 0.5;

/// What a breach does (GF_ACTION, PX4's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FenceAction {
    /// 0: the fence is not checked.
    None,
    /// 1: said, nothing else.
    Warn,
    /// 2: hold where the vehicle is.
    Hold,
    /// 3: return (to the nearest rally point or home).
    Return,
    /// 4: motors off.
    Terminate,
    /// 5: land where it is.
    Land,
}

impl FenceAction {
    pub fn from_param(v: f64) -> Self {
        match v as i32 {
            0 => FenceAction::None,
            1 => FenceAction::Warn,
            3 => FenceAction::Return,
            4 => FenceAction::Terminate,
            5 => FenceAction::Land,
            _ => FenceAction::Hold,
        }
    }
}

/// The fence's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FenceConfig {
    pub action: FenceAction,
    /// GF_MAX_HOR_DIST, m from home; 0 off.
    pub max_hor_m: f64,
    /// GF_MAX_VER_DIST, m above home; 0 off.
    pub max_ver_m: f64,
    /// Braking the prediction and the stick limit assume (MPC_ACC_HOR), m/s².
    pub brake_m_s2: f64,
}

impl FenceConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        FenceConfig {
            action: FenceAction::from_param(p.get(Param::GF_ACTION)),
            max_hor_m: p.get(Param::GF_MAX_HOR_DIST),
            max_ver_m: p.get(Param::GF_MAX_VER_DIST),
            brake_m_s2: p.get(Param::MPC_ACC_HOR),
        }
    }
}

/// A boundary, named as the STATUSTEXT says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Boundary {
    /// An uploaded area: its kind, whether a circle, and its number among its kind (from 1).
    Area {
        kind: AreaKind,
        circle: bool,
        number: u16,
    },
    /// GF_MAX_HOR_DIST around home.
    MaxDistance,
    /// GF_MAX_VER_DIST above home.
    MaxHeight,
}

impl std::fmt::Display for Boundary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Boundary::Area {
                kind,
                circle,
                number,
            } => {
                let k = match kind {
                    AreaKind::Inclusion => "inclusion",
                    AreaKind::Exclusion => "exclusion",
                };
                let s = if *circle { "circle" } else { "polygon" };
                write!(f, "{k} {s} {number}")
            }
            Boundary::MaxDistance => f.write_str("maximum distance from home (GF_MAX_HOR_DIST)"),
            Boundary::MaxHeight => f.write_str("maximum height above home (GF_MAX_VER_DIST)"),
        }
    }
}

/// A breach: the boundary, and whether the vehicle is past it or would stop past it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Breach {
    pub boundary: Boundary,
    pub predicted: bool,
}

/// The fence in the local frame, with home for the limits around it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Geofence {
    plan: FencePlan,
}

/// Signed clearance of a point from a boundary, m (negative past it), and the direction
/// in which it shrinks fastest (unit; out of the allowed side).
type Clearance = (f64, Vector3<f64>);

fn horizontal(v: Vector2<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.y, 0.0)
}

/// Unit vector along `v`, or north when `v` is zero.
fn unit_or_north(v: Vector2<f64>) -> Vector2<f64> {
    let n = v.norm();
    if n > 1e-9 {
        v / n
    } else {
        Vector2::x()
    }
}

fn circle_clearance(p: Vector2<f64>, c: Vector2<f64>, r: f64, kind: AreaKind) -> Clearance {
    let d = p - c;
    let out = unit_or_north(d);
    match kind {
        AreaKind::Inclusion => (r - d.norm(), horizontal(out)),
        AreaKind::Exclusion => (d.norm() - r, horizontal(-out)),
    }
}

/// Crossing-number test (PX4's, W. R. Franklin's PNPOLY).
fn inside_polygon(p: Vector2<f64>, v: &[Vector2<f64>]) -> bool {
    let mut inside = false;
    let mut j = v.len() - 1;
    for i in 0..v.len() {
        let (a, b) = (v[i], v[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

fn polygon_clearance(p: Vector2<f64>, v: &[Vector2<f64>], kind: AreaKind) -> Clearance {
    let mut best = (f64::INFINITY, Vector2::zeros());
    for i in 0..v.len() {
        let (a, b) = (v[i], v[(i + 1) % v.len()]);
        let ab = b - a;
        let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
        let near = a + ab * t;
        let dist = (p - near).norm();
        if dist < best.0 {
            best = (dist, near);
        }
    }
    let inside = inside_polygon(p, v);
    // Out of the polygon is from the inside toward the nearest edge point.
    let out = if inside { best.1 - p } else { p - best.1 };
    let (dist, out) = (best.0, unit_or_north(out));
    match (kind, inside) {
        (AreaKind::Inclusion, true) => (dist, horizontal(out)),
        (AreaKind::Inclusion, false) => (-dist, horizontal(out)),
        (AreaKind::Exclusion, true) => (-dist, horizontal(-out)),
        (AreaKind::Exclusion, false) => (dist, horizontal(-out)),
    }
}

impl Geofence {
    pub fn new(plan: FencePlan) -> Self {
        Geofence { plan }
    }

    pub fn plan(&self) -> &FencePlan {
        &self.plan
    }

    /// The boundaries checked: every area, then the limits that are on.
    fn boundaries(
        &self,
        cfg: &FenceConfig,
    ) -> impl Iterator<Item = (Boundary, Option<usize>)> + '_ {
        let areas = self.plan.areas.iter().enumerate().map(|(i, a)| {
            let b = Boundary::Area {
                kind: a.kind,
                circle: matches!(a.shape, Shape::Circle { .. }),
                number: a.number as u16,
            };
            (b, Some(i))
        });
        let dist = (cfg.max_hor_m > 0.0).then_some((Boundary::MaxDistance, None));
        let height = (cfg.max_ver_m > 0.0).then_some((Boundary::MaxHeight, None));
        areas.chain(dist).chain(height)
    }

    fn clearance(
        &self,
        b: Boundary,
        area: Option<usize>,
        p: &Vector3<f64>,
        home: &Vector3<f64>,
        cfg: &FenceConfig,
    ) -> Clearance {
        match (b, area) {
            (_, Some(i)) => {
                let a = &self.plan.areas[i];
                match &a.shape {
                    Shape::Circle {
                        center_ne_m,
                        radius_m,
                    } => circle_clearance(p.xy(), *center_ne_m, *radius_m, a.kind),
                    Shape::Polygon { vertices_ne_m } => {
                        polygon_clearance(p.xy(), vertices_ne_m, a.kind)
                    }
                }
            }
            (Boundary::MaxHeight, _) => (cfg.max_ver_m - (home.z - p.z), -Vector3::z()),
            _ => circle_clearance(p.xy(), home.xy(), cfg.max_hor_m, AreaKind::Inclusion),
        }
    }

    /// The first boundary the vehicle at `pos` is past, else the first it would stop past
    /// braking at the configured rate from `vel` (when `predict`). Without a horizontal
    /// position (`horizontal` false) only the height limit is checked, as PX4 checks the
    /// fence only with position data.
    pub fn check(
        &self,
        pos: &Vector3<f64>,
        vel: &Vector3<f64>,
        home: &Vector3<f64>,
        cfg: &FenceConfig,
        predict: bool,
        horizontal: bool,
    ) -> Option<Breach> {
        if cfg.action == FenceAction::None {
            return None;
        }
        let speed = vel.norm();
        let stop = pos + vel * (speed / (2.0 * cfg.brake_m_s2.max(0.1)));
        let mut predicted = None;
        for (b, area) in self.boundaries(cfg) {
            if !horizontal && b != Boundary::MaxHeight {
                continue;
            }
            if self.clearance(b, area, pos, home, cfg).0 < 0.0 {
                return Some(Breach {
                    boundary: b,
                    predicted: false,
                });
            }
            if predict && predicted.is_none() && self.clearance(b, area, &stop, home, cfg).0 < 0.0 {
                predicted = Some(Breach {
                    boundary: b,
                    predicted: true,
                });
            }
        }
        predicted
    }

    /// Position mode's setpoint kept inside every boundary: the speed toward each is
    /// limited to what brakes to a stop [`STICK_MARGIN_M`] inside it, and the position
    /// setpoint is pulled back to that margin.
    pub fn limit(
        &self,
        target: &mut PositionTarget,
        pos: &Vector3<f64>,
        home: &Vector3<f64>,
        cfg: &FenceConfig,
    ) {
        if cfg.action == FenceAction::None {
            return;
        }
        for (b, area) in self.boundaries(cfg) {
            let (d, out) = self.clearance(b, area, pos, home, cfg);
            let room = (d - STICK_MARGIN_M).max(0.0);
            let v_max = (2.0 * cfg.brake_m_s2 * room).sqrt();
            let v_out = target.vel_ned_m_s.dot(&out);
            if v_out > v_max {
                target.vel_ned_m_s -= out * (v_out - v_max);
                let a_out = target.acc_ned_m_s2.dot(&out);
                if a_out > 0.0 {
                    target.acc_ned_m_s2 -= out * a_out;
                }
            }
            let (dt, out_t) = self.clearance(b, area, &target.pos_ned_m, home, cfg);
            if dt < STICK_MARGIN_M {
                target.pos_ned_m -= out_t * (STICK_MARGIN_M - dt);
            }
        }
    }
}

/// Where a return goes: the rally point nearest the vehicle when one is nearer than home
/// (north, east, and height above home), else `None` (home).
pub fn nearest_rally(
    rally: &[RallyPoint],
    pos: &Vector3<f64>,
    home: &Vector3<f64>,
) -> Option<RallyPoint> {
    let home_m = (home.xy() - pos.xy()).norm();
    rally
        .iter()
        .map(|r| ((r.ne_m - pos.xy()).norm(), r))
        .filter(|(d, _)| *d < home_m)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, r)| *r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use link_protocol::mission::fence::FenceArea;

    const CFG: FenceConfig = FenceConfig {
        action: FenceAction::Hold,
        max_hor_m: 0.0,
        max_ver_m: 0.0,
        brake_m_s2: 2.0,
    };

    fn fence(areas: Vec<(AreaKind, Shape)>) -> Geofence {
        let mut n = [0; 4];
        let areas = areas
            .into_iter()
            .map(|(kind, shape)| {
                let slot = 2 * (kind == AreaKind::Exclusion) as usize
                    + matches!(shape, Shape::Circle { .. }) as usize;
                n[slot] += 1;
                FenceArea {
                    kind,
                    shape,
                    number: n[slot],
                }
            })
            .collect();
        Geofence::new(FencePlan {
            areas,
            return_ned_m: None,
        })
    }

    fn circle(r: f64) -> Shape {
        Shape::Circle {
            center_ne_m: Vector2::zeros(),
            radius_m: r,
        }
    }

    fn square(half: f64, at: Vector2<f64>) -> Shape {
        Shape::Polygon {
            vertices_ne_m: [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .map(|(x, y)| at + Vector2::new(*x, *y) * half)
                .collect(),
        }
    }

    fn at(n: f64, e: f64) -> Vector3<f64> {
        Vector3::new(n, e, -1.0)
    }

    const STILL: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);
    const HOME: Vector3<f64> = Vector3::new(0.0, 0.0, 0.0);

    fn name(b: Option<Breach>) -> Option<(String, bool)> {
        b.map(|b| (b.boundary.to_string(), b.predicted))
    }

    #[test]
    fn breaches_of_circles_and_polygons_name_the_area() {
        let f = fence(vec![
            (AreaKind::Inclusion, circle(5.0)),
            (AreaKind::Exclusion, square(1.0, Vector2::new(2.0, 0.0))),
            (AreaKind::Exclusion, circle(0.5)),
        ]);
        let check = |p| name(f.check(&p, &STILL, &HOME, &CFG, true, true));
        assert_eq!(check(at(-1.0, -2.0)), None);
        assert_eq!(check(at(4.9, 0.0)), None);
        assert_eq!(
            check(at(5.1, 0.0)),
            Some(("inclusion circle 1".into(), false))
        );
        assert_eq!(
            check(at(0.0, -5.1)),
            Some(("inclusion circle 1".into(), false))
        );
        assert_eq!(
            check(at(2.5, 0.9)),
            Some(("exclusion polygon 1".into(), false))
        );
        assert_eq!(check(at(2.5, 1.1)), None);
        assert_eq!(
            check(at(0.0, 0.4)),
            Some(("exclusion circle 1".into(), false))
        );
        // GF_ACTION 0: not checked.
        let off = FenceConfig {
            action: FenceAction::None,
            ..CFG
        };
        assert_eq!(
            f.check(&at(9.0, 0.0), &STILL, &HOME, &off, true, true),
            None
        );
    }

    #[test]
    fn a_breach_is_predicted_where_braking_would_stop() {
        let f = fence(vec![(AreaKind::Inclusion, circle(5.0))]);
        // 2 m/s braking at 2 m/s² stops in 1 m: from 3.9 m it would stop at 4.9, from 4.1 at 5.1.
        let v = Vector3::new(2.0, 0.0, 0.0);
        assert_eq!(f.check(&at(3.9, 0.0), &v, &HOME, &CFG, true, true), None);
        assert_eq!(
            name(f.check(&at(4.1, 0.0), &v, &HOME, &CFG, true, true)),
            Some(("inclusion circle 1".into(), true))
        );
        // Flying inward is no breach; without prediction only the position counts.
        assert_eq!(f.check(&at(4.1, 0.0), &-v, &HOME, &CFG, true, true), None);
        assert_eq!(f.check(&at(4.1, 0.0), &v, &HOME, &CFG, false, true), None);
    }

    #[test]
    fn the_limits_around_home_and_no_position() {
        let f = Geofence::default();
        let cfg = FenceConfig {
            max_hor_m: 10.0,
            max_ver_m: 3.0,
            ..CFG
        };
        let home = Vector3::new(2.0, 0.0, -0.5);
        let check =
            |p: Vector3<f64>, horizontal| name(f.check(&p, &STILL, &home, &cfg, true, horizontal));
        assert_eq!(check(Vector3::new(11.9, 0.0, -1.0), true), None);
        let far = Vector3::new(12.1, 0.0, -1.0);
        assert_eq!(
            check(far, true),
            Some(("maximum distance from home (GF_MAX_HOR_DIST)".into(), false))
        );
        // 3.6 m above home.
        let high = Vector3::new(0.0, 0.0, -4.1);
        assert_eq!(
            check(high, true),
            Some(("maximum height above home (GF_MAX_VER_DIST)".into(), false))
        );
        // Without a position estimate the horizontal limit is not checked, the height still is.
        assert_eq!(check(far, false), None);
        assert_eq!(
            check(high, false).unwrap().0,
            "maximum height above home (GF_MAX_VER_DIST)"
        );
    }

    #[test]
    fn sticks_pushing_out_are_limited_to_a_stop_inside_the_margin() {
        let f = fence(vec![(AreaKind::Inclusion, circle(5.0))]);
        let push = |pos: Vector3<f64>, vel: Vector3<f64>| {
            let mut t = PositionTarget {
                pos_ned_m: pos + vel * 0.5,
                vel_ned_m_s: vel,
                acc_ned_m_s2: vel,
                yaw_rad: 0.0,
            };
            f.limit(&mut t, &pos, &HOME, &CFG);
            t
        };
        // Far inside: untouched.
        let t = push(at(0.0, 0.0), Vector3::new(2.0, 1.0, 0.0));
        assert_eq!(t.vel_ned_m_s, Vector3::new(2.0, 1.0, 0.0));
        // 1.5 m from the edge: at most sqrt(2·2·(1.5 − 0.5)) = 2 m/s outward.
        let t = push(at(3.5, 0.0), Vector3::new(3.0, 1.0, 0.0));
        assert!(
            (t.vel_ned_m_s - Vector3::new(2.0, 1.0, 0.0)).norm() < 1e-9,
            "{}",
            t.vel_ned_m_s
        );
        assert_eq!(t.acc_ned_m_s2.x, 0.0);
        // At the margin: no outward speed, the sideways stays, the setpoint stays inside it.
        let t = push(at(4.5, 0.0), Vector3::new(3.0, 1.0, 0.0));
        assert!(t.vel_ned_m_s.x.abs() < 1e-9 && t.vel_ned_m_s.y == 1.0);
        assert!(t.pos_ned_m.xy().norm() <= 4.5 + 1e-9, "{}", t.pos_ned_m);
        // Inward is free.
        let t = push(at(4.5, 0.0), Vector3::new(-3.0, 0.0, 0.0));
        assert_eq!(t.vel_ned_m_s.x, -3.0);
        // An exclusion area pushes the same way, from outside it.
        let ex = fence(vec![(
            AreaKind::Exclusion,
            square(1.0, Vector2::new(3.0, 0.0)),
        )]);
        let mut t = PositionTarget {
            pos_ned_m: at(1.8, 0.0),
            vel_ned_m_s: Vector3::new(2.0, 0.0, 0.0),
            acc_ned_m_s2: Vector3::zeros(),
            yaw_rad: 0.0,
        };
        ex.limit(&mut t, &at(1.5, 0.0), &HOME, &CFG);
        assert!(
            t.vel_ned_m_s.x.abs() < 1e-9 && (t.pos_ned_m.x - 1.5).abs() < 1e-9,
            "{t:?}"
        );
    }

    #[test]
    fn return_goes_to_the_nearest_rally_point_nearer_than_home() {
        let rally = [
            RallyPoint {
                ne_m: Vector2::new(10.0, 0.0),
                alt_m: 2.0,
            },
            RallyPoint {
                ne_m: Vector2::new(6.0, 6.0),
                alt_m: 3.0,
            },
        ];
        let home = Vector3::zeros();
        assert_eq!(nearest_rally(&rally, &at(9.0, 1.0), &home), Some(rally[0]));
        assert_eq!(nearest_rally(&rally, &at(6.0, 5.0), &home), Some(rally[1]));
        // Home is nearer than either.
        assert_eq!(nearest_rally(&rally, &at(1.0, 0.0), &home), None);
        assert_eq!(nearest_rally(&[], &at(9.0, 0.0), &home), None);
    }
}
