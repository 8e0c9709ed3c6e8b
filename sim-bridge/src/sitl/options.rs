//! The command line, and the options and files it names checked before anything flies.

use super::instance::Layout;
use anyhow::{bail, Context, Result};
use clap::Parser;
use link_protocol::mission::Mission;
use mavlink::dialects::common::MISSION_ITEM_INT_DATA;
use sim_bridge::companion::Companion;
use sim_bridge::scenario::Scenario;
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum Lockstep {
    Shm,
    Tcp,
}

/// The board the autopilot flies in SITL.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
pub enum Board {
    /// HIL numbers straight into the flight core.
    Sim,
    /// The Pi backend's drivers, pulse decoders, watchdog and loop on emulated chips
    /// (MPU-9250 + AK8963, PCA9685 with OE, INA219, PWM edges): docs/pi-board-sitl.md.
    Pi,
}

#[derive(Parser, Debug)]
#[command(
    name = "sim-bridge",
    version,
    about = "Quadrotor physics as a MAVLink SITL (PX4 simulator protocol on TCP 4560)"
)]
pub struct Cli {
    /// Real-time factor: a number (1 = real time) or `max` (lockstep as fast as possible).
    #[arg(long, default_value = "1")]
    pub speedup: String,
    /// Which vehicle of several on this machine, PX4's `-i N`: system id N + 1, ground
    /// port 18570 + N pushing to `--gcs-port`, API port 14580 + N pushing to 14540 + N,
    /// lockstep TCP 4560 + N, and (N > 0) its own `instance_N/` parameter file and logs.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub instance: u16,
    /// UDP port on 127.0.0.1 the vehicle pushes its ground link to; every instance shares
    /// it, so one ground station hears them all.
    #[arg(long, default_value_t = super::instance::GCS_PORT, value_name = "PORT")]
    pub gcs_port: u16,
    /// TCP port the autopilot connects to (with `--no-autopilot` or `--lockstep tcp`)
    /// [default: 4560 + instance].
    #[arg(long)]
    pub port: Option<u16>,
    /// The lockstep stream to the autopilot this starts: shared memory (a file in /dev/shm,
    /// removed once both sides have it open; no syscalls per step) or TCP, as an
    /// autopilot started by hand (`--no-autopilot`) always uses.
    #[arg(long, value_enum, default_value = "shm")]
    pub lockstep: Lockstep,
    /// The autopilot's board: `sim`, or `pi` (the Pi backend on emulated chips, wired as
    /// params/pi-pins-sitl.toml unless `--autopilot-arg=--pins=FILE`).
    #[arg(long, value_enum, default_value = "sim")]
    pub board: Board,
    /// Do not start the autopilot; wait for one to connect (hardware in the loop).
    #[arg(long)]
    pub no_autopilot: bool,
    /// The autopilot binary; default: `autopilot` next to this one.
    #[arg(long, value_name = "PATH")]
    pub autopilot: Option<PathBuf>,
    /// Parameter file handed to the autopilot. Unless `--uncalibrated`, the sensors it has
    /// never calibrated (CAL_*_ID = 0) get this vehicle's factory calibration
    /// (magnetometer ellipsoid fit, accelerometer level), so a new SITL arms at once.
    /// [default: sitl-params.toml; instance_N/sitl-params.toml for instance N > 0]
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Start raw, as a new vehicle: no factory calibration is written, pre-arm names the
    /// uncalibrated sensors, and `gcs calibrate ...` (or QGC) calibrates them.
    #[arg(long)]
    pub uncalibrated: bool,
    /// Vehicle file (params/vehicle.toml's format): airframe, motors and the simulated
    /// sensors' errors (gyro/accel bias, hard/soft iron, `imu_tilt_deg`). Also handed to
    /// the autopilot.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<PathBuf>,
    /// Fly this mission headless (TOML, QGC .plan or QGC WPL 110; see missions/) and exit
    /// when it is done.
    #[arg(long, value_name = "FILE")]
    pub mission: Option<PathBuf>,
    /// Timed faults (TOML `[[events]] at_s = .. do = ".."`).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Seed of the sensor noise and turbulence.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Home position: latitude, longitude (deg) and altitude above sea level (m).
    #[arg(
        long,
        default_value = "47.397742,8.545594,488.0",
        value_name = "LAT,LON,ALT"
    )]
    pub home: String,
    /// Extra arguments for the autopilot, e.g. `--autopilot-arg=--gcs=udpout:10.0.0.2:14550`.
    #[arg(long = "autopilot-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub autopilot_args: Vec<String>,
    /// Lockstep rate: one HIL_SENSOR and one control tick per step, Hz.
    #[arg(long, default_value_t = 1000.0, value_name = "HZ")]
    pub rate_hz: f64,
    /// Stop after this much simulated time, s.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Where the autopilot writes its flight logs (ULog); their paths are printed at the end
    /// [default: logs; instance_N/logs for instance N > 0].
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Write the true state to this CSV every 10 ms of simulated time:
    /// `t_us,qw,qx,qy,qz,n_m,e_m,d_m` (body→NED), to check a flight log against.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    /// Horizontal position sources (`--position gps,vision,flow,none`) and their models.
    #[command(flatten)]
    pub sources: sim_bridge::companion::SourceArgs,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(clap::Subcommand, Debug)]
pub enum Command {
    Tune(sim_bridge::tune::TuneArgs),
}

/// How fast simulated time runs against the wall clock.
#[derive(Clone, Copy, Debug)]
pub enum Speed {
    Factor(f64),
    Max,
}

/// `--speedup`: a positive real-time factor or `max`.
pub fn parse_speed(s: &str) -> Result<Speed> {
    if s == "max" {
        return Ok(Speed::Max);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Speed::Factor(v)),
        _ => bail!("--speedup takes a positive number or `max`, not {s:?}"),
    }
}

/// `--home LAT,LON,ALT`, within the globe.
pub fn parse_home(s: &str) -> Result<link_protocol::GeoOrigin> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--home {s:?}"))?;
    match v.as_slice() {
        [lat, lon, alt] if lat.abs() <= 90.0 && lon.abs() <= 180.0 => {
            Ok(link_protocol::GeoOrigin {
                lat_deg: *lat,
                lon_deg: *lon,
                alt_m: *alt,
            })
        }
        _ => bail!("--home takes LAT,LON,ALT with |lat| <= 90 and |lon| <= 180, not {s:?}"),
    }
}

/// This instance's ports and files: the layout, with what the command line gave instead.
#[derive(Clone, Debug)]
pub struct Instance {
    pub layout: Layout,
    pub params: PathBuf,
    pub log_dir: PathBuf,
    /// The lockstep TCP port.
    pub port: u16,
}

/// `--instance` and the options it gives defaults to.
pub fn instance(cli: &Cli) -> Result<Instance> {
    let layout = Layout::new(cli.instance, cli.gcs_port).map_err(anyhow::Error::msg)?;
    Ok(Instance {
        params: cli
            .params
            .clone()
            .unwrap_or_else(|| layout.own_path("sitl-params.toml")),
        log_dir: cli
            .log_dir
            .clone()
            .unwrap_or_else(|| layout.own_path("logs")),
        port: cli.port.unwrap_or(layout.lockstep_tcp),
        layout,
    })
}

/// The options and files, checked: what the flight needs before it starts.
pub struct Checked {
    pub instance: Instance,
    pub speed: Speed,
    /// One lockstep step, s.
    pub step_s: f64,
    pub scenario: Scenario,
    pub home: link_protocol::GeoOrigin,
    pub companion: Companion,
    /// The mission as the vehicle makes of it, and the items to upload as they are.
    pub mission: Option<(Mission, Vec<MISSION_ITEM_INT_DATA>)>,
    pub vehicle: params::Vehicle,
}

/// Parses and checks every option and file, so bad ones fail before anything flies.
pub fn check(cli: &Cli) -> Result<Checked> {
    let instance = instance(cli)?;
    let speed = parse_speed(&cli.speedup)?;
    if !(cli.rate_hz.is_finite() && (50.0..=4000.0).contains(&cli.rate_hz)) {
        bail!("--rate-hz must be within 50..=4000, not {}", cli.rate_hz);
    }
    let scenario = match &cli.scenario {
        Some(p) => Scenario::parse(
            &std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
            &p.display().to_string(),
        )
        .map_err(|e| anyhow::anyhow!(e))?,
        None => Scenario::default(),
    };
    let home = parse_home(&cli.home)?;
    let vehicle = match &cli.vehicle {
        Some(p) => params::Vehicle::load(p)?,
        None => params::Vehicle::default(),
    };
    let companion = Companion::new(&cli.sources, cli.seed, vehicle.sensors.position_noise_m)
        .map_err(|e| anyhow::anyhow!(e))?;
    let mission = match &cli.mission {
        Some(p) => Some(load_mission(p, &home)?),
        None => None,
    };
    Ok(Checked {
        instance,
        speed,
        step_s: 1.0 / cli.rate_hz,
        scenario,
        home,
        companion,
        mission,
        vehicle,
    })
}

/// A mission file in any of the three formats (TOML, .plan, WPL 110), checked against the
/// SITL's home.
fn load_mission(
    p: &std::path::Path,
    home: &link_protocol::GeoOrigin,
) -> Result<(Mission, Vec<MISSION_ITEM_INT_DATA>)> {
    let origin = p.display().to_string();
    let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {origin}"))?;
    let (wire, _) = link_protocol::mission::formats::parse(&text, &origin)?;
    let m = link_protocol::mission::formats::check(&wire, Some(home), &origin)?;
    Ok((m, wire.items))
}
