//! Sensor models: MPU-9250-like gyro, accelerometer and magnetometer, a downward LIDAR,
//! a position source and a FrSky transmitter, each at its own rate, with fault switches.
//!
//! Frames: readings are body FRD unless named `_ned`. Noise draws come from seeded RNGs,
//! one per sensor, so a run is reproducible and switching one sensor off does not change
//! the others' noise.

use crate::motor::period_ns;
use crate::rigid_body::RigidBodyState;
use autopilot::{ImuSample, PositionFix, RcInput};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;

/// RC frames per second from the receiver.
pub const RC_RATE_HZ: f64 = 50.0;

/// The transmitter at rest: sticks centred, throttle low, switch at ARM.
pub const RC_DEFAULT_CHANNELS_US: [u16; RcInput::COUNT] =
    RcInput::five([1500, 1500, 1500, 1000, 2000]).channels_us;

/// Channel 5 in the kill position, µs.
pub const RC_SWITCH_KILL_US: u16 = 1000;

/// Fault switches. A lost source stays `None` in [`autopilot::Sensors`] while the switch
/// is on; its model keeps running, so it comes back on schedule.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Faults {
    pub imu_lost: bool,
    pub lidar_lost: bool,
    pub position_lost: bool,
    /// The companion's vision and flow (`vision lost`, `flow lost`).
    pub vision_lost: bool,
    pub flow_lost: bool,
    pub rc_lost: bool,
    /// The pilot flips the arm/kill switch (channel 5) to kill, 1000 µs.
    pub rc_kill: bool,
}

/// What the sensors see at one instant.
#[derive(Clone, Copy, Debug)]
pub struct SensorTruth {
    pub state: RigidBodyState,
    /// Acceleration minus gravity, NED, m/s².
    pub specific_force_ned_m_s2: Vector3<f64>,
    /// Rotor speeds, rad/s.
    pub rotor_omega_rad_s: [f64; 4],
    /// Rotor angles, rad.
    pub rotor_phase_rad: [f64; 4],
    /// Spin directions, +1 clockwise from above.
    pub rotor_spin: [f64; 4],
}

/// Which error sources are on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorErrors {
    /// White noise, bias random walk and rotor vibration.
    pub noise: bool,
    /// The vehicle file's constant gyro and accelerometer biases and the magnetometer's
    /// hard- and soft-iron distortion.
    pub offsets: bool,
}

/// A fixed-rate sample clock in integer nanoseconds.
#[derive(Clone, Copy, Debug)]
struct Schedule {
    period_ns: u64,
    next_ns: u64,
}

impl Schedule {
    fn new(rate_hz: f64) -> Self {
        let period_ns = period_ns(rate_hz);
        // A zero rate never fires, not even at t = 0.
        let next_ns = if period_ns == u64::MAX { u64::MAX } else { 0 };
        Schedule { period_ns, next_ns }
    }

    /// Whether a sample is due at `now_ns`; if so the clock moves past `now_ns`, dropping
    /// any samples a slow caller missed.
    fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        let missed = (now_ns - self.next_ns) / self.period_ns;
        self.next_ns = self
            .next_ns
            .saturating_add((missed + 1).saturating_mul(self.period_ns));
        true
    }
}

fn gaussian3(rng: &mut StdRng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// Gyro, accelerometer and magnetometer.
#[derive(Debug)]
pub struct Imu {
    gyro_noise_rad_s: f64,
    gyro_walk: f64,
    accel_noise_m_s2: f64,
    accel_walk: f64,
    mag_noise: f64,
    mag_field_ned: Vector3<f64>,
    mag_hard_iron: Vector3<f64>,
    mag_soft_iron: Matrix3<f64>,
    vibration_m_s2: f64,
    gyro_vibration_rad_s: f64,
    omega_max_rad_s: f64,
    gyro_bias_rad_s: Vector3<f64>,
    accel_bias_m_s2: Vector3<f64>,
    /// Body → sensor: the board's mounting tilt (vehicle file `imu_tilt_deg`).
    body_to_sensor: Rotation3<f64>,
    last_sample_ns: Option<u64>,
    noise: bool,
    rng: StdRng,
}

impl Imu {
    pub fn new(vehicle: &params::Vehicle, errors: SensorErrors, seed: u64) -> Self {
        let s = &vehicle.sensors;
        let (gyro_bias, accel_bias, hard, soft) = if errors.offsets {
            (
                Vector3::from(s.gyro_bias_rad_s),
                Vector3::from(s.accel_bias_m_s2),
                Vector3::from(s.mag_hard_iron),
                Matrix3::from_fn(|r, c| s.mag_soft_iron[r][c]),
            )
        } else {
            (
                Vector3::zeros(),
                Vector3::zeros(),
                Vector3::zeros(),
                Matrix3::identity(),
            )
        };
        Imu {
            gyro_noise_rad_s: s.gyro_noise_rad_s,
            gyro_walk: s.gyro_bias_walk_rad_s2,
            accel_noise_m_s2: s.accel_noise_m_s2,
            accel_walk: s.accel_bias_walk_m_s3,
            mag_noise: s.mag_noise,
            mag_field_ned: Vector3::from(s.mag_field_ned),
            mag_hard_iron: hard,
            mag_soft_iron: soft,
            vibration_m_s2: s.vibration_m_s2,
            gyro_vibration_rad_s: s.gyro_vibration_rad_s,
            omega_max_rad_s: vehicle.motor.omega_max_rad_s,
            gyro_bias_rad_s: gyro_bias,
            accel_bias_m_s2: accel_bias,
            body_to_sensor: Rotation3::from_euler_angles(
                s.imu_tilt_deg[0].to_radians(),
                s.imu_tilt_deg[1].to_radians(),
                0.0,
            )
            .inverse(),
            last_sample_ns: None,
            noise: errors.noise,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// The gyro's bias now, rad/s, body.
    pub fn gyro_bias_rad_s(&self) -> Vector3<f64> {
        self.gyro_bias_rad_s
    }

    /// The accelerometer's bias now, m/s², body.
    pub fn accel_bias_m_s2(&self) -> Vector3<f64> {
        self.accel_bias_m_s2
    }

    /// One sample at `now_ns`; the magnetometer is read only when `with_mag`.
    pub fn sample(&mut self, now_ns: u64, truth: &SensorTruth, with_mag: bool) -> ImuSample {
        let dt_s = self
            .last_sample_ns
            .map_or(0.0, |last| now_ns.saturating_sub(last) as f64 * 1e-9);
        self.last_sample_ns = Some(now_ns);
        if self.noise && dt_s > 0.0 {
            // Random walk: the bias's standard deviation grows as walk·√t.
            let root_dt = dt_s.sqrt();
            self.gyro_bias_rad_s += gaussian3(&mut self.rng) * (self.gyro_walk * root_dt);
            self.accel_bias_m_s2 += gaussian3(&mut self.rng) * (self.accel_walk * root_dt);
        }
        // The board sees the body's vectors turned by its mounting.
        let to_body = self.body_to_sensor * truth.state.attitude.inverse().to_rotation_matrix();
        let mut gyro = self.body_to_sensor * truth.state.rate_rad_s + self.gyro_bias_rad_s;
        let mut accel = to_body * truth.specific_force_ned_m_s2 + self.accel_bias_m_s2;
        if self.noise {
            gyro += gaussian3(&mut self.rng) * self.gyro_noise_rad_s;
            accel += gaussian3(&mut self.rng) * self.accel_noise_m_s2;
            let (vib_accel, vib_gyro) = self.vibration(truth);
            accel += vib_accel;
            gyro += vib_gyro;
        }
        let mag = with_mag.then(|| {
            let mut m = self.mag_soft_iron * (to_body * self.mag_field_ned) + self.mag_hard_iron;
            if self.noise {
                m += gaussian3(&mut self.rng) * self.mag_noise;
            }
            m
        });
        ImuSample {
            gyro_rad_s: gyro,
            accel_m_s2: accel,
            mag,
        }
    }

    /// Rotor vibration, body: each rotor adds a sinusoid at its own rotation frequency
    /// with amplitude ∝ (ω/ω_max)². On the accelerometer, an axial (z) part at full
    /// amplitude and the in-plane rotating imbalance at half; on the gyro, a rocking
    /// about x and y.
    fn vibration(&self, truth: &SensorTruth) -> (Vector3<f64>, Vector3<f64>) {
        let mut accel = Vector3::zeros();
        let mut gyro = Vector3::zeros();
        for i in 0..4 {
            let speed = truth.rotor_omega_rad_s[i] / self.omega_max_rad_s;
            let scale = speed * speed;
            if scale == 0.0 {
                continue;
            }
            let (sin, cos) = truth.rotor_phase_rad[i].sin_cos();
            let spin = truth.rotor_spin[i];
            accel += Vector3::new(0.5 * cos, 0.5 * spin * sin, sin) * (self.vibration_m_s2 * scale);
            gyro += Vector3::new(sin, spin * cos, 0.0) * (self.gyro_vibration_rad_s * scale);
        }
        (accel, gyro)
    }
}

/// A downward rangefinder along body +z over flat ground.
#[derive(Debug)]
pub struct Lidar {
    noise_m: f64,
    max_range_m: f64,
    min_cos_tilt: f64,
    noise: bool,
    rng: StdRng,
}

impl Lidar {
    pub fn new(vehicle: &params::Vehicle, errors: SensorErrors, seed: u64) -> Self {
        let s = &vehicle.sensors;
        Lidar {
            noise_m: s.lidar_noise_m,
            max_range_m: s.lidar_max_m,
            min_cos_tilt: s.lidar_max_tilt_deg.to_radians().cos(),
            noise: errors.noise,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Slant range to the ground, m: altitude / cos(tilt), plus noise; `None` past the
    /// maximum range or tilt. Resting on the ground it reads about 0 (never negative).
    pub fn sample(&mut self, truth: &SensorTruth) -> Option<f64> {
        // cos(tilt) is the NED z component of the body z axis.
        let cos_tilt = (truth.state.attitude * Vector3::z()).z;
        if cos_tilt < self.min_cos_tilt {
            return None;
        }
        let alt_m = (-truth.state.pos_ned_m.z).max(0.0);
        let mut range_m = alt_m / cos_tilt;
        if self.noise {
            range_m += self.noise_m * self.rng.sample::<f64, _>(StandardNormal);
        }
        (range_m <= self.max_range_m).then_some(range_m.max(0.0))
    }
}

/// A position source (GPS, motion capture): NED position and velocity with white noise.
#[derive(Debug)]
pub struct PositionSource {
    pos_noise_m: f64,
    vel_noise_m_s: f64,
    noise: bool,
    rng: StdRng,
}

impl PositionSource {
    pub fn new(vehicle: &params::Vehicle, errors: SensorErrors, seed: u64) -> Self {
        PositionSource {
            pos_noise_m: vehicle.sensors.position_noise_m,
            vel_noise_m_s: vehicle.sensors.velocity_noise_m_s,
            noise: errors.noise,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn sample(&mut self, truth: &SensorTruth) -> PositionFix {
        let mut fix = PositionFix {
            pos_ned_m: truth.state.pos_ned_m,
            vel_ned_m_s: truth.state.vel_ned_m_s,
            quality: None,
        };
        if self.noise {
            fix.pos_ned_m += gaussian3(&mut self.rng) * self.pos_noise_m;
            fix.vel_ned_m_s += gaussian3(&mut self.rng) * self.vel_noise_m_s;
        }
        fix
    }
}

/// Every sensor with its sample clock.
#[derive(Debug)]
pub struct SensorSuite {
    pub imu: Imu,
    pub lidar: Lidar,
    pub position: PositionSource,
    /// The transmitter's channels, µs: roll, pitch, yaw, throttle, switch.
    pub rc_channels_us: [u16; RcInput::COUNT],
    imu_clock: Schedule,
    mag_clock: Schedule,
    lidar_clock: Schedule,
    position_clock: Schedule,
    rc_clock: Schedule,
}

impl SensorSuite {
    pub fn new(vehicle: &params::Vehicle, errors: SensorErrors, seed: u64) -> Self {
        // Distinct, well-mixed seeds per sensor (seed_from_u64 scrambles them further).
        let sub_seed = |k: u64| seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let s = &vehicle.sensors;
        SensorSuite {
            imu: Imu::new(vehicle, errors, sub_seed(1)),
            lidar: Lidar::new(vehicle, errors, sub_seed(2)),
            position: PositionSource::new(vehicle, errors, sub_seed(3)),
            rc_channels_us: RC_DEFAULT_CHANNELS_US,
            imu_clock: Schedule::new(s.imu_rate_hz),
            mag_clock: Schedule::new(s.mag_rate_hz),
            lidar_clock: Schedule::new(s.lidar_rate_hz),
            position_clock: Schedule::new(s.position_rate_hz),
            rc_clock: Schedule::new(RC_RATE_HZ),
        }
    }

    /// The samples due at `now_ns`; the rest are `None`. Call it at most once per instant:
    /// a sample taken is not returned again.
    pub fn sample(
        &mut self,
        now_ns: u64,
        truth: &SensorTruth,
        faults: &Faults,
    ) -> autopilot::Sensors {
        let imu = if self.imu_clock.due(now_ns) {
            let with_mag = self.mag_clock.due(now_ns);
            let sample = self.imu.sample(now_ns, truth, with_mag);
            (!faults.imu_lost).then_some(sample)
        } else {
            None
        };
        let lidar_range_m = if self.lidar_clock.due(now_ns) {
            let range = self.lidar.sample(truth);
            range.filter(|_| !faults.lidar_lost)
        } else {
            None
        };
        let position = if self.position_clock.due(now_ns) {
            let fix = self.position.sample(truth);
            (!faults.position_lost).then_some(fix)
        } else {
            None
        };
        let rc = if self.rc_clock.due(now_ns) && !faults.rc_lost {
            let mut channels_us = self.rc_channels_us;
            if faults.rc_kill {
                channels_us[RcInput::SWITCH] = RC_SWITCH_KILL_US;
            }
            Some(RcInput { channels_us })
        } else {
            None
        };
        autopilot::Sensors {
            imu,
            lidar_range_m,
            position,
            rc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rigid_body::GRAVITY_M_S2;
    use nalgebra::UnitQuaternion;
    use params::Vehicle;

    const NOISY: SensorErrors = SensorErrors {
        noise: true,
        offsets: true,
    };
    const CLEAN: SensorErrors = SensorErrors {
        noise: false,
        offsets: false,
    };
    const BIASED: SensorErrors = SensorErrors {
        noise: false,
        offsets: true,
    };

    fn resting() -> SensorTruth {
        SensorTruth {
            state: RigidBodyState::default(),
            specific_force_ned_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            rotor_omega_rad_s: [0.0; 4],
            rotor_phase_rad: [0.0; 4],
            rotor_spin: [1.0, -1.0, 1.0, -1.0],
        }
    }

    fn std_dev(xs: &[f64]) -> f64 {
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
    }

    #[test]
    fn white_noise_has_the_configured_standard_deviation() {
        let v = Vehicle::default();
        let mut imu = Imu::new(&v, NOISY, 11);
        let truth = resting();
        let n = 20_000;
        let (mut gx, mut az) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            let s = imu.sample(k as u64 * 1_000_000, &truth, false);
            gx.push(s.gyro_rad_s.x);
            az.push(s.accel_m_s2.z);
        }
        let (g_std, a_std) = (std_dev(&gx), std_dev(&az));
        println!(
            "gyro std {g_std:.5} rad/s (cfg {}), accel std {a_std:.5} m/s² (cfg {})",
            v.sensors.gyro_noise_rad_s, v.sensors.accel_noise_m_s2
        );
        assert!(
            (g_std / v.sensors.gyro_noise_rad_s - 1.0).abs() < 0.1,
            "gyro std {g_std}"
        );
        assert!(
            (a_std / v.sensors.accel_noise_m_s2 - 1.0).abs() < 0.1,
            "accel std {a_std}"
        );
    }

    #[test]
    fn bias_walk_grows_as_root_t() {
        let v = Vehicle::default();
        let truth = resting();
        let runs = 300;
        let (mut at_1s, mut at_4s) = (Vec::new(), Vec::new());
        for seed in 0..runs {
            let mut imu = Imu::new(&v, NOISY, 1000 + seed);
            let start = imu.gyro_bias_rad_s();
            // Sampled at 100 Hz: the walk uses the time between samples.
            for k in 0..=400u64 {
                imu.sample(k * 10_000_000, &truth, false);
                if k == 100 || k == 400 {
                    let d = imu.gyro_bias_rad_s() - start;
                    let out = if k == 100 { &mut at_1s } else { &mut at_4s };
                    out.extend_from_slice(d.as_slice());
                }
            }
        }
        let rms = |xs: &[f64]| (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt();
        let (s1, s4) = (rms(&at_1s), rms(&at_4s));
        let walk = v.sensors.gyro_bias_walk_rad_s2;
        println!("bias spread {s1:.3e} at 1 s, {s4:.3e} at 4 s (walk {walk:e}/√s)");
        assert!((s1 / walk - 1.0).abs() < 0.15, "spread at 1 s {s1}");
        assert!((s4 / (2.0 * walk) - 1.0).abs() < 0.15, "spread at 4 s {s4}");
        assert!((s4 / s1 - 2.0).abs() < 0.3, "ratio {}", s4 / s1);
    }

    #[test]
    fn accelerometer_at_rest_reads_minus_g_plus_bias() {
        let v = Vehicle::default();
        let mut imu = Imu::new(&v, BIASED, 1);
        let s = imu.sample(0, &resting(), true);
        let expected =
            Vector3::new(0.0, 0.0, -GRAVITY_M_S2) + Vector3::from(v.sensors.accel_bias_m_s2);
        assert!(
            (s.accel_m_s2 - expected).norm() < 1e-12,
            "{:?}",
            s.accel_m_s2
        );
        assert!((s.gyro_rad_s - Vector3::from(v.sensors.gyro_bias_rad_s)).norm() < 1e-15);
    }

    #[test]
    fn magnetometer_applies_soft_then_hard_iron() {
        let v = Vehicle::default();
        let yawed = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let truth = SensorTruth {
            state: RigidBodyState {
                attitude: yawed,
                ..Default::default()
            },
            ..resting()
        };
        // Facing east the north field lies along body −y.
        let field_body = Vector3::new(0.0, -0.5, 0.866);

        let mut clean = Imu::new(&v, CLEAN, 1);
        let m = clean.sample(0, &truth, true).mag.unwrap();
        assert!((m - field_body).norm() < 1e-12, "clean {m:?}");

        let mut distorted = Imu::new(&v, BIASED, 1);
        let m = distorted.sample(0, &truth, true).mag.unwrap();
        let soft = v.sensors.mag_soft_iron;
        let hard = v.sensors.mag_hard_iron;
        for r in 0..3 {
            let expected: f64 = (0..3).map(|c| soft[r][c] * field_body[c]).sum::<f64>() + hard[r];
            assert!(
                (m[r] - expected).abs() < 1e-12,
                "axis {r}: {} vs {expected}",
                m[r]
            );
        }
        // Row 0 of the soft iron: 1.03·0 + 0.02·(−0.5) + 0 + 0.12 = 0.11.
        assert!((m.x - 0.11).abs() < 1e-12);
    }

    #[test]
    fn lidar_reads_altitude_over_cos_tilt_within_its_limits() {
        let v = Vehicle::default();
        let mut lidar = Lidar::new(&v, CLEAN, 1);
        let at = |alt: f64, roll_deg: f64, pitch_deg: f64| SensorTruth {
            state: RigidBodyState {
                attitude: UnitQuaternion::from_euler_angles(
                    roll_deg.to_radians(),
                    pitch_deg.to_radians(),
                    0.3,
                ),
                ..RigidBodyState::hovering_at(alt)
            },
            ..resting()
        };
        let r = lidar.sample(&at(3.0, 0.0, 0.0)).unwrap();
        assert!((r - 3.0).abs() < 1e-12);
        let r = lidar.sample(&at(3.0, 30.0, 0.0)).unwrap();
        assert!(
            (r - 3.0 / 30f64.to_radians().cos()).abs() < 1e-12,
            "range {r}"
        );
        let r = lidar.sample(&at(3.0, 20.0, 25.0)).unwrap();
        let cos_tilt = 20f64.to_radians().cos() * 25f64.to_radians().cos();
        assert!((r - 3.0 / cos_tilt).abs() < 1e-12, "range {r}");
        assert_eq!(lidar.sample(&at(3.0, 65.0, 0.0)), None);
        assert_eq!(lidar.sample(&at(41.0, 0.0, 0.0)), None);
        assert_eq!(lidar.sample(&resting()), Some(0.0));

        let mut noisy = Lidar::new(&v, NOISY, 2);
        let ranges: Vec<f64> = (0..5000)
            .map(|_| noisy.sample(&at(3.0, 0.0, 0.0)).unwrap())
            .collect();
        let s = std_dev(&ranges);
        assert!(
            (s / v.sensors.lidar_noise_m - 1.0).abs() < 0.1,
            "lidar std {s}"
        );
        let on_ground = (0..100)
            .map(|_| noisy.sample(&resting()).unwrap())
            .fold(0.0, f64::max);
        assert!(on_ground < 0.05, "on the ground it read {on_ground} m");
    }

    #[test]
    fn vibration_shows_at_the_rotor_frequency_in_the_accelerometer() {
        let v = Vehicle::default();
        let mut sim = crate::Sim::new(&v, crate::SimConfig::default());
        sim.set_state(RigidBodyState::hovering_at(10.0));
        let hover = [v.hover_pw_ms() * 1000.0; 4];
        sim.set_motors_steady(hover);
        let rotor_hz = sim.motor_omega_rad_s()[0] / std::f64::consts::TAU;
        let n = 2000;
        let mut az = Vec::with_capacity(n);
        for _ in 0..n {
            az.push(sim.sensors().imu.unwrap().accel_m_s2.z);
            sim.set_motor_pw_us(hover);
            sim.advance(0.001);
        }
        let mean = az.iter().sum::<f64>() / n as f64;
        // DFT magnitude in 0.5 Hz bins from 5 Hz to Nyquist.
        let (mut best_hz, mut best_mag) = (0.0, 0.0);
        let mut total = 0.0;
        let bins = (5 * 2..=500 * 2).map(|k| k as f64 * 0.5);
        let mut count = 0.0;
        for f in bins {
            let (mut re, mut im) = (0.0, 0.0);
            for (i, a) in az.iter().enumerate() {
                let (s, c) = (std::f64::consts::TAU * f * i as f64 * 0.001).sin_cos();
                re += (a - mean) * c;
                im -= (a - mean) * s;
            }
            let mag = (re * re + im * im).sqrt() * 2.0 / n as f64;
            total += mag;
            count += 1.0;
            if mag > best_mag {
                (best_hz, best_mag) = (f, mag);
            }
        }
        let median_like = total / count;
        println!("rotor {rotor_hz:.2} Hz; accel z peak {best_mag:.3} m/s² at {best_hz} Hz, mean bin {median_like:.4}");
        assert!(
            (best_hz - rotor_hz).abs() <= 0.5,
            "peak at {best_hz} Hz, rotor {rotor_hz} Hz"
        );
        assert!(best_mag > 20.0 * median_like);
    }
}
