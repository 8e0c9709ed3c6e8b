//! The `pi` board in SITL (`sim-bridge --board pi`): the Pi backend's drivers, motor
//! board, pulse decoders, watchdog, failsafe and loop on the emulated board ([`super::emu`]),
//! in lockstep with sim-bridge on the same stream as the `sim` board.
//!
//! Each HIL_SENSOR is one tick, as on the `sim` board, but its numbers go into the chips'
//! registers and the PWM lines' edges, and the drivers read them from there; the answer
//! is what the PCA9685's registers (and its OE line) put out on the motor channels.
//! Start-up delays are lockstep steps, so the reset and wake timing runs in simulated
//! time and the flight stays deterministic. Not emulated: the IMU on SPI, the PMW3901 and
//! the GPS's UBX stream (HIL_GPS feeds the position as on the `sim` board).

use super::emu::edges::PwmLine;
use super::emu::{self, Addresses, BoardFault, Chips, EmuI2c, EmuPin, SharedChips};
use super::pca_board::PcaBoard;
use super::watch::{BusLog, FrozenGuard, WatchedI2c};
use crate::flight::FlightCore;
use crate::hal::bus::I2cImuBus;
use crate::hal::control_loop::{run_loop, LinkPort, LoopConfig, LoopStatus};
use crate::hal::ina219::{Ina219, Ina219Config};
use crate::hal::mpu9250::{Mpu9250, Mpu9250Config};
use crate::hal::pca9685::{Pca9685Config, Pca9685Motors};
use crate::hal::pinmap::{ImuBusKind, MotorWiring, PinMap};
use crate::hal::pulse::{feed, SharedLidar, SharedPulse, SharedRc, LIDAR_US_PER_M};
use crate::hal::rt::{Ticker, Wake};
use crate::hal::sim::{
    ActuatorFrames, SimBattery, SimBoard, SimBoardFaults, SimImu, SimRange, SimRc, SimTicker,
    SITL_WATCHDOG_S,
};
use crate::hal::{
    BatterySource, FlightLoop, HalError, Health, ImuSource, LoopStats, MotorGuard, Mounting,
    RangeSource, RcSource, SharedMotors, Watchdog,
};
use crate::link::port::MavlinkPort;
use crate::types::{Actuators, ImuSample};
use anyhow::{bail, Result};
use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::ErrorKind;
use std::cell::Cell;
use std::io::Write;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// HIL_SENSOR's magnetometer is in gauss; the AK8963 and its driver work in µT.
pub const UT_PER_GAUSS: f64 = 100.0;
/// Least low time between two pulses on a receiver channel, µs.
const RC_GAP_US: u64 = 1000;
/// Least low time between two LIDAR-Lite range pulses, µs.
const LIDAR_GAP_US: u64 = 1000;
/// The emulated LIDAR-Lite's height above the skids, m: the simulator's range is from the
/// skids (0 at rest, a pulse the Pi's decoder refuses as noise); SENS_LIDAR_OFF takes it
/// off again (sim-bridge `--board pi` sets it in a new parameter file).
pub const LIDAR_MOUNT_M: f64 = 0.05;
/// The I²C bus the pin map names, for the drivers' error messages.
const BUS_NAME: &str = "I2C bus";

/// The lockstep ticker of the `pi` board: answers the previous step with the PCA9685's
/// outputs, waits for the next HIL_SENSOR and puts its numbers into the chips and lines.
pub struct PiTicker {
    sim: SimTicker,
    imu: SimImu,
    rc: SimRc,
    lidar: SimRange,
    battery: SimBattery,
    faults: SimBoardFaults,
    writer: Box<dyn Write>,
    frames: ActuatorFrames,
    chips: SharedChips,
    oe: EmuPin,
    channels: [u8; 4],
    rc_pulses: [SharedPulse; 5],
    rc_lines: [PwmLine; 5],
    lidar_pulse: SharedPulse,
    lidar_line: PwmLine,
    lidar_silent: bool,
    mounting: Mounting,
    answer_due: bool,
    now_us: u64,
    /// Start-up delay not yet spent as a whole step, ns.
    pending_ns: u64,
    closed: Rc<Cell<bool>>,
}

impl PiTicker {
    /// Sends the ESC pulses the board puts out now, if the step is unanswered.
    fn answer(&mut self) {
        if !std::mem::take(&mut self.answer_due) {
            return;
        }
        let pw = {
            let c = self.chips.lock().unwrap_or_else(|p| p.into_inner());
            emu::esc_pulses_us(&c, self.channels, &self.oe)
        }
        .map(|p| p.unwrap_or(Actuators::OFF_US));
        let sent = match self.frames.encode(pw, self.now_us) {
            Ok(frame) => self.writer.write_all(frame),
            Err(e) => Err(e),
        };
        if sent.is_err() {
            self.closed.set(true);
        }
    }

    /// The step's physics into the chips and the PWM lines.
    fn feed(&mut self, now_us: u64) {
        let codes = self.faults.take();
        let mut c = self.chips.lock().unwrap_or_else(|p| p.into_inner());
        c.now_ns = c.now_ns.max(now_us * 1000);
        for f in BoardFault::ALL {
            if codes & (1 << f.code()) != 0 {
                crate::say!("autopilot: emulated board: {f:?}");
                c.apply(f);
                self.lidar_silent |= f == BoardFault::LidarSilent;
            }
        }
        let m = self.mounting;
        if let Ok(s) = self.imu.sample(false) {
            c.mpu.set_motion(
                m.body_to_sensor(&s.accel_m_s2),
                m.body_to_sensor(&s.gyro_rad_s),
            );
            if let Some(b) = s.mag {
                c.mpu.ak.set_field(m.body_to_sensor(&b) * UT_PER_GAUSS);
            }
        }
        if let (Some(b), Some(ina)) = (self.battery.reading(now_us), c.ina.as_mut()) {
            ina.bus_v = b.voltage_v;
            ina.current_a = b.current_a;
        }
        drop(c);
        if let Some(rc) = self.rc.sample(now_us) {
            for (i, (line, pulse)) in self.rc_lines.iter_mut().zip(&self.rc_pulses).enumerate() {
                let w = f64::from(rc.channels_us[i]);
                if let Some((rise, fall)) = line.pulse(now_us, w) {
                    feed(pulse, true, rise, false);
                    feed(pulse, false, fall, false);
                }
            }
        }
        if let Some(r) = self.lidar.range_m(now_us) {
            if !self.lidar_silent {
                if let Some((rise, fall)) = self
                    .lidar_line
                    .pulse(now_us, (r + LIDAR_MOUNT_M) * LIDAR_US_PER_M)
                {
                    feed(&self.lidar_pulse, true, rise, false);
                    feed(&self.lidar_pulse, false, fall, false);
                }
            }
        }
    }

    /// Answers the last step, if unanswered (the loop has ended).
    pub fn finish(&mut self) {
        self.answer();
    }
}

impl Ticker for PiTicker {
    fn wait(&mut self) -> Wake {
        self.answer();
        let w = self.sim.wait();
        self.closed
            .set(self.closed.get() || self.sim.closed().is_some());
        self.now_us = w.now_us;
        self.feed(w.now_us);
        self.answer_due = true;
        w
    }
    fn now_us(&self) -> u64 {
        self.sim.now_us()
    }
    fn period_us(&self) -> u64 {
        self.sim.period_us()
    }
}

/// A start-up delay spent as lockstep steps (answered with what the board puts out), so
/// the chips' reset and wake times pass in simulated time.
pub struct LockstepDelay<'a>(pub &'a mut PiTicker);

impl DelayNs for LockstepDelay<'_> {
    fn delay_ns(&mut self, ns: u32) {
        let t = &mut *self.0;
        t.chips.lock().unwrap_or_else(|p| p.into_inner()).now_ns += u64::from(ns);
        t.pending_ns += u64::from(ns);
        let step_ns = t.sim.period_us().max(1) * 1000;
        while t.pending_ns >= step_ns && !t.closed.get() {
            t.pending_ns -= step_ns;
            t.wait();
        }
    }
}

/// The parts whose failures are named to the ground station, and what was said.
pub struct PartWatch {
    log: BusLog,
    addresses: Addresses,
    lidar_pin: u8,
    frozen: Arc<AtomicBool>,
    oe: EmuPin,
    /// Bit per [`Part`] already announced.
    said: u8,
    lidar_seen: bool,
}

/// A part that can fail on the board.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    ImuBus,
    ImuStuck,
    PwmBus,
    PwmOffThroughOe,
    Lidar,
    PowerBus,
}

const PARTS: [Part; 6] = [
    Part::ImuBus,
    Part::ImuStuck,
    Part::PwmBus,
    Part::PwmOffThroughOe,
    Part::Lidar,
    Part::PowerBus,
];

/// An I²C failure as the ground station reads it.
pub fn i2c_kind_text(kind: ErrorKind) -> &'static str {
    match kind {
        ErrorKind::NoAcknowledge(_) => "I2C NACK",
        ErrorKind::ArbitrationLoss => "I2C arbitration lost",
        ErrorKind::Bus => "I2C bus error",
        ErrorKind::Overrun => "I2C overrun",
        _ => "I2C error",
    }
}

impl PartWatch {
    /// The next failure not yet announced, as its STATUSTEXT.
    pub fn next_text(&mut self, health: Health) -> Option<String> {
        self.lidar_seen |= !health.has(Health::LIDAR_LOST);
        let a = self.addresses;
        for (i, part) in PARTS.iter().enumerate() {
            if self.said & (1 << i) != 0 {
                continue;
            }
            let text = match part {
                Part::ImuBus => self
                    .log
                    .failed(a.mpu)
                    .map(|k| format!("IMU MPU-9250 at {:#04x}: {}", a.mpu, i2c_kind_text(k))),
                Part::ImuStuck => self
                    .frozen
                    .load(Ordering::Acquire)
                    .then(|| format!("IMU MPU-9250 at {:#04x}: data stuck", a.mpu)),
                Part::PwmBus => self
                    .log
                    .failed(a.pca)
                    .map(|k| format!("PCA9685 at {:#04x}: {}", a.pca, i2c_kind_text(k))),
                Part::PwmOffThroughOe => (self.oe.is_high() && self.log.failed(a.pca).is_some())
                    .then(|| "PCA9685: no ACK, outputs off through OE".to_string()),
                Part::Lidar => (self.lidar_seen && health.has(Health::LIDAR_LOST))
                    .then(|| format!("LIDAR-Lite on GPIO {}: no PWM edges", self.lidar_pin)),
                Part::PowerBus => a.ina.and_then(|ina| {
                    self.log.failed(ina).map(|k| {
                        format!(
                            "INA219 at {ina:#04x}: {}, battery unmeasured",
                            i2c_kind_text(k)
                        )
                    })
                }),
            };
            if text.is_some() {
                self.said |= 1 << i;
                return text;
            }
        }
        None
    }
}

/// The ground link with the parts' failures named before each pass.
struct NamingLink<'a> {
    port: &'a mut MavlinkPort,
    watch: PartWatch,
}

impl NamingLink<'_> {
    fn announce(&mut self, health: Health) {
        while let Some(text) = self.watch.next_text(health) {
            crate::say!("autopilot: {text}");
            self.port.warn(&text);
        }
    }
}

impl LinkPort for NamingLink<'_> {
    fn before_step(&mut self, core: &mut FlightCore, now_us: u64) {
        self.port.before_step(core, now_us);
    }
    fn after_step(&mut self, core: &mut FlightCore, status: &LoopStatus<'_>, now_us: u64) {
        self.announce(status.health);
        self.port.after_step(core, status, now_us);
    }
}

/// The driver's µT back to HIL_SENSOR's gauss, the unit the SITL's magnetometer
/// calibration was made in.
struct GaussMag<I>(I);

impl<I: ImuSource> ImuSource for GaussMag<I> {
    fn sample(&mut self, with_mag: bool) -> Result<ImuSample, HalError> {
        let mut s = self.0.sample(with_mag)?;
        s.mag = s.mag.map(|m| m / UT_PER_GAUSS);
        Ok(s)
    }
    fn mag_errors(&self) -> u32 {
        self.0.mag_errors()
    }
}

/// What the emulated board is wired as, from the pin map.
fn wiring(pins: &PinMap) -> Result<(Addresses, [u8; 4], u8)> {
    if pins.imu.bus != ImuBusKind::I2c {
        bail!("the pi board in SITL emulates the MPU-9250 on I2C only; the pin map puts it on SPI");
    }
    let MotorWiring::Pca9685 {
        address, channels, ..
    } = &pins.motors
    else {
        bail!("the pi board in SITL emulates a PCA9685 motor board; the pin map has software PWM");
    };
    Ok((
        Addresses {
            mpu: pins.imu.address,
            pca: *address,
            ina: pins.battery.as_ref().map(|b| b.address),
        },
        *channels,
        pins.imu.i2c_bus,
    ))
}

/// Flies the Pi's stack on the emulated board until the simulator closes the stream.
pub fn fly(
    board: SimBoard,
    writer: Box<dyn Write>,
    mut core: FlightCore,
    port: &mut MavlinkPort,
    log: crate::log::LogSetup,
    pins: &PinMap,
) -> Result<()> {
    let (addresses, channels, i2c_bus) = wiring(pins)?;
    let params = core.params().clone();
    let mounting = Mounting::from_params(&params)?;
    let shunt = pins.battery.as_ref().map_or(0.0005, |b| b.shunt_ohm);
    let chips: SharedChips = Arc::new(Mutex::new(Chips::new(addresses, shunt)));
    let bus_log = BusLog::default();
    let i2c = || WatchedI2c::new(EmuI2c::new(chips.clone()), bus_log.clone());
    let bus_name = format!("{BUS_NAME} {i2c_bus}");
    let oe = EmuPin::default();
    let rc = SharedRc::new(params.get(params::Param::RC_LOSS_T));
    let lidar = SharedLidar::new(params.get(params::Param::LIDAR_LOSS_T))
        .with_offset(params.get(params::Param::SENS_LIDAR_OFF));
    let closed = Rc::new(Cell::new(false));
    let SimBoard {
        ticker: sim,
        imu: sim_imu,
        rc: sim_rc,
        lidar: sim_lidar,
        position,
        battery: sim_battery,
        board_faults,
        motors: _,
    } = board;
    let mut ticker = PiTicker {
        sim,
        imu: sim_imu,
        rc: sim_rc,
        lidar: sim_lidar,
        battery: sim_battery,
        faults: board_faults,
        writer,
        frames: ActuatorFrames::default(),
        chips: chips.clone(),
        oe: oe.clone(),
        channels,
        rc_pulses: std::array::from_fn(|i| rc.channel(i)),
        rc_lines: [PwmLine::new(RC_GAP_US); 5],
        lidar_pulse: lidar.pulse(),
        lidar_line: PwmLine::new(LIDAR_GAP_US),
        lidar_silent: false,
        mounting,
        answer_due: false,
        now_us: 0,
        pending_ns: 0,
        closed: closed.clone(),
    };
    // The first step: the chips hold the vehicle at rest before anything reads them.
    ticker.wait();

    // As on the Pi: motors first, so the ESCs see the off pulse before anything can fail.
    let pca_cfg = Pca9685Config {
        address: addresses.pca,
        channels,
        oscillator_hz: params.get(params::Param::PI_PCA_OSC_HZ),
        frame_hz: core.vehicle().motor.esc_rate_hz,
    };
    let pca = Pca9685Motors::start(
        i2c(),
        bus_name.clone(),
        pca_cfg,
        &mut LockstepDelay(&mut ticker),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let motors = SharedMotors::new(PcaBoard {
        pca,
        oe: Some(oe.clone()),
    });
    let guard = MotorGuard::new(motors.clone());
    crate::hal::failsafe::install_panic_hook(motors.clone());

    let imu_cfg = Mpu9250Config::from_params(&params, &mounting);
    let mpu = Mpu9250::start(
        I2cImuBus::new(i2c(), bus_name.clone(), addresses.mpu),
        &imu_cfg,
        &mut LockstepDelay(&mut ticker),
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let imu = FrozenGuard::new(GaussMag(mpu), "MPU-9250");
    let frozen = imu.frozen_flag();
    let battery: Option<Box<dyn BatterySource>> = match &pins.battery {
        Some(b) => {
            let cfg = Ina219Config {
                address: b.address,
                shunt_ohm: b.shunt_ohm,
                ..Ina219Config::default()
            };
            let ina =
                Ina219::start(i2c(), bus_name.clone(), cfg).map_err(|e| anyhow::anyhow!("{e}"))?;
            Some(Box::new(ina))
        }
        None => None,
    };
    crate::say!(
        "autopilot: pi board (emulated): MPU-9250 at {:#04x}, PCA9685 at {:#04x}{} on {bus_name}, receiver and LIDAR as GPIO edges",
        addresses.mpu,
        addresses.pca,
        addresses.ina.map(|a| format!(", INA219 at {a:#04x}")).unwrap_or_default()
    );

    let loop_cfg = LoopConfig {
        rate_hz: 1e6 / ticker.period_us().max(1) as f64,
        motor_fail_s: params.get(params::Param::LOOP_WDOG_T),
        ..LoopConfig::default()
    };
    core.set_calibration_required(true);
    let mut fl = FlightLoop::new(core, imu, rc, lidar, motors.clone(), mounting, loop_cfg);
    fl.set_position_source(Box::new(position));
    if let Some(b) = battery {
        fl.set_battery_source(b);
    }
    let watchdog = Watchdog::spawn(
        fl.heartbeat(),
        Duration::from_secs_f64(SITL_WATCHDOG_S),
        motors.clone(),
    );
    fl.set_watchdog_flag(watchdog.tripped_flag());
    let logger = crate::log::FlightLogger::start(log, fl.core());
    fl.set_logger(logger);
    let mut link = NamingLink {
        port,
        watch: PartWatch {
            log: bus_log,
            addresses,
            lidar_pin: pins.lidar.pin,
            frozen,
            oe,
            said: 0,
            lidar_seen: false,
        },
    };
    let mut stats = LoopStats::new(ticker.period_us() as u32);
    let result = run_loop(&mut fl, &mut link, &mut ticker, &mut stats, &|| {
        closed.get()
    });
    drop(watchdog);
    // What the end of the loop did (OE) reaches the ESCs and the ground station.
    ticker.finish();
    let health = fl.health();
    link.announce(health);
    let now = ticker.now_us();
    link.port.service(fl.core_mut(), now);
    fl.finish_log();
    drop(guard);
    let mut text = [0u8; 50];
    crate::say!("autopilot: {}", stats.status_text(&mut text));
    if let Err(e) = result {
        // Let the link's task send the last STATUSTEXTs before the process ends.
        std::thread::sleep(Duration::from_millis(200));
        bail!("{e}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal::i2c::NoAcknowledgeSource;

    fn watch() -> PartWatch {
        PartWatch {
            log: BusLog::default(),
            addresses: Addresses {
                mpu: 0x68,
                pca: 0x40,
                ina: Some(0x41),
            },
            lidar_pin: 7,
            frozen: Arc::new(AtomicBool::new(false)),
            oe: EmuPin::default(),
            said: 0,
            lidar_seen: false,
        }
    }

    #[test]
    fn each_failure_is_named_once_by_its_part() {
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let mut w = watch();
        let ok = Health::default();
        let mut lost = Health::default();
        lost.set(Health::LIDAR_LOST);
        // Every text due now, in order; then nothing more (each is said once).
        let said = |w: &mut PartWatch, h: Health| -> Vec<String> {
            std::iter::from_fn(|| w.next_text(h)).collect()
        };
        // A LIDAR that never answered is pre-arm's business, not a failure to announce.
        assert!(said(&mut w, lost).is_empty() && said(&mut w, ok).is_empty());
        w.log.record(0x68, nack);
        w.log.record(0x41, ErrorKind::Other);
        assert_eq!(
            said(&mut w, ok),
            [
                "IMU MPU-9250 at 0x68: I2C NACK",
                "INA219 at 0x41: I2C error, battery unmeasured"
            ]
        );
        w.frozen.store(true, Ordering::Release);
        assert_eq!(said(&mut w, ok), ["IMU MPU-9250 at 0x68: data stuck"]);
        assert_eq!(said(&mut w, lost), ["LIDAR-Lite on GPIO 7: no PWM edges"]);
        w.log.record(0x40, nack);
        // OE still low: only the NACK.
        assert_eq!(said(&mut w, ok), ["PCA9685 at 0x40: I2C NACK"]);
        let mut oe = w.oe.clone();
        embedded_hal::digital::OutputPin::set_high(&mut oe).unwrap();
        assert_eq!(
            said(&mut w, ok),
            ["PCA9685: no ACK, outputs off through OE"]
        );
    }
}
