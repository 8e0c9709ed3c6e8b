//! The geofence in the core: arming outside it, a breach running GF_ACTION once, and the
//! fence left unchecked (and said) without a position estimate.

use crate::flight::*;
use crate::safety::geofence::{Boundary, Geofence};
use link_protocol::mission::fence::{AreaKind, FenceArea, FencePlan, Shape};
use nalgebra::Vector2;

struct Sim {
    c: FlightCore,
    t: u64,
    lidar: f64,
    /// The GPS fixes come (else the position estimate is lost after COM_POS_FS_DELAY).
    gps: bool,
}

impl Sim {
    fn new(params: &[(&str, f64)]) -> Self {
        let mut s = Sim {
            c: super::core_with(params),
            t: 0,
            lidar: 0.0,
            gps: true,
        };
        s.run(4000, 0.0);
        s
    }

    fn run(&mut self, ms: u32, to_m: f64) {
        for _ in 0..ms {
            self.t += 1000;
            self.lidar += (to_m - self.lidar).clamp(-0.001, 0.001);
            let mut sensors = super::still(self.t, self.lidar, 1000);
            if !self.gps {
                sensors.position = None;
            }
            self.c.step(&sensors, self.t);
        }
    }

    fn cmd(&mut self, cmd: Command) -> Result<(), Refusal> {
        self.c.command(cmd, self.t)
    }

    /// An exclusion circle of 2 m 0.5 m north of the vehicle: it is inside, breaching.
    fn exclusion_around_it(&mut self) {
        self.cmd(Command::SetFence(fence(
            AreaKind::Exclusion,
            (0.5, 0.0),
            2.0,
        )))
        .unwrap();
    }

    fn airborne(params: &[(&str, f64)]) -> Self {
        let mut s = Sim::new(params);
        s.cmd(Command::Arm).unwrap();
        s.cmd(Command::Takeoff { alt_m: Some(1.0) }).unwrap();
        s.run(3000, 1.0);
        s.cmd(Command::Hold).unwrap();
        s.c.drain_events().for_each(drop);
        s
    }
}

/// One area around the north-east point `at`, m.
fn fence(kind: AreaKind, at: (f64, f64), radius_m: f64) -> Geofence {
    Geofence::new(FencePlan {
        areas: vec![FenceArea {
            kind,
            shape: Shape::Circle {
                center_ne_m: Vector2::new(at.0, at.1),
                radius_m,
            },
            number: 1,
        }],
        return_ned_m: None,
    })
}

fn breaches(events: &[Event]) -> Vec<(String, bool, FailsafeAction)> {
    events.iter().filter_map(Event::fence_breach).collect()
}

#[test]
fn arming_outside_the_fence_is_refused_by_name() {
    let mut s = Sim::new(&[]);
    s.cmd(Command::SetFence(fence(
        AreaKind::Inclusion,
        (20.0, 0.0),
        5.0,
    )))
    .unwrap();
    let e = s.cmd(Command::Arm).unwrap_err();
    assert_eq!(
        e.text,
        "Arming denied: outside the geofence: inclusion circle 1"
    );
    assert_eq!(s.c.prearm_failures(s.t), ["outside the geofence"]);
    // Inside it (the vehicle at the origin, the circle around it) it arms.
    s.cmd(Command::SetFence(fence(
        AreaKind::Inclusion,
        (1.0, 0.0),
        5.0,
    )))
    .unwrap();
    s.cmd(Command::Arm).unwrap();
    // GF_ACTION 0 does not check the fence at all.
    let mut off = Sim::new(&[("GF_ACTION", 0.0)]);
    off.cmd(Command::SetFence(fence(
        AreaKind::Inclusion,
        (20.0, 0.0),
        5.0,
    )))
    .unwrap();
    off.cmd(Command::Arm).unwrap();
}

#[test]
fn a_breach_runs_gf_action_once_and_names_the_fence() {
    for (action, mode, did) in [
        (2.0, Mode::Hold, FailsafeAction::Hold),
        (5.0, Mode::Land, FailsafeAction::Land),
        (3.0, Mode::Rtl, FailsafeAction::Return),
    ] {
        let mut s = Sim::airborne(&[("GF_ACTION", action)]);
        s.cmd(Command::Mode(link_protocol::ModeRequest::Position))
            .ok();
        s.exclusion_around_it();
        s.run(200, 1.0);
        let events: Vec<_> = s.c.drain_events().collect();
        assert_eq!(
            breaches(&events),
            [("exclusion circle 1".to_string(), false, did)],
            "GF_ACTION {action}"
        );
        assert_eq!(s.c.telemetry().mode, mode, "GF_ACTION {action}");
    }
    // Terminate cuts the motors, with the geofence as the reason.
    let mut s = Sim::airborne(&[("GF_ACTION", 4.0)]);
    s.exclusion_around_it();
    s.run(10, 1.0);
    assert!(!s.c.telemetry().armed);
    assert_eq!(
        s.c.telemetry().last_kill,
        Some(crate::safety::KillReason::Geofence)
    );
    // Warn says so and flies on.
    let mut s = Sim::airborne(&[("GF_ACTION", 1.0)]);
    s.exclusion_around_it();
    s.run(10, 1.0);
    let events: Vec<_> = s.c.drain_events().collect();
    assert_eq!(breaches(&events).len(), 1);
    assert_eq!(s.c.telemetry().mode, Mode::Hold);
    assert!(s.c.telemetry().armed);
}

#[test]
fn without_a_position_estimate_only_the_height_is_checked_and_that_is_said() {
    let mut s = Sim::airborne(&[("GF_ACTION", 5.0)]);
    // The GPS goes: after COM_POS_FS_DELAY there is no position estimate.
    s.gps = false;
    s.run(1500, 1.0);
    s.c.drain_events().for_each(drop);
    // An exclusion circle around the vehicle is not checked without a position, and said.
    s.exclusion_around_it();
    s.run(100, 1.0);
    let events: Vec<_> = s.c.drain_events().collect();
    assert_eq!(breaches(&events), [], "{events:?}");
    assert!(events.contains(&Event::FenceUnchecked), "{events:?}");
    // The height limit still is: 0.5 m above home, the vehicle at 1 m.
    s.c.set_param(params::Param::GF_MAX_VER_DIST, 0.5).unwrap();
    s.run(10, 1.0);
    let events: Vec<_> = s.c.drain_events().collect();
    assert_eq!(
        breaches(&events),
        [(Boundary::MaxHeight.to_string(), false, FailsafeAction::Land)],
        "{events:?}"
    );
}
