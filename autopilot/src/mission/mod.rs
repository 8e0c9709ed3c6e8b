//! Take-off / hold / waypoint / land sequencing, as a pure state machine: each tick it takes
//! the time and the estimated state and returns the position setpoint (with velocity and
//! acceleration feed-forward) and any progress events.
//!
//! Every move is a straight line flown on a trapezoidal velocity profile, so the setpoint
//! itself never steps: with the overdamped position loop this gives take-offs and landings
//! without overshoot.

// The data types and file formats live in the protocol crate, shared with the ground station.
pub use link_protocol::mission::{
    file, formats, plan, wpl, HoldAt, Mission, MissionError, MissionItem, MAX_ITEMS,
};

use nalgebra::Vector3;

/// Speeds and tolerances (parameters MIS_*).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionConfig {
    pub climb_speed_m_s: f64,
    pub land_speed_m_s: f64,
    pub cruise_speed_m_s: f64,
    pub accel_m_s2: f64,
    pub acceptance_m: f64,
    /// A take-off is reached when the altitude is this close, m (the report's 2 cm).
    pub takeoff_tolerance_m: f64,
    pub yaw_rate_rad_s: f64,
    /// A return to launch first climbs to this height above home if lower, m (RTL_RETURN_ALT).
    pub rtl_return_alt_m: f64,
}

/// The setpoint handed to the position controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PositionTarget {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub acc_ned_m_s2: Vector3<f64>,
    pub yaw_rad: f64,
}

impl PositionTarget {
    pub fn hold(pos_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        PositionTarget {
            pos_ned_m,
            vel_ned_m_s: Vector3::zeros(),
            acc_ned_m_s2: Vector3::zeros(),
            yaw_rad,
        }
    }
}

/// Estimated state the sequencer needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub yaw_rad: f64,
    /// The land detector's verdict.
    pub landed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionStatus {
    pub target: PositionTarget,
    /// Index of the item being flown.
    pub current: usize,
    /// Set on the tick an item is reached (MISSION_ITEM_REACHED).
    pub reached: Option<usize>,
    /// Descending to land: the caller disarms on touchdown.
    pub landing: bool,
    /// Every item is done.
    pub finished: bool,
}

/// Distance, speed and acceleration along a trapezoidal (or triangular) profile at time t.
pub fn trapezoid(dist_m: f64, v_max: f64, a_max: f64, t_s: f64) -> (f64, f64, f64) {
    if dist_m <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let t_acc = v_max / a_max;
    let (t_acc, v_peak) = if a_max * t_acc * t_acc > dist_m {
        let t = (dist_m / a_max).sqrt();
        (t, a_max * t)
    } else {
        (t_acc, v_max)
    };
    let d_acc = 0.5 * a_max * t_acc * t_acc;
    let t_cruise = (dist_m - 2.0 * d_acc) / v_peak;
    let t_total = 2.0 * t_acc + t_cruise;
    let t = t_s.max(0.0);
    if t < t_acc {
        (0.5 * a_max * t * t, a_max * t, a_max)
    } else if t < t_acc + t_cruise {
        (d_acc + v_peak * (t - t_acc), v_peak, 0.0)
    } else if t < t_total {
        let r = t_total - t;
        (dist_m - 0.5 * a_max * r * r, a_max * r, -a_max)
    } else {
        (dist_m, 0.0, 0.0)
    }
}

/// A straight move from `from` to `to` started at `t0`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Leg {
    from: Vector3<f64>,
    to: Vector3<f64>,
    speed_m_s: f64,
    t0_us: u64,
    yaw_from: f64,
    yaw_to: f64,
}

impl Leg {
    fn target(&self, now_us: u64, accel: f64, yaw_rate: f64) -> (PositionTarget, bool) {
        let t = now_us.saturating_sub(self.t0_us) as f64 * 1e-6;
        let delta = self.to - self.from;
        let dist = delta.norm();
        let dir = if dist > 1e-9 {
            delta / dist
        } else {
            Vector3::zeros()
        };
        let (s, v, a) = trapezoid(dist, self.speed_m_s, accel, t);
        let dyaw = wrap_pi(self.yaw_to - self.yaw_from);
        let yaw_done = (yaw_rate * t).min(dyaw.abs());
        let yaw = wrap_pi(self.yaw_from + yaw_done * dyaw.signum());
        let done = s >= dist && yaw_done >= dyaw.abs();
        (
            PositionTarget {
                pos_ned_m: self.from + dir * s,
                vel_ned_m_s: dir * v,
                acc_ned_m_s2: dir * a,
                yaw_rad: yaw,
            },
            done,
        )
    }
}

fn wrap_pi(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Flying the leg toward the item's target.
    Moving(Leg),
    /// Target reached; holding until `until_us`.
    Holding {
        target: PositionTarget,
        until_us: u64,
    },
    /// Descending below the ground until touchdown is reported.
    Landing(Leg),
    /// A return to launch climbing to its return altitude before it flies home.
    Climbing(Leg),
    Finished(PositionTarget),
}

/// Runs a mission (or a single take-off or land command) item by item.
#[derive(Clone, Debug)]
pub struct MissionRunner {
    mission: Mission,
    index: usize,
    phase: Phase,
    cfg: MissionConfig,
    /// Where the take-off started: altitudes are above it.
    home_ned_m: Vector3<f64>,
}

impl MissionRunner {
    /// Starts `mission` from the current state; `home_ned_m` is the take-off point.
    pub fn start(
        mission: Mission,
        cfg: MissionConfig,
        nav: &NavState,
        home_ned_m: Vector3<f64>,
        now_us: u64,
    ) -> Self {
        let hold = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
        let mut runner = MissionRunner {
            mission,
            index: 0,
            phase: Phase::Finished(hold),
            cfg,
            home_ned_m,
        };
        runner.enter(0, hold, now_us);
        runner
    }

    pub fn set_config(&mut self, cfg: MissionConfig) {
        self.cfg = cfg;
    }

    pub fn current(&self) -> usize {
        self.index
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    fn enter(&mut self, index: usize, from: PositionTarget, now_us: u64) {
        self.index = index;
        let Some(item) = self.mission.items().get(index).copied() else {
            self.phase = Phase::Finished(PositionTarget::hold(from.pos_ned_m, from.yaw_rad));
            return;
        };
        let leg = |to: Vector3<f64>, speed: f64, yaw_to: f64| Leg {
            from: from.pos_ned_m,
            to,
            speed_m_s: speed,
            t0_us: now_us,
            yaw_from: from.yaw_rad,
            yaw_to,
        };
        self.phase = match item {
            MissionItem::Takeoff { alt_m } => {
                let to = Vector3::new(
                    from.pos_ned_m.x,
                    from.pos_ned_m.y,
                    self.home_ned_m.z - alt_m,
                );
                Phase::Moving(leg(to, self.cfg.climb_speed_m_s, from.yaw_rad))
            }
            MissionItem::Hold { at: Some(at), .. } => {
                let to = at.resolve(&from.pos_ned_m, &self.home_ned_m);
                let horizontal = (to - from.pos_ned_m).xy().norm();
                let vertical = (to.z - from.pos_ned_m.z).abs();
                Phase::Moving(leg(to, self.leg_speed(horizontal, vertical), from.yaw_rad))
            }
            MissionItem::Hold {
                duration_s,
                at: None,
            } => Phase::Holding {
                target: PositionTarget::hold(from.pos_ned_m, from.yaw_rad),
                until_us: now_us + (duration_s * 1e6) as u64,
            },
            MissionItem::Waypoint {
                ned_m,
                yaw_rad,
                z_from_home,
                ..
            } => {
                let base = if z_from_home { self.home_ned_m.z } else { 0.0 };
                let ned_m = Vector3::new(ned_m.x, ned_m.y, base + ned_m.z);
                let horizontal = (ned_m - from.pos_ned_m).xy().norm();
                let vertical = (ned_m.z - from.pos_ned_m.z).abs();
                let speed = self.leg_speed(horizontal, vertical);
                Phase::Moving(leg(ned_m, speed, yaw_rad.unwrap_or(from.yaw_rad)))
            }
            MissionItem::Land => self.landing(from, now_us),
            MissionItem::LandAt { ne_m: None }
                if from.pos_ned_m.z > self.home_ned_m.z - self.cfg.rtl_return_alt_m + 1e-6 =>
            {
                let mut to = from.pos_ned_m;
                to.z = self.home_ned_m.z - self.cfg.rtl_return_alt_m;
                Phase::Climbing(leg(to, self.cfg.climb_speed_m_s, from.yaw_rad))
            }
            MissionItem::LandAt { ne_m } => {
                let ne = ne_m.unwrap_or(self.home_ned_m.xy());
                let to = Vector3::new(ne.x, ne.y, from.pos_ned_m.z);
                Phase::Moving(leg(to, self.cfg.cruise_speed_m_s, from.yaw_rad))
            }
        };
    }

    /// The descent from `from` straight down until touchdown.
    fn landing(&self, from: PositionTarget, now_us: u64) -> Phase {
        // Aim 1 m below the ground: touchdown, not the setpoint, ends the descent.
        let to = Vector3::new(from.pos_ned_m.x, from.pos_ned_m.y, self.home_ned_m.z + 1.0);
        Phase::Landing(Leg {
            from: from.pos_ned_m,
            to,
            speed_m_s: self.cfg.land_speed_m_s,
            t0_us: now_us,
            yaw_from: from.yaw_rad,
            yaw_to: from.yaw_rad,
        })
    }

    /// Speed of a leg with these horizontal and vertical extents, m/s.
    fn leg_speed(&self, horizontal_m: f64, vertical_m: f64) -> f64 {
        // The slower of cruise and climb speed sets the pace of a slanted leg.
        if vertical_m > 1e-6 && horizontal_m > 1e-6 {
            let len = (horizontal_m * horizontal_m + vertical_m * vertical_m).sqrt();
            (self.cfg.cruise_speed_m_s * len / horizontal_m)
                .min(self.cfg.climb_speed_m_s * len / vertical_m)
        } else if vertical_m > 1e-6 {
            self.cfg.climb_speed_m_s
        } else {
            self.cfg.cruise_speed_m_s
        }
    }

    pub fn update(&mut self, nav: &NavState, now_us: u64) -> MissionStatus {
        let mut reached = None;
        let (a, yr) = (self.cfg.accel_m_s2, self.cfg.yaw_rate_rad_s);
        let target = match self.phase {
            Phase::Moving(leg) => {
                let (target, done) = leg.target(now_us, a, yr);
                let arrived = match self.mission.items()[self.index] {
                    MissionItem::Takeoff { .. } => {
                        (nav.pos_ned_m.z - leg.to.z).abs() <= self.cfg.takeoff_tolerance_m
                    }
                    MissionItem::Waypoint {
                        acceptance_m: Some(r),
                        ..
                    } => (nav.pos_ned_m - leg.to).norm() <= r,
                    _ => (nav.pos_ned_m - leg.to).norm() <= self.cfg.acceptance_m,
                };
                let over_landing_point =
                    matches!(self.mission.items()[self.index], MissionItem::LandAt { .. });
                if done && arrived && over_landing_point {
                    self.phase = self.landing(target, now_us);
                } else if done && arrived {
                    let (hold_s, is_hold) = match self.mission.items()[self.index] {
                        MissionItem::Waypoint { hold_s, .. } => (hold_s, false),
                        MissionItem::Hold { duration_s, .. } => (duration_s, true),
                        _ => (0.0, false),
                    };
                    // A located hold is reached when its time is up, as one in place.
                    if !is_hold {
                        reached = Some(self.index);
                    }
                    if is_hold || hold_s > 0.0 {
                        self.phase = Phase::Holding {
                            target,
                            until_us: now_us + (hold_s * 1e6) as u64,
                        };
                    } else {
                        self.enter(self.index + 1, target, now_us);
                    }
                }
                target
            }
            Phase::Holding { target, until_us } => {
                if now_us >= until_us {
                    if matches!(self.mission.items()[self.index], MissionItem::Hold { .. }) {
                        reached = Some(self.index);
                    }
                    self.enter(self.index + 1, target, now_us);
                }
                target
            }
            Phase::Landing(leg) => {
                let (mut target, _) = leg.target(now_us, a, yr);
                if nav.landed {
                    reached = Some(self.index);
                    target = PositionTarget::hold(nav.pos_ned_m, nav.yaw_rad);
                    self.enter(self.index + 1, target, now_us);
                }
                target
            }
            Phase::Climbing(leg) => {
                let (target, done) = leg.target(now_us, a, yr);
                if done && (nav.pos_ned_m - leg.to).norm() <= self.cfg.acceptance_m {
                    let home = Vector3::new(self.home_ned_m.x, self.home_ned_m.y, leg.to.z);
                    self.phase = Phase::Moving(Leg {
                        from: target.pos_ned_m,
                        to: home,
                        speed_m_s: self.cfg.cruise_speed_m_s,
                        t0_us: now_us,
                        yaw_from: target.yaw_rad,
                        yaw_to: target.yaw_rad,
                    });
                }
                target
            }
            Phase::Finished(target) => target,
        };
        MissionStatus {
            target,
            current: self.index.min(self.mission.len().saturating_sub(1)),
            reached,
            landing: matches!(self.phase, Phase::Landing(_)),
            finished: matches!(self.phase, Phase::Finished(_)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn cfg() -> MissionConfig {
        MissionConfig {
            climb_speed_m_s: 0.5,
            land_speed_m_s: 0.2,
            cruise_speed_m_s: 0.5,
            accel_m_s2: 1.0,
            acceptance_m: 0.05,
            takeoff_tolerance_m: 0.02,
            yaw_rate_rad_s: 1.0,
            rtl_return_alt_m: 0.5,
        }
    }

    fn ground() -> NavState {
        NavState {
            pos_ned_m: Vector3::zeros(),
            vel_ned_m_s: Vector3::zeros(),
            yaw_rad: 0.0,
            landed: true,
        }
    }

    #[test]
    fn trapezoid_reaches_distance_with_bounded_speed() {
        let mut prev = 0.0;
        for i in 0..=400 {
            let (s, v, _) = trapezoid(1.0, 0.5, 1.0, i as f64 * 0.01);
            assert!(s >= prev - 1e-12 && v <= 0.5 + 1e-12);
            prev = s;
        }
        assert_eq!(trapezoid(1.0, 0.5, 1.0, 2.5), (1.0, 0.0, 0.0));
        // Short move: triangular profile, peak below v_max.
        let (_, v, _) = trapezoid(0.04, 0.5, 1.0, 0.2);
        assert!((v - 0.2).abs() < 1e-12);
        // 0.4 m at 0.5 m/s and 1 m/s²: 0.5 s ramps plus 0.3 s cruise.
        assert_eq!(trapezoid(0.4, 0.5, 1.0, 1.3).0, 0.4);
        assert!(trapezoid(0.4, 0.5, 1.0, 1.29).0 < 0.4);
    }

    #[test]
    fn takeoff_hold_land_sequence() {
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 0.4 },
            MissionItem::Hold {
                duration_s: 2.0,
                at: None,
            },
            MissionItem::Land,
        ])
        .unwrap();
        let mut nav = ground();
        let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
        let mut reached = vec![];
        let mut t = 0u64;
        let mut finished_at = None;
        while t < 20_000_000 {
            let st = r.update(&nav, t);
            // A perfect follower.
            nav.pos_ned_m = st.target.pos_ned_m;
            nav.landed = nav.pos_ned_m.z >= 0.0;
            if let Some(i) = st.reached {
                reached.push((i, t));
            }
            if st.finished {
                finished_at = Some(t);
                break;
            }
            assert!(
                st.target.pos_ned_m.z >= -0.4 - 1e-12,
                "no overshoot of the set altitude"
            );
            assert!(st.target.vel_ned_m_s.z <= 0.2 + 1e-12 || st.current == 0);
            t += 10_000;
        }
        assert_eq!(
            reached.iter().map(|r| r.0).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
        // Take-off 1.3 s, hold 2 s, land 0.4 m at 0.2 m/s with 0.2 s ramps: ≈ 2.2 s.
        let hold_time = (reached[1].1 - reached[0].1) as f64 * 1e-6;
        assert!((hold_time - 2.0).abs() < 0.011, "{hold_time}");
        assert!(finished_at.unwrap() < 6_000_000);
    }

    #[test]
    fn waypoint_turns_yaw_and_waits_for_acceptance() {
        let m = Mission::new(vec![MissionItem::Waypoint {
            ned_m: Vector3::new(1.0, 0.0, -1.0),
            z_from_home: false,
            yaw_rad: Some(std::f64::consts::FRAC_PI_2),
            hold_s: 0.0,
            acceptance_m: Some(0.1),
        }])
        .unwrap();
        let mut nav = ground();
        nav.landed = false;
        let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
        // The vehicle is stuck at the start: the item must not complete.
        for t in (0..10_000_000).step_by(10_000) {
            assert!(r.update(&nav, t).reached.is_none());
        }
        let st = r.update(&nav, 10_000_000);
        assert!((st.target.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        nav.pos_ned_m = Vector3::new(0.95, 0.0, -1.0);
        assert_eq!(r.update(&nav, 10_010_000).reached, Some(0));
    }

    #[test]
    fn located_hold_flies_there_then_holds() {
        let at = HoldAt {
            ne_m: Some(Vector2::new(1.1, 0.0)),
            down_m: -1.2,
            z_from_home: false,
        };
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 0.5 },
            MissionItem::Hold {
                duration_s: 2.0,
                at: Some(at),
            },
            MissionItem::Hold {
                duration_s: 1.0,
                at: Some(HoldAt {
                    ne_m: None,
                    down_m: -0.8,
                    z_from_home: true,
                }),
            },
        ])
        .unwrap();
        // The take-off point is 5 cm below the local origin.
        let home = Vector3::new(0.0, 0.0, 0.05);
        let mut nav = ground();
        nav.pos_ned_m = home;
        let mut r = MissionRunner::start(m, cfg(), &nav, home, 0);
        let (mut t, mut reached) = (0u64, vec![]);
        let mut arrived_at = None;
        while t < 30_000_000 {
            let st = r.update(&nav, t);
            nav.pos_ned_m = st.target.pos_ned_m;
            if let Some(i) = st.reached {
                reached.push((i, t, nav.pos_ned_m));
            }
            let point = Vector3::new(1.1, 0.0, -1.2);
            if st.current == 1 && arrived_at.is_none() && (nav.pos_ned_m - point).norm() < 1e-9 {
                arrived_at = Some(t);
            }
            if st.finished {
                break;
            }
            t += 10_000;
        }
        assert_eq!(reached.len(), 3, "{reached:?}");
        // Item 1 is reached 2 s after arriving at its point, and held there.
        let (_, t1, p1) = reached[1];
        assert!((p1 - Vector3::new(1.1, 0.0, -1.2)).norm() < 1e-9, "{p1}");
        let held_s = (t1 - arrived_at.unwrap()) as f64 * 1e-6;
        assert!((held_s - 2.0).abs() < 0.011, "{held_s}");
        // Item 2 descends straight down to 0.8 m above home, over the same point.
        assert!(
            (reached[2].2 - Vector3::new(1.1, 0.0, -0.75)).norm() < 1e-9,
            "{}",
            reached[2].2
        );
        let far = HoldAt {
            ne_m: Some(Vector2::new(2000.0, 0.0)),
            down_m: -1.0,
            z_from_home: false,
        };
        assert!(matches!(
            Mission::new(vec![MissionItem::Hold {
                duration_s: 1.0,
                at: Some(far)
            }]),
            Err(MissionError::BadItem { index: 0, .. })
        ));
    }

    #[test]
    fn rtl_and_located_landings_fly_level_then_descend() {
        let m = Mission::new(vec![
            MissionItem::Takeoff { alt_m: 1.0 },
            MissionItem::Waypoint {
                ned_m: Vector3::new(2.0, 1.0, -1.0),
                z_from_home: false,
                yaw_rad: None,
                hold_s: 0.0,
                acceptance_m: None,
            },
            MissionItem::LandAt { ne_m: None },
        ])
        .unwrap();
        let home = Vector3::new(0.3, -0.2, 0.0);
        let mut nav = ground();
        nav.pos_ned_m = home;
        let mut r = MissionRunner::start(m, cfg(), &nav, home, 0);
        let (mut t, mut landing_from) = (0u64, None);
        loop {
            let st = r.update(&nav, t);
            nav.pos_ned_m = st.target.pos_ned_m;
            nav.landed = nav.pos_ned_m.z >= 0.0;
            if st.landing && landing_from.is_none() {
                landing_from = Some(nav.pos_ned_m);
            }
            if st.current == 2 && !st.landing && !st.finished {
                assert!(
                    (nav.pos_ned_m.z + 1.0).abs() < 1e-9,
                    "level: {}",
                    nav.pos_ned_m
                );
            }
            if st.finished {
                break;
            }
            t += 10_000;
            assert!(t < 60_000_000);
        }
        // Back over the take-off point, at the height flown, before descending; down there.
        let p = landing_from.unwrap();
        assert!(
            (p - Vector3::new(0.3, -0.2, -1.0)).norm() < 0.05 + 1e-9,
            "{p}"
        );
        assert!((nav.pos_ned_m.xy() - home.xy()).norm() < 0.05 + 1e-9);

        let far = MissionItem::LandAt {
            ne_m: Some(Vector2::new(0.0, 1500.0)),
        };
        assert!(matches!(
            Mission::new(vec![far]),
            Err(MissionError::BadItem { index: 0, .. })
        ));
    }

    #[test]
    fn yaw_takes_the_short_way_round() {
        assert!(
            (wrap_pi(3.0 * std::f64::consts::PI / 2.0) + std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
        let leg = Leg {
            from: Vector3::zeros(),
            to: Vector3::zeros(),
            speed_m_s: 1.0,
            t0_us: 0,
            yaw_from: 170f64.to_radians(),
            yaw_to: -170f64.to_radians(),
        };
        let (t, _) = leg.target(100_000, 1.0, 1.0);
        assert!(
            t.yaw_rad > 170f64.to_radians() || t.yaw_rad < -170f64.to_radians(),
            "{}",
            t.yaw_rad
        );
    }
}
