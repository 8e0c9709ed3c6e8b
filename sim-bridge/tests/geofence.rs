//! The geofence flown in one process: a reposition 10 m beyond a 5 m inclusion circle,
//! a pilot pushing toward it in Position mode, and a return that lands at a rally point
//! (`cargo test --release -p sim-bridge --test geofence -- --nocapture`).

use autopilot::flight::{Command, Event, FailsafeAction, Mode};
use autopilot::mission::PositionTarget;
use autopilot::safety::geofence::Geofence;
use autopilot::RcInput;
use link_protocol::mission::fence::{AreaKind, FenceArea, FencePlan, RallyPoint, Shape};
use nalgebra::{Vector2, Vector3};
use sim_bridge::experiments::ClosedLoop;

const RADIUS_M: f64 = 5.0;

/// A 5 m inclusion circle around the take-off point.
fn circle() -> Geofence {
    Geofence::new(FencePlan {
        areas: vec![FenceArea {
            kind: AreaKind::Inclusion,
            shape: Shape::Circle {
                center_ne_m: Vector2::zeros(),
                radius_m: RADIUS_M,
            },
            number: 1,
        }],
        return_ned_m: None,
    })
}

fn sticks_us(pitch: f64, throttle: f64) -> [u16; RcInput::COUNT] {
    let c = |v: f64| (1500.0 + 500.0 * v).round() as u16;
    RcInput::five([
        1500,
        c(pitch),
        1500,
        (1000.0 + 1000.0 * throttle) as u16,
        2000,
    ])
    .channels_us
}

/// Hovering 1 m up in Hold with the fence set.
fn fenced(seed: u64, params: &[(params::Param, f64)]) -> ClosedLoop {
    let mut cl = ClosedLoop::on_ground(0.0, seed);
    for (p, v) in params {
        cl.core.set_param(*p, *v).unwrap();
    }
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.0));
    cl.take_off_and_settle(1.0, 0.5);
    cl.command(Command::SetFence(circle()));
    cl.core.drain_events().for_each(drop);
    cl
}

fn breaches(events: &[Event]) -> Vec<(String, bool, FailsafeAction)> {
    events.iter().filter_map(Event::fence_breach).collect()
}

#[test]
fn a_reposition_beyond_the_fence_holds_at_it_named() {
    let mut cl = fenced(41, &[]);
    let goal = Vector3::new(RADIUS_M + 10.0, 0.0, cl.sim.truth().pos_ned_m.z);
    cl.command(Command::Reposition(PositionTarget::hold(goal, 0.0)));
    let (mut out_m, mut top_m_s) = (0.0f64, 0.0f64);
    let mut events = vec![];
    for _ in 0..80 {
        cl.run(0.1, |s| {
            out_m = out_m.max(s.truth.pos_ned_m.xy().norm());
            top_m_s = top_m_s.max(s.truth.vel_ned_m_s.xy().norm());
        });
        events.extend(cl.core.drain_events());
    }
    let end = cl.sim.truth().pos_ned_m.xy().norm();
    println!(
        "geofence: reposition 10 m outside a 5 m circle: top speed {top_m_s:.2} m/s, farthest {out_m:.2} m ({:+.2} m past the fence), holding at {end:.2} m; {:?}",
        out_m - RADIUS_M,
        breaches(&events)
    );
    assert_eq!(
        breaches(&events),
        [("inclusion circle 1".to_string(), true, FailsafeAction::Hold)]
    );
    assert_eq!(cl.core.telemetry().mode, Mode::Hold);
    assert!(out_m <= RADIUS_M + 0.5, "flew {out_m:.2} m out");
    assert!(
        top_m_s > 1.0,
        "it never flew toward the goal: {top_m_s:.2} m/s"
    );
}

#[test]
fn a_pilot_pushing_toward_the_fence_in_position_mode_stops_inside_it() {
    let mut cl = fenced(42, &[]);
    cl.sim.set_rc_channels_us(sticks_us(0.0, 0.5));
    cl.run(0.2, |_| {});
    cl.command(Command::Mode(link_protocol::ModeRequest::Position));
    cl.run(0.5, |_| {});
    // Full forward stick for 12 s: 5 m/s (MPC_VEL_MANUAL) toward the fence 5 m north.
    cl.sim.set_rc_channels_us(sticks_us(1.0, 0.5));
    let (mut out_m, mut top_m_s) = (0.0f64, 0.0f64);
    cl.run(12.0, |s| {
        out_m = out_m.max(s.truth.pos_ned_m.xy().norm());
        top_m_s = top_m_s.max(s.truth.vel_ned_m_s.xy().norm());
    });
    let at = cl.sim.truth().pos_ned_m;
    let events: Vec<Event> = cl.core.drain_events().collect();
    println!(
        "geofence: full stick toward a 5 m circle in Position: top speed {top_m_s:.2} m/s, farthest {out_m:.2} m, stick held at {:.2} m north",
        at.x
    );
    assert_eq!(breaches(&events), [], "{events:?}");
    assert_eq!(cl.core.telemetry().mode, Mode::Position);
    assert!(out_m < RADIUS_M, "pushed {out_m:.2} m out");
    assert!(at.x > RADIUS_M - 1.0, "stopped short at {at}");
    assert!(top_m_s > 1.5, "{top_m_s:.2} m/s");
}

#[test]
fn a_return_from_a_breach_lands_at_the_nearest_rally_point() {
    let mut cl = fenced(43, &[(params::Param::GF_ACTION, 3.0)]);
    let rally = RallyPoint {
        ne_m: Vector2::new(3.0, 1.0),
        alt_m: 1.0,
    };
    cl.command(Command::SetRally(vec![rally]));
    let goal = Vector3::new(RADIUS_M + 10.0, 0.0, cl.sim.truth().pos_ned_m.z);
    cl.command(Command::Reposition(PositionTarget::hold(goal, 0.0)));
    let mut events = vec![];
    let mut waited = 0.0;
    while cl.core.telemetry().armed {
        cl.run(0.1, |_| {});
        events.extend(cl.core.drain_events());
        waited += 0.1;
        assert!(waited < 40.0, "no landing; at {}", cl.sim.truth().pos_ned_m);
    }
    let end = cl.sim.truth().pos_ned_m.xy();
    println!(
        "geofence: GF_ACTION 3 returned to the rally point, landed {:.2} m from it",
        (end - rally.ne_m).norm()
    );
    assert!(events.contains(&Event::ReturnToRally(0)), "{events:?}");
    assert_eq!(breaches(&events)[0].2, FailsafeAction::Return);
    assert!((end - rally.ne_m).norm() < 0.3, "landed at {end}");
}
