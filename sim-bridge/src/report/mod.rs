//! Replicas of what the report flew and what it simulated, to explain its 48 % (simulation)
//! and ~100 % (flight) overshoot on a 10° pitch step (issue 18). Built from the autopilot's
//! public pieces (FQA, low-pass filter, CARE solver) and this crate's physics; nothing here
//! is used by the flight stack.
//!
//! - [`timing`]: the Python loop's period and jitter from its I²C traffic;
//! - [`estimator`]: 30 Hz low-pass → FQA → quaternion EKF without bias;
//! - [`controller`]: its LQR, error definition, hemisphere rule and integrator;
//! - [`simulation`]: its own simulator (perfect knowledge, torque input, ZOH at loop time,
//!   Algorithm 1 and eqs. 40–41 as printed or corrected);
//! - [`flight`]: the report's loop flying this crate's vehicle model, condition by condition;
//! - [`ablation`]: the table.

pub mod ablation;
pub mod controller;
pub mod estimator;
pub mod flight;
pub mod simulation;
pub mod timing;

/// Step-response figures measured against the command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepMetrics {
    /// (peak − command) / command, %, 0 if it never passes the command.
    pub overshoot_pct: f64,
    /// Time from 10 % to 90 % of the command, s (∞ if it never gets there).
    pub rise_s: f64,
    /// Mean over the second half of the response (long enough to average out the slow
    /// ringing of the report's controller), deg.
    pub settled: f64,
    /// The last value, deg.
    pub end: f64,
    /// MATLAB `stepinfo`'s overshoot: (peak − settled) / (settled − start), %.
    pub overshoot_vs_settled_pct: f64,
    /// `stepinfo`'s rise: 10 % to 90 % of the way from the start to the settled value, s.
    pub rise_vs_settled_s: f64,
    /// Time to first reach the command (the 0–100 % rise of textbooks for underdamped
    /// responses), s (∞ if never).
    pub rise_0_100_s: f64,
    /// Highest value, and when, s.
    pub peak: f64,
    pub peak_time_s: f64,
}

impl StepMetrics {
    /// `response` is (s since the step, value) with the step of size `step` from ~0.
    pub fn of(response: &[(f64, f64)], step: f64) -> Self {
        let crossing = |level: f64| {
            response
                .iter()
                .find(|(_, y)| *y >= level)
                .map_or(f64::INFINITY, |p| p.0)
        };
        let first = |frac: f64| crossing(frac * step);
        let (peak_time_s, peak) = response.iter().fold((f64::NAN, f64::NEG_INFINITY), |a, p| {
            if p.1 > a.1 {
                *p
            } else {
                a
            }
        });
        let start = response.first().map_or(0.0, |p| p.1);
        let t_end = response.last().map_or(0.0, |p| p.0);
        let tail: Vec<f64> = response
            .iter()
            .filter(|p| p.0 >= 0.5 * t_end)
            .map(|p| p.1)
            .collect();
        let settled = tail.iter().sum::<f64>() / tail.len().max(1) as f64;
        StepMetrics {
            overshoot_pct: ((peak - step) / step * 100.0).max(0.0),
            rise_s: first(0.9) - first(0.1),
            settled,
            overshoot_vs_settled_pct: ((peak - settled) / (settled - start) * 100.0).max(0.0),
            rise_vs_settled_s: crossing(start + 0.9 * (settled - start))
                - crossing(start + 0.1 * (settled - start)),
            rise_0_100_s: first(1.0),
            end: response.last().map_or(f64::NAN, |p| p.1),
            peak,
            peak_time_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_a_known_shape() {
        // A ramp to 12 by t = 1, then 10 from t = 1.2 to 2.5.
        let r: Vec<(f64, f64)> = (0..=250)
            .map(|i| {
                let t = i as f64 * 0.01;
                let y = if t <= 1.0 {
                    12.0 * t
                } else if t < 1.2 {
                    12.0
                } else {
                    10.0
                };
                (t, y)
            })
            .collect();
        let m = StepMetrics::of(&r, 10.0);
        assert!((m.overshoot_pct - 20.0).abs() < 1e-9);
        // 1 at t = 1/12 (first sample ≥ is 0.09), 9 at 0.75.
        assert!((m.rise_s - (0.75 - 0.09)).abs() < 1e-9, "{m:?}");
        assert!((m.settled - 10.0).abs() < 1e-9);
        assert!((m.overshoot_vs_settled_pct - 20.0).abs() < 1e-9);
        assert!((m.rise_vs_settled_s - m.rise_s).abs() < 1e-9);
        // Settling at half the command: stepinfo's figures are against the 5.
        let half: Vec<(f64, f64)> = r.iter().map(|&(t, y)| (t, y / 2.0)).collect();
        let h = StepMetrics::of(&half, 10.0);
        assert_eq!(h.overshoot_pct, 0.0);
        assert!(h.rise_s.is_infinite());
        assert!((h.overshoot_vs_settled_pct - 20.0).abs() < 1e-9);
        assert!((h.rise_vs_settled_s - (0.75 - 0.09)).abs() < 1e-9, "{h:?}");
    }
}
