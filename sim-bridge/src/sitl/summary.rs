//! The end of a run: the autopilot stopped, its flight logs listed and the summary line
//! the tests and benches parse (`mission complete: …`, `mission failed …`, `stopped: …`).

use super::inputs::MissionRun;
use super::launch::{AutopilotLink, ESC_TIMEOUT};
use super::step_loop::FlightRecord;
use super::truth::TruthCsv;
use anyhow::Result;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::SystemTime;

/// Closes the stream (the autopilot finishes its log and exits), lists the logs written
/// since `started` and prints the summary; fails the run if the mission failed.
pub fn finish(
    flight: FlightRecord,
    mission: MissionRun,
    truth: Option<TruthCsv>,
    link: AutopilotLink,
    log_dir: &Path,
    started: SystemTime,
) -> Result<ExitCode> {
    let FlightRecord {
        sim_s,
        wall_s: wall,
        ..
    } = flight;
    let hold_err = mission.hold_error_m(&flight.alt_err);
    if let Some(w) = truth {
        w.finish()?;
    }
    // Closing the stream ends the autopilot, which finishes its log before it exits.
    drop(link);
    for log in new_logs(log_dir, started) {
        println!("flight log: {}", log.display());
    }
    if flight.esc_timeouts > 0 {
        autopilot::say!(
            "sim-bridge: {} steps had no actuator answer within {} ms",
            flight.esc_timeouts,
            ESC_TIMEOUT.as_millis()
        );
    }
    match mission.join() {
        Some(Ok(())) => {
            println!(
                "mission complete: sim {sim_s:.2} s, wall {wall:.3} s, {:.1}x real time, hold max error {:.4} m, touchdown {:.3} m/s",
                sim_s / wall,
                hold_err,
                flight.touchdown_m_s.unwrap_or(f64::NAN).abs()
            );
            Ok(ExitCode::SUCCESS)
        }
        Some(Err(e)) => {
            println!("mission failed after sim {sim_s:.2} s: {e}");
            Ok(ExitCode::FAILURE)
        }
        None => {
            println!(
                "stopped: sim {sim_s:.2} s, wall {wall:.3} s, {:.1}x real time",
                sim_s / wall
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The flight logs written since `since`, oldest first.
fn new_logs(dir: &Path, since: SystemTime) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "ulg"))
        .filter(|e| {
            e.metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= since)
        })
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}
