//! The simulator as one more HAL board (ArduPilot's SITL is an AP_HAL board too): a
//! lockstep ticker and IMU, receiver, range, position and motor sources over sim-bridge's
//! TCP socket, in PX4's simulator messages (HIL_SENSOR, HIL_GPS, HIL_RC_INPUTS_RAW and
//! DISTANCE_SENSOR in; HIL_ACTUATOR_CONTROLS out). `autopilot --hal sim` runs the same
//! [`FlightLoop`](super::FlightLoop) and [`run_loop`](super::control_loop::run_loop) on it
//! as `--hal pi` does on the Pi's drivers.
//!
//! Each HIL_SENSOR is one tick: the ticker blocks on the socket until it arrives, keeps
//! what came before it (range, receiver, GPS) for the sources, and hands the tick the
//! simulator's time. The sources share that state through one `Rc<RefCell<_>>`: they all
//! live on the control thread.

use super::gps_local::HomeSurvey;
use super::rt::{Ticker, Wake};
use super::{
    BatterySource, BusText, HalError, ImuSource, Motors, PositionSource, RangeSource, RcSource,
};
use crate::bringup::battery::BatterySample;
use crate::estimator::sources::GpsQuality;
use crate::types::{Actuators, ImuSample, PositionFix, RcInput};
use link_protocol::GeoOrigin;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader};
use nalgebra::Vector3;
use std::cell::RefCell;
use std::io::{BufRead, Write};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// The SITL's watchdog timeout, s: LOOP_WDOG_T (50 ms) is for the Pi's real-time loop; a
/// desktop without an RT kernel can pause either process for tens of ms under load.
pub const SITL_WATCHDOG_S: f64 = 0.5;

/// What the simulator said since the last tick, for the sources.
#[derive(Default)]
struct SimState {
    /// The simulator's time of the current tick, µs.
    now_us: u64,
    imu: Option<ImuSample>,
    lidar_m: Option<f64>,
    last_lidar_us: Option<u64>,
    rc: Option<RcInput>,
    last_rc_us: Option<u64>,
    fix: Option<PositionFix>,
    /// The simulated power monitor's last reading (BATTERY_STATUS over the socket).
    battery: Option<BatterySample>,
    /// The local frame's origin, and home: the mean of the first good fixes.
    origin: HomeSurvey,
    /// The simulator closed the socket (or it failed): the loop should stop.
    closed: Option<String>,
    /// Emulated-board faults (DEBUG `ind`, `hal::pi::emu::BoardFault` codes), bit per code.
    board_faults: u32,
}

type Shared = Rc<RefCell<SimState>>;

/// The board: made once from the connected socket, then split into the loop's parts.
pub struct SimBoard {
    pub ticker: SimTicker,
    pub imu: SimImu,
    pub rc: SimRc,
    pub lidar: SimRange,
    pub position: SimPosition,
    pub battery: SimBattery,
    pub motors: SimMotors,
    pub board_faults: SimBoardFaults,
}

impl SimBoard {
    /// `reader` reads the simulator socket, `writer` writes it. `rc_loss_s` and
    /// `lidar_loss_s` decide when the sources count as lost (RC_LOSS_T, LIDAR_LOSS_T).
    pub fn new<R: BufRead + 'static>(
        reader: R,
        writer: Box<dyn Write>,
        rc_loss_s: f64,
        lidar_loss_s: f64,
    ) -> Self {
        let shared: Shared = Rc::default();
        SimBoard {
            ticker: SimTicker {
                reader: MavlinkReader::new(Box::new(reader) as Box<dyn BufRead>),
                shared: shared.clone(),
                wake_wall: Instant::now(),
                last_sim_us: None,
                period_us: 1000,
                watchdog: Arc::new(AtomicBool::new(false)),
                stalled_ms: Arc::new(AtomicU64::new(0)),
            },
            imu: SimImu(shared.clone()),
            rc: SimRc {
                shared: shared.clone(),
                loss_us: (rc_loss_s * 1e6) as u64,
            },
            lidar: SimRange {
                shared: shared.clone(),
                loss_us: (lidar_loss_s * 1e6) as u64,
            },
            position: SimPosition(shared.clone()),
            battery: SimBattery(shared.clone()),
            board_faults: SimBoardFaults(shared.clone()),
            motors: SimMotors {
                writer,
                shared,
                frames: ActuatorFrames::default(),
            },
        }
    }
}

/// Blocks until the next HIL_SENSOR; its time is the tick's time.
pub struct SimTicker {
    reader: MavlinkReader<Box<dyn BufRead>>,
    shared: Shared,
    /// Wall time of the last wake-up: `now_us` adds the wall time since, so the loop's
    /// statistics measure real work, not simulated time.
    wake_wall: Instant,
    last_sim_us: Option<u64>,
    period_us: u64,
    watchdog: Arc<AtomicBool>,
    stalled_ms: Arc<AtomicU64>,
}

impl SimTicker {
    /// Set when a tick came more than [`SITL_WATCHDOG_S`] of wall time after the one
    /// before: the loop stood still (SIGSTOP, a hung thread). The flight loop latches it.
    pub fn watchdog_flag(&self) -> Arc<AtomicBool> {
        self.watchdog.clone()
    }

    /// How long the loop stood still when the watchdog fired, ms.
    pub fn stalled_ms(&self) -> Arc<AtomicU64> {
        self.stalled_ms.clone()
    }

    /// Why the simulator link ended, once it has.
    pub fn closed(&self) -> Option<String> {
        self.shared.borrow().closed.clone()
    }

    fn take(&mut self, msg: MavMessage) -> Option<u64> {
        let mut st = self.shared.borrow_mut();
        match msg {
            MavMessage::DISTANCE_SENSOR(d) => {
                st.lidar_m = Some(d.current_distance as f64 / 100.0);
                None
            }
            MavMessage::HIL_RC_INPUTS_RAW(r) => {
                st.rc = Some(RcInput {
                    channels_us: [
                        r.chan1_raw,
                        r.chan2_raw,
                        r.chan3_raw,
                        r.chan4_raw,
                        r.chan5_raw,
                        r.chan6_raw,
                        r.chan7_raw,
                        r.chan8_raw,
                    ],
                });
                None
            }
            // Home comes from the first good fixes (PX4's defaults: a 3D fix, 6 satellites,
            // eph within 3 m); later fixes go through the estimator's EKF2_GPS_CHECK.
            MavMessage::HIL_GPS(g)
                if st.origin.home().is_some()
                    || (g.fix_type >= 3 && g.satellites_visible >= 6 && g.eph <= 300) =>
            {
                let (lat, lon, alt) = (
                    g.lat as f64 * 1e-7,
                    g.lon as f64 * 1e-7,
                    g.alt as f64 * 1e-3,
                );
                let origin = st.origin.add(lat, lon, alt)?;
                // eph/epv are cm, u16::MAX when unknown.
                let acc_m = |v: u16| {
                    if v == u16::MAX {
                        f64::INFINITY
                    } else {
                        v as f64 * 0.01
                    }
                };
                st.fix = Some(PositionFix {
                    pos_ned_m: origin.to_ned(lat, lon, alt - origin.alt_m),
                    vel_ned_m_s: Vector3::new(g.vn as f64, g.ve as f64, g.vd as f64) * 0.01,
                    quality: Some(GpsQuality {
                        fix_type: g.fix_type,
                        satellites: g.satellites_visible,
                        eph_m: acc_m(g.eph),
                        epv_m: acc_m(g.epv),
                    }),
                });
                None
            }
            // The simulator's power monitor: voltage and current only, as an INA219 gives.
            MavMessage::BATTERY_STATUS(b) => {
                st.battery = crate::link::services::battery::from_sim_reading(&b);
                None
            }
            MavMessage::DEBUG(d) => {
                st.board_faults |= 1u32.checked_shl(u32::from(d.ind)).unwrap_or(0);
                None
            }
            MavMessage::HIL_SENSOR(s) => {
                let f = s.fields_updated;
                let imu_fields = HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XACC
                    | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XGYRO;
                st.imu = f.contains(imu_fields).then(|| ImuSample {
                    gyro_rad_s: Vector3::new(s.xgyro as f64, s.ygyro as f64, s.zgyro as f64),
                    accel_m_s2: Vector3::new(s.xacc as f64, s.yacc as f64, s.zacc as f64),
                    mag: f
                        .contains(HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG)
                        .then(|| Vector3::new(s.xmag as f64, s.ymag as f64, s.zmag as f64)),
                });
                st.now_us = s.time_usec;
                if st.lidar_m.is_some() {
                    st.last_lidar_us = Some(s.time_usec);
                }
                if st.rc.is_some() {
                    st.last_rc_us = Some(s.time_usec);
                }
                Some(s.time_usec)
            }
            _ => None,
        }
    }
}

impl Ticker for SimTicker {
    fn wait(&mut self) -> Wake {
        let now_us = loop {
            match self.reader.read_any_message::<MavMessage>() {
                Ok((_, msg)) => {
                    if let Some(t) = self.take(msg) {
                        break t;
                    }
                }
                Err(mavlink::error::MessageReadError::Io(e)) => {
                    let why = if e.kind() == std::io::ErrorKind::UnexpectedEof {
                        "simulator closed the connection".to_string()
                    } else {
                        format!("simulator link: {e}")
                    };
                    let mut st = self.shared.borrow_mut();
                    st.closed = Some(why);
                    // One last tick without sensors; the loop's stop check ends it.
                    st.imu = None;
                    break st.now_us;
                }
                // A frame that fails to parse is skipped; the next HIL_SENSOR carries on.
                Err(_) => continue,
            }
        };
        let wall = Instant::now();
        let gap_s = wall.duration_since(self.wake_wall).as_secs_f64();
        if self.last_sim_us.is_some() && gap_s > SITL_WATCHDOG_S {
            self.stalled_ms
                .store((gap_s * 1e3) as u64, Ordering::Release);
            self.watchdog.store(true, Ordering::Release);
        }
        if let Some(prev) = self.last_sim_us {
            if now_us > prev {
                self.period_us = now_us - prev;
            }
        }
        self.last_sim_us = Some(now_us);
        self.wake_wall = wall;
        Wake {
            now_us,
            late_us: 0,
            skipped: 0,
        }
    }

    fn now_us(&self) -> u64 {
        self.shared.borrow().now_us + self.wake_wall.elapsed().as_micros() as u64
    }

    fn period_us(&self) -> u64 {
        self.period_us
    }
}

/// The IMU fields of the tick's HIL_SENSOR, already in the body frame.
pub struct SimImu(Shared);

impl ImuSource for SimImu {
    fn sample(&mut self, _with_mag: bool) -> Result<ImuSample, HalError> {
        // The simulator sends the magnetometer at its own rate, flagged in HIL_SENSOR.
        self.0
            .borrow_mut()
            .imu
            .take()
            .ok_or_else(|| HalError::Data("HIL_SENSOR without accelerometer and gyro".into()))
    }
}

/// HIL_RC_INPUTS_RAW, channels 1-5.
pub struct SimRc {
    shared: Shared,
    loss_us: u64,
}

impl RcSource for SimRc {
    fn sample(&mut self, _now_us: u64) -> Option<RcInput> {
        self.shared.borrow_mut().rc.take()
    }

    fn lost_mask(&self, now_us: u64) -> u8 {
        let st = self.shared.borrow();
        match st.last_rc_us {
            Some(t) if now_us.saturating_sub(t) <= self.loss_us => 0,
            _ => 0x1F,
        }
    }
}

/// DISTANCE_SENSOR, cm on the wire.
pub struct SimRange {
    shared: Shared,
    loss_us: u64,
}

impl RangeSource for SimRange {
    fn range_m(&mut self, _now_us: u64) -> Option<f64> {
        self.shared.borrow_mut().lidar_m.take()
    }

    fn lost(&self, now_us: u64) -> bool {
        let st = self.shared.borrow();
        st.last_lidar_us
            .is_none_or(|t| now_us.saturating_sub(t) > self.loss_us)
    }
}

/// HIL_GPS, in the local frame of the first good fix.
pub struct SimPosition(Shared);

impl PositionSource for SimPosition {
    fn fix(&mut self, _now_us: u64) -> Option<PositionFix> {
        self.0.borrow_mut().fix.take()
    }

    fn origin(&self) -> Option<GeoOrigin> {
        self.0.borrow().origin.home()
    }

    fn surveying(&self) -> bool {
        self.0.borrow().origin.surveying()
    }
}

/// BATTERY_STATUS from the simulator's pack model.
pub struct SimBattery(Shared);

impl BatterySource for SimBattery {
    fn reading(&mut self, _now_us: u64) -> Option<BatterySample> {
        self.0.borrow_mut().battery.take()
    }
}

/// The emulated board's faults the simulator asked for (the `pi` board in SITL).
pub struct SimBoardFaults(Shared);

impl SimBoardFaults {
    /// The fault codes received since the last call, bit `code` set for each.
    pub fn take(&mut self) -> u32 {
        std::mem::take(&mut self.0.borrow_mut().board_faults)
    }
}

/// HIL_ACTUATOR_CONTROLS: each pulse as 0..1 of the 1-2 ms range.
pub struct SimMotors {
    writer: Box<dyn Write>,
    shared: Shared,
    frames: ActuatorFrames,
}

/// The step's answer as one MAVLink 2 frame from (1, 1), in a buffer reused for every
/// frame: nothing allocates in the tick.
pub struct ActuatorFrames {
    seq: u8,
    frame: Vec<u8>,
}

impl Default for ActuatorFrames {
    fn default() -> Self {
        ActuatorFrames {
            seq: 0,
            frame: Vec::with_capacity(128),
        }
    }
}

impl ActuatorFrames {
    /// The pulses as [`actuator_message`], encoded.
    pub fn encode(&mut self, pw_us: [f64; 4], time_usec: u64) -> std::io::Result<&[u8]> {
        let msg = actuator_message(pw_us, time_usec);
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        self.frame.clear();
        mavlink::write_v2_msg(&mut self.frame, header, &msg)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        Ok(&self.frame)
    }
}

impl SimMotors {
    fn send(&mut self, pw_us: [f64; 4]) -> std::io::Result<()> {
        let time_usec = self.shared.borrow().now_us;
        let frame = self.frames.encode(pw_us, time_usec)?;
        self.writer.write_all(frame)
    }
}

/// The pulses as HIL_ACTUATOR_CONTROLS; any pulse above the off pulse flags armed.
pub fn actuator_message(pw_us: [f64; 4], time_usec: u64) -> MavMessage {
    let mut controls = [0f32; 16];
    let mut armed = false;
    for (c, pw) in controls.iter_mut().zip(pw_us) {
        let pw = super::esc_clamp_us(pw);
        armed |= pw > Actuators::OFF_US;
        *c = ((pw - 1000.0) / 1000.0) as f32;
    }
    let mode = if armed {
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

impl Motors for SimMotors {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.send(pw_us).map_err(|e| HalError::Bus {
            device: "simulator ESCs",
            bus: "sim-bridge lockstep".into(),
            op: "HIL_ACTUATOR_CONTROLS".into(),
            error: BusText(e.to_string()),
        })
    }

    fn off(&mut self) {
        let _ = self.send([Actuators::OFF_US; 4]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulses_map_to_controls_and_the_off_pulse_is_disarmed() {
        let MavMessage::HIL_ACTUATOR_CONTROLS(a) =
            actuator_message([1500.0, 2000.0, 1000.0, f64::NAN], 7)
        else {
            panic!()
        };
        assert_eq!(&a.controls[..4], &[0.5, 1.0, 0.0, 0.0]);
        assert!(a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        let MavMessage::HIL_ACTUATOR_CONTROLS(a) = actuator_message([Actuators::OFF_US; 4], 7)
        else {
            panic!()
        };
        assert!(!a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }
}
