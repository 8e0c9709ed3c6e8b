//! The flight screens (main and manual): arm, disarm, land, take off (with "arm and take
//! off"), the manual modes, and the command answers.

use super::mission::start_mission;
use super::params::start_param_set;
use super::services::{start_command, target_or_log};
use crate::app::message::Effect;
use crate::app::model::*;
use crate::services::param::fmt_value;
use crate::services::*;
use crossterm::event::KeyCode;
use mavlink::dialects::common::MavCmd;

/// The flight keys, on every screen; false if `code` is not one.
pub(super) fn key(m: &mut Model, code: KeyCode, fx: &mut Vec<Effect>) -> bool {
    match code {
        KeyCode::Char('a') => {
            m.overlay = Some(Overlay::Confirm {
                action: Action::Arm,
                question: "Arm the motors? y/n".into(),
            });
        }
        KeyCode::Char('d') => {
            if let Some(t) = target_or_log(m) {
                start_command(m, CommandService::disarm(t), fx);
            }
        }
        KeyCode::Char('l') => {
            if let Some(t) = target_or_log(m) {
                start_command(m, CommandService::land(t), fx);
            }
        }
        KeyCode::Char('t') => {
            m.overlay = Some(Overlay::Input {
                purpose: Input::TakeoffAlt,
                text: String::new(),
                error: None,
            });
        }
        KeyCode::Char('v') => match m.vehicle.next_vehicle() {
            Some(next) => {
                let id = next.wanted.unwrap_or(0);
                m.vehicle = next;
                m.history = Default::default();
                m.log(
                    Level::Info,
                    format!("Now following and commanding system {id}"),
                );
            }
            None => m.log(Level::Warn, "No other vehicle heard on this link"),
        },
        KeyCode::Char('j') => {
            m.screen = Screen::Manual;
            m.pad = Default::default();
            m.log(
                Level::Info,
                "Manual flight: sending MANUAL_CONTROL at 20 Hz (Esc or j leaves)",
            );
        }
        _ => return false,
    }
    true
}

/// The manual-flight screen's own keys: sticks, 1/2/3 for the manual modes, `j` to leave.
pub(super) fn manual_key(m: &mut Model, code: KeyCode, fx: &mut Vec<Effect>) -> bool {
    use link_protocol::ModeRequest;
    if m.pad.key(code, m.now_us) {
        return true;
    }
    let req = match code {
        KeyCode::Char('1') => ModeRequest::Stabilized,
        KeyCode::Char('2') => ModeRequest::Altitude,
        KeyCode::Char('3') => ModeRequest::Position,
        KeyCode::Char('j') => {
            m.screen = Screen::Main;
            return true;
        }
        _ => return false,
    };
    if let Some(t) = target_or_log(m) {
        start_command(m, CommandService::mode(t, req), fx);
    }
    true
}

/// The take-off altitude as typed: empty is MIS_TAKEOFF_ALT (None), else range-checked, m.
fn takeoff_alt(text: &str) -> Result<Option<f64>, String> {
    let text = text.trim();
    if text.is_empty() {
        return Ok(None);
    }
    let alt: f64 = text
        .parse()
        .map_err(|_| format!("'{text}' is not a number"))?;
    params::Param::MIS_TAKEOFF_ALT
        .def()
        .check(alt)
        .map_err(|e| e.to_string())?;
    Ok(Some(alt))
}

pub(super) fn takeoff(m: &mut Model, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
    let alt = takeoff_alt(text)?;
    let Some(target) = target_or_log(m) else {
        return Ok(());
    };
    let Some(alt) = alt else {
        start_command(m, CommandService::takeoff(target, f32::NAN), fx);
        return Ok(());
    };
    match m.vehicle.home_alt_amsl_m {
        // NAV_TAKEOFF's param7 is an altitude above mean sea level.
        Some(home) => {
            start_command(m, CommandService::takeoff(target, (home + alt) as f32), fx);
        }
        None => {
            m.log(
                Level::Info,
                format!("Home not known: setting MIS_TAKEOFF_ALT = {alt} for the take-off"),
            );
            start_param_set(m, "MIS_TAKEOFF_ALT", alt, true, fx);
        }
    }
    Ok(())
}

/// The take-off prompt's Enter: disarmed, one confirmation for arming and taking off.
pub(super) fn submit_takeoff(
    m: &mut Model,
    text: &str,
    fx: &mut Vec<Effect>,
) -> Result<(), String> {
    if m.vehicle.armed() != Some(false) {
        return takeoff(m, text, fx);
    }
    // One confirmation for both steps, as QGroundControl's slide-to-confirm.
    let alt = takeoff_alt(text)?;
    let to = alt.map_or_else(
        || {
            format!(
                "MIS_TAKEOFF_ALT ({} m)",
                fmt_value(m.param_or_default("MIS_TAKEOFF_ALT"))
            )
        },
        |a| format!("{} m", fmt_value(a)),
    );
    m.overlay = Some(Overlay::Confirm {
        action: Action::ArmThenTakeoff(text.to_string()),
        question: format!("DISARMED: arm and take off to {to}? y/n"),
    });
    Ok(())
}

/// Step 1 of "arm and …": the arm command; step 2 goes when its ACK says ACCEPTED.
pub(super) fn arm_then(m: &mut Model, next: AfterArm, fx: &mut Vec<Effect>) {
    let Some(t) = target_or_log(m) else {
        return;
    };
    let what = next.what();
    if start_command(m, CommandService::arm(t), fx) {
        m.log(Level::Info, format!("{what}: step 1 of 2, arming"));
        m.after_arm = Some(next);
    } else {
        m.log(Level::Warn, format!("{what}: not started"));
    }
}

/// Step 2 of "arm and …", or why it is not sent.
pub(super) fn after_arm(
    m: &mut Model,
    next: AfterArm,
    armed: Result<(), String>,
    fx: &mut Vec<Effect>,
) {
    let what = next.what();
    if let Err(why) = armed {
        m.log(
            Level::Error,
            format!("{what}: stopped at step 1, arming failed ({why}); nothing else was sent"),
        );
        return;
    }
    match next {
        AfterArm::Takeoff(alt) => {
            m.log(Level::Info, format!("{what}: step 2 of 2, take-off"));
            if let Err(e) = takeoff(m, &alt, fx) {
                m.log(
                    Level::Error,
                    format!("{what}: step 2, take-off not sent: {e}"),
                );
            }
        }
        AfterArm::MissionStart => {
            m.log(Level::Info, format!("{what}: step 2 of 2, mission start"));
            start_mission(m, fx);
        }
    }
}

/// A command's answer: logged; a mission start's also on the mission screen; an arm's
/// decides the second step of "arm and …".
pub(super) fn command_done(m: &mut Model, r: CommandReply, fx: &mut Vec<Effect>) {
    let level = if r.accepted() {
        Level::Info
    } else {
        Level::Error
    };
    m.log(level, r.summary());
    if r.command == MavCmd::MAV_CMD_MISSION_START {
        m.mission.status = r.summary();
    }
    if r.label == "arm" {
        if let Some(next) = m.after_arm.take() {
            let armed = if r.accepted() {
                Ok(())
            } else {
                Err(r.summary())
            };
            after_arm(m, next, armed, fx);
        }
    }
}

/// A command the vehicle never answered; an unanswered arm stops "arm and …".
pub(super) fn command_failed(m: &mut Model, e: ServiceError, fx: &mut Vec<Effect>) {
    m.log(Level::Error, e.to_string());
    if matches!(&e, ServiceError::Timeout { what, .. } if what == "arm") {
        if let Some(next) = m.after_arm.take() {
            after_arm(m, next, Err(e.to_string()), fx);
        }
    }
}
