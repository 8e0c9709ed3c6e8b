//! `update(&mut Model, Message) -> Vec<Effect>`: every change to the model happens here,
//! and everything the outside world must do (send MAVLink, read or write a file, quit)
//! comes back as an effect for the runtime to execute. No I/O and no clock: tested
//! without a terminal or a socket.

use super::edit;
use super::model::*;
use crate::log_services::{Downloaded, LogDownload, LogEntry, LogList};
use crate::mission_files;
use crate::services::param::{fmt_value, same_value, type_of};
use crate::services::*;
use crate::vehicle::LinkState;
use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use link_protocol::mission::{Mission, MissionError};
use link_protocol::{items_to_mission, mission_to_items, param_name};
use mavlink::dialects::common::{MavCmd, MavMessage};
use mavlink::MavHeader;
use params::{ParamSet, TABLE};

// MAVLink messages are most of the traffic; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Message {
    Key(KeyEvent),
    Mavlink {
        header: MavHeader,
        msg: MavMessage,
        now_us: u64,
    },
    LinkClosed(String),
    /// The link itself reports (a TCP link lost and reconnecting, or back).
    LinkStatus(String),
    Tick {
        now_us: u64,
    },
    FileRead {
        purpose: FilePurpose,
        path: String,
        result: Result<String, String>,
    },
    FileWritten {
        path: String,
        result: Result<(), String>,
    },
    /// A plot of a downloaded log finished: the SVG files, or why not.
    Plotted {
        log: String,
        result: Result<Vec<String>, String>,
    },
    /// Ctrl-C or SIGTERM from outside the terminal.
    Quit,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilePurpose {
    MissionLoad,
    ParamLoad,
    ParamDiff,
}

// Sends are most of the effects; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    Send(MavMessage),
    ReadFile {
        path: String,
        purpose: FilePurpose,
    },
    WriteFile {
        path: String,
        contents: String,
    },
    /// A downloaded log, written atomically.
    WriteBytes {
        path: String,
        bytes: Vec<u8>,
    },
    /// `gcs plot` of a log file, off the UI thread; answers with `Message::Plotted`.
    Plot {
        log: String,
    },
    Quit,
}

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
            mavlink_in(m, &header, &msg, &mut fx);
        }
        Message::LinkClosed(why) => m.log(Level::Error, format!("Link closed: {why}")),
        Message::LinkStatus(text) => {
            let level = if text.contains("reconnected") {
                Level::Info
            } else {
                Level::Warn
            };
            m.log(level, text)
        }
        Message::Tick { now_us } => {
            m.now_us = m.now_us.max(now_us);
            tick(m, &mut fx);
        }
        Message::FileRead {
            purpose,
            path,
            result,
        } => file_read(m, purpose, &path, result),
        Message::FileWritten { path, result } => {
            let (level, text) = match result {
                Ok(()) => (Level::Info, format!("saved {path}")),
                Err(e) => (Level::Error, format!("cannot write {path}: {e}")),
            };
            if m.logs.downloaded.as_deref() == Some(path.as_str()) {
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
        Message::Plotted { log, result } => {
            m.logs.plotting = false;
            let (level, text) = match result {
                Ok(files) => {
                    let dir = crate::plot::default_dir(std::path::Path::new(&log));
                    let text = format!("{} plot(s) of {log} in {}", files.len(), dir.display());
                    m.logs.plots = files;
                    (Level::Info, text)
                }
                Err(e) => (Level::Error, format!("cannot plot {log}: {e}")),
            };
            m.logs.status = text.clone();
            m.log(level, text);
        }
        Message::Quit => {
            m.quit = true;
            fx.push(Effect::Quit);
        }
    }
    fx
}

fn sends(out: Vec<MavMessage>, fx: &mut Vec<Effect>) {
    fx.extend(out.into_iter().map(Effect::Send));
}

fn target_or_log(m: &mut Model) -> Option<Target> {
    let t = m.vehicle.target();
    if t.is_none() {
        m.log(Level::Warn, "No vehicle yet: waiting for its heartbeat");
    }
    t
}

/// Sends a command; false when an earlier one of the same kind is still unanswered.
fn start_command(m: &mut Model, mut svc: CommandService, fx: &mut Vec<Effect>) -> bool {
    if let Some(i) = m.commands.iter().position(|c| c.command() == svc.command()) {
        // One ACK cannot be told from another: a kill replaces a pending (dis)arm, a
        // cancel a calibration waiting for its final ACK; anything else waits its turn.
        if matches!(svc.label(), "kill" | "cancel calibration") {
            m.commands.remove(i);
        } else {
            let busy = m.commands[i].label();
            m.log(
                Level::Warn,
                format!(
                    "{}: still waiting for the vehicle to answer {busy}",
                    svc.label()
                ),
            );
            return false;
        }
    }
    let mut out = Vec::new();
    svc.start(m.now_us, &mut out);
    m.log(Level::Info, format!("{} sent", svc.label()));
    sends(out, fx);
    m.commands.push(svc);
    true
}

fn start_param_set(
    m: &mut Model,
    name: &str,
    value: f64,
    then_takeoff: bool,
    fx: &mut Vec<Effect>,
) {
    let Some(target) = target_or_log(m) else {
        return;
    };
    let mut svc = ParamSetService::new(target, name, value, type_of(name));
    let mut out = Vec::new();
    svc.start(m.now_us, &mut out);
    sends(out, fx);
    m.params.status = format!("{name} = {} sent", fmt_value(value));
    m.params.sets.retain(|j| j.svc.name() != name);
    m.params.sets.push(ParamSetJob { svc, then_takeoff });
}

fn start_param_download(m: &mut Model, fx: &mut Vec<Effect>) {
    let Some(target) = target_or_log(m) else {
        return;
    };
    let mut dl = ParamDownload::new(target);
    let mut out = Vec::new();
    dl.start(m.now_us, &mut out);
    sends(out, fx);
    m.params.download = Some(dl);
    m.params.status = "downloading parameters".into();
}

fn start_mission_job(m: &mut Model, mut job: MissionJob, what: &str, fx: &mut Vec<Effect>) {
    if m.mission.job.is_some() {
        m.mission.status = "busy: a mission transfer is running".into();
        return;
    }
    let mut out = Vec::new();
    match &mut job {
        MissionJob::Upload(s) => s.start(m.now_us, &mut out),
        MissionJob::Download(s) => s.start(m.now_us, &mut out),
        MissionJob::Clear(s) => s.start(m.now_us, &mut out),
    }
    sends(out, fx);
    m.mission.status = format!("{what}…");
    m.mission.job = Some(job);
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

fn takeoff(m: &mut Model, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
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
        m.overlay = Some(kill_confirm());
        return;
    }
    if let Some(ov) = m.overlay.take() {
        overlay_key(m, ov, k, fx);
        return;
    }
    if m.screen == Screen::Manual && manual_key(m, k.code, fx) {
        return;
    }
    match k.code {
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
        KeyCode::Char('j') => {
            m.screen = Screen::Manual;
            m.pad = Default::default();
            m.log(
                Level::Info,
                "Manual flight: sending MANUAL_CONTROL at 20 Hz (Esc or j leaves)",
            );
        }
        KeyCode::Char('m') => {
            m.screen = if m.screen == Screen::Mission {
                Screen::Main
            } else {
                Screen::Mission
            }
        }
        KeyCode::Char('p') => {
            m.screen = if m.screen == Screen::Params {
                Screen::Main
            } else {
                Screen::Params
            }
        }
        KeyCode::Char('L') => {
            if m.screen == Screen::Logs {
                m.screen = Screen::Main;
            } else {
                enter_logs(m, fx);
            }
        }
        KeyCode::Char('S') => {
            m.screen = if m.screen == Screen::Setup {
                Screen::Main
            } else {
                Screen::Setup
            }
        }
        KeyCode::Tab => match m.screen {
            Screen::Main => m.screen = Screen::Mission,
            Screen::Mission => m.screen = Screen::Params,
            Screen::Params => enter_logs(m, fx),
            Screen::Logs => m.screen = Screen::Setup,
            Screen::Setup | Screen::Manual => m.screen = Screen::Main,
        },
        KeyCode::Esc if m.screen == Screen::Params && !m.params.filter.is_empty() => {
            m.params.filter.clear();
            m.params.selected = 0;
        }
        KeyCode::Esc => m.screen = Screen::Main,
        _ => match m.screen {
            Screen::Mission => mission_key(m, k, fx),
            Screen::Params => params_key(m, k, fx),
            Screen::Logs => logs_key(m, k, fx),
            Screen::Setup => setup_key(m, k, fx),
            Screen::Main | Screen::Manual => {}
        },
    }
}

/// Set-up screen: a digit starts that calibration (ESC after a props-off `y`), `x` cancels.
fn setup_key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    use super::setup::CALS;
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

fn start_calibration(m: &mut Model, name: &'static str, fx: &mut Vec<Effect>) {
    if let Some(t) = target_or_log(m) {
        let p = super::setup::command_params(name);
        let label = if name == "cancel" {
            "cancel calibration"
        } else {
            "calibrate"
        };
        let svc = CommandService::new(label, t, MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, p);
        start_command(m, svc, fx);
    }
}

/// The log screen lists the vehicle's logs the first time it opens.
fn enter_logs(m: &mut Model, fx: &mut Vec<Effect>) {
    m.screen = Screen::Logs;
    if m.logs.entries.is_empty() && m.logs.job.is_none() {
        start_log_list(m, fx);
    }
}

fn start_log_list(m: &mut Model, fx: &mut Vec<Effect>) {
    let Some(t) = target_or_log(m) else {
        m.logs.status = "no vehicle yet".into();
        return;
    };
    let mut svc = LogList::new(t);
    let mut out = Vec::new();
    svc.start(m.now_us, &mut out);
    sends(out, fx);
    m.logs.job = Some(LogJob::List(svc));
    m.logs.status = "listing the vehicle's logs".into();
}

fn logs_key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    let n = m.logs.entries.len();
    if move_selection(&mut m.logs.selected, n, k.code) {
        return;
    }
    let busy = m.logs.job.is_some();
    match k.code {
        _ if busy && matches!(k.code, KeyCode::Enter | KeyCode::Char('r' | 'e')) => {
            m.logs.status = "busy: one log transfer at a time".into();
        }
        KeyCode::Char('r') => start_log_list(m, fx),
        KeyCode::Enter if n > 0 => {
            let Some(t) = target_or_log(m) else { return };
            let entry = m.logs.entries[m.logs.selected.min(n - 1)];
            let path = crate::log_services::default_file_name(&entry);
            let mut svc = LogDownload::new(t, entry);
            let mut out = Vec::new();
            svc.start(m.now_us, &mut out);
            sends(out, fx);
            m.logs.status = format!("downloading log {} to {path}", entry.id);
            m.logs.job = Some(LogJob::Download {
                svc,
                path,
                started_us: m.now_us,
            });
        }
        KeyCode::Char('e') if n > 0 => {
            m.overlay = Some(Overlay::Confirm {
                action: Action::LogErase,
                question: format!("Erase the {n} log(s) on the vehicle? y/n"),
            });
        }
        KeyCode::Char('g') => match (&m.logs.downloaded, m.logs.plotting) {
            (_, true) => m.logs.status = "already plotting".into(),
            (Some(log), false) => {
                m.logs.plotting = true;
                m.logs.status = format!("plotting {log}");
                fx.push(Effect::Plot { log: log.clone() });
            }
            (None, false) => m.logs.status = "download a log first (Enter)".into(),
        },
        _ => {}
    }
}

fn move_selection(selected: &mut usize, len: usize, code: KeyCode) -> bool {
    let last = len.saturating_sub(1);
    *selected = match code {
        KeyCode::Up => selected.saturating_sub(1),
        KeyCode::Down => (*selected + 1).min(last),
        KeyCode::PageUp => selected.saturating_sub(10),
        KeyCode::PageDown => (*selected + 10).min(last),
        KeyCode::Home => 0,
        KeyCode::End => last,
        _ => return false,
    };
    true
}

fn input(purpose: Input, text: impl Into<String>) -> Option<Overlay> {
    Some(Overlay::Input {
        purpose,
        text: text.into(),
        error: None,
    })
}

fn mission_key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    let n = m.mission.items.len();
    if move_selection(&mut m.mission.selected, n, k.code) {
        return;
    }
    let sel = m.mission.selected.min(n.saturating_sub(1));
    match k.code {
        KeyCode::Char('i') | KeyCode::Insert => {
            let at = if n == 0 { 0 } else { sel + 1 };
            m.overlay = input(
                Input::MissionItem {
                    index: at,
                    insert: true,
                },
                "",
            );
        }
        KeyCode::Char('e') | KeyCode::Enter if n > 0 => {
            m.overlay = input(
                Input::MissionItem {
                    index: sel,
                    insert: false,
                },
                edit::format_item(&m.mission.items[sel]),
            );
        }
        KeyCode::Char('x') | KeyCode::Delete if n > 0 => {
            m.mission.items.remove(sel);
            m.mission.selected = sel.min(n.saturating_sub(2));
            m.mission.touched = true;
        }
        KeyCode::Char('o') => m.overlay = input(Input::MissionLoad, m.mission.path.clone()),
        KeyCode::Char('w') => m.overlay = input(Input::MissionSave, m.mission.path.clone()),
        KeyCode::Char('u') => {
            let Some(target) = target_or_log(m) else {
                return;
            };
            match Mission::new(m.mission.items.clone()) {
                Ok(mission) => start_mission_job(
                    m,
                    MissionJob::Upload(MissionUpload::new(target, mission_to_items(&mission))),
                    "uploading",
                    fx,
                ),
                Err(e) => m.mission.status = format!("not uploaded: {e}"),
            }
        }
        KeyCode::Char('g') => {
            if let Some(target) = target_or_log(m) {
                start_mission_job(
                    m,
                    MissionJob::Download(MissionDownload::new(target)),
                    "downloading",
                    fx,
                );
            }
        }
        KeyCode::Char('s') => {
            if m.vehicle.armed() == Some(false) {
                let count = m
                    .mission
                    .vehicle_count
                    .map_or(String::new(), |n| format!(" ({n} items on the vehicle)"));
                m.overlay = Some(Overlay::Confirm {
                    action: Action::ArmThenMissionStart,
                    question: format!("DISARMED: arm and start the mission{count}? y/n"),
                });
            } else {
                start_mission(m, fx);
            }
        }
        KeyCode::Char('c') => {
            m.overlay = Some(Overlay::Confirm {
                action: Action::MissionClear,
                question: "Clear the vehicle's mission? y/n".into(),
            });
        }
        _ => {}
    }
}

fn kill_confirm() -> Overlay {
    Overlay::Confirm {
        action: Action::Kill,
        question: "KILL: cut the motors now, in flight too? y/n".into(),
    }
}

fn start_mission(m: &mut Model, fx: &mut Vec<Effect>) {
    if let Some(target) = target_or_log(m) {
        let count = m
            .mission
            .vehicle_count
            .or(m.vehicle.mission_current.as_ref().map(|c| c.total));
        start_command(m, CommandService::mission_start(target, count), fx);
    }
}

fn params_key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
    let n = m.params.rows().len();
    if move_selection(&mut m.params.selected, n, k.code) {
        return;
    }
    match k.code {
        KeyCode::Char('/') => m.overlay = input(Input::ParamSearch, m.params.filter.clone()),
        KeyCode::Enter | KeyCode::Char('e') => {
            if let Some(i) = m.params.selected_index() {
                let current = m.params.values[i].map(fmt_value).unwrap_or_default();
                m.overlay = input(Input::ParamValue(i), current);
            }
        }
        KeyCode::Char('r') => start_param_download(m, fx),
        KeyCode::Char('o') => m.overlay = input(Input::ParamLoad, m.params.path.clone()),
        KeyCode::Char('w') => m.overlay = input(Input::ParamSave, m.params.path.clone()),
        KeyCode::Char('f') => m.overlay = input(Input::ParamDiff, m.params.path.clone()),
        _ => {}
    }
}

fn overlay_key(m: &mut Model, ov: Overlay, k: KeyEvent, fx: &mut Vec<Effect>) {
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
                live(m, purpose, &text);
                m.overlay = Some(Overlay::Input {
                    purpose,
                    text,
                    error: None,
                });
            }
            KeyCode::Char(c) => {
                text.push(c);
                live(m, purpose, &text);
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

/// The search filters as it is typed.
fn live(m: &mut Model, purpose: Input, text: &str) {
    if purpose == Input::ParamSearch {
        m.params.filter = text.to_string();
        m.params.selected = 0;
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
        Action::ArmThenTakeoff(alt) => arm_then(m, AfterArm::Takeoff(alt), fx),
        Action::ArmThenMissionStart => arm_then(m, AfterArm::MissionStart, fx),
        Action::Kill => {
            if let Some(t) = target_or_log(m) {
                start_command(m, CommandService::kill(t), fx);
            }
        }
        Action::MissionClear => {
            if let Some(t) = target_or_log(m) {
                start_mission_job(m, MissionJob::Clear(MissionClear::new(t)), "clearing", fx);
            }
        }
        Action::ApplyParams(changes) => {
            for (name, value) in changes {
                start_param_set(m, &name, value, false, fx);
            }
        }
        Action::Calibrate(name) => start_calibration(m, name, fx),
        Action::LogErase => {
            if let Some(t) = target_or_log(m) {
                // LOG_ERASE has no answer: the list afterwards shows what went.
                fx.push(Effect::Send(crate::log_services::erase(t)));
                m.logs.entries.clear();
                m.logs.selected = 0;
                start_log_list(m, fx);
                m.logs.status = "erased; listing again".into();
            }
        }
    }
}

/// Step 1 of "arm and …": the arm command; step 2 goes when its ACK says ACCEPTED.
fn arm_then(m: &mut Model, next: AfterArm, fx: &mut Vec<Effect>) {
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
fn after_arm(m: &mut Model, next: AfterArm, armed: Result<(), String>, fx: &mut Vec<Effect>) {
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

fn submit(m: &mut Model, purpose: Input, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
    match purpose {
        Input::TakeoffAlt if m.vehicle.armed() == Some(false) => {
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
        }
        Input::TakeoffAlt => takeoff(m, text, fx)?,
        Input::MissionItem { index, insert } => {
            let item = edit::parse_item(text)?;
            let items = &mut m.mission.items;
            if insert {
                items.insert(index.min(items.len()), item);
            } else if let Some(slot) = items.get_mut(index) {
                *slot = item;
            }
            m.mission.selected = index.min(items.len().saturating_sub(1));
            m.mission.touched = true;
        }
        Input::MissionLoad => {
            m.mission.path = text.trim().to_string();
            fx.push(Effect::ReadFile {
                path: m.mission.path.clone(),
                purpose: FilePurpose::MissionLoad,
            });
        }
        Input::MissionSave => {
            let mission = Mission::new(m.mission.items.clone()).map_err(|e| e.to_string())?;
            m.mission.path = text.trim().to_string();
            // The extension picks the format: .toml, .plan, .waypoints/.txt.
            let contents = mission_files::mission_text(
                std::path::Path::new(&m.mission.path),
                &mission,
                m.vehicle.home.as_ref(),
            )?;
            fx.push(Effect::WriteFile {
                path: m.mission.path.clone(),
                contents,
            });
        }
        Input::ParamValue(i) => {
            let def = &TABLE[i];
            let value: f64 = text
                .trim()
                .parse()
                .map_err(|_| format!("'{}' is not a number", text.trim()))?;
            // Our own range check first: the vehicle would refuse it anyway.
            def.check(value).map_err(|e| e.to_string())?;
            start_param_set(m, def.name, value, false, fx);
        }
        Input::ParamSearch => m.params.filter = text.to_string(),
        Input::ParamLoad | Input::ParamDiff => {
            m.params.path = text.trim().to_string();
            let purpose = if purpose == Input::ParamLoad {
                FilePurpose::ParamLoad
            } else {
                FilePurpose::ParamDiff
            };
            fx.push(Effect::ReadFile {
                path: m.params.path.clone(),
                purpose,
            });
        }
        Input::ParamSave => {
            let mut set = ParamSet::default();
            for (i, v) in m.params.values.iter().enumerate() {
                let v = v.ok_or("not every parameter is known yet: download them first (r)")?;
                set.set_by_name(TABLE[i].name, v)
                    .map_err(|e| e.to_string())?;
            }
            m.params.path = text.trim().to_string();
            fx.push(Effect::WriteFile {
                path: m.params.path.clone(),
                contents: set.to_toml(),
            });
        }
    }
    Ok(())
}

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
        FilePurpose::MissionLoad => match mission_files::read(&text, path, m.vehicle.home.as_ref())
        {
            Ok(mission) => {
                m.mission.items = mission.items().to_vec();
                m.mission.selected = 0;
                m.mission.touched = true;
                m.mission.status = format!("loaded {} items from {path}", mission.len());
            }
            Err(e) => {
                m.mission.status = e.to_string();
                m.log(Level::Error, e.to_string());
            }
        },
        FilePurpose::ParamLoad | FilePurpose::ParamDiff => {
            let parsed = ParamSet::from_toml(&text)
                .map_err(|e| format!("{path}: {e}"))
                .and_then(|set| {
                    let table: toml::Table =
                        text.parse().map_err(|e: toml::de::Error| e.to_string())?;
                    Ok(table
                        .keys()
                        .filter_map(|k| Some((k.clone(), set.try_get(k).ok()?)))
                        .collect::<Vec<_>>())
                });
            let wanted = match parsed {
                Ok(w) => w,
                Err(e) => {
                    m.params.status = e.clone();
                    m.log(Level::Error, e);
                    return;
                }
            };
            let mut rows = Vec::new();
            let mut changes = Vec::new();
            for (name, want) in wanted {
                let t = type_of(&name);
                match m.param(&name) {
                    Some(v) if same_value(t, v, want) => {}
                    have => {
                        rows.push(format!(
                            "{name:<16} {:>12} → {}",
                            have.map_or("?".into(), fmt_value),
                            fmt_value(want)
                        ));
                        changes.push((name, want));
                    }
                }
            }
            let apply = purpose == FilePurpose::ParamLoad && !changes.is_empty();
            let title = match (rows.is_empty(), apply) {
                (true, _) => format!("{path}: the vehicle already matches"),
                (false, true) => format!("{path}: {} changes — send them? y/n", rows.len()),
                (false, false) => format!("{path}: {} differences (vehicle → file)", rows.len()),
            };
            m.overlay = Some(Overlay::Diff {
                title,
                rows,
                apply: apply.then_some(changes),
            });
        }
    }
}

fn mavlink_in(m: &mut Model, header: &MavHeader, msg: &MavMessage, fx: &mut Vec<Effect>) {
    let had_target = m.vehicle.target().is_some();
    let text = m.vehicle.handle(header, msg, m.now_us);
    let Some(target) = m.vehicle.target() else {
        return;
    };
    if !target.sent(header) {
        return;
    }
    if !had_target {
        m.log(
            Level::Info,
            format!("Vehicle {} found on {}", target.system, m.address),
        );
        // Fill the parameter screen and the mission editor, as QGC does on connect.
        start_param_download(m, fx);
        if !m.mission.touched {
            start_mission_job(
                m,
                MissionJob::Download(MissionDownload::new(target)),
                "downloading",
                fx,
            );
        }
    }
    let t = m.now_s();
    match msg {
        MavMessage::ATTITUDE(a) => {
            m.history
                .roll_deg
                .push_back((t, (a.roll as f64).to_degrees()));
            m.history
                .pitch_deg
                .push_back((t, (a.pitch as f64).to_degrees()));
        }
        MavMessage::LOCAL_POSITION_NED(p) => m.history.alt_m.push_back((t, -p.z as f64)),
        MavMessage::POSITION_TARGET_LOCAL_NED(p) if p.z.is_finite() => {
            m.history.setpoint_alt_m.push_back((t, -p.z as f64))
        }
        MavMessage::PARAM_VALUE(v) => {
            if let Some(i) = params::index_of(&param_name(&v.param_id)) {
                m.params.values[i] =
                    Some(crate::services::param::decode(v.param_type, v.param_value));
            }
        }
        MavMessage::MISSION_ITEM_REACHED(r) => {
            m.log(Level::Info, format!("Mission item {} reached", r.seq))
        }
        MavMessage::MISSION_CURRENT(c) => m.mission.vehicle_count = Some(c.total),
        _ => {}
    }
    if let Some(st) = &text {
        m.log(Level::of(st.severity), st.text.clone());
        m.setup.take(&st.text);
        for c in &mut m.commands {
            c.status_text(st.severity, &st.text);
        }
        match &mut m.mission.job {
            Some(MissionJob::Upload(s)) => s.status_text(st.severity, &st.text),
            Some(MissionJob::Download(s)) => s.status_text(st.severity, &st.text),
            Some(MissionJob::Clear(s)) => s.status_text(st.severity, &st.text),
            None => {}
        }
        for j in &mut m.params.sets {
            j.svc.status_text(st.severity, &st.text);
        }
    }
    step_services(m, fx, |s, out, now| s.handle(header, msg, now, out));
}

/// The manual-flight screen's own keys: sticks, 1/2/3 for the manual modes, `j` to leave.
fn manual_key(m: &mut Model, code: KeyCode, fx: &mut Vec<Effect>) -> bool {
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

fn tick(m: &mut Model, fx: &mut Vec<Effect>) {
    if m.screen == Screen::Manual {
        if let Some(msg) = m.vehicle.target().and_then(|t| m.pad.poll(m.now_us, t)) {
            fx.push(Effect::Send(msg));
        }
    }
    let state = m.vehicle.link_state(m.now_us);
    if state != m.link_state {
        match (m.link_state, state) {
            (_, LinkState::Lost) => m.log(Level::Error, "Link lost: no heartbeat for 3 s"),
            (LinkState::Lost, LinkState::Up) => m.log(Level::Info, "Link regained"),
            _ => {}
        }
        m.link_state = state;
    }
    let now_s = m.now_s();
    m.history.trim(now_s);
    step_services(m, fx, |s, out, now| s.poll(now, out));
}

/// One step of every service in flight, through `step` (a message or a poll); finished
/// services report and leave.
fn step_services(
    m: &mut Model,
    fx: &mut Vec<Effect>,
    step: impl Fn(&mut dyn Step, &mut Vec<MavMessage>, u64) -> Option<Outcome>,
) {
    let now = m.now_us;
    let mut out = Vec::new();
    let mut done = Vec::new();
    m.commands.retain_mut(|c| match step(c, &mut out, now) {
        Some(o) => {
            done.push(o);
            false
        }
        None => true,
    });
    if let Some(job) = &mut m.mission.job {
        let o = match job {
            MissionJob::Upload(s) => step(s, &mut out, now),
            MissionJob::Download(s) => step(s, &mut out, now),
            MissionJob::Clear(s) => step(s, &mut out, now),
        };
        if let Some(o) = o {
            m.mission.job = None;
            done.push(o);
        }
    }
    if let Some(job) = &mut m.logs.job {
        let o = match job {
            LogJob::List(s) => step(s, &mut out, now),
            LogJob::Download { svc, .. } => step(svc, &mut out, now),
        };
        if let Some(o) = o {
            if let Some(LogJob::Download { path, .. }) = m.logs.job.take() {
                m.logs.downloaded = Some(path);
            }
            done.push(o);
        }
    }
    if let Some(dl) = &mut m.params.download {
        if let Some(o) = step(dl, &mut out, now) {
            m.params.download = None;
            done.push(o);
        }
    }
    let mut finished_sets = Vec::new();
    m.params
        .sets
        .retain_mut(|j| match step(&mut j.svc, &mut out, now) {
            Some(o) => {
                finished_sets.push((j.then_takeoff, o));
                false
            }
            None => true,
        });
    sends(out, fx);
    for o in done {
        finish(m, o, false, fx);
    }
    for (then_takeoff, o) in finished_sets {
        finish(m, o, then_takeoff, fx);
    }
}

/// Outcomes of the different services, so that one loop can step them all.
enum Outcome {
    Command(Result<CommandReply, ServiceError>),
    Upload(Result<u16, ServiceError>),
    Download(Result<Vec<mavlink::dialects::common::MISSION_ITEM_INT_DATA>, ServiceError>),
    Clear(Result<(), ServiceError>),
    Params(Result<Vec<ParamValue>, ServiceError>),
    Set(Result<ParamSetReply, ServiceError>),
    LogList(Result<Vec<LogEntry>, ServiceError>),
    LogData(Result<Downloaded, ServiceError>),
}

trait Step {
    fn handle(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Option<Outcome>;
    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Outcome>;
}

macro_rules! step_as {
    ($t:ty, $variant:ident) => {
        impl Step for $t {
            fn handle(
                &mut self,
                header: &MavHeader,
                msg: &MavMessage,
                now_us: u64,
                out: &mut Vec<MavMessage>,
            ) -> Option<Outcome> {
                Service::handle(self, header, msg, now_us, out).map(Outcome::$variant)
            }
            fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Outcome> {
                Service::poll(self, now_us, out).map(Outcome::$variant)
            }
        }
    };
}
step_as!(CommandService, Command);
step_as!(MissionUpload, Upload);
step_as!(MissionDownload, Download);
step_as!(MissionClear, Clear);
step_as!(ParamDownload, Params);
step_as!(ParamSetService, Set);
step_as!(LogList, LogList);
step_as!(LogDownload, LogData);

fn finish(m: &mut Model, o: Outcome, then_takeoff: bool, fx: &mut Vec<Effect>) {
    match o {
        Outcome::Command(Ok(r)) => {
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
        Outcome::Command(Err(e)) => {
            m.log(Level::Error, e.to_string());
            if matches!(&e, ServiceError::Timeout { what, .. } if what == "arm") {
                if let Some(next) = m.after_arm.take() {
                    after_arm(m, next, Err(e.to_string()), fx);
                }
            }
        }
        Outcome::Upload(r) => {
            let (level, text) = match r {
                Ok(n) => {
                    m.mission.vehicle_count = Some(n);
                    (Level::Info, format!("uploaded {n} items"))
                }
                Err(e) => (Level::Error, format!("upload failed: {e}")),
            };
            m.mission.status = text.clone();
            m.log(level, text);
        }
        Outcome::Download(r) => {
            let text = match r {
                Ok(items) if items.is_empty() => {
                    m.mission.vehicle_count = Some(0);
                    "the vehicle has no mission".to_string()
                }
                Ok(items) => {
                    m.mission.vehicle_count = Some(items.len() as u16);
                    match items_to_mission(&items, m.vehicle.home.as_ref()) {
                        Ok(mission) => {
                            m.mission.items = mission.items().to_vec();
                            m.mission.selected = 0;
                            format!("downloaded {} items", mission.len())
                        }
                        Err(r) => format!(
                            "downloaded, but item {} cannot be edited here: {}",
                            r.seq, r.why
                        ),
                    }
                }
                Err(e) => format!("download failed: {e}"),
            };
            m.mission.status = text.clone();
            m.log(Level::Info, text);
        }
        Outcome::Clear(r) => {
            let text = match r {
                Ok(()) => {
                    m.mission.vehicle_count = Some(0);
                    "mission cleared".to_string()
                }
                Err(e) => format!("clear failed: {e}"),
            };
            m.mission.status = text.clone();
            m.log(Level::Info, text);
        }
        Outcome::Params(r) => {
            m.params.status = match r {
                Ok(all) => format!("{} parameters from the vehicle", all.len()),
                Err(e) => {
                    m.log(Level::Error, e.to_string());
                    e.to_string()
                }
            }
        }
        Outcome::Set(Ok(r)) => {
            let level = if r.accepted {
                Level::Info
            } else {
                Level::Error
            };
            m.params.status = r.summary();
            m.log(level, r.summary());
            if r.accepted && then_takeoff {
                if let Some(t) = m.vehicle.target() {
                    start_command(m, CommandService::takeoff(t, f32::NAN), fx);
                }
            }
        }
        Outcome::Set(Err(e)) => {
            m.params.status = e.to_string();
            m.log(Level::Error, e.to_string());
        }
        Outcome::LogList(Ok(entries)) => {
            m.logs.status = format!("{} log(s) on the vehicle", entries.len());
            m.logs.selected = entries.len().saturating_sub(1);
            m.logs.entries = entries;
        }
        Outcome::LogData(Ok(d)) => {
            // The path stays in `downloaded`; the write's result comes back as FileWritten.
            let path = m.logs.downloaded.clone().unwrap_or_default();
            m.logs.status = format!(
                "log {}: {} bytes ({} gap requests), writing {path}",
                d.id,
                d.bytes.len(),
                d.gap_requests
            );
            fx.push(Effect::WriteBytes {
                path,
                bytes: d.bytes,
            });
        }
        Outcome::LogList(Err(e)) | Outcome::LogData(Err(e)) => {
            m.logs.downloaded = None;
            m.logs.status = e.to_string();
            m.log(Level::Error, e.to_string());
        }
    }
}

/// Why a mission cannot be uploaded, for the list's marker: the item at fault.
pub fn mission_problem(
    items: &[link_protocol::mission::MissionItem],
) -> Option<(Option<usize>, String)> {
    match Mission::new(items.to_vec()) {
        Ok(_) => None,
        Err(MissionError::BadItem { index, why }) => Some((Some(index), why)),
        Err(e) => Some((None, e.to_string())),
    }
}
