//! `autopilot --hal sim`: the flight process against the simulator over TCP or shared
//! memory (`link::shm`, when sim-bridge started it), in lockstep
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
use crate::link::shm::ShmLink;
use crate::link::transport::{LinkSpec, SigningShared};
use crate::types::Actuators;
use anyhow::{Context, Result};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Where the simulator's lockstep stream is.
#[derive(Clone, Debug)]
pub enum SimAddr {
    /// sim-bridge's TCP port (PX4: 4560): an autopilot started by hand, or under qemu.
    Tcp(SocketAddr),
    /// The shared-memory file sim-bridge made for the autopilot it started.
    Shm(PathBuf),
}

#[derive(Clone, Debug)]
pub struct SitlOptions {
    /// Where the simulator is.
    pub sim: SimAddr,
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
    /// Which board the simulator drives.
    pub board: SitlBoard,
}

/// The board flown in SITL.
#[derive(Clone, Debug)]
pub enum SitlBoard {
    /// HIL_SENSOR's numbers straight into `Sensors` ([`crate::hal::sim`]).
    Sim,
    /// The Pi backend's drivers on emulated chips wired as this pin map says
    /// ([`crate::hal::pi::sitl`]).
    Pi(crate::hal::PinMap),
}

/// How long a lockstep read polls before it blocks.
const LOCKSTEP_SPIN: Duration = Duration::from_micros(500);

/// The simulator link's writing end, shared by the motors, the `[cal]` mirror and the
/// panic hook's motors-off message.
type SimTx = Arc<Mutex<Box<dyn Write + Send>>>;
static SIM_TX: OnceLock<SimTx> = OnceLock::new();

/// Writes through the shared lock, a whole frame at a time.
struct SharedWriter(SimTx);

impl Write for SharedWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).write(buf)
    }
    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .write_all(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).flush()
    }
}

fn write_msg(stream: &mut impl Write, msg: &MavMessage, seq: &mut u8) -> std::io::Result<()> {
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

/// Motors off on the simulator link; used by the panic hook. `try_lock`: the panicking
/// thread may be the one holding the writer (the motors write through it every tick).
fn motors_off_now() {
    let Some(tx) = SIM_TX.get() else { return };
    let mut w = match tx.try_lock() {
        Ok(w) => w,
        Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
        Err(std::sync::TryLockError::WouldBlock) => return,
    };
    let mut seq = 0;
    let off = actuator_message([Actuators::OFF_US; 4], 0);
    let _ = write_msg(&mut *w, &off, &mut seq);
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

/// The lockstep stream's reading end, its writing end, and the shared-memory link (to mark
/// closed when we stop).
type SimStream = (Box<dyn BufRead>, Box<dyn Write + Send>, Option<ShmLink>);

fn open_sim(addr: &SimAddr, timeout: Duration) -> Result<SimStream> {
    match addr {
        SimAddr::Tcp(a) => {
            let stream = connect(*a, timeout)?;
            stream.set_nodelay(true)?;
            let writer = stream.try_clone()?;
            let spin = crate::link::spin::SpinReader::new(stream, LOCKSTEP_SPIN)?;
            Ok((
                Box::new(BufReader::with_capacity(1 << 16, spin)),
                Box::new(writer),
                None,
            ))
        }
        SimAddr::Shm(path) => {
            let link = ShmLink::open(path).with_context(|| {
                format!(
                    "cannot open the simulator's lockstep file {} (sim-bridge makes it for the autopilot it starts)",
                    path.display()
                )
            })?;
            Ok((
                Box::new(BufReader::with_capacity(
                    1 << 16,
                    // Shrinks while sim-bridge paces itself (at 1x the waits outlast it).
                    link.reader(LOCKSTEP_SPIN, None).adaptive(),
                )),
                Box::new(link.writer()),
                Some(link),
            ))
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
        crate::say!("autopilot: warning: {w}");
        port.warn(w);
    }
    let log = crate::link::log_transfer::attach(&mut port, opts.log_dir.clone(), "SITL");

    let (reader, writer, shm) = open_sim(&opts.sim, opts.connect_timeout)?;
    let tx: SimTx = Arc::new(Mutex::new(writer));
    let _ = SIM_TX.set(tx.clone());
    // The simulator turns the vehicle for a calibration when it sees the `[cal]` texts.
    let mut text_seq = 0u8;
    port.services.text_mirror = Some(Box::new(move |severity, text| {
        if !text.starts_with(link_protocol::calibration::CAL_PREFIX) {
            return;
        }
        let mut out = Vec::with_capacity(2);
        link_protocol::StatusTextWriter::default().write(severity, text, &mut out);
        if let Some(tx) = SIM_TX.get() {
            let mut w = SharedWriter(tx.clone());
            for m in &out {
                let _ = write_msg(&mut w, m, &mut text_seq);
            }
        }
    }));
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        motors_off_now();
        previous_hook(info);
    }));
    let p = core.params();
    let board = SimBoard::new(
        reader,
        Box::new(SharedWriter(tx.clone())),
        p.get(params::Param::RC_LOSS_T),
        p.get(params::Param::LIDAR_LOSS_T),
    );
    if let SitlBoard::Pi(pins) = &opts.board {
        let result = crate::hal::pi::sitl::fly(
            board,
            Box::new(SharedWriter(tx)),
            core,
            &mut port,
            log,
            pins,
        );
        if let Some(link) = &shm {
            link.close();
        }
        return result;
    }
    let SimBoard {
        mut ticker,
        imu,
        rc,
        lidar,
        position,
        battery,
        motors,
        board_faults: _,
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
    if let Some(link) = &shm {
        link.close();
    }
    let mut text = [0u8; 50];
    crate::say!("autopilot: {}", stats.status_text(&mut text));
    match ticker.closed() {
        Some(why) => crate::say!("autopilot: {why}"),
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
