//! The parameter screen: search, edit with our own range check, download, load, save and
//! diff files, and the protocol's outcomes.

use super::services::{sends, start_command, target_or_log};
use super::widgets::{input, move_selection};
use crate::app::message::{Effect, FilePurpose};
use crate::app::model::*;
use crate::services::param::{fmt_value, same_value, type_of};
use crate::services::*;
use crossterm::event::KeyCode;
use crossterm::event::KeyEvent;
use params::{ParamSet, TABLE};

pub(super) fn start_param_set(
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

pub(super) fn start_param_download(m: &mut Model, fx: &mut Vec<Effect>) {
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

pub(super) fn key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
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

/// The search filters as it is typed.
pub(super) fn live(m: &mut Model, purpose: Input, text: &str) {
    if purpose == Input::ParamSearch {
        m.params.filter = text.to_string();
        m.params.selected = 0;
    }
}

/// A value typed for parameter `i`: range-checked here first, as the vehicle would.
pub(super) fn set_typed(
    m: &mut Model,
    i: usize,
    text: &str,
    fx: &mut Vec<Effect>,
) -> Result<(), String> {
    let def = &TABLE[i];
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("'{}' is not a number", text.trim()))?;
    // Our own range check first: the vehicle would refuse it anyway.
    def.check(value).map_err(|e| e.to_string())?;
    start_param_set(m, def.name, value, false, fx);
    Ok(())
}

/// A file to load or to compare with: read, then answered by `file_read`.
pub(super) fn read_file(m: &mut Model, purpose: FilePurpose, text: &str, fx: &mut Vec<Effect>) {
    m.params.path = text.trim().to_string();
    fx.push(Effect::ReadFile {
        path: m.params.path.clone(),
        purpose,
    });
}

/// Every parameter to a TOML file; only once all of them are known.
pub(super) fn save(m: &mut Model, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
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
    Ok(())
}

/// A parameter file read: its differences from the vehicle, shown (and for a load, offered).
pub(super) fn file_read(m: &mut Model, purpose: FilePurpose, path: &str, text: &str) {
    let parsed = ParamSet::from_toml(text)
        .map_err(|e| format!("{path}: {e}"))
        .and_then(|set| {
            let table: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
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

pub(super) fn download_done(m: &mut Model, r: Result<Vec<ParamValue>, ServiceError>) {
    m.params.status = match r {
        Ok(all) => format!("{} parameters from the vehicle", all.len()),
        Err(e) => {
            m.log(Level::Error, e.to_string());
            e.to_string()
        }
    }
}

/// A set answered; the set of MIS_TAKEOFF_ALT for a take-off is followed by the take-off.
pub(super) fn set_done(
    m: &mut Model,
    r: Result<ParamSetReply, ServiceError>,
    then_takeoff: bool,
    fx: &mut Vec<Effect>,
) {
    let r = match r {
        Ok(r) => r,
        Err(e) => {
            m.params.status = e.to_string();
            m.log(Level::Error, e.to_string());
            return;
        }
    };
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
