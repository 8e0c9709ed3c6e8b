//! SIGINT and SIGTERM end the flight loop through the stop flag, with the motors off. A
//! binary of its own: the handlers are process-wide.

mod common;

use autopilot::flight::FlightCore;
use autopilot::hal::control_loop::{run_loop, FlightLoop, LoopConfig};
use autopilot::hal::failsafe::{self, install_stop_signals};
use autopilot::hal::rt::PeriodicTimer;
use autopilot::hal::{HalError, LoopStats, MotorGuard, Motors, Mounting, NoLink, SharedMotors};
use common::{NoLidar, NoRc, StillImu};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Ticks the loop must have run before the signal, so the stop ends a running loop.
const MIN_TICKS: usize = 5;

#[derive(Clone, Default)]
struct Recorder(Arc<Mutex<Vec<Option<[f64; 4]>>>>);
impl Motors for Recorder {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.0.lock().unwrap().push(Some(pw_us));
        Ok(())
    }
    fn off(&mut self) {
        self.0.lock().unwrap().push(None);
    }
}

/// Runs the loop on its own thread, as the Pi does, and sends `signal` to the process.
fn loop_ends_on(signal: libc::c_int) {
    failsafe::clear_stop();
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    let m = motors.clone();
    let control = std::thread::spawn(move || {
        let _guard = MotorGuard::new(m.clone());
        let core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        let mut fl = FlightLoop::new(
            core,
            StillImu,
            NoRc,
            NoLidar,
            m,
            Mounting::default(),
            LoopConfig {
                rate_hz: 500.0,
                ..LoopConfig::default()
            },
        );
        let mut stats = LoopStats::new(2000);
        run_loop(
            &mut fl,
            &mut NoLink,
            &mut PeriodicTimer::new(500.0),
            &mut stats,
            &failsafe::stop_requested,
        )
        .map(|_| stats.summary().ticks)
    });
    // Wait for the ticks themselves, not a fixed time: under load 50 ms gave 0 ticks.
    let written = || rec.0.lock().unwrap().iter().flatten().count();
    let deadline = Instant::now() + Duration::from_secs(30);
    while written() <= MIN_TICKS && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        written() > MIN_TICKS,
        "the loop wrote {} pulses in 30 s",
        written()
    );
    // SAFETY: sending a signal to our own process; the handler only sets a flag.
    assert_eq!(unsafe { libc::kill(libc::getpid(), signal) }, 0);
    let ticks = control.join().expect("no panic").expect("clean exit");
    assert!(ticks > MIN_TICKS as u64, "{ticks}");
    assert!(failsafe::stop_requested());
    assert_eq!(
        *rec.0.lock().unwrap().last().unwrap(),
        None,
        "off pulse last"
    );
    failsafe::clear_stop();
}

#[test]
fn sigint_and_sigterm_stop_the_loop_with_the_motors_off() {
    install_stop_signals().unwrap();
    // One test, so the two signals never overlap.
    loop_ends_on(libc::SIGINT);
    loop_ends_on(libc::SIGTERM);
}
