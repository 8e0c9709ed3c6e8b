//! The MAVLink client microservices as pure state machines: each is started, fed the
//! vehicle's messages and the time, and polled; it returns the messages to send and, once,
//! its outcome. The same machines drive the TUI (through `update`) and the subcommands
//! (through `session`), and sim-bridge's headless mission runner; they are tested here
//! without sockets or clocks.
//!
//! Timing ([`crate::timing`]) follows the MAVLink service specs (see MAVLINK-NOTES.md):
//! commands 1 s (MAVSDK's 0.5 s, doubled for a slow SITL) and 3 retries with `confirmation`
//! incremented; missions 1.5 s per request and 5 retries; parameters re-request missing
//! indices once the stream stops.

pub mod calibration;
pub mod command;
pub mod mission;
pub mod param;

pub use calibration::{CalOutcome, CalProgress, CalibrationService};
pub use command::{CommandReply, CommandService};
pub use mission::{MissionClear, MissionDownload, MissionUpload};
pub use param::{ParamDownload, ParamGet, ParamSetReply, ParamSetService, ParamValue};

use mavlink::dialects::common::{MavMessage, MavMissionResult, MavSeverity};
use mavlink::MavHeader;

/// The vehicle a service talks to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Target {
    pub system: u8,
    pub component: u8,
}

impl Target {
    /// Whether a message came from this vehicle.
    pub fn sent(&self, header: &MavHeader) -> bool {
        header.system_id == self.system as u32
    }
}

/// Whether a message addressed to `target_system` is meant for us (0 is broadcast).
pub fn for_us(target_system: u8) -> bool {
    crate::ids::for_gcs(target_system)
}

/// Severity at or above which a STATUSTEXT explains a refusal.
pub fn is_reason(severity: MavSeverity) -> bool {
    (severity as u8) <= (MavSeverity::MAV_SEVERITY_WARNING as u8)
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ServiceError {
    #[error(
        "{what}: no answer from the vehicle after {attempts} attempts{}",
        because(reason)
    )]
    Timeout {
        what: String,
        attempts: u32,
        reason: Option<String>,
    },
    #[error("{}", mission_refusal(result, seq, reason))]
    MissionRefused {
        result: MavMissionResult,
        seq: Option<u16>,
        reason: Option<String>,
    },
    #[error("{0}")]
    Protocol(String),
}

impl ServiceError {
    /// A service that gave up after `attempts`, with the vehicle's last reason, as a
    /// service's finished output.
    pub fn timed_out<T>(
        what: impl Into<String>,
        attempts: u32,
        reason: &mut Option<String>,
    ) -> Option<Result<T, ServiceError>> {
        Some(Err(ServiceError::Timeout {
            what: what.into(),
            attempts,
            reason: reason.take(),
        }))
    }
}

fn because(reason: &Option<String>) -> String {
    reason
        .as_ref()
        .map_or(String::new(), |r| format!(" (vehicle: {r})"))
}

fn mission_refusal(
    result: &MavMissionResult,
    seq: &Option<u16>,
    reason: &Option<String>,
) -> String {
    let at = seq.map_or(String::new(), |s| format!(" at item {s}"));
    format!(
        "mission refused{at}: {}{}",
        mission_result_name(*result),
        because(reason)
    )
}

/// MAV_MISSION_INVALID_PARAM1 → "INVALID_PARAM1".
pub fn mission_result_name(r: MavMissionResult) -> String {
    format!("{r:?}")
        .trim_start_matches("MAV_MISSION_")
        .to_string()
}

/// One message from the link: who sent it, what it is, and when it came, µs.
#[derive(Clone, Copy, Debug)]
pub struct Incoming<'a> {
    pub header: &'a MavHeader,
    pub msg: &'a MavMessage,
    pub now_us: u64,
}

/// The state machine shape shared by every service.
pub trait Service {
    type Output;
    /// Sends the first request.
    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>);
    /// One inbound message (any sender); `Some` once the service is finished.
    fn handle(&mut self, rx: Incoming<'_>, out: &mut Vec<MavMessage>) -> Option<Self::Output>;
    /// Timeouts and retries; `Some` once the service is finished.
    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output>;
    /// Where the service keeps the vehicle's latest reason, if it reports one.
    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        None
    }
    /// A complete STATUSTEXT from the vehicle: the vehicle sends its reason right before a
    /// refusal, so services keep the latest warning to report with it.
    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        if is_reason(severity) {
            if let Some(slot) = self.reason_slot() {
                *slot = Some(text.to_string());
            }
        }
    }
}

/// Helpers for testing a client service against scripted vehicle messages (also used by
/// the ground station's own services' tests).
pub mod testing {
    use super::*;

    pub const VEHICLE: Target = Target {
        system: 1,
        component: 1,
    };

    pub fn from_vehicle() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        }
    }

    /// Runs `poll` at `t` and returns what was sent and the outcome.
    pub fn poll_at<S: Service>(s: &mut S, t: u64) -> (Vec<MavMessage>, Option<S::Output>) {
        let mut out = Vec::new();
        let r = s.poll(t, &mut out);
        (out, r)
    }

    pub fn feed<S: Service>(
        s: &mut S,
        msg: MavMessage,
        t: u64,
    ) -> (Vec<MavMessage>, Option<S::Output>) {
        let mut out = Vec::new();
        let r = s.handle(
            Incoming {
                header: &from_vehicle(),
                msg: &msg,
                now_us: t,
            },
            &mut out,
        );
        (out, r)
    }

    /// The vehicle's COMMAND_ACK of `command` to the ground station (255, 190).
    pub fn command_ack(
        command: mavlink::dialects::common::MavCmd,
        result: mavlink::dialects::common::MavResult,
    ) -> MavMessage {
        MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
            command,
            result,
            target_system: 255,
            target_component: 190,
            ..mavlink::dialects::common::COMMAND_ACK_DATA::DEFAULT
        })
    }
}
