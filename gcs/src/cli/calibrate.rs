//! `gcs calibrate gyro|level|accel|mag` (and `cancel`): runs a sensor calibration on the
//! vehicle with a progress bar from its `[cal]` texts, prints the outcome (or one JSON
//! object with the result and the new CAL_* values) and exits 0 only when it is done.
//! The set-up steps to come (`esc`, `rc`) are one more [`What`] each.

use super::out::{exit, Out};
use crate::json::Json;
use crate::services::calibration::{calibration_params, CalOutcome, CalibrationService};
use crate::services::command::result_name;
use crate::services::{ParamGet, Service, Target};
use crate::session::Session;
use link_protocol::calibration::{CalKind, CalMessage};
use mavlink::dialects::common::MavResult;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// What `gcs calibrate` was asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum What {
    Sensor(CalKind),
    /// Cancel the calibration running (PX4: PREFLIGHT_CALIBRATION with every param 0).
    Cancel,
}

pub const NAMES: &str = "gyro, level, accel, mag, cancel";

pub fn parse(name: &str) -> Option<What> {
    match name {
        "cancel" => Some(What::Cancel),
        n => CalKind::from_name(n).map(What::Sensor),
    }
}

/// Exit codes beyond the common ones: the vehicle ran it and it failed, or was cancelled.
pub const FAILED: u8 = 4;
pub const CANCELLED: u8 = 5;

fn bar(progress: u8) -> String {
    let filled = usize::from(progress.min(100)) / 5;
    format!(
        "[{}{}] {progress:3}%",
        "#".repeat(filled),
        ".".repeat(20 - filled)
    )
}

/// The exit code of an outcome.
pub fn exit_code(o: &CalOutcome) -> u8 {
    match o.result {
        MavResult::MAV_RESULT_ACCEPTED => exit::OK,
        MavResult::MAV_RESULT_FAILED => FAILED,
        MavResult::MAV_RESULT_CANCELLED => CANCELLED,
        _ => exit::REFUSED,
    }
}

pub async fn run(s: &mut Session, out: &Out, target: Target, what: What, timeout_s: f64) -> u8 {
    let kind = match what {
        What::Sensor(k) => k,
        What::Cancel => {
            s.send([CalibrationService::cancel_message(target)]);
            // Its answer is the cancelled calibration's own ACK and ours; a short wait shows it.
            s.settle(Duration::from_millis(1500), |_| false).await;
            return out.ok(
                "calibrate cancel: sent",
                Json::obj([
                    ("command", Json::from("calibrate")),
                    ("calibration", Json::from("cancel")),
                ]),
            );
        }
    };
    let mut svc = CalibrationService::new(target, kind);
    let result = follow(s, out, &mut svc, target, kind, timeout_s).await;
    let o = match result {
        Ok(o) => o,
        Err(e) => {
            return out.fail(
                exit::NO_ANSWER,
                e,
                Json::obj([
                    ("command", Json::from("calibrate")),
                    ("calibration", Json::from(kind.name())),
                ]),
            )
        }
    };
    report(s, out, target, kind, &svc, o).await
}

/// Drives the calibration to its outcome, showing the prompts and a progress bar.
async fn follow(
    s: &mut Session,
    out: &Out,
    svc: &mut CalibrationService,
    target: Target,
    kind: CalKind,
    timeout_s: f64,
) -> Result<CalOutcome, String> {
    let tty = std::io::stderr().is_terminal() && !out.json;
    let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
    let mut msgs = Vec::new();
    svc.start(s.now_us(), &mut msgs);
    s.send(msgs.drain(..));
    let mut shown = None;
    let result = loop {
        if Instant::now() > deadline {
            s.send([CalibrationService::cancel_message(target)]);
            break Err(format!(
                "calibrate {kind}: no outcome within {timeout_s:.0} s (cancel sent)"
            ));
        }
        if let Some(inb) = s.recv(Duration::from_millis(20)).await {
            if let Some(t) = &inb.text {
                svc.status_text(t.severity, &t.text);
                // Orientation prompts for people, as QGC shows them.
                if let Some(m @ (CalMessage::OrientationDetected(_) | CalMessage::SideDone(_))) =
                    CalMessage::parse(&t.text).filter(|_| !out.json)
                {
                    if tty {
                        eprint!("\r\x1b[K");
                    }
                    eprintln!("gcs: {}", m.text());
                }
            }
            let done = svc.handle(inb.rx(), &mut msgs);
            s.send(msgs.drain(..));
            if let Some(r) = done {
                break r.map_err(|e| e.to_string());
            }
        }
        if let Some(r) = svc.poll(s.now_us(), &mut msgs) {
            s.send(msgs.drain(..));
            break r.map_err(|e| e.to_string());
        }
        s.send(msgs.drain(..));
        let p = svc.state.progress;
        if svc.state.started && shown != Some(p) && !out.json {
            shown = Some(p);
            if tty {
                eprint!("\r\x1b[K{kind} {}", bar(p));
                let _ = std::io::stderr().flush();
            } else if p.is_multiple_of(20) {
                eprintln!("{kind} {}", bar(p));
            }
        }
    };
    if tty && shown.is_some() {
        eprintln!();
    }
    result
}

/// The outcome said, and on success the values it wrote, read back from the vehicle.
async fn report(
    s: &mut Session,
    out: &Out,
    target: Target,
    kind: CalKind,
    svc: &CalibrationService,
    o: CalOutcome,
) -> u8 {
    let mut json = vec![
        ("command".to_string(), Json::from("calibrate")),
        ("calibration".to_string(), Json::from(kind.name())),
        ("result".to_string(), Json::from(result_name(o.result))),
        ("reason".to_string(), Json::from(o.reason.clone())),
        ("progress".to_string(), Json::from(f64::from(o.progress))),
        (
            "messages".to_string(),
            Json::Arr(
                svc.state
                    .messages
                    .iter()
                    .map(|m| Json::from(m.as_str()))
                    .collect(),
            ),
        ),
    ];
    if !o.done() {
        let why = o.reason.clone().unwrap_or_else(|| result_name(o.result));
        let human = format!("calibrate {kind}: {}: {why}", result_name(o.result));
        return out.fail(exit_code(&o), human, Json::Obj(json));
    }
    // The values it wrote, read back from the vehicle.
    let mut values = Vec::new();
    let mut human = format!("calibrate {kind}: done");
    for name in calibration_params(kind) {
        match s.run(&mut ParamGet::new(target, name)).await {
            Ok(p) => {
                human.push_str(&format!("  {name} = {}", p.value));
                values.push((name.to_string(), Json::from(p.value)));
            }
            Err(e) => return out.service_error(&format!("param get {name}"), &e),
        }
    }
    json.insert(0, ("ok".to_string(), Json::from(true)));
    json.push(("values".to_string(), Json::Obj(values)));
    out.ok(human, Json::Obj(json))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_exit_codes() {
        assert_eq!(parse("mag"), Some(What::Sensor(CalKind::Mag)));
        assert_eq!(parse("cancel"), Some(What::Cancel));
        assert_eq!(parse("baro"), None);
        let o = |result| CalOutcome {
            kind: CalKind::Mag,
            result,
            reason: None,
            progress: 0,
        };
        assert_eq!(exit_code(&o(MavResult::MAV_RESULT_ACCEPTED)), 0);
        assert_eq!(exit_code(&o(MavResult::MAV_RESULT_FAILED)), FAILED);
        assert_eq!(exit_code(&o(MavResult::MAV_RESULT_CANCELLED)), CANCELLED);
        assert_eq!(
            exit_code(&o(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)),
            exit::REFUSED
        );
        assert_eq!(bar(45), "[#########...........]  45%");
    }
}
