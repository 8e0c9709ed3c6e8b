use super::*;
use nalgebra::Vector2;

fn cfg() -> MissionConfig {
    MissionConfig {
        rtl_return_alt_m: 0.5,
        ..MissionConfig::SLOW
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
fn smoothed_profile_is_consistent_and_jerk_limited() {
    // 1 m at 0.5 m/s and 1 m/s², acceleration ramped over 0.5 s (jerk 2 m/s³); a 4 cm
    // move (triangular) too. Speed is the slope of distance and acceleration the slope of
    // speed; both start and end at rest, and the move ends 0.5 s after the trapezoid.
    for (dist, t_end) in [(1.0, 2.5 + 0.5), (0.04, 0.4 + 0.5)] {
        let dt = 1e-3;
        let at = |t: f64| smooth_trapezoid(dist, 0.5, 1.0, 0.5, t);
        let mut prev = at(0.0);
        assert_eq!(prev, (0.0, 0.0, 0.0));
        for i in 1..=((t_end + 0.5) / dt) as usize {
            let t = i as f64 * dt;
            let now = at(t);
            assert!(
                ((now.0 - prev.0) / dt - 0.5 * (now.1 + prev.1)).abs() < 1e-6,
                "{dist} m at {t} s: speed"
            );
            assert!(
                ((now.1 - prev.1) / dt - 0.5 * (now.2 + prev.2)).abs() < 1e-6,
                "{dist} m at {t} s: acceleration"
            );
            assert!(
                (now.2 - prev.2).abs() <= 2.0 * dt + 1e-9,
                "{dist} m at {t} s: jerk"
            );
            assert!(now.1 <= 0.5 + 1e-12 && now.2.abs() <= 1.0 + 1e-12);
            assert!(now.0 >= prev.0 - 1e-12 && now.0 <= dist + 1e-12);
            prev = now;
        }
        assert_eq!(at(t_end), (dist, 0.0, 0.0));
        assert!(at(t_end - 0.01).0 < dist);
    }
    // No window: the trapezoid itself.
    assert_eq!(
        smooth_trapezoid(1.0, 0.5, 1.0, 0.0, 0.7),
        trapezoid(1.0, 0.5, 1.0, 0.7)
    );
}

#[test]
fn horizontal_legs_ramp_their_acceleration_and_vertical_ones_step_it() {
    let leg = |to: Vector3<f64>| Leg {
        from: Vector3::new(0.0, 0.0, -1.0),
        to,
        speed_m_s: 0.5,
        t0_us: 0,
        yaw_from: 0.0,
        yaw_to: 0.0,
    };
    let east = leg(Vector3::new(0.0, 1.0, -1.0));
    let up = leg(Vector3::new(0.0, 0.0, -2.0));
    // 10 ms in: the horizontal leg's acceleration has ramped to 0.02 m/s², the climb's is 1.
    let (t, _) = east.target(10_000, 1.0, 2.0, 1.0);
    assert!(
        (t.acc_ned_m_s2.y - 0.02).abs() < 1e-9,
        "{:?}",
        t.acc_ned_m_s2
    );
    let (t, _) = up.target(10_000, 1.0, 2.0, 1.0);
    assert!(
        (t.acc_ned_m_s2.z + 1.0).abs() < 1e-9,
        "{:?}",
        t.acc_ned_m_s2
    );
    // The horizontal leg ends 0.5 s after the trapezoid would have (2.5 s), the climb on it.
    assert!(!east.target(2_900_000, 1.0, 2.0, 1.0).1);
    assert!(east.target(3_000_000, 1.0, 2.0, 1.0).1);
    assert!(up.target(2_500_000, 1.0, 2.0, 1.0).1);
    // Jerk 0 steps it as before.
    let (t, _) = east.target(10_000, 1.0, 0.0, 1.0);
    assert!((t.acc_ned_m_s2.y - 1.0).abs() < 1e-9);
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
    let (t, _) = leg.target(100_000, 1.0, 2.0, 1.0);
    assert!(
        t.yaw_rad > 170f64.to_radians() || t.yaw_rad < -170f64.to_radians(),
        "{}",
        t.yaw_rad
    );
}

/// Flies `r` with a perfect follower (position and heading track the setpoint) from
/// `nav`, every 10 ms for at most `max_s`: the reached items with their time and position,
/// the largest horizontal speed flown on each item, and the last status.
struct Flown {
    reached: Vec<(usize, u64, Vector3<f64>, f64)>,
    max_speed_by_item: Vec<f64>,
    last: MissionStatus,
    nav: NavState,
}

fn fly(r: &mut MissionRunner, mut nav: NavState, t0_us: u64, max_s: f64) -> Flown {
    let mut out = Flown {
        reached: vec![],
        max_speed_by_item: vec![0.0; r.mission().len()],
        last: r.update(&nav, t0_us),
        nav,
    };
    let mut t = t0_us;
    while t < t0_us + (max_s * 1e6) as u64 {
        t += 10_000;
        let st = r.update(&nav, t);
        nav.pos_ned_m = st.target.pos_ned_m;
        nav.yaw_rad = st.target.yaw_rad;
        nav.landed = nav.pos_ned_m.z >= 0.0;
        let v = st.target.vel_ned_m_s.xy().norm();
        let slot = &mut out.max_speed_by_item[st.current];
        *slot = slot.max(v);
        if let Some(i) = st.reached {
            out.reached.push((i, t, nav.pos_ned_m, nav.yaw_rad));
        }
        out.last = st;
        if st.finished {
            break;
        }
    }
    out.nav = nav;
    out
}

fn waypoint(n: f64, e: f64, d: f64) -> MissionItem {
    MissionItem::Waypoint {
        ned_m: Vector3::new(n, e, d),
        z_from_home: false,
        yaw_rad: None,
        hold_s: 0.0,
        acceptance_m: None,
    }
}

fn airborne(n: f64, e: f64, d: f64) -> NavState {
    NavState {
        pos_ned_m: Vector3::new(n, e, d),
        vel_ned_m_s: Vector3::zeros(),
        yaw_rad: 0.0,
        landed: false,
    }
}

fn seqs(f: &Flown) -> Vec<usize> {
    f.reached.iter().map(|r| r.0).collect()
}

#[test]
fn a_mission_started_on_the_ground_at_a_waypoint_climbs_in_place_first() {
    let m = Mission::new(vec![waypoint(2.0, 1.0, -1.5), waypoint(0.0, 0.0, -1.5)]).unwrap();
    let home = Vector3::new(0.3, -0.2, 0.0);
    let mut nav = ground();
    nav.pos_ned_m = home;
    let at = StartAt {
        takeoff_alt_m: Some(1.5),
        ..StartAt::default()
    };
    let mut r = MissionRunner::start_at(m, at, cfg(), &nav, home, 0);
    // Until 1.5 m up the setpoint stays over the take-off point and nothing is reached.
    let mut t = 0;
    loop {
        t += 10_000;
        let st = r.update(&nav, t);
        nav.pos_ned_m = st.target.pos_ned_m;
        assert_eq!(st.current, 0);
        if st.reached.is_some() {
            panic!("item reached during the take-off at {}", nav.pos_ned_m);
        }
        if (nav.pos_ned_m.z + 1.5).abs() < 1e-9 {
            break;
        }
        assert!(
            (nav.pos_ned_m.xy() - home.xy()).norm() < 1e-12,
            "{}",
            nav.pos_ned_m
        );
        assert!(st.target.vel_ned_m_s.z >= -0.5 - 1e-12, "climb speed");
        assert!(t < 10_000_000);
    }
    nav.landed = false;
    let f = fly(&mut r, nav, t, 60.0);
    assert_eq!(seqs(&f), vec![0, 1]);
    assert!((f.reached[0].2 - Vector3::new(2.0, 1.0, -1.5)).norm() <= 0.05 + 1e-9);
    assert!(f.last.finished);
}

#[test]
fn speed_changes_apply_to_the_legs_after_them() {
    let set = |v| MissionItem::ChangeSpeed {
        speed_type: 1,
        speed: SpeedChange::Set(v),
    };
    let m = Mission::new(vec![
        waypoint(3.0, 0.0, -1.0),
        set(1.5),
        waypoint(9.0, 0.0, -1.0),
        MissionItem::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Keep,
        },
        waypoint(15.0, 0.0, -1.0),
        MissionItem::ChangeSpeed {
            speed_type: 0,
            speed: SpeedChange::Default,
        },
        waypoint(18.0, 0.0, -1.0),
    ])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 120.0);
    assert_eq!(seqs(&f), vec![0, 1, 2, 3, 4, 5, 6]);
    let s = &f.max_speed_by_item;
    // cfg() cruises at 0.5 m/s; 1.5 m/s after item 1, kept by item 3, default after 5.
    assert!((s[0] - 0.5).abs() < 1e-9, "{s:?}");
    assert!((s[2] - 1.5).abs() < 1e-9, "{s:?}");
    assert!((s[4] - 1.5).abs() < 1e-9, "{s:?}");
    assert!((s[6] - 0.5).abs() < 1e-9, "{s:?}");
}

#[test]
fn climb_and_descent_speeds_set_the_vertical_legs() {
    let m = Mission::new(vec![
        MissionItem::ChangeSpeed {
            speed_type: SPEED_TYPE_CLIMB,
            speed: SpeedChange::Set(1.0),
        },
        waypoint(0.0, 0.0, -4.0),
        MissionItem::ChangeSpeed {
            speed_type: SPEED_TYPE_DESCENT,
            speed: SpeedChange::Set(0.25),
        },
        waypoint(0.0, 0.0, -2.0),
    ])
    .unwrap();
    let mut nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let (mut up, mut down, mut t) = (0.0f64, 0.0f64, 0);
    while t < 60_000_000 {
        t += 10_000;
        let st = r.update(&nav, t);
        nav.pos_ned_m = st.target.pos_ned_m;
        match st.current {
            1 => up = up.max(-st.target.vel_ned_m_s.z),
            3 => down = down.max(st.target.vel_ned_m_s.z),
            _ => {}
        }
        if st.finished {
            break;
        }
    }
    assert!(
        (up - 1.0).abs() < 1e-9 && (down - 0.25).abs() < 1e-9,
        "{up} {down}"
    );
}

#[test]
fn a_delay_holds_where_the_vehicle_is_for_its_time() {
    let m = Mission::new(vec![
        MissionItem::Delay { delay_s: 2.5 },
        waypoint(1.0, 0.0, -1.0),
    ])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 30.0);
    assert_eq!(seqs(&f), vec![0, 1]);
    let (_, t_delay, p, _) = f.reached[0];
    assert!((t_delay as f64 * 1e-6 - 2.5).abs() <= 0.011, "{t_delay}");
    assert!((p - nav.pos_ned_m).norm() < 1e-12, "held in place: {p}");
}

#[test]
fn a_yaw_item_turns_in_place_at_its_rate_the_way_it_is_told() {
    use std::f64::consts::FRAC_PI_2;
    let yaw = |deg: f64, rate: Option<f64>, direction, relative| MissionItem::Yaw {
        angle_rad: deg.to_radians(),
        rate_rad_s: rate.map(f64::to_radians),
        direction,
        relative,
    };
    let m = Mission::new(vec![
        // North to east at 30 deg/s: 3 s.
        yaw(90.0, Some(30.0), YawDirection::Shortest, false),
        // Relative, counter-clockwise by 45 at the default rate (cfg: 1 rad/s): to 45.
        yaw(45.0, None, YawDirection::CounterClockwise, true),
        // Clockwise to 0 from 45: the long way is not taken unless told, here it is: 315.
        yaw(0.0, Some(90.0), YawDirection::Clockwise, false),
    ])
    .unwrap();
    let nav = airborne(1.0, 2.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 30.0);
    assert_eq!(seqs(&f), vec![0, 1, 2]);
    let (_, t0, p0, y0) = f.reached[0];
    assert!((t0 as f64 * 1e-6 - 3.0).abs() <= 0.011, "{t0}");
    assert!((y0 - FRAC_PI_2).abs() < 1e-9, "{y0}");
    assert!((p0 - Vector3::new(1.0, 2.0, -1.0)).norm() < 1e-12, "{p0}");
    let (_, t1, _, y1) = f.reached[1];
    assert!((y1 - 45f64.to_radians()).abs() < 1e-9, "{y1}");
    assert!(((t1 - t0) as f64 * 1e-6 - 45f64.to_radians()).abs() <= 0.011);
    // 45 -> 0 clockwise is 315 deg: 3.5 s at 90 deg/s.
    let (_, t2, p2, y2) = f.reached[2];
    assert!(y2.abs() < 1e-9, "{y2}");
    assert!(
        ((t2 - t1) as f64 * 1e-6 - 3.5).abs() <= 0.011,
        "{}",
        t2 - t1
    );
    assert!((p2 - Vector3::new(1.0, 2.0, -1.0)).norm() < 1e-12);
}

#[test]
fn a_turn_waits_for_the_heading() {
    let m = Mission::new(vec![MissionItem::Yaw {
        angle_rad: 1.0,
        rate_rad_s: None,
        direction: YawDirection::Shortest,
        relative: false,
    }])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    // The vehicle never turns: the setpoint does, the item is not reached.
    for t in (0..10_000_000).step_by(10_000) {
        assert!(r.update(&nav, t).reached.is_none());
    }
    let mut turned = nav;
    turned.yaw_rad = 1.0 - 0.05;
    assert_eq!(r.update(&turned, 10_010_000).reached, Some(0));
}

#[test]
fn a_jump_repeats_its_count_then_goes_on() {
    let m = Mission::new(vec![
        waypoint(1.0, 0.0, -1.0),
        waypoint(0.0, 0.0, -1.0),
        MissionItem::Jump {
            target: 0,
            repeat: 2,
        },
        MissionItem::Delay { delay_s: 0.0 },
    ])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 120.0);
    assert_eq!(seqs(&f), vec![0, 1, 2, 0, 1, 2, 0, 1, 2, 3]);
    assert!(f.last.finished);
    // Each item is its own tick: no two reached on one tick.
    let mut times: Vec<u64> = f.reached.iter().map(|r| r.1).collect();
    times.dedup();
    assert_eq!(times.len(), f.reached.len());
}

#[test]
fn jumps_and_speeds_outside_their_bounds_are_refused_by_item() {
    let bad = |items: Vec<MissionItem>| match Mission::new(items) {
        Err(MissionError::BadItem { index, why }) => (index, why),
        other => panic!("{other:?}"),
    };
    let (i, why) = bad(vec![
        waypoint(1.0, 0.0, -1.0),
        MissionItem::Jump {
            target: 2,
            repeat: 1,
        },
    ]);
    assert_eq!(
        (i, why.as_str()),
        (1, "jump target 2 is past the last item (1)")
    );
    let (i, _) = bad(vec![MissionItem::Jump {
        target: 0,
        repeat: 1001,
    }]);
    assert_eq!(i, 0);
    for v in [0.0, -3.0, 10.5, f64::NAN] {
        let (i, why) = bad(vec![MissionItem::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Set(v),
        }]);
        assert_eq!(i, 0);
        assert!(why.starts_with("speed must be in (0, 10] m/s"), "{why}");
    }
    let (_, why) = bad(vec![MissionItem::Delay { delay_s: -1.0 }]);
    assert_eq!(why, "delay must be in [0, 3600] s");
    let (_, why) = bad(vec![MissionItem::Yaw {
        angle_rad: 7.0,
        rate_rad_s: None,
        direction: YawDirection::Shortest,
        relative: false,
    }]);
    assert_eq!(why, "yaw angle must be finite and within 360 deg");
}

#[test]
fn loiter_unlimited_holds_until_the_mode_changes() {
    let m = Mission::new(vec![
        MissionItem::LoiterUnlimited {
            at: Some(HoldAt {
                ne_m: Some(Vector2::new(2.0, -1.0)),
                down_m: -1.5,
                z_from_home: false,
            }),
        },
        waypoint(0.0, 0.0, -1.0),
    ])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 600.0);
    assert!(f.reached.is_empty() && !f.last.finished, "{:?}", f.reached);
    assert_eq!(f.last.current, 0);
    assert!((f.nav.pos_ned_m - Vector3::new(2.0, -1.0, -1.5)).norm() < 1e-9);
}

#[test]
fn a_commanded_turn_flies_over_the_item_and_its_heading_carries_on() {
    let m = Mission::new(vec![
        MissionItem::Delay { delay_s: 5.0 },
        waypoint(1.0, 0.0, -1.0),
    ])
    .unwrap();
    let nav = airborne(0.0, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    r.command_turn(0.0, -1.0, 0.5, 0);
    let st = r.update(&nav, 1_000_000);
    assert!(
        (st.target.yaw_rad + 0.5).abs() < 1e-9,
        "{}",
        st.target.yaw_rad
    );
    let f = fly(&mut r, nav, 1_000_000, 30.0);
    assert_eq!(seqs(&f), vec![0, 1]);
    // The waypoint has no heading of its own: the commanded -1 rad is kept.
    assert!((f.reached[1].3 + 1.0).abs() < 1e-9, "{}", f.reached[1].3);
}

#[test]
fn a_turn_commanded_as_the_last_item_ends_is_flown_whole_before_it_finishes() {
    // A goto settling (MAVSDK goto_location, then CONDITION_YAW 90°): the leg is reached a
    // moment after the turn starts. The turn used to stop where it was at that moment.
    let m = Mission::new(vec![waypoint(1.0, 0.0, -1.0)]).unwrap();
    let nav = airborne(0.9, 0.0, -1.0);
    let mut r = MissionRunner::start(m, cfg(), &nav, Vector3::zeros(), 0);
    r.command_turn(0.0, 90f64.to_radians(), 30f64.to_radians(), 0);
    let f = fly(&mut r, nav, 0, 30.0);
    assert_eq!(seqs(&f), vec![0]);
    let reached_us = f.reached[0].1;
    assert!(reached_us < 1_500_000, "reached at {reached_us} us");
    // Finished only once the turn is (3 s at 30°/s), at its whole 90°.
    assert!(f.last.finished);
    let yaw = f.last.target.yaw_rad.to_degrees();
    assert!((yaw - 90.0).abs() < 1e-6, "{yaw}");
    let mut r2 = MissionRunner::start(
        Mission::new(vec![waypoint(1.0, 0.0, -1.0)]).unwrap(),
        cfg(),
        &nav,
        Vector3::zeros(),
        0,
    );
    r2.command_turn(0.0, 90f64.to_radians(), 30f64.to_radians(), 0);
    let f2 = fly(&mut r2, nav, 0, 2.9);
    assert!(!f2.last.finished, "finished mid-turn");
    assert!(f2.reached[0].1 < 1_500_000);
}

#[test]
fn a_resumed_mission_flies_the_speeds_set_before_its_item() {
    let m = Mission::new(vec![
        MissionItem::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Set(2.0),
        },
        waypoint(1.0, 0.0, -1.0),
        waypoint(9.0, 0.0, -1.0),
    ])
    .unwrap();
    let commanded = Speeds {
        cruise_m_s: Some(1.0),
        ..Speeds::default()
    };
    assert_eq!(commanded.at_item(&m, 0).cruise_m_s, Some(1.0));
    let at = StartAt {
        index: 2,
        takeoff_alt_m: None,
        speeds: commanded.at_item(&m, 2),
    };
    let nav = airborne(1.0, 0.0, -1.0);
    let mut r = MissionRunner::start_at(m, at, cfg(), &nav, Vector3::zeros(), 0);
    let f = fly(&mut r, nav, 0, 60.0);
    assert_eq!(seqs(&f), vec![2]);
    assert!((f.max_speed_by_item[2] - 2.0).abs() < 1e-9);
}
