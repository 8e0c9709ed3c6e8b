//! The report's attitude controller as it describes it (§5.4, §7.1): the state
//! `x = [q, ω]` linearized at the current estimate every pass (eqs. 38–42), the virtual
//! input along `q` (eq. 51), `Q = q_weight·CᵀC` with `C` selecting the four quaternion
//! components, `R = r_weight·I₄`, the gain from the Schur-method CARE, and the law applied
//! to the error `q_e = q⁻¹ ⊗ q_r`, `ω_e = ω_r − ω` (eqs. 43–44) as `u = K·[q_e; ω_e]`,
//! all four components of `q_e` included. The estimate comes in with negative real part
//! (the hemisphere rule, §5.4.5) and the reference with positive, which is what makes
//! that sign of the law restoring. Yaw is disregarded as in the flights: the reference
//! takes the estimate's heading and τ_z is dropped (Algorithm 2 had none). An optional
//! integrator adds `ki·K_v·∫q_e,v dt`; the report flew with it off (§7.1).

use autopilot::control::care::{lqr, CareError};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3, Vector4};

use super::estimator::{negative_hemisphere, omega_matrix, wxyz};

/// Which Jacobians the relinearization uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Linearization {
    /// The derivatives of q̇ = ½ q ⊗ ω and Jω̇ = τ − ω × Jω.
    Corrected,
    /// Eqs. 40–41 as printed: rows 3–4 of ∂q̇/∂ω end `−q2` and `q1, q1` (should be `−q1`
    /// and `q0`), and ∂ω̇/∂ω = ω^× − J⁻¹ω^×J.
    AsPrinted,
}

/// How the gain is applied to the error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorForm {
    /// As the report writes it: `u = K·[q⁻¹ ⊗ q_r; ω_r − ω]` with K linearized at the
    /// estimate q. The torque is then K's projection of q_e onto the tangent at q, which
    /// vanishes at q ⊗ q = q_r: the vehicle settles at half the commanded angle, with
    /// twice the stiffness.
    Literal,
    /// The state regulated to the reference: `u = −K·[q − q_r; ω − ω_r]` with q_r in q's
    /// hemisphere. Settles at the command.
    Difference,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReportControllerConfig {
    /// Q = q_weight·CᵀC (the report: 100).
    pub q_weight: f64,
    /// R = r_weight·I₄ (the report: 0.1 in simulation, 0.2 in flight).
    pub r_weight: f64,
    pub linearization: Linearization,
    pub error_form: ErrorForm,
    /// Integrator gain relative to the proportional gain, 1/s (0: off, as flown).
    pub integrator_per_s: f64,
}

impl ReportControllerConfig {
    pub fn flight() -> Self {
        ReportControllerConfig {
            q_weight: 100.0,
            r_weight: 0.2,
            linearization: Linearization::Corrected,
            error_form: ErrorForm::Literal,
            integrator_per_s: 0.0,
        }
    }

    pub fn simulation() -> Self {
        ReportControllerConfig {
            r_weight: 0.1,
            ..Self::flight()
        }
    }
}

pub type Gain = SMatrix<f64, 4, 7>;

/// A = ∂ẋ/∂x and B_a (eqs. 38–42, 51) at attitude `q` (w, x, y, z) and rate `w`.
pub fn linearize(
    q: &Vector4<f64>,
    w: &Vector3<f64>,
    inertia: &Matrix3<f64>,
    inertia_inv: &Matrix3<f64>,
    lin: Linearization,
) -> (SMatrix<f64, 7, 7>, SMatrix<f64, 7, 4>) {
    let mut a = SMatrix::<f64, 7, 7>::zeros();
    a.fixed_view_mut::<4, 4>(0, 0)
        .copy_from(&(omega_matrix(w) * 0.5));
    let (q0, q1, q2, q3) = (q[0], q[1], q[2], q[3]);
    let dq_dw = match lin {
        Linearization::Corrected => SMatrix::<f64, 4, 3>::new(
            -q1, -q2, -q3, //
            q0, -q3, q2, //
            q3, q0, -q1, //
            -q2, q1, q0,
        ),
        Linearization::AsPrinted => SMatrix::<f64, 4, 3>::new(
            -q1, -q2, -q3, //
            q0, -q3, q2, //
            q3, q0, -q2, //
            -q2, q1, q1,
        ),
    } * 0.5;
    a.fixed_view_mut::<4, 3>(0, 4).copy_from(&dq_dw);
    let wx = w.cross_matrix();
    let dw_dw = match lin {
        Linearization::Corrected => inertia_inv * ((inertia * w).cross_matrix() - wx * inertia),
        Linearization::AsPrinted => wx - inertia_inv * wx * inertia,
    };
    a.fixed_view_mut::<3, 3>(4, 4).copy_from(&dw_dw);
    let mut b = SMatrix::<f64, 7, 4>::zeros();
    b.fixed_view_mut::<3, 3>(4, 0).copy_from(inertia_inv);
    b.fixed_view_mut::<4, 1>(0, 3).copy_from(q);
    (a, b)
}

#[derive(Clone, Debug)]
pub struct ReportController {
    cfg: ReportControllerConfig,
    inertia: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
    gain: Option<Gain>,
    integral: Vector3<f64>,
    /// Passes on which the CARE had no stabilizing solution (the last gain was kept).
    pub refusals: u32,
    pub last_refusal: Option<CareError>,
}

impl ReportController {
    pub fn new(cfg: ReportControllerConfig, inertia_kg_m2: [f64; 3]) -> Self {
        let inertia = Matrix3::from_diagonal(&Vector3::from(inertia_kg_m2));
        ReportController {
            cfg,
            inertia_inv: inertia.try_inverse().expect("positive inertia"),
            inertia,
            gain: None,
            integral: Vector3::zeros(),
            refusals: 0,
            last_refusal: None,
        }
    }

    /// Body torque, N·m (τ_z = 0), for the estimate `q` and rate `w` (body, rad/s), and a
    /// reference tilt `tilt_ref` (heading ignored), `dt_s` after the last pass.
    pub fn torque(
        &mut self,
        q: &UnitQuaternion<f64>,
        w: &Vector3<f64>,
        tilt_ref: &UnitQuaternion<f64>,
        dt_s: f64,
    ) -> Vector3<f64> {
        let qv = negative_hemisphere(wxyz(q));
        let (a, b) = linearize(
            &qv,
            w,
            &self.inertia,
            &self.inertia_inv,
            self.cfg.linearization,
        );
        let mut qm = SMatrix::<f64, 7, 7>::zeros();
        for i in 0..4 {
            qm[(i, i)] = self.cfg.q_weight;
        }
        let r = SMatrix::<f64, 4, 4>::identity() * self.cfg.r_weight;
        match lqr::<7, 4, 14>(&a, &b, &qm, &r) {
            Ok((k, _)) => self.gain = Some(k),
            Err(e) => {
                self.refusals += 1;
                self.last_refusal = Some(e);
            }
        }
        let Some(k) = self.gain else {
            return Vector3::zeros();
        };
        // Yaw disregarded: the reference keeps the estimate's heading.
        let (_, _, yaw) = q.euler_angles();
        let q_ref = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * tilt_ref;
        let mut q_r = wxyz(&q_ref);
        if q_r[0] < 0.0 {
            q_r = -q_r;
        }
        let q_r = nalgebra::Quaternion::new(q_r[0], q_r[1], q_r[2], q_r[3]);
        let q_est = nalgebra::Quaternion::new(qv[0], qv[1], qv[2], qv[3]);
        // `u = K·x` with x the error the law feeds back (sign folded in).
        let x = match self.cfg.error_form {
            ErrorForm::Literal => {
                let q_e = q_est.conjugate() * q_r;
                let w_e = -w;
                SMatrix::<f64, 7, 1>::from_column_slice(&[
                    q_e.w, q_e.i, q_e.j, q_e.k, w_e.x, w_e.y, w_e.z,
                ])
            }
            ErrorForm::Difference => {
                let q_r = if q_r.coords.dot(&q_est.coords) < 0.0 {
                    -q_r
                } else {
                    q_r
                };
                let d = q_r - q_est;
                SMatrix::<f64, 7, 1>::from_column_slice(&[d.w, d.i, d.j, d.k, -w.x, -w.y, -w.z])
            }
        };
        let u = k * x;
        let mut tau = Vector3::new(u[0], u[1], 0.0);
        if self.cfg.integrator_per_s > 0.0 {
            self.integral += Vector3::new(x[1], x[2], x[3]) * dt_s;
            let kv = k.fixed_view::<3, 3>(0, 1);
            let ti = kv * self.integral * self.cfg.integrator_per_s;
            tau += Vector3::new(ti.x, ti.y, 0.0);
        }
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const J: [f64; 3] = [0.081, 0.081, 0.142];

    #[test]
    fn pitch_error_gives_a_restoring_torque_of_the_lqr_size() {
        let mut c = ReportController::new(ReportControllerConfig::simulation(), J);
        let level = UnitQuaternion::identity();
        let up = UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0);
        let tau = c.torque(&level, &Vector3::zeros(), &up, 0.001);
        // Per axis, Q = 100 on q_v ≈ θ/2 and R = 0.1: K_q = √(Q/R) = 31.6, so
        // τ ≈ 31.6 · sin(5°) = 2.76 N·m nose-up, nothing on roll.
        assert!(
            (tau.y - 1000f64.sqrt() * 5f64.to_radians().sin()).abs() < 0.01,
            "{tau}"
        );
        assert!(tau.x.abs() < 1e-9 && tau.z == 0.0);
        // The same attitude with the other sign of quaternion gives the same torque.
        let flipped = UnitQuaternion::new_unchecked(-level.into_inner());
        let tau2 = c.torque(&flipped, &Vector3::zeros(), &up, 0.001);
        assert!((tau - tau2).norm() < 1e-9);
        // A nose-up rate is damped.
        let damp = c.torque(&up, &Vector3::new(0.0, 1.0, 0.0), &up, 0.001);
        assert!(damp.y < -0.1, "{damp}");
    }

    #[test]
    fn the_literal_law_settles_at_half_the_command_and_the_difference_law_at_it() {
        let up = UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0);
        let half = UnitQuaternion::from_euler_angles(0.0, 5f64.to_radians(), 0.0);
        let mut lit = ReportController::new(ReportControllerConfig::simulation(), J);
        let mut dif = ReportController::new(
            ReportControllerConfig {
                error_form: ErrorForm::Difference,
                ..ReportControllerConfig::simulation()
            },
            J,
        );
        let zero = Vector3::zeros();
        assert!(lit.torque(&half, &zero, &up, 0.001).norm() < 1e-9);
        assert!(dif.torque(&half, &zero, &up, 0.001).y > 1.0);
        assert!(dif.torque(&up, &zero, &up, 0.001).norm() < 1e-9);
        assert!(lit.torque(&up, &zero, &up, 0.001).y < -1.0);
        // From level both start with the same torque.
        let level = UnitQuaternion::identity();
        let a = lit.torque(&level, &zero, &up, 0.001);
        let b = dif.torque(&level, &zero, &up, 0.001);
        assert!((a - b).norm() < 0.01 * a.norm(), "{a} {b}");
    }

    #[test]
    fn printed_eq_40_leaves_yaw_without_input_at_hover_and_the_care_refuses() {
        let mut c = ReportController::new(
            ReportControllerConfig {
                linearization: Linearization::AsPrinted,
                ..ReportControllerConfig::simulation()
            },
            J,
        );
        let level = UnitQuaternion::identity();
        let tau = c.torque(&level, &Vector3::zeros(), &level, 0.001);
        assert_eq!(c.refusals, 1, "{:?}", c.last_refusal);
        assert_eq!(tau, Vector3::zeros());
    }
}
