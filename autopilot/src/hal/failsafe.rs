//! Every way out ends with the motors at 1 ms:
//! - normal exit and errors: [`MotorGuard`]'s `Drop` writes the off pulse;
//! - a panic: the guard's `Drop` during unwinding, and before that [`install_panic_hook`]
//!   (which also covers a panic on a thread that holds no guard);
//! - a stalled loop: [`Watchdog`] writes the off pulse when the loop's heartbeat counter
//!   stops for the timeout (LOOP_WDOG_T, 50 ms), and latches so the loop stays off;
//! - SIGINT/SIGTERM/SIGHUP: [`install_stop_signals`] sets a flag the loop polls; the loop
//!   returns and the guard cuts the motors.
//!
//! What none of this covers is SIGKILL or a power cut of the Pi alone: the PCA9685 keeps
//! its last pulse. DEPLOY.md's systemd unit runs an off-pulse command after any exit.

use super::{HalError, Motors};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, TryLockError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

type MotorBox = Box<dyn Motors + Send>;

/// The motors, shared by the control loop, the watchdog, the guard and the panic hook.
#[derive(Clone)]
pub struct SharedMotors {
    inner: Arc<Mutex<MotorBox>>,
}

impl SharedMotors {
    pub fn new(motors: impl Motors + Send + 'static) -> Self {
        SharedMotors {
            inner: Arc::new(Mutex::new(Box::new(motors))),
        }
    }

    /// The off pulse, waiting for the lock as long as it takes. A poisoned lock (a panic
    /// while writing) does not stop it.
    pub fn off_blocking(&self) {
        self.inner.lock().unwrap_or_else(|p| p.into_inner()).off();
    }

    /// The off pulse if the lock comes free within `wait`; for the watchdog and the panic
    /// hook, which must not hang on a lock the stuck or panicking thread holds.
    pub fn try_off_for(&self, wait: Duration) -> bool {
        let until = Instant::now() + wait;
        loop {
            match self.inner.try_lock() {
                Ok(mut m) => {
                    m.off();
                    return true;
                }
                Err(TryLockError::Poisoned(p)) => {
                    p.into_inner().off();
                    return true;
                }
                Err(TryLockError::WouldBlock) if Instant::now() < until => {
                    std::thread::sleep(Duration::from_micros(200))
                }
                Err(TryLockError::WouldBlock) => return false,
            }
        }
    }
}

impl Motors for SharedMotors {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.inner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .write_us(pw_us)
    }

    fn off(&mut self) {
        self.off_blocking();
    }
}

/// Writes the off pulse when dropped: at the end of `run`, on an early `?` return, and
/// while unwinding from a panic.
pub struct MotorGuard {
    motors: SharedMotors,
}

impl MotorGuard {
    pub fn new(motors: SharedMotors) -> Self {
        MotorGuard { motors }
    }
}

impl Drop for MotorGuard {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // The panicking thread may have held the lock when it panicked.
            if !self.motors.try_off_for(Duration::from_millis(20)) {
                self.motors.off_blocking();
            }
        } else {
            self.motors.off_blocking();
        }
    }
}

/// Chains a panic hook that writes the off pulse first, then runs the previous hook (which
/// prints the message). It runs before unwinding, on the panicking thread, so it only
/// tries the lock for a short while: if the panicking thread holds it, the guard's `Drop`
/// catches the poisoned lock during unwinding.
pub fn install_panic_hook(motors: SharedMotors) {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        motors.try_off_for(Duration::from_millis(5));
        previous(info);
    }));
}

/// Cuts the motors when the control loop's heartbeat stops.
pub struct Watchdog {
    stop: Arc<AtomicBool>,
    tripped: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Watchdog {
    /// Watches `heartbeat` (incremented once per tick); if it does not change for
    /// `timeout`, writes the off pulse and latches [`Watchdog::tripped`]. Polls at a fifth
    /// of the timeout, so it acts between 1× and 1.2× the timeout.
    pub fn spawn(heartbeat: Arc<AtomicU64>, timeout: Duration, motors: SharedMotors) -> Watchdog {
        Self::spawn_rt(heartbeat, timeout, motors, 0)
    }

    /// As [`Watchdog::spawn`], the thread at SCHED_FIFO `priority` (0: inherit). Give it
    /// one above the control loop, so a loop spinning at real-time priority on the same
    /// core cannot starve it.
    pub fn spawn_rt(
        heartbeat: Arc<AtomicU64>,
        timeout: Duration,
        motors: SharedMotors,
        priority: i32,
    ) -> Watchdog {
        let stop = Arc::new(AtomicBool::new(false));
        let tripped = Arc::new(AtomicBool::new(false));
        let (stop_t, tripped_t) = (stop.clone(), tripped.clone());
        let poll = (timeout / 5).max(Duration::from_millis(1));
        let handle = std::thread::Builder::new()
            .name("watchdog".into())
            .spawn(move || {
                if let Some(w) = super::rt::set_fifo(priority) {
                    crate::say!("autopilot: warning: watchdog: {w}");
                }
                let mut last = heartbeat.load(Ordering::Acquire);
                let mut last_change = Instant::now();
                let mut cut = false;
                while !stop_t.load(Ordering::Acquire) {
                    std::thread::sleep(poll);
                    let beat = heartbeat.load(Ordering::Acquire);
                    if beat != last {
                        last = beat;
                        last_change = Instant::now();
                    } else if last_change.elapsed() >= timeout {
                        tripped_t.store(true, Ordering::Release);
                    }
                    // Once tripped, keep trying until the off pulse is out: the stuck loop
                    // may hold the motor lock for a while.
                    if tripped_t.load(Ordering::Acquire) && !cut {
                        cut = motors.try_off_for(poll);
                    }
                }
            })
            .expect("spawn the watchdog thread");
        Watchdog {
            stop,
            tripped,
            handle: Some(handle),
        }
    }

    /// Whether the watchdog has cut the motors; it stays set.
    pub fn tripped(&self) -> bool {
        self.tripped.load(Ordering::Acquire)
    }

    /// The latch, for the control loop to read each tick.
    pub fn tripped_flag(&self) -> Arc<AtomicBool> {
        self.tripped.clone()
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_signal: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// SIGINT, SIGTERM (systemd's stop) and SIGHUP set the stop flag instead of killing the
/// process, so the loop can cut the motors on its way out.
pub fn install_stop_signals() -> Result<(), HalError> {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        let handler = on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        // SAFETY: the handler only stores to an atomic.
        if unsafe { libc::signal(sig, handler) } == libc::SIG_ERR {
            return Err(HalError::Config(format!(
                "cannot install a handler for signal {sig}"
            )));
        }
    }
    Ok(())
}

/// Whether a stop signal arrived (or [`request_stop`] was called).
pub fn stop_requested() -> bool {
    STOP_REQUESTED.load(Ordering::SeqCst)
}

pub fn request_stop() {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

pub fn clear_stop() {
    STOP_REQUESTED.store(false, Ordering::SeqCst);
}
