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
pub const LEARN_MIN_HOVER: f64 = 0.5;
pub const LEARN_MAX_HOVER: f64 = 1.6;
/// A persisted scale is trusted at arming only this close to 1 (relative).
pub const PERSISTED_TOLERANCE: f64 = 0.15;
/// Time constant of the fast ratio the motor-fault test watches, s (above the motor lag).
pub const FAULT_TAU_S: f64 = 0.05;
/// A fast ratio this far (relative) from the learned scale is a lost rotor, not a battery.
pub const FAULT_DEPARTURE: f64 = 0.2;
/// ... for this long, s: a thrust step's motor-lag transient is over sooner.
pub const FAULT_HOLD_S: f64 = 0.2;
/// The fault test is armed after this much learning, s: until then the scale may still be
/// far from the rotors' true ratio (a weak battery at take-off).
pub const FAULT_ARMED_AFTER_S: f64 = 3.0 * TAU_S;

/// What the flight core knows about the vehicle this tick (filled by the core, see
/// [`ThrustScale::learn`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LearnGate {
    /// Take-off detected since this arming and no touchdown since. Not `armed`: on the
    /// ground the accelerometer reads g whatever the rotors give, so it teaches g/command.
    pub in_flight: bool,
    /// The mixer pinned a motor at a bound last tick: the thrust given is not the command.
    pub saturated: bool,
    /// The motors were cut (kill): frozen until the next arming.
    pub killed: bool,
    /// The core suspects a motor (e.g. an output error): frozen until the next arming.
    pub motor_fault: bool,
}

/// One tick's measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustSample {
    /// Collective thrust sent to the mixer last tick, N.
    pub commanded_n: f64,
    /// Calibrated accelerometer's body-z reading, m/s² (FRD, −g at hover).
    pub specific_force_z_body_m_s2: f64,
    pub mass_kg: f64,
    pub dt_s: f64,
}

/// Why the learner stopped learning until the next arming.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Freeze {
    Killed,
    /// From the core ([`LearnGate::motor_fault`]).
    MotorFaultReported,
    /// The rotors' fast ratio left the learned scale by more than [`FAULT_DEPARTURE`] for
    /// [`FAULT_HOLD_S`]: a battery never sags that fast, a lost rotor does. The scale is
    /// back at its value from before the departure.
    ThrustDropped,
}

/// What one [`ThrustScale::learn`] tick did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    Learned,
    /// Not learning this tick; the filters restart on the next good tick.
    NotInFlight,
    Saturated,
    /// The command is outside [LEARN_MIN_HOVER, LEARN_MAX_HOVER] × hover.
    CommandOutsideBand,
    /// The fast ratio is departing from the scale (possible motor fault): paused.
    Departing,
    Frozen(Freeze),
    /// A NaN, infinite or negative input: refused, the state is unchanged.
    NonFiniteInput,
    /// The ratio asked for `wanted`, outside [MIN_SCALE, MAX_SCALE]; the scale is held at the
    /// bound. The core raises the failsafe event "thrust scale out of band".
    OutOfBand {
        wanted: f64,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThrustScale {
    /// Real thrust per commanded thrust, 1 while nothing is learned.
    scale: f64,
    commanded_n: f64,
    measured_n: f64,
    fast_commanded_n: f64,
    fast_measured_n: f64,
    primed: bool,
    /// Seconds of learning since arming (arms the fault test).
    learned_s: f64,
    /// Seconds the fast ratio has been departing, and the scale before it began.
    departing_s: f64,
    scale_before_departure: f64,
    frozen: Option<Freeze>,
}

impl Default for ThrustScale {
    fn default() -> Self {
        ThrustScale {
            scale: 1.0,
            commanded_n: 0.0,
            measured_n: 0.0,
            fast_commanded_n: 0.0,
            fast_measured_n: 0.0,
            primed: false,
            learned_s: 0.0,
            departing_s: 0.0,
            scale_before_departure: 1.0,
            frozen: None,
        }
    }
}

impl ThrustScale {
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Why learning is frozen until the next arming, if it is.
    pub fn frozen(&self) -> Option<Freeze> {
        self.frozen
    }

    /// Call at every arming: the scale restarts at 1, or at `persisted` (a scale saved from
    /// an earlier flight) if it is within ±[`PERSISTED_TOLERANCE`] of 1; freezes are cleared.
    pub fn arm(&mut self, persisted: Option<f64>) {
        let start = persisted
            .filter(|p| (p - 1.0).abs() <= PERSISTED_TOLERANCE)
            .unwrap_or(1.0);
        *self = ThrustScale {
            scale: start,
            scale_before_departure: start,
            ..ThrustScale::default()
        };
    }

    /// One tick. Learns only with `gate.in_flight`, unsaturated, with the command in the
    /// learning band and the learner not frozen; see [`Outcome`].
    pub fn learn(&mut self, s: &ThrustSample, gate: &LearnGate) -> Outcome {
        let hover_n = s.mass_kg * params::GRAVITY_M_S2;
        let measured_n = -s.mass_kg * s.specific_force_z_body_m_s2;
        // Explicit: clamp and comparisons pass NaN, which would latch the scale for good.
        if !(s.dt_s.is_finite()
            && s.dt_s >= 0.0
            && s.commanded_n.is_finite()
            && hover_n.is_finite()
            && hover_n > 0.0
            && measured_n.is_finite())
        {
            return Outcome::NonFiniteInput;
        }
        if self.frozen.is_none() {
            if gate.killed {
                self.frozen = Some(Freeze::Killed);
            } else if gate.motor_fault {
                self.frozen = Some(Freeze::MotorFaultReported);
            }
        }
        if let Some(f) = self.frozen {
            self.primed = false;
            return Outcome::Frozen(f);
        }
        let idle = if !gate.in_flight {
            Some(Outcome::NotInFlight)
        } else if gate.saturated {
            Some(Outcome::Saturated)
        } else if !(LEARN_MIN_HOVER * hover_n..=LEARN_MAX_HOVER * hover_n).contains(&s.commanded_n)
        {
            Some(Outcome::CommandOutsideBand)
        } else {
            None
        };
        if let Some(idle) = idle {
            self.primed = false;
            self.departing_s = 0.0;
            return idle;
        }
        if !self.primed {
            // Start from the current scale's prediction so a restart does not jump.
            self.commanded_n = s.commanded_n;
            self.measured_n = s.commanded_n * self.scale;
            self.fast_commanded_n = s.commanded_n;
            self.fast_measured_n = s.commanded_n * self.scale;
            self.primed = true;
        }
        let fast = (s.dt_s / FAULT_TAU_S).min(1.0);
        self.fast_commanded_n += fast * (s.commanded_n - self.fast_commanded_n);
        self.fast_measured_n += fast * (measured_n - self.fast_measured_n);
        let fast_ratio = self.fast_measured_n / self.fast_commanded_n;
        // Pinned at a bound the ratio departs by definition; OutOfBand reports that instead.
        let pinned = self.scale <= MIN_SCALE || self.scale >= MAX_SCALE;
        if !pinned
            && self.learned_s >= FAULT_ARMED_AFTER_S
            && (fast_ratio / self.scale - 1.0).abs() > FAULT_DEPARTURE
        {
            if self.departing_s == 0.0 {
                self.scale_before_departure = self.scale;
            }
            self.departing_s += s.dt_s;
            if self.departing_s >= FAULT_HOLD_S {
                self.scale = self.scale_before_departure;
                self.frozen = Some(Freeze::ThrustDropped);
                return Outcome::Frozen(Freeze::ThrustDropped);
            }
            return Outcome::Departing;
        }
        self.departing_s = 0.0;
        let a = (s.dt_s / TAU_S).min(1.0);
        self.commanded_n += a * (s.commanded_n - self.commanded_n);
        self.measured_n += a * (measured_n - self.measured_n);
        self.learned_s += s.dt_s;
        let ratio = self.measured_n / self.commanded_n;
        let wanted = self.scale + a * (ratio - self.scale);
        self.scale = wanted.clamp(MIN_SCALE, MAX_SCALE);
        if wanted == self.scale {
            Outcome::Learned
        } else {
            Outcome::OutOfBand { wanted }
        }
    }

    /// Compatibility with the old call: `airborne` as [`LearnGate::in_flight`], no kill or
    /// fault input. The core should call [`ThrustScale::arm`] and [`ThrustScale::learn`].
    pub fn update(
        &mut self,
        commanded_n: f64,
        specific_force_z_body_m_s2: f64,
        mass_kg: f64,
        dt_s: f64,
        airborne: bool,
        saturated: bool,
    ) -> Outcome {
        self.learn(
            &ThrustSample {
                commanded_n,
                specific_force_z_body_m_s2,
                mass_kg,
                dt_s,
            },
            &LearnGate {
                in_flight: airborne,
                saturated,
                ..LearnGate::default()
            },
        )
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

#[cfg(test)]
mod gated {
    use super::*;

    const M: f64 = 1.0;
    const G: f64 = params::GRAVITY_M_S2;
    const DT: f64 = 1e-3;

    fn sample(commanded_n: f64, f_z: f64) -> ThrustSample {
        ThrustSample {
            commanded_n,
            specific_force_z_body_m_s2: f_z,
            mass_kg: M,
            dt_s: DT,
        }
    }

    const FLYING: LearnGate = LearnGate {
        in_flight: true,
        saturated: false,
        killed: false,
        motor_fault: false,
    };

    /// Hovering on rotors that give `real(t)` N per N commanded, vibration on the reading;
    /// the last outcome.
    fn hover(est: &mut ThrustScale, seconds: f64, real: impl Fn(f64) -> f64) -> Outcome {
        let mut last = Outcome::NotInFlight;
        for i in 0..(seconds / DT) as usize {
            let cmd = est.command_for(M * G);
            let vibration = 0.8 * (i as f64 * 0.37).sin();
            let f_z = -(real(i as f64 * DT) * cmd) / M + vibration;
            last = est.learn(&sample(cmd, f_z), &FLYING);
        }
        last
    }

    #[test]
    fn sitting_on_the_ground_before_take_off_learns_nothing() {
        for fraction in [0.55, 0.7, 0.9] {
            let mut est = ThrustScale::default();
            est.arm(None);
            let ground = LearnGate {
                in_flight: false,
                ..FLYING
            };
            for _ in 0..5000 {
                // The ground holds the vehicle: the accelerometer reads −g whatever the rotors do.
                let out = est.learn(&sample(fraction * M * G, -G), &ground);
                assert_eq!(out, Outcome::NotInFlight);
            }
            assert!(
                (est.scale() - 1.0).abs() < 1e-9,
                "{fraction}: {}",
                est.scale()
            );
            // The same ticks with the old `armed` flag teach g/command (1.41 at 0.7 × hover).
            let mut wrong = ThrustScale::default();
            for _ in 0..5000 {
                wrong.learn(&sample(fraction * M * G, -G), &FLYING);
            }
            assert!(wrong.scale() > 1.1, "{fraction}: {}", wrong.scale());
        }
    }

    #[test]
    fn a_motor_out_freezes_the_scale_where_it_was() {
        let mut est = ThrustScale::default();
        est.arm(None);
        assert_eq!(hover(&mut est, 10.0, |_| 1.0), Outcome::Learned);
        let before = est.scale();
        // One rotor of four lost with the command in band and the mixer not saturated.
        let out = hover(&mut est, 5.0, |_| 0.75);
        assert_eq!(out, Outcome::Frozen(Freeze::ThrustDropped));
        assert_eq!(est.frozen(), Some(Freeze::ThrustDropped));
        // Claim: frozen within 2 % (measured: the value from before the drop).
        assert!(
            (est.scale() / before - 1.0).abs() < 0.02,
            "{before} -> {}",
            est.scale()
        );
        // Still frozen when the thrust comes back, until the next arming.
        assert!(matches!(hover(&mut est, 2.0, |_| 1.0), Outcome::Frozen(_)));
        est.arm(None);
        assert_eq!(est.frozen(), None);
    }

    #[test]
    fn a_battery_sag_and_thrust_steps_are_learned_not_frozen() {
        let mut est = ThrustScale::default();
        est.arm(None);
        // 20 % sag over a minute.
        hover(&mut est, 60.0, |t| 1.0 - 0.2 * t / 60.0);
        assert_eq!(est.frozen(), None);
        assert!((est.scale() - 0.8).abs() < 0.01, "{}", est.scale());
        // Thrust steps 0.6 ↔ 1.2 × hover through a 30 ms motor lag.
        let mut given_n = est.command_for(M * G) * 0.8;
        for i in 0..10_000 {
            let want = if (i / 500) % 2 == 0 { 0.6 } else { 1.2 };
            let cmd = est.command_for(want * M * G);
            given_n += DT / 0.03 * (0.8 * cmd - given_n);
            est.learn(&sample(cmd, -given_n / M), &FLYING);
        }
        assert_eq!(est.frozen(), None);
        // The motor lag biases the ratio during the steps by a few per cent.
        assert!((est.scale() - 0.8).abs() < 0.03, "{}", est.scale());
    }

    #[test]
    fn a_kill_or_a_reported_motor_fault_freezes() {
        for (gate, why) in [
            (
                LearnGate {
                    killed: true,
                    ..FLYING
                },
                Freeze::Killed,
            ),
            (
                LearnGate {
                    motor_fault: true,
                    ..FLYING
                },
                Freeze::MotorFaultReported,
            ),
        ] {
            let mut est = ThrustScale::default();
            est.arm(None);
            hover(&mut est, 5.0, |_| 0.9);
            let before = est.scale();
            assert_eq!(
                est.learn(&sample(M * G, -0.5 * G), &gate),
                Outcome::Frozen(why)
            );
            assert_eq!(hover(&mut est, 3.0, |_| 0.7), Outcome::Frozen(why));
            assert_eq!(est.scale(), before);
        }
    }

    #[test]
    fn arming_after_a_bad_flight_starts_at_one_or_a_trusted_persisted_scale() {
        let mut est = ThrustScale::default();
        est.arm(None);
        // Hovering at 0.6 the command reaches the band's top near 0.625.
        hover(&mut est, 20.0, |_| 0.6);
        assert!(est.scale() < 0.65, "{}", est.scale());
        est.arm(None);
        assert_eq!(est.scale(), 1.0);
        assert_eq!(est.command_for(M * G), M * G);
        for (persisted, start) in [
            (Some(0.6), 1.0),
            (Some(0.9), 0.9),
            (Some(1.15), 1.15),
            (Some(1.2), 1.0),
            (Some(f64::NAN), 1.0),
        ] {
            hover(&mut est, 2.0, |_| 0.6);
            est.arm(persisted);
            assert_eq!(est.scale(), start, "{persisted:?}");
        }
    }

    #[test]
    fn non_finite_or_negative_input_is_refused_and_leaves_the_state_unchanged() {
        let mut est = ThrustScale::default();
        est.arm(None);
        hover(&mut est, 2.0, |_| 0.9);
        let before = est;
        for s in [
            ThrustSample {
                dt_s: f64::NAN,
                ..sample(M * G, -G)
            },
            ThrustSample {
                dt_s: -1e-3,
                ..sample(M * G, -G)
            },
            ThrustSample {
                dt_s: f64::INFINITY,
                ..sample(M * G, -G)
            },
            sample(f64::NAN, -G),
            sample(M * G, f64::NEG_INFINITY),
            ThrustSample {
                mass_kg: f64::NAN,
                ..sample(M * G, -G)
            },
        ] {
            assert_eq!(est.learn(&s, &FLYING), Outcome::NonFiniteInput, "{s:?}");
            assert_eq!(est, before, "{s:?}");
        }
        assert_eq!(hover(&mut est, 1.0, |_| 0.9), Outcome::Learned);
        assert!(est.scale().is_finite());
    }

    #[test]
    fn a_ratio_beyond_the_band_is_reported_out_of_band() {
        let mut est = ThrustScale::default();
        est.arm(None);
        let Outcome::OutOfBand { wanted } = hover(&mut est, 5.0, |_| 3.0) else {
            panic!("not reported");
        };
        assert!(wanted > MAX_SCALE, "{wanted}");
        assert_eq!(est.scale(), MAX_SCALE);
        est.arm(None);
        // A fixed in-band command: hovering at MIN_SCALE would leave the learning band.
        let mut last = Outcome::NotInFlight;
        for _ in 0..10_000 {
            last = est.learn(&sample(0.9 * M * G, -0.4 * 0.9 * G), &FLYING);
        }
        assert!(
            matches!(last, Outcome::OutOfBand { wanted } if wanted < MIN_SCALE),
            "{last:?}"
        );
        assert_eq!(est.scale(), MIN_SCALE);
    }
}
