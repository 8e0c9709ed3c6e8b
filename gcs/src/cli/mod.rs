//! The command line: with no subcommand the TUI runs; the subcommands are for scripts and
//! tests. Each prints one short human line (or one JSON object with `--json`) and exits
//! with a code that says what happened (see [`exit`]). One file per subcommand family;
//! all report through [`out`].

pub mod actions;
pub mod bench;
pub mod calibrate;
pub mod fly;
pub mod log;
pub mod mission;
pub mod out;
pub mod param;

use crate::json::Json;
use crate::services::{CommandService, Target};
use crate::session::Session;
use crate::signals::{hangup_signal, shutdown_signal, terminate_signal, Interrupts};
use crate::sitl::Sitl;
use bench::BenchCal;
use clap::{Parser, Subcommand};
use mission::MissionCmd;
use out::{exit, Out};
use param::ParamCmd;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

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
    /// The vehicle to command, by MAVLink system id, when several push to this port (SITL
    /// instance N is N + 1) [default: the first heard]. `status` lists those heard.
    #[arg(long, value_name = "ID", global = true, value_parser = clap::value_parser!(u8).range(1..=254))]
    pub sysid: Option<u8>,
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
    /// return, stabilized, altitude, position, offboard (only while a companion streams
    /// setpoints). Exit 0 once the vehicle accepts it.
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
    Log(log::LogCmd),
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
                sysid: cli.sysid,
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
    s.vehicle = crate::vehicle::VehicleState::following(cli.sysid);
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

/// Checks that need no vehicle, so that a bad file or value fails fast, before connecting.
fn check(cmd: &Cmd, out: &Out) -> Result<(), u8> {
    match cmd {
        Cmd::Log(l) => l
            .check()
            .map_err(|e| out.fail(exit::USAGE, e, Json::obj([("command", Json::from("log"))]))),
        // rcmotor: bench commands check their numbers and ask props-off before connecting.
        Cmd::MotorTest {
            motor,
            percent,
            seconds,
            yes,
        } => {
            if let Err(e) = bench::check_motor_test(*motor, *percent, *seconds) {
                let json = Json::obj([("command", Json::from("motor-test"))]);
                return Err(out.fail(exit::USAGE, e, json));
            }
            bench::confirm(out, "motor-test", *yes)
        }
        Cmd::Calibrate { what, yes, .. } => check_calibrate(out, what, *yes),
        Cmd::Kill { yes } => actions::check_kill(out, *yes),
        Cmd::Takeoff { alt_m } => actions::check_takeoff(out, *alt_m),
        Cmd::Mode { name } => actions::check_mode(out, name),
        Cmd::Param(p) => param::check(out, p),
        Cmd::Mission(m) => mission::check(out, m),
        Cmd::Fly { file, .. } => mission::check_file(out, file),
        Cmd::Status | Cmd::Arm | Cmd::Disarm | Cmd::Land | Cmd::Rtl | Cmd::Plot { .. } => Ok(()),
    }
}

/// A calibration we know, and for `esc` the props-off confirmation.
fn check_calibrate(out: &Out, what: &str, yes: bool) -> Result<(), u8> {
    match bench_cal(what) {
        Some(BenchCal::Esc) => bench::confirm(out, "calibrate esc", yes),
        Some(BenchCal::Rc) => Ok(()),
        None if calibrate::parse(what).is_some() => Ok(()),
        None => Err(out.fail(
            exit::USAGE,
            format!(
                "calibrate takes {}, esc or rc, not {what:?}",
                calibrate::NAMES
            ),
            Json::obj([("command", Json::from("calibrate"))]),
        )),
    }
}

async fn subcommand(cli: &Cli, cmd: &Cmd, out: &Out, sitl: Option<&mut Sitl>) -> u8 {
    if let Cmd::Plot { file, out: dir } = cmd {
        return log::plot(out, file, dir.as_deref());
    }
    if let Err(code) = check(cmd, out) {
        return code;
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
    let s = &mut s;
    match cmd {
        Cmd::Status => actions::status(s, out).await,
        Cmd::Arm => actions::command(s, out, CommandService::arm(target)).await,
        Cmd::Disarm => actions::command(s, out, CommandService::disarm(target)).await,
        Cmd::Kill { .. } => actions::command(s, out, CommandService::kill(target)).await,
        Cmd::Takeoff { alt_m } => actions::takeoff(s, out, target, *alt_m).await,
        Cmd::Land => actions::command(s, out, CommandService::land(target)).await,
        Cmd::Mode { name } => {
            let req = link_protocol::mode_by_name(name).expect("checked above");
            actions::command(s, out, CommandService::mode(target, req)).await
        }
        Cmd::Rtl => actions::command(s, out, CommandService::rtl(target)).await,
        Cmd::Param(p) => param::run(s, out, target, p).await,
        Cmd::Mission(m) => mission::run(s, out, target, m).await,
        Cmd::Fly { file, timeout } => {
            fly::fly(s, out, target, file, *timeout, &mut interrupts).await
        }
        Cmd::Log(l) => log::run(s, out, target, l).await,
        Cmd::MotorTest {
            motor,
            percent,
            seconds,
            ..
        } => bench::motor_test(s, out, target, *motor, *percent, *seconds).await,
        Cmd::Calibrate { what, timeout, .. } => match bench_cal(what) {
            Some(b) => bench::calibrate(s, out, target, b).await,
            None => {
                let what = calibrate::parse(what).expect("checked above");
                calibrate::run(s, out, target, what, *timeout).await
            }
        },
        Cmd::Plot { .. } => unreachable!("plotted before connecting"),
    }
}

/// `esc` or `rc`: the bench calibrations (bench.rs); the sensor ones are calibrate.rs's.
fn bench_cal(what: &str) -> Option<BenchCal> {
    <BenchCal as clap::ValueEnum>::from_str(what, false).ok()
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
}
