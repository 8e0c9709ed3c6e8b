//! The command line: with no subcommand the TUI runs; the subcommands are for scripts and
//! tests. Each prints one short human line (or one JSON object with `--json`) and exits
//! with a code that says what happened (see [`exit`]).

use crate::fly::{progress_bar, FlightRecorder};
use crate::json::Json;
use crate::mission_files::{self, Loaded};
use crate::services::command::result_name;
use crate::services::param::{fmt_value, same_value, type_of};
use crate::services::*;
use crate::session::Session;
use crate::signals::{hangup_signal, shutdown_signal, terminate_signal, Interrupts};
use crate::sitl::Sitl;
use crate::vehicle::{Prearm, VehicleState};
use clap::{Parser, Subcommand};
use link_protocol::codes::EventId;
use link_protocol::mission::formats::{is_global, Format};
use link_protocol::mission::{Mission, MissionItem};
use link_protocol::GeoOrigin;
use params::ParamSet;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// Exit codes.
pub mod exit {
    pub const OK: u8 = 0;
    /// Refused, by the vehicle (its reason is printed) or by our own checks before sending.
    pub const REFUSED: u8 = 1;
    /// No vehicle heartbeat within the wait, or the link could not be opened.
    pub const NO_VEHICLE: u8 = 2;
    /// The vehicle stopped answering (a service ran out of retries, the link was lost).
    pub const NO_ANSWER: u8 = 3;
    pub const USAGE: u8 = 64;
    pub const INTERRUPTED: u8 = 130;
}

pub const DEFAULT_CONNECT: &str = "udpin:0.0.0.0:14550";

#[derive(Parser, Debug)]
#[command(
    name = "gcs",
    version,
    about = "Ground station for the quadrotor: a terminal UI, and subcommands for scripts"
)]
pub struct Cli {
    /// MAVLink address in rust-mavlink syntax: udpin:ADDR:PORT (listen, where the
    /// autopilot pushes), udpout:HOST:PORT (reach a vehicle that does not push), tcpout:HOST:PORT.
    #[arg(long, value_name = "ADDR", default_value = DEFAULT_CONNECT, global = true)]
    pub connect: String,
    /// Start the SITL (sim-bridge --speedup 1, which starts the autopilot) and stop it on quit.
    #[arg(long, global = true)]
    pub sitl: bool,
    /// Record every MAVLink packet to this .tlog file (the TUI records one per session in
    /// the logs folder by default).
    #[arg(long, value_name = "FILE", global = true)]
    pub tlog: Option<PathBuf>,
    /// Folder for session tlogs and the SITL's output.
    #[arg(long, value_name = "DIR", default_value = "logs", global = true)]
    pub logs: PathBuf,
    /// Print results as one JSON object per line on stdout.
    #[arg(long, global = true)]
    pub json: bool,
    /// MAVLink 2 signing key file (as `autopilot signing setup` writes it): everything
    /// sent is signed, and only frames signed with it (or HEARTBEAT, RADIO_STATUS) are read.
    #[arg(long, value_name = "FILE", global = true)]
    pub signing_key: Option<PathBuf>,
    /// Seconds to wait for the vehicle's first heartbeat [default: 5, 60 with --sitl].
    #[arg(long, value_name = "S", global = true)]
    pub wait: Option<f64>,
    #[command(subcommand)]
    pub command: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Print ARMED or DISARMED, the mode, the vitals and the link.
    Status,
    /// Arm the motors.
    Arm,
    /// Disarm (on the ground).
    Disarm,
    /// Emergency stop: cut the motors now, in flight too (force disarm).
    Kill {
        /// Confirm: this drops a flying vehicle.
        #[arg(long)]
        yes: bool,
    },
    /// Take off to ALT metres above the take-off point [default: MIS_TAKEOFF_ALT].
    Takeoff {
        #[arg(allow_negative_numbers = true)]
        alt_m: Option<f64>,
    },
    /// Land where the vehicle is.
    Land,
    /// Switch the flight mode (DO_SET_MODE, PX4 encoding): hold, mission, land, takeoff,
    /// return, stabilized, altitude, position. Exit 0 once the vehicle accepts it.
    Mode { name: String },
    /// Return to launch: climb to RTL_RETURN_ALT, fly home, land (MAV_CMD_NAV_RETURN_TO_LAUNCH).
    Rtl,
    /// Parameters: list, get, set, save, load, diff.
    #[command(subcommand)]
    Param(ParamCmd),
    /// Missions: upload, download, start, clear.
    #[command(subcommand)]
    Mission(MissionCmd),
    /// Upload FILE, arm, start, follow the flight and exit 0 once landed and disarmed.
    Fly {
        file: PathBuf,
        /// Give up after this many seconds.
        #[arg(long, value_name = "S", default_value_t = 300.0)]
        timeout: f64,
    },
    /// Calibrate on the vehicle: gyro, level, accel (six orientations) or mag (rotate it);
    /// esc (maximum then minimum pulse; connect the battery when told) or rc (sweep the
    /// sticks), followed through PX4's [cal] lines with a progress bar; `cancel` stops the
    /// one running. Exit 0 when done, 1 refused, 3 no answer, 4 failed (the vehicle's
    /// reason is printed), 5 cancelled.
    Calibrate {
        what: String,
        /// Give up (and cancel it) after this many seconds (sensor calibrations).
        #[arg(long, value_name = "S", default_value_t = 600.0)]
        timeout: f64,
        /// Skip the props-off confirmation (esc).
        #[arg(long)]
        yes: bool,
    },
    /// Flight logs on the vehicle (ULog): list, download, erase.
    #[command(subcommand)]
    Log(crate::log_cli::LogCmd),
    /// Spin motor MOTOR (1 front-left, 2 rear-left, 3 rear-right, 4 front-right) at PERCENT
    /// throttle (MAV_CMD_DO_MOTOR_TEST): disarmed, the RC switch at KILL, propellers off.
    MotorTest {
        motor: u8,
        percent: f64,
        /// How long, s (the vehicle caps it at COM_MOT_TEST_T).
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Skip the props-off confirmation.
        #[arg(long)]
        yes: bool,
    },
    /// SVG plots of a ULog file: attitude and rates vs setpoints, altitude and position,
    /// motors, estimator innovations, loop timing.
    Plot {
        file: PathBuf,
        /// Folder for the SVGs [default: LOG_plots beside the log].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
pub enum ParamCmd {
    /// Every parameter with its value and unit (* marks a value that is not the default).
    List,
    Get {
        name: String,
    },
    /// Set a parameter after checking it against the table's range.
    Set {
        name: String,
        #[arg(allow_negative_numbers = true)]
        value: f64,
        /// Send even if our own range check refuses it (to see the vehicle's answer).
        #[arg(long)]
        force: bool,
    },
    /// Save the vehicle's parameters to a TOML file.
    Save {
        file: PathBuf,
    },
    /// Set the parameters a TOML file names, where they differ from the vehicle's.
    Load {
        file: PathBuf,
    },
    /// Show where the vehicle differs from a TOML file (exit 1 if it does, like diff).
    Diff {
        file: PathBuf,
    },
}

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

/// The binary's entry point.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() {
                exit::USAGE
            } else {
                exit::OK
            };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("gcs: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    ExitCode::from(rt.block_on(run(cli)))
}

pub async fn run(cli: Cli) -> u8 {
    if let Some(path) = &cli.signing_key {
        if let Err(e) = crate::link::use_signing_key(path) {
            eprintln!("gcs: {e}");
            return exit::USAGE;
        }
    }
    let mut sitl = None;
    if cli.sitl {
        match Sitl::start(&cli.logs) {
            Ok(s) => {
                if cli.command.is_some() {
                    eprintln!(
                        "gcs: started {} (output in {})",
                        s.exe.display(),
                        s.log_path.display()
                    );
                }
                sitl = Some(s);
            }
            Err(e) => {
                eprintln!("gcs: cannot start the SITL: {e:#}");
                return exit::NO_VEHICLE;
            }
        }
    }
    let code = match &cli.command {
        None => {
            let tlog = cli
                .tlog
                .clone()
                .unwrap_or_else(|| crate::tlog::session_path(&cli.logs, "tlog"));
            let cfg = crate::app::runtime::Config {
                address: cli.connect.clone(),
                tlog,
                sitl_log: sitl.as_ref().map(|s| s.log_path.clone()),
            };
            tokio::select! {
                r = crate::app::runtime::run(cfg) => match r {
                    Ok(()) => exit::OK,
                    Err(e) => {
                        eprintln!("gcs: {e:#}");
                        exit::NO_VEHICLE
                    }
                },
                _ = hangup_signal() => {
                    crate::app::terminal::restore();
                    eprintln!("gcs: terminal closed or terminated; stopping");
                    exit::INTERRUPTED
                }
            }
        }
        Some(cmd) => {
            let out = Out { json: cli.json };
            let fly = matches!(cmd, Cmd::Fly { .. });
            tokio::select! {
                c = subcommand(&cli, cmd, &out, sitl.as_mut()) => c,
                _ = shutdown_signal(), if !fly => {
                    eprintln!("gcs: interrupted");
                    exit::INTERRUPTED
                }
                _ = terminate_signal(), if fly => {
                    eprintln!("gcs: terminated; the vehicle is left as it is");
                    exit::INTERRUPTED
                }
            }
        }
    };
    // Stops the SITL, if we started one.
    drop(sitl);
    code
}

/// Where results go: a human line, or JSON on stdout; failures also to stderr.
pub struct Out {
    pub json: bool,
}

impl Out {
    pub(crate) fn ok(&self, human: impl AsRef<str>, json: Json) -> u8 {
        if self.json {
            println!("{json}");
        } else {
            println!("{}", human.as_ref());
        }
        exit::OK
    }

    pub(crate) fn fail(&self, code: u8, human: impl AsRef<str>, mut json: Json) -> u8 {
        eprintln!("gcs: {}", human.as_ref());
        if self.json {
            if let Json::Obj(fields) = &mut json {
                fields.insert(0, ("ok".into(), Json::Bool(false)));
                fields.push(("error".into(), Json::from(human.as_ref())));
            }
            println!("{json}");
        }
        code
    }

    pub(crate) fn service_error(&self, what: &str, e: &ServiceError) -> u8 {
        let code = match e {
            ServiceError::Timeout { .. } => exit::NO_ANSWER,
            _ => exit::REFUSED,
        };
        self.fail(
            code,
            format!("{what}: {e}"),
            Json::obj([("what", Json::from(what))]),
        )
    }
}

fn read_text(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

fn write_text(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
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

async fn connect(cli: &Cli, out: &Out, sitl: Option<&mut Sitl>) -> Result<(Session, Target), u8> {
    let mut s = match Session::open(&cli.connect, cli.tlog.as_deref()).await {
        Ok(s) => s,
        Err(e) => {
            return Err(out.fail(
                exit::NO_VEHICLE,
                format!("{e:#}"),
                Json::obj([("address", Json::from(cli.connect.as_str()))]),
            ))
        }
    };
    let wait = cli.wait.unwrap_or(if cli.sitl { 60.0 } else { 5.0 });
    match s.wait_vehicle(Duration::from_secs_f64(wait.max(0.0))).await {
        Ok(t) => Ok((s, t)),
        Err(e) => {
            let mut msg = e.to_string();
            if let Some(sitl) = sitl {
                if let Some(status) = sitl.exited() {
                    msg.push_str(&format!(" (sim-bridge exited: {status})"));
                }
                msg.push_str(&format!("; SITL output in {}", sitl.log_path.display()));
            }
            Err(out.fail(
                exit::NO_VEHICLE,
                msg,
                Json::obj([("address", Json::from(cli.connect.as_str()))]),
            ))
        }
    }
}

async fn subcommand(cli: &Cli, cmd: &Cmd, out: &Out, sitl: Option<&mut Sitl>) -> u8 {
    // Checks that need no vehicle come first, so a bad file or value fails fast.
    match cmd {
        Cmd::Plot { file, out: dir } => return crate::log_cli::plot(out, file, dir.as_deref()),
        Cmd::Log(l) => {
            if let Err(e) = l.check() {
                return out.fail(exit::USAGE, e, Json::obj([("command", Json::from("log"))]));
            }
        }
        // rcmotor: bench commands check their numbers and ask props-off before connecting.
        Cmd::MotorTest {
            motor,
            percent,
            seconds,
            yes,
        } => {
            if let Err(e) = crate::bench::check_motor_test(*motor, *percent, *seconds) {
                let json = Json::obj([("command", Json::from("motor-test"))]);
                return out.fail(exit::USAGE, e, json);
            }
            if let Err(code) = crate::bench::confirm(out, "motor-test", *yes) {
                return code;
            }
        }
        Cmd::Calibrate { what, yes, .. }
            if bench_cal(what) == Some(crate::bench::BenchCal::Esc) =>
        {
            if let Err(code) = crate::bench::confirm(out, "calibrate esc", *yes) {
                return code;
            }
        }
        Cmd::Kill { yes: false } => {
            return out.fail(
                exit::USAGE,
                "kill cuts the motors, in flight too: add --yes",
                Json::obj([("command", Json::from("kill"))]),
            )
        }
        Cmd::Takeoff { alt_m: Some(a) } => {
            if let Err(e) = params::Param::MIS_TAKEOFF_ALT.def().check(*a) {
                return out.fail(
                    exit::REFUSED,
                    format!("take-off altitude: {e}"),
                    Json::obj([("command", Json::from("takeoff"))]),
                );
            }
        }
        Cmd::Param(ParamCmd::Set {
            name,
            value,
            force: false,
        }) => {
            let refusal = match params::def(name) {
                None => Some(format!("no parameter named {name} in the table")),
                Some(d) => d.check(*value).err().map(|e| e.to_string()),
            };
            if let Some(why) = refusal {
                return out.fail(
                    exit::REFUSED,
                    format!("{why}: not sent (--force sends it anyway)"),
                    Json::obj([
                        ("name", Json::from(name.as_str())),
                        ("value", Json::from(*value)),
                        ("sent", Json::from(false)),
                    ]),
                );
            }
        }
        Cmd::Mission(MissionCmd::Download { file }) => {
            if let Err(e) = mission_files::format_for(file) {
                return out.fail(
                    exit::USAGE,
                    e,
                    Json::obj([("file", Json::from(file.display().to_string()))]),
                );
            }
        }
        Cmd::Fly { file, .. } | Cmd::Mission(MissionCmd::Upload { file }) => {
            if let Err(e) = load_mission(file, None) {
                return out.fail(
                    exit::REFUSED,
                    e,
                    Json::obj([("file", Json::from(file.display().to_string()))]),
                );
            }
        }
        Cmd::Calibrate { what, .. }
            if crate::calibrate::parse(what).is_none() && bench_cal(what).is_none() =>
        {
            return out.fail(
                exit::USAGE,
                format!(
                    "calibrate takes {}, esc or rc, not {what:?}",
                    crate::calibrate::NAMES
                ),
                Json::obj([("command", Json::from("calibrate"))]),
            );
        }
        Cmd::Mode { name } if link_protocol::mode_by_name(name).is_none() => {
            return out.fail(
                exit::USAGE,
                format!(
                    "unknown mode {name:?}; expected one of: {}",
                    link_protocol::MODE_NAMES
                ),
                Json::obj([("command", Json::from("mode"))]),
            );
        }
        Cmd::Param(ParamCmd::Load { file } | ParamCmd::Diff { file }) => {
            if let Err(e) = read_text(file).and_then(|t| {
                ParamSet::from_toml(&t).map_err(|e| format!("{}: {e}", file.display()))
            }) {
                return out.fail(
                    exit::REFUSED,
                    e,
                    Json::obj([("file", Json::from(file.display().to_string()))]),
                );
            }
        }
        _ => {}
    }
    // Made before connecting, so that no Ctrl-C of a `fly` is lost between two waits.
    let mut interrupts = Interrupts::new();
    let connected = if matches!(cmd, Cmd::Fly { .. }) {
        match interrupts.unless(connect(cli, out, sitl)).await {
            Some(c) => c,
            None => {
                eprintln!("gcs: interrupted before connecting; nothing was sent");
                return exit::INTERRUPTED;
            }
        }
    } else {
        connect(cli, out, sitl).await
    };
    let (mut s, target) = match connected {
        Ok(c) => c,
        Err(code) => return code,
    };
    match cmd {
        Cmd::Status => status(&mut s, out).await,
        Cmd::Arm => command(&mut s, out, CommandService::arm(target)).await,
        Cmd::Disarm => command(&mut s, out, CommandService::disarm(target)).await,
        Cmd::Kill { .. } => command(&mut s, out, CommandService::kill(target)).await,
        Cmd::Takeoff { alt_m } => takeoff(&mut s, out, target, *alt_m).await,
        Cmd::Land => command(&mut s, out, CommandService::land(target)).await,
        Cmd::Mode { name } => {
            let req = link_protocol::mode_by_name(name).expect("checked above");
            command(&mut s, out, CommandService::mode(target, req)).await
        }
        Cmd::Rtl => command(&mut s, out, CommandService::rtl(target)).await,
        Cmd::Param(p) => param(&mut s, out, target, p).await,
        Cmd::Mission(m) => mission(&mut s, out, target, m).await,
        Cmd::Fly { file, timeout } => {
            fly(&mut s, out, target, file, *timeout, &mut interrupts).await
        }
        Cmd::Log(l) => crate::log_cli::run(&mut s, out, target, l).await,
        Cmd::MotorTest {
            motor,
            percent,
            seconds,
            ..
        } => crate::bench::motor_test(&mut s, out, target, *motor, *percent, *seconds).await,
        Cmd::Calibrate { what, timeout, .. } => match bench_cal(what) {
            Some(b) => crate::bench::calibrate(&mut s, out, target, b).await,
            None => {
                let what = crate::calibrate::parse(what).expect("checked above");
                crate::calibrate::run(&mut s, out, target, what, *timeout).await
            }
        },
        Cmd::Plot { .. } => unreachable!("plotted before connecting"),
    }
}

fn rc_name(v: &VehicleState) -> Option<&'static str> {
    v.rc_switch_armed().map(|a| if a { "ARM" } else { "KILL" })
}

fn prearm_name(p: Prearm) -> &'static str {
    match p {
        Prearm::Ok => "ok",
        Prearm::Failing => "failing",
        Prearm::Unknown => "unknown",
    }
}

async fn status(s: &mut Session, out: &Out) -> u8 {
    // The vitals stream at 2–10 Hz; wait for one of each, briefly.
    s.settle(Duration::from_millis(1500), |v| {
        v.sys_status.is_some() && v.landed_state.is_some() && v.position.is_some()
    })
    .await;
    let now = s.now_us();
    let v = &s.vehicle;
    let armed = v.armed().unwrap_or(false);
    let state = if armed { "ARMED" } else { "DISARMED" };
    let mode = v.mode_name().unwrap_or("Unknown");
    let (roll, pitch, yaw) = v.attitude.as_ref().map_or((None, None, None), |a| {
        (
            Some((a.roll as f64).to_degrees()),
            Some((a.pitch as f64).to_degrees()),
            Some((a.yaw as f64).to_degrees()),
        )
    });
    let mut human = format!("{state}  mode {mode}  {}", v.landed_name());
    if let (Some(alt), Some(vz)) = (v.alt_m(), v.vz_m_s()) {
        let (alt, vz) = (crate::tidy(alt, 2), crate::tidy(vz, 2));
        human.push_str(&format!("  alt {alt:.2} m  vz {vz:+.2} m/s"));
    }
    human.push_str(&format!("  pre-arm {}", prearm_name(v.prearm())));
    if let Some(t) = v.prearm_text.as_ref().filter(|_| v.prearm() != Prearm::Ok) {
        human.push_str(&format!(" ({t})"));
    }
    if let Some(rc) = rc_name(v) {
        human.push_str(&format!("  RC switch {rc}"));
    }
    human.push_str(&format!(
        "  failsafe {}",
        v.failsafe().unwrap_or_else(|| "none".into())
    ));
    let age = v.heartbeat_age_s(now).unwrap_or(f64::NAN);
    human.push_str(&format!(
        "  link sys {} heartbeat {age:.1} s ago loss {:.1}%",
        v.system_id.unwrap_or(0),
        v.link.loss_pct()
    ));
    let json = Json::obj([
        ("ok", Json::from(true)),
        ("armed", Json::from(armed)),
        ("state", Json::from(state)),
        ("mode", Json::from(mode)),
        ("system_id", Json::from(v.system_id.map(|s| s as f64))),
        ("landed_state", Json::from(v.landed_name())),
        ("alt_m", Json::from(v.alt_m())),
        ("vz_m_s", Json::from(v.vz_m_s())),
        ("roll_deg", Json::from(roll)),
        ("pitch_deg", Json::from(pitch)),
        ("yaw_deg", Json::from(yaw)),
        ("prearm", Json::from(prearm_name(v.prearm()))),
        ("prearm_reason", Json::from(v.prearm_text.clone())),
        ("rc_switch", Json::from(rc_name(v))),
        ("failsafe", Json::from(v.failsafe())),
        (
            "link",
            Json::obj([
                ("address", Json::from(s.address.as_str())),
                ("heartbeat_age_s", Json::from(age)),
                ("loss_pct", Json::from(v.link.loss_pct())),
                ("received", Json::from(v.link.received)),
                ("lost", Json::from(v.link.lost)),
            ]),
        ),
    ]);
    out.ok(human, json)
}

fn reply_json(r: &CommandReply) -> Json {
    Json::obj([
        ("ok", Json::from(r.accepted())),
        ("command", Json::from(r.label)),
        ("result", Json::from(result_name(r.result))),
        ("reason", Json::from(r.reason.clone())),
        ("attempts", Json::from(r.attempts as f64)),
    ])
}

/// Runs a command; `Ok` if accepted, else the exit code already reported.
async fn run_command(
    s: &mut Session,
    out: &Out,
    mut svc: CommandService,
    quiet: bool,
) -> Result<CommandReply, u8> {
    let label = svc.label();
    match s.run(&mut svc).await {
        Ok(r) if r.accepted() => {
            if !quiet {
                out.ok(r.summary(), reply_json(&r));
            }
            Ok(r)
        }
        Ok(r) => Err(out.fail(exit::REFUSED, r.summary(), reply_json(&r))),
        Err(e) => Err(out.service_error(label, &e)),
    }
}

async fn command(s: &mut Session, out: &Out, svc: CommandService) -> u8 {
    match run_command(s, out, svc, false).await {
        Ok(_) => exit::OK,
        Err(code) => code,
    }
}

async fn takeoff(s: &mut Session, out: &Out, target: Target, alt_m: Option<f64>) -> u8 {
    let param7 = match alt_m {
        None => f32::NAN,
        Some(alt) => {
            // NAV_TAKEOFF's altitude is above mean sea level: it needs home (streamed at 1 Hz).
            s.settle(Duration::from_millis(1500), |v| v.home_alt_amsl_m.is_some())
                .await;
            match s.vehicle.home_alt_amsl_m {
                Some(home) => (home + alt) as f32,
                None => {
                    eprintln!(
                        "gcs: home is not known: setting MIS_TAKEOFF_ALT = {alt} for the take-off"
                    );
                    let mut set = ParamSetService::new(
                        target,
                        "MIS_TAKEOFF_ALT",
                        alt,
                        type_of("MIS_TAKEOFF_ALT"),
                    );
                    match s.run(&mut set).await {
                        Ok(r) if r.accepted => {}
                        Ok(r) => {
                            return out.fail(
                                exit::REFUSED,
                                format!("takeoff: {}", r.summary()),
                                Json::obj([("command", Json::from("takeoff"))]),
                            )
                        }
                        Err(e) => return out.service_error("takeoff", &e),
                    }
                    f32::NAN
                }
            }
        }
    };
    command(s, out, CommandService::takeoff(target, param7)).await
}

fn param_json(p: &ParamValue) -> Json {
    let def = params::def(&p.name);
    Json::obj([
        ("name", Json::from(p.name.as_str())),
        ("value", Json::from(p.value)),
        ("unit", Json::from(def.map(|d| d.unit))),
        ("default", Json::from(def.map(|d| d.default))),
        ("min", Json::from(def.map(|d| d.min))),
        ("max", Json::from(def.map(|d| d.max))),
    ])
}

fn param_line(p: &ParamValue) -> String {
    let def = params::def(&p.name);
    let changed = def.is_some_and(|d| !same_value(p.param_type, d.default, p.value));
    format!(
        "{}{} = {} {}",
        if changed { "*" } else { " " },
        p.name,
        fmt_value(p.value),
        def.map_or("", |d| d.unit)
    )
}

async fn download_params(
    s: &mut Session,
    out: &Out,
    target: Target,
) -> Result<Vec<ParamValue>, u8> {
    let mut dl = ParamDownload::new(target);
    s.run(&mut dl)
        .await
        .map_err(|e| out.service_error("param list", &e))
}

/// Names set in a parameter file and their values (checked against the table).
fn param_file(path: &Path) -> Result<Vec<(String, f64)>, String> {
    let text = read_text(path)?;
    let set = ParamSet::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| format!("{}: {e}", path.display()))?;
    // from_toml checked every key against the table.
    Ok(table
        .keys()
        .filter_map(|k| Some((k.clone(), set.try_get(k).ok()?)))
        .collect())
}

/// (name, vehicle value, file value) where they differ; `None` for a name the vehicle lacks.
fn param_diff(vehicle: &[ParamValue], file: &[(String, f64)]) -> Vec<(String, Option<f64>, f64)> {
    file.iter()
        .filter_map(
            |(name, want)| match vehicle.iter().find(|p| &p.name == name) {
                Some(p) if same_value(p.param_type, p.value, *want) => None,
                Some(p) => Some((name.clone(), Some(p.value), *want)),
                None => Some((name.clone(), None, *want)),
            },
        )
        .collect()
}

async fn param(s: &mut Session, out: &Out, target: Target, cmd: &ParamCmd) -> u8 {
    match cmd {
        ParamCmd::List => {
            let all = match download_params(s, out, target).await {
                Ok(a) => a,
                Err(c) => return c,
            };
            let human = all.iter().map(param_line).collect::<Vec<_>>().join("\n");
            out.ok(
                human,
                Json::obj([
                    ("ok", Json::from(true)),
                    ("params", Json::Arr(all.iter().map(param_json).collect())),
                ]),
            )
        }
        ParamCmd::Get { name } => match s.run(&mut ParamGet::new(target, name)).await {
            Ok(p) => out.ok(
                param_line(&p).trim_start_matches(['*', ' ']),
                param_json(&p),
            ),
            Err(e) => out.service_error(&format!("param get {name}"), &e),
        },
        ParamCmd::Set { name, value, .. } => {
            let mut set = ParamSetService::new(target, name, *value, type_of(name));
            match s.run(&mut set).await {
                Ok(r) => {
                    let json = Json::obj([
                        ("ok", Json::from(r.accepted)),
                        ("name", Json::from(r.name.as_str())),
                        ("requested", Json::from(r.requested)),
                        ("value", Json::from(r.value)),
                        ("reason", Json::from(r.reason.clone())),
                    ]);
                    if r.accepted {
                        out.ok(r.summary(), json)
                    } else {
                        out.fail(exit::REFUSED, r.summary(), json)
                    }
                }
                Err(e) => out.service_error(&format!("param set {name}"), &e),
            }
        }
        ParamCmd::Save { file } => {
            let all = match download_params(s, out, target).await {
                Ok(a) => a,
                Err(c) => return c,
            };
            let mut set = ParamSet::default();
            for p in &all {
                if let Err(e) = set.set_by_name(&p.name, p.value) {
                    eprintln!("gcs: not saved: {e}");
                }
            }
            match write_text(file, &set.to_toml()) {
                Ok(()) => out.ok(
                    format!("saved {} parameters to {}", all.len(), file.display()),
                    Json::obj([
                        ("ok", Json::from(true)),
                        ("count", Json::from(all.len() as f64)),
                        ("file", Json::from(file.display().to_string())),
                    ]),
                ),
                Err(e) => out.fail(exit::REFUSED, e, Json::Obj(vec![])),
            }
        }
        ParamCmd::Load { file } | ParamCmd::Diff { file } => {
            let wanted = match param_file(file) {
                Ok(w) => w,
                Err(e) => return out.fail(exit::REFUSED, e, Json::Obj(vec![])),
            };
            let all = match download_params(s, out, target).await {
                Ok(a) => a,
                Err(c) => return c,
            };
            let diff = param_diff(&all, &wanted);
            let rows = |d: &[(String, Option<f64>, f64)]| {
                Json::Arr(
                    d.iter()
                        .map(|(n, v, f)| {
                            Json::obj([
                                ("name", Json::from(n.as_str())),
                                ("vehicle", Json::from(*v)),
                                ("file", Json::from(*f)),
                            ])
                        })
                        .collect(),
                )
            };
            if matches!(cmd, ParamCmd::Diff { .. }) {
                let human = if diff.is_empty() {
                    format!(
                        "the vehicle matches {} ({} parameters)",
                        file.display(),
                        wanted.len()
                    )
                } else {
                    diff.iter()
                        .map(|(n, v, f)| {
                            format!(
                                "{n}: vehicle {} file {}",
                                v.map_or("(missing)".into(), fmt_value),
                                fmt_value(*f)
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("\n")
                };
                let json = Json::obj([
                    ("ok", Json::from(true)),
                    ("same", Json::from(diff.is_empty())),
                    ("diff", rows(&diff)),
                ]);
                out.ok(human, json);
                return if diff.is_empty() {
                    exit::OK
                } else {
                    exit::REFUSED
                };
            }
            let mut refused = Vec::new();
            let mut changed = 0;
            for (name, _, value) in &diff {
                let mut set = ParamSetService::new(target, name, *value, type_of(name));
                match s.run(&mut set).await {
                    Ok(r) if r.accepted => {
                        changed += 1;
                        if !out.json {
                            println!("{}", r.summary());
                        }
                    }
                    Ok(r) => refused.push(r.summary()),
                    Err(e) => refused.push(format!("{name}: {e}")),
                }
            }
            let json = Json::obj([
                ("ok", Json::from(refused.is_empty())),
                ("changed", Json::from(changed as f64)),
                (
                    "refused",
                    Json::Arr(refused.iter().map(|r| Json::from(r.as_str())).collect()),
                ),
            ]);
            let human = format!(
                "loaded {}: {changed} changed, {} already equal, {} refused",
                file.display(),
                wanted.len() - diff.len(),
                refused.len()
            );
            if refused.is_empty() {
                out.ok(human, json)
            } else {
                out.fail(
                    exit::REFUSED,
                    format!("{human}\n{}", refused.join("\n")),
                    json,
                )
            }
        }
    }
}

/// Reads `file` again, checks it against the vehicle's home and uploads its items as the
/// file states them. Nothing is sent if the check fails.
async fn upload(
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
    Ok((loaded, n))
}

async fn mission(s: &mut Session, out: &Out, target: Target, cmd: &MissionCmd) -> u8 {
    match cmd {
        MissionCmd::Upload { file } => match upload(s, out, target, file).await {
            Ok((loaded, n)) => out.ok(
                format!(
                    "uploaded {n} items from {} ({})",
                    file.display(),
                    loaded.format.name()
                ),
                Json::obj([
                    ("ok", Json::from(true)),
                    ("count", Json::from(n as f64)),
                    ("format", Json::from(loaded.format.name())),
                ]),
            ),
            Err(c) => c,
        },
        MissionCmd::Download { file } => {
            let items = match s.run(&mut MissionDownload::new(target)).await {
                Ok(i) => i,
                Err(e) => return out.service_error("mission download", &e),
            };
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
            let text = match mission_files::download_text(file, items, s.vehicle.home.as_ref()) {
                Ok(t) => t,
                Err(e) => return out.fail(exit::REFUSED, e, Json::Obj(vec![])),
            };
            match params::write_atomic(file, text.as_bytes()) {
                Ok(()) => out.ok(
                    format!("downloaded {n} items to {}", file.display()),
                    Json::obj([("ok", Json::from(true)), ("count", Json::from(n as f64))]),
                ),
                Err(e) => out.fail(
                    exit::REFUSED,
                    format!("cannot write {}: {e}", file.display()),
                    Json::Obj(vec![]),
                ),
            }
        }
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

fn item_name(m: &Mission, seq: usize) -> &'static str {
    match m.items().get(seq) {
        Some(MissionItem::Takeoff { .. }) => "takeoff",
        Some(MissionItem::Hold { .. }) => "hold",
        Some(MissionItem::Waypoint { .. }) => "waypoint",
        Some(MissionItem::Land | MissionItem::LandAt { .. }) => "land",
        None => "done",
    }
}

/// Seconds `fly` waits for the pre-arm checks before it tries to arm anyway.
const FLY_PREARM_WAIT_S: f64 = 60.0;
/// Seconds the link may be silent during a flight before `fly` gives up.
const FLY_LINK_GIVE_UP_S: f64 = 10.0;

/// Ctrl-C before the mission starts: stop, and say what state the vehicle is left in.
fn fly_interrupted_on_ground(s: &Session) -> u8 {
    let state = if s.vehicle.armed() == Some(true) {
        "ARMED on the ground: it disarms itself after COM_DISARM_PRFLT"
    } else {
        "disarmed"
    };
    eprintln!("gcs: interrupted before the mission started; the vehicle is {state}");
    exit::INTERRUPTED
}

async fn fly(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
    timeout_s: f64,
    interrupts: &mut Interrupts,
) -> u8 {
    match interrupts
        .unless(fly_start(s, out, target, file, timeout_s))
        .await
    {
        Some(Ok((m, ground_alt_m))) => {
            let flight = Flight {
                target,
                file,
                timeout_s,
                mission: &m,
                ground_alt_m,
            };
            fly_follow(s, out, &flight, interrupts).await
        }
        Some(Err(code)) => code,
        None => fly_interrupted_on_ground(s),
    }
}

/// Upload, arm and start; returns the mission and the take-off point's altitude.
async fn fly_start(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
    timeout_s: f64,
) -> Result<(Mission, Option<f64>), u8> {
    eprintln!("gcs: uploading {}", file.display());
    let (loaded, _) = upload(s, out, target, file).await?;
    let m = loaded.mission;
    // A vehicle that has just booted refuses to arm until its estimator converges.
    s.settle(Duration::from_secs(1), |v| v.sys_status.is_some())
        .await;
    if s.vehicle.prearm() == Prearm::Failing {
        eprintln!("gcs: waiting for the pre-arm checks to pass");
        let wait = Duration::from_secs_f64(timeout_s.clamp(0.0, FLY_PREARM_WAIT_S));
        s.settle(wait, |v| v.prearm() != Prearm::Failing).await;
    }
    eprintln!("gcs: arming");
    run_command(s, out, CommandService::arm(target), true).await?;
    // The take-off point's altitude is the reference for the hold error.
    s.settle(Duration::from_secs(1), |v| v.position.is_some())
        .await;
    let ground_alt_m = s.vehicle.alt_m();
    eprintln!("gcs: starting the mission");
    run_command(
        s,
        out,
        CommandService::mission_start(target, Some(m.len() as u16)),
        true,
    )
    .await?;
    Ok((m, ground_alt_m))
}

/// Follows the flight to its landing. The first Ctrl-C commands Hold; the second exits and
/// leaves the vehicle as it is.
/// What `fly` follows once the mission has started.
struct Flight<'a> {
    target: Target,
    file: &'a Path,
    timeout_s: f64,
    mission: &'a Mission,
    ground_alt_m: Option<f64>,
}

async fn fly_follow(s: &mut Session, out: &Out, f: &Flight<'_>, interrupts: &mut Interrupts) -> u8 {
    let Flight {
        target,
        file,
        timeout_s,
        mission: m,
        ground_alt_m,
    } = *f;
    let fail_json = || Json::obj([("file", Json::from(file.display().to_string()))]);
    let start = s.now_us();
    let mut held = false;
    let mut rec = FlightRecorder::new(m, start).with_ground(ground_alt_m);
    let tty = std::io::stderr().is_terminal();
    let mut last_draw = 0;
    let mut last_item = usize::MAX;
    loop {
        let now = s.now_us();
        let Some(inbound) = interrupts.unless(s.recv(Duration::from_millis(50))).await else {
            if tty {
                eprintln!();
            }
            if held {
                eprintln!(
                    "gcs: second Ctrl-C: exiting; the vehicle is left as it is: {}, {}, {}",
                    if s.vehicle.armed() == Some(true) {
                        "ARMED"
                    } else {
                        "disarmed"
                    },
                    s.vehicle.mode_name().unwrap_or("mode unknown"),
                    s.vehicle.landed_name()
                );
                return exit::INTERRUPTED;
            }
            held = true;
            let hold = CommandService::set_mode(
                target,
                link_protocol::px4::MAIN_AUTO,
                link_protocol::px4::AUTO_LOITER,
            );
            let answer = match interrupts.unless(s.run(&mut hold.clone())).await {
                Some(Ok(r)) => r.summary(),
                Some(Err(e)) => e.to_string(),
                None => {
                    eprintln!("gcs: second Ctrl-C while commanding Hold: exiting; the vehicle is left as it is");
                    return exit::INTERRUPTED;
                }
            };
            eprintln!(
                "gcs: Ctrl-C: commanded Hold ({answer}); the vehicle holds where it is. \
                 Ctrl-C again exits and leaves it as it is"
            );
            continue;
        };
        if let Some(inb) = inbound {
            rec.observe(&s.vehicle, &inb.msg, inb.now_us);
            if let Some(t) = &inb.text {
                if tty {
                    eprint!("\r\x1b[K");
                }
                eprintln!("vehicle: {}", t.text);
            }
            // The code decides; the STATUSTEXT before it gives the words.
            if let mavlink::dialects::common::MavMessage::EVENT(e) = &inb.msg {
                if EventId::from_id(e.id) == Some(EventId::MotorsCut) {
                    let why = s
                        .vehicle
                        .kill_text
                        .clone()
                        .unwrap_or_else(|| "motors cut".into());
                    return out.fail(exit::REFUSED, format!("flight aborted: {why}"), fail_json());
                }
            }
        }
        if rec.finished() {
            break;
        }
        let elapsed_s = now.saturating_sub(start) as f64 * 1e-6;
        // Held by Ctrl-C, the mission will not finish by itself: wait for the second one.
        if elapsed_s > timeout_s && !held {
            return out.fail(
                exit::NO_ANSWER,
                format!("the flight did not finish within {timeout_s} s"),
                fail_json(),
            );
        }
        if s.vehicle
            .heartbeat_age_s(now)
            .is_some_and(|a| a > FLY_LINK_GIVE_UP_S)
        {
            return out.fail(
                exit::NO_ANSWER,
                format!("link lost: no heartbeat for {FLY_LINK_GIVE_UP_S} s"),
                fail_json(),
            );
        }
        if !rec.airborne() && elapsed_s > 3.0 && s.vehicle.armed() == Some(false) {
            return out.fail(
                exit::REFUSED,
                "the vehicle disarmed before taking off",
                fail_json(),
            );
        }
        let seq = s
            .vehicle
            .mission_current
            .as_ref()
            .map_or(0, |c| c.seq as usize);
        let line = format!(
            "{} {}/{} {:<8} alt {:5.2} m  vz {:+.2} m/s  {}",
            progress_bar(seq, m.len(), 20),
            (seq + 1).min(m.len()),
            m.len(),
            item_name(m, seq),
            crate::tidy(s.vehicle.alt_m().unwrap_or(0.0), 2),
            crate::tidy(s.vehicle.vz_m_s().unwrap_or(0.0), 2),
            s.vehicle.landed_name(),
        );
        if tty && now.saturating_sub(last_draw) > 200_000 {
            eprint!("\r\x1b[K{line}");
            let _ = std::io::stderr().flush();
            last_draw = now;
        } else if !tty && seq != last_item {
            eprintln!("{line}");
        }
        last_item = seq;
    }
    if tty {
        eprintln!();
    }
    let f = rec.figures(s.now_us());
    let opt =
        |v: Option<f64>, unit: &str| v.map_or("n/a".to_string(), |v| format!("{v:.3} {unit}"));
    let human = format!(
        "landed: max hold altitude error {}, touchdown speed {}, duration {:.1} s, max height {:.2} m",
        opt(f.max_hold_alt_error_m, "m"),
        opt(f.touchdown_speed_m_s, "m/s"),
        f.duration_s,
        f.max_height_m
    );
    out.ok(
        human,
        Json::obj([
            ("ok", Json::from(true)),
            ("items", Json::from(m.len() as f64)),
            ("max_hold_alt_error_m", Json::from(f.max_hold_alt_error_m)),
            ("touchdown_speed_m_s", Json::from(f.touchdown_speed_m_s)),
            ("duration_s", Json::from(f.duration_s)),
            ("max_height_m", Json::from(f.max_height_m)),
        ]),
    )
}

/// `esc` or `rc`: the bench calibrations (bench.rs); the sensor ones are calibrate.rs's.
fn bench_cal(what: &str) -> Option<crate::bench::BenchCal> {
    <crate::bench::BenchCal as clap::ValueEnum>::from_str(what, false).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_consistent_and_takes_negative_values() {
        Cli::command().debug_assert();
        let c = Cli::try_parse_from(["gcs", "param", "set", "ATT_LQR_R", "-5"]).unwrap();
        assert!(
            matches!(c.command, Some(Cmd::Param(ParamCmd::Set { value, force: false, .. })) if value == -5.0)
        );
        let c = Cli::try_parse_from([
            "gcs",
            "--connect",
            "udpout:127.0.0.1:18570",
            "--json",
            "status",
        ])
        .unwrap();
        assert_eq!(c.connect, "udpout:127.0.0.1:18570");
        assert!(c.json);
        let c = Cli::try_parse_from(["gcs", "status", "--json"]).unwrap();
        assert!(c.json, "global flags go after the subcommand too");
        assert_eq!(
            Cli::try_parse_from(["gcs"]).unwrap().connect,
            DEFAULT_CONNECT
        );
    }

    #[test]
    fn param_diff_lists_only_differences() {
        let v = |name: &str, value: f64| ParamValue {
            name: name.into(),
            index: 0,
            count: 2,
            value,
            param_type: type_of(name),
        };
        let vehicle = [v("ATT_LQR_R", 0.1f32 as f64), v("COM_RC_REQ", 1.0)];
        let file = [
            ("ATT_LQR_R".to_string(), 0.1),
            ("COM_RC_REQ".to_string(), 0.0),
            ("MIS_TAKEOFF_ALT".to_string(), 1.0),
        ];
        let d = param_diff(&vehicle, &file);
        assert_eq!(
            d,
            vec![
                ("COM_RC_REQ".into(), Some(1.0), 0.0),
                ("MIS_TAKEOFF_ALT".into(), None, 1.0)
            ]
        );
    }
}
