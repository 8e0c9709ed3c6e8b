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

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum SimBoardKind {
    Sim,
    Pi,
}

/// Fly: the control loop on the chosen hardware and the MAVLink link.
#[derive(Args, Debug)]
struct FlyArgs {
    /// Hardware backend.
    #[arg(long, value_enum)]
    hal: Option<Hal>,
    /// Simulator address (`--hal sim`): tcpout:HOST:PORT (sim-bridge serves TCP 4560), or
    /// shm:PATH, the shared-memory lockstep file sim-bridge makes for an autopilot it starts.
    #[arg(long, default_value = "tcpout:127.0.0.1:4560", value_name = "ADDR")]
    sim: String,
    /// Ground-station link, rust-mavlink syntax: udpout:HOST:PORT (push there, PX4's
    /// 18570 → 14550), udpin:, udpbcast:, tcpin:, tcpout:HOST:PORT or serial:PATH:BAUD.
    #[arg(long, default_value = "udpout:127.0.0.1:14550", value_name = "ADDR")]
    gcs: String,
    /// Local port of a udpout:/udpbcast: ground-station link [default: udpin:0.0.0.0:18570].
    #[arg(long, value_name = "ADDR")]
    gcs_bind: Option<String>,
    /// API link (MAVSDK), same syntax (PX4: 14580 → 14540).
    #[arg(long, default_value = "udpout:127.0.0.1:14540", value_name = "ADDR")]
    api: String,
    /// Local port of a udpout:/udpbcast: API link [default: udpin:0.0.0.0:14580].
    #[arg(long, value_name = "ADDR")]
    api_bind: Option<String>,
    /// Mark a link secure (`gcs` or `api`; repeatable): SETUP_SIGNING is obeyed on it from
    /// a serial port or this machine (loopback), and refused everywhere else.
    #[arg(long, value_name = "LINK", value_parser = ["gcs", "api"])]
    secure_link: Vec<String>,
    /// MAVLink 2 signing key file (`autopilot signing setup` writes it). If it exists,
    /// every frame sent is signed and unsigned ones are refused (except HEARTBEAT and
    /// RADIO_STATUS).
    #[arg(long, default_value = "autopilot-signing.toml", value_name = "FILE")]
    signing_key: PathBuf,
    /// Parameter file: loaded at start; accepted changes are saved to it atomically.
    #[arg(long, default_value = "autopilot-params.toml", value_name = "FILE")]
    params: PathBuf,
    /// Vehicle file (airframe, motors); default: the report's Phantom 1.
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// GPIO pin map (`--hal pi`, and `--hal sim --board pi`).
    #[arg(long, default_value = "params/pi-pins.toml", value_name = "FILE")]
    pins: PathBuf,
    /// The board the simulator drives (`--hal sim`): `sim` (HIL numbers straight into the
    /// flight core) or `pi` (the Pi backend's drivers on emulated chips, `--pins`' wiring).
    #[arg(long, value_enum, default_value = "sim")]
    board: SimBoardKind,
    /// Flight logs (ULog) go here; SDLOG_MODE says when, SDLOG_MAX_MB how much.
    #[arg(long, default_value = "logs", value_name = "DIR")]
    log_dir: PathBuf,
    /// MAVLink system id, 1..=254 (PX4's MAV_SYS_ID; `sim-bridge --instance N` gives N + 1).
    #[arg(long, default_value_t = 1, value_name = "ID")]
    sysid: u8,
}

/// The simulator link: sim-bridge's lockstep stream, over TCP (`tcpout:`) or the shared
/// memory file sim-bridge made for the autopilot it started (`shm:PATH`).
fn sim_addr(addr: &str) -> Result<autopilot::sitl::SimAddr> {
    use autopilot::link::transport::Address;
    use autopilot::sitl::SimAddr;
    if let Some(path) = addr.strip_prefix("shm:") {
        if path.is_empty() {
            bail!("--sim {addr}: no path: use shm:PATH (the file sim-bridge made)");
        }
        return Ok(SimAddr::Shm(path.into()));
    }
    match Address::parse(addr).map_err(|e| anyhow::anyhow!("--sim: {e}"))? {
        Address::TcpOut(hostport) => {
            use std::net::ToSocketAddrs;
            hostport
                .to_socket_addrs()
                .with_context(|| format!("--sim {addr}: cannot resolve"))?
                .next()
                .with_context(|| format!("--sim {addr}: resolves to nothing"))
                .map(SimAddr::Tcp)
        }
        other => bail!(
            "--sim {addr}: scheme {}: is not supported for the simulator link, which is sim-bridge's lockstep stream: use tcpout:HOST:PORT (default tcpout:127.0.0.1:4560) or shm:PATH",
            other.scheme()
        ),
    }
}

fn links(args: &FlyArgs) -> Result<Vec<autopilot::link::transport::LinkSpec>> {
    use autopilot::link::transport::LinkSpec;
    let secure = |name: &str| args.secure_link.iter().any(|l| l == name);
    Ok(vec![
        LinkSpec::from_cli(
            "gcs",
            &args.gcs,
            args.gcs_bind.as_deref(),
            "udpin:0.0.0.0:18570",
            secure("gcs"),
        )
        .map_err(anyhow::Error::msg)?,
        LinkSpec::from_cli(
            "api",
            &args.api,
            args.api_bind.as_deref(),
            "udpin:0.0.0.0:14580",
            secure("api"),
        )
        .map_err(anyhow::Error::msg)?,
    ])
}

fn fly(args: &FlyArgs, hal: Hal) -> Result<()> {
    let vehicle = match &args.vehicle {
        Some(p) => params::Vehicle::load(p)?,
        None => params::Vehicle::default(),
    };
    autopilot::link::identity::set_system_id(args.sysid)
        .map_err(|e| anyhow::anyhow!("--sysid: {e}"))?;
    let links = links(args)?;
    match hal {
        Hal::Sim => autopilot::sitl::run(autopilot::sitl::SitlOptions {
            sim: sim_addr(&args.sim)?,
            links,
            signing_key: Some(args.signing_key.clone()),
            params_path: args.params.clone(),
            vehicle,
            connect_timeout: std::time::Duration::from_secs(3),
            log_dir: args.log_dir.clone(),
            board: match args.board {
                SimBoardKind::Sim => autopilot::sitl::SitlBoard::Sim,
                SimBoardKind::Pi => {
                    autopilot::sitl::SitlBoard::Pi(autopilot::hal::PinMap::load(&args.pins)?)
                }
            },
        }),
        Hal::Pi => fly_pi(args, links, vehicle),
    }
}

/// The Pi backend with the MAVLink link on its control loop. Without the `pi` feature
/// it checks the configuration and says to rebuild.
fn fly_pi(
    args: &FlyArgs,
    links: Vec<autopilot::link::transport::LinkSpec>,
    _vehicle: params::Vehicle,
) -> Result<()> {
    let mut opts = autopilot::hal::pi::PiOptions::from_cli(&args.params, &args.gcs);
    opts.pin_map = args.pins.clone();
    opts.vehicle = args.vehicle.clone();
    let signing = autopilot::link::transport::SigningShared::load(Some(args.signing_key.clone()))
        .map_err(anyhow::Error::msg)?;
    let mut port =
        autopilot::link::port::MavlinkPort::start(links, signing, Some(args.params.clone()))?;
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
    /// ESC range calibration on the Pi backend: maximum pulse, connect the battery, minimum
    /// pulse, with a props-off confirmation and the steps on screen. Run it with the flight
    /// controller stopped.
    EscCalibrate {
        #[arg(long, default_value = "params/pi-pins.toml", value_name = "FILE")]
        pins: PathBuf,
        #[arg(long, value_name = "FILE")]
        params: Option<PathBuf>,
    },
    /// MAVLink 2 signing key management (local only: the key never crosses a link).
    #[command(subcommand)]
    Signing(SigningCmd),
}

#[derive(Subcommand, Debug)]
enum SigningCmd {
    /// Write a new key file (mode 0600, atomically). With --passphrase the key is
    /// SHA-256 of it, as MAVProxy's `signing key PASSPHRASE` makes it; with --random it
    /// is 32 random bytes, printed once in hex for the ground station.
    Setup {
        #[arg(long, default_value = "autopilot-signing.toml", value_name = "FILE")]
        key_file: PathBuf,
        #[arg(
            long,
            value_name = "P",
            conflicts_with = "random",
            required_unless_present = "random"
        )]
        passphrase: Option<String>,
        #[arg(long)]
        random: bool,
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
        (Some(Command::EscCalibrate { pins, params }), _) => {
            autopilot::hal::pi::esc_calibrate(&pins, params.as_deref())
        }
        (
            Some(Command::Signing(SigningCmd::Setup {
                key_file,
                passphrase,
                random,
            })),
            _,
        ) => signing_setup(&key_file, passphrase.as_deref(), random),
        (None, Some(hal)) => fly(&cli.fly, hal),
        (None, None) => Err(anyhow::anyhow!(
            "nothing to do: give --hal sim|pi to fly, or a subcommand (see --help)"
        )),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            autopilot::say!("autopilot: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn signing_setup(key_file: &Path, passphrase: Option<&str>, random: bool) -> Result<()> {
    use link_protocol::signing::{timestamp_now, Key, KeyFile};
    let key = match (passphrase, random) {
        (Some(""), _) => bail!("--passphrase is empty"),
        (Some(p), false) => Key::from_passphrase(p),
        (None, true) => {
            use std::io::Read;
            let mut k = [0u8; 32];
            std::fs::File::open("/dev/urandom")
                .and_then(|mut f| f.read_exact(&mut k))
                .context("cannot read /dev/urandom for a random key")?;
            Key(k)
        }
        _ => bail!("give --passphrase P or --random"),
    };
    // A new key must not restart the timestamp behind the old one's.
    let old = KeyFile::load(key_file)
        .map_err(anyhow::Error::msg)
        .unwrap_or(None);
    let timestamp = timestamp_now().max(old.map_or(0, |f| f.timestamp + 1));
    KeyFile { key, timestamp }
        .save(key_file)
        .with_context(|| format!("cannot write {}", key_file.display()))?;
    println!("signing key written to {} (mode 0600)", key_file.display());
    if random {
        println!("key (give it to the ground station): {}", key.to_hex());
    }
    Ok(())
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
