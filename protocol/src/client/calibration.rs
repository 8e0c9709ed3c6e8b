//! A sensor calibration from the ground station: MAV_CMD_PREFLIGHT_CALIBRATION (resent
//! until the vehicle answers), then the vehicle's `[cal]` STATUSTEXT followed to its final
//! COMMAND_ACK. Its state (progress, sides, messages) is what the progress bar and the TUI's
//! set-up screen show.

use super::command::command_long;
use super::{for_us, Incoming, Service, ServiceError, Target};
use crate::calibration::{CalKind, CalMessage, Side};
use crate::timing::{COMMAND_RETRIES, COMMAND_TIMEOUT_US};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_LONG_DATA};

/// With no `[cal]` text or ACK for this long while a calibration runs, the vehicle is gone, µs.
pub const CALIBRATION_SILENCE_US: u64 = 15_000_000;

/// The parameters each calibration writes (read back to report the new values).
pub fn calibration_params(kind: CalKind) -> &'static [&'static str] {
    match kind {
        CalKind::Gyro => &[
            "CAL_GYRO_XOFF",
            "CAL_GYRO_YOFF",
            "CAL_GYRO_ZOFF",
            "CAL_GYRO_ID",
        ],
        CalKind::Accel => &["CAL_ACC_XOFF", "CAL_ACC_YOFF", "CAL_ACC_ZOFF", "CAL_ACC_ID"],
        CalKind::Level => &["SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF"],
        CalKind::Mag => &[
            "CAL_MAG_XOFF",
            "CAL_MAG_YOFF",
            "CAL_MAG_ZOFF",
            "CAL_MAG_XX",
            "CAL_MAG_YY",
            "CAL_MAG_ZZ",
            "CAL_MAG_XY",
            "CAL_MAG_XZ",
            "CAL_MAG_YZ",
            "CAL_MAG_ID",
        ],
    }
}

/// How a calibration ended.
#[derive(Clone, Debug, PartialEq)]
pub struct CalOutcome {
    pub kind: CalKind,
    /// The final COMMAND_ACK: ACCEPTED (done), FAILED, CANCELLED, or a refusal.
    pub result: MavResult,
    /// The vehicle's reason: the `[cal] calibration failed: ...` text, or a refusal's.
    pub reason: Option<String>,
    pub progress: u8,
}

impl CalOutcome {
    pub fn done(&self) -> bool {
        self.result == MavResult::MAV_RESULT_ACCEPTED
    }
}

/// What the calibration shows while it runs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CalProgress {
    pub started: bool,
    pub progress: u8,
    /// Sides done (six-orientation accelerometer), and the one being measured.
    pub sides_done: Vec<Side>,
    pub side: Option<Side>,
    /// Every `[cal]` text in order.
    pub messages: Vec<String>,
}

impl CalProgress {
    /// Takes one `[cal]` text; the parsed message.
    pub fn take(&mut self, text: &str) -> Option<CalMessage> {
        let m = CalMessage::parse(text)?;
        self.messages.push(text.to_string());
        match &m {
            CalMessage::Started(_) => self.started = true,
            CalMessage::Progress(n) => self.progress = (*n).max(self.progress),
            CalMessage::OrientationDetected(s) => self.side = Some(*s),
            CalMessage::SideDone(s) => {
                self.side = None;
                if !self.sides_done.contains(s) {
                    self.sides_done.push(*s);
                }
            }
            CalMessage::Done(_) => self.progress = 100,
            CalMessage::Failed(_) | CalMessage::Cancelled => {}
        }
        Some(m)
    }
}

#[derive(Clone, Debug)]
pub struct CalibrationService {
    kind: CalKind,
    cmd: COMMAND_LONG_DATA,
    attempts: u32,
    deadline_us: u64,
    /// The vehicle answered (IN_PROGRESS, or PX4's early ACCEPTED): no more resends.
    running: bool,
    /// It answered IN_PROGRESS, so its final COMMAND_ACK ends the calibration; without
    /// it (PX4 answers ACCEPTED at once) the final `[cal]` text does.
    in_progress: bool,
    /// A final `[cal]` text seen from a vehicle that acks at once: the result it means.
    final_text: Option<MavResult>,
    reason: Option<String>,
    pub state: CalProgress,
}

impl CalibrationService {
    pub fn new(target: Target, kind: CalKind) -> Self {
        CalibrationService {
            kind,
            cmd: command_long(
                target,
                MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
                kind.command_params(),
            ),
            attempts: 0,
            deadline_us: 0,
            running: false,
            in_progress: false,
            final_text: None,
            reason: None,
            state: CalProgress::default(),
        }
    }

    /// The cancel request (every parameter 0), PX4's encoding.
    pub fn cancel_message(target: Target) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
            target_system: target.system,
            target_component: target.component,
            ..COMMAND_LONG_DATA::DEFAULT
        })
    }

    pub fn kind(&self) -> CalKind {
        self.kind
    }

    fn send(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.cmd.confirmation = self.attempts.min(255) as u8;
        self.attempts += 1;
        self.deadline_us = now_us + COMMAND_TIMEOUT_US;
        out.push(MavMessage::COMMAND_LONG(self.cmd.clone()));
    }

    fn outcome(&mut self, result: MavResult) -> CalOutcome {
        CalOutcome {
            kind: self.kind,
            result,
            reason: self.reason.take(),
            progress: self.state.progress,
        }
    }
}

impl Service for CalibrationService {
    type Output = Result<CalOutcome, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.send(now_us, out);
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        if header.system_id != self.cmd.target_system as u32 {
            return None;
        }
        if self.running {
            // Anything from the vehicle says it is still there (a rotation may take minutes).
            self.deadline_us = now_us + CALIBRATION_SILENCE_US;
        }
        if let Some(result) = self.final_text.take() {
            return Some(Ok(self.outcome(result)));
        }
        let MavMessage::COMMAND_ACK(ack) = msg else {
            return None;
        };
        if ack.command != self.cmd.command || !for_us(ack.target_system) {
            return None;
        }
        match ack.result {
            MavResult::MAV_RESULT_IN_PROGRESS => {
                self.running = true;
                self.in_progress = true;
                self.deadline_us = now_us + CALIBRATION_SILENCE_US;
                None
            }
            MavResult::MAV_RESULT_ACCEPTED if !self.in_progress && !self.running => {
                self.running = true;
                self.deadline_us = now_us + CALIBRATION_SILENCE_US;
                None
            }
            r => Some(Ok(self.outcome(r))),
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us < self.deadline_us {
            return None;
        }
        if !self.running && self.attempts <= COMMAND_RETRIES {
            self.send(now_us, out);
            return None;
        }
        ServiceError::timed_out(
            format!("calibrate {}", self.kind),
            self.attempts,
            &mut self.reason,
        )
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        if let Some(m) = self.state.take(text) {
            let result = match &m {
                CalMessage::Failed(why) => {
                    self.reason = Some(why.clone());
                    Some(MavResult::MAV_RESULT_FAILED)
                }
                CalMessage::Cancelled => {
                    self.reason = Some("cancelled".into());
                    Some(MavResult::MAV_RESULT_CANCELLED)
                }
                CalMessage::Done(_) => Some(MavResult::MAV_RESULT_ACCEPTED),
                _ => None,
            };
            if self.running && !self.in_progress {
                self.final_text = result;
            }
        } else if super::is_reason(severity) {
            self.reason = Some(text.to_string());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;
    use mavlink::dialects::common::COMMAND_ACK_DATA;

    fn ack(result: MavResult) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
            result,
            target_system: 255,
            target_component: 190,
            ..COMMAND_ACK_DATA::DEFAULT
        })
    }

    #[test]
    fn follows_the_cal_texts_to_the_final_ack() {
        let mut s = CalibrationService::new(VEHICLE, CalKind::Accel);
        let mut out = vec![];
        s.start(0, &mut out);
        let MavMessage::COMMAND_LONG(c) = &out[0] else {
            panic!()
        };
        assert_eq!((c.param5, c.param1, c.param2), (1.0, 0.0, 0.0));
        assert_eq!(
            s.handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &ack(MavResult::MAV_RESULT_IN_PROGRESS),
                    now_us: 10
                },
                &mut out
            ),
            None
        );
        for t in [
            "[cal] calibration started: 2 accel",
            "[cal] down orientation detected",
            "[cal] progress <15>",
            "[cal] down side done, rotate to a different side",
        ] {
            s.status_text(MavSeverity::MAV_SEVERITY_INFO, t);
        }
        assert_eq!(s.state.sides_done, [Side::Down]);
        assert_eq!(s.state.progress, 15);
        // Long after the command's own timeout, no resend: it is running.
        out.clear();
        assert_eq!(s.poll(5_000_000, &mut out), None);
        assert!(out.is_empty());
        s.status_text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "[cal] calibration failed: accel timeout after 60 s",
        );
        let r = s
            .handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &ack(MavResult::MAV_RESULT_FAILED),
                    now_us: 20,
                },
                &mut out,
            )
            .unwrap()
            .unwrap();
        assert!(!r.done());
        assert_eq!(r.reason.as_deref(), Some("accel timeout after 60 s"));
    }

    #[test]
    fn a_refusal_carries_the_vehicle_s_reason_and_silence_times_out() {
        let mut s = CalibrationService::new(VEHICLE, CalKind::Mag);
        let mut out = vec![];
        s.start(0, &mut out);
        s.status_text(
            MavSeverity::MAV_SEVERITY_CRITICAL,
            "Calibration denied: armed",
        );
        let r = s
            .handle(
                Incoming {
                    header: &from_vehicle(),
                    msg: &ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
                    now_us: 10,
                },
                &mut out,
            )
            .unwrap()
            .unwrap();
        assert_eq!(r.reason.as_deref(), Some("Calibration denied: armed"));
        let mut s = CalibrationService::new(VEHICLE, CalKind::Mag);
        s.start(0, &mut out);
        s.handle(
            Incoming {
                header: &from_vehicle(),
                msg: &ack(MavResult::MAV_RESULT_IN_PROGRESS),
                now_us: 10,
            },
            &mut out,
        );
        assert!(s.poll(CALIBRATION_SILENCE_US, &mut out).is_none());
        assert!(matches!(
            s.poll(CALIBRATION_SILENCE_US + 11, &mut out),
            Some(Err(ServiceError::Timeout { .. }))
        ));
    }
}
