//! `autopilot --hal sim`: the flight process against the simulator over TCP, in lockstep
//! with PX4's simulator messages (HIL_SENSOR, HIL_GPS, HIL_RC_INPUTS_RAW and
//! DISTANCE_SENSOR in; HIL_ACTUATOR_CONTROLS out), and the ground-station link over UDP.
//! Each HIL_SENSOR is one control tick. Thin glue: sockets, clocks and files live here;
//! everything it calls is pure.

use crate::flight::FlightCore;
use crate::link::port::MavlinkPort;
use crate::link::protocol::GeoOrigin;
use crate::link::udp::Endpoint;
use crate::types::{Actuators, ImuSample, PositionFix, RcInput, Sensors};
use anyhow::{Context, Result};
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader};
use nalgebra::Vector3;
use std::io::{BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

#[derive(Clone, Debug)]
pub struct SitlOptions {
    /// Where the simulator listens (PX4: TCP 4560).
    pub sim: SocketAddr,
    pub endpoints: Vec<Endpoint>,
    /// Parameter file: loaded at start, every accepted change saved atomically.
    pub params_path: PathBuf,
    pub vehicle: params::Vehicle,
    /// Give up if the simulator does not accept within this long.
    pub connect_timeout: Duration,
}

/// How long a lockstep read polls before it blocks.
const LOCKSTEP_SPIN: Duration = Duration::from_micros(500);

/// The simulator socket, for the panic hook's motors-off message.
static SIM_SOCKET: OnceLock<Mutex<TcpStream>> = OnceLock::new();

fn actuator_message(act: &Actuators, time_usec: u64) -> MavMessage {
    let mut controls = [0f32; 16];
    for (c, pw) in controls.iter_mut().zip(act.motor_pw_us) {
        *c = if act.armed {
            ((pw - 1000.0) / 1000.0).clamp(0.0, 1.0) as f32
        } else {
            0.0
        };
    }
    let mode = if act.armed {
        MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
    } else {
        MavModeFlag::empty()
    };
    MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
        time_usec,
        flags: HilActuatorControlsFlags::empty(),
        controls,
        mode,
    })
}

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
            let _ = write_msg(&mut s, &actuator_message(&Actuators::off(), 0), &mut seq);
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

/// Sensor data carried between HIL messages until the next HIL_SENSOR.
#[derive(Default)]
struct Pending {
    lidar_m: Option<f64>,
    fix: Option<PositionFix>,
    rc: Option<RcInput>,
}

/// The SITL's watchdog timeout, s: LOOP_WDOG_T (50 ms) is for the Pi's real-time loop; a
/// desktop without an RT kernel can pause either process for tens of ms under load.
pub const SITL_WATCHDOG_S: f64 = 0.5;

pub fn run(opts: SitlOptions) -> Result<()> {
    let (params, warning) = params::load_or_default(&opts.params_path);
    let mut core = FlightCore::new(opts.vehicle.clone(), params)
        .map_err(|e| anyhow::anyhow!("the parameter file's weights do not solve: {e}"))?;
    let mut port = MavlinkPort::start(opts.endpoints.clone(), Some(opts.params_path.clone()))?;
    if let Some(w) = &warning {
        eprintln!("autopilot: warning: {w}");
        port.warn(w);
    }

    let stream = connect(opts.sim, opts.connect_timeout)?;
    stream.set_nodelay(true)?;
    let _ = SIM_SOCKET.set(Mutex::new(stream.try_clone()?));
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        motors_off_now();
        previous_hook(info);
    }));
    let mut writer = stream.try_clone()?;
    let spin = crate::link::spin::SpinReader::new(stream, LOCKSTEP_SPIN)?;
    let mut reader = MavlinkReader::new(BufReader::with_capacity(1 << 16, spin));
    let mut seq = 0u8;
    let mut pending = Pending::default();
    let mut home: Option<GeoOrigin> = None;
    let mut last_tick_wall: Option<std::time::Instant> = None;

    loop {
        let (_, msg) = match reader.read_any_message::<MavMessage>() {
            Ok(m) => m,
            Err(mavlink::error::MessageReadError::Io(e))
                if e.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                eprintln!("autopilot: simulator closed the connection");
                return Ok(());
            }
            Err(mavlink::error::MessageReadError::Io(e)) => {
                return Err(e).context("simulator link")
            }
            // A frame that fails to parse is skipped; the next HIL_SENSOR carries on.
            Err(_) => continue,
        };
        match msg {
            MavMessage::DISTANCE_SENSOR(d) => {
                pending.lidar_m = Some(d.current_distance as f64 / 100.0)
            }
            MavMessage::HIL_RC_INPUTS_RAW(r) => {
                pending.rc = Some(RcInput {
                    channels_us: [
                        r.chan1_raw,
                        r.chan2_raw,
                        r.chan3_raw,
                        r.chan4_raw,
                        r.chan5_raw,
                    ],
                })
            }
            MavMessage::HIL_GPS(g) if g.fix_type >= 3 => {
                let (lat, lon, alt) = (
                    g.lat as f64 * 1e-7,
                    g.lon as f64 * 1e-7,
                    g.alt as f64 * 1e-3,
                );
                let origin = *home.get_or_insert_with(|| {
                    let o = GeoOrigin {
                        lat_deg: lat,
                        lon_deg: lon,
                        alt_m: alt,
                    };
                    port.services.set_home(o);
                    o
                });
                pending.fix = Some(PositionFix {
                    pos_ned_m: origin.to_ned(lat, lon, alt - origin.alt_m),
                    vel_ned_m_s: Vector3::new(g.vn as f64, g.ve as f64, g.vd as f64) * 0.01,
                });
            }
            MavMessage::HIL_SENSOR(s) => {
                let f = s.fields_updated;
                let imu_fields = HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XACC
                    | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XGYRO;
                let imu = f.contains(imu_fields).then(|| ImuSample {
                    gyro_rad_s: Vector3::new(s.xgyro as f64, s.ygyro as f64, s.zgyro as f64),
                    accel_m_s2: Vector3::new(s.xacc as f64, s.yacc as f64, s.zacc as f64),
                    mag: f
                        .contains(HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG)
                        .then(|| Vector3::new(s.xmag as f64, s.ymag as f64, s.zmag as f64)),
                });
                let sensors = Sensors {
                    imu,
                    lidar_range_m: pending.lidar_m.take(),
                    position: pending.fix.take(),
                    rc: pending.rc.take(),
                };
                if let Some(r) = sensors.lidar_range_m {
                    port.services.lidar_range_m = Some(r);
                }
                let now_us = s.time_usec;
                // The watchdog on the wall clock: a loop that stood still (SIGSTOP, a hung
                // thread) comes back disarmed and says so, as on the Pi.
                let wall = std::time::Instant::now();
                if let Some(gap) = last_tick_wall.map(|t| wall.duration_since(t).as_secs_f64()) {
                    if gap > SITL_WATCHDOG_S.max(core.params().get("LOOP_WDOG_T")) {
                        core.watchdog_kill(Some(gap));
                    }
                }
                last_tick_wall = Some(wall);
                let act = core.step(&sensors, now_us);
                write_msg(&mut writer, &actuator_message(&act, now_us), &mut seq)
                    .context("simulator link")?;
                port.service(&mut core, now_us);
            }
            _ => {}
        }
    }
}
