//! The flight actions: `status`, and the one-command subcommands (arm, disarm, kill,
//! takeoff, land, mode, rtl) with their checks before connecting.

use super::out::{exit, Out};
use crate::json::Json;
use crate::services::command::result_name;
use crate::services::param::type_of;
use crate::services::{CommandReply, CommandService, ParamSetService, Target};
use crate::session::Session;
use crate::vehicle::{Prearm, VehicleState};
use std::time::Duration;

/// `kill` without `--yes`: refused before connecting.
pub(crate) fn check_kill(out: &Out, yes: bool) -> Result<(), u8> {
    if yes {
        return Ok(());
    }
    Err(out.fail(
        exit::USAGE,
        "kill cuts the motors, in flight too: add --yes",
        Json::obj([("command", Json::from("kill"))]),
    ))
}

/// A take-off altitude outside MIS_TAKEOFF_ALT's range: refused before connecting.
pub(crate) fn check_takeoff(out: &Out, alt_m: Option<f64>) -> Result<(), u8> {
    let Some(a) = alt_m else { return Ok(()) };
    params::Param::MIS_TAKEOFF_ALT
        .def()
        .check(a)
        .map(|_| ())
        .map_err(|e| {
            out.fail(
                exit::REFUSED,
                format!("take-off altitude: {e}"),
                Json::obj([("command", Json::from("takeoff"))]),
            )
        })
}

/// A mode name we cannot encode: refused before connecting.
pub(crate) fn check_mode(out: &Out, name: &str) -> Result<(), u8> {
    if link_protocol::mode_by_name(name).is_some() {
        return Ok(());
    }
    Err(out.fail(
        exit::USAGE,
        format!(
            "unknown mode {name:?}; expected one of: {}",
            link_protocol::MODE_NAMES
        ),
        Json::obj([("command", Json::from("mode"))]),
    ))
}

fn rc_name(v: &VehicleState) -> Option<&'static str> {
    v.rc_switch_armed().map(|a| if a { "ARM" } else { "KILL" })
}

fn prearm_name(p: Prearm) -> &'static str {
    match p {
        Prearm::Ok => "ok",
        Prearm::Failing => "failing",
        Prearm::Unknown => "unknown",
    }
}

pub(crate) async fn status(s: &mut Session, out: &Out) -> u8 {
    // The vitals stream at 2–10 Hz; wait for one of each, briefly.
    s.settle(Duration::from_millis(1500), |v| {
        v.sys_status.is_some() && v.landed_state.is_some() && v.position.is_some()
    })
    .await;
    let now = s.now_us();
    let v = &s.vehicle;
    let armed = v.armed().unwrap_or(false);
    let state = if armed { "ARMED" } else { "DISARMED" };
    let mode = v.mode_name().unwrap_or("Unknown");
    let (roll, pitch, yaw) = v.attitude.as_ref().map_or((None, None, None), |a| {
        (
            Some((a.roll as f64).to_degrees()),
            Some((a.pitch as f64).to_degrees()),
            Some((a.yaw as f64).to_degrees()),
        )
    });
    let mut human = format!("{state}  mode {mode}  {}", v.landed_name());
    if let (Some(alt), Some(vz)) = (v.alt_m(), v.vz_m_s()) {
        let (alt, vz) = (crate::tidy(alt, 2), crate::tidy(vz, 2));
        human.push_str(&format!("  alt {alt:.2} m  vz {vz:+.2} m/s"));
    }
    human.push_str(&format!("  pre-arm {}", prearm_name(v.prearm())));
    if let Some(t) = v.prearm_text.as_ref().filter(|_| v.prearm() != Prearm::Ok) {
        human.push_str(&format!(" ({t})"));
    }
    if let Some(rc) = rc_name(v) {
        human.push_str(&format!("  RC switch {rc}"));
    }
    human.push_str(&format!(
        "  failsafe {}",
        v.failsafe().unwrap_or_else(|| "none".into())
    ));
    let age = v.heartbeat_age_s(now).unwrap_or(f64::NAN);
    human.push_str(&format!(
        "  link sys {} heartbeat {age:.1} s ago loss {:.1}%",
        v.system_id.unwrap_or(0),
        v.link.loss_pct()
    ));
    let heard: Vec<String> = v.heard.iter().map(u8::to_string).collect();
    human.push_str(&format!("  vehicles heard {}", heard.join(",")));
    let json = Json::obj([
        ("ok", Json::from(true)),
        ("armed", Json::from(armed)),
        ("state", Json::from(state)),
        ("mode", Json::from(mode)),
        ("system_id", Json::from(v.system_id.map(|s| s as f64))),
        (
            "systems_heard",
            Json::Arr(v.heard.iter().map(|&s| Json::from(s as f64)).collect()),
        ),
        ("landed_state", Json::from(v.landed_name())),
        ("alt_m", Json::from(v.alt_m())),
        ("vz_m_s", Json::from(v.vz_m_s())),
        ("roll_deg", Json::from(roll)),
        ("pitch_deg", Json::from(pitch)),
        ("yaw_deg", Json::from(yaw)),
        ("prearm", Json::from(prearm_name(v.prearm()))),
        ("prearm_reason", Json::from(v.prearm_text.clone())),
        ("rc_switch", Json::from(rc_name(v))),
        ("failsafe", Json::from(v.failsafe())),
        (
            "link",
            Json::obj([
                ("address", Json::from(s.address.as_str())),
                ("heartbeat_age_s", Json::from(age)),
                ("loss_pct", Json::from(v.link.loss_pct())),
                ("received", Json::from(v.link.received)),
                ("lost", Json::from(v.link.lost)),
            ]),
        ),
    ]);
    out.ok(human, json)
}

fn reply_json(r: &CommandReply) -> Json {
    Json::obj([
        ("ok", Json::from(r.accepted())),
        ("command", Json::from(r.label)),
        ("result", Json::from(result_name(r.result))),
        ("reason", Json::from(r.reason.clone())),
        ("attempts", Json::from(r.attempts as f64)),
    ])
}

/// Runs a command; `Ok` if accepted, else the exit code already reported.
pub(crate) async fn run_command(
    s: &mut Session,
    out: &Out,
    mut svc: CommandService,
    quiet: bool,
) -> Result<CommandReply, u8> {
    let label = svc.label();
    match s.run(&mut svc).await {
        Ok(r) if r.accepted() => {
            if !quiet {
                out.ok(r.summary(), reply_json(&r));
            }
            Ok(r)
        }
        Ok(r) => Err(out.fail(exit::REFUSED, r.summary(), reply_json(&r))),
        Err(e) => Err(out.service_error(label, &e)),
    }
}

pub(crate) async fn command(s: &mut Session, out: &Out, svc: CommandService) -> u8 {
    match run_command(s, out, svc, false).await {
        Ok(_) => exit::OK,
        Err(code) => code,
    }
}

pub(crate) async fn takeoff(s: &mut Session, out: &Out, target: Target, alt_m: Option<f64>) -> u8 {
    let param7 = match alt_m {
        None => f32::NAN,
        Some(alt) => {
            // NAV_TAKEOFF's altitude is above mean sea level: it needs home (streamed at 1 Hz).
            s.settle(Duration::from_millis(1500), |v| v.home_alt_amsl_m.is_some())
                .await;
            match s.vehicle.home_alt_amsl_m {
                Some(home) => (home + alt) as f32,
                None => {
                    eprintln!(
                        "gcs: home is not known: setting MIS_TAKEOFF_ALT = {alt} for the take-off"
                    );
                    let mut set = ParamSetService::new(
                        target,
                        "MIS_TAKEOFF_ALT",
                        alt,
                        type_of("MIS_TAKEOFF_ALT"),
                    );
                    match s.run(&mut set).await {
                        Ok(r) if r.accepted => {}
                        Ok(r) => {
                            return out.fail(
                                exit::REFUSED,
                                format!("takeoff: {}", r.summary()),
                                Json::obj([("command", Json::from("takeoff"))]),
                            )
                        }
                        Err(e) => return out.service_error("takeoff", &e),
                    }
                    f32::NAN
                }
            }
        }
    };
    command(s, out, CommandService::takeoff(target, param7)).await
}
