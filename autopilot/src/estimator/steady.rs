//! Evidence that the field in motion is the undisturbed Earth field, so heading may follow it
//! closely (as VQF does, with a ~9 s time constant) instead of at the slow in-motion rate.
//!
//! Moving through an uneven indoor field changes the field's norm and dip and makes the
//! magnetometer's heading wander against the gyro's within seconds. A gyro scale or alignment
//! error turns the heading slowly and leaves norm and dip alone. So the field's score is the
//! largest of its norm's and dip's departures from the reference and the heading residual's
//! (magnetometer less estimate) departure from its own slow mean, each in units of its
//! tolerance and low-passed over [`SCORE_TAU_S`]; the estimator scales the steady heading
//! noise by it (1 and below: steady). Pure: no I/O, no allocation.

/// Time constant of the fast heading residual average, s: a second of readings.
const FAST_TAU_S: f64 = 0.5;
/// Time constant of the slow heading residual average, s: drift from the gyro stays in it.
const SLOW_TAU_S: f64 = 5.0;
/// Time constant of the steadiness score's average, s.
const SCORE_TAU_S: f64 = 1.0;
/// Score of a field not yet seen steady: the in-motion trust until the evidence builds.
const START_SCORE: f64 = 4.0;

/// How close the field must stay to count as steady.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteadyTolerance {
    /// Norm departure from the reference, as a fraction (EKF_STEADY_NORM).
    pub norm: f64,
    /// Dip departure from the reference, rad (EKF_STEADY_DIP, in deg).
    pub dip_rad: f64,
    /// Heading residual departure from its slow mean, rad (EKF_STEADY_HEAD, in deg).
    pub heading_rad: f64,
}

/// Tracks whether the field in motion is steady.
#[derive(Clone, Copy, Debug, Default)]
pub struct SteadyField {
    fast: f64,
    slow: f64,
    score: f64,
    started: bool,
}

/// First-order low-pass step with time constant `tau_s` (dt much shorter than tau).
fn follow(state: f64, input: f64, dt_s: f64, tau_s: f64) -> f64 {
    state + dt_s / (tau_s + dt_s) * (input - state)
}

impl SteadyField {
    pub const fn new() -> Self {
        SteadyField {
            fast: 0.0,
            slow: 0.0,
            score: 0.0,
            started: false,
        }
    }

    /// Forgets the evidence (the field was rejected, or no reading for a while).
    pub fn clear(&mut self) {
        *self = SteadyField::new();
    }

    /// Feeds one used reading: its norm departure (fraction) and dip departure (rad) from the
    /// reference, and the heading residual (rad). Returns the steadiness score: the largest
    /// departure in units of its tolerance, averaged; below 1 is steady.
    pub fn update(
        &mut self,
        norm_dev: f64,
        dip_dev_rad: f64,
        residual_rad: f64,
        dt_s: f64,
        tol: &SteadyTolerance,
    ) -> f64 {
        if !self.started {
            self.fast = residual_rad;
            self.slow = residual_rad;
            self.score = START_SCORE;
            self.started = true;
        }
        self.fast = follow(self.fast, residual_rad, dt_s, FAST_TAU_S);
        self.slow = follow(self.slow, residual_rad, dt_s, SLOW_TAU_S);
        let now = (norm_dev.abs() / tol.norm)
            .max(dip_dev_rad.abs() / tol.dip_rad)
            .max((self.fast - self.slow).abs() / tol.heading_rad);
        self.score = follow(self.score, now, dt_s, SCORE_TAU_S);
        self.score
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: SteadyTolerance = SteadyTolerance {
        norm: 0.02,
        dip_rad: 0.0175,
        heading_rad: 0.035,
    };

    /// Feeds 100 Hz readings for `secs` and returns the largest score over the last half.
    fn run(secs: f64, field: impl Fn(f64) -> (f64, f64, f64)) -> f64 {
        let mut f = SteadyField::new();
        let dt = 0.01;
        let n = (secs / dt) as usize;
        let mut worst: f64 = 0.0;
        for i in 0..n {
            let (norm, dip, r) = field(i as f64 * dt);
            let score = f.update(norm, dip, r, dt, &TOL);
            if i >= n / 2 {
                worst = worst.max(score);
            }
        }
        worst
    }

    #[test]
    fn a_slow_heading_drift_with_a_clean_field_is_steady() {
        // 0.2 °/s of gyro drift against the field, norm and dip a quarter of their tolerance.
        let s = run(30.0, |t| (0.005, 0.004, (0.2 * t).to_radians()));
        assert!(s < 0.5, "score {s:.2}");
    }

    #[test]
    fn a_wandering_heading_is_not_steady() {
        // ±6° over a 4 s period: an uneven field crossed while translating.
        let s = run(30.0, |t| {
            (
                0.0,
                0.0,
                6f64.to_radians() * (t * std::f64::consts::TAU / 4.0).sin(),
            )
        });
        assert!(s > 1.0, "score {s:.2}");
    }

    #[test]
    fn a_norm_or_dip_away_from_the_reference_is_not_steady() {
        for (n, d) in [(0.05, 0.0), (0.0, 0.05)] {
            let s = run(30.0, |_| (n, d, 0.0));
            assert!(s > 2.0, "norm {n} dip {d}: score {s:.2}");
        }
    }
}
