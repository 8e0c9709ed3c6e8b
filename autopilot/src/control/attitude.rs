//! Attitude LQR on the error quaternion, relinearized and re-solved every tick.
//!
//! The report regulated q − q_ref in the world frame, which couples the axes once the
//! vehicle has yawed and made its controller ring or fail at large yaw. Here the state is
//! the body-frame error quaternion q_e = q_ref* ⊗ q (sign chosen so w ≥ 0) and the rate
//! error, so the problem the Riccati solver sees depends only on the error, never on the
//! heading. At ω = 0 the linearization at any q_e is an orthogonal change of coordinates
//! T = diag(L(q_e), I₃) of the one at identity (L(q) is left multiplication by q). The gain
//! is then the rotated hover gain K_hover·Tᵀ only when the weights are invariant under T,
//! i.e. the quaternion block of Q is a multiple of I: ATT_LQR_Q_YAW = 1. With any other
//! yaw scale (the default is 0.25) the re-solved gain at a tilted error differs from the
//! rotated hover gain, so the re-solve is not replaceable by a rotation. At ω ≠ 0 the
//! re-solve also adds the gyroscopic and kinematic coupling terms.
//!
//! How the gain follows the linearization point is [`SolveMode`] (ATT_LQR_SOLVE): the exact
//! ordered-Schur re-solve every tick, or the fast path, which keeps the gain while the point
//! (q_e, ω) stays within [`SolveConfig::reuse_q`] / [`SolveConfig::reuse_rate_rad_s`] of
//! the point it was solved at and re-solves exactly when it leaves them. Tests in
//! `reuse_error` bound the kept gain's error against the exact re-solve over the whole
//! accepted region (every attitude error, both bounds at once in every direction, rates to
//! the gyro's range). (Warm-started Newton–Kleinman, [`super::care::lqr_warm`], was measured
//! as the re-solve and is not cheaper: each step factors the closed loop afresh.)

use super::care::{lqr, CareError};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3, Vector4};

/// LQR weights of the attitude loop (parameters ATT_LQR_*).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeWeights {
    /// Weight on each error-quaternion component.
    pub q_ang: f64,
    /// Weight on each body-rate error component.
    pub q_rate: f64,
    /// Scale of the yaw component's weight relative to `q_ang`.
    pub q_yaw_scale: f64,
    /// Weight on each of the four inputs (three torques, one virtual).
    pub r: f64,
}

/// Integrator settings of the attitude loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttitudeIntegrator {
    /// Torque per radian-second of error, N·m/(rad·s).
    pub gain: f64,
    /// Limit on the integrated torque per axis, N·m.
    pub limit_n_m: f64,
}

pub type Gain = SMatrix<f64, 4, 7>;

/// Riccati solution of the attitude problem (7×7).
#[cfg(test)]
type Riccati = SMatrix<f64, 7, 7>;

/// How the relinearized gain is computed each tick (parameter ATT_LQR_SOLVE).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveMode {
    /// 0: the ordered-Schur re-solve at every tick's linearization point.
    Exact,
    /// 1: keep the gain while the point moves less than the reuse bounds, else the exact
    /// re-solve at the new point.
    Fast,
}

/// Solver settings of the attitude loop (parameters ATT_LQR_SOLVE, ATT_LQR_REUSE_Q,
/// ATT_LQR_REUSE_W).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveConfig {
    pub mode: SolveMode,
    /// Largest Euclidean distance of the error quaternion (w, x, y, z) from the point the
    /// gain was solved at for which it is kept (dimensionless; 0.0045 ≈ 0.52° of rotation).
    pub reuse_q: f64,
    /// Largest distance of the body rate from the solved point's for which the gain is
    /// kept, rad/s.
    pub reuse_rate_rad_s: f64,
}

impl SolveConfig {
    /// The exact re-solve every tick.
    pub const EXACT: SolveConfig = SolveConfig {
        mode: SolveMode::Exact,
        reuse_q: 0.0,
        reuse_rate_rad_s: 0.0,
    };
    /// ATT_LQR_SOLVE (0 exact, anything else fast), ATT_LQR_REUSE_Q, ATT_LQR_REUSE_W.
    pub fn from_params(p: &params::ParamSet) -> SolveConfig {
        SolveConfig {
            mode: if p.get(params::Param::ATT_LQR_SOLVE) == 0.0 {
                SolveMode::Exact
            } else {
                SolveMode::Fast
            },
            reuse_q: p.get(params::Param::ATT_LQR_REUSE_Q),
            reuse_rate_rad_s: p.get(params::Param::ATT_LQR_REUSE_W),
        }
    }

    /// The fast path with the table's default bounds.
    pub const FAST: SolveConfig = SolveConfig {
        mode: SolveMode::Fast,
        reuse_q: DEFAULT_REUSE_Q,
        reuse_rate_rad_s: DEFAULT_REUSE_RATE_RAD_S,
    };
}

/// Default of ATT_LQR_REUSE_Q: with the rate default, the kept gain's worst error over the
/// whole accepted region is 0.92 % at the default weights (`reuse_error` measures it); the
/// error near 180° grows with the quaternion bound fastest, the solve count with the rate's.
pub const DEFAULT_REUSE_Q: f64 = 0.0045;
/// Default of ATT_LQR_REUSE_W, rad/s.
pub const DEFAULT_REUSE_RATE_RAD_S: f64 = 0.05;

/// How the gains of the ticks so far were obtained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SolveStats {
    /// Ordered-Schur solves (every tick in [`SolveMode::Exact`]).
    pub exact: u64,
    /// Ticks flown on the gain of a point within the reuse bounds.
    pub reused: u64,
}

/// Largest body rate of the validation grid, rad/s (about 290 °/s; the position loop's
/// tilt limit keeps flown rates far below).
pub const ENVELOPE_RATE_RAD_S: f64 = 5.0;

/// One point of the flight envelope the weights are validated over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvelopePoint {
    /// Attitude error angle, degrees, about `axis` (body frame, unit).
    pub error_deg: f64,
    pub axis: [f64; 3],
    /// Body rate, rad/s.
    pub rate_rad_s: [f64; 3],
}

impl std::fmt::Display for EnvelopePoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [ax, ay, az] = self.axis;
        let [p, q, r] = self.rate_rad_s;
        write!(
            f,
            "{:.0}° error about ({ax:.2}, {ay:.2}, {az:.2}) at rate ({p:.1}, {q:.1}, {r:.1}) rad/s",
            self.error_deg
        )
    }
}

/// Weights refused: the Riccati equation failed at hover (`at` is `None`) or at a point of
/// the flight envelope.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub struct WeightsError {
    pub at: Option<EnvelopePoint>,
    pub source: CareError,
}

impl std::fmt::Display for WeightsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.at {
            None => write!(f, "at hover: {}", self.source),
            Some(p) => write!(f, "in flight, at {p}: {}", self.source),
        }
    }
}

impl From<CareError> for WeightsError {
    fn from(source: CareError) -> Self {
        WeightsError { at: None, source }
    }
}

/// The validation grid: error angles 0–179° about the body axes and two oblique axes,
/// each at rest and at [`ENVELOPE_RATE_RAD_S`] about each axis and obliquely.
pub fn envelope_points() -> impl Iterator<Item = EnvelopePoint> {
    let s = ENVELOPE_RATE_RAD_S;
    let r3 = 1.0 / 3f64.sqrt();
    let r2 = 1.0 / 2f64.sqrt();
    let axes = [
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [r2, r2, 0.0],
        [r3, -r3, r3],
    ];
    let rates = [
        [0.0, 0.0, 0.0],
        [s, 0.0, 0.0],
        [0.0, s, 0.0],
        [0.0, 0.0, s],
        [s * r3, -s * r3, s * r3],
        [-0.4 * s, 0.2 * s, 0.8 * s],
    ];
    let angles = [0.0, 30.0, 60.0, 90.0, 135.0, 179.0];
    angles.into_iter().flat_map(move |error_deg| {
        // At zero error every axis is the same point.
        let n_axes = if error_deg == 0.0 { 1 } else { axes.len() };
        (0..n_axes).flat_map(move |k| {
            let axis = axes[k];
            rates.into_iter().map(move |rate_rad_s| EnvelopePoint {
                error_deg,
                axis,
                rate_rad_s,
            })
        })
    })
}

/// Solves the relinearized problem at every [`envelope_points`] point; the first failure.
pub fn validate_envelope(
    inertia_kg_m2: &Vector3<f64>,
    weights: &AttitudeWeights,
) -> Result<(), WeightsError> {
    let (q_mat, r_mat) = weight_matrices(weights);
    hover_gain(inertia_kg_m2, &q_mat, &r_mat)?;
    for p in envelope_points() {
        let axis = nalgebra::Unit::new_normalize(Vector3::from(p.axis));
        let q = UnitQuaternion::from_axis_angle(&axis, p.error_deg.to_radians());
        let q_e = error_quaternion(&q, &UnitQuaternion::identity());
        let (a, b) = linearize(&q_e, &Vector3::from(p.rate_rad_s), inertia_kg_m2);
        lqr::<7, 4, 14>(&a, &b, &q_mat, &r_mat).map_err(|source| WeightsError {
            at: Some(p),
            source,
        })?;
    }
    Ok(())
}

pub struct AttitudeLqr {
    inertia_kg_m2: Vector3<f64>,
    weights: AttitudeWeights,
    q_mat: SMatrix<f64, 7, 7>,
    r_mat: SMatrix<f64, 4, 4>,
    integrator: AttitudeIntegrator,
    integral_n_m: Vector3<f64>,
    /// The last gain that solved; kept when a tick's solve fails.
    gain: Gain,
    solve_failures: u64,
    /// Ticks refused because an input was NaN or infinite.
    non_finite_inputs: u64,
    /// Consecutive ticks flown on a kept gain because the re-solve failed.
    stale_ticks: u64,
    solve: SolveConfig,
    /// The linearization point the gain was last solved at: q_e (w, x, y, z), ω rad/s.
    solved_q_e: Vector4<f64>,
    solved_rate_rad_s: Vector3<f64>,
    stats: SolveStats,
}

/// Error quaternion q_ref* ⊗ q in the hemisphere w ≥ 0, as (w, x, y, z).
pub fn error_quaternion(q: &UnitQuaternion<f64>, q_ref: &UnitQuaternion<f64>) -> Vector4<f64> {
    let e = (q_ref.inverse() * q).into_inner();
    let s = if e.w < 0.0 { -1.0 } else { 1.0 };
    Vector4::new(s * e.w, s * e.i, s * e.j, s * e.k)
}

/// Linearized error dynamics at (q_e, ω): state [q_e (4); ω (3)], inputs [τ (3); virtual].
/// q̇ = ½ q ⊗ (0, ω) and J ω̇ = τ − ω × Jω; the virtual input acts along q_e, the one
/// direction the quaternion kinematics cannot move (Lustosa et al.; report eq. 51).
pub fn linearize(
    q_e: &Vector4<f64>,
    omega: &Vector3<f64>,
    inertia_kg_m2: &Vector3<f64>,
) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 4>) {
    let (w, x, y, z) = (q_e[0], q_e[1], q_e[2], q_e[3]);
    let (p, q, r) = (omega[0], omega[1], omega[2]);
    let mut a = SMatrix::<f64, 7, 7>::zeros();
    // ∂q̇/∂q = ½ Ω(ω) (report eq. 39, for q ⊗ ω with ω in the body frame).
    let omega_mat = SMatrix::<f64, 4, 4>::new(
        0.0, -p, -q, -r, //
        p, 0.0, r, -q, //
        q, -r, 0.0, p, //
        r, q, -p, 0.0,
    ) * 0.5;
    a.fixed_view_mut::<4, 4>(0, 0).copy_from(&omega_mat);
    // ∂q̇/∂ω = ½ Ξ(q) (report eq. 40, whose printed last row has a slip).
    let xi = SMatrix::<f64, 4, 3>::new(
        -x, -y, -z, //
        w, -z, y, //
        z, w, -x, //
        -y, x, w,
    ) * 0.5;
    a.fixed_view_mut::<4, 3>(0, 4).copy_from(&xi);
    // ∂ω̇/∂ω = J⁻¹([Jω]× − [ω]× J), the derivative of −J⁻¹(ω × Jω).
    let j = Matrix3::from_diagonal(inertia_kg_m2);
    let j_inv = Matrix3::from_diagonal(&inertia_kg_m2.map(|v| 1.0 / v));
    let jw = j * omega;
    let dw = j_inv * (jw.cross_matrix() - omega.cross_matrix() * j);
    a.fixed_view_mut::<3, 3>(4, 4).copy_from(&dw);

    let mut b = SMatrix::<f64, 7, 4>::zeros();
    b.fixed_view_mut::<3, 3>(4, 0).copy_from(&j_inv);
    b.fixed_view_mut::<4, 1>(0, 3).copy_from(q_e);
    (a, b)
}

impl AttitudeLqr {
    /// Builds the controller; refuses weights for which the Riccati equation fails at hover
    /// or anywhere on the validation grid ([`validate_envelope`]).
    pub fn new(
        inertia_kg_m2: Vector3<f64>,
        weights: AttitudeWeights,
        integrator: AttitudeIntegrator,
    ) -> Result<Self, WeightsError> {
        validate_envelope(&inertia_kg_m2, &weights)?;
        let (q_mat, r_mat) = weight_matrices(&weights);
        let gain = hover_gain(&inertia_kg_m2, &q_mat, &r_mat)?;
        Ok(AttitudeLqr {
            inertia_kg_m2,
            weights,
            q_mat,
            r_mat,
            integrator,
            integral_n_m: Vector3::zeros(),
            gain,
            solve_failures: 0,
            non_finite_inputs: 0,
            stale_ticks: 0,
            solve: SolveConfig::EXACT,
            solved_q_e: HOVER_Q_E,
            solved_rate_rad_s: Vector3::zeros(),
            stats: SolveStats::default(),
        })
    }

    /// Chooses how the gain follows the linearization point; takes effect next tick.
    /// Negative or non-finite bounds are read as 0 (re-solve whenever the point moves).
    pub fn set_solve(&mut self, solve: SolveConfig) {
        let clean = |v: f64| if v.is_finite() { v.max(0.0) } else { 0.0 };
        self.solve = SolveConfig {
            mode: solve.mode,
            reuse_q: clean(solve.reuse_q),
            reuse_rate_rad_s: clean(solve.reuse_rate_rad_s),
        };
    }

    pub fn solve_config(&self) -> SolveConfig {
        self.solve
    }

    /// How the gains flown so far were obtained.
    pub fn solve_stats(&self) -> SolveStats {
        self.stats
    }

    /// Changes the weights live. A set that leaves the Riccati equation unsolvable at hover
    /// or at any point of the validation grid is refused and the old weights and gains stay.
    pub fn set_weights(&mut self, weights: AttitudeWeights) -> Result<(), WeightsError> {
        validate_envelope(&self.inertia_kg_m2, &weights)?;
        self.set_weights_envelope_checked(weights)
    }

    /// [`AttitudeLqr::set_weights`] for weights that already passed [`validate_envelope`]
    /// (off the control thread): only the hover solve.
    pub fn set_weights_envelope_checked(
        &mut self,
        weights: AttitudeWeights,
    ) -> Result<(), WeightsError> {
        let (q_mat, r_mat) = weight_matrices(&weights);
        let gain = hover_gain(&self.inertia_kg_m2, &q_mat, &r_mat)?;
        self.weights = weights;
        self.q_mat = q_mat;
        self.r_mat = r_mat;
        self.gain = gain;
        // The kept point belongs to the old weights: restart from hover's.
        self.solved_q_e = HOVER_Q_E;
        self.solved_rate_rad_s = Vector3::zeros();
        Ok(())
    }

    pub fn weights(&self) -> AttitudeWeights {
        self.weights
    }

    pub fn set_integrator(&mut self, integrator: AttitudeIntegrator) {
        self.integrator = integrator;
        self.integral_n_m = self
            .integral_n_m
            .map(|v| v.clamp(-integrator.limit_n_m, integrator.limit_n_m));
    }

    pub fn reset_integrator(&mut self) {
        self.integral_n_m = Vector3::zeros();
    }

    /// The gain used on the last tick (rows: τx, τy, τz, virtual).
    pub fn gain(&self) -> &Gain {
        &self.gain
    }

    /// Ticks whose re-solve failed and fell back to the previous gain.
    pub fn solve_failures(&self) -> u64 {
        self.solve_failures
    }

    /// Consecutive ticks since the gain in use was solved (0: solved this tick, or kept
    /// within the fast path's reuse bounds).
    pub fn stale_ticks(&self) -> u64 {
        self.stale_ticks
    }

    /// Ticks refused because an input was NaN or infinite (state left untouched).
    pub fn non_finite_inputs(&self) -> u64 {
        self.non_finite_inputs
    }

    /// One tick: body torque, N·m, that drives `q` (body→NED) to `q_ref` and the body rate
    /// to `rate_ref_rad_s`. `integrate` is false on the ground so the integrator cannot wind up.
    pub fn update(
        &mut self,
        q: &UnitQuaternion<f64>,
        rate_rad_s: &Vector3<f64>,
        q_ref: &UnitQuaternion<f64>,
        rate_ref_rad_s: &Vector3<f64>,
        dt_s: f64,
        integrate: bool,
    ) -> Vector3<f64> {
        let q_e = error_quaternion(q, q_ref);
        let rate_err = rate_rad_s - rate_ref_rad_s;
        // A non-finite input must not reach the integrator or the kept gain: it would stay
        // there (clamp passes NaN) and poison every later tick. State is left untouched and
        // the NaN torque returned tells the caller's guard (FlightCore) to fail safe.
        if !(q_e.iter().all(|v| v.is_finite())
            && rate_rad_s.iter().all(|v| v.is_finite())
            && rate_err.iter().all(|v| v.is_finite())
            && dt_s.is_finite())
        {
            self.non_finite_inputs += 1;
            return Vector3::repeat(f64::NAN);
        }
        self.relinearize(&q_e, rate_rad_s);
        let mut x = SMatrix::<f64, 7, 1>::zeros();
        x[0] = q_e[0] - 1.0;
        x.fixed_view_mut::<3, 1>(1, 0)
            .copy_from(&q_e.fixed_rows::<3>(1));
        x.fixed_view_mut::<3, 1>(4, 0).copy_from(&rate_err);
        let u = -self.gain * x;
        // Small-angle error vector, rad: 2·vec(q_e).
        let err_rad = 2.0 * Vector3::new(q_e[1], q_e[2], q_e[3]);
        if integrate && self.integrator.gain > 0.0 {
            let lim = self.integrator.limit_n_m;
            self.integral_n_m -= self.integrator.gain * err_rad * dt_s;
            self.integral_n_m = self.integral_n_m.map(|v| v.clamp(-lim, lim));
            // Finite inputs with a huge error can still overflow (∞·0 in the clamp bounds).
            if !self.integral_n_m.iter().all(|v| v.is_finite()) {
                self.integral_n_m = Vector3::zeros();
            }
        }
        Vector3::new(u[0], u[1], u[2]) + self.integral_n_m
    }
}

impl AttitudeLqr {
    /// Brings `self.gain` to the linearization point (q_e, ω) as [`SolveMode`] says.
    fn relinearize(&mut self, q_e: &Vector4<f64>, rate_rad_s: &Vector3<f64>) {
        let fast = self.solve.mode == SolveMode::Fast;
        if fast
            && (q_e - self.solved_q_e).norm() <= self.solve.reuse_q
            && (rate_rad_s - self.solved_rate_rad_s).norm() <= self.solve.reuse_rate_rad_s
        {
            // Within the bounds the gain error is bounded (tests `fast_solve`): no solve.
            self.stats.reused += 1;
            self.stale_ticks = 0;
            return;
        }
        let (a, b) = linearize(q_e, rate_rad_s, &self.inertia_kg_m2);
        self.stats.exact += 1;
        let solved = lqr::<7, 4, 14>(&a, &b, &self.q_mat, &self.r_mat);
        match solved {
            Ok((k, _)) => {
                self.gain = k;
                self.solved_q_e = *q_e;
                self.solved_rate_rad_s = *rate_rad_s;
                self.stale_ticks = 0;
            }
            // Fallback: fly the last gain that solved (the hover gain at worst, which
            // set_weights solved), counted and reported by the link.
            Err(_) => {
                self.solve_failures += 1;
                self.stale_ticks += 1;
            }
        }
    }
}

/// The hover linearization point: zero error quaternion.
const HOVER_Q_E: Vector4<f64> = Vector4::new(1.0, 0.0, 0.0, 0.0);

pub(crate) fn weight_matrices(w: &AttitudeWeights) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 4, 4>) {
    let diag = SMatrix::<f64, 7, 1>::from_column_slice(&[
        w.q_ang,
        w.q_ang,
        w.q_ang,
        w.q_ang * w.q_yaw_scale,
        w.q_rate,
        w.q_rate,
        w.q_rate,
    ]);
    (
        SMatrix::from_diagonal(&diag),
        SMatrix::<f64, 4, 4>::identity() * w.r,
    )
}

fn hover_gain(
    inertia: &Vector3<f64>,
    q_mat: &SMatrix<f64, 7, 7>,
    r_mat: &SMatrix<f64, 4, 4>,
) -> Result<Gain, CareError> {
    let (a, b) = linearize(&HOVER_Q_E, &Vector3::zeros(), inertia);
    lqr::<7, 4, 14>(&a, &b, q_mat, r_mat).map(|(k, _)| k)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report_inertia() -> Vector3<f64> {
        Vector3::new(0.081, 0.081, 0.142)
    }

    /// The report's weights.
    pub(super) const WEIGHTS: AttitudeWeights = AttitudeWeights {
        q_ang: 40.0,
        q_rate: 0.05,
        q_yaw_scale: 1.0,
        r: 0.1,
    };

    /// The report's vehicle and weights with this integrator.
    pub(super) fn with_integrator(gain: f64, limit_n_m: f64) -> AttitudeLqr {
        let integrator = AttitudeIntegrator { gain, limit_n_m };
        AttitudeLqr::new(report_inertia(), WEIGHTS, integrator).unwrap()
    }

    fn defaults() -> AttitudeLqr {
        with_integrator(0.0, 0.1)
    }

    #[test]
    fn roll_error_gives_restoring_roll_torque_only() {
        let mut c = defaults();
        let q = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let tau = c.update(
            &q,
            &Vector3::zeros(),
            &UnitQuaternion::identity(),
            &Vector3::zeros(),
            0.001,
            false,
        );
        assert!(tau.x < -0.1, "rolled right must torque left: {tau}");
        assert!(tau.y.abs() < 1e-9 && tau.z.abs() < 1e-9, "{tau}");
    }

    #[test]
    fn law_is_heading_invariant() {
        // The same error seen at four headings gives the same body torque.
        let mut c = defaults();
        let err = UnitQuaternion::from_euler_angles(0.05, -0.08, 0.02);
        let rate = Vector3::new(0.3, -0.2, 0.1);
        let mut first = None;
        for yaw_deg in [0.0_f64, 90.0, 170.0, 180.0] {
            let q_ref = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
            let tau = c.update(
                &(q_ref * err),
                &rate,
                &q_ref,
                &Vector3::zeros(),
                0.001,
                false,
            );
            let first = *first.get_or_insert(tau);
            assert!(
                (tau - first).norm() < 1e-9,
                "yaw {yaw_deg}: {tau} vs {first}"
            );
        }
    }

    #[test]
    fn hover_gain_matches_the_closed_form_per_axis() {
        // At hover each axis is θ̈ = τ/J with cost q_ang·(θ/2)² + q_rate·ω² + r·τ²:
        // k_θ = sqrt(q_ang/4/r) N·m/rad.
        let c = defaults();
        let k = c.gain();
        let k_theta = (40.0_f64 / 4.0 / 0.1).sqrt();
        // The gain on vec(q) = θ/2 is twice the gain on θ.
        assert!((k[(0, 1)] / 2.0 - k_theta).abs() < 1e-6, "{}", k[(0, 1)]);
        let j = 0.081;
        let k_omega = (0.05 / 0.1 + 2.0 * k_theta * j).sqrt();
        assert!(
            (k[(0, 4)] - k_omega).abs() < 1e-6,
            "{} vs {k_omega}",
            k[(0, 4)]
        );
    }

    #[test]
    fn refused_weights_keep_old_gains() {
        let mut c = defaults();
        let before = *c.gain();
        let bad = AttitudeWeights { r: -1.0, ..WEIGHTS };
        assert!(c.set_weights(bad).is_err());
        assert_eq!(*c.gain(), before);
        assert_eq!(c.weights().r, 0.1);
        let stiffer = AttitudeWeights {
            q_ang: 160.0,
            ..c.weights()
        };
        c.set_weights(stiffer).unwrap();
        assert!(c.gain()[(0, 1)] > 1.9 * before[(0, 1)]);
    }

    #[test]
    fn hemisphere_is_chosen_for_the_short_way() {
        let q_ref = UnitQuaternion::identity();
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 3.0);
        let minus_q = UnitQuaternion::new_unchecked(-q.into_inner());
        assert_eq!(
            error_quaternion(&q, &q_ref),
            error_quaternion(&minus_q, &q_ref)
        );
        assert!(error_quaternion(&q, &q_ref)[0] >= 0.0);
    }

    #[test]
    fn integrator_removes_a_constant_disturbance_direction() {
        let mut c = with_integrator(0.5, 0.05);
        let q = UnitQuaternion::from_euler_angles(0.0, 0.02, 0.0);
        let id = UnitQuaternion::identity();
        let mut tau = Vector3::zeros();
        for _ in 0..10_000 {
            tau = c.update(&q, &Vector3::zeros(), &id, &Vector3::zeros(), 0.001, true);
        }
        let p = c.update(&q, &Vector3::zeros(), &id, &Vector3::zeros(), 0.001, false);
        assert!((p - tau).norm() < 1e-12);
        // Integrated to its limit in the restoring direction.
        let mut d = defaults();
        let no_int = d.update(&q, &Vector3::zeros(), &id, &Vector3::zeros(), 0.001, false);
        assert!(
            (tau.y - no_int.y + 0.05).abs() < 1e-9,
            "{} {}",
            tau.y,
            no_int.y
        );
    }
}

#[cfg(test)]
mod non_finite {
    use super::*;

    #[test]
    fn one_nan_attitude_does_not_poison_later_torques() {
        let mut c = super::tests::with_integrator(0.5, 0.05);
        let id = UnitQuaternion::identity();
        let bad = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        let z = Vector3::zeros();
        let _ = c.update(&bad, &z, &id, &z, 0.001, true);
        let _ = c.update(
            &id,
            &Vector3::new(f64::INFINITY, 0.0, 0.0),
            &id,
            &z,
            0.001,
            true,
        );
        let tau = c.update(&id, &z, &id, &z, 0.001, true);
        assert!(tau.iter().all(|v| v.is_finite()), "{tau}");
        assert!(
            tau.norm() < 1e-12,
            "level and still must give no torque: {tau}"
        );
    }
}

#[cfg(test)]
mod envelope {
    use super::*;

    #[test]
    fn grid_spans_every_heading_error_and_fast_rates() {
        let pts: Vec<_> = envelope_points().collect();
        assert_eq!(pts.len(), 6 + 5 * 5 * 6);
        assert!(pts
            .iter()
            .any(|p| p.error_deg == 179.0 && p.axis == [0.0, 0.0, 1.0]));
        let fastest = pts
            .iter()
            .map(|p| Vector3::from(p.rate_rad_s).norm())
            .fold(0.0, f64::max);
        assert!((fastest - ENVELOPE_RATE_RAD_S).abs() < 1e-12);
    }

    #[test]
    fn weights_that_solve_at_hover_but_not_in_flight_are_refused_by_point() {
        // A long thin body with a slow roll inertia: at 5 rad/s of yaw rate the gyroscopic
        // coupling leaves a 14 000 rad/s mode undamped by so little weight that it sits on
        // the imaginary axis. Hover solves; flight does not.
        let inertia = Vector3::new(
            0.0010526768920833221,
            0.00010415626547421935,
            0.9354071672124552,
        );
        let bad = AttitudeWeights {
            q_ang: 0.008891271851558491,
            q_rate: 0.0,
            q_yaw_scale: 0.22565608031653983,
            r: 825.4615156159226,
        };
        let (q_mat, r_mat) = weight_matrices(&bad);
        assert!(hover_gain(&inertia, &q_mat, &r_mat).is_ok());
        let good = super::tests::WEIGHTS;
        let integ = AttitudeIntegrator {
            gain: 0.0,
            limit_n_m: 0.1,
        };
        let mut c = AttitudeLqr::new(inertia, good, integ).unwrap();
        let before = *c.gain();
        let err = c.set_weights(bad).unwrap_err();
        let at = err.at.expect("a flight point");
        assert_eq!(at.rate_rad_s, [0.0, 0.0, 5.0]);
        let text = err.to_string();
        assert!(
            text.contains("in flight, at 0° error") && text.contains("no stabilizing solution"),
            "{text}"
        );
        assert_eq!(c.weights(), good);
        assert_eq!(*c.gain(), before);
        assert!(AttitudeLqr::new(inertia, bad, integ).is_err());
    }

    #[test]
    fn issue_example_weights_fly_the_whole_grid_with_no_failed_solve() {
        // Q_ANG 1e6, Q_RATE 1e4, R 1e3 are inside the table's ranges. They solved at hover
        // and, before the Riccati solver scaled its Hamiltonian, failed in flight.
        let inertia = Vector3::new(0.081, 0.081, 0.142);
        let w = AttitudeWeights {
            q_ang: 1e6,
            q_rate: 1e4,
            q_yaw_scale: 0.25,
            r: 1e3,
        };
        validate_envelope(&inertia, &w).unwrap();
        let mut c = AttitudeLqr::new(
            inertia,
            w,
            AttitudeIntegrator {
                gain: 0.0,
                limit_n_m: 0.1,
            },
        )
        .unwrap();
        for p in envelope_points() {
            let axis = nalgebra::Unit::new_normalize(Vector3::from(p.axis));
            let q = UnitQuaternion::from_axis_angle(&axis, p.error_deg.to_radians());
            let id = UnitQuaternion::identity();
            let tau = c.update(
                &q,
                &Vector3::from(p.rate_rad_s),
                &id,
                &Vector3::zeros(),
                0.001,
                false,
            );
            assert!(tau.iter().all(|v| v.is_finite()));
            assert_eq!(c.stale_ticks(), 0, "{p}");
        }
        assert_eq!(c.solve_failures(), 0);
    }
}

#[cfg(test)]
mod rotation_claim {
    use super::*;

    /// Left multiplication by q = (w, x, y, z): q ⊗ p = L(q)·p.
    fn left(q: &Vector4<f64>) -> SMatrix<f64, 4, 4> {
        let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
        SMatrix::<f64, 4, 4>::new(w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w)
    }

    /// max |K(q_e) − K_hover·Tᵀ| / max |K_hover| at ω = 0 for a 40° error.
    fn rotated_gain_error(q_yaw_scale: f64) -> f64 {
        let inertia = Vector3::new(0.081, 0.081, 0.142);
        let w = AttitudeWeights {
            q_ang: 40.0,
            q_rate: 0.05,
            q_yaw_scale,
            r: 0.1,
        };
        let (q_mat, r_mat) = weight_matrices(&w);
        let k0 = hover_gain(&inertia, &q_mat, &r_mat).unwrap();
        let q = UnitQuaternion::from_euler_angles(0.4, -0.5, 0.3);
        let q_e = error_quaternion(&q, &UnitQuaternion::identity());
        let (a, b) = linearize(&q_e, &Vector3::zeros(), &inertia);
        let mut t = SMatrix::<f64, 7, 7>::identity();
        t.fixed_view_mut::<4, 4>(0, 0).copy_from(&left(&q_e));
        // The linearization really is the hover one in the coordinates T.
        let (a0, b0) = linearize(
            &Vector4::new(1.0, 0.0, 0.0, 0.0),
            &Vector3::zeros(),
            &inertia,
        );
        assert!((a - t * a0 * t.transpose()).amax() < 1e-12);
        assert!((b - t * b0).amax() < 1e-12);
        let (k, _) = lqr::<7, 4, 14>(&a, &b, &q_mat, &r_mat).unwrap();
        (k - k0 * t.transpose()).amax() / k0.amax()
    }

    #[test]
    fn gain_is_the_rotated_hover_gain_only_with_uniform_quaternion_weights() {
        let uniform = rotated_gain_error(1.0);
        let default = rotated_gain_error(0.25);
        assert!(uniform < 1e-9, "Q_YAW = 1: {uniform:e}");
        assert!(default > 1e-2, "Q_YAW = 0.25 should differ: {default:e}");
    }
}

#[cfg(test)]
mod fast_solve {
    use super::*;

    const INERTIA: [f64; 3] = [0.081, 0.081, 0.142];

    /// The defaults and the corners of the tuning ranges `sim-bridge tune` sweeps by default.
    fn weight_sets() -> Vec<AttitudeWeights> {
        let mut v = vec![AttitudeWeights {
            q_ang: 40.0,
            q_rate: 0.1,
            q_yaw_scale: 0.25,
            r: 0.1,
        }];
        for q_ang in [5.0, 400.0] {
            for q_rate in [0.01, 2.0] {
                v.push(AttitudeWeights {
                    q_ang,
                    q_rate,
                    q_yaw_scale: 0.25,
                    r: 0.1,
                });
            }
        }
        v
    }

    fn exact(w: &AttitudeWeights, q_e: &Vector4<f64>, rate: &Vector3<f64>) -> (Gain, Riccati) {
        let (q_mat, r_mat) = weight_matrices(w);
        let (a, b) = linearize(q_e, rate, &Vector3::from(INERTIA));
        lqr::<7, 4, 14>(&a, &b, &q_mat, &r_mat).unwrap()
    }

    fn grid() -> Vec<(Vector4<f64>, Vector3<f64>)> {
        envelope_points()
            .map(|p| {
                let axis = nalgebra::Unit::new_normalize(Vector3::from(p.axis));
                let q = UnitQuaternion::from_axis_angle(&axis, p.error_deg.to_radians());
                (
                    error_quaternion(&q, &UnitQuaternion::identity()),
                    Vector3::from(p.rate_rad_s),
                )
            })
            .collect()
    }

    /// Points at distance ≤ (dq, dw) of (q_e, ω): each quaternion axis and each rate axis
    /// both ways, and the eight rate corners with the quaternion moved along x.
    fn neighbours(
        q_e: &Vector4<f64>,
        rate: &Vector3<f64>,
        dq: f64,
        dw: f64,
    ) -> Vec<(Vector4<f64>, Vector3<f64>)> {
        let mut out = Vec::new();
        for k in 0..4 {
            for sgn in [-1.0, 1.0] {
                let mut d = Vector4::zeros();
                d[k] = sgn * dq;
                let moved = (q_e + d).normalize();
                // Keep w ≥ 0 as error_quaternion does, and the distance within dq.
                let moved = if moved[0] < 0.0 { -moved } else { moved };
                if (moved - q_e).norm() <= dq * (1.0 + 1e-12) {
                    out.push((moved, *rate));
                }
            }
        }
        for k in 0..3 {
            for sgn in [-1.0, 1.0] {
                let mut d = Vector3::zeros();
                d[k] = sgn * dw;
                out.push((*q_e, rate + d));
            }
        }
        let c = dw / 3f64.sqrt();
        let qx = (q_e + Vector4::new(0.0, dq / 2.0, 0.0, 0.0)).normalize();
        for sx in [-c, c] {
            for sy in [-c, c] {
                for sz in [-c, c] {
                    out.push((qx, rate + Vector3::new(sx, sy, sz)));
                }
            }
        }
        out
    }

    fn rel(k: &Gain, exact: &Gain) -> f64 {
        (k - exact).norm() / exact.norm()
    }

    /// Largest ‖K_kept − K_exact‖_F / ‖K_exact‖_F over the grid, for moves within the
    /// default reuse bounds (what the fast path flies without solving).
    fn worst_reuse_error(w: &AttitudeWeights) -> f64 {
        worst_error_at(w, DEFAULT_REUSE_Q, DEFAULT_REUSE_RATE_RAD_S)
    }

    fn worst_error_at(w: &AttitudeWeights, dq: f64, dw: f64) -> f64 {
        let mut worst = 0.0_f64;
        for (q_e, rate) in grid() {
            let (k0, _) = exact(w, &q_e, &rate);
            for (q1, w1) in neighbours(&q_e, &rate, dq, dw) {
                let (k1, _) = exact(w, &q1, &w1);
                worst = worst.max(rel(&k0, &k1));
            }
        }
        worst
    }

    #[test]
    fn reused_gain_error_is_bounded_over_the_grid() {
        // On this grid and these moves (not the whole region: `reuse_error` searches that).
        let sets = weight_sets();
        let default = worst_reuse_error(&sets[0]);
        assert!(default < 0.01, "defaults: {default:.3e}");
        for w in &sets[1..] {
            let e = worst_reuse_error(w);
            assert!(e < 0.05, "{w:?}: {e:.3e}");
        }
        // The error is linear in the move: twice the bounds, about twice the error, so
        // the bounds, not luck, set it.
        let twice = worst_error_at(
            &sets[0],
            2.0 * DEFAULT_REUSE_Q,
            2.0 * DEFAULT_REUSE_RATE_RAD_S,
        );
        assert!(
            twice > 1.7 * default && twice < 2.3 * default,
            "{twice:.3e} vs {default:.3e}"
        );
    }

    #[test]
    fn warm_start_agrees_with_the_exact_solve_over_the_grid() {
        // The measured alternative to the exact re-solve (not used by the tick: no cheaper).
        // Moves of four reuse radii from every grid point: Newton–Kleinman from the
        // point's own solution converges within WARM_STEPS to the exact gain.
        const WARM_STEPS: usize = 3;
        let w = weight_sets()[0];
        let (q_mat, r_mat) = weight_matrices(&w);
        let inertia = Vector3::from(INERTIA);
        let (mut worst, mut most_steps, mut n) = (0.0_f64, 0, 0);
        for (q_e, rate) in grid() {
            let (_, s0) = exact(&w, &q_e, &rate);
            for (q1, w1) in neighbours(
                &q_e,
                &rate,
                4.0 * DEFAULT_REUSE_Q,
                4.0 * DEFAULT_REUSE_RATE_RAD_S,
            ) {
                let (k1, _) = exact(&w, &q1, &w1);
                let (a, b) = linearize(&q1, &w1, &inertia);
                let (k, _, steps) =
                    crate::control::care::lqr_warm::<7, 4>(&a, &b, &q_mat, &r_mat, &s0, WARM_STEPS)
                        .unwrap_or_else(|e| panic!("{q1} {w1}: {e}"));
                worst = worst.max(rel(&k, &k1));
                most_steps = most_steps.max(steps);
                n += 1;
            }
        }
        assert!(n > 3000, "{n}");
        assert!(worst < 1e-9, "warm vs exact: {worst:.3e}");
        assert!((1..=WARM_STEPS).contains(&most_steps), "{most_steps}");
    }

    fn controller(w: AttitudeWeights, solve: SolveConfig) -> AttitudeLqr {
        let mut c = AttitudeLqr::new(
            Vector3::from(INERTIA),
            w,
            AttitudeIntegrator {
                gain: 0.0,
                limit_n_m: 0.1,
            },
        )
        .unwrap();
        c.set_solve(solve);
        c
    }

    /// An attitude and rate history that sweeps 0–120° of error and rates up to 3 rad/s,
    /// smoothly (a flown trajectory, 1 ms ticks), with two setpoint jumps of 30°.
    fn flight(i: usize) -> (UnitQuaternion<f64>, Vector3<f64>, UnitQuaternion<f64>) {
        let t = i as f64 * 0.001;
        let angle = 1.05 * (1.0 - (0.7 * t).cos());
        let axis =
            nalgebra::Unit::new_normalize(Vector3::new((0.3 * t).cos(), (0.5 * t).sin(), 0.4));
        let q = UnitQuaternion::from_axis_angle(&axis, angle);
        let rate = Vector3::new(
            3.0 * (1.3 * t).sin(),
            2.0 * (0.9 * t).cos(),
            (0.4 * t).sin(),
        );
        let q_ref = if (1500..3000).contains(&i) {
            UnitQuaternion::from_euler_angles(0.0, 30f64.to_radians(), 0.0)
        } else {
            UnitQuaternion::identity()
        };
        (q, rate, q_ref)
    }

    /// The first weight set, and a fast and an exact controller on it.
    fn fast_and_exact() -> (AttitudeWeights, AttitudeLqr, AttitudeLqr) {
        let w = weight_sets()[0];
        (
            w,
            controller(w, SolveConfig::FAST),
            controller(w, SolveConfig::EXACT),
        )
    }

    #[test]
    fn fast_controller_flies_within_the_bound_of_the_exact_one() {
        let (_, mut fast, mut exact) = fast_and_exact();
        let z = Vector3::zeros();
        let ticks = 6000;
        let (mut worst_gain, mut worst_torque) = (0.0_f64, 0.0_f64);
        for i in 0..ticks {
            let (q, rate, q_ref) = flight(i);
            let tf = fast.update(&q, &rate, &q_ref, &z, 0.001, false);
            let te = exact.update(&q, &rate, &q_ref, &z, 0.001, false);
            worst_gain = worst_gain.max(rel(fast.gain(), exact.gain()));
            worst_torque = worst_torque.max((tf - te).norm() / te.norm().max(1e-3));
        }
        let (f, e) = (fast.solve_stats(), exact.solve_stats());
        crate::say!("fast: {f:?}, worst gain {worst_gain:.3e}, torque {worst_torque:.3e}");
        assert_eq!(e.exact, ticks as u64);
        assert_eq!(e.reused, 0);
        assert_eq!(f.exact + f.reused, ticks as u64);
        // Measured: 410 solves in 6000 ticks of fast motion.
        assert!(f.reused > 10 * f.exact, "{f:?}");
        assert_eq!(fast.solve_failures(), 0);
        assert!(worst_gain < 0.01, "gain {worst_gain:.3e}");
        assert!(worst_torque < 0.01, "torque {worst_torque:.3e}");
    }

    #[test]
    fn a_jump_far_outside_the_bounds_is_solved_to_the_exact_gain() {
        let (w, mut fast, mut exact) = fast_and_exact();
        let z = Vector3::zeros();
        let id = UnitQuaternion::identity();
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 179f64.to_radians());
        let rate = Vector3::new(0.0, 0.0, 5.0);
        fast.update(&q, &rate, &id, &z, 0.001, false);
        exact.update(&q, &rate, &id, &z, 0.001, false);
        assert!(rel(fast.gain(), exact.gain()) < 1e-9);
        // Back at hover, the next tick re-solves (it is far from 179°) to the hover gain.
        fast.update(&id, &z, &id, &z, 0.001, false);
        let (q_mat, r_mat) = weight_matrices(&w);
        let k0 = hover_gain(&Vector3::from(INERTIA), &q_mat, &r_mat).unwrap();
        assert!(rel(fast.gain(), &k0) < 1e-9);
        assert_eq!(fast.solve_stats().reused, 0);
    }

    #[test]
    fn a_weight_change_drops_the_kept_point() {
        // The kept point belongs to the old weights' gain: after a change the same point
        // must be re-solved with the new weights, not flown on the new hover gain.
        let w = weight_sets()[0];
        let mut fast = controller(w, SolveConfig::FAST);
        let z = Vector3::zeros();
        let id = UnitQuaternion::identity();
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 179f64.to_radians());
        fast.update(&q, &z, &id, &z, 0.001, false);
        let stiffer = AttitudeWeights { q_ang: 160.0, ..w };
        fast.set_weights(stiffer).unwrap();
        fast.update(&q, &z, &id, &z, 0.001, false);
        let q_e = error_quaternion(&q, &id);
        let (k, _) = exact(&stiffer, &q_e, &z);
        assert!(rel(fast.gain(), &k) < 1e-9, "{:.3e}", rel(fast.gain(), &k));
    }

    #[test]
    fn solve_parameters_are_read_from_the_table() {
        let mut p = params::ParamSet::default();
        assert_eq!(SolveConfig::from_params(&p), SolveConfig::FAST);
        p.set(params::Param::ATT_LQR_SOLVE, 0.0).unwrap();
        assert_eq!(SolveConfig::from_params(&p).mode, SolveMode::Exact);
        assert!(p.set(params::Param::ATT_LQR_REUSE_Q, -1.0).is_err());
    }
}
