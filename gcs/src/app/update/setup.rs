//! The set-up screen: the calibrations, started by their digit, cancelled by `x`.

use super::services::{start_command, target_or_log};
use crate::app::message::Effect;
use crate::app::model::*;
use crate::app::setup::{command_params, CALS};
use crate::services::*;
use crossterm::event::{KeyCode, KeyEvent};
use mavlink::dialects::common::MavCmd;

/// Set-up screen: a digit starts that calibration (ESC after a props-off `y`), `x` cancels.
pub(super) fn key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    match k.code {
        KeyCode::Char('x') => start_calibration(m, "cancel", fx),
        KeyCode::Char(c) => {
            let Some(&(name, _, what)) = CALS.iter().find(|(_, key, _)| *key == c) else {
                return;
            };
            if name == "esc" {
                m.overlay = Some(Overlay::Confirm {
                    action: Action::Calibrate(name),
                    question: "ESC calibration: propellers OFF and battery UNPLUGGED? y/n".into(),
                });
            } else {
                m.log(Level::Info, format!("Calibrating: {what}"));
                start_calibration(m, name, fx);
            }
        }
        _ => {}
    }
}

pub(super) fn start_calibration(m: &mut Model, name: &'static str, fx: &mut Vec<Effect>) {
    if let Some(t) = target_or_log(m) {
        let p = command_params(name);
        let label = if name == "cancel" {
            "cancel calibration"
        } else {
            "calibrate"
        };
        let svc = CommandService::new(label, t, MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, p);
        start_command(m, svc, fx);
    }
}
