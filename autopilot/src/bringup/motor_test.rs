//! Bench output while disarmed, pure: the motor test (MAV_CMD_DO_MOTOR_TEST) and the
//! ESC calibration's pulses. The flight core owns one [`Bench`] and puts its pulses out
//! through the normal output path (`FlightCore::step`'s Actuators) only while disarmed,
//! with the RC switch not at ARM; arming, a kill and the switch moving to ARM end it.

use crate::types::Actuators;

/// Largest pulse a bench output may command, µs.
pub const FULL_US: f64 = 2000.0;

/// A motor test as MAV_CMD_DO_MOTOR_TEST asks: `count` motors from `first` (1-based), one
/// after the other, each at `throttle_pct` for `each_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotorTest {
    pub first: usize,
    pub count: usize,
    pub throttle_pct: f64,
    pub each_s: f64,
}

impl MotorTest {
    /// What is wrong with the request, for "Command denied: ..."; `None` when it can run.
    pub fn problem(&self, motors: usize) -> Option<String> {
        if !(1..=motors).contains(&self.first) {
            return Some(format!(
                "motor test instance {} not in 1..{motors}",
                self.first
            ));
        }
        if self.count == 0 || self.first + self.count - 1 > motors {
            return Some(format!(
                "motor test count {} from motor {} passes motor {motors}",
                self.count, self.first
            ));
        }
        if !(self.throttle_pct.is_finite() && (0.0..=100.0).contains(&self.throttle_pct)) {
            return Some(format!(
                "motor test throttle {} % not in 0..100",
                self.throttle_pct
            ));
        }
        if !(self.each_s.is_finite() && self.each_s > 0.0) {
            return Some(format!("motor test timeout {} s not positive", self.each_s));
        }
        None
    }

    /// The ESC pulse for the throttle: 0 % is the off pulse, 100 % the full pulse.
    pub fn pulse_us(&self) -> f64 {
        Actuators::OFF_US + (FULL_US - Actuators::OFF_US) * self.throttle_pct / 100.0
    }
}

/// What the bench puts out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Bench {
    /// A motor test started at `start_us`, each motor's time capped at `each_us`.
    MotorTest {
        test: MotorTest,
        start_us: u64,
        each_us: u64,
    },
    /// Fixed pulses until `until_us` (the ESC calibration renews it while it runs, so a
    /// stalled sequencer's pulses lapse by themselves).
    Lease { pw_us: [f64; 4], until_us: u64 },
}

impl Bench {
    pub fn motor_test(test: MotorTest, cap_s: f64, now_us: u64) -> Self {
        Bench::MotorTest {
            test,
            start_us: now_us,
            each_us: (test.each_s.min(cap_s) * 1e6) as u64,
        }
    }

    /// The pulses now, or `None` once it is over.
    pub fn pulses(&self, now_us: u64) -> Option<[f64; 4]> {
        match *self {
            Bench::MotorTest {
                test,
                start_us,
                each_us,
            } => {
                let k = (now_us.saturating_sub(start_us) / each_us.max(1)) as usize;
                if k >= test.count {
                    return None;
                }
                let mut pw = [Actuators::OFF_US; 4];
                pw[test.first - 1 + k] = test.pulse_us();
                Some(pw)
            }
            Bench::Lease { pw_us, until_us } => (now_us < until_us).then_some(pw_us),
        }
    }

    /// The motor under test now (1-based), for a motor test.
    pub fn motor_now(&self, now_us: u64) -> Option<usize> {
        let p = self.pulses(now_us)?;
        match self {
            Bench::MotorTest { .. } => p.iter().position(|w| *w > Actuators::OFF_US).map(|i| i + 1),
            Bench::Lease { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test(first: usize, count: usize, pct: f64, s: f64) -> MotorTest {
        MotorTest {
            first,
            count,
            throttle_pct: pct,
            each_s: s,
        }
    }

    #[test]
    fn requests_out_of_range_are_named() {
        assert_eq!(test(1, 1, 10.0, 2.0).problem(4), None);
        for (req, problem) in [
            (test(5, 1, 10.0, 2.0), "motor test instance 5 not in 1..4"),
            (test(0, 1, 10.0, 2.0), "motor test instance 0 not in 1..4"),
            (
                test(3, 3, 10.0, 2.0),
                "motor test count 3 from motor 3 passes motor 4",
            ),
            (
                test(1, 1, 120.0, 2.0),
                "motor test throttle 120 % not in 0..100",
            ),
            (
                test(1, 1, f64::NAN, 2.0),
                "motor test throttle NaN % not in 0..100",
            ),
            (test(1, 1, 10.0, 0.0), "motor test timeout 0 s not positive"),
        ] {
            assert_eq!(req.problem(4).unwrap(), problem);
        }
    }

    #[test]
    fn one_motor_spins_for_its_time_capped() {
        let b = Bench::motor_test(test(3, 1, 15.0, 60.0), 10.0, 1_000_000);
        assert_eq!(b.pulses(1_000_000), Some([1000.0, 1000.0, 1150.0, 1000.0]));
        assert_eq!(b.motor_now(10_999_999), Some(3));
        // 60 s asked, 10 s cap.
        assert_eq!(b.pulses(11_000_000), None);
        assert_eq!(b.motor_now(11_000_000), None);
    }

    #[test]
    fn a_sequence_spins_each_motor_in_turn() {
        let b = Bench::motor_test(test(2, 3, 50.0, 1.0), 10.0, 0);
        let at = |t_s: f64| b.motor_now((t_s * 1e6) as u64);
        assert_eq!(
            [at(0.0), at(0.99), at(1.0), at(2.5), at(3.0)],
            [Some(2), Some(2), Some(3), Some(4), None]
        );
        assert_eq!(b.pulses(1_500_000), Some([1000.0, 1000.0, 1500.0, 1000.0]));
    }

    #[test]
    fn a_lease_lapses() {
        let b = Bench::Lease {
            pw_us: [2000.0; 4],
            until_us: 500,
        };
        assert_eq!(b.pulses(499), Some([2000.0; 4]));
        assert_eq!(b.pulses(500), None);
        assert_eq!(b.motor_now(0), None);
    }
}
