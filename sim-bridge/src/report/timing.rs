//! The report's Python loop period, from its I²C traffic (report §6.1.5, §6.2, §6.4).
//!
//! What the report says: reading the MPU-9250 over I²C "requires the bulk of the loop
//! time"; raising the bitrate "substantially improved the controller performance";
//! porting parts to C had "minimal effect"; and at 600 kbps (up from the default 100) the
//! logging loop ran at "around 1 kHz". The model: one loop reads accel (6 bytes), gyro
//! (6), the AK8963's ST1 (1) and its data + ST2 (7) as four register-block reads, each
//! `START, addr+W, reg, rSTART, addr+R, n bytes, STOP` = 29 + 9n bit times:
//! 83 + 83 + 38 + 92 = 296 bits. Each Python smbus call costs ~60 µs of syscall and
//! interpreter on a Pi 3, and the rest of the loop (FQA, EKF, the per-tick Riccati solve,
//! four pigpio socket writes) a fixed compute time. At 600 kbps the read alone is
//! 0.49 + 0.24 ms, so the logging loop's ~1 kHz leaves ~0.27 ms; the flight loop's
//! compute is taken as 0.8 ms, below the I²C time at 100 and 400 kbps as the report's
//! "bulk of the loop" needs. A non-real-time kernel adds jitter: an exponential tail on
//! the compute time and rare scheduler stalls.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Exp1, Open01};

/// Bits on the wire per loop: four block reads (see the module docs).
pub const I2C_BITS_PER_LOOP: f64 = 296.0;
/// Register-block reads per loop.
pub const I2C_TRANSACTIONS_PER_LOOP: f64 = 4.0;

/// How long each pass of the report's loop takes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopTiming {
    /// I²C bus clock, bit/s (100 kbps default, 400 kbps fast mode, 600 kbps as in §6.4).
    pub i2c_bit_rate: f64,
    /// Python + smbus overhead per I²C call, s.
    pub per_transaction_s: f64,
    /// Everything else in a pass (estimator, controller, pigpio writes), s.
    pub compute_s: f64,
    /// Mean of the exponential extra time per pass (interpreter, kernel), s.
    pub jitter_mean_s: f64,
    /// Chance per pass of a scheduler stall.
    pub stall_probability: f64,
    /// Length of a stall, s.
    pub stall_s: f64,
}

impl LoopTiming {
    /// The flight loop at an I²C bitrate in kbit/s.
    pub fn report(i2c_kbps: f64) -> Self {
        LoopTiming {
            i2c_bit_rate: i2c_kbps * 1e3,
            per_transaction_s: 60e-6,
            compute_s: 0.8e-3,
            jitter_mean_s: 0.15e-3,
            stall_probability: 0.002,
            stall_s: 3e-3,
        }
    }

    /// The fixed part of a pass: I²C bits, per-call overhead and compute, s.
    pub fn nominal_period_s(&self) -> f64 {
        I2C_BITS_PER_LOOP / self.i2c_bit_rate
            + I2C_TRANSACTIONS_PER_LOOP * self.per_transaction_s
            + self.compute_s
    }

    /// Expected pass length including jitter and stalls, s.
    pub fn mean_period_s(&self) -> f64 {
        self.nominal_period_s() + self.jitter_mean_s + self.stall_probability * self.stall_s
    }

    /// Share of the nominal pass spent on I²C (bits and calls).
    pub fn i2c_share(&self) -> f64 {
        1.0 - self.compute_s / self.nominal_period_s()
    }
}

/// Draws pass lengths for one run.
#[derive(Debug)]
pub struct LoopClock {
    timing: LoopTiming,
    rng: StdRng,
}

impl LoopClock {
    pub fn new(timing: LoopTiming, seed: u64) -> Self {
        LoopClock {
            timing,
            rng: StdRng::seed_from_u64(seed ^ 0x100F),
        }
    }

    /// Length of the next pass, s, rounded to whole microseconds.
    pub fn next_period_s(&mut self) -> f64 {
        let t = &self.timing;
        let jitter: f64 = self.rng.sample(Exp1);
        let u: f64 = self.rng.sample(Open01);
        let stall = if u < t.stall_probability {
            t.stall_s
        } else {
            0.0
        };
        let s = t.nominal_period_s() + jitter * t.jitter_mean_s + stall;
        (s * 1e6).round() * 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_follow_the_reports_remarks() {
        let p100 = LoopTiming::report(100.0);
        let p400 = LoopTiming::report(400.0);
        let p600 = LoopTiming::report(600.0);
        // 296 bits at 100 kbps is 2.96 ms; plus 0.24 ms of calls and 0.8 ms of compute.
        assert!((p100.nominal_period_s() - 4.0e-3).abs() < 1e-9);
        assert!((p400.nominal_period_s() - 1.78e-3).abs() < 1e-9);
        assert!((p600.nominal_period_s() - 1.5333e-3).abs() < 1e-6);
        // "The bulk of the loop" is I²C at the default and fast-mode rates.
        assert!(p100.i2c_share() > 0.75 && p400.i2c_share() > 0.5);
        // The logging loop (no controller, ~0.27 ms of compute) ran at about 1 kHz at 600 kbps.
        let logging = LoopTiming {
            compute_s: 0.27e-3,
            ..p600
        };
        assert!((logging.nominal_period_s() - 1.0e-3).abs() < 0.05e-3);
    }

    #[test]
    fn drawn_periods_average_to_the_mean_and_vary() {
        let t = LoopTiming::report(100.0);
        let mut clock = LoopClock::new(t, 3);
        let n = 20_000;
        let draws: Vec<f64> = (0..n).map(|_| clock.next_period_s()).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        assert!((mean / t.mean_period_s() - 1.0).abs() < 0.01, "mean {mean}");
        let min = draws.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = draws.iter().cloned().fold(0.0, f64::max);
        assert!(min >= t.nominal_period_s() - 1e-6);
        assert!(
            max >= t.nominal_period_s() + t.stall_s,
            "no stall in {n} passes"
        );
    }
}
