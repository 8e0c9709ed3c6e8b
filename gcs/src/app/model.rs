//! The TUI's model: everything the screens show, and the services in flight. Changed only
//! by `update`.

use crate::log_services::{LogDownload, LogEntry, LogList};
use crate::services::{
    CommandService, MissionClear, MissionDownload, MissionUpload, ParamDownload, ParamSetService,
};
use crate::vehicle::{LinkState, VehicleState};
use link_protocol::mission::MissionItem;
use mavlink::dialects::common::{MavMissionType, MavSeverity, MISSION_ITEM_INT_DATA};
use std::collections::VecDeque;

/// The charts show this much history, s.
pub const CHART_WINDOW_S: f64 = 20.0;
pub const LOG_CAPACITY: usize = 500;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Screen {
    Main,
    Mission,
    Params,
    /// Manual flight: keys are sticks sent as MANUAL_CONTROL (see `app::manual`).
    Manual,
    /// The vehicle's flight logs (ULog): list, download, plot, erase.
    Logs,
    /// Bring-up: the calibrations with their progress (see `app::setup`).
    Setup,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
    Error,
}

impl Level {
    pub fn of(severity: MavSeverity) -> Level {
        match severity as u8 {
            0..=3 => Level::Error,
            4 => Level::Warn,
            _ => Level::Info,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct LogLine {
    /// Seconds since the TUI started.
    pub t_s: f64,
    pub level: Level,
    pub text: String,
}

/// Chart samples, (t_s, value) with t in seconds since the TUI started.
#[derive(Clone, Debug, Default)]
pub struct History {
    pub roll_deg: VecDeque<(f64, f64)>,
    pub pitch_deg: VecDeque<(f64, f64)>,
    pub alt_m: VecDeque<(f64, f64)>,
    pub setpoint_alt_m: VecDeque<(f64, f64)>,
}

impl History {
    pub fn trim(&mut self, now_s: f64) {
        for q in [
            &mut self.roll_deg,
            &mut self.pitch_deg,
            &mut self.alt_m,
            &mut self.setpoint_alt_m,
        ] {
            while q.front().is_some_and(|(t, _)| now_s - t > CHART_WINDOW_S) {
                q.pop_front();
            }
        }
    }
}

/// What a confirmation prompt does on `y`.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    Arm,
    /// Arm, wait for the acknowledgement, then take off (the altitude as typed).
    ArmThenTakeoff(String),
    /// Arm, wait for the acknowledgement, then MISSION_START.
    ArmThenMissionStart,
    Kill,
    Quit,
    MissionClear,
    ApplyParams(Vec<(String, f64)>),
    /// LOG_ERASE: every log on the vehicle but the one being written.
    LogErase,
    /// PREFLIGHT_CALIBRATION of this calibration (`app::setup::CALS`), after props-off.
    Calibrate(&'static str),
}

/// What a text prompt is for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Input {
    TakeoffAlt,
    /// Edit item `index`, or insert a new one there.
    MissionItem {
        index: usize,
        insert: bool,
    },
    MissionLoad,
    MissionSave,
    /// A new value for TABLE[index].
    ParamValue(usize),
    ParamSearch,
    ParamLoad,
    ParamSave,
    ParamDiff,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Overlay {
    Help,
    Confirm {
        action: Action,
        question: String,
    },
    Input {
        purpose: Input,
        text: String,
        error: Option<String>,
    },
    /// A parameter diff; `apply` holds the changes to send on `y`.
    Diff {
        title: String,
        rows: Vec<String>,
        apply: Option<Vec<(String, f64)>>,
    },
}

#[derive(Clone, Debug)]
pub enum MissionJob {
    Upload(MissionUpload),
    Download(MissionDownload),
    Clear(MissionClear),
}

/// The log protocol in flight on the log screen (one at a time, as the vehicle serves one).
pub enum LogJob {
    List(LogList),
    Download {
        svc: LogDownload,
        /// Where the bytes go, and when the download began (for the rate).
        path: String,
        started_us: u64,
    },
}

pub struct LogPane {
    /// The vehicle's logs as last listed.
    pub entries: Vec<LogEntry>,
    pub selected: usize,
    pub job: Option<LogJob>,
    pub status: String,
    /// The last log downloaded, which `g` plots.
    pub downloaded: Option<String>,
    /// A plot of `downloaded` is being drawn.
    pub plotting: bool,
    /// The plot files of the last plot.
    pub plots: Vec<String>,
}

impl LogPane {
    /// Bytes so far and in all, and the rate in kB/s, of the download in flight.
    pub fn progress(&self, now_us: u64) -> Option<(usize, usize, f64)> {
        match &self.job {
            Some(LogJob::Download {
                svc, started_us, ..
            }) => {
                let (got, total) = svc.progress();
                let s = now_us.saturating_sub(*started_us) as f64 * 1e-6;
                Some((got, total, got as f64 / s.max(1e-3) / 1000.0))
            }
            _ => None,
        }
    }
}

#[derive(Clone, Debug)]
pub struct ParamSetJob {
    pub svc: ParamSetService,
    /// Take off (to MIS_TAKEOFF_ALT) once the vehicle confirms: the take-off altitude path
    /// when home is not known.
    pub then_takeoff: bool,
}

#[derive(Clone, Debug)]
pub struct MissionPane {
    /// The list being edited; checked as a whole on upload and save.
    pub items: Vec<MissionItem>,
    pub selected: usize,
    pub job: Option<MissionJob>,
    pub status: String,
    pub path: String,
    /// Edited or loaded by hand: a download on connect no longer replaces it.
    pub touched: bool,
    /// Items the vehicle holds, when known.
    pub vehicle_count: Option<u16>,
    /// The vehicle's geofence and rally items, as last downloaded.
    pub fence: Vec<MISSION_ITEM_INT_DATA>,
    pub rally: Vec<MISSION_ITEM_INT_DATA>,
    /// The list the download in flight fetches: the mission, then the fence and rally.
    pub download_type: MavMissionType,
}

#[derive(Clone, Debug)]
pub struct ParamPane {
    /// Vehicle values by table index.
    pub values: Vec<Option<f64>>,
    pub download: Option<ParamDownload>,
    pub sets: Vec<ParamSetJob>,
    pub filter: String,
    /// Index into the filtered rows.
    pub selected: usize,
    pub status: String,
    pub path: String,
}

impl ParamPane {
    /// Table indices that match the search (name or doc, any case).
    pub fn rows(&self) -> Vec<usize> {
        let f = self.filter.to_ascii_lowercase();
        params::TABLE
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                f.is_empty()
                    || p.name.to_ascii_lowercase().contains(&f)
                    || p.doc.to_ascii_lowercase().contains(&f)
            })
            .map(|(i, _)| i)
            .collect()
    }

    pub fn selected_index(&self) -> Option<usize> {
        self.rows().get(self.selected).copied()
    }

    pub fn pending(&self, index: usize) -> bool {
        self.sets
            .iter()
            .any(|j| params::index_of(j.svc.name()) == Some(index))
    }
}

/// The second step of "arm and …", sent once the vehicle accepts the arming.
#[derive(Clone, Debug, PartialEq)]
pub enum AfterArm {
    Takeoff(String),
    MissionStart,
}

impl AfterArm {
    pub fn what(&self) -> &'static str {
        match self {
            AfterArm::Takeoff(_) => "arm and take off",
            AfterArm::MissionStart => "arm and start the mission",
        }
    }
}

pub struct Model {
    pub address: String,
    pub tlog: Option<String>,
    pub sitl_log: Option<String>,
    /// Monotonic µs since the TUI started.
    pub now_us: u64,
    pub vehicle: VehicleState,
    pub screen: Screen,
    pub overlay: Option<Overlay>,
    /// The overlay a kill confirmation interrupted; it comes back when that is answered.
    pub interrupted: Option<Overlay>,
    /// What to send once the pending arm command is accepted.
    pub after_arm: Option<AfterArm>,
    pub log: VecDeque<LogLine>,
    pub history: History,
    pub commands: Vec<CommandService>,
    pub mission: MissionPane,
    pub params: ParamPane,
    /// The link state last seen, to announce changes.
    pub link_state: LinkState,
    pub quit: bool,
    /// The manual-flight pad's sticks.
    pub pad: super::manual::Pad,
    pub logs: LogPane,
    pub setup: super::setup::SetupPane,
}

impl Model {
    pub fn new(address: &str, tlog: Option<String>, sitl_log: Option<String>) -> Self {
        Model {
            address: address.to_string(),
            tlog,
            sitl_log,
            now_us: 0,
            vehicle: VehicleState::new(),
            screen: Screen::Main,
            pad: Default::default(),
            overlay: None,
            interrupted: None,
            after_arm: None,
            log: VecDeque::new(),
            history: History::default(),
            commands: Vec::new(),
            mission: MissionPane {
                items: Vec::new(),
                selected: 0,
                job: None,
                status: String::new(),
                path: "missions/seed-hover.toml".into(),
                touched: false,
                vehicle_count: None,
                fence: Vec::new(),
                rally: Vec::new(),
                download_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
            params: ParamPane {
                values: vec![None; params::TABLE.len()],
                download: None,
                sets: Vec::new(),
                filter: String::new(),
                selected: 0,
                status: String::new(),
                path: "params.toml".into(),
            },
            logs: LogPane {
                entries: Vec::new(),
                selected: 0,
                job: None,
                status: String::new(),
                downloaded: None,
                plotting: false,
                plots: Vec::new(),
            },
            setup: Default::default(),
            link_state: LinkState::Waiting,
            quit: false,
        }
    }

    pub fn now_s(&self) -> f64 {
        self.now_us as f64 * 1e-6
    }

    pub fn log(&mut self, level: Level, text: impl Into<String>) {
        let line = LogLine {
            t_s: self.now_s(),
            level,
            text: text.into(),
        };
        self.log.push_back(line);
        if self.log.len() > LOG_CAPACITY {
            self.log.pop_front();
        }
    }

    /// The value of a parameter as the vehicle last reported it.
    pub fn param(&self, name: &str) -> Option<f64> {
        params::index_of(name).and_then(|i| self.params.values[i])
    }

    /// The vehicle's value, or the table's default before the parameters have arrived.
    pub fn param_or_default(&self, name: &str) -> f64 {
        self.param(name)
            .or_else(|| params::def(name).map(|d| d.default))
            .unwrap_or(0.0)
    }

    /// The armed-on-the-ground countdown to the vehicle's own disarm, if one runs.
    pub fn auto_disarm(&self) -> Option<crate::vehicle::AutoDisarmCountdown> {
        self.vehicle.auto_disarm(
            self.param_or_default("COM_DISARM_PRFLT"),
            self.param_or_default("COM_DISARM_LAND"),
        )
    }
}
