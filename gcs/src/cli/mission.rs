//! `gcs mission upload|download|start|clear`: mission files (TOML, .plan, WPL 110) checked
//! against the vehicle's home and moved over the mission protocol.

use super::actions::command;
use super::out::{exit, read_text, Out};
use crate::json::Json;
use crate::mission_files::{self, Loaded};
use crate::services::{CommandService, MissionClear, MissionDownload, MissionUpload, Target};
use crate::session::Session;
use clap::Subcommand;
use link_protocol::mission::formats::{is_global, Format};
use link_protocol::GeoOrigin;
use mavlink::dialects::common::MavMissionType;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Subcommand, Debug)]
pub enum MissionCmd {
    /// Upload a mission file: TOML, QGroundControl .plan or QGC WPL 110 (read by content).
    Upload { file: PathBuf },
    /// Download the vehicle's mission, in the format the extension names: .toml, .plan,
    /// .waypoints or .txt (QGC WPL 110).
    Download { file: PathBuf },
    /// Start the uploaded mission (MISSION_START).
    Start,
    /// Clear the vehicle's mission (MISSION_CLEAR_ALL).
    Clear,
}

/// A mission file read and checked against `home` (the vehicle's, when known).
fn load_mission(path: &Path, home: Option<&GeoOrigin>) -> Result<Loaded, String> {
    let text = read_text(path)?;
    mission_files::load(&text, &path.display().to_string(), home).map_err(|e| e.to_string())
}

/// Seconds to wait for HOME_POSITION when a file's global items or a `.plan` need it.
const HOME_WAIT_S: f64 = 3.0;
/// A plan whose home is farther than this from the vehicle's gets a warning, m.
const HOME_WARN_M: f64 = 5.0;

/// A file that cannot be read or checked: refused before connecting (`fly` too).
pub(crate) fn check_file(out: &Out, file: &Path) -> Result<(), u8> {
    load_mission(file, None).map(|_| ()).map_err(|e| {
        out.fail(
            exit::REFUSED,
            e,
            Json::obj([("file", Json::from(file.display().to_string()))]),
        )
    })
}

/// Checks that need no vehicle: the file to upload, the format to download in.
pub(crate) fn check(out: &Out, cmd: &MissionCmd) -> Result<(), u8> {
    match cmd {
        MissionCmd::Upload { file } => check_file(out, file),
        MissionCmd::Download { file } => mission_files::format_for(file).map(|_| ()).map_err(|e| {
            out.fail(
                exit::USAGE,
                e,
                Json::obj([("file", Json::from(file.display().to_string()))]),
            )
        }),
        MissionCmd::Start | MissionCmd::Clear => Ok(()),
    }
}

/// Reads `file` again, checks it against the vehicle's home and uploads its items as the
/// file states them. Nothing is sent if the check fails.
pub(crate) async fn upload(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
) -> Result<(Loaded, u16), u8> {
    let fail_json = || Json::obj([("file", Json::from(file.display().to_string()))]);
    let first = load_mission(file, None).map_err(|e| out.fail(exit::REFUSED, e, fail_json()))?;
    if s.vehicle.home.is_none() && first.wire.items.iter().any(|m| is_global(m.frame)) {
        s.settle(Duration::from_secs_f64(HOME_WAIT_S), |v| v.home.is_some())
            .await;
    }
    let home = s.vehicle.home;
    let loaded =
        load_mission(file, home.as_ref()).map_err(|e| out.fail(exit::REFUSED, e, fail_json()))?;
    if let Some(d) = mission_files::home_offset_m(loaded.wire.home.as_ref(), home.as_ref()) {
        if d > HOME_WARN_M {
            eprintln!(
                "gcs: warning: {}'s planned home is {d:.0} m from the vehicle's; its points fly where the file puts them, altitudes are above the vehicle's home",
                file.display()
            );
        }
    }
    let mut up = MissionUpload::new(target, loaded.wire.items.clone());
    let n = s
        .run(&mut up)
        .await
        .map_err(|e| out.service_error("mission upload", &e))?;
    // A plan is the whole of it, as QGroundControl sends one: its fence and rally points
    // replace the vehicle's (an empty section clears them).
    if loaded.format == Format::Plan {
        for (t, items, what) in [
            (FENCE, &loaded.wire.fence, "geofence upload"),
            (RALLY, &loaded.wire.rally, "rally upload"),
        ] {
            let mut up = MissionUpload::new(target, items.clone()).of_type(t);
            s.run(&mut up)
                .await
                .map_err(|e| out.service_error(what, &e))?;
        }
    }
    Ok((loaded, n))
}

const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
const RALLY: MavMissionType = MavMissionType::MAV_MISSION_TYPE_RALLY;

pub(crate) async fn run(s: &mut Session, out: &Out, target: Target, cmd: &MissionCmd) -> u8 {
    match cmd {
        MissionCmd::Upload { file } => match upload(s, out, target, file).await {
            Ok((loaded, n)) => {
                let (f, r) = (loaded.wire.fence.len(), loaded.wire.rally.len());
                let extra = if loaded.format == Format::Plan {
                    format!(", {f} geofence items and {r} rally points")
                } else {
                    String::new()
                };
                out.ok(
                    format!(
                        "uploaded {n} items{extra} from {} ({})",
                        file.display(),
                        loaded.format.name()
                    ),
                    Json::obj([
                        ("ok", Json::from(true)),
                        ("count", Json::from(n as f64)),
                        ("fence_count", Json::from(f as f64)),
                        ("rally_count", Json::from(r as f64)),
                        ("format", Json::from(loaded.format.name())),
                    ]),
                )
            }
            Err(c) => c,
        },
        MissionCmd::Download { file } => download(s, out, target, file).await,
        MissionCmd::Start => {
            let count = s.vehicle.mission_current.as_ref().map(|m| m.total);
            command(s, out, CommandService::mission_start(target, count)).await
        }
        MissionCmd::Clear => match s.run(&mut MissionClear::new(target)).await {
            Ok(()) => out.ok("mission cleared", Json::obj([("ok", Json::from(true))])),
            Err(e) => out.service_error("mission clear", &e),
        },
    }
}

/// Downloads the vehicle's mission into `file`, in the format its extension names; a
/// `.plan` gets the geofence and rally points too.
async fn download(s: &mut Session, out: &Out, target: Target, file: &Path) -> u8 {
    let items = match s.run(&mut MissionDownload::new(target)).await {
        Ok(i) => i,
        Err(e) => return out.service_error("mission download", &e),
    };
    let (mut fence, mut rally) = (vec![], vec![]);
    if mission_files::format_for(file) == Ok(Format::Plan) {
        for (t, list, what) in [
            (FENCE, &mut fence, "geofence download"),
            (RALLY, &mut rally, "rally download"),
        ] {
            match s.run(&mut MissionDownload::new(target).of_type(t)).await {
                Ok(i) => *list = i,
                Err(e) => return out.service_error(what, &e),
            }
        }
    }
    if items.is_empty() {
        return out.fail(
            exit::REFUSED,
            "the vehicle has no mission",
            Json::obj([("count", Json::from(0.0))]),
        );
    }
    // A vehicle without a position source never has a home: wait only if needed.
    let needs_home = mission_files::format_for(file) == Ok(Format::Plan)
        || items.iter().any(|m| is_global(m.frame));
    if needs_home && s.vehicle.home.is_none() {
        s.settle(Duration::from_secs_f64(HOME_WAIT_S), |v| v.home.is_some())
            .await;
    }
    let n = items.len();
    let (f, r) = (fence.len(), rally.len());
    let text =
        match mission_files::download_text(file, items, fence, rally, s.vehicle.home.as_ref()) {
            Ok(t) => t,
            Err(e) => return out.fail(exit::REFUSED, e, Json::Obj(vec![])),
        };
    match params::write_atomic(file, text.as_bytes()) {
        Ok(()) => out.ok(
            format!(
                "downloaded {n} items, {f} geofence items and {r} rally points to {}",
                file.display()
            ),
            Json::obj([
                ("ok", Json::from(true)),
                ("count", Json::from(n as f64)),
                ("fence_count", Json::from(f as f64)),
                ("rally_count", Json::from(r as f64)),
            ]),
        ),
        Err(e) => out.fail(
            exit::REFUSED,
            format!("cannot write {}: {e}", file.display()),
            Json::Obj(vec![]),
        ),
    }
}
