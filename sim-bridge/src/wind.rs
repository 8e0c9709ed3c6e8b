//! Wind: a steady part, 1 − cos gusts and optional light turbulence, all NED, m/s.
//! The rigid body's drag acts on the airspeed, `v − wind`.

use nalgebra::Vector3;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use std::f64::consts::TAU;

/// A discrete gust, `peak · ½ (1 − cos(2π (t − start) / duration))` over
/// `[start, start + duration]`: it peaks at its middle and is smooth at both ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gust {
    /// Wind added at the gust's middle, NED, m/s.
    pub peak_ned_m_s: Vector3<f64>,
    /// Simulation time the gust starts, s.
    pub start_s: f64,
    /// Length of the gust, s.
    pub duration_s: f64,
}

impl Gust {
    /// The gust's wind at time `t_s`, NED, m/s (zero outside the gust).
    pub fn velocity_ned_m_s(&self, t_s: f64) -> Vector3<f64> {
        let x = (t_s - self.start_s) / self.duration_s;
        if !(0.0..=1.0).contains(&x) {
            return Vector3::zeros();
        }
        self.peak_ned_m_s * (0.5 * (1.0 - (TAU * x).cos()))
    }
}

/// Light turbulence: a first-order Gauss–Markov process on each NED axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Turbulence {
    /// Standard deviation of each axis, m/s.
    pub intensity_m_s: f64,
    /// Correlation time, s.
    pub correlation_time_s: f64,
}

impl Default for Turbulence {
    /// Light turbulence: 0.3 m/s with a 1 s correlation time.
    fn default() -> Self {
        Turbulence {
            intensity_m_s: 0.3,
            correlation_time_s: 1.0,
        }
    }
}

/// The air's velocity over the field (NED, m/s): steady + gusts + turbulence.
#[derive(Debug)]
pub struct Wind {
    /// Steady wind, NED, m/s (the air's velocity: a wind *from* the north is `-x`).
    pub steady_ned_m_s: Vector3<f64>,
    /// Gusts, each active over its own window.
    pub gusts: Vec<Gust>,
    /// `None` for smooth air.
    pub turbulence: Option<Turbulence>,
    turbulence_ned_m_s: Vector3<f64>,
    rng: StdRng,
}

impl Wind {
    /// Calm air; `seed` drives the turbulence when it is switched on.
    pub fn calm(seed: u64) -> Self {
        Wind {
            steady_ned_m_s: Vector3::zeros(),
            gusts: Vec::new(),
            turbulence: None,
            turbulence_ned_m_s: Vector3::zeros(),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Adds a gust of `peak_ned_m_s` at its middle, starting at `start_s`, lasting
    /// `duration_s`.
    pub fn add_gust(&mut self, peak_ned_m_s: Vector3<f64>, start_s: f64, duration_s: f64) {
        self.gusts.push(Gust {
            peak_ned_m_s,
            start_s,
            duration_s,
        });
    }

    /// Wind at time `t_s`, NED, m/s (the turbulence as of the last `step`).
    pub fn velocity_ned_m_s(&self, t_s: f64) -> Vector3<f64> {
        let gusts: Vector3<f64> = self.gusts.iter().map(|g| g.velocity_ned_m_s(t_s)).sum();
        self.steady_ned_m_s + gusts + self.turbulence_ned_m_s
    }

    /// Advances the turbulence by `h_s` seconds (exact discretisation, so its variance
    /// does not depend on the step).
    pub fn step(&mut self, h_s: f64) {
        let Some(turb) = self.turbulence else {
            self.turbulence_ned_m_s = Vector3::zeros();
            return;
        };
        let decay = (-h_s / turb.correlation_time_s).exp();
        let kick = turb.intensity_m_s * (1.0 - decay * decay).sqrt();
        for i in 0..3 {
            let n: f64 = self.rng.sample(StandardNormal);
            self.turbulence_ned_m_s[i] = decay * self.turbulence_ned_m_s[i] + kick * n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{RigidBodyState, Sim, SimConfig};

    #[test]
    fn gust_is_one_minus_cosine() {
        let g = Gust {
            peak_ned_m_s: Vector3::new(4.0, 0.0, 0.0),
            start_s: 2.0,
            duration_s: 1.0,
        };
        assert_eq!(g.velocity_ned_m_s(1.99), Vector3::zeros());
        assert!((g.velocity_ned_m_s(2.25).x - 2.0).abs() < 1e-12);
        assert!((g.velocity_ned_m_s(2.5).x - 4.0).abs() < 1e-12);
        assert!((g.velocity_ned_m_s(2.75).x - 2.0).abs() < 1e-12);
        assert_eq!(g.velocity_ned_m_s(3.01), Vector3::zeros());
    }

    #[test]
    fn drag_peaks_at_the_gusts_middle() {
        let v = params::Vehicle::default();
        let mut sim = Sim::new(&v, SimConfig::noiseless());
        sim.set_state(RigidBodyState::hovering_at(20.0));
        let hover = [v.hover_pw_ms() * 1000.0; 4];
        sim.set_motors_steady(hover);
        // A short gust, so the vehicle picks up little speed from it.
        let (start, duration) = (1.0, 0.4);
        sim.wind_mut()
            .add_gust(Vector3::new(0.0, 6.0, 0.0), start, duration);
        let (mut peak_n, mut peak_t) = (0.0, 0.0);
        for _ in 0..2000 {
            sim.set_motor_pw_us(hover);
            sim.advance(0.001);
            let drag = sim.drag_force_ned_n().y;
            if drag > peak_n {
                (peak_n, peak_t) = (drag, sim.time_s());
            }
        }
        let middle = start + duration / 2.0;
        // The vehicle's own drift moves the airspeed peak early by ≈ c D²/(2π² m) = 2 ms.
        assert!(
            (peak_t - middle).abs() <= 0.003,
            "drag peaked at {peak_t} s, middle {middle} s"
        );
        let airspeed_at_peak = peak_n / v.drag.linear_n_per_m_s;
        assert!(
            airspeed_at_peak > 5.8 && airspeed_at_peak <= 6.0,
            "peak airspeed {airspeed_at_peak}"
        );
    }

    #[test]
    fn turbulence_has_its_intensity_and_is_reproducible() {
        let run = |seed| {
            let mut w = Wind::calm(seed);
            w.turbulence = Some(Turbulence {
                intensity_m_s: 0.5,
                correlation_time_s: 0.5,
            });
            let mut sum_sq = 0.0;
            let n = 200_000;
            for _ in 0..n {
                w.step(0.005);
                sum_sq += w.velocity_ned_m_s(0.0).x.powi(2);
            }
            (sum_sq / n as f64).sqrt()
        };
        let rms = run(7);
        assert!((rms - 0.5).abs() < 0.05, "rms {rms}");
        assert_eq!(rms, run(7));
    }
}
