//! The mission screen: edit the list, load and save files, upload, download, start and
//! clear, and the transfers' outcomes.

use super::services::{sends, start_command, target_or_log};
use super::widgets::{input, move_selection};
use crate::app::edit;
use crate::app::message::{Effect, FilePurpose};
use crate::app::model::*;
use crate::mission_files;
use crate::services::*;
use crossterm::event::{KeyCode, KeyEvent};
use link_protocol::mission::Mission;
use link_protocol::{items_to_mission, mission_to_items};
use mavlink::dialects::common::{MavMissionType, MISSION_ITEM_INT_DATA};

pub(super) fn start_mission_job(
    m: &mut Model,
    mut job: MissionJob,
    what: &str,
    fx: &mut Vec<Effect>,
) {
    if m.mission.job.is_some() {
        m.mission.status = "busy: a mission transfer is running".into();
        return;
    }
    let mut out = Vec::new();
    match &mut job {
        MissionJob::Upload(s) => s.start(m.now_us, &mut out),
        MissionJob::Download(s) => {
            m.mission.download_type = s.mission_type();
            s.start(m.now_us, &mut out)
        }
        MissionJob::Clear(s) => s.start(m.now_us, &mut out),
    }
    sends(out, fx);
    m.mission.status = format!("{what}…");
    m.mission.job = Some(job);
}

pub(super) fn key(m: &mut Model, k: KeyEvent, fx: &mut Vec<Effect>) {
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

pub(super) fn start_mission(m: &mut Model, fx: &mut Vec<Effect>) {
    if let Some(target) = target_or_log(m) {
        let count = m
            .mission
            .vehicle_count
            .or(m.vehicle.mission_current.as_ref().map(|c| c.total));
        start_command(m, CommandService::mission_start(target, count), fx);
    }
}

/// An item typed at `index`: inserted there, or replacing the one there.
pub(super) fn edit_item(
    m: &mut Model,
    index: usize,
    insert: bool,
    text: &str,
) -> Result<(), String> {
    let item = edit::parse_item(text)?;
    let items = &mut m.mission.items;
    if insert {
        items.insert(index.min(items.len()), item);
    } else if let Some(slot) = items.get_mut(index) {
        *slot = item;
    }
    m.mission.selected = index.min(items.len().saturating_sub(1));
    m.mission.touched = true;
    Ok(())
}

pub(super) fn load(m: &mut Model, text: &str, fx: &mut Vec<Effect>) {
    m.mission.path = text.trim().to_string();
    fx.push(Effect::ReadFile {
        path: m.mission.path.clone(),
        purpose: FilePurpose::MissionLoad,
    });
}

pub(super) fn save(m: &mut Model, text: &str, fx: &mut Vec<Effect>) -> Result<(), String> {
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
    Ok(())
}

/// A mission file read: its items replace the editor's.
pub(super) fn file_read(m: &mut Model, path: &str, text: &str) {
    match mission_files::read(text, path, m.vehicle.home.as_ref()) {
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
    }
}

pub(super) fn upload_done(m: &mut Model, r: Result<u16, ServiceError>) {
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

/// A list downloaded: the mission into the editor (if it can be edited here), then the
/// geofence and the rally points, fetched after it, for the screen to show.
pub(super) fn download_done(
    m: &mut Model,
    r: Result<Vec<MISSION_ITEM_INT_DATA>, ServiceError>,
    fx: &mut Vec<Effect>,
) {
    let next = match m.mission.download_type {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(MavMissionType::MAV_MISSION_TYPE_FENCE),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(MavMissionType::MAV_MISSION_TYPE_RALLY),
        _ => None,
    };
    if m.mission.download_type != MavMissionType::MAV_MISSION_TYPE_MISSION {
        match r {
            Ok(items) if m.mission.download_type == MavMissionType::MAV_MISSION_TYPE_FENCE => {
                m.mission.fence = items
            }
            Ok(items) => m.mission.rally = items,
            Err(e) => m.log(
                Level::Error,
                format!("geofence or rally download failed: {e}"),
            ),
        }
    } else {
        mission_downloaded(m, r);
    }
    if let (Some(t), Some(target)) = (next, m.vehicle.target()) {
        let what = m.mission.status.clone();
        start_mission_job(
            m,
            MissionJob::Download(MissionDownload::new(target).of_type(t)),
            "downloading",
            fx,
        );
        // The mission's outcome stays on the status line while the rest comes.
        m.mission.status = what;
    }
}

fn mission_downloaded(m: &mut Model, r: Result<Vec<MISSION_ITEM_INT_DATA>, ServiceError>) {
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

pub(super) fn clear_done(m: &mut Model, r: Result<(), ServiceError>) {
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
