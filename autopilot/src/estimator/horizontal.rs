//! North/east position, velocity and accelerometer bias from the attitude-rotated
//! accelerometer, corrected by delayed measurements (vision, GPS, optical flow).
//!
//! Each axis is a three-state Kalman filter (the axes share no state: the input is already
//! in NED). The bias turns with the vehicle's heading: what it stands for (the estimate's
//! tilt error from the gyro's bias, the accelerometer's own bias) is fixed to the body.
//! Every tick's state and covariance go into a fixed ring ([`HISTORY_LEN`] ticks), with
//! the tick's input. A measurement taken `d` seconds ago is fused into the state of
//! that time, then the ticks since are re-propagated from their stored inputs, re-applying
//! the measurements already fused in that span (kept in a short log), so a slow GPS fix
//! does not undo a faster vision fix. Nothing allocates after [`HorizontalEstimator::new`].
//!
//! Each measurement is gated on its normalised innovation (`ν²/S`, chi-square with one
//! degree of freedom per axis) against the source's gate in sigmas (PX4 EKF2_*_GATE).

use nalgebra::{Matrix3, Vector2, Vector3};

/// Ticks of history: 0.5 s at 1 kHz, 1.3 s at the Pi's 400 Hz.
pub const HISTORY_LEN: usize = 512;
/// Fused measurements remembered for re-propagation.
const LOG_LEN: usize = 96;

/// Which state a measurement observes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Observed {
    Position,
    Velocity,
}

impl Observed {
    fn index(self) -> usize {
        match self {
            Observed::Position => 0,
            Observed::Velocity => 1,
        }
    }
}

/// One measurement of north and east, NED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// When it was taken, µs on the vehicle clock.
    pub time_us: u64,
    pub observed: Observed,
    /// North, east: m or m/s.
    pub value: Vector2<f64>,
    /// Noise variance of each axis, m² or (m/s)².
    pub var: Vector2<f64>,
    /// Innovation gate, sigmas.
    pub gate_sigmas: f64,
}

/// What became of a measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fusion {
    /// Fused: its largest normalised innovation, sigmas (the gate's test ratio's root).
    Fused(f64),
    /// Its innovation was beyond the gate: the largest normalised innovation, sigmas.
    Rejected(f64),
    /// Older than the history.
    TooOld,
    /// A velocity before any position started the filter.
    NotStarted,
    /// Not finite or without a positive variance.
    Invalid,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Axis {
    /// Position m, velocity m/s, accelerometer bias m/s².
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Tick {
    time_us: u64,
    accel_ne_m_s2: Vector2<f64>,
    dt_s: f64,
    /// How far the vehicle turned about NED down over the tick, rad.
    yaw_step_rad: f64,
    /// The state after this tick's prediction and the measurements that belong to it.
    axes: [Axis; 2],
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HorizontalConfig {
    /// White acceleration noise density, m/s²/√Hz.
    pub accel_noise: f64,
    /// Bias random walk, m/s²/√s.
    pub bias_noise: f64,
    /// Initial velocity and bias sigmas, m/s and m/s².
    pub init_vel_sigma_m_s: f64,
    pub init_bias_sigma_m_s2: f64,
}

impl Default for HorizontalConfig {
    fn default() -> Self {
        HorizontalConfig {
            accel_noise: 0.35,
            bias_noise: 0.003,
            init_vel_sigma_m_s: 0.5,
            init_bias_sigma_m_s2: 0.5,
        }
    }
}

pub struct HorizontalEstimator {
    cfg: HorizontalConfig,
    ring: Box<[Tick]>,
    /// Index of the newest tick.
    head: usize,
    /// Ticks held (0: not started).
    len: usize,
    log: [Option<Measurement>; LOG_LEN],
    log_next: usize,
}

fn predict_axis(a: &mut Axis, accel: f64, dt: f64, cfg: &HorizontalConfig) {
    let acc = accel - a.x.z;
    a.x.x += a.x.y * dt + 0.5 * acc * dt * dt;
    a.x.y += acc * dt;
    a.p = predict_covariance(&a.p, dt, cfg.accel_noise, cfg.bias_noise);
}

/// `F P Fᵀ + Q` of a position, velocity, accelerometer-bias axis over `dt` s, with
/// F = [1 dt −dt²/2; 0 1 −dt; 0 0 1] and white acceleration `accel_noise` (m/s²/√Hz) and
/// bias walk `bias_noise` (m/s²/√s), written out on the symmetric P: it runs for every
/// replayed tick of a delayed fusion, where the general product was 12 % of the control
/// tick. The altitude filter's axis is the same model.
pub(super) fn predict_covariance(
    p: &Matrix3<f64>,
    dt: f64,
    accel_noise: f64,
    bias_noise: f64,
) -> Matrix3<f64> {
    let h = 0.5 * dt * dt;
    let (p00, p01, p02) = (p[(0, 0)], p[(0, 1)], p[(0, 2)]);
    let (p11, p12, p22) = (p[(1, 1)], p[(1, 2)], p[(2, 2)]);
    // Rows of F P.
    let (a00, a01, a02) = (
        p00 + dt * p01 - h * p02,
        p01 + dt * p11 - h * p12,
        p02 + dt * p12 - h * p22,
    );
    let (a11, a12) = (p11 - dt * p12, p12 - dt * p22);
    let qa = accel_noise * accel_noise;
    let n00 = a00 + dt * a01 - h * a02 + qa * dt * dt * dt / 3.0;
    let n01 = a01 - dt * a02 + qa * h;
    let n11 = a11 - dt * a12 + qa * dt;
    let n22 = p22 + bias_noise * bias_noise * dt;
    Matrix3::new(n00, n01, a02, n01, n11, a12, a02, a12, n22)
}

/// Turns the NED bias with the body by `yaw_step_rad`. Only the mean turns: the axes keep
/// no cross-covariance, and both axes' bias variances are alike under the sources we fuse
/// (the same noise north and east), so turning the variances would change nothing.
fn turn_bias(axes: &mut [Axis; 2], yaw_step_rad: f64) {
    if yaw_step_rad == 0.0 {
        return;
    }
    let (s, c) = yaw_step_rad.sin_cos();
    let (n, e) = (axes[0].x.z, axes[1].x.z);
    axes[0].x.z = c * n - s * e;
    axes[1].x.z = s * n + c * e;
}

/// The normalised innovation squared of observing state `i` as `z` with variance `var`.
fn nis(a: &Axis, i: usize, z: f64, var: f64) -> f64 {
    let nu = z - a.x[i];
    nu * nu / (a.p[(i, i)] + var)
}

fn update_axis(a: &mut Axis, i: usize, z: f64, var: f64) {
    let s = a.p[(i, i)] + var;
    if s.is_nan() || s <= 0.0 {
        return;
    }
    let nu = z - a.x[i];
    let col: Vector3<f64> = a.p.column(i).into_owned();
    let k = col / s;
    a.x += k * nu;
    // Joseph-free form is fine for a scalar update with a symmetric P; re-symmetrise.
    a.p -= k * col.transpose();
    a.p = 0.5 * (a.p + a.p.transpose());
}

impl HorizontalEstimator {
    pub fn new(cfg: HorizontalConfig) -> Self {
        HorizontalEstimator {
            cfg,
            ring: vec![Tick::default(); HISTORY_LEN].into_boxed_slice(),
            head: 0,
            len: 0,
            log: [None; LOG_LEN],
            log_next: 0,
        }
    }

    pub fn set_config(&mut self, cfg: HorizontalConfig) {
        self.cfg = cfg;
    }

    /// Whether a position has started the filter.
    pub fn started(&self) -> bool {
        self.len > 0
    }

    /// Forgets everything (the source that defined the frame is gone for good).
    pub fn reset(&mut self) {
        self.len = 0;
        self.log = [None; LOG_LEN];
    }

    /// Starts the filter at `pos_ne_m` (sigma `pos_sigma_m`) at `now_us`, velocity zero.
    pub fn start(&mut self, pos_ne_m: Vector2<f64>, pos_sigma_m: f64, now_us: u64) {
        let c = self.cfg;
        let axis = |p: f64| Axis {
            x: Vector3::new(p, 0.0, 0.0),
            p: Matrix3::from_diagonal(&Vector3::new(
                pos_sigma_m * pos_sigma_m,
                c.init_vel_sigma_m_s * c.init_vel_sigma_m_s,
                c.init_bias_sigma_m_s2 * c.init_bias_sigma_m_s2,
            )),
        };
        self.head = 0;
        self.len = 1;
        self.ring[0] = Tick {
            time_us: now_us,
            accel_ne_m_s2: Vector2::zeros(),
            dt_s: 0.0,
            yaw_step_rad: 0.0,
            axes: [axis(pos_ne_m.x), axis(pos_ne_m.y)],
        };
        self.log = [None; LOG_LEN];
    }

    /// One tick: propagates by `dt_s` to `now_us` with the NED horizontal acceleration
    /// (bias included), m/s², while the vehicle turned `yaw_step_rad` about down.
    pub fn predict(
        &mut self,
        accel_ne_m_s2: Vector2<f64>,
        yaw_step_rad: f64,
        dt_s: f64,
        now_us: u64,
    ) {
        if self.len == 0
            || dt_s.is_nan()
            || dt_s <= 0.0
            || !accel_ne_m_s2.iter().all(|v| v.is_finite())
            || !yaw_step_rad.is_finite()
        {
            return;
        }
        let mut axes = self.ring[self.head].axes;
        for (i, a) in axes.iter_mut().enumerate() {
            predict_axis(a, accel_ne_m_s2[i], dt_s, &self.cfg);
        }
        turn_bias(&mut axes, yaw_step_rad);
        self.head = (self.head + 1) % HISTORY_LEN;
        self.len = (self.len + 1).min(HISTORY_LEN);
        self.ring[self.head] = Tick {
            time_us: now_us,
            accel_ne_m_s2,
            dt_s,
            yaw_step_rad,
            axes,
        };
    }

    /// Ring index `back` ticks before the newest.
    fn index(&self, back: usize) -> usize {
        (self.head + HISTORY_LEN - back) % HISTORY_LEN
    }

    /// How many ticks back the tick a measurement at `t_us` belongs to: the newest tick
    /// at or before it.
    fn belongs(&self, t_us: u64) -> Option<usize> {
        (0..self.len).find(|&b| self.ring[self.index(b)].time_us <= t_us)
    }

    /// Fuses `m` at its own time and brings the state back to now.
    pub fn fuse(&mut self, m: &Measurement) -> Fusion {
        if !(m.value.iter().all(|v| v.is_finite())
            && m.var.iter().all(|v| v.is_finite() && *v > 0.0)
            && m.gate_sigmas > 0.0)
        {
            return Fusion::Invalid;
        }
        if self.len == 0 {
            return Fusion::NotStarted;
        }
        let Some(back) = self.belongs(m.time_us) else {
            return Fusion::TooOld;
        };
        let i = m.observed.index();
        let k = self.index(back);
        let axes = &mut self.ring[k].axes;
        let worst = (0..2)
            .map(|a| nis(&axes[a], i, m.value[a], m.var[a]))
            .fold(0.0f64, f64::max);
        if worst > m.gate_sigmas * m.gate_sigmas {
            return Fusion::Rejected(worst.sqrt());
        }
        for (a, axis) in axes.iter_mut().enumerate() {
            update_axis(axis, i, m.value[a], m.var[a]);
        }
        self.log[self.log_next] = Some(*m);
        self.log_next = (self.log_next + 1) % LOG_LEN;
        // Re-propagate the ticks since, with the measurements that belong to each (the
        // log's entries after tick k, in time order, walked beside the ticks).
        let sigmas = worst.sqrt();
        if back == 0 {
            return Fusion::Fused(sigmas);
        }
        let after_us = self.ring[self.index(back - 1)].time_us;
        let mut order = [0u8; LOG_LEN];
        let mut n = 0;
        for (li, l) in self.log.iter().enumerate() {
            if l.is_some_and(|l| l.time_us >= after_us) {
                order[n] = li as u8;
                n += 1;
            }
        }
        let log = &self.log;
        let time_of = |li: u8| log[li as usize].map_or(0, |l| l.time_us);
        order[..n].sort_unstable_by_key(|&li| time_of(li));
        let mut next = 0;
        for b in (0..back).rev() {
            let mut axes = self.ring[self.index(b + 1)].axes;
            let j = self.index(b);
            let t1 = (b > 0).then(|| self.ring[self.index(b - 1)].time_us);
            let (acc, dt) = (self.ring[j].accel_ne_m_s2, self.ring[j].dt_s);
            for (a, axis) in axes.iter_mut().enumerate() {
                predict_axis(axis, acc[a], dt, &self.cfg);
            }
            turn_bias(&mut axes, self.ring[j].yaw_step_rad);
            while next < n {
                let Some(l) = self.log[order[next] as usize] else {
                    next += 1;
                    continue;
                };
                if t1.is_some_and(|t1| l.time_us >= t1) {
                    break;
                }
                let li = l.observed.index();
                for (a, axis) in axes.iter_mut().enumerate() {
                    update_axis(axis, li, l.value[a], l.var[a]);
                }
                next += 1;
            }
            self.ring[j].axes = axes;
        }
        Fusion::Fused(sigmas)
    }

    fn now(&self) -> &[Axis; 2] {
        &self.ring[self.head].axes
    }

    /// North, east position, m (zero before the start).
    pub fn pos_ne_m(&self) -> Vector2<f64> {
        if self.len == 0 {
            return Vector2::zeros();
        }
        let a = self.now();
        Vector2::new(a[0].x.x, a[1].x.x)
    }

    /// North, east velocity, m/s.
    pub fn vel_ne_m_s(&self) -> Vector2<f64> {
        if self.len == 0 {
            return Vector2::zeros();
        }
        let a = self.now();
        Vector2::new(a[0].x.y, a[1].x.y)
    }

    /// The accelerometer bias along north and east, m/s².
    pub fn accel_bias_ne_m_s2(&self) -> Vector2<f64> {
        if self.len == 0 {
            return Vector2::zeros();
        }
        let a = self.now();
        Vector2::new(a[0].x.z, a[1].x.z)
    }

    /// One-sigma position uncertainty, the larger axis, m (infinite before the start).
    pub fn pos_sigma_m(&self) -> f64 {
        if self.len == 0 {
            return f64::INFINITY;
        }
        let a = self.now();
        a[0].p[(0, 0)].max(a[1].p[(0, 0)]).sqrt()
    }

    /// Shifts the position (a source's frame was re-anchored), m.
    pub fn shift_position(&mut self, d_ne_m: Vector2<f64>) {
        self.shift(Observed::Position, d_ne_m);
    }

    /// Shifts one state, north and east, over the whole history (m or m/s).
    pub(crate) fn shift(&mut self, what: Observed, d_ne: Vector2<f64>) {
        for b in 0..self.len {
            let j = self.index(b);
            for a in 0..2 {
                self.ring[j].axes[a].x[what.index()] += d_ne[a];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_written_out_prediction_is_f_p_f_transpose_plus_q() {
        let cfg = HorizontalConfig::default();
        let m = Matrix3::new(0.3, -0.1, 0.05, 0.2, 0.7, -0.02, 0.01, 0.03, 0.09);
        let p0 = m * m.transpose() + Matrix3::identity() * 0.01;
        for dt in [0.001, 0.004, 0.1] {
            let mut a = Axis {
                x: Vector3::new(1.0, -0.5, 0.02),
                p: p0,
            };
            predict_axis(&mut a, 0.3, dt, &cfg);
            let f = Matrix3::new(1.0, dt, -0.5 * dt * dt, 0.0, 1.0, -dt, 0.0, 0.0, 1.0);
            let qa = cfg.accel_noise * cfg.accel_noise;
            let q = Matrix3::new(
                qa * dt.powi(3) / 3.0,
                qa * dt * dt / 2.0,
                0.0,
                qa * dt * dt / 2.0,
                qa * dt,
                0.0,
                0.0,
                0.0,
                cfg.bias_noise * cfg.bias_noise * dt,
            );
            let want = f * p0 * f.transpose() + q;
            assert!((a.p - want).amax() < 1e-15, "dt {dt}: {} vs {want}", a.p);
            assert_eq!(a.p, a.p.transpose());
        }
    }

    fn pos(t_us: u64, n: f64, e: f64, sigma: f64) -> Measurement {
        Measurement {
            time_us: t_us,
            observed: Observed::Position,
            value: Vector2::new(n, e),
            var: Vector2::repeat(sigma * sigma),
            gate_sigmas: 5.0,
        }
    }

    /// A vehicle accelerating north at 1 m/s² from rest at 0; position sampled at 50 Hz
    /// with `delay_s`, fused either at its true time or (compensation off) as if now.
    fn run(delay_s: f64, compensate: bool) -> f64 {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::zeros(), 0.01, 0);
        let dt = 0.001;
        let mut worst = 0.0f64;
        for k in 1..=2000u64 {
            let t = k as f64 * dt;
            est.predict(Vector2::new(1.0, 0.0), 0.0, dt, k * 1000);
            if k % 20 == 0 {
                let tm = t - delay_s;
                if tm >= 0.0 {
                    let when = if compensate {
                        (tm * 1e6) as u64
                    } else {
                        k * 1000
                    };
                    est.fuse(&Measurement {
                        gate_sigmas: 1e9,
                        ..pos(when, 0.5 * tm * tm, 0.0, 0.01)
                    });
                }
            }
            if t > 1.0 {
                worst = worst.max((est.pos_ne_m().x - 0.5 * t * t).abs());
            }
        }
        worst
    }

    #[test]
    fn delay_compensation_removes_the_lag_error() {
        let with = run(0.05, true);
        let without = run(0.05, false);
        // At 1-2 m/s a 50 ms lag is 5-10 cm; compensated, the error is the noise's.
        assert!(with < 0.01, "compensated error {with}");
        assert!(without > 0.03, "uncompensated error {without}");
    }

    #[test]
    fn an_outlier_is_rejected_and_does_not_move_the_state() {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::new(1.0, 2.0), 0.01, 0);
        for k in 1..=100u64 {
            est.predict(Vector2::zeros(), 0.0, 0.001, k * 1000);
            if k % 10 == 0 {
                let f = est.fuse(&pos(k * 1000, 1.0, 2.0, 0.01));
                assert_eq!(f, Fusion::Fused(0.0));
            }
        }
        let before = est.pos_ne_m();
        match est.fuse(&pos(100_000, 3.0, 2.0, 0.01)) {
            Fusion::Rejected(s) => assert!(s > 50.0, "{s}"),
            f => panic!("{f:?}"),
        }
        assert_eq!(est.pos_ne_m(), before);
    }

    #[test]
    fn too_old_and_invalid_measurements_are_refused() {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        assert_eq!(est.fuse(&pos(0, 0.0, 0.0, 0.1)), Fusion::NotStarted);
        est.start(Vector2::zeros(), 0.1, 1_000_000);
        for k in 1..=600u64 {
            est.predict(Vector2::zeros(), 0.0, 0.001, 1_000_000 + k * 1000);
        }
        // 600 ticks later the start has left the 512-tick history.
        assert_eq!(est.fuse(&pos(1_000_000, 0.0, 0.0, 0.1)), Fusion::TooOld);
        assert_eq!(
            est.fuse(&pos(1_500_000, f64::NAN, 0.0, 0.1)),
            Fusion::Invalid
        );
        assert_eq!(est.fuse(&pos(1_500_000, 0.0, 0.0, 0.0)), Fusion::Invalid);
    }

    #[test]
    fn a_late_slow_fix_keeps_the_faster_fixes_fused_after_it() {
        // Truth: at rest at (2, 0). Vision (fast, 10 ms delay) says so; a GPS fix taken
        // 150 ms ago arrives last. Its re-propagation must re-apply the vision fixes.
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::new(0.0, 0.0), 1.0, 0);
        for k in 1..=400u64 {
            est.predict(Vector2::zeros(), 0.0, 0.001, k * 1000);
            if k % 10 == 0 && k >= 10 {
                est.fuse(&Measurement {
                    gate_sigmas: 1e9,
                    ..pos((k - 10) * 1000, 2.0, 0.0, 0.01)
                });
            }
        }
        let before = est.pos_ne_m().x;
        assert!((before - 2.0).abs() < 0.01, "{before}");
        // A loose GPS fix agreeing with the truth does not undo the vision.
        est.fuse(&pos(250_000, 2.0, 0.0, 1.0));
        assert!((est.pos_ne_m().x - 2.0).abs() < 0.01);
        // And one pulling away moves it only by its small weight.
        est.fuse(&Measurement {
            gate_sigmas: 1e9,
            ..pos(260_000, 3.0, 0.0, 1.0)
        });
        assert!(
            (est.pos_ne_m().x - 2.0).abs() < 0.02,
            "{}",
            est.pos_ne_m().x
        );
    }

    #[test]
    fn velocity_fusion_converges_and_learns_the_bias() {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::zeros(), 0.01, 0);
        // At rest, the accelerometer reads +0.2 m/s² north (a bias); velocity says 0.
        for k in 1..=20_000u64 {
            est.predict(Vector2::new(0.2, 0.0), 0.0, 0.001, k * 1000);
            if k % 10 == 0 {
                est.fuse(&Measurement {
                    time_us: k * 1000,
                    observed: Observed::Velocity,
                    value: Vector2::zeros(),
                    var: Vector2::repeat(0.05 * 0.05),
                    gate_sigmas: 5.0,
                });
            }
        }
        assert!((est.accel_bias_ne_m_s2().x - 0.2).abs() < 0.02);
        assert!(est.vel_ne_m_s().norm() < 0.01);
    }
    /// The bias of `velocity_fusion_converges_and_learns_the_bias`, then a 90° turn in 1 s
    /// with the velocity fused 0.1 s late (each fusion replays the turn's ticks); `turn`
    /// false: the filter is not told of the turn. Returns (bias, velocity) at the end.
    fn learn_then_turn(turn: bool) -> (Vector2<f64>, Vector2<f64>) {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::zeros(), 0.01, 0);
        let zero_vel = |t_us: u64| Measurement {
            time_us: t_us,
            observed: Observed::Velocity,
            value: Vector2::zeros(),
            var: Vector2::repeat(0.05 * 0.05),
            gate_sigmas: 5.0,
        };
        let (dt, rate) = (0.001, std::f64::consts::FRAC_PI_2);
        for k in 1..=21_000u64 {
            let yaw = rate * (k.saturating_sub(20_000) as f64 * dt);
            // The bias is the body's: north at heading 0, east at 90°.
            let bias = 0.2 * Vector2::new(yaw.cos(), yaw.sin());
            let step = if turn && k > 20_000 { rate * dt } else { 0.0 };
            est.predict(bias, step, dt, k * 1000);
            if k % 10 == 0 && k > 100 {
                est.fuse(&zero_vel((k - 100) * 1000));
            }
        }
        (est.accel_bias_ne_m_s2(), est.vel_ne_m_s())
    }

    #[test]
    fn the_bias_turns_with_the_heading_through_a_delayed_fusion() {
        let (bias, vel) = learn_then_turn(true);
        assert!(
            (bias - Vector2::new(0.0, 0.2)).norm() < 0.01 && vel.norm() < 0.005,
            "turned: bias {bias}, velocity {vel}"
        );
        // Not told: the north bias is still mostly north, and the velocity drifts east.
        let (bias, vel) = learn_then_turn(false);
        assert!(
            (bias - Vector2::new(0.0, 0.2)).norm() > 0.1 && vel.norm() > 0.02,
            "unturned: bias {bias}, velocity {vel}"
        );
    }

    /// At rest for 300 s: the SITL's receiver (10 Hz, 110 ms late, white noise of
    /// `pos_noise_m` and `vel_noise_m_s`) weighted at the default floors (0.5 m, 0.3 m/s),
    /// and an accelerometer reading a 0.05 m/s² bias with 0.04 m/s² of noise at 1 kHz. Over
    /// the last 225 s: the position error's RMS and the mean over 4 s windows (a mission
    /// leg's hold) of its largest magnitude, m.
    fn gps_noise_at_rest(pos_noise_m: f64, vel_noise_m_s: f64) -> (f64, f64) {
        use rand::{rngs::StdRng, SeedableRng};
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = StdRng::seed_from_u64(7);
        let mut w = move || -> f64 { StandardNormal.sample(&mut rng) };
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::zeros(), 0.5, 0);
        let fix = |t_us, observed, n: f64, e: f64, sigma: f64| Measurement {
            time_us: t_us,
            observed,
            value: Vector2::new(n, e),
            var: Vector2::repeat(sigma * sigma),
            gate_sigmas: 5.0,
        };
        let mut err = Vec::new();
        for k in 1..=300_000u64 {
            let accel = Vector2::new(0.05 + 0.04 * w(), -0.03 + 0.04 * w());
            est.predict(accel, 0.0, 0.001, k * 1000);
            if k % 100 == 0 && k >= 110 {
                let t = (k - 110) * 1000;
                let (pn, pe) = (pos_noise_m * w(), pos_noise_m * w());
                let (vn, ve) = (vel_noise_m_s * w(), vel_noise_m_s * w());
                est.fuse(&fix(t, Observed::Position, pn, pe, 0.5));
                est.fuse(&fix(t, Observed::Velocity, vn, ve, 0.3));
                if k > 75_000 {
                    err.push(est.pos_ne_m().x);
                }
            }
        }
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        let windows: Vec<f64> = err
            .chunks_exact(40)
            .map(|c| c.iter().fold(0.0f64, |m, e| m.max(e.abs())))
            .collect();
        (rms, windows.iter().sum::<f64>() / windows.len() as f64)
    }

    #[test]
    fn the_receivers_noise_is_what_moves_the_estimate_at_rest() {
        // The SITL's 2 cm and 2 cm/s, the floor under the GPS legs at the defaults
        // (docs/position.md). Measured 0.67 cm RMS and 1.25 cm of 4 s maxima here; 0.65-0.72
        // and 1.23-1.32 cm over noise seeds 1-8.
        let (rms, hold) = gps_noise_at_rest(0.02, 0.02);
        assert!(rms < 0.008 && hold < 0.0145, "RMS {rms}, 4 s max {hold}");
        assert!(rms > 0.004, "RMS {rms}: the noise should show");
        // Velocity noise alone 0.59 cm RMS, position noise alone 0.35 cm; exact fixes leave
        // 0.008 cm (the accelerometer's noise against the learned bias).
        let (rms_vel, _) = gps_noise_at_rest(0.0, 0.02);
        let (rms_pos, _) = gps_noise_at_rest(0.02, 0.0);
        let (rms_exact, hold_exact) = gps_noise_at_rest(0.0, 0.0);
        assert!(rms_vel > rms_pos, "velocity {rms_vel}, position {rms_pos}");
        assert!(
            rms_exact < 0.0005 && hold_exact < 0.001,
            "exact: {rms_exact}, {hold_exact}"
        );
    }

    #[test]
    fn a_fused_measurement_reports_its_normalised_innovation() {
        let mut est = HorizontalEstimator::new(HorizontalConfig::default());
        est.start(Vector2::new(1.0, 2.0), 0.01, 0);
        est.predict(Vector2::zeros(), 0.0, 0.001, 1000);
        // 3 cm north, against S = P + R on that axis.
        let expected = 0.03 / (est.pos_sigma_m().powi(2) + 0.01f64.powi(2)).sqrt();
        match est.fuse(&pos(1000, 1.03, 2.0, 0.01)) {
            Fusion::Fused(s) => assert!((s - expected).abs() < 1e-9 && s > 1.0, "{s} {expected}"),
            f => panic!("{f:?}"),
        }
    }
}
