//! `sim-bridge`: the physics as a MAVLink SITL. It listens on TCP 4560, starts the
//! `autopilot --hal sim` beside it, and exchanges PX4's simulator messages in lockstep:
//! one HIL_SENSOR (plus HIL_GPS, HIL_RC_INPUTS_RAW and DISTANCE_SENSOR when due) per
//! 1 ms step, then waits for HIL_ACTUATOR_CONTROLS. Faults come from `--scenario` or
//! standard input. `--mission FILE` flies a mission headless and prints a summary.

mod mission_client;

use anyhow::{bail, Context, Result};
use clap::Parser;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader};
use nalgebra::Vector3;
use sim_bridge::experiments::{calibrate_magnetometer, level_calibrate};
use sim_bridge::scenario::{parse_fault, Fault, Scenario};
use sim_bridge::{Sim, SimConfig};
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, ExitCode};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
enum Lockstep {
    Shm,
    Tcp,
}

#[derive(Parser, Debug)]
#[command(
    name = "sim-bridge",
    version,
    about = "Quadrotor physics as a MAVLink SITL (PX4 simulator protocol on TCP 4560)"
)]
struct Cli {
    /// Real-time factor: a number (1 = real time) or `max` (lockstep as fast as possible).
    #[arg(long, default_value = "1")]
    speedup: String,
    /// TCP port the autopilot connects to (with `--no-autopilot` or `--lockstep tcp`).
    #[arg(long, default_value_t = 4560)]
    port: u16,
    /// The lockstep stream to the autopilot this starts: shared memory (a file in /dev/shm,
    /// removed once both sides have it open; no syscalls per step) or TCP, as an
    /// autopilot started by hand (`--no-autopilot`) always uses.
    #[arg(long, value_enum, default_value = "shm")]
    lockstep: Lockstep,
    /// Do not start the autopilot; wait for one to connect (hardware in the loop).
    #[arg(long)]
    no_autopilot: bool,
    /// The autopilot binary; default: `autopilot` next to this one.
    #[arg(long, value_name = "PATH")]
    autopilot: Option<PathBuf>,
    /// Parameter file handed to the autopilot. Unless `--uncalibrated`, the sensors it has
    /// never calibrated (CAL_*_ID = 0) get this vehicle's factory calibration
    /// (magnetometer ellipsoid fit, accelerometer level), so a new SITL arms at once.
    #[arg(long, default_value = "sitl-params.toml", value_name = "FILE")]
    params: PathBuf,
    /// Start raw, as a new vehicle: no factory calibration is written, pre-arm names the
    /// uncalibrated sensors, and `gcs calibrate ...` (or QGC) calibrates them.
    #[arg(long)]
    uncalibrated: bool,
    /// Vehicle file (params/vehicle.toml's format): airframe, motors and the simulated
    /// sensors' errors (gyro/accel bias, hard/soft iron, `imu_tilt_deg`). Also handed to
    /// the autopilot.
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Fly this mission headless (TOML, QGC .plan or QGC WPL 110; see missions/) and exit
    /// when it is done.
    #[arg(long, value_name = "FILE")]
    mission: Option<PathBuf>,
    /// Timed faults (TOML `[[events]] at_s = .. do = ".."`).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Seed of the sensor noise and turbulence.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Home position: latitude, longitude (deg) and altitude above sea level (m).
    #[arg(
        long,
        default_value = "47.397742,8.545594,488.0",
        value_name = "LAT,LON,ALT"
    )]
    home: String,
    /// Extra arguments for the autopilot, e.g. `--autopilot-arg=--gcs=udpout:10.0.0.2:14550`.
    #[arg(long = "autopilot-arg", value_name = "ARG", allow_hyphen_values = true)]
    autopilot_args: Vec<String>,
    /// Lockstep rate: one HIL_SENSOR and one control tick per step, Hz.
    #[arg(long, default_value_t = 1000.0, value_name = "HZ")]
    rate_hz: f64,
    /// Stop after this much simulated time, s.
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Where the autopilot writes its flight logs (ULog); their paths are printed at the end.
    #[arg(long, default_value = "logs", value_name = "DIR")]
    log_dir: PathBuf,
    /// Write the true state to this CSV every 10 ms of simulated time:
    /// `t_us,qw,qx,qy,qz,n_m,e_m,d_m` (body→NED), to check a flight log against.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Horizontal position sources (`--position gps,vision,flow,none`) and their models.
    #[command(flatten)]
    sources: sim_bridge::companion::SourceArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    Tune(sim_bridge::tune::TuneArgs),
}

/// Simulated time between two rows of `--truth`, µs.
const TRUTH_PERIOD_US: u64 = 10_000;

/// Real ESCs stop when their signal stops; these do after this much wall time without an
/// actuator answer, so a stalled autopilot's motors are off within 0.1 s.
const ESC_TIMEOUT: Duration = Duration::from_millis(80);

#[derive(Clone, Copy, Debug)]
enum Speed {
    Factor(f64),
    Max,
}

fn parse_speed(s: &str) -> Result<Speed> {
    if s == "max" {
        return Ok(Speed::Max);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(Speed::Factor(v)),
        _ => bail!("--speedup takes a positive number or `max`, not {s:?}"),
    }
}

fn parse_home(s: &str) -> Result<link_protocol::GeoOrigin> {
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

/// Stops the autopilot when the simulator exits, however it exits.
struct ChildGuard(Option<Child>);

/// How long the autopilot may take to finish its log after the simulator socket closes.
const CHILD_EXIT_WAIT: Duration = Duration::from_secs(3);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            // The socket is closed by now: the autopilot ends its log and exits by itself.
            let t0 = Instant::now();
            while t0.elapsed() < CHILD_EXIT_WAIT {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The flight logs written since `since`, oldest first.
fn new_logs(dir: &std::path::Path, since: std::time::SystemTime) -> Vec<PathBuf> {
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

/// Appends one frame to `buf`: a step's frames go out in one write.
fn encode_msg(msg: &MavMessage, seq: &mut u8, buf: &mut Vec<u8>) -> std::io::Result<()> {
    let header = MavHeader {
        system_id: 1,
        component_id: 51,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    mavlink::write_v2_msg(buf, header, msg)
        .map(|_| ())
        .map_err(|e| std::io::Error::other(e.to_string()))
}

/// Where the shared-memory lockstep file goes: RAM (/dev/shm) where there is one.
fn lockstep_path() -> PathBuf {
    let dir = PathBuf::from("/dev/shm");
    let dir = if dir.is_dir() {
        dir
    } else {
        std::env::temp_dir()
    };
    dir.join(format!("quadpilot-lockstep-{}", std::process::id()))
}

/// Removes the lockstep file if we leave before the autopilot has it open.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Marks the shared-memory stream closed however we leave: the autopilot's read then ends
/// and it finishes its log, as when a socket closes.
struct CloseOnDrop(autopilot::link::shm::ShmLink);

impl Drop for CloseOnDrop {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// The factory calibration of the sensors the file has never calibrated (CAL_*_ID = 0).
/// A file that does not parse is left for the autopilot to set aside.
fn ensure_calibrated_params(
    path: &std::path::Path,
    vehicle: &params::Vehicle,
    seed: u64,
) -> Result<()> {
    use params::Param;
    let mut set = match std::fs::read_to_string(path) {
        Ok(text) => match params::ParamSet::from_toml(&text) {
            Ok(set) => set,
            Err(_) => return Ok(()),
        },
        Err(_) => params::ParamSet::default(),
    };
    let id = autopilot::calibration::DEVICE_ID;
    let mut values = Vec::new();
    if set.get(Param::CAL_MAG_ID) == 0.0 {
        let cal = calibrate_magnetometer(vehicle, seed)
            .map_err(|e| anyhow::anyhow!("magnetometer calibration: {e}"))?;
        values.extend(autopilot::nav::mag_calibration_params(&cal));
        values.push((Param::CAL_MAG_ID, id));
    }
    if set.get(Param::CAL_ACC_ID) == 0.0 {
        values.extend(level_calibrate(vehicle, seed));
        values.push((Param::CAL_ACC_ID, id));
    }
    // The EKF estimates the simulated gyro's bias in flight; the factory leaves it zero.
    if set.get(Param::CAL_GYRO_ID) == 0.0 {
        values.push((Param::CAL_GYRO_ID, id));
    }
    if values.is_empty() {
        return Ok(());
    }
    for (name, value) in values {
        set.set(name, value)
            .map_err(|e| anyhow::anyhow!("calibration: {e}"))?;
    }
    params::write_atomic(path, set.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sim-bridge: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    if let Some(Command::Tune(args)) = &cli.command {
        sim_bridge::tune::main(args).map_err(|e| anyhow::anyhow!(e))?;
        return Ok(ExitCode::SUCCESS);
    }
    let speed = parse_speed(&cli.speedup)?;
    if !(cli.rate_hz.is_finite() && (50.0..=4000.0).contains(&cli.rate_hz)) {
        bail!("--rate-hz must be within 50..=4000, not {}", cli.rate_hz);
    }
    let step_s = 1.0 / cli.rate_hz;
    // Bad files fail before anything flies.
    let mut scenario = match &cli.scenario {
        Some(p) => Scenario::parse(
            &std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
            &p.display().to_string(),
        )
        .map_err(|e| anyhow::anyhow!(e))?,
        None => Scenario::default(),
    };
    let home = parse_home(&cli.home)?;
    let mut companion = sim_bridge::companion::Companion::new(&cli.sources, cli.seed)
        .map_err(|e| anyhow::anyhow!(e))?;
    // Any of the three formats (TOML, .plan, WPL 110), checked against the SITL's home.
    let mission = match &cli.mission {
        Some(p) => {
            let origin = p.display().to_string();
            let text =
                std::fs::read_to_string(p).with_context(|| format!("cannot read {origin}"))?;
            let (wire, _) = link_protocol::mission::formats::parse(&text, &origin)?;
            let m = link_protocol::mission::formats::check(&wire, Some(&home), &origin)?;
            Some((m, wire.items))
        }
        None => None,
    };
    let vehicle = match &cli.vehicle {
        Some(p) => params::Vehicle::load(p)?,
        None => params::Vehicle::default(),
    };
    if !cli.uncalibrated {
        ensure_calibrated_params(&cli.params, &vehicle, cli.seed)?;
    }

    let started = std::time::SystemTime::now();
    let mut truth_csv = match &cli.truth {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(w, "t_us,qw,qx,qy,qz,n_m,e_m,d_m")?;
            Some(w)
        }
        None => None,
    };
    let mut next_truth_us = 0u64;
    let shm = if cli.no_autopilot || cli.lockstep == Lockstep::Tcp {
        None
    } else {
        let path = lockstep_path();
        let link = autopilot::link::shm::ShmLink::create(&path)
            .with_context(|| format!("cannot create the lockstep file {}", path.display()))?;
        Some((link, RemoveOnDrop(path)))
    };
    let listener = match shm {
        Some(_) => None,
        None => Some(
            TcpListener::bind(("0.0.0.0", cli.port))
                .with_context(|| format!("cannot listen on TCP {}", cli.port))?,
        ),
    };
    let mut child_guard = if cli.no_autopilot {
        eprintln!("sim-bridge: waiting for an autopilot on TCP {}", cli.port);
        ChildGuard(None)
    } else {
        let exe = match &cli.autopilot {
            Some(p) => p.clone(),
            None => std::env::current_exe()?.with_file_name("autopilot"),
        };
        let sim_arg = match &shm {
            Some((_, path)) => format!("--sim=shm:{}", path.0.display()),
            None => format!("--sim=tcpout:127.0.0.1:{}", cli.port),
        };
        let child = std::process::Command::new(&exe)
            .arg("--hal")
            .arg("sim")
            .arg(sim_arg)
            .arg(format!("--params={}", cli.params.display()))
            .arg(format!("--log-dir={}", cli.log_dir.display()))
            .args(
                cli.vehicle
                    .iter()
                    .map(|v| format!("--vehicle={}", v.display())),
            )
            .args(&cli.autopilot_args)
            .spawn()
            .with_context(|| {
                format!(
                    "cannot start {} (build it with cargo build -p autopilot)",
                    exe.display()
                )
            })?;
        ChildGuard(Some(child))
    };
    // Poll before blocking: the answer to a step is due in microseconds, and a core that
    // sleeps here takes up to a timer tick (1 ms) to wake. Spinning past that keeps one
    // late step from making both sides sleep step after step (measured: 43x -> 150x).
    let spin_for = Duration::from_millis(5);
    let (reader, mut writer): (Box<dyn BufRead>, Box<dyn Write>) = match &shm {
        Some((link, file)) => {
            let path = &file.0;
            let t0 = Instant::now();
            while !link.peer_attached() {
                if let Some(status) = child_guard
                    .0
                    .as_mut()
                    .and_then(|c| c.try_wait().ok().flatten())
                {
                    bail!(
                        "the autopilot exited before it opened {} ({status})",
                        path.display()
                    );
                }
                if t0.elapsed() > Duration::from_secs(20) {
                    bail!("the autopilot did not open {} within 20 s", path.display());
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            // Both sides have it mapped: nothing is left behind, however we exit.
            let _ = std::fs::remove_file(path);
            (
                Box::new(BufReader::new(link.reader(spin_for, Some(ESC_TIMEOUT)))),
                Box::new(link.writer()),
            )
        }
        None => {
            let (stream, _) = listener
                .as_ref()
                .expect("TCP lockstep has a listener")
                .accept()
                .context("accepting the autopilot")?;
            stream.set_nodelay(true)?;
            let writer = stream.try_clone()?;
            stream.set_read_timeout(Some(ESC_TIMEOUT))?;
            let spin = autopilot::link::spin::SpinReader::new(stream, spin_for)?;
            (Box::new(BufReader::new(spin)), Box::new(writer))
        }
    };
    // Declared after the child guard, so dropped before it: the autopilot sees the end.
    let _close_shm = shm.as_ref().map(|(link, _)| CloseOnDrop(link.clone()));
    eprintln!(
        "sim-bridge: autopilot connected ({}); speed-up {}",
        if shm.is_some() {
            "shared memory"
        } else {
            "TCP"
        },
        cli.speedup
    );

    // Faults typed on standard input.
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
                Err(e) => eprintln!("sim-bridge: {e}"),
            }
        }
    });

    let done = Arc::new(AtomicBool::new(false));
    let windows = Arc::new(std::sync::Mutex::new(mission_client::HoldWindows::default()));
    let client = mission.as_ref().map(|(m, items)| {
        mission_client::start(m.clone(), items.clone(), done.clone(), windows.clone())
    });
    let hold_alt = mission
        .as_ref()
        .and_then(|(m, _)| mission_client::hold_altitude(m));

    let mut sim = Sim::new(
        &vehicle,
        SimConfig {
            seed: cli.seed,
            // SITL flies the 3S pack: thrust falls as it sags and drains.
            battery_sag: true,
            ..SimConfig::default()
        },
    );
    let mut reader = MavlinkReader::new(reader);
    let (mut seq, mut buf) = (0u8, Vec::with_capacity(300));
    let wall0 = Instant::now();
    let mut out = Vec::with_capacity(1024);
    // (sim time s, altitude error m) while airborne: the hold error is taken over the
    // client's hold windows once the flight is over.
    let mut alt_err: Vec<(f64, f64)> = Vec::new();
    let (mut was_airborne, mut touchdown, mut last_vz) = (false, None::<f64>, 0.0);
    let mut esc_timeouts = 0u64;
    // Wall time of the last actuator answer, and whether the ESCs have timed out since.
    let mut last_answer = Instant::now();
    let mut escs_off = false;
    // Rotor and ESC truth for the log (rotor_log.rs): motor test and ESC calibration tests.
    let mut rotor_log = sim_bridge::rotor_log::RotorLog::default();
    let mut rotor_lines = Vec::new();

    loop {
        let t_s = sim.time_s();
        for f in scenario.due(t_s).into_iter().chain(fault_rx.try_iter()) {
            eprintln!("sim-bridge: t={t_s:.3} s: {f:?}");
            f.apply(&mut sim);
        }
        let mut s = sim.sensors();
        let time_usec = sim.time_us();
        s.position = companion.step(time_usec, sim.truth(), sim.faults(), s.position);
        out.clear();
        hil_messages(&s, time_usec, &home, &mut out);
        // The power monitor, as BATTERY_STATUS with voltage and current only (an INA219's
        // reading; the autopilot estimates the charge itself).
        if let Some(b) = sim.battery_reading() {
            out.push(autopilot::link::services::battery::sim_reading(&b));
        }
        buf.clear();
        for m in &out {
            encode_msg(m, &mut seq, &mut buf).context("autopilot link")?;
        }
        writer.write_all(&buf).context("autopilot link")?;
        // Lockstep: wait for the answer to this step's sensors.
        let pw = loop {
            match reader.read_any_message::<MavMessage>() {
                Ok((_, MavMessage::HIL_ACTUATOR_CONTROLS(a))) => {
                    break Some(std::array::from_fn::<f64, 4, _>(|i| {
                        1000.0 + 1000.0 * a.controls[i].clamp(0.0, 1.0) as f64
                    }));
                }
                Ok((_, MavMessage::STATUSTEXT(t))) => {
                    follow_calibration(&mut sim, &t);
                    continue;
                }
                Ok(_) => continue,
                Err(mavlink::error::MessageReadError::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break None
                }
                Err(mavlink::error::MessageReadError::Io(e)) => {
                    eprintln!("sim-bridge: autopilot link closed: {e}");
                    return Ok(ExitCode::FAILURE);
                }
                Err(_) => continue,
            }
        };
        match pw {
            Some(pw) => {
                if escs_off {
                    eprintln!(
                        "sim-bridge: t={:.3} s: the autopilot answered again after {:.3} s of wall time",
                        sim.time_s(),
                        last_answer.elapsed().as_secs_f64()
                    );
                    escs_off = false;
                }
                last_answer = Instant::now();
                let powered = sim.battery().connected();
                sim.set_motor_pw_us(rotor_log.escs(pw, powered, &mut rotor_lines))
            }
            None => {
                // No answer in time: the ESCs time out and stop, as real ones do.
                esc_timeouts += 1;
                sim.set_motor_pw_us([1000.0; 4]);
                if !escs_off {
                    eprintln!(
                        "sim-bridge: t={:.3} s: no actuator answer for {:.3} s of wall time: ESCs timed out, motors off",
                        sim.time_s(),
                        last_answer.elapsed().as_secs_f64()
                    );
                    escs_off = true;
                }
            }
        }
        sim.advance(step_s);
        rotor_log.rotors(sim.motor_omega_rad_s(), sim.motor_spin(), &mut rotor_lines);
        for l in rotor_lines.drain(..) {
            eprintln!("sim-bridge: t={:.3} s: {l}", sim.time_s());
        }

        let truth = sim.truth();
        if let Some(w) = &mut truth_csv {
            if sim.time_us() >= next_truth_us {
                next_truth_us = sim.time_us() + TRUTH_PERIOD_US;
                let (q, p) = (truth.attitude.quaternion(), truth.pos_ned_m);
                writeln!(
                    w,
                    "{},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4}",
                    sim.time_us(),
                    q.w,
                    q.i,
                    q.j,
                    q.k,
                    p.x,
                    p.y,
                    p.z
                )
                .context("writing the truth file")?;
            }
        }
        if let Some(alt) = hold_alt {
            if !sim.on_ground() {
                alt_err.push((sim.time_s(), (-truth.pos_ned_m.z - alt).abs()));
            }
        }
        let on_ground = sim.on_ground();
        if was_airborne && on_ground && touchdown.is_none() {
            touchdown = Some(last_vz);
        }
        if !on_ground {
            was_airborne = true;
            touchdown = None;
        }
        last_vz = truth.vel_ned_m_s.z;

        if let Speed::Factor(f) = speed {
            let ahead = Duration::from_secs_f64(sim.time_s() / f).saturating_sub(wall0.elapsed());
            if ahead > Duration::from_micros(200) {
                std::thread::sleep(ahead);
            }
        }
        if done.load(Ordering::Relaxed) {
            break;
        }
        if cli.duration.is_some_and(|d| sim.time_s() >= d) {
            break;
        }
    }
    let wall = wall0.elapsed().as_secs_f64();
    let sim_s = sim.time_s();
    let hold_err = {
        let w = windows.lock().unwrap_or_else(|p| p.into_inner());
        alt_err
            .iter()
            .filter(|(t, _)| w.contains(*t))
            .fold(0.0f64, |m, (_, e)| m.max(*e))
    };
    if let Some(mut w) = truth_csv.take() {
        w.flush().context("writing the truth file")?;
    }
    // Closing the stream ends the autopilot, which finishes its log before it exits.
    drop(reader);
    drop(writer);
    drop(_close_shm);
    drop(child_guard);
    for log in new_logs(&cli.log_dir, started) {
        println!("flight log: {}", log.display());
    }
    if esc_timeouts > 0 {
        eprintln!(
            "sim-bridge: {esc_timeouts} steps had no actuator answer within {} ms",
            ESC_TIMEOUT.as_millis()
        );
    }
    if let Some(client) = client {
        let result = client
            .join()
            .unwrap_or_else(|_| Err("the mission client panicked".into()));
        match result {
            Ok(()) => {
                println!(
                    "mission complete: sim {sim_s:.2} s, wall {wall:.3} s, {:.1}x real time, hold max error {:.4} m, touchdown {:.3} m/s",
                    sim_s / wall,
                    hold_err,
                    touchdown.unwrap_or(f64::NAN).abs()
                );
                return Ok(ExitCode::SUCCESS);
            }
            Err(e) => {
                println!("mission failed after sim {sim_s:.2} s: {e}");
                return Ok(ExitCode::FAILURE);
            }
        }
    }
    println!(
        "stopped: sim {sim_s:.2} s, wall {wall:.3} s, {:.1}x real time",
        sim_s / wall
    );
    Ok(ExitCode::SUCCESS)
}

/// The autopilot's `[cal]` texts (it mirrors them onto this socket): a mag or accel
/// calibration's start turns the vehicle through its motions, its end puts it down.
fn follow_calibration(sim: &mut Sim, t: &STATUSTEXT_DATA) {
    use link_protocol::calibration::{CalKind, CalMessage};
    use sim_bridge::cal_dance::DanceKind;
    let text = String::from_utf8_lossy(&t.text[..]);
    let Some(m) = CalMessage::parse(&text) else {
        return;
    };
    let t_s = sim.time_s();
    match m {
        CalMessage::Started(kind) if sim.dance_auto() => {
            let dance = match kind {
                CalKind::Mag => Some(DanceKind::Mag),
                CalKind::Accel => Some(DanceKind::Accel),
                CalKind::Gyro | CalKind::Level => None,
            };
            if let Some(d) = dance {
                eprintln!("sim-bridge: t={t_s:.3} s: cal dance {d:?}");
                sim.start_dance(d);
            }
        }
        m if m.is_final() && sim.dance().is_some() => {
            eprintln!("sim-bridge: t={t_s:.3} s: cal dance ends ({})", m.text());
            sim.stop_dance();
        }
        _ => {}
    }
}

/// The HIL messages for one step's sensor samples.
fn hil_messages(
    s: &autopilot::Sensors,
    time_usec: u64,
    home: &link_protocol::GeoOrigin,
    out: &mut Vec<MavMessage>,
) {
    if let Some(rc) = s.rc {
        let c = rc.channels_us;
        out.push(MavMessage::HIL_RC_INPUTS_RAW(HIL_RC_INPUTS_RAW_DATA {
            time_usec,
            chan1_raw: c[0],
            chan2_raw: c[1],
            chan3_raw: c[2],
            chan4_raw: c[3],
            chan5_raw: c[4],
            chan6_raw: c[5],
            chan7_raw: c[6],
            chan8_raw: c[7],
            rssi: 255,
            ..HIL_RC_INPUTS_RAW_DATA::DEFAULT
        }));
    }
    if let Some(r) = s.lidar_range_m {
        out.push(MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
            time_boot_ms: (time_usec / 1000) as u32,
            min_distance: 0,
            max_distance: 4000,
            current_distance: (r * 100.0).round().clamp(0.0, 65535.0) as u16,
            mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
            orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            covariance: 255,
            ..DISTANCE_SENSOR_DATA::DEFAULT
        }));
    }
    if let Some(fix) = s.position {
        let (lat, lon, rel) = home.to_global(&fix.pos_ned_m);
        let v: Vector3<f64> = fix.vel_ned_m_s * 100.0;
        out.push(MavMessage::HIL_GPS(HIL_GPS_DATA {
            time_usec,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((home.alt_m + rel) * 1000.0).round() as i32,
            eph: 30,
            epv: 40,
            vel: (v.xy().norm()).round() as u16,
            vn: v.x.round() as i16,
            ve: v.y.round() as i16,
            vd: v.z.round() as i16,
            cog: u16::MAX,
            fix_type: 3,
            satellites_visible: 12,
            ..HIL_GPS_DATA::DEFAULT
        }));
    }
    use HilSensorUpdatedFlags as F;
    let mut data = HIL_SENSOR_DATA {
        time_usec,
        ..HIL_SENSOR_DATA::DEFAULT
    };
    let mut fields = F::empty();
    if let Some(imu) = s.imu {
        data.xacc = imu.accel_m_s2.x as f32;
        data.yacc = imu.accel_m_s2.y as f32;
        data.zacc = imu.accel_m_s2.z as f32;
        data.xgyro = imu.gyro_rad_s.x as f32;
        data.ygyro = imu.gyro_rad_s.y as f32;
        data.zgyro = imu.gyro_rad_s.z as f32;
        fields |= F::HIL_SENSOR_UPDATED_XACC
            | F::HIL_SENSOR_UPDATED_YACC
            | F::HIL_SENSOR_UPDATED_ZACC
            | F::HIL_SENSOR_UPDATED_XGYRO
            | F::HIL_SENSOR_UPDATED_YGYRO
            | F::HIL_SENSOR_UPDATED_ZGYRO;
        if let Some(m) = imu.mag {
            data.xmag = m.x as f32;
            data.ymag = m.y as f32;
            data.zmag = m.z as f32;
            fields |= F::HIL_SENSOR_UPDATED_XMAG
                | F::HIL_SENSOR_UPDATED_YMAG
                | F::HIL_SENSOR_UPDATED_ZMAG;
        }
    }
    data.fields_updated = fields;
    out.push(MavMessage::HIL_SENSOR(data));
}
