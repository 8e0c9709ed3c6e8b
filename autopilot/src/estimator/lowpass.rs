//! The report's discrete first-order low-pass filter (section 6.4, eqs. 57–58).
//!
//! `â_t = (1 − α)·â_{t−1} + α·a_t` with `α = Δt / (RC + Δt)` and `RC = 1/(2π f)`.
//! The report prints `α = Δt/(2πf + Δt)`, which adds seconds to hertz and is dimensionally
//! wrong; this is the RC form it means (the textbook discretisation of `1/(1 + s·RC)`).

use core::ops::{Add, Mul};

/// Smoothing factor `α` of eq. 58 (RC form) for a cut-off `cutoff_hz` and step `dt_s`.
///
/// A cut-off that is not positive and finite gives `α = 1`: the filter passes its input.
/// A step that is not positive gives `α = 0`: no time has passed, nothing changes.
pub fn alpha(cutoff_hz: f64, dt_s: f64) -> f64 {
    let filtering = cutoff_hz > 0.0 && cutoff_hz.is_finite();
    if !filtering {
        return 1.0;
    }
    let elapsed = dt_s > 0.0;
    if !elapsed {
        return 0.0;
    }
    let rc_s = 1.0 / (2.0 * core::f64::consts::PI * cutoff_hz);
    dt_s / (rc_s + dt_s)
}

/// First-order low-pass filter over `f64` or `Vector3<f64>` (anything that can be scaled
/// and added). The first sample initialises the state, so there is no start-up transient.
#[derive(Clone, Copy, Debug)]
pub struct LowPass<T> {
    cutoff_hz: f64,
    state: Option<T>,
    /// The last step and its `α`: the loop's step rarely changes, and the two divisions of
    /// `alpha` in each of the estimator's dozen filters were a tenth of its tick.
    memo: (f64, f64),
}

/// Equal filters have the same cut-off and state; the memo is only a cache.
impl<T: PartialEq> PartialEq for LowPass<T> {
    fn eq(&self, other: &Self) -> bool {
        self.cutoff_hz == other.cutoff_hz && self.state == other.state
    }
}

/// No step equals NaN, so the first update computes `α`.
const NO_MEMO: (f64, f64) = (f64::NAN, 0.0);

impl<T> LowPass<T>
where
    T: Copy + Add<Output = T> + Mul<f64, Output = T>,
{
    /// A filter with cut-off `cutoff_hz` (Hz); a non-positive cut-off passes the input.
    pub fn new(cutoff_hz: f64) -> Self {
        LowPass {
            cutoff_hz,
            state: None,
            memo: NO_MEMO,
        }
    }

    /// A filter that starts from `initial` instead of from its first sample.
    pub fn with_state(cutoff_hz: f64, initial: T) -> Self {
        LowPass {
            cutoff_hz,
            state: Some(initial),
            memo: NO_MEMO,
        }
    }

    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// Changes the cut-off and keeps the state (live parameter changes).
    pub fn set_cutoff_hz(&mut self, cutoff_hz: f64) {
        self.cutoff_hz = cutoff_hz;
        self.memo = NO_MEMO;
    }

    /// Filters one sample taken `dt_s` seconds after the previous one; returns `â_t`.
    pub fn update(&mut self, input: T, dt_s: f64) -> T {
        if dt_s != self.memo.0 {
            self.memo = (dt_s, alpha(self.cutoff_hz, dt_s));
        }
        self.update_with_alpha(input, self.memo.1)
    }

    /// Filters one sample with an explicit smoothing factor `alpha` ∈ (0, 1] instead of the
    /// one of the cut-off (used to start a filter as a running mean).
    pub fn update_with_alpha(&mut self, input: T, alpha: f64) -> T {
        let out = match self.state {
            None => input,
            Some(prev) => prev * (1.0 - alpha) + input * alpha,
        };
        self.state = Some(out);
        out
    }

    /// The last output, or `None` before the first sample.
    pub fn value(&self) -> Option<T> {
        self.state
    }

    /// Forgets the state; the next sample initialises it again.
    pub fn reset(&mut self) {
        self.state = None;
    }

    /// Forces the state to `value`.
    pub fn reset_to(&mut self, value: T) {
        self.state = Some(value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use nalgebra::Vector3;

    #[test]
    fn the_remembered_alpha_follows_the_step_and_the_cutoff() {
        let mut lp = LowPass::with_state(5.0, 0.0);
        let fresh = |cut: f64, prev: f64, dt: f64| prev * (1.0 - alpha(cut, dt)) + alpha(cut, dt);
        let mut want = 0.0;
        for (cut, dt) in [
            (5.0, 0.01),
            (5.0, 0.01),
            (5.0, 0.002),
            (20.0, 0.002),
            (20.0, 0.0),
        ] {
            if cut != lp.cutoff_hz() {
                lp.set_cutoff_hz(cut);
            }
            want = fresh(cut, want, dt);
            assert_eq!(lp.update(1.0, dt), want, "cut-off {cut} Hz, step {dt} s");
        }
        assert_eq!(lp, LowPass::with_state(20.0, want));
    }

    #[test]
    fn alpha_is_dimensionally_sane() {
        // 30 Hz at 1 kHz: RC = 5.305 ms, α = 1/(1 + 5.305) = 0.1586.
        assert!(
            (alpha(30.0, 1e-3) - 0.158_600).abs() < 1e-5,
            "{}",
            alpha(30.0, 1e-3)
        );
        assert_eq!(alpha(0.0, 1e-3), 1.0);
        assert_eq!(alpha(f64::NAN, 1e-3), 1.0);
        assert_eq!(alpha(10.0, 0.0), 0.0);
        assert_eq!(alpha(10.0, f64::NAN), 0.0);
    }

    #[test]
    fn step_reaches_63_percent_after_one_time_constant() {
        let cutoff_hz = 1.0;
        let dt = 1e-4;
        let tau = 1.0 / (2.0 * PI * cutoff_hz);
        let mut lp = LowPass::with_state(cutoff_hz, 0.0);
        let steps = (tau / dt).round() as usize;
        let mut y = 0.0;
        for _ in 0..steps {
            y = lp.update(1.0, dt);
        }
        // 1 − e⁻¹ = 0.632; the discretisation error is O(Δt/RC).
        assert!((y - (1.0 - (-1.0f64).exp())).abs() < 1e-3, "y = {y}");
    }

    #[test]
    fn sine_above_cutoff_is_attenuated_as_predicted() {
        // |H(jω)| = 1/√(1 + (f/f_c)²): 10 Hz through a 1 Hz filter keeps 9.95 %.
        let (cutoff_hz, f, dt) = (1.0, 10.0, 1e-4);
        let mut lp = LowPass::with_state(cutoff_hz, 0.0);
        let mut peak: f64 = 0.0;
        for k in 0..400_000 {
            let t = k as f64 * dt;
            let y = lp.update((2.0 * PI * f * t).sin(), dt);
            if t > 30.0 {
                peak = peak.max(y.abs());
            }
        }
        let predicted = 1.0 / (1.0 + (f / cutoff_hz).powi(2)).sqrt();
        assert!(
            (peak - predicted).abs() < 0.002,
            "peak {peak} vs {predicted}"
        );
    }

    #[test]
    fn vectors_filter_per_axis_and_first_sample_initialises() {
        let mut lp = LowPass::new(5.0);
        let v0 = Vector3::new(1.0, -2.0, 9.0);
        assert_eq!(lp.update(v0, 0.01), v0);
        let a = alpha(5.0, 0.01);
        let y = lp.update(Vector3::zeros(), 0.01);
        assert!((y - v0 * (1.0 - a)).norm() < 1e-15);
        lp.reset();
        assert_eq!(lp.value(), None);
    }
}
