//! The vehicle's horizontal acceleration that the tilt update takes off the accelerometer
//! (a multirotor's accelerometer reads thrust, not gravity, while it accelerates).
//!
//! Two sources, each with a flaw the other lacks:
//! - the position fixes' velocity, differenced and low-passed: the true motion, but late by
//!   the source's delay (GPS 110 ms) and the low-pass (0.3 s);
//! - the position controller's planned acceleration: on time, but blind to the tracking
//!   error.
//!
//! With both, the plan gives the fast part and the fixes the slow part: the plan is passed
//! through the fixes' own delay and low-pass, and the difference (what the plan missed, as
//! late as the fixes saw it) is added to the plan of now. The late fixes alone turned a
//! 0.5 s jerk ramp into a false tilt of several degrees at the end of every mission leg,
//! 0.2–0.4° of which reached the attitude. Nothing allocates after [`MotionAccel::new`].

use nalgebra::Vector2;

/// Time constant of the fix-derived acceleration, s: long enough to average the fix's
/// velocity noise, short beside the EKF's 2 s accelerometer filter.
const FIX_ACCEL_TAU_S: f64 = 0.3;
/// Without a fix for this long the fix-derived acceleration is dropped, s.
const FIX_ACCEL_STALE_S: f64 = 0.5;
/// Ticks of the plan's history: 1.0 s at 1 kHz, 2.6 s at the Pi's 400 Hz; covers the
/// largest source delay (300 ms) plus the stale limit.
const PLAN_HISTORY: usize = 1024;

#[derive(Clone, Copy, Debug)]
struct Fix {
    vel_ne_m_s: Vector2<f64>,
    /// When it was measured (arrival less the source's delay), µs.
    measured_us: u64,
    /// Since it arrived, s.
    age_s: f64,
}

pub struct MotionAccel {
    /// The fixes' differenced velocity, low-passed, NE m/s².
    fix_accel: Vector2<f64>,
    /// The plan over the same intervals through the same low-pass, NE m/s².
    plan_matched: Vector2<f64>,
    /// `plan_matched` has followed the plan since the last fix started the filter.
    matched: bool,
    last_fix: Option<Fix>,
    /// This tick's planned acceleration, NE m/s² (`None` outside a position setpoint).
    plan: Option<Vector2<f64>>,
    /// The planned acceleration integrated since start, NE m/s, and when, µs: a ring.
    plan_vel: Box<[(u64, Vector2<f64>)]>,
    head: usize,
    len: usize,
}

impl Default for MotionAccel {
    fn default() -> Self {
        Self::new()
    }
}

impl MotionAccel {
    pub fn new() -> Self {
        MotionAccel {
            fix_accel: Vector2::zeros(),
            plan_matched: Vector2::zeros(),
            matched: false,
            last_fix: None,
            plan: None,
            plan_vel: vec![(0, Vector2::zeros()); PLAN_HISTORY].into_boxed_slice(),
            head: 0,
            len: 0,
        }
    }

    /// This tick's planned acceleration (or none: no position setpoint), NE m/s².
    pub fn set_plan(&mut self, plan: Option<Vector2<f64>>) {
        self.plan = plan.filter(|a| a.iter().all(|v| v.is_finite()));
    }

    /// Whether the acceleration taken off is the plan's, on time (a position setpoint,
    /// with fixes matched to it or without fixes): what is left of the motion is the
    /// tracking error, so the tilt may trust the accelerometer more.
    pub fn planned(&self) -> bool {
        self.plan.is_some() && (self.last_fix.is_none() || self.matched)
    }

    /// Advances `dt_s` to `now_us`, with a fix velocity measured at `measured_us` if one
    /// was fused this tick.
    pub fn tick(&mut self, fix: Option<(Vector2<f64>, u64)>, dt_s: f64, now_us: u64) {
        // A non-finite step would stay in the running integral for good.
        let dt_s = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
        let plan = self.plan.unwrap_or_else(Vector2::zeros);
        let prev = if self.len > 0 {
            self.plan_vel[self.head].1
        } else {
            Vector2::zeros()
        };
        self.head = (self.head + 1) % PLAN_HISTORY;
        self.plan_vel[self.head] = (now_us, prev + plan * dt_s);
        self.len = (self.len + 1).min(PLAN_HISTORY);
        match (fix, self.last_fix) {
            (Some((v, t)), Some(last)) if t > last.measured_us => {
                let span = (t - last.measured_us) as f64 * 1e-6;
                let raw = (v - last.vel_ne_m_s) / span;
                let alpha = span / (FIX_ACCEL_TAU_S + span);
                self.fix_accel += alpha * (raw - self.fix_accel);
                match (self.plan_vel_at(t), self.plan_vel_at(last.measured_us)) {
                    (Some(a), Some(b)) if self.matched => {
                        self.plan_matched += alpha * ((a - b) / span - self.plan_matched);
                    }
                    // The history reaches back again: start from "the plan is the motion".
                    (Some(_), Some(_)) => {
                        self.matched = true;
                        self.plan_matched = self.fix_accel;
                    }
                    _ => self.matched = false,
                }
                self.last_fix = Some(Fix {
                    vel_ne_m_s: v,
                    measured_us: t,
                    age_s: 0.0,
                });
            }
            (Some((v, t)), None) => {
                self.last_fix = Some(Fix {
                    vel_ne_m_s: v,
                    measured_us: t,
                    age_s: 0.0,
                });
                // The low-passes start together, so their difference starts at zero.
                self.matched = true;
                self.plan_matched = self.fix_accel;
            }
            (_, Some(mut last)) => {
                last.age_s += dt_s;
                self.last_fix = Some(last);
                if last.age_s > FIX_ACCEL_STALE_S {
                    self.last_fix = None;
                    self.fix_accel = Vector2::zeros();
                    self.plan_matched = Vector2::zeros();
                }
            }
            (None, None) => {}
        }
    }

    /// The acceleration to take off the accelerometer, NE m/s².
    pub fn accel_ne_m_s2(&self) -> Vector2<f64> {
        match (self.plan, self.last_fix.is_some()) {
            (Some(plan), true) if self.matched => plan + self.fix_accel - self.plan_matched,
            (_, true) => self.fix_accel,
            (Some(plan), false) => plan,
            (None, false) => Vector2::zeros(),
        }
    }

    /// The integrated plan at `t_us`: the newest entry at or before it; `None` when the
    /// ring does not reach back that far.
    fn plan_vel_at(&self, t_us: u64) -> Option<Vector2<f64>> {
        let at = |k: usize| self.plan_vel[(self.head + PLAN_HISTORY - k) % PLAN_HISTORY];
        // Times fall with k (ticks back from the newest): binary search for the first
        // entry at or before `t_us`, a fix at 120 Hz searching 1,024 ticks.
        let (mut lo, mut hi) = (0, self.len);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if at(mid).0 <= t_us {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        (lo < self.len).then(|| at(lo).1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A move north whose acceleration ramps 0 → 1 → 0 m/s² over 1 s, planned on time and
    /// seen by 10 Hz fixes measured 110 ms before they arrive; the largest error of the
    /// acceleration taken off, m/s², over the move and 1 s after it.
    fn worst_error(with_plan: bool) -> f64 {
        let mut m = MotionAccel::new();
        let accel = |t: f64| {
            if (0.0..0.5).contains(&t) {
                2.0 * t
            } else if (0.5..1.0).contains(&t) {
                2.0 * (1.0 - t)
            } else {
                0.0
            }
        };
        let mut vel = Vec::new();
        let mut v = 0.0;
        let mut worst: f64 = 0.0;
        for k in 0..4000u64 {
            let t_s = k as f64 * 1e-3 - 2.0;
            let a = accel(t_s);
            v += a * 1e-3;
            vel.push(v);
            let fix = (k % 100 == 0 && k >= 110)
                .then(|| (Vector2::new(vel[(k - 110) as usize], 0.0), (k - 110) * 1000));
            m.set_plan(with_plan.then(|| Vector2::new(a, 0.0)));
            m.tick(fix, 1e-3, k * 1000);
            if (0.0..2.0).contains(&t_s) {
                worst = worst.max((m.accel_ne_m_s2().x - a).abs());
            }
        }
        worst
    }

    #[test]
    fn the_plan_takes_the_fixes_delay_out_of_the_acceleration() {
        let late = worst_error(false);
        let matched = worst_error(true);
        println!("largest acceleration error: fixes alone {late:.3} m/s², with the plan {matched:.4} m/s²");
        assert!(late > 0.4, "{late}");
        assert!(matched < 0.02, "{matched}");
    }

    #[test]
    fn what_the_plan_misses_the_fixes_give() {
        // The vehicle accelerates at 0.3 m/s² while the plan says 0 (a tracking error).
        let mut m = MotionAccel::new();
        let mut v = 0.0;
        for k in 0..5000u64 {
            v += 0.3e-3;
            let fix = (k % 100 == 0).then(|| (Vector2::new(v, 0.0), k * 1000));
            m.set_plan(Some(Vector2::zeros()));
            m.tick(fix, 1e-3, k * 1000);
        }
        assert!(
            (m.accel_ne_m_s2().x - 0.3).abs() < 0.01,
            "{}",
            m.accel_ne_m_s2()
        );
    }

    #[test]
    fn stale_fixes_leave_the_plan_and_no_plan_leaves_the_fixes() {
        let mut m = MotionAccel::new();
        m.set_plan(Some(Vector2::new(0.5, 0.0)));
        m.tick(None, 1e-3, 1000);
        assert!(m.planned() && m.last_fix.is_none());
        assert_eq!(m.accel_ne_m_s2(), Vector2::new(0.5, 0.0));
        m.tick(Some((Vector2::zeros(), 1000)), 1e-3, 2000);
        assert!(m.planned() && m.last_fix.is_some());
        for k in 0..600u64 {
            m.tick(None, 1e-3, 3000 + k * 1000);
        }
        assert!(
            m.planned() && m.last_fix.is_none(),
            "a fix 0.6 s old is stale"
        );
        m.set_plan(Some(Vector2::new(f64::NAN, 0.0)));
        assert!(!m.planned(), "a non-finite plan is no plan");
        assert_eq!(m.accel_ne_m_s2(), Vector2::zeros());
        // A NaN tick leaves the plan's history finite: a later delayed match still works.
        m.set_plan(Some(Vector2::new(0.2, 0.0)));
        m.tick(None, f64::NAN, 700_000);
        assert!(m
            .plan_vel
            .iter()
            .all(|(_, v)| v.iter().all(|x| x.is_finite())));
    }
}
