//! Bus errors in flight become health flags that cut the motors: the MPU-9250 driver on a
//! mocked I²C bus feeds a real FlightCore through the Pi's FlightLoop; the vehicle arms
//! and takes off, the bus starts failing, `Sensors.imu` goes `None`, and the safety stage
//! kills after IMU_LOSS_T: motors at 1000 µs within 0.1 s. No Pi needed.

use autopilot::flight::{Command, FlightCore};
use autopilot::hal::bus::I2cImuBus;
use autopilot::hal::control_loop::{FlightLoop, LoopConfig};
use autopilot::hal::mpu9250::{Mpu9250, Mpu9250Config};
use autopilot::hal::{HalError, Health, Motors, Mounting, RcSource};
use autopilot::RcInput;
use embedded_hal::i2c::ErrorKind;
use embedded_hal_mock::eh1::delay::NoopDelay;
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

mod common;
use common::{GroundLidar, PERIOD_US};

const MPU: u8 = 0x68;
const AK: u8 = 0x0C;
const RATE_HZ: f64 = 400.0;

fn w(reg: u8, v: u8) -> T {
    T::write(MPU, vec![reg, v])
}
fn r(reg: u8, resp: Vec<u8>) -> T {
    T::write_read(MPU, vec![reg], resp)
}

/// The start-up sequence (report 6.1.5, then the AK8963 fuse-ROM and mode steps).
fn startup() -> Vec<T> {
    vec![
        r(0x75, vec![0x71]),
        w(0x6B, 0x80),
        w(0x6B, 0x01),
        w(0x6C, 0x00),
        w(0x1A, 1),
        w(0x19, 0),
        w(0x1B, 2 << 3),
        w(0x1C, 0x00),
        w(0x1D, 1),
        r(0x37, vec![0x00]),
        w(0x37, 0x02),
        w(0x38, 0x01),
        T::write_read(AK, vec![0x00], vec![0x48]),
        T::write(AK, vec![0x0A, 0x00]),
        T::write(AK, vec![0x0A, 0x0F]),
        T::write_read(AK, vec![0x10], vec![128, 128, 128]),
        T::write(AK, vec![0x0A, 0x00]),
        T::write(AK, vec![0x0A, 0x16]),
    ]
}

/// A level chip at rest: +1 g on chip z (sensor z reads −g).
fn burst() -> T {
    let words = [0i16, 0, 16384, 0, 0, 0, 0];
    r(0x3B, words.iter().flat_map(|w| w.to_be_bytes()).collect())
}

/// A 40 µT field dipping 60° in the sensor frame, as AK8963 raw counts (0.15 µT/LSB):
/// sensor (20, 0, 34.6) µT is AK8963 (x 0, y 20, z 34.6).
fn mag() -> T {
    let mut b = vec![0x01];
    b.extend([0i16, 133, 231].iter().flat_map(|w| w.to_le_bytes()));
    b.push(0x10);
    T::write_read(AK, vec![0x02], b)
}

/// Expected bus traffic of `ticks` ticks starting at tick `first` (mag every 2nd tick at
/// 400 Hz), failing the accel/gyro read when `failing`.
fn ticks(first: u64, n: u64, failing: bool) -> Vec<T> {
    let mut v = Vec::new();
    for t in first..first + n {
        if failing {
            v.push(burst().with_error(ErrorKind::Bus));
        } else {
            v.push(burst());
            if t % 2 == 0 {
                v.push(mag());
            }
        }
    }
    v
}

/// A receiver with the switch at ARM: a frame every 20 ms.
struct ArmedRc;
impl RcSource for ArmedRc {
    fn sample(&mut self, now_us: u64) -> Option<RcInput> {
        (now_us % 20_000 < PERIOD_US).then_some(RcInput::five([1500, 1500, 1500, 1000, 2000]))
    }
    fn lost_mask(&self, _: u64) -> u8 {
        0
    }
}

/// Records every pulse written.
#[derive(Clone, Default)]
struct Recorder(Arc<Mutex<Vec<[f64; 4]>>>);
impl Motors for Recorder {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.0.lock().unwrap().push(pw_us);
        Ok(())
    }
    fn off(&mut self) {
        self.0.lock().unwrap().push([1000.0; 4]);
    }
}

const REST: u32 = 10;
const CONVERGE_TICKS: u64 = 3200; // 8 s at 400 Hz
const FLY_TICKS: u64 = 40; // 0.1 s

type PiLoop = FlightLoop<Mpu9250<I2cImuBus<Mock>>, ArmedRc, GroundLidar, Recorder>;

/// A loop whose IMU answers for the convergence and flight phases, then as scripted.
fn armed_and_flying(then: Vec<T>) -> (PiLoop, Mock, Recorder, u64) {
    let mut ex = startup();
    ex.extend((0..REST).map(|_| burst()));
    ex.extend(ticks(0, CONVERGE_TICKS + FLY_TICKS, false));
    ex.extend(then);
    let i2c = Mock::new(&ex);
    let cfg = Mpu9250Config {
        rest_samples: REST,
        ..Mpu9250Config::default()
    };
    let imu = Mpu9250::start(
        I2cImuBus::new(i2c.clone(), "I2C bus 1", MPU),
        &cfg,
        &mut NoopDelay::new(),
    )
    .expect("start-up");
    let core = FlightCore::new(params::Vehicle::default(), params::ParamSet::default())
        .expect("defaults solve");
    let motors = Recorder::default();
    let loop_cfg = LoopConfig {
        rate_hz: RATE_HZ,
        ..LoopConfig::default()
    };
    let mut fl = FlightLoop::new(
        core,
        imu,
        ArmedRc,
        GroundLidar,
        motors.clone(),
        Mounting::default(),
        loop_cfg,
    );
    let mut t = 0;
    for _ in 0..CONVERGE_TICKS {
        fl.tick(t * PERIOD_US).unwrap();
        t += 1;
    }
    let now = t * PERIOD_US;
    if let Err(e) = fl.core_mut().command(Command::Arm, now) {
        panic!("{e}: {:?}", fl.core().prearm_failures(now));
    }
    fl.core_mut()
        .command(Command::Takeoff { alt_m: Some(1.0) }, now)
        .expect("take-off");
    for _ in 0..FLY_TICKS {
        fl.tick(t * PERIOD_US).unwrap();
        t += 1;
    }
    let spinning = *motors.0.lock().unwrap().last().unwrap();
    assert!(
        spinning.iter().all(|pw| *pw > 1050.0),
        "armed and taking off: {spinning:?}"
    );
    (fl, i2c, motors, t)
}

#[test]
fn imu_bus_errors_in_flight_cut_the_motors_within_0_1_s() {
    let failing = 80; // 0.2 s
    let (mut fl, mut i2c, motors, mut t) =
        armed_and_flying(ticks(CONVERGE_TICKS + FLY_TICKS, failing, true));
    let fail_start = t;
    let mut off_at = None;
    for _ in 0..failing {
        let act = fl.tick(t * PERIOD_US).unwrap();
        let pw = *motors.0.lock().unwrap().last().unwrap();
        if off_at.is_none() && pw == [1000.0; 4] {
            assert!(!act.armed);
            off_at = Some(t);
        }
        t += 1;
    }
    let off_at = off_at.expect("motors cut");
    let after_s = (off_at - fail_start) as f64 * PERIOD_US as f64 * 1e-6;
    assert!(
        after_s <= 0.1,
        "motors at 1000 µs {after_s} s after the IMU stopped"
    );
    // IMU_LOSS_T is 0.05 s: not before it either.
    assert!(after_s >= 0.05 - 1e-9, "{after_s}");
    // Every tick after the cut stays at 1000 µs.
    let log = motors.0.lock().unwrap();
    assert!(log[log.len() - (t - off_at) as usize..]
        .iter()
        .all(|pw| *pw == [1000.0; 4]));
    let h = fl.health();
    assert!(h.has(Health::IMU_BUS));
    assert_eq!(h.imu_errors, failing as u32);
    assert!(!fl.core().telemetry().armed);
    assert_eq!(
        fl.core().telemetry().last_kill,
        Some(autopilot::safety::KillReason::ImuLost)
    );
    i2c.done();
}

#[test]
fn a_tripped_watchdog_latches_the_motors_off() {
    let (mut fl, mut i2c, motors, mut t) =
        armed_and_flying(ticks(CONVERGE_TICKS + FLY_TICKS, 4, false));
    let flag = Arc::new(AtomicBool::new(false));
    fl.set_watchdog_flag(flag.clone());
    fl.tick(t * PERIOD_US).unwrap();
    t += 1;
    assert!(motors.0.lock().unwrap().last().unwrap()[0] > 1050.0);
    flag.store(true, Ordering::Release);
    for _ in 0..3 {
        fl.tick(t * PERIOD_US).unwrap();
        t += 1;
        assert_eq!(*motors.0.lock().unwrap().last().unwrap(), [1000.0; 4]);
    }
    assert!(fl.health().has(Health::WATCHDOG));
    assert!(!fl.core().telemetry().armed);
    i2c.done();
}
