//! Real-time set-up for the control thread, and its timer.
//!
//! The thread asks for SCHED_FIFO (`sched_setscheduler`) and locked memory (`mlockall`),
//! and carries on with a warning when it may not (not root, no LimitRTPRIO/LimitMEMLOCK).
//! It wakes on absolute deadlines (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), so
//! a late tick does not shift the ones after it; a tick that overruns a whole period
//! skips to the next deadline in the future instead of bursting to catch up.

/// Monotonic time, µs (CLOCK_MONOTONIC: the clock the GPIO edge timestamps use).
pub fn monotonic_us() -> u64 {
    monotonic_ns() / 1000
}

#[cfg(target_os = "linux")]
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(not(target_os = "linux"))]
fn monotonic_ns() -> u64 {
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

/// Makes the calling thread real-time: SCHED_FIFO at `priority` (1..99; 0 skips it) and
/// all memory locked. Returns a warning per step that was refused; the loop runs anyway.
pub fn make_realtime(priority: i32) -> Vec<String> {
    let mut warnings: Vec<String> = set_fifo(priority).into_iter().collect();
    warnings.extend(lock_memory());
    warnings
}

/// SCHED_FIFO at `priority` for the calling thread; `Some(warning)` when refused.
pub fn set_fifo(priority: i32) -> Option<String> {
    if priority <= 0 {
        return None;
    }
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: pid 0 is the calling thread; param is a valid pointer.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            return Some(format!(
                "SCHED_FIFO priority {priority} refused ({}): the control loop runs on the normal scheduler; run as root or set LimitRTPRIO",
                std::io::Error::last_os_error()
            ));
        }
        None
    }
    #[cfg(not(target_os = "linux"))]
    Some(format!(
        "SCHED_FIFO priority {priority}: only implemented on Linux"
    ))
}

/// Locks all current and future memory of the process and pre-faults this thread's
/// stack; `Some(warning)` when refused.
pub fn lock_memory() -> Option<String> {
    #[cfg(target_os = "linux")]
    {
        prefault_stack();
        // SAFETY: plain syscall with flag constants.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            return Some(format!(
                "mlockall refused ({}): page faults may delay ticks; run as root or set LimitMEMLOCK=infinity",
                std::io::Error::last_os_error()
            ));
        }
        None
    }
    #[cfg(not(target_os = "linux"))]
    Some("mlockall: only implemented on Linux".to_string())
}

/// Touches 256 KiB of stack now, so a locked stack never faults in the middle of a tick.
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        // SAFETY: in-bounds volatile write, so the pages are really touched.
        unsafe { std::ptr::write_volatile(&mut buf[i], 1) };
    }
    std::hint::black_box(&buf);
}

/// One wake-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wake {
    pub now_us: u64,
    /// How long after its deadline the thread woke, µs.
    pub late_us: u64,
    /// Whole periods skipped because the previous tick overran.
    pub skipped: u64,
}

/// What paces the loop: the real timer on the Pi, a fake clock in tests.
pub trait Ticker {
    /// Sleeps until the next deadline.
    fn wait(&mut self) -> Wake;
    /// The clock the deadlines are on, µs.
    fn now_us(&self) -> u64;
    fn period_us(&self) -> u64;
}

/// Absolute-deadline periodic timer on CLOCK_MONOTONIC.
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
}

impl PeriodicTimer {
    /// Ticks at `rate_hz`, the first deadline one period from now.
    pub fn new(rate_hz: f64) -> Self {
        let period_ns = (1e9 / rate_hz).round() as u64;
        PeriodicTimer {
            period_ns,
            next_ns: monotonic_ns() + period_ns,
        }
    }
}

#[cfg(target_os = "linux")]
fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; EINTR (a signal) just returns early and the loop goes on.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

#[cfg(not(target_os = "linux"))]
fn sleep_until_ns(deadline_ns: u64) {
    let now = monotonic_ns();
    if deadline_ns > now {
        std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
    }
}

impl Ticker for PeriodicTimer {
    fn wait(&mut self) -> Wake {
        sleep_until_ns(self.next_ns);
        let now = monotonic_ns();
        let late_ns = now.saturating_sub(self.next_ns);
        // Over a whole period late: skip the deadlines already past, keep the phase.
        let skipped = late_ns / self.period_ns;
        self.next_ns += (skipped + 1) * self.period_ns;
        Wake {
            now_us: now / 1000,
            late_us: late_ns / 1000,
            skipped,
        }
    }

    fn now_us(&self) -> u64 {
        monotonic_us()
    }

    fn period_us(&self) -> u64 {
        self.period_ns / 1000
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timer_keeps_its_phase_and_skips_after_an_overrun() {
        let mut t = PeriodicTimer::new(1000.0);
        let phase_ns = t.next_ns % 1_000_000;
        let first = t.wait();
        let second = t.wait();
        assert!(second.now_us > first.now_us);
        std::thread::sleep(std::time::Duration::from_millis(5));
        let after = t.wait();
        assert!(after.skipped >= 3, "{after:?}");
        // The next deadline is still on the original 1 ms grid.
        assert_eq!(t.next_ns % 1_000_000, phase_ns);
    }

    #[test]
    fn fifo_request_never_fails_hard() {
        // Whatever this machine allows, the call returns and the thread goes on (mlockall
        // is left out: it would lock the whole test process).
        let warning = std::thread::spawn(|| set_fifo(1)).join().unwrap();
        if let Some(w) = warning {
            assert!(
                w.contains("refused") || w.contains("only implemented"),
                "{w}"
            );
        }
        assert_eq!(set_fifo(0), None);
    }
}
