//! Torque and thrust to four ESC pulse widths, derived from the report's eq. 9 with the
//! rotor positions (1 front-left, 2 rear-left, 3 rear-right, 4 front-right) and spin
//! directions. The report's Algorithm 2 used only two rotors per torque and mixed up its
//! cases; the X-frame allocation has a closed-form inverse, used here, and saturation is
//! resolved in priority order: roll/pitch, then collective thrust, then yaw.

use nalgebra::Vector3;
use params::Vehicle;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mixer {
    /// Rotor (x, y) positions in the body frame, m.
    pos_m: [(f64, f64); 4],
    /// +1 clockwise seen from above.
    spin: [f64; 4],
    arm_m: f64,
    torque_per_thrust_m: f64,
    max_thrust_n: f64,
    idle_thrust_n: f64,
    slope_n_per_ms: f64,
    pw_min_ms: f64,
}

/// The mixer was asked for a NaN, infinite or overflowing thrust or torque.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("mixer demand is NaN or infinite")]
pub struct NonFiniteDemand;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MixOutput {
    pub thrust_n: [f64; 4],
    pub pw_us: [f64; 4],
    /// True when any demand had to be cut to fit the rotors' range.
    pub saturated: bool,
}

impl Mixer {
    /// `idle_pw_us` is the armed idle pulse: rotors keep spinning so they respond at once.
    pub fn new(vehicle: &Vehicle, idle_pw_us: f64) -> Self {
        let l = vehicle.arm_m;
        let m = &vehicle.motor;
        Mixer {
            pos_m: [(l, -l), (-l, -l), (-l, l), (l, l)],
            spin: m.spin.map(f64::from),
            arm_m: l,
            torque_per_thrust_m: m.torque_per_thrust_m,
            max_thrust_n: vehicle.max_rotor_thrust_n(),
            idle_thrust_n: (idle_pw_us / 1000.0 - m.pw_min_ms).max(0.0) * m.thrust_slope_n_per_ms,
            slope_n_per_ms: m.thrust_slope_n_per_ms,
            pw_min_ms: m.pw_min_ms,
        }
    }

    /// Collective thrust (N, along −z body) and body torque (N·m) of four rotor thrusts:
    /// τ = Σ rᵢ × (0, 0, −Tᵢ) plus drag torque −sᵢ·c·Tᵢ about z.
    pub fn wrench(&self, thrust_n: &[f64; 4]) -> (f64, Vector3<f64>) {
        let mut total = 0.0;
        let mut tau = Vector3::zeros();
        for ((&(x, y), &spin), &t) in self.pos_m.iter().zip(&self.spin).zip(thrust_n) {
            total += t;
            tau += Vector3::new(-y * t, x * t, -spin * self.torque_per_thrust_m * t);
        }
        (total, tau)
    }

    pub fn max_rotor_thrust_n(&self) -> f64 {
        self.max_thrust_n
    }

    /// Rotor thrusts and pulses for a collective thrust (N) and body torque (N·m). A
    /// non-finite demand (`clamp` would pass NaN straight to the ESCs) gives idle on every
    /// rotor with `saturated` set, and `mix_checked` names it; the flight core fails safe.
    pub fn mix(&self, thrust_n: f64, torque_n_m: &Vector3<f64>) -> MixOutput {
        self.mix_checked(thrust_n, torque_n_m)
            .unwrap_or_else(|_| self.idle_output())
    }

    /// As [`mix`](Self::mix), but refuses a non-finite or overflowing demand.
    pub fn mix_checked(
        &self,
        thrust_n: f64,
        torque_n_m: &Vector3<f64>,
    ) -> Result<MixOutput, NonFiniteDemand> {
        if !(thrust_n.is_finite() && torque_n_m.iter().all(|v| v.is_finite())) {
            return Err(NonFiniteDemand);
        }
        let out = self.mix_finite(thrust_n, torque_n_m);
        // Finite but huge demands can overflow to ∞ − ∞ inside the allocation.
        if out.pw_us.iter().all(|v| v.is_finite()) {
            Ok(out)
        } else {
            Err(NonFiniteDemand)
        }
    }

    fn idle_output(&self) -> MixOutput {
        let pw = 1000.0 * (self.pw_min_ms + self.idle_thrust_n / self.slope_n_per_ms);
        MixOutput {
            thrust_n: [self.idle_thrust_n; 4],
            pw_us: [pw; 4],
            saturated: true,
        }
    }

    fn mix_finite(&self, thrust_n: f64, torque_n_m: &Vector3<f64>) -> MixOutput {
        let l2 = 4.0 * self.arm_m * self.arm_m;
        let mut rp = [0.0; 4];
        let mut yaw = [0.0; 4];
        for i in 0..4 {
            let (x, y) = self.pos_m[i];
            rp[i] = (-y * torque_n_m.x + x * torque_n_m.y) / l2;
            yaw[i] = -self.spin[i] * torque_n_m.z / (4.0 * self.torque_per_thrust_m);
        }
        let (lo, hi) = (self.idle_thrust_n, self.max_thrust_n);
        let mut saturated = false;

        // Roll and pitch first: shrink them only if they alone exceed the rotors' range.
        let (rp_min, rp_max) = min_max(&rp);
        if rp_max - rp_min > hi - lo {
            let s = (hi - lo) / (rp_max - rp_min);
            rp.iter_mut().for_each(|v| *v *= s);
            saturated = true;
        }
        let (rp_min, rp_max) = min_max(&rp);
        // Then collective: moved as needed to keep the attitude torques.
        let wanted = thrust_n / 4.0;
        let (c_lo, c_hi) = (lo - rp_min, hi - rp_max);
        // After scaling the two bounds meet; rounding may cross them.
        let collective = if c_lo >= c_hi {
            0.5 * (c_lo + c_hi)
        } else {
            wanted.clamp(c_lo, c_hi)
        };
        saturated |= (collective - wanted).abs() > 1e-12;
        // Yaw last, scaled down to the headroom that is left.
        let mut k: f64 = 1.0;
        for i in 0..4 {
            let base = collective + rp[i];
            if yaw[i] > 0.0 {
                k = k.min((hi - base) / yaw[i]);
            } else if yaw[i] < 0.0 {
                k = k.min((lo - base) / yaw[i]);
            }
        }
        let k = k.clamp(0.0, 1.0);
        saturated |= k < 1.0;

        let mut out = MixOutput {
            thrust_n: [0.0; 4],
            pw_us: [0.0; 4],
            saturated,
        };
        for i in 0..4 {
            let t = (collective + rp[i] + k * yaw[i]).clamp(lo, hi);
            out.thrust_n[i] = t;
            out.pw_us[i] = 1000.0 * (self.pw_min_ms + t / self.slope_n_per_ms);
        }
        out
    }
}

fn min_max(v: &[f64; 4]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mixer() -> Mixer {
        Mixer::new(&Vehicle::default(), 1080.0)
    }

    #[test]
    fn unsaturated_mix_reproduces_the_wrench() {
        let m = mixer();
        let tau = Vector3::new(0.2, -0.15, 0.03);
        let out = m.mix(9.8, &tau);
        assert!(!out.saturated);
        let (t, got) = m.wrench(&out.thrust_n);
        assert!(
            (t - 9.8).abs() < 1e-12 && (got - tau).norm() < 1e-12,
            "{t} {got}"
        );
    }

    #[test]
    fn signs_follow_eq_9() {
        let m = mixer();
        // Positive roll (right wing down) needs the left rotors 1 and 2 harder.
        let out = m.mix(9.8, &Vector3::new(0.1, 0.0, 0.0));
        assert!(out.thrust_n[0] > out.thrust_n[3] && out.thrust_n[1] > out.thrust_n[2]);
        // Nose up: front rotors 1 and 4 harder.
        let out = m.mix(9.8, &Vector3::new(0.0, 0.1, 0.0));
        assert!(out.thrust_n[0] > out.thrust_n[1] && out.thrust_n[3] > out.thrust_n[2]);
        // Positive yaw (nose right) from the counter-clockwise rotors 2 and 4 (eq. 9: +w2², +w4²).
        let out = m.mix(9.8, &Vector3::new(0.0, 0.0, 0.02));
        assert!(out.thrust_n[1] > out.thrust_n[0] && out.thrust_n[3] > out.thrust_n[2]);
    }

    #[test]
    fn non_finite_or_huge_demand_gives_idle_never_nan() {
        let m = mixer();
        for (t, tau) in [
            (f64::NAN, Vector3::zeros()),
            (9.8, Vector3::new(0.0, f64::INFINITY, 0.0)),
            (9.8, Vector3::new(f64::NEG_INFINITY, 0.0, f64::NAN)),
            (f64::MAX, Vector3::new(f64::MAX, -f64::MAX, f64::MAX)),
        ] {
            assert_eq!(m.mix_checked(t, &tau), Err(NonFiniteDemand), "{t} {tau}");
            let out = m.mix(t, &tau);
            assert!(out.saturated);
            assert!(
                out.pw_us.iter().all(|pw| (*pw - 1080.0).abs() < 1e-9),
                "{out:?}"
            );
        }
        // Large but finite demands saturate to finite pulses in range.
        let out = m.mix(1e300, &Vector3::new(1e300, 0.0, -1e300));
        assert!(
            out.pw_us.iter().all(|pw| (1000.0..=2000.0).contains(pw)),
            "{out:?}"
        );
    }

    #[test]
    fn hover_pulse_matches_vehicle_file() {
        let v = Vehicle::default();
        let out = mixer().mix(v.mass_kg * params::GRAVITY_M_S2, &Vector3::zeros());
        for pw in out.pw_us {
            assert!((pw - 1000.0 * v.hover_pw_ms()).abs() < 1e-9, "{pw}");
        }
    }

    #[test]
    fn attitude_wins_over_thrust_and_yaw_gives_way_first() {
        let m = mixer();
        let tau = Vector3::new(0.3, 0.0, 0.0);
        // Full thrust asked with a roll torque: the torque is kept, collective drops.
        let out = m.mix(4.0 * m.max_rotor_thrust_n(), &tau);
        assert!(out.saturated);
        let (t, got) = m.wrench(&out.thrust_n);
        assert!((got.x - 0.3).abs() < 1e-9, "{got}");
        assert!(t < 4.0 * m.max_rotor_thrust_n());
        // A huge yaw demand at hover is cut, roll and thrust stay exact.
        let out = m.mix(9.8, &Vector3::new(0.3, 0.0, 5.0));
        let (t, got) = m.wrench(&out.thrust_n);
        assert!(out.saturated && (t - 9.8).abs() < 1e-9 && (got.x - 0.3).abs() < 1e-9);
        assert!(got.z > 0.0 && got.z < 5.0, "{got}");
        // A roll demand beyond the rotors' range is scaled, never sign-flipped.
        let out = m.mix(9.8, &Vector3::new(50.0, 0.0, 0.0));
        let (_, got) = m.wrench(&out.thrust_n);
        assert!(
            got.x > 1.0
                && out
                    .thrust_n
                    .iter()
                    .all(|t| *t >= 0.0 && *t <= m.max_rotor_thrust_n() + 1e-12)
        );
    }
}
