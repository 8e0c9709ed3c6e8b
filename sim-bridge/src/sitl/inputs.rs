//! What runs beside the flight: faults typed on standard input and the headless ground
//! station flying `--mission`.

use super::mission_client::{self, HoldWindows};
use link_protocol::mission::Mission;
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;
use sim_bridge::scenario::{parse_fault, Fault};
use std::io::BufRead;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;

/// Reads faults from standard input on a thread of its own; a bad line is reported and
/// skipped.
pub fn stdin_faults() -> mpsc::Receiver<Fault> {
    let (fault_tx, fault_rx) = mpsc::channel::<Fault>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            let line = line.trim().to_string();
            if line.is_empty() {
                continue;
            }
            match parse_fault(&line) {
                Ok(f) => {
                    if fault_tx.send(f).is_err() {
                        return;
                    }
                }
                Err(e) => autopilot::say!("sim-bridge: {e}"),
            }
        }
    });
    fault_rx
}

/// The mission client, if `--mission` was given, and what the flight and its summary read
/// from it.
pub struct MissionRun {
    client: Option<JoinHandle<Result<(), String>>>,
    done: Arc<AtomicBool>,
    windows: Arc<Mutex<HoldWindows>>,
    /// Altitude of the mission's first hold, m: the hold error is measured against it.
    pub hold_alt_m: Option<f64>,
}

impl MissionRun {
    /// Starts the client thread on `mission` (the checked mission and its items), talking
    /// to the vehicle's ground-station UDP port `vehicle_port`.
    pub fn start(
        mission: Option<&(Mission, Vec<MISSION_ITEM_INT_DATA>)>,
        vehicle_port: u16,
    ) -> MissionRun {
        let done = Arc::new(AtomicBool::new(false));
        let windows = Arc::new(Mutex::new(HoldWindows::default()));
        let client = mission.map(|(m, items)| {
            mission_client::start(
                m.clone(),
                items.clone(),
                vehicle_port,
                done.clone(),
                windows.clone(),
            )
        });
        MissionRun {
            client,
            done,
            windows,
            hold_alt_m: mission.and_then(|(m, _)| mission_client::hold_altitude(m)),
        }
    }

    /// Whether the client has finished (landed and disarmed, or given up).
    pub fn done(&self) -> bool {
        self.done.load(Ordering::Relaxed)
    }

    /// The largest altitude error inside the hold windows the client flew, m.
    pub fn hold_error_m(&self, alt_err: &[(f64, f64)]) -> f64 {
        let w = self.windows.lock().unwrap_or_else(|p| p.into_inner());
        alt_err
            .iter()
            .filter(|(t, _)| w.contains(*t))
            .fold(0.0f64, |m, (_, e)| m.max(*e))
    }

    /// The client's verdict once it has finished; `None` without `--mission`.
    pub fn join(self) -> Option<Result<(), String>> {
        self.client.map(|c| {
            c.join()
                .unwrap_or_else(|_| Err("the mission client panicked".into()))
        })
    }
}
