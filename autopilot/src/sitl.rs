//! `autopilot --hal sim`: the flight process against the simulator over TCP, in lockstep
//! with PX4's simulator messages (HIL_SENSOR, HIL_GPS, HIL_RC_INPUTS_RAW and
//! DISTANCE_SENSOR in; HIL_ACTUATOR_CONTROLS out), and the ground-station link over UDP.
//! Each HIL_SENSOR is one control tick. The simulator is one more HAL board
//! ([`crate::hal::sim`]): this runs the Pi's `FlightLoop` and `run_loop` on it, with the
//! same `MavlinkPort`, so what SITL tests is what flies. Thin glue: sockets and files.

use crate::flight::FlightCore;
use crate::hal::control_loop::{run_loop, LoopConfig};
use crate::hal::rt::{Ticker, Wake};
use crate::hal::sim::{actuator_message, SimBoard, SimTicker};
use crate::hal::{FlightLoop, LoopStats, Mounting};
use crate::link::port::MavlinkPort;
use crate::link::transport::{LinkSpec, SigningShared};
use crate::types::Actuators;
use anyhow::{Context, Result};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::io::{BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

#[derive(Clone, Debug)]
pub struct SitlOptions {
    /// Where the simulator listens (PX4: TCP 4560).
    pub sim: SocketAddr,
    pub links: Vec<LinkSpec>,
    /// Signing key file (none: signing off, SETUP_SIGNING cannot turn it on).
    pub signing_key: Option<PathBuf>,
    /// Parameter file: loaded at start, every accepted change saved atomically.
    pub params_path: PathBuf,
    pub vehicle: params::Vehicle,
    /// Give up if the simulator does not accept within this long.
    pub connect_timeout: Duration,
    /// The flight log folder (`--log-dir`).
    pub log_dir: PathBuf,
}

/// How long a lockstep read polls before it blocks.
const LOCKSTEP_SPIN: Duration = Duration::from_micros(500);

/// The simulator socket, for the panic hook's motors-off message.
static SIM_SOCKET: OnceLock<Mutex<TcpStream>> = OnceLock::new();

fn write_msg(stream: &mut TcpStream, msg: &MavMessage, seq: &mut u8) -> std::io::Result<()> {
    let mut frame = Vec::with_capacity(96);
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: *seq,
    };
    *seq = seq.wrapping_add(1);
    mavlink::write_v2_msg(&mut frame, header, msg)
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    stream.write_all(&frame)
}

/// Motors off on the simulator link; used by the panic hook.
fn motors_off_now() {
    if let Some(s) = SIM_SOCKET.get() {
        if let Ok(mut s) = s.lock() {
            let mut seq = 0;
            let off = actuator_message([Actuators::OFF_US; 4], 0);
            let _ = write_msg(&mut s, &off, &mut seq);
        }
    }
}

fn connect(addr: SocketAddr, timeout: Duration) -> Result<TcpStream> {
    let start = Instant::now();
    loop {
        match TcpStream::connect_timeout(&addr, Duration::from_millis(500)) {
            Ok(s) => return Ok(s),
            // The simulator may still be starting: retry until the timeout.
            Err(_) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => {
                return Err(e).with_context(|| {
                    format!("no simulator at tcp {addr} (start sim-bridge first)")
                })
            }
        }
    }
}

pub fn run(opts: SitlOptions) -> Result<()> {
    let (params, warning) = params::load_or_default(&opts.params_path);
    let mut core = FlightCore::new(opts.vehicle.clone(), params)
        .map_err(|e| anyhow::anyhow!("the parameter file's weights do not solve: {e}"))?;
    // As on the Pi: sensors never calibrated are named at pre-arm.
    core.set_calibration_required(true);
    let signing = SigningShared::load(opts.signing_key.clone()).map_err(anyhow::Error::msg)?;
    let mut port = MavlinkPort::start(opts.links.clone(), signing, Some(opts.params_path.clone()))?;
    if let Some(w) = &warning {
        eprintln!("autopilot: warning: {w}");
        port.warn(w);
    }
    let log = crate::link::log_transfer::attach(&mut port, opts.log_dir.clone(), "SITL");

    let stream = connect(opts.sim, opts.connect_timeout)?;
    stream.set_nodelay(true)?;
    let _ = SIM_SOCKET.set(Mutex::new(stream.try_clone()?));
    // The simulator turns the vehicle for a calibration when it sees the `[cal]` texts.
    let mut text_seq = 0u8;
    port.services.text_mirror = Some(Box::new(move |severity, text| {
        if !text.starts_with(link_protocol::calibration::CAL_PREFIX) {
            return;
        }
        let mut out = Vec::with_capacity(2);
        link_protocol::StatusTextWriter::default().write(severity, text, &mut out);
        if let Some(Ok(mut s)) = SIM_SOCKET.get().map(|m| m.lock()) {
            for m in &out {
                let _ = write_msg(&mut s, m, &mut text_seq);
            }
        }
    }));
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        motors_off_now();
        previous_hook(info);
    }));
    let writer = stream.try_clone()?;
    let spin = crate::link::spin::SpinReader::new(stream, LOCKSTEP_SPIN)?;
    let p = core.params();
    let board = SimBoard::new(
        BufReader::with_capacity(1 << 16, spin),
        writer,
        p.get(params::Param::RC_LOSS_T),
        p.get(params::Param::LIDAR_LOSS_T),
    );
    let SimBoard {
        mut ticker,
        imu,
        rc,
        lidar,
        position,
        battery,
        motors,
    } = board;
    // The same loop as on the Pi: the simulator is one more board.
    let loop_cfg = LoopConfig {
        rate_hz: 1000.0,
        mag_rate_hz: 1000.0,
        motor_fail_s: core.params().get(params::Param::LOOP_WDOG_T),
    };
    let mut fl = FlightLoop::new(core, imu, rc, lidar, motors, Mounting::default(), loop_cfg);
    fl.set_position_source(Box::new(position));
    fl.set_battery_source(Box::new(battery));
    fl.set_watchdog_flag(ticker.watchdog_flag());
    fl.set_stall_duration(ticker.stalled_ms());
    let logger = crate::log::FlightLogger::start(log, fl.core());
    fl.set_logger(logger);
    let mut stats = LoopStats::new(1000);
    let closed = std::cell::Cell::new(false);
    let result = {
        let mut ticker = StopOnClose {
            inner: &mut ticker,
            closed: &closed,
        };
        run_loop(&mut fl, &mut port, &mut ticker, &mut stats, &|| {
            closed.get()
        })
    };
    // The log's last bytes reach the disk before the process ends.
    fl.finish_log();
    let mut text = [0u8; 50];
    eprintln!("autopilot: {}", stats.status_text(&mut text));
    match ticker.closed() {
        Some(why) => eprintln!("autopilot: {why}"),
        None => result?,
    }
    Ok(())
}

/// The sim ticker, telling the loop to stop once the simulator has gone.
struct StopOnClose<'a> {
    inner: &'a mut SimTicker,
    closed: &'a std::cell::Cell<bool>,
}

impl Ticker for StopOnClose<'_> {
    fn wait(&mut self) -> Wake {
        let w = self.inner.wait();
        self.closed.set(self.inner.closed().is_some());
        w
    }
    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
    fn period_us(&self) -> u64 {
        self.inner.period_us()
    }
}
