//! `update(&mut Model, Message) -> Vec<Effect>`: every change to the model happens here,
//! and everything the outside world must do (send MAVLink, read or write a file, quit)
//! comes back as an effect for the runtime to execute. No I/O and no clock: tested
//! without a terminal or a socket. `update` dispatches; each screen's keys, prompts and
//! service outcomes live in its own file.

mod flight;
pub mod link;
mod logs;
mod mission;
mod overlay;
mod params;
mod services;
mod setup;
mod widgets;

use super::message::{Effect, FilePurpose, Message};
use super::model::*;
use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use services::{step_services, Input, Outcome};

pub fn update(m: &mut Model, msg: Message) -> Vec<Effect> {
    let mut fx = Vec::new();
    match msg {
        Message::Key(k) => key(m, k, &mut fx),
        Message::Mavlink {
            header,
            msg,
            now_us,
        } => {
            m.now_us = m.now_us.max(now_us);
            if link::mavlink_in(m, &header, &msg, &mut fx) {
                let done = step_services(m, &mut fx, Input::Message(&header, &msg));
                finish_all(m, done, &mut fx);
            }
        }
        Message::LinkClosed(why) => m.log(Level::Error, format!("Link closed: {why}")),
        Message::LinkStatus(status) => link::link_status(m, &status),
        Message::Tick { now_us } => {
            m.now_us = m.now_us.max(now_us);
            link::tick(m, &mut fx);
            let done = step_services(m, &mut fx, Input::Tick);
            finish_all(m, done, &mut fx);
        }
        Message::FileRead {
            purpose,
            path,
            result,
        } => file_read(m, purpose, &path, result),
        Message::FileWritten { path, result } => file_written(m, &path, result),
        Message::Plotted { log, result } => logs::plotted(m, log, result),
        Message::Quit => {
            m.quit = true;
            fx.push(Effect::Quit);
        }
    }
    fx
}

fn key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    if k.kind == KeyEventKind::Release {
        return;
    }
    if k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c') {
        m.quit = true;
        fx.push(Effect::Quit);
        return;
    }
    // The kill key: Ctrl-K anywhere, even inside a text prompt, and a plain `k` wherever
    // it is not typed text. No prompt may swallow it.
    let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
    let typing = matches!(m.overlay, Some(Overlay::Input { .. }));
    let kill_asked = matches!(
        m.overlay,
        Some(Overlay::Confirm {
            action: Action::Kill,
            ..
        })
    );
    if k.code == KeyCode::Char('k') && (ctrl || !typing) && !kill_asked {
        m.interrupted = m.overlay.take().filter(|o| *o != Overlay::Help);
        m.overlay = Some(overlay::kill_confirm());
        return;
    }
    if let Some(ov) = m.overlay.take() {
        overlay::key(m, ov, k, fx);
        return;
    }
    if m.screen == Screen::Manual && flight::manual_key(m, k.code, fx) {
        return;
    }
    if app_key(m, k.code, fx) || flight::key(m, k.code, fx) || navigate(m, k.code, fx) {
        return;
    }
    match m.screen {
        Screen::Mission => mission::key(m, k, fx),
        Screen::Params => params::key(m, k, fx),
        Screen::Logs => logs::key(m, k, fx),
        Screen::Setup => setup::key(m, k, fx),
        Screen::Main | Screen::Manual => {}
    }
}

/// Quit and help, on every screen; false if `code` is neither.
fn app_key(m: &mut Model, code: KeyCode, fx: &mut Vec<Effect>) -> bool {
    match code {
        KeyCode::Char('q') => {
            if m.vehicle.armed() == Some(true) {
                let question = "The vehicle is ARMED: quitting stops our heartbeats (it lands after GCS_LOSS_T). Quit? y/n";
                m.overlay = Some(Overlay::Confirm {
                    action: Action::Quit,
                    question: question.into(),
                });
            } else {
                m.quit = true;
                fx.push(Effect::Quit);
            }
        }
        KeyCode::Char('?') => m.overlay = Some(Overlay::Help),
        _ => return false,
    }
    true
}

/// The keys between screens (m, p, L, S, Tab, Esc); false if `code` is not one.
fn navigate(m: &mut Model, code: KeyCode, fx: &mut Vec<Effect>) -> bool {
    let toggle = |m: &mut Model, s: Screen| {
        m.screen = if m.screen == s { Screen::Main } else { s };
    };
    match code {
        KeyCode::Char('m') => toggle(m, Screen::Mission),
        KeyCode::Char('p') => toggle(m, Screen::Params),
        KeyCode::Char('L') => {
            if m.screen == Screen::Logs {
                m.screen = Screen::Main;
            } else {
                logs::enter_logs(m, fx);
            }
        }
        KeyCode::Char('S') => toggle(m, Screen::Setup),
        KeyCode::Tab => match m.screen {
            Screen::Main => m.screen = Screen::Mission,
            Screen::Mission => m.screen = Screen::Params,
            Screen::Params => logs::enter_logs(m, fx),
            Screen::Logs => m.screen = Screen::Setup,
            Screen::Setup | Screen::Manual => m.screen = Screen::Main,
        },
        KeyCode::Esc if m.screen == Screen::Params && !m.params.filter.is_empty() => {
            m.params.filter.clear();
            m.params.selected = 0;
        }
        KeyCode::Esc => m.screen = Screen::Main,
        _ => return false,
    }
    true
}

/// Finished services, each to the screen that started it.
fn finish_all(m: &mut Model, done: Vec<(Outcome, bool)>, fx: &mut Vec<Effect>) {
    for (o, then_takeoff) in done {
        match o {
            Outcome::Command(Ok(r)) => flight::command_done(m, r, fx),
            Outcome::Command(Err(e)) => flight::command_failed(m, e, fx),
            Outcome::Upload(r) => mission::upload_done(m, r),
            Outcome::Download(r) => mission::download_done(m, r, fx),
            Outcome::Clear(r) => mission::clear_done(m, r),
            Outcome::Params(r) => params::download_done(m, r),
            Outcome::Set(r) => params::set_done(m, r, then_takeoff, fx),
            Outcome::LogList(r) => logs::list_done(m, r),
            Outcome::LogData(r) => logs::data_done(m, r, fx),
        }
    }
}

/// A file read for a screen: to that screen, or why not to its status line.
fn file_read(m: &mut Model, purpose: FilePurpose, path: &str, result: Result<String, String>) {
    let text = match result {
        Ok(t) => t,
        Err(e) => {
            let msg = format!("cannot read {path}: {e}");
            match purpose {
                FilePurpose::MissionLoad => m.mission.status = msg.clone(),
                _ => m.params.status = msg.clone(),
            }
            m.log(Level::Error, msg);
            return;
        }
    };
    match purpose {
        FilePurpose::MissionLoad => mission::file_read(m, path, &text),
        FilePurpose::ParamLoad | FilePurpose::ParamDiff => {
            params::file_read(m, purpose, path, &text)
        }
    }
}

/// A file written: said on the status line of the screen that wrote it, and in the log.
fn file_written(m: &mut Model, path: &str, result: Result<(), String>) {
    let (level, text) = match result {
        Ok(()) => (Level::Info, format!("saved {path}")),
        Err(e) => (Level::Error, format!("cannot write {path}: {e}")),
    };
    if m.logs.downloaded.as_deref() == Some(path) {
        m.logs.status = text.clone();
        if level == Level::Error {
            m.logs.downloaded = None;
        }
    } else if m.screen == Screen::Params {
        m.params.status = text.clone();
    } else {
        m.mission.status = text.clone();
    }
    m.log(level, text);
}
