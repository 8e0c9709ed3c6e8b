//! The command protocol (COMMAND_LONG → COMMAND_ACK): resend on timeout with
//! `confirmation` incremented, wait out IN_PROGRESS, and keep the vehicle's STATUSTEXT as
//! the reason of a refusal.

use super::{for_us, Incoming, Service, ServiceError, Target};
use crate::codes::RefusalReason;
use crate::timing::{COMMAND_IN_PROGRESS_TIMEOUT_US, COMMAND_RETRIES, COMMAND_TIMEOUT_US};
use crate::FORCE_ARM_DISARM;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, COMMAND_LONG_DATA};

/// The vehicle's final answer to a command.
#[derive(Clone, Debug, PartialEq)]
pub struct CommandReply {
    pub label: &'static str,
    pub command: MavCmd,
    pub result: MavResult,
    /// The STATUSTEXT that came with a refusal: for people.
    pub reason: Option<String>,
    /// The refusal's code (COMMAND_ACK.result_param2): for programs.
    pub refusal: Option<RefusalReason>,
    pub attempts: u32,
}

impl CommandReply {
    pub fn accepted(&self) -> bool {
        self.result == MavResult::MAV_RESULT_ACCEPTED
    }

    /// "arm: ACCEPTED" or "arm: DENIED: Arming denied: RC switch not at ARM".
    pub fn summary(&self) -> String {
        let mut s = format!("{}: {}", self.label, result_name(self.result));
        if let Some(r) = self.reason.as_ref().filter(|_| !self.accepted()) {
            s.push_str(": ");
            s.push_str(r);
        }
        s
    }
}

/// MAV_RESULT_TEMPORARILY_REJECTED → "TEMPORARILY_REJECTED".
pub fn result_name(r: MavResult) -> String {
    format!("{r:?}")
        .trim_start_matches("MAV_RESULT_")
        .to_string()
}

#[derive(Clone, Debug)]
pub struct CommandService {
    label: &'static str,
    cmd: COMMAND_LONG_DATA,
    deadline_us: u64,
    attempts: u32,
    reason: Option<String>,
    /// Last IN_PROGRESS percentage, if the vehicle reported one.
    pub progress: Option<u8>,
}

/// COMMAND_LONG `command` to `target` with parameters 1 to 7 from `p`, first attempt
/// (`confirmation` 0); unused parameters should be NaN (PX4's convention).
pub fn command_long(target: Target, command: MavCmd, p: [f32; 7]) -> COMMAND_LONG_DATA {
    COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.system,
        target_component: target.component,
        confirmation: 0,
    }
}

impl CommandService {
    /// A COMMAND_LONG; unused parameters should be NaN (PX4's convention).
    pub fn new(label: &'static str, target: Target, command: MavCmd, p: [f32; 7]) -> Self {
        CommandService {
            label,
            cmd: command_long(target, command, p),
            deadline_us: 0,
            attempts: 0,
            reason: None,
            progress: None,
        }
    }

    pub fn arm(target: Target) -> Self {
        Self::new(
            "arm",
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, NAN, NAN, NAN, NAN, NAN],
        )
    }

    pub fn disarm(target: Target) -> Self {
        Self::new(
            "disarm",
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, 0.0, NAN, NAN, NAN, NAN, NAN],
        )
    }

    /// Force disarm, in flight too (param2 = 21196).
    pub fn kill(target: Target) -> Self {
        Self::new(
            "kill",
            target,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, FORCE_ARM_DISARM, NAN, NAN, NAN, NAN, NAN],
        )
    }

    /// NAV_TAKEOFF; `alt_amsl_m` NaN takes the vehicle's MIS_TAKEOFF_ALT.
    pub fn takeoff(target: Target, alt_amsl_m: f32) -> Self {
        Self::new(
            "takeoff",
            target,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [NAN, NAN, NAN, NAN, NAN, NAN, alt_amsl_m],
        )
    }

    pub fn land(target: Target) -> Self {
        Self::new("land", target, MavCmd::MAV_CMD_NAV_LAND, [NAN; 7])
    }

    /// DO_SET_MODE for a mode by request (`gcs mode NAME`), PX4's encoding.
    pub fn mode(target: Target, req: crate::mode::ModeRequest) -> Self {
        use crate::mode::{px4, request_custom_mode};
        let (main, sub) = px4::split(request_custom_mode(req));
        Self::set_mode(target, main, sub)
    }

    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    pub fn rtl(target: Target) -> Self {
        Self::new(
            "rtl",
            target,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            [NAN; 7],
        )
    }

    /// MISSION_START over the whole mission (`count` items, if known).
    pub fn mission_start(target: Target, count: Option<u16>) -> Self {
        let last = count.map_or(NAN, |c| c.saturating_sub(1) as f32);
        Self::new(
            "mission start",
            target,
            MavCmd::MAV_CMD_MISSION_START,
            [0.0, last, NAN, NAN, NAN, NAN, NAN],
        )
    }

    /// DO_SET_MODE with a PX4 (main, sub) mode.
    pub fn set_mode(target: Target, main: u8, sub: u8) -> Self {
        let custom =
            mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
        Self::new(
            "set mode",
            target,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [custom, main as f32, sub as f32, NAN, NAN, NAN, NAN],
        )
    }

    pub fn label(&self) -> &'static str {
        self.label
    }

    pub fn command(&self) -> MavCmd {
        self.cmd.command
    }

    fn send(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.cmd.confirmation = self.attempts.min(255) as u8;
        self.attempts += 1;
        self.deadline_us = now_us + COMMAND_TIMEOUT_US;
        out.push(MavMessage::COMMAND_LONG(self.cmd.clone()));
    }
}

const NAN: f32 = f32::NAN;

impl Service for CommandService {
    type Output = Result<CommandReply, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.send(now_us, out);
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        if header.system_id != self.cmd.target_system as u32 {
            return None;
        }
        let MavMessage::COMMAND_ACK(ack) = msg else {
            return None;
        };
        if ack.command != self.cmd.command || !for_us(ack.target_system) {
            return None;
        }
        if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
            // A long command: no resend while it runs, but it must end with a final result.
            self.progress = Some(ack.progress);
            self.deadline_us = now_us + COMMAND_IN_PROGRESS_TIMEOUT_US;
            return None;
        }
        let accepted = ack.result == MavResult::MAV_RESULT_ACCEPTED;
        let reason = if accepted { None } else { self.reason.take() };
        let refusal = (!accepted)
            .then(|| RefusalReason::from_code(ack.result_param2))
            .flatten();
        Some(Ok(CommandReply {
            label: self.label,
            command: self.cmd.command,
            result: ack.result,
            reason,
            refusal,
            attempts: self.attempts,
        }))
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us < self.deadline_us {
            return None;
        }
        if self.attempts <= COMMAND_RETRIES && self.progress.is_none() {
            self.send(now_us, out);
            return None;
        }
        ServiceError::timed_out(self.label.to_string(), self.attempts, &mut self.reason)
    }

    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        Some(&mut self.reason)
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::command_ack as ack;
    use super::super::testing::*;
    use super::*;
    use mavlink::dialects::common::{MavSeverity, COMMAND_ACK_DATA};

    fn sent_confirmation(out: &[MavMessage]) -> u8 {
        match out {
            [MavMessage::COMMAND_LONG(c)] => c.confirmation,
            other => panic!("expected one COMMAND_LONG, got {other:?}"),
        }
    }

    #[test]
    fn retries_with_confirmation_then_times_out() {
        let mut c = CommandService::arm(VEHICLE);
        let mut out = Vec::new();
        c.start(0, &mut out);
        assert_eq!(sent_confirmation(&out), 0);
        assert!(
            poll_at(&mut c, COMMAND_TIMEOUT_US - 1).0.is_empty(),
            "no resend before the timeout"
        );
        for i in 1..=COMMAND_RETRIES {
            let (out, done) = poll_at(&mut c, i as u64 * COMMAND_TIMEOUT_US);
            assert!(done.is_none());
            assert_eq!(sent_confirmation(&out), i as u8);
        }
        let (out, done) = poll_at(&mut c, (COMMAND_RETRIES as u64 + 1) * COMMAND_TIMEOUT_US);
        assert!(out.is_empty());
        assert!(
            matches!(done, Some(Err(ServiceError::Timeout { attempts, .. })) if attempts == COMMAND_RETRIES + 1),
            "{done:?}"
        );
    }

    #[test]
    fn refusal_carries_the_statustext_before_it() {
        let mut c = CommandService::arm(VEHICLE);
        c.start(0, &mut Vec::new());
        c.status_text(MavSeverity::MAV_SEVERITY_INFO, "Takeoff detected");
        c.status_text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Arming denied: RC switch not at ARM",
        );
        let (_, done) = feed(
            &mut c,
            ack(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            ),
            100,
        );
        let reply = done.unwrap().unwrap();
        assert!(!reply.accepted());
        assert_eq!(
            reply.summary(),
            "arm: TEMPORARILY_REJECTED: Arming denied: RC switch not at ARM"
        );
        assert_eq!(reply.refusal, None, "no code given");
    }

    #[test]
    fn refusal_code_comes_from_result_param2() {
        let mut c = CommandService::arm(VEHICLE);
        c.start(0, &mut Vec::new());
        let refused = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            result_param2: 3,
            target_system: 255,
            ..COMMAND_ACK_DATA::DEFAULT
        });
        let reply = feed(&mut c, refused, 10).1.unwrap().unwrap();
        assert_eq!(reply.refusal, Some(RefusalReason::PrearmFailed));
    }

    #[test]
    fn other_acks_and_senders_are_ignored_and_accept_has_no_reason() {
        let mut c = CommandService::takeoff(VEHICLE, f32::NAN);
        c.start(0, &mut Vec::new());
        assert!(feed(
            &mut c,
            ack(MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_ACCEPTED),
            1
        )
        .1
        .is_none());
        let other = mavlink::MavHeader {
            system_id: 7,
            component_id: 1,
            sequence: 0,
        };
        let mut out = Vec::new();
        assert!(c
            .handle(
                Incoming {
                    header: &other,
                    msg: &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED),
                    now_us: 2
                },
                &mut out
            )
            .is_none());
        c.status_text(MavSeverity::MAV_SEVERITY_WARNING, "stale");
        let reply = feed(
            &mut c,
            ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED),
            3,
        )
        .1
        .unwrap()
        .unwrap();
        assert_eq!((reply.accepted(), reply.reason), (true, None));
    }

    #[test]
    fn in_progress_stops_resends_until_the_final_result() {
        let mut c = CommandService::land(VEHICLE);
        c.start(0, &mut Vec::new());
        assert!(feed(
            &mut c,
            ack(MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_IN_PROGRESS),
            500_000
        )
        .1
        .is_none());
        assert!(
            poll_at(&mut c, 2_000_000).0.is_empty(),
            "no resend while in progress"
        );
        let done = feed(
            &mut c,
            ack(MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_ACCEPTED),
            3_000_000,
        )
        .1;
        assert!(done.unwrap().unwrap().accepted());
    }

    #[test]
    fn kill_and_takeoff_encode_px4_params() {
        let mut out = Vec::new();
        CommandService::kill(VEHICLE).start(0, &mut out);
        let MavMessage::COMMAND_LONG(k) = &out[0] else {
            panic!()
        };
        assert_eq!(
            (k.param1, k.param2, k.target_system, k.target_component),
            (0.0, 21196.0, 1, 1)
        );
        out.clear();
        CommandService::takeoff(VEHICLE, f32::NAN).start(0, &mut out);
        let MavMessage::COMMAND_LONG(t) = &out[0] else {
            panic!()
        };
        assert!(t.param7.is_nan() && t.param1.is_nan());
    }
}
