//! The vehicle's MAVLink microservices as a pure engine: messages and times in, messages
//! out. One file per microservice: [`telemetry`] (heartbeat, streams, flight events),
//! [`command`] (COMMAND_LONG/COMMAND_INT with COMMAND_ACK), [`offboard`] (the offboard
//! setpoints), [`param`] (the parameter
//! protocol), [`mission`] (mission upload and download) and [`fence`] (the geofence and
//! rally lists it carries). The link glue owns the sockets
//! and the clocks and calls [`Services::handle`] and [`Services::poll`].
//!
//! Two clocks come in: `now_us`, the vehicle's (simulated time in SITL), which paces the
//! telemetry so that a log has the same density at any speed-up; and `wall_us`, which
//! paces protocol timeouts and the ground-station loss timer, since the peers run on it.

// Clients still send the superseded commands and messages (MAVSDK asks for capabilities with
// MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES first), so they are answered on purpose.
#![allow(deprecated)]

pub mod battery;
pub mod bench_cal;
pub mod calibration;
pub mod command;
pub mod events;
pub mod fence;
pub mod mission;
pub mod odometry;
pub mod offboard;
pub mod param;
pub mod position;
pub mod telemetry;

pub use mission::{MISSION_RETRIES, MISSION_TIMEOUT_US};
pub use telemetry::{autopilot_version, hal_fault_text, hal_unhealthy, heartbeat};

use super::raw::{RawCommandAck, Unparsed};
use crate::flight::FlightCore;
use link_protocol::{self as protocol, GeoOrigin};
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// A copy of every STATUSTEXT (severity, text) for another consumer.
pub type TextMirror = Box<dyn FnMut(MavSeverity, &str) + Send>;

/// A LOG_* request forwarded to the log server thread (link/log_transfer.rs): sender
/// (system, component) and message.
pub type LogRequest = ((u8, u8), MavMessage);

/// Whether a message belongs to the log protocol, which runs on the log server's thread.
fn is_log_request(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::LOG_REQUEST_LIST(_)
            | MavMessage::LOG_REQUEST_DATA(_)
            | MavMessage::LOG_ERASE(_)
            | MavMessage::LOG_REQUEST_END(_)
    )
}

/// What the services noticed that the glue must act on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Effects {
    /// A parameter changed: persist the table.
    pub params_changed: bool,
    /// The geofence or rally points changed: persist them (`lists_text`).
    pub fence_changed: bool,
}

pub struct Services {
    tele: telemetry::State,
    param: param::State,
    mission: mission::State,
    /// The geofence and rally lists (fence.rs).
    fence: fence::State,
    home: Option<GeoOrigin>,
    statustext: protocol::StatusTextWriter,
    events: protocol::EventWriter,
    /// Why the command being answered was refused (COMMAND_ACK.result_param2).
    refusal: Option<protocol::RefusalReason>,
    /// The last state-changing command, to answer its resends (command.rs).
    last_command: Option<command::LastCommand>,
    /// The sensor calibration being answered (calibration.rs).
    cal: calibration::State,
    effects: Effects,
    /// Motor pulses last output, µs (SERVO_OUTPUT_RAW).
    pub motor_pw_us: [f64; 4],
    /// Last LIDAR range, m (DISTANCE_SENSOR).
    pub lidar_range_m: Option<f64>,
    /// The hardware layer's health, from the flight loop (SYS_STATUS health bits).
    pub hal_health: Option<crate::hal::Health>,
    /// STATUSTEXT into the flight log.
    pub log_text: Option<crate::log::TextTap>,
    /// Every STATUSTEXT also goes here (SITL mirrors the `[cal]` ones to the simulator).
    pub text_mirror: Option<TextMirror>,
    /// MANUAL_CONTROL from a ground station, with its own loss timer.
    manual_control: super::manual_control::ManualControlLink,
    /// LOG_* requests, forwarded to the log server thread (link/log_transfer.rs).
    pub log_requests: Option<std::sync::mpsc::SyncSender<LogRequest>>,
    /// RC and ESC calibration in progress (bench_cal.rs).
    bench_cal: bench_cal::State,
    /// The offboard setpoints' refusal texts (offboard.rs).
    offboard: offboard::State,
}

impl Default for Services {
    fn default() -> Self {
        Self::new()
    }
}

/// A message addressed to us, or broadcast.
fn header_target_ok(target_system: u8) -> bool {
    crate::link::identity::for_us(target_system)
}

impl Services {
    pub fn new() -> Self {
        Services {
            tele: telemetry::State::new(),
            param: param::State::default(),
            mission: mission::State::default(),
            fence: fence::State::default(),
            home: None,
            statustext: protocol::StatusTextWriter::default(),
            events: protocol::EventWriter::default(),
            refusal: None,
            last_command: None,
            cal: Default::default(),
            effects: Effects::default(),
            motor_pw_us: [1000.0; 4],
            lidar_range_m: None,
            hal_health: None,
            manual_control: Default::default(),
            log_text: None,
            text_mirror: None,
            log_requests: None,
            bench_cal: Default::default(),
            offboard: Default::default(),
        }
    }

    /// The local frame's origin on the globe, once a position source has given it.
    pub fn set_home(&mut self, home: GeoOrigin) {
        self.home = Some(home);
    }

    pub fn home(&self) -> Option<GeoOrigin> {
        self.home
    }

    /// Effects since the last call.
    pub fn take_effects(&mut self) -> Effects {
        std::mem::take(&mut self.effects)
    }

    /// STATUSTEXT, split into 50-character chunks as MAVLink 2 allows.
    pub fn statustext(&mut self, severity: MavSeverity, text: &str, out: &mut Vec<MavMessage>) {
        if let Some(tap) = &mut self.log_text {
            tap.push(severity as u8, text);
        }
        if let Some(mirror) = &mut self.text_mirror {
            mirror(severity, text);
        }
        self.statustext.write(severity, text, out);
    }

    /// STATUSTEXT for people, then the EVENT with the code a program decides on.
    pub fn announce(
        &mut self,
        severity: MavSeverity,
        text: &str,
        event: protocol::EventId,
        args: &[u8],
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        self.statustext(severity, text, out);
        out.push(
            self.events
                .event(event, severity, (now_us / 1000) as u32, args),
        );
    }

    /// Handles one inbound message: each microservice takes the messages that are its own.
    pub fn handle(
        &mut self,
        core: &mut FlightCore,
        header: &MavHeader,
        msg: &MavMessage,
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let from = (header.system_id as u8, header.component_id);
        // The log protocol runs on its own thread, so file reads never hold the loop.
        if is_log_request(msg) {
            if let Some(tx) = &self.log_requests {
                // Never waits: a full queue drops the request, and the client asks again.
                let _ = tx.try_send((from, msg.clone()));
            }
            return;
        }
        // Vision, motion capture and flow from a companion (position.rs).
        if position::handle(core, msg, now_us) {
            return;
        }
        if let MavMessage::MANUAL_CONTROL(m) = msg {
            if header_target_ok(m.target) {
                self.manual_control.handle(core, m, wall_us);
            }
            return;
        }
        let _ = self.handle_telemetry(msg, wall_us)
            || self.handle_timesync(msg, from, now_us, out)
            || self.handle_command(core, msg, from, now_us, wall_us, out)
            || self.handle_offboard(core, msg, wall_us, out)
            || self.handle_param(core, msg, out)
            || self.handle_mission(core, msg, from, now_us, wall_us, out)
            // protocol crate: the events interface (events.rs)
            || self.handle_events(msg, from, out);
    }

    /// A CRC-valid frame the dialect could not parse. A command with an id common.xml lacks
    /// is answered MAV_RESULT_UNSUPPORTED (returned: the ack needs hand encoding); a
    /// mission item with an unknown frame, command or type cancels the upload with
    /// MAV_MISSION_UNSUPPORTED_FRAME, MAV_MISSION_UNSUPPORTED or MAV_MISSION_INVALID.
    pub fn handle_unparsed(
        &mut self,
        header: &MavHeader,
        u: &Unparsed,
        _wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Option<RawCommandAck> {
        let from = (header.system_id as u8, header.component_id);
        match *u {
            Unparsed::Command {
                command,
                target_system,
                ..
            } if header_target_ok(target_system) => Some(command::unsupported_ack(command, from)),
            Unparsed::MissionItem {
                seq,
                target_system,
                problem,
                ..
            } if header_target_ok(target_system) => {
                self.mission_item_unparsed(seq, problem, from, out);
                None
            }
            _ => None,
        }
    }

    /// Streams, queued parameters, mission timeouts, flight events and the GCS-loss timer.
    pub fn poll(
        &mut self,
        core: &mut FlightCore,
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        self.poll_offboard(core, wall_us);
        self.poll_telemetry(core, now_us, wall_us, out);
        self.poll_params(core, out);
        self.poll_mission(wall_us, out);
        self.poll_restored_lists(core, now_us, out);
        self.poll_bench_cal(core, now_us, out);
        self.poll_calibration(core, wall_us, out);
    }
}

/// What the services' tests read back from their output.
#[cfg(test)]
pub(crate) mod test_support {
    use super::Services;
    use crate::flight::FlightCore;
    use mavlink::dialects::common::{
        MavMessage, MavMissionResult, MavMissionType, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
        MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
    };
    use mavlink::MavHeader;

    /// A vehicle with the shipped vehicle file and parameters.
    pub fn core() -> FlightCore {
        FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap()
    }

    /// The services of a vehicle whose home is `home`.
    pub fn services_at(home: link_protocol::GeoOrigin) -> Services {
        let mut s = Services::new();
        s.set_home(home);
        s
    }

    /// The ground station the services' tests speak as.
    pub fn gcs() -> MavHeader {
        MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        }
    }

    /// Uploads `items` as list `t` (MISSION_COUNT, then each MISSION_ITEM_INT); the ACK's
    /// result, and everything the services sent.
    pub fn upload(
        s: &mut Services,
        core: &mut FlightCore,
        t: MavMissionType,
        items: &[MISSION_ITEM_INT_DATA],
    ) -> (MavMissionResult, Vec<MavMessage>) {
        let mut out = vec![];
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: t,
            opaque_id: 0,
        });
        s.handle(core, &gcs(), &count, 0, 0, &mut out);
        for it in items {
            s.handle(
                core,
                &gcs(),
                &MavMessage::MISSION_ITEM_INT(it.clone()),
                0,
                0,
                &mut out,
            );
        }
        let ack = out
            .iter()
            .find_map(|m| match m {
                MavMessage::MISSION_ACK(a) => Some((a.mavtype, a.mission_type)),
                _ => None,
            })
            .expect("an ACK");
        assert_eq!(ack.1, t);
        (ack.0, out)
    }

    /// Downloads list `t` as a ground station does (MISSION_REQUEST_LIST, then each item).
    pub fn download(
        s: &mut Services,
        core: &mut FlightCore,
        t: MavMissionType,
    ) -> Vec<MISSION_ITEM_INT_DATA> {
        let mut out = vec![];
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: t,
        });
        s.handle(core, &gcs(), &list, 0, 0, &mut out);
        let Some(MavMessage::MISSION_COUNT(c)) = out.pop() else {
            panic!("no count")
        };
        (0..c.count)
            .map(|seq| {
                let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq,
                    target_system: 1,
                    target_component: 1,
                    mission_type: t,
                });
                s.handle(core, &gcs(), &req, 0, 0, &mut out);
                match out.pop() {
                    Some(MavMessage::MISSION_ITEM_INT(i)) => i,
                    other => panic!("{other:?}"),
                }
            })
            .collect()
    }

    /// Asserts two lists are the same item for item, each parameter to the bit.
    pub fn same(a: &[MISSION_ITEM_INT_DATA], b: &[MISSION_ITEM_INT_DATA]) {
        assert_eq!(a.len(), b.len());
        for (a, b) in a.iter().zip(b) {
            assert_eq!(
                (
                    a.seq,
                    a.frame,
                    a.command,
                    a.x,
                    a.y,
                    a.mission_type,
                    a.autocontinue
                ),
                (
                    b.seq,
                    b.frame,
                    b.command,
                    b.x,
                    b.y,
                    b.mission_type,
                    b.autocontinue
                )
            );
            for (p, q) in [a.param1, a.param2, a.param3, a.param4, a.z]
                .iter()
                .zip([b.param1, b.param2, b.param3, b.param4, b.z])
            {
                assert!(p.to_bits() == q.to_bits(), "{a:?} vs {b:?}");
            }
        }
    }

    /// The STATUSTEXTs in `out`, one string each.
    pub fn texts(out: &[MavMessage]) -> Vec<String> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }

    /// The STATUSTEXTs in `out` joined: a long text comes in 50-character chunks.
    pub fn joined_text(out: &[MavMessage]) -> String {
        texts(out).concat()
    }
}
