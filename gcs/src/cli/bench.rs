//! Bench subcommands (rcmotor): `gcs motor-test N PCT [--seconds S]` (MAV_CMD_DO_MOTOR_TEST)
//! and `gcs calibrate esc|rc` (MAV_CMD_PREFLIGHT_CALIBRATION param7 / param4, followed
//! through PX4's `[cal]` STATUSTEXT lines to the final COMMAND_ACK). Both spin or power
//! motors, so they ask for a props-off confirmation (`--yes` skips it).

use super::out::{exit, Out};
use crate::json::Json;
use crate::services::command::{command_long, result_name};
use crate::services::{CommandService, Target};
use crate::session::Session;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, COMMAND_LONG_DATA};
use std::io::{BufRead, IsTerminal, Write};
use std::time::{Duration, Instant};

/// What `gcs calibrate` runs on the bench (the sensor calibrations are cal's).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchCal {
    /// ESC range: maximum then minimum pulse; the battery is connected in between.
    Esc,
    /// RC ranges: sweep the sticks to their extremes, then centre them.
    Rc,
}

impl BenchCal {
    pub fn name(self) -> &'static str {
        match self {
            BenchCal::Esc => "esc",
            BenchCal::Rc => "rc",
        }
    }

    /// PREFLIGHT_CALIBRATION's parameters (PX4: RC is param4 = 1, ESC param7 = 1).
    pub fn params(self) -> [f32; 7] {
        let mut p = [0.0; 7];
        match self {
            BenchCal::Rc => p[3] = 1.0,
            BenchCal::Esc => p[6] = 1.0,
        }
        p
    }
}

/// The motor test's numbers, checked before anything is sent.
pub fn check_motor_test(motor: u8, percent: f64, seconds: f64) -> Result<(), String> {
    if !(1..=4).contains(&motor) {
        return Err(format!(
            "motor {motor} is not 1..4 (1 front-left, 2 rear-left, 3 rear-right, 4 front-right)"
        ));
    }
    if !(percent.is_finite() && (0.0..=100.0).contains(&percent)) {
        return Err(format!("throttle {percent} % is not 0..100"));
    }
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 30.0) {
        return Err(format!("--seconds {seconds} is not in (0, 30]"));
    }
    Ok(())
}

/// Whether a props-off answer confirms.
pub fn confirms(answer: &str) -> bool {
    matches!(answer.trim().to_ascii_lowercase().as_str(), "y" | "yes")
}

/// Asks on the terminal; refuses without one (scripts pass `--yes`).
fn props_off(what: &str, yes: bool) -> Result<(), String> {
    if yes {
        return Ok(());
    }
    if !std::io::stdin().is_terminal() {
        return Err(format!(
            "{what} spins motors: take the propellers off and add --yes (no terminal to ask on)"
        ));
    }
    eprint!("{what} spins motors. Propellers off? [y/N] ");
    let _ = std::io::stderr().flush();
    let mut line = String::new();
    let _ = std::io::stdin().lock().read_line(&mut line);
    if confirms(&line) {
        Ok(())
    } else {
        Err(format!("{what} not started: not confirmed"))
    }
}

pub async fn motor_test(
    s: &mut Session,
    out: &Out,
    target: Target,
    motor: u8,
    percent: f64,
    seconds: f64,
) -> u8 {
    let p = [
        motor as f32,
        0.0,
        percent as f32,
        seconds as f32,
        0.0,
        0.0,
        0.0,
    ];
    let mut svc = CommandService::new("motor-test", target, MavCmd::MAV_CMD_DO_MOTOR_TEST, p);
    let fields = |result: String, reason: Option<String>, code: Option<i32>| {
        Json::obj([
            ("command", Json::from("motor-test")),
            ("motor", Json::from(f64::from(motor))),
            ("percent", Json::from(percent)),
            ("seconds", Json::from(seconds)),
            ("result", Json::from(result)),
            ("reason", reason.map_or(Json::Null, Json::from)),
            (
                "refusal_code",
                code.map_or(Json::Null, |c| Json::from(f64::from(c))),
            ),
        ])
    };
    match s.run(&mut svc).await {
        Ok(r) if r.accepted() => out.ok(
            format!("motor-test: motor {motor} at {percent} % for {seconds} s: ACCEPTED"),
            with_ok(fields(result_name(r.result), None, None)),
        ),
        Ok(r) => out.fail(
            exit::REFUSED,
            r.summary(),
            fields(
                result_name(r.result),
                r.reason.clone(),
                r.refusal.map(|c| c.code()),
            ),
        ),
        Err(e) => out.service_error("motor-test", &e),
    }
}

/// Longest wait for a calibration's final answer, s (RC: CAL_RC_TIMEOUT is 90 s by default;
/// ESC: 30 s for the battery, then the pulses).
const CAL_WAIT_S: f64 = 700.0;
/// Resend the start this often until the vehicle answers, s.
const START_RESEND_S: f64 = 1.0;

pub async fn calibrate(s: &mut Session, out: &Out, target: Target, which: BenchCal) -> u8 {
    let cmd = |confirmation: u8| calibration_command(target, which.params(), confirmation);
    let name = which.name();
    let started = Instant::now();
    let mut sent_at: Option<Instant> = None;
    let mut attempts = 0u8;
    let mut answered = false;
    let mut texts: Vec<String> = Vec::new();
    let mut last_progress = 0u8;
    let json =
        |result: &str, texts: &[String], progress: u8| cal_json(name, result, texts, progress);
    while started.elapsed().as_secs_f64() < CAL_WAIT_S {
        if !answered && sent_at.is_none_or(|t| t.elapsed().as_secs_f64() > START_RESEND_S) {
            if attempts >= 4 {
                return out.fail(
                    exit::NO_ANSWER,
                    format!("calibrate {name}: no answer"),
                    json("NO_ANSWER", &texts, 0),
                );
            }
            s.send([cmd(attempts)]);
            attempts += 1;
            sent_at = Some(Instant::now());
        }
        let Some(inb) = s.recv(Duration::from_millis(100)).await else {
            continue;
        };
        if let Some(t) = &inb.text {
            if t.text.starts_with("[cal]") || t.text.starts_with("Calibration denied") {
                if let Some(p) = progress_of(&t.text) {
                    last_progress = p;
                } else if !out.json {
                    eprintln!("{}", t.text);
                }
                texts.push(t.text.clone());
            }
        }
        let MavMessage::COMMAND_ACK(a) = &inb.msg else {
            continue;
        };
        if a.command != MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION {
            continue;
        }
        answered = true;
        match a.result {
            MavResult::MAV_RESULT_IN_PROGRESS => {}
            MavResult::MAV_RESULT_ACCEPTED => {
                return out.ok(
                    format!("calibrate {name}: done"),
                    with_ok(json("ACCEPTED", &texts, 100)),
                )
            }
            r => {
                let why = failure_text(&texts);
                return out.fail(
                    exit::REFUSED,
                    format!("calibrate {name}: {}: {why}", result_name(r)),
                    json(&result_name(r), &texts, last_progress),
                );
            }
        }
    }
    out.fail(
        exit::NO_ANSWER,
        format!("calibrate {name}: no final answer within {CAL_WAIT_S} s"),
        json("NO_ANSWER", &texts, last_progress),
    )
}

/// PREFLIGHT_CALIBRATION with the bench calibration's parameters, attempt `confirmation`.
fn calibration_command(target: Target, p: [f32; 7], confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        confirmation,
        ..command_long(target, MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, p)
    })
}

/// A bench calibration's result as JSON, with the `[cal]` lines seen.
fn cal_json(name: &str, result: &str, texts: &[String], progress: u8) -> Json {
    Json::obj([
        ("command", Json::from("calibrate")),
        ("calibration", Json::from(name)),
        ("result", Json::from(result)),
        ("progress", Json::from(f64::from(progress))),
        (
            "messages",
            Json::Arr(texts.iter().map(|t| Json::from(t.as_str())).collect()),
        ),
    ])
}

/// The vehicle's words for a failure: its last line that says failed, denied or cancelled.
fn failure_text(texts: &[String]) -> String {
    texts
        .iter()
        .rev()
        .find(|t| t.contains("failed") || t.contains("denied") || t.contains("cancelled"))
        .cloned()
        .unwrap_or_default()
}

/// A successful result's JSON: `"ok": true` first, as `Out::fail` puts `false`.
fn with_ok(mut json: Json) -> Json {
    if let Json::Obj(fields) = &mut json {
        fields.insert(0, ("ok".into(), Json::Bool(true)));
    }
    json
}

/// `[cal] progress <N>` → N.
pub fn progress_of(text: &str) -> Option<u8> {
    text.strip_prefix("[cal] progress <")?
        .strip_suffix('>')?
        .parse()
        .ok()
}

/// The confirmation step for both subcommands; `Err` is the exit code, already reported.
pub fn confirm(out: &Out, what: &str, yes: bool) -> Result<(), u8> {
    props_off(what, yes)
        .map_err(|e| out.fail(exit::REFUSED, e, Json::obj([("command", Json::from(what))])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motor_test_numbers_are_checked_before_sending() {
        assert!(check_motor_test(1, 20.0, 2.0).is_ok());
        assert!(check_motor_test(0, 20.0, 2.0)
            .unwrap_err()
            .contains("motor 0 is not 1..4"));
        assert!(check_motor_test(5, 20.0, 2.0).is_err());
        assert!(check_motor_test(2, 101.0, 2.0)
            .unwrap_err()
            .contains("101 %"));
        assert!(check_motor_test(2, 10.0, 0.0)
            .unwrap_err()
            .contains("--seconds"));
        assert!(check_motor_test(2, 10.0, 31.0).is_err());
    }

    #[test]
    fn calibration_parameters_follow_px4() {
        assert_eq!(BenchCal::Rc.params(), [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(BenchCal::Esc.params(), [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn progress_and_confirmation_parse() {
        assert_eq!(progress_of("[cal] progress <42>"), Some(42));
        assert_eq!(progress_of("[cal] calibration done: rc"), None);
        assert!(confirms("y\n") && confirms(" YES ") && !confirms("") && !confirms("no"));
    }
}
