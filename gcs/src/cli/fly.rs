//! `gcs fly FILE`: upload, arm, start, then follow the flight to its landing with a
//! progress line, and report the flight's figures.

use super::actions::run_command;
use super::mission::upload;
use super::out::{exit, Out};
use crate::fly::{progress_bar, FlightRecorder};
use crate::json::Json;
use crate::services::{CommandService, Target};
use crate::session::{Inbound, Session};
use crate::signals::Interrupts;
use crate::vehicle::Prearm;
use link_protocol::codes::EventId;
use link_protocol::mission::{Mission, MissionItem};
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::time::Duration;

fn item_name(m: &Mission, seq: usize) -> &'static str {
    match m.items().get(seq) {
        Some(MissionItem::Takeoff { .. }) => "takeoff",
        Some(MissionItem::Hold { .. }) => "hold",
        Some(MissionItem::Waypoint { .. }) => "waypoint",
        Some(MissionItem::Land | MissionItem::LandAt { .. }) => "land",
        Some(MissionItem::ChangeSpeed { .. }) => "speed",
        Some(MissionItem::Delay { .. }) => "delay",
        Some(MissionItem::LoiterUnlimited { .. }) => "loiter",
        Some(MissionItem::Yaw { .. }) => "yaw",
        Some(MissionItem::Jump { .. }) => "jump",
        None => "done",
    }
}

/// Seconds `fly` waits for the pre-arm checks before it tries to arm anyway.
const FLY_PREARM_WAIT_S: f64 = 60.0;
/// Seconds the link may be silent during a flight before `fly` gives up.
const FLY_LINK_GIVE_UP_S: f64 = 10.0;

/// Ctrl-C before the mission starts: stop, and say what state the vehicle is left in.
fn fly_interrupted_on_ground(s: &Session) -> u8 {
    let state = if s.vehicle.armed() == Some(true) {
        "ARMED on the ground: it disarms itself after COM_DISARM_PRFLT"
    } else {
        "disarmed"
    };
    eprintln!("gcs: interrupted before the mission started; the vehicle is {state}");
    exit::INTERRUPTED
}

pub(crate) async fn fly(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
    timeout_s: f64,
    interrupts: &mut Interrupts,
) -> u8 {
    match interrupts
        .unless(fly_start(s, out, target, file, timeout_s))
        .await
    {
        Some(Ok((m, ground_alt_m))) => {
            let flight = Flight {
                target,
                file,
                timeout_s,
                mission: &m,
                ground_alt_m,
            };
            fly_follow(s, out, &flight, interrupts).await
        }
        Some(Err(code)) => code,
        None => fly_interrupted_on_ground(s),
    }
}

/// Upload, arm and start; returns the mission and the take-off point's altitude.
async fn fly_start(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
    timeout_s: f64,
) -> Result<(Mission, Option<f64>), u8> {
    eprintln!("gcs: uploading {}", file.display());
    let (loaded, _) = upload(s, out, target, file).await?;
    let m = loaded.mission;
    // A vehicle that has just booted refuses to arm until its estimator converges.
    s.settle(Duration::from_secs(1), |v| v.sys_status.is_some())
        .await;
    if s.vehicle.prearm() == Prearm::Failing {
        eprintln!("gcs: waiting for the pre-arm checks to pass");
        let wait = Duration::from_secs_f64(timeout_s.clamp(0.0, FLY_PREARM_WAIT_S));
        s.settle(wait, |v| v.prearm() != Prearm::Failing).await;
    }
    eprintln!("gcs: arming");
    run_command(s, out, CommandService::arm(target), true).await?;
    // The take-off point's altitude is the reference for the hold error.
    s.settle(Duration::from_secs(1), |v| v.position.is_some())
        .await;
    let ground_alt_m = s.vehicle.alt_m();
    eprintln!("gcs: starting the mission");
    run_command(
        s,
        out,
        CommandService::mission_start(target, Some(m.len() as u16)),
        true,
    )
    .await?;
    Ok((m, ground_alt_m))
}

/// What `fly` follows once the mission has started.
struct Flight<'a> {
    target: Target,
    file: &'a Path,
    timeout_s: f64,
    mission: &'a Mission,
    ground_alt_m: Option<f64>,
}

/// Follows the flight to its landing. The first Ctrl-C commands Hold; the second exits and
/// leaves the vehicle as it is.
async fn fly_follow(s: &mut Session, out: &Out, f: &Flight<'_>, interrupts: &mut Interrupts) -> u8 {
    let fail_json = || Json::obj([("file", Json::from(f.file.display().to_string()))]);
    let start = s.now_us();
    let mut held = false;
    let mut rec = FlightRecorder::new(f.mission, start).with_ground(f.ground_alt_m);
    let mut progress = Progress::new();
    loop {
        let now = s.now_us();
        let Some(inbound) = interrupts.unless(s.recv(Duration::from_millis(50))).await else {
            progress.end_line();
            if let Some(code) = ctrl_c(s, f.target, &mut held, interrupts).await {
                return code;
            }
            continue;
        };
        if let Some(inb) = inbound {
            if let Some(why) = observe(s, &mut rec, &inb, progress.tty) {
                return out.fail(exit::REFUSED, format!("flight aborted: {why}"), fail_json());
            }
        }
        if rec.finished() {
            break;
        }
        let elapsed_s = now.saturating_sub(start) as f64 * 1e-6;
        if let Some((code, why)) = give_up(s, &rec, f.timeout_s, elapsed_s, held, now) {
            return out.fail(code, why, fail_json());
        }
        progress.show(s, f.mission, now);
    }
    progress.end_line();
    landed(s, out, &rec, f.mission)
}

/// A Ctrl-C in flight: the first commands Hold (`None`: keep following), the second exits.
async fn ctrl_c(
    s: &mut Session,
    target: Target,
    held: &mut bool,
    interrupts: &mut Interrupts,
) -> Option<u8> {
    if *held {
        eprintln!(
            "gcs: second Ctrl-C: exiting; the vehicle is left as it is: {}, {}, {}",
            if s.vehicle.armed() == Some(true) {
                "ARMED"
            } else {
                "disarmed"
            },
            s.vehicle.mode_name().unwrap_or("mode unknown"),
            s.vehicle.landed_name()
        );
        return Some(exit::INTERRUPTED);
    }
    *held = true;
    let hold = CommandService::set_mode(
        target,
        link_protocol::px4::MAIN_AUTO,
        link_protocol::px4::AUTO_LOITER,
    );
    let answer = match interrupts.unless(s.run(&mut hold.clone())).await {
        Some(Ok(r)) => r.summary(),
        Some(Err(e)) => e.to_string(),
        None => {
            eprintln!(
                "gcs: second Ctrl-C while commanding Hold: exiting; the vehicle is left as it is"
            );
            return Some(exit::INTERRUPTED);
        }
    };
    eprintln!(
        "gcs: Ctrl-C: commanded Hold ({answer}); the vehicle holds where it is. \
         Ctrl-C again exits and leaves it as it is"
    );
    None
}

/// Records one message and prints the vehicle's text; `Some(why)` when the motors were cut.
fn observe(s: &Session, rec: &mut FlightRecorder, inb: &Inbound, tty: bool) -> Option<String> {
    rec.observe(&s.vehicle, &inb.msg, inb.now_us);
    if let Some(t) = &inb.text {
        if tty {
            eprint!("\r\x1b[K");
        }
        eprintln!("vehicle: {}", t.text);
    }
    // The code decides; the STATUSTEXT before it gives the words.
    if let mavlink::dialects::common::MavMessage::EVENT(e) = &inb.msg {
        if EventId::from_id(e.id) == Some(EventId::MotorsCut) {
            let why = s.vehicle.kill_text.clone();
            return Some(why.unwrap_or_else(|| "motors cut".into()));
        }
    }
    None
}

/// Why to stop following (exit code and words): too long, the link silent, or disarmed.
fn give_up(
    s: &Session,
    rec: &FlightRecorder,
    timeout_s: f64,
    elapsed_s: f64,
    held: bool,
    now: u64,
) -> Option<(u8, String)> {
    // Held by Ctrl-C, the mission will not finish by itself: wait for the second one.
    if elapsed_s > timeout_s && !held {
        let why = format!("the flight did not finish within {timeout_s} s");
        return Some((exit::NO_ANSWER, why));
    }
    if s.vehicle
        .heartbeat_age_s(now)
        .is_some_and(|a| a > FLY_LINK_GIVE_UP_S)
    {
        let why = format!("link lost: no heartbeat for {FLY_LINK_GIVE_UP_S} s");
        return Some((exit::NO_ANSWER, why));
    }
    if !rec.airborne() && elapsed_s > 3.0 && s.vehicle.armed() == Some(false) {
        let why = "the vehicle disarmed before taking off".to_string();
        return Some((exit::REFUSED, why));
    }
    None
}

/// The progress line on stderr: redrawn in place on a terminal, one line per item otherwise.
struct Progress {
    tty: bool,
    last_draw_us: u64,
    last_item: usize,
}

impl Progress {
    fn new() -> Self {
        Progress {
            tty: std::io::stderr().is_terminal(),
            last_draw_us: 0,
            last_item: usize::MAX,
        }
    }

    fn show(&mut self, s: &Session, m: &Mission, now: u64) {
        let seq = s
            .vehicle
            .mission_current
            .as_ref()
            .map_or(0, |c| c.seq as usize);
        let line = format!(
            "{} {}/{} {:<8} alt {:5.2} m  vz {:+.2} m/s  {}",
            progress_bar(seq, m.len(), 20),
            (seq + 1).min(m.len()),
            m.len(),
            item_name(m, seq),
            crate::tidy(s.vehicle.alt_m().unwrap_or(0.0), 2),
            crate::tidy(s.vehicle.vz_m_s().unwrap_or(0.0), 2),
            s.vehicle.landed_name(),
        );
        if self.tty && now.saturating_sub(self.last_draw_us) > 200_000 {
            eprint!("\r\x1b[K{line}");
            let _ = std::io::stderr().flush();
            self.last_draw_us = now;
        } else if !self.tty && seq != self.last_item {
            eprintln!("{line}");
        }
        self.last_item = seq;
    }

    /// Ends a line drawn in place, so that what follows starts on its own.
    fn end_line(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// The landed report: the flight's figures.
fn landed(s: &Session, out: &Out, rec: &FlightRecorder, m: &Mission) -> u8 {
    let f = rec.figures(s.now_us());
    let opt =
        |v: Option<f64>, unit: &str| v.map_or("n/a".to_string(), |v| format!("{v:.3} {unit}"));
    let human = format!(
        "landed: max hold altitude error {}, touchdown speed {}, duration {:.1} s, max height {:.2} m",
        opt(f.max_hold_alt_error_m, "m"),
        opt(f.touchdown_speed_m_s, "m/s"),
        f.duration_s,
        f.max_height_m
    );
    out.ok(
        human,
        Json::obj([
            ("ok", Json::from(true)),
            ("items", Json::from(m.len() as f64)),
            ("max_hold_alt_error_m", Json::from(f.max_hold_alt_error_m)),
            ("touchdown_speed_m_s", Json::from(f.touchdown_speed_m_s)),
            ("duration_s", Json::from(f.duration_s)),
            ("max_height_m", Json::from(f.max_height_m)),
        ]),
    )
}
