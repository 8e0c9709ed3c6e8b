//! The flight loop on real hardware: read the sources into `Sensors`, run
//! `FlightCore::step`, write the motors; and the timed loop around it. Generic over the
//! hardware traits, so the whole path (driver → safety → motors) runs in tests without a
//! Pi.

use super::flow::{FlowSample, FlowSource, NoFlow};
use super::loop_stats::LoopStats;
use super::rt::Ticker;
use super::{
    BatterySource, HalError, Health, ImuSource, Motors, Mounting, NoBattery, NoPosition,
    PositionSource, RangeSource, RcSource,
};
use crate::flight::{Command, FlightCore};
use crate::log::{FlightLogger, TickInput};
use crate::types::{Actuators, Sensors};
use link_protocol::GeoOrigin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// The ground link's side of the loop. Both calls run on the control thread every tick
/// and must not block (use `try_recv`/`try_send` towards the MAVLink tasks).
pub trait LinkPort {
    /// Before the step: apply commands and parameter writes.
    fn before_step(&mut self, _core: &mut FlightCore, _now_us: u64) {}
    /// After the step: telemetry, events (`core.drain_events()`), STATUSTEXT.
    fn after_step(&mut self, _core: &mut FlightCore, _status: &LoopStatus<'_>, _now_us: u64) {}
}

/// No ground link: the vehicle cannot be armed (arming is a command).
pub struct NoLink;

impl LinkPort for NoLink {}

/// What the loop knows about itself, for the link.
pub struct LoopStatus<'a> {
    /// Tick-time statistics up to the previous tick.
    pub stats: &'a LoopStats,
    pub health: Health,
    /// What the step asked for this tick.
    pub actuators: Actuators,
    /// The pulses actually written, µs.
    pub motor_pw_us: [f64; 4],
    /// The range finder's last reading, m (DISTANCE_SENSOR on every target).
    pub lidar_range_m: Option<f64>,
    /// The position source's geodetic origin (home), once known.
    pub origin: Option<GeoOrigin>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopConfig {
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// How often to read the magnetometer, Hz; it updates at 100 Hz, so twice that
    /// catches every sample within 5 ms.
    pub mag_rate_hz: f64,
    /// Motor writes failing for this long end the loop, s (LOOP_WDOG_T).
    pub motor_fail_s: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rate_hz: 400.0,
            mag_rate_hz: 200.0,
            motor_fail_s: 0.05,
        }
    }
}

pub struct FlightLoop<I, R, L, M> {
    core: FlightCore,
    imu: I,
    rc: R,
    lidar: L,
    motors: M,
    mounting: Mounting,
    mag_every: u64,
    motor_fail_us: u64,
    tick: u64,
    health: Health,
    heartbeat: Arc<AtomicU64>,
    watchdog: Arc<AtomicBool>,
    /// How long the loop stood still when the watchdog fired, ms (0: not known).
    stalled_ms: Arc<AtomicU64>,
    motor_fail_since_us: Option<u64>,
    last_pw_us: [f64; 4],
    position: Box<dyn PositionSource>,
    battery: Box<dyn BatterySource>,
    /// The optical flow sensor; each new window goes to the horizontal estimator, and the
    /// newest is kept for telemetry and tests.
    flow: Box<dyn FlowSource>,
    last_flow: Option<FlowSample>,
    last_range_m: Option<f64>,
    /// The flight log's tap (crate::log): records every tick after the step.
    log: Option<FlightLogger>,
}

impl<I: ImuSource, R: RcSource, L: RangeSource, M: Motors> FlightLoop<I, R, L, M> {
    pub fn new(
        core: FlightCore,
        imu: I,
        rc: R,
        lidar: L,
        motors: M,
        mounting: Mounting,
        cfg: LoopConfig,
    ) -> Self {
        FlightLoop {
            core,
            imu,
            rc,
            lidar,
            motors,
            mounting,
            mag_every: (cfg.rate_hz / cfg.mag_rate_hz).floor().max(1.0) as u64,
            motor_fail_us: (cfg.motor_fail_s * 1e6) as u64,
            tick: 0,
            health: Health::default(),
            heartbeat: Arc::new(AtomicU64::new(0)),
            watchdog: Arc::new(AtomicBool::new(false)),
            stalled_ms: Arc::new(AtomicU64::new(0)),
            motor_fail_since_us: None,
            last_pw_us: [Actuators::OFF_US; 4],
            position: Box::new(NoPosition),
            battery: Box::new(NoBattery),
            flow: Box::new(NoFlow),
            last_flow: None,
            last_range_m: None,
            log: None,
        }
    }

    /// The flight logger (started once; its writer thread runs beside the loop).
    pub fn set_logger(&mut self, logger: FlightLogger) {
        self.log = Some(logger);
    }

    pub fn logger_mut(&mut self) -> Option<&mut FlightLogger> {
        self.log.as_mut()
    }

    /// Ends the log and waits until its writer has put every byte on disk.
    pub fn finish_log(&mut self) {
        self.log = None;
    }

    /// A position source (boxed once at start-up; nothing allocates per tick).
    pub fn set_position_source(&mut self, source: Box<dyn PositionSource>) {
        self.position = source;
    }

    /// An optical flow sensor (boxed once at start-up).
    pub fn set_flow_source(&mut self, source: Box<dyn FlowSource>) {
        self.flow = source;
    }

    /// The newest optical flow window, if any has arrived.
    pub fn last_flow(&self) -> Option<FlowSample> {
        self.last_flow
    }

    /// A power monitor (boxed once at start-up).
    pub fn set_battery_source(&mut self, source: Box<dyn BatterySource>) {
        self.battery = source;
    }

    /// Where a watchdog that knows it records how long the loop stood still, ms.
    pub fn set_stall_duration(&mut self, stalled_ms: Arc<AtomicU64>) {
        self.stalled_ms = stalled_ms;
    }

    /// The counter the watchdog watches: +1 per tick.
    pub fn heartbeat(&self) -> Arc<AtomicU64> {
        self.heartbeat.clone()
    }

    /// The watchdog's latch: once set the loop kills the core and writes only off pulses.
    pub fn set_watchdog_flag(&mut self, flag: Arc<AtomicBool>) {
        self.watchdog = flag;
    }

    pub fn core(&self) -> &FlightCore {
        &self.core
    }

    pub fn core_mut(&mut self) -> &mut FlightCore {
        &mut self.core
    }

    pub fn motors_mut(&mut self) -> &mut M {
        &mut self.motors
    }

    pub fn health(&self) -> Health {
        self.health
    }

    pub fn health_mut(&mut self) -> &mut Health {
        &mut self.health
    }

    /// The pulses last written, µs.
    pub fn motor_pw_us(&self) -> [f64; 4] {
        self.last_pw_us
    }

    /// One tick at `now_us`: sense → `FlightCore::step` (which kills on stale sources) →
    /// motors. A failed IMU read is a tick without a sample; only motor writes failing for
    /// longer than `motor_fail_s` end the loop with an error.
    pub fn tick(&mut self, now_us: u64) -> Result<Actuators, HalError> {
        // Every mag_every-th tick, starting with the first.
        let with_mag = self.tick.checked_rem(self.mag_every) == Some(0);
        let imu = match self.imu.sample(with_mag) {
            Ok(s) => Some(self.mounting.apply(&s)),
            Err(_) => {
                self.health.set(Health::IMU_BUS);
                self.health.imu_errors += 1;
                None
            }
        };
        let mag_errors = self.imu.mag_errors();
        if mag_errors > self.health.mag_errors {
            self.health.set(Health::MAG);
            self.health.mag_errors = mag_errors;
        }
        let rc = self.rc.sample(now_us);
        let lidar_range_m = self.lidar.range_m(now_us);
        if lidar_range_m.is_some() {
            self.last_range_m = lidar_range_m;
        }
        let position = self.position.fix(now_us);
        self.core.set_home_survey(self.position.surveying());
        if let Some(f) = self.flow.sample(now_us) {
            self.last_flow = Some(f);
            self.core.flow_sample(flow_for_estimator(&f), now_us);
        }
        if let Some(b) = self.battery.reading(now_us) {
            self.core.battery_sample(&b, now_us);
        }
        // These two follow the present state; the error flags latch.
        self.health.flags &= !(Health::RC_LOST | Health::LIDAR_LOST);
        if self.rc.lost_mask(now_us) != 0 {
            self.health.set(Health::RC_LOST);
        }
        if self.lidar.lost(now_us) {
            self.health.set(Health::LIDAR_LOST);
        }
        let tripped = self.watchdog.load(Ordering::Acquire);
        if tripped {
            self.health.set(Health::WATCHDOG);
            if self.core.telemetry().armed {
                let ms = self.stalled_ms.load(Ordering::Acquire);
                self.core
                    .watchdog_kill((ms > 0).then_some(ms as f64 * 1e-3));
            }
        }

        let sensors = Sensors {
            imu,
            lidar_range_m,
            position,
            rc,
        };
        // The estimate before the step: the log's innovations compare measurements with it.
        let prior = self.log.as_ref().map(|_| *self.core.telemetry());
        let act = self.core.step(&sensors, now_us);

        let pw = if act.armed && !tripped {
            act.motor_pw_us
        } else {
            [Actuators::OFF_US; 4]
        };
        match self.motors.write_us(pw) {
            Ok(()) => {
                self.motor_fail_since_us = None;
                self.last_pw_us = pw;
            }
            Err(e) => {
                self.health.set(Health::MOTOR_OUTPUT);
                self.health.motor_errors += 1;
                let since = *self.motor_fail_since_us.get_or_insert(now_us);
                if now_us.saturating_sub(since) >= self.motor_fail_us {
                    let _ = self.core.command(Command::Kill, now_us);
                    self.motors.off();
                    return Err(e);
                }
            }
        }
        if let (Some(log), Some(prior)) = (&mut self.log, &prior) {
            log.record(
                &self.core,
                &TickInput {
                    now_us,
                    sensors: &sensors,
                    prior,
                    motor_pw_us: self.last_pw_us,
                    health: self.health,
                },
            );
        }
        self.tick += 1;
        self.heartbeat.fetch_add(1, Ordering::Release);
        Ok(act)
    }
}

/// Ticks until `stop()` says so or the motors fail, then writes the off pulse. Records
/// every tick's time (wake-up to the end of the link's work) in `stats`.
pub fn run_loop<I, R, L, M, K, T>(
    fl: &mut FlightLoop<I, R, L, M>,
    link: &mut K,
    ticker: &mut T,
    stats: &mut LoopStats,
    stop: &dyn Fn() -> bool,
) -> Result<(), HalError>
where
    I: ImuSource,
    R: RcSource,
    L: RangeSource,
    M: Motors,
    K: LinkPort,
    T: Ticker,
{
    let result = loop {
        if stop() {
            break Ok(());
        }
        let wake = ticker.wait();
        let now = wake.now_us;
        link.before_step(&mut fl.core, now);
        let act = match fl.tick(now) {
            Ok(a) => a,
            Err(e) => break Err(e),
        };
        let status = LoopStatus {
            stats,
            health: fl.health,
            actuators: act,
            motor_pw_us: fl.last_pw_us,
            lidar_range_m: fl.last_range_m,
            origin: fl.position.origin(),
        };
        link.after_step(&mut fl.core, &status, now);
        let work_us = ticker.now_us().saturating_sub(now);
        if work_us + wake.late_us > ticker.period_us() {
            fl.health.set(Health::OVERRUN);
        }
        let work_us = work_us.min(u64::from(u32::MAX)) as u32;
        let late_us = wake.late_us.min(u64::from(u32::MAX)) as u32;
        stats.record(work_us, late_us);
        if let Some(log) = &mut fl.log {
            log.record_loop_time(work_us, late_us);
        }
    };
    fl.motors.off();
    result
}

/// A flow sensor's window as the horizontal estimator takes it: a PMW3901 has no gyro
/// (NaN: the estimator uses the vehicle's) and no range (negative: the LIDAR's).
fn flow_for_estimator(f: &FlowSample) -> crate::estimator::sources::FlowSample {
    crate::estimator::sources::FlowSample {
        integration_time_us: f.integration_time_us,
        integrated_x_rad: f.integrated_x_rad,
        integrated_y_rad: f.integrated_y_rad,
        integrated_xgyro_rad: f64::NAN,
        integrated_ygyro_rad: f64::NAN,
        quality: f.quality,
        distance_m: f.distance_m.unwrap_or(-1.0),
    }
}
