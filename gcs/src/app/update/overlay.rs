//! The prompts over every screen: y/n confirmations, the parameter diff, and text inputs,
//! whose answers go to the screen that asked.

use super::services::{start_command, target_or_log};
use super::{flight, logs, mission, params, setup};
use crate::app::message::{Effect, FilePurpose};
use crate::app::model::*;
use crate::services::*;
use crossterm::event::{KeyCode, KeyEvent};

pub(super) fn kill_confirm() -> Overlay {
    Overlay::Confirm {
        action: Action::Kill,
        question: "KILL: cut the motors now, in flight too? y/n".into(),
    }
}

pub(super) fn key(m: &mut Model, ov: Overlay, k: KeyEvent, fx: &mut Vec<Effect>) {
    match ov {
        Overlay::Help => {}
        Overlay::Confirm { action, .. } => {
            let yes = matches!(k.code, KeyCode::Char('y') | KeyCode::Char('Y'));
            let kill = action == Action::Kill;
            if yes {
                confirmed(m, action, fx);
            } else if !matches!(action, Action::Quit | Action::MissionClear) {
                m.log(Level::Info, "Cancelled");
            }
            // A cancelled kill gives back the prompt it interrupted, text and all.
            if kill {
                match m.interrupted.take() {
                    Some(ov) if !yes && m.overlay.is_none() => m.overlay = Some(ov),
                    Some(_) => m.log(Level::Info, "The open prompt was closed by the kill"),
                    None => {}
                }
            }
        }
        Overlay::Diff { apply, title, rows } => match (k.code, apply) {
            (KeyCode::Char('y') | KeyCode::Char('Y'), Some(changes)) => {
                confirmed(m, Action::ApplyParams(changes), fx)
            }
            (KeyCode::Up | KeyCode::Down, apply) => {
                m.overlay = Some(Overlay::Diff { title, rows, apply })
            }
            _ => {}
        },
        Overlay::Input {
            purpose, mut text, ..
        } => match k.code {
            KeyCode::Esc => {
                if purpose == Input::ParamSearch {
                    m.params.filter.clear();
                    m.params.selected = 0;
                }
            }
            KeyCode::Enter => {
                if let Err(error) = submit(m, purpose, &text, fx) {
                    m.overlay = Some(Overlay::Input {
                        purpose,
                        text,
                        error: Some(error),
                    });
                }
            }
            KeyCode::Backspace => {
                text.pop();
                params::live(m, purpose, &text);
                m.overlay = Some(Overlay::Input {
                    purpose,
                    text,
                    error: None,
                });
            }
            KeyCode::Char(c) => {
                text.push(c);
                params::live(m, purpose, &text);
                m.overlay = Some(Overlay::Input {
                    purpose,
                    text,
                    error: None,
                });
            }
            _ => {
                m.overlay = Some(Overlay::Input {
                    purpose,
                    text,
                    error: None,
                })
            }
        },
    }
}

fn confirmed(m: &mut Model, action: Action, fx: &mut Vec<Effect>) {
    match action {
        Action::Quit => {
            m.quit = true;
            fx.push(Effect::Quit);
        }
        Action::Arm => {
            if let Some(t) = target_or_log(m) {
                start_command(m, CommandService::arm(t), fx);
            }
        }
        Action::ArmThenTakeoff(alt) => flight::arm_then(m, AfterArm::Takeoff(alt), fx),
        Action::ArmThenMissionStart => flight::arm_then(m, AfterArm::MissionStart, fx),
        Action::Kill => {
            if let Some(t) = target_or_log(m) {
                start_command(m, CommandService::kill(t), fx);
            }
        }
        Action::MissionClear => {
            if let Some(t) = target_or_log(m) {
                let job = MissionJob::Clear(MissionClear::new(t));
                mission::start_mission_job(m, job, "clearing", fx);
            }
        }
        Action::ApplyParams(changes) => {
            for (name, value) in changes {
                params::start_param_set(m, &name, value, false, fx);
            }
        }
        Action::Calibrate(name) => setup::start_calibration(m, name, fx),
        Action::LogErase => logs::erase(m, fx),
    }
}

/// A prompt's Enter, to the screen that asked; `Err` keeps the prompt open with the reason.
fn submit(m: &mut Model, purpose: Input, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
    match purpose {
        Input::TakeoffAlt => flight::submit_takeoff(m, text, fx)?,
        Input::MissionItem { index, insert } => mission::edit_item(m, index, insert, text)?,
        Input::MissionLoad => mission::load(m, text, fx),
        Input::MissionSave => mission::save(m, text, fx)?,
        Input::ParamValue(i) => params::set_typed(m, i, text, fx)?,
        Input::ParamSearch => m.params.filter = text.to_string(),
        Input::ParamLoad => params::read_file(m, FilePurpose::ParamLoad, text, fx),
        Input::ParamDiff => params::read_file(m, FilePurpose::ParamDiff, text, fx),
        Input::ParamSave => params::save(m, text, fx)?,
    }
    Ok(())
}
