//! The motors-off path on every way out, with a recording mock `Motors`: guard drop, a
//! panic (caught with `catch_unwind`, and on the control thread), the watchdog, the stop
//! flag, and motors that stop taking writes. No Pi needed.

mod common;

use autopilot::flight::FlightCore;
use autopilot::hal::control_loop::{run_loop, FlightLoop, LoopConfig};
use autopilot::hal::failsafe;
use autopilot::hal::rt::{PeriodicTimer, Ticker, Wake};
use autopilot::hal::{
    HalError, LoopStats, MotorGuard, Motors, Mounting, NoLink, SharedMotors, Watchdog,
};
use common::{NoLidar, NoRc, StillImu};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Clone, Debug, PartialEq)]
enum Out {
    Pulse([f64; 4]),
    Off,
}

/// Records every call; panics on a pulse over 1900 µs (a bug inside a motor write), and
/// fails writes once `fail` is set.
#[derive(Clone, Default)]
struct Recorder {
    log: Arc<Mutex<Vec<Out>>>,
    fail: Arc<Mutex<bool>>,
}

impl Recorder {
    fn last(&self) -> Option<Out> {
        self.log.lock().unwrap().last().cloned()
    }
    fn offs(&self) -> usize {
        self.log
            .lock()
            .unwrap()
            .iter()
            .filter(|o| **o == Out::Off)
            .count()
    }
}

impl Motors for Recorder {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        assert!(pw_us[0] <= 1900.0, "motor write bug");
        if *self.fail.lock().unwrap() {
            return Err(HalError::Data("PCA9685 gone".into()));
        }
        self.log.lock().unwrap().push(Out::Pulse(pw_us));
        Ok(())
    }
    fn off(&mut self) {
        self.log.lock().unwrap().push(Out::Off);
    }
}

#[test]
fn dropping_the_guard_writes_off() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    {
        let _guard = MotorGuard::new(motors.clone());
        motors.clone().write_us([1500.0; 4]).unwrap();
        assert_eq!(rec.last(), Some(Out::Pulse([1500.0; 4])));
    }
    assert_eq!(rec.last(), Some(Out::Off));
}

#[test]
fn a_panic_unwinds_through_the_guard() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    let r = catch_unwind(AssertUnwindSafe(|| {
        let _guard = MotorGuard::new(motors.clone());
        motors.clone().write_us([1500.0; 4]).unwrap();
        panic!("estimator bug");
    }));
    assert!(r.is_err());
    assert_eq!(rec.last(), Some(Out::Off));
}

#[test]
fn a_panic_inside_a_motor_write_still_ends_off() {
    // The panic poisons the motor lock while it is held; the guard gets through anyway.
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    let r = catch_unwind(AssertUnwindSafe(|| {
        let _guard = MotorGuard::new(motors.clone());
        let _ = motors.clone().write_us([1950.0; 4]);
    }));
    assert!(r.is_err());
    assert_eq!(rec.last(), Some(Out::Off));
    // And the poisoned lock keeps working for the next off.
    motors.off_blocking();
    assert_eq!(rec.offs(), 2);
}

#[test]
fn a_panic_on_the_control_thread_ends_off() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    let m = motors.clone();
    let joined = std::thread::spawn(move || {
        let _guard = MotorGuard::new(m.clone());
        m.clone().write_us([1500.0; 4]).unwrap();
        panic!("control thread bug");
    })
    .join();
    assert!(joined.is_err());
    assert_eq!(rec.last(), Some(Out::Off));
}

#[test]
fn the_watchdog_cuts_the_motors_when_the_heartbeat_stops() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    let heartbeat = Arc::new(AtomicU64::new(0));
    let dog = Watchdog::spawn(heartbeat.clone(), Duration::from_millis(50), motors.clone());
    // A loop beating every millisecond for 150 ms: no cut.
    let mut stalled = Instant::now();
    for _ in 0..150 {
        heartbeat.fetch_add(1, Ordering::Release);
        // The stall starts at the last beat, not after the sleep (a loaded machine can
        // oversleep by milliseconds).
        stalled = Instant::now();
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(rec.offs(), 0);
    assert!(!dog.tripped());
    // The loop stalls.
    while rec.offs() == 0 && stalled.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let after = stalled.elapsed();
    assert_eq!(rec.offs(), 1, "cut once");
    assert!(dog.tripped());
    assert!(after >= Duration::from_millis(50), "{after:?}");
    // 50 ms plus one 10 ms poll, with slack for a loaded test machine.
    assert!(after < Duration::from_millis(250), "{after:?}");
    // The latch holds even if the heartbeat comes back.
    heartbeat.fetch_add(1, Ordering::Release);
    std::thread::sleep(Duration::from_millis(30));
    assert!(dog.tripped());
}

/// A motor write that hangs for 200 ms (an I²C bus stuck in clock stretching).
struct Hanging(Recorder);
impl Motors for Hanging {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        std::thread::sleep(Duration::from_millis(200));
        self.0.write_us(pw_us)
    }
    fn off(&mut self) {
        self.0.off()
    }
}

#[test]
fn the_watchdog_waits_out_a_lock_held_by_a_hung_write() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(Hanging(rec.clone()));
    let heartbeat = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let hung = {
        let mut m = motors.clone();
        std::thread::spawn(move || m.write_us([1500.0; 4]).unwrap())
    };
    let dog = Watchdog::spawn(heartbeat, Duration::from_millis(20), motors.clone());
    hung.join().unwrap();
    while rec.offs() == 0 && start.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(dog.tripped());
    // The off pulse follows the hung write as soon as the lock frees.
    assert_eq!(
        *rec.log.lock().unwrap(),
        vec![Out::Pulse([1500.0; 4]), Out::Off]
    );
    assert!(start.elapsed() >= Duration::from_millis(200));
}

fn flight_loop(rec: &Recorder) -> FlightLoop<StillImu, NoRc, NoLidar, Recorder> {
    let core = FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
    FlightLoop::new(
        core,
        StillImu,
        NoRc,
        NoLidar,
        rec.clone(),
        Mounting::default(),
        LoopConfig {
            rate_hz: 1000.0,
            ..LoopConfig::default()
        },
    )
}

#[test]
fn the_stop_flag_ends_the_loop_with_the_motors_off() {
    // The flag the signal handlers set; this binary has no handlers installed.
    failsafe::clear_stop();
    let rec = Recorder::default();
    let mut fl = flight_loop(&rec);
    let mut timer = PeriodicTimer::new(1000.0);
    let mut stats = LoopStats::new(1000);
    let stopper = std::thread::spawn(|| {
        std::thread::sleep(Duration::from_millis(30));
        failsafe::request_stop();
    });
    run_loop(
        &mut fl,
        &mut NoLink,
        &mut timer,
        &mut stats,
        &failsafe::stop_requested,
    )
    .unwrap();
    stopper.join().unwrap();
    failsafe::clear_stop();
    assert_eq!(rec.last(), Some(Out::Off));
    let s = stats.summary();
    assert!(s.ticks >= 10, "{s:?}");
    assert!(
        s.max_us >= s.p99_us.min(s.max_us) && s.mean_us > 0.0,
        "{s:?}"
    );
    // Disarmed all along: every pulse was the off pulse.
    assert!(rec
        .log
        .lock()
        .unwrap()
        .iter()
        .all(|o| matches!(o, Out::Off | Out::Pulse([1000.0, 1000.0, 1000.0, 1000.0]))));
}

/// Virtual time: each wait is one period later.
struct FakeTicker {
    now_us: u64,
}
impl Ticker for FakeTicker {
    fn wait(&mut self) -> Wake {
        self.now_us += 1000;
        Wake {
            now_us: self.now_us,
            late_us: 0,
            skipped: 0,
        }
    }
    fn now_us(&self) -> u64 {
        self.now_us + 100
    }
    fn period_us(&self) -> u64 {
        1000
    }
}

#[test]
fn motors_that_stop_taking_writes_end_the_loop_off() {
    let rec = Recorder::default();
    let mut fl = flight_loop(&rec);
    *rec.fail.lock().unwrap() = true;
    let mut stats = LoopStats::new(1000);
    let err = run_loop(
        &mut fl,
        &mut NoLink,
        &mut FakeTicker { now_us: 0 },
        &mut stats,
        &|| false,
    )
    .unwrap_err();
    assert!(err.to_string().contains("PCA9685 gone"));
    // LOOP_WDOG_T (50 ms) of failures at 1 kHz, then off.
    assert!(
        (50..=52).contains(&fl.health().motor_errors),
        "{}",
        fl.health().motor_errors
    );
    assert!(rec.offs() >= 1);
    assert_eq!(rec.last(), Some(Out::Off));
}
