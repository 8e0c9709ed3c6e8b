//! The `autopilot` command line. `estimate` replays an IMU log through the attitude
//! estimator; the flight subcommands join it here.

use anyhow::{bail, Context, Result};
use autopilot::estimator::metrics::{
    broad_errors, format_estimate_csv, parse_imu_csv, parse_truth_csv,
};
use autopilot::estimator::{replay, AttitudeEstimatorConfig};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "autopilot",
    version,
    about = "Flight stack for a Raspberry-Pi quadrotor"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    fly: FlyArgs,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Hal {
    /// The simulator over TCP (sim-bridge), PX4's HIL messages in lockstep.
    Sim,
    /// The report's Raspberry Pi hardware (build with --features pi).
    Pi,
}

/// Fly: the control loop on the chosen hardware and the MAVLink link.
#[derive(Args, Debug)]
struct FlyArgs {
    /// Hardware backend.
    #[arg(long, value_enum)]
    hal: Option<Hal>,
    /// Simulator address (`--hal sim`), rust-mavlink style.
    #[arg(long, default_value = "tcpout:127.0.0.1:4560", value_name = "ADDR")]
    sim: String,
    /// Ground-station link: local port and where it pushes (PX4: 18570 → 14550).
    #[arg(long, default_value = "udpin:0.0.0.0:18570", value_name = "ADDR")]
    gcs_bind: String,
    #[arg(long, default_value = "udpout:127.0.0.1:14550", value_name = "ADDR")]
    gcs: String,
    /// API link (MAVSDK): local port and where it pushes (PX4: 14580 → 14540).
    #[arg(long, default_value = "udpin:0.0.0.0:14580", value_name = "ADDR")]
    api_bind: String,
    #[arg(long, default_value = "udpout:127.0.0.1:14540", value_name = "ADDR")]
    api: String,
    /// Parameter file: loaded at start; accepted changes are saved to it atomically.
    #[arg(long, default_value = "autopilot-params.toml", value_name = "FILE")]
    params: PathBuf,
    /// Vehicle file (airframe, motors); default: the report's Phantom 1.
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// GPIO pin map (`--hal pi`).
    #[arg(long, default_value = "params/pi-pins.toml", value_name = "FILE")]
    pins: PathBuf,
    /// Flight logs (ULog) go here; SDLOG_MODE says when, SDLOG_MAX_MB how much.
    #[arg(long, default_value = "logs", value_name = "DIR")]
    log_dir: PathBuf,
}

/// The socket address in a rust-mavlink address (`udpin:`, `udpout:`, `tcpout:`...).
fn socket_addr(addr: &str) -> Result<std::net::SocketAddr> {
    let rest = addr.split_once(':').map(|(_, r)| r).unwrap_or(addr);
    use std::net::ToSocketAddrs;
    rest.to_socket_addrs()
        .with_context(|| format!("bad address {addr:?} (expected e.g. udpin:0.0.0.0:18570)"))?
        .next()
        .with_context(|| format!("address {addr:?} resolves to nothing"))
}

fn fly(args: &FlyArgs, hal: Hal) -> Result<()> {
    let vehicle = match &args.vehicle {
        Some(p) => params::Vehicle::load(p)?,
        None => params::Vehicle::default(),
    };
    let endpoints = vec![
        autopilot::link::udp::Endpoint {
            bind: socket_addr(&args.gcs_bind)?,
            push_to: Some(socket_addr(&args.gcs)?),
        },
        autopilot::link::udp::Endpoint {
            bind: socket_addr(&args.api_bind)?,
            push_to: Some(socket_addr(&args.api)?),
        },
    ];
    match hal {
        Hal::Sim => autopilot::sitl::run(autopilot::sitl::SitlOptions {
            sim: socket_addr(&args.sim)?,
            endpoints,
            params_path: args.params.clone(),
            vehicle,
            connect_timeout: std::time::Duration::from_secs(3),
            log_dir: args.log_dir.clone(),
        }),
        Hal::Pi => fly_pi(args, endpoints, vehicle),
    }
}

/// The Pi backend with the MAVLink link on its control loop. Without the `pi` feature
/// it checks the configuration and says to rebuild.
fn fly_pi(
    args: &FlyArgs,
    endpoints: Vec<autopilot::link::udp::Endpoint>,
    _vehicle: params::Vehicle,
) -> Result<()> {
    let mut opts = autopilot::hal::pi::PiOptions::from_cli(&args.params, &args.gcs);
    opts.pin_map = args.pins.clone();
    opts.vehicle = args.vehicle.clone();
    let mut port = autopilot::link::port::MavlinkPort::start(endpoints, Some(args.params.clone()))?;
    let log = autopilot::link::log_transfer::attach(&mut port, args.log_dir.clone(), "RPI3");
    autopilot::hal::pi::run_with_link_and_log(opts, port, log)
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Replay a logged IMU file through the attitude estimator.
    Estimate(EstimateArgs),
    /// Write the off pulse to every ESC of the Pi backend and exit (systemd ExecStopPost).
    PiMotorsOff {
        #[arg(long, default_value = "params/pi-pins.toml", value_name = "FILE")]
        pins: PathBuf,
        #[arg(long, value_name = "FILE")]
        params: Option<PathBuf>,
    },
}

#[derive(Args, Debug)]
struct EstimateArgs {
    /// IMU log, CSV `t,gx,gy,gz,ax,ay,az,mx,my,mz` (s, rad/s, m/s² of specific force,
    /// magnetometer in any unit; empty magnetometer fields mean no reading).
    imu: PathBuf,
    /// Output, CSV `t,qw,qx,qy,qz`, one row per input row, body→NED. Written atomically.
    out: PathBuf,
    /// Truth, CSV `t,qw,qx,qy,qz,moving`: print the BROAD error metric against it.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Parameter file (TOML, `NAME = value`) applied over the defaults.
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match (cli.command, cli.fly.hal) {
        (Some(Command::Estimate(args)), _) => estimate(&args),
        (Some(Command::PiMotorsOff { pins, params }), _) => {
            autopilot::hal::pi::motors_off(&pins, params.as_deref())
        }
        (None, Some(hal)) => fly(&cli.fly, hal),
        (None, None) => Err(anyhow::anyhow!(
            "nothing to do: give --hal sim|pi to fly, or a subcommand (see --help)"
        )),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autopilot: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

fn estimate(args: &EstimateArgs) -> Result<()> {
    let params = match &args.params {
        Some(path) => params::ParamSet::from_toml(&read(path)?)
            .with_context(|| format!("{}", path.display()))?,
        None => params::ParamSet::default(),
    };
    let rows = parse_imu_csv(&read(&args.imu)?, &args.imu)?;
    // Read the truth before the long part so a bad file fails early.
    let truth = match &args.truth {
        Some(path) => {
            let truth = parse_truth_csv(&read(path)?, path)?;
            if truth.len() != rows.len() {
                bail!(
                    "{}: {} rows, but {} has {}",
                    path.display(),
                    truth.len(),
                    args.imu.display(),
                    rows.len()
                );
            }
            Some(truth)
        }
        None => None,
    };
    let attitudes = replay(AttitudeEstimatorConfig::from_params(&params), &rows);
    let out: Vec<_> = rows
        .iter()
        .map(|r| r.t_s)
        .zip(attitudes.iter().copied())
        .collect();
    params::write_atomic(&args.out, format_estimate_csv(&out).as_bytes())
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    if let (Some(truth), Some(path)) = (truth, &args.truth) {
        let e = broad_errors(&attitudes, &truth)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{}", path.display()))?;
        println!(
            "RMSE over {} scored rows: total {:.2}°, heading {:.2}°, inclination {:.2}°",
            e.rows, e.total_deg, e.heading_deg, e.inclination_deg
        );
    }
    Ok(())
}
