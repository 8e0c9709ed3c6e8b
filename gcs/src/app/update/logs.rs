//! The log screen: list the vehicle's flight logs, download one, plot it, erase them all.

use super::services::{sends, target_or_log};
use super::widgets::move_selection;
use crate::app::message::Effect;
use crate::app::model::*;
use crate::log_services::{Downloaded, LogDownload, LogEntry, LogList};
use crate::services::*;
use crossterm::event::{KeyCode, KeyEvent};

/// The log screen lists the vehicle's logs the first time it opens.
pub(super) fn enter_logs(m: &mut Model, fx: &mut Vec<Effect>) {
    m.screen = Screen::Logs;
    if m.logs.entries.is_empty() && m.logs.job.is_none() {
        start_log_list(m, fx);
    }
}

pub(super) fn start_log_list(m: &mut Model, fx: &mut Vec<Effect>) {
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

pub(super) fn key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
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

/// The confirmed erase: LOG_ERASE, then the list again.
pub(super) fn erase(m: &mut Model, fx: &mut Vec<Effect>) {
    if let Some(t) = target_or_log(m) {
        // LOG_ERASE has no answer: the list afterwards shows what went.
        fx.push(Effect::Send(crate::log_services::erase(t)));
        m.logs.entries.clear();
        m.logs.selected = 0;
        start_log_list(m, fx);
        m.logs.status = "erased; listing again".into();
    }
}

/// A plot of a downloaded log finished: the SVG files, or why not.
pub(super) fn plotted(m: &mut Model, log: String, result: Result<Vec<String>, String>) {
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

pub(super) fn list_done(m: &mut Model, r: Result<Vec<LogEntry>, ServiceError>) {
    match r {
        Ok(entries) => {
            m.logs.status = format!("{} log(s) on the vehicle", entries.len());
            m.logs.selected = entries.len().saturating_sub(1);
            m.logs.entries = entries;
        }
        Err(e) => failed(m, e),
    }
}

pub(super) fn data_done(m: &mut Model, r: Result<Downloaded, ServiceError>, fx: &mut Vec<Effect>) {
    let d = match r {
        Ok(d) => d,
        Err(e) => return failed(m, e),
    };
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

fn failed(m: &mut Model, e: ServiceError) {
    m.logs.downloaded = None;
    m.logs.status = e.to_string();
    m.log(Level::Error, e.to_string());
}
