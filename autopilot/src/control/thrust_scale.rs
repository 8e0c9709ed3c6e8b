//! How many newtons the rotors really give per newton commanded, learned in flight from the
//! accelerometer (PX4's hover-thrust estimator does the same job with `MPC_USE_HTE`).
//!
//! The vehicle file's thrust slope is a bench figure; a sagging battery, other propellers
//! or a heavier payload make it wrong by 10–20 %. The position loop would then hold the
//! vehicle well off its setpoint (a 12 % thrust shortfall is 0.4 m with the default
//! weights) and its integrator, which runs only near the setpoint, never starts. The
//! accelerometer measures the rotors' specific force directly (thrust along body −z, plus
//! a little drag), whatever the tilt, so thrust_real / thrust_commanded is observable in
//! any airborne tick. Both are low-passed with the same time constant so the motor lag
//! does not bias the ratio.

/// Low-pass time constant of the ratio, s: long beside the 30 ms motor lag and the rotor
/// vibration, short beside a battery's sag.
pub const TAU_S: f64 = 1.0;
/// The scale stays within this range: beyond it the vehicle file is wrong, not the battery.
pub const MIN_SCALE: f64 = 0.6;
pub const MAX_SCALE: f64 = 1.6;
/// Learn only between these fractions of the hover thrust, away from idle and saturation.
const LEARN_MIN_HOVER: f64 = 0.5;
const LEARN_MAX_HOVER: f64 = 1.6;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustScale {
    /// Real thrust per commanded thrust, 1 while nothing is learned.
    scale: f64,
    commanded_n: f64,
    measured_n: f64,
    primed: bool,
}

impl Default for ThrustScale {
    fn default() -> Self {
        ThrustScale {
            scale: 1.0,
            commanded_n: 0.0,
            measured_n: 0.0,
            primed: false,
        }
    }
}

impl ThrustScale {
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// One tick. `commanded_n` is the collective thrust sent to the mixer last tick,
    /// `specific_force_z_body_m_s2` the calibrated accelerometer's body-z reading (FRD,
    /// −g at hover). Learns only when `airborne` (no ground reaction in the reading) and
    /// the mixer was not saturated; otherwise the filters restart on the next good tick.
    pub fn update(
        &mut self,
        commanded_n: f64,
        specific_force_z_body_m_s2: f64,
        mass_kg: f64,
        dt_s: f64,
        airborne: bool,
        saturated: bool,
    ) {
        let hover_n = mass_kg * params::GRAVITY_M_S2;
        let measured_n = -mass_kg * specific_force_z_body_m_s2;
        let usable = airborne
            && !saturated
            && commanded_n.is_finite()
            && measured_n.is_finite()
            && (LEARN_MIN_HOVER * hover_n..=LEARN_MAX_HOVER * hover_n).contains(&commanded_n);
        if !usable {
            self.primed = false;
            return;
        }
        if !self.primed {
            // Start from the current scale's prediction so a restart does not jump.
            self.commanded_n = commanded_n;
            self.measured_n = commanded_n * self.scale;
            self.primed = true;
        }
        let a = (dt_s / TAU_S).clamp(0.0, 1.0);
        self.commanded_n += a * (commanded_n - self.commanded_n);
        self.measured_n += a * (measured_n - self.measured_n);
        let ratio = self.measured_n / self.commanded_n;
        self.scale += a * (ratio - self.scale);
        self.scale = self.scale.clamp(MIN_SCALE, MAX_SCALE);
    }

    /// The thrust to command so the rotors give `wanted_n`.
    pub fn command_for(&self, wanted_n: f64) -> f64 {
        wanted_n / self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: f64 = 1.0;
    const G: f64 = params::GRAVITY_M_S2;

    /// Hovering rotors that give `real` N per N commanded, with vibration on the reading.
    fn fly(est: &mut ThrustScale, real: f64, seconds: f64, airborne: bool) {
        for i in 0..(seconds * 1000.0) as usize {
            let cmd = est.command_for(M * G);
            let vibration = 0.8 * (i as f64 * 0.37).sin();
            let f_z = -(real * cmd) / M + vibration;
            est.update(cmd, f_z, M, 1e-3, airborne, false);
        }
    }

    #[test]
    fn learns_a_weak_and_a_strong_battery_within_a_few_seconds() {
        for real in [0.88, 1.12] {
            let mut est = ThrustScale::default();
            fly(&mut est, real, 5.0, true);
            assert!((est.scale() - real).abs() < 0.01, "{real}: {}", est.scale());
            // Then the rotors give what the controller wants.
            let given = real * est.command_for(M * G);
            assert!((given - M * G).abs() < 0.1, "{given} N");
        }
    }

    #[test]
    fn learns_nothing_on_the_ground_or_when_saturated() {
        let mut est = ThrustScale::default();
        fly(&mut est, 0.7, 5.0, false);
        assert_eq!(est.scale(), 1.0);
        for _ in 0..5000 {
            est.update(M * G, -0.7 * G, M, 1e-3, true, true);
        }
        assert_eq!(est.scale(), 1.0);
        // Idle thrust is outside the learning band.
        for _ in 0..5000 {
            est.update(0.2 * M * G, -0.1 * G, M, 1e-3, true, false);
        }
        assert_eq!(est.scale(), 1.0);
    }

    #[test]
    fn a_non_finite_reading_is_ignored_and_the_scale_is_bounded() {
        let mut est = ThrustScale::default();
        est.update(M * G, f64::NAN, M, 1e-3, true, false);
        assert_eq!(est.scale(), 1.0);
        fly(&mut est, 3.0, 20.0, true);
        assert_eq!(est.scale(), MAX_SCALE);
        assert!(est.command_for(10.0).is_finite());
    }
}
