//! MANUAL_CONTROL from a ground station (QGC's virtual joystick, MAVSDK's ManualControl,
//! the gcs), the manual modes' STATUSTEXT, and the mode commands (DO_SET_MODE,
//! RETURN_TO_LAUNCH). Its loss is timed on the wall clock, as the ground station's
//! heartbeat is: in SITL the vehicle's clock runs faster than the sender's.

use crate::flight::{Command, Event, FailsafeAction, FlightCore, IgnoredWhy, StickSource};
use crate::manual::Sticks;
use link_protocol::{self as protocol, ModeRequest};
use mavlink::dialects::common::{MavSeverity, MANUAL_CONTROL_DATA};

/// The link's side of MANUAL_CONTROL: when the last one came, wall clock.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ManualControlLink {
    last_wall_us: Option<u64>,
}

impl ManualControlLink {
    /// A MANUAL_CONTROL addressed to this vehicle (the caller checks the target).
    pub fn handle(&mut self, core: &mut FlightCore, m: &MANUAL_CONTROL_DATA, wall_us: u64) {
        core.set_manual_control(Sticks::from_manual_control(m.x, m.y, m.z, m.r));
        self.last_wall_us = Some(wall_us);
    }

    /// Hands the core the age of the last MANUAL_CONTROL; call before each poll's events.
    pub fn poll(&self, core: &mut FlightCore, wall_us: u64) {
        let age = self
            .last_wall_us
            .map(|t| wall_us.saturating_sub(t) as f64 * 1e-6);
        core.set_manual_control_age(age);
    }
}

/// The command a mode request runs.
pub fn mode_command(req: ModeRequest) -> Command {
    Command::Mode(req)
}

fn source_name(s: Option<StickSource>) -> &'static str {
    match s {
        Some(StickSource::Rc) => "RC transmitter",
        Some(StickSource::Gcs) => "ground station (MANUAL_CONTROL)",
        None => "none",
    }
}

fn ignored_why(why: IgnoredWhy) -> &'static str {
    match why {
        IgnoredWhy::ReceiverOnly => "COM_RC_IN_MODE 0 (receiver only)",
        IgnoredWhy::ManualControlOnly => "COM_RC_IN_MODE 1 (MANUAL_CONTROL only)",
        IgnoredWhy::ReceiverResting => "its sticks rest (move one to take over)",
        IgnoredWhy::ReceiverMoved => "the transmitter's sticks moved",
        IgnoredWhy::ReceiverFlying => "the transmitter is flying a manual mode",
        IgnoredWhy::KeptFirst => "COM_RC_IN_MODE 3 (the first source keeps the sticks)",
    }
}

/// STATUSTEXT for the manual-flight events; `None` for the others.
pub fn event_text(e: &Event) -> Option<(MavSeverity, String)> {
    use MavSeverity::*;
    Some(match *e {
        Event::GcsLost(FailsafeAction::None) => (
            MAV_SEVERITY_WARNING,
            "Ground station lost: pilot flying on RC, no action".to_string(),
        ),
        // The landing text predates NAV_DLL_ACT; clients match it.
        Event::GcsLost(FailsafeAction::Land) => (
            MAV_SEVERITY_CRITICAL,
            "Failsafe: ground station lost, landing".to_string(),
        ),
        Event::GcsLost(a) => (
            MAV_SEVERITY_CRITICAL,
            format!("Failsafe: ground station lost, {}", a.as_str()),
        ),
        Event::StickSource(s) => (
            MAV_SEVERITY_INFO,
            format!("Manual control: {}", source_name(s)),
        ),
        Event::SticksIgnored(s, why) => (
            MAV_SEVERITY_INFO,
            format!(
                "Manual control: {} ignored: {}",
                source_name(Some(s)),
                ignored_why(why)
            ),
        ),
        Event::PilotLost(a) => (
            MAV_SEVERITY_CRITICAL,
            format!("Failsafe: manual control lost, {}", a.as_str()),
        ),
        Event::StickOverride(m) => (
            MAV_SEVERITY_WARNING,
            format!(
                "Pilot took over: {}",
                protocol::mode_name(crate::link::px4_mode::custom_mode(m))
            ),
        ),
        Event::PositionFallback => (
            MAV_SEVERITY_WARNING,
            "No position source: Position falls back to Altitude".to_string(),
        ),
        Event::RtlLandingInPlace => (
            MAV_SEVERITY_WARNING,
            "Return: no position source, landing in place".to_string(),
        ),
        Event::SwitchRefused(req) => (
            MAV_SEVERITY_WARNING,
            format!(
                "Mode switch: {} refused",
                protocol::mode_name(protocol::request_custom_mode(req))
            ),
        ),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use params::{ParamSet, Vehicle};

    fn mc(x: i16, y: i16, z: i16, r: i16) -> MANUAL_CONTROL_DATA {
        MANUAL_CONTROL_DATA {
            x,
            y,
            z,
            r,
            ..MANUAL_CONTROL_DATA::DEFAULT
        }
    }

    #[test]
    fn manual_control_reaches_the_core_and_ages_on_the_wall_clock() {
        let mut core = FlightCore::new(Vehicle::default(), ParamSet::default()).unwrap();
        let mut link = ManualControlLink::default();
        link.poll(&mut core, 0);
        link.handle(&mut core, &mc(500, -250, 800, 0), 1_000_000);
        link.poll(&mut core, 1_200_000);
        // One tick so the core picks its source (no receiver: the ground station's).
        core.step(&crate::types::Sensors::default(), 1000);
        let t = core.telemetry();
        assert_eq!(t.stick_source, Some(StickSource::Gcs));
        let s = t.sticks.unwrap();
        assert_eq!((s.pitch, s.roll, s.throttle), (0.5, -0.25, 0.8));
        // MAN_LOSS_T (1 s) after the last one it is no source.
        link.poll(&mut core, 2_100_000);
        core.step(&crate::types::Sensors::default(), 2000);
        assert_eq!(core.telemetry().stick_source, None);
        let events: Vec<_> = core.drain_events().collect();
        assert!(events.contains(&Event::StickSource(Some(StickSource::Gcs))));
        assert!(events.contains(&Event::StickSource(None)));
    }

    #[test]
    fn texts_name_the_source_and_the_action() {
        assert_eq!(
            event_text(&Event::StickSource(Some(StickSource::Rc)))
                .unwrap()
                .1,
            "Manual control: RC transmitter"
        );
        assert_eq!(
            event_text(&Event::PilotLost(FailsafeAction::Land))
                .unwrap()
                .1,
            "Failsafe: manual control lost, landing"
        );
        assert_eq!(
            event_text(&Event::GcsLost(FailsafeAction::Land)).unwrap().1,
            "Failsafe: ground station lost, landing"
        );
        assert_eq!(
            event_text(&Event::StickOverride(crate::flight::Mode::Position))
                .unwrap()
                .1,
            "Pilot took over: Position"
        );
        assert!(event_text(&Event::Armed).is_none());
    }
}
