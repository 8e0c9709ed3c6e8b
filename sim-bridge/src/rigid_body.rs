//! 6-DOF rigid body: the report's equations of motion (eq. 8, 11) integrated with a
//! quaternion variational integrator for attitude and a velocity-Verlet (trapezoidal)
//! step for translation, plus a flat ground at z = 0 NED.
//!
//! Frames: world NED, body FRD. `attitude` is a Hamilton quaternion body→NED, so
//! `v_ned = q ⊗ v_body ⊗ q*`. Units SI.
//!
//! # Attitude: the quaternion variational integrator (Manchester & Peck 2016)
//!
//! The step is `q_{k+1} = q_k ⊗ f_k` with `f_k = [s, φ]`, `s = √(1 − φᵀφ)`, so every
//! step is a unit quaternion by construction. The body rate over the step is
//! approximated by `ω ≈ (2/h) φ` (since `f ≈ [1, (h/2) ω]`), so the discrete Lagrangian
//! is `L_d(q_k, q_{k+1}) = h · ½ (2φ/h)ᵀ J (2φ/h) = (2/h) φᵀ J φ`.
//!
//! Vary each quaternion in the body frame, `δq_k = ½ q_k ⊗ [0, δθ_k]`. Then
//! `δf_k = −½ [0, δθ_k] ⊗ f_k + ½ f_k ⊗ [0, δθ_{k+1}]`, whose vector part is
//! `δφ_k = ½ (−s δθ_k + φ × δθ_k) + ½ (s δθ_{k+1} + φ × δθ_{k+1})`.
//! With `δL_d = (4/h) (Jφ)ᵀ δφ` and `(Jφ)ᵀ (φ × δθ) = −δθᵀ (φ × Jφ)`:
//!
//! * `D₁L_d = −(2/h) [s Jφ + φ × Jφ]`   (coefficient of `δθ_k`)
//! * `D₂L_d =  (2/h) [s Jφ − φ × Jφ]`   (coefficient of `δθ_{k+1}`)
//!
//! The body torque does virtual work `τ · δθ`; a trapezoidal quadrature of it over the
//! step gives the discrete forces `F⁻ = (h/2) τ_k` and `F⁺ = (h/2) τ_{k+1}`. The forced
//! discrete Legendre transforms (Lagrange–d'Alembert) with `p = Jω` are
//!
//! ```text
//!   Jω_k     = −D₁L_d − F⁻  ⇒  (2/h) [s Jφ + φ × Jφ] = Jω_k + (h/2) τ_k       (solve for φ)
//!   Jω_{k+1} =  D₂L_d + F⁺  ⇒  Jω_{k+1} = (2/h) [s Jφ − φ × Jφ] + (h/2) τ_{k+1}
//! ```
//!
//! Expanding with `φ ≈ (h/2) ω̄` gives `Jω̄ = Jω_k + (h/2)(τ − ω̄ × Jω̄)` and
//! `Jω_{k+1} = Jω̄ + (h/2)(τ − ω̄ × Jω̄)`: Euler's equation `Jω̇ = τ − ω × Jω`, which
//! fixes the signs. (The report's Algorithm 1 puts `τ h²/2` in the residual and `h τ` in
//! the update, and drops the `−φ × Jφ` sign flip; both are slips.)
//!
//! With `τ = 0` the world momentum is conserved exactly: for `a = Jφ`,
//! `R(f)(s a − φ × a) = s a + φ × a` (use `s² + φᵀφ = 1`), so
//! `R(q_{k+1}) Jω_{k+1} = R(q_k) Jω_k`. So is the kinetic energy: `Jω_k` and `Jω_{k+1}`
//! differ only in the sign of `φ × a`, and the cross term `aᵀ J⁻¹ (φ × a) = φᵀ(φ × a)`
//! vanishes, so `ωᵀJω` is the same at both ends. The first equation is solved for φ by Newton's
//! method from `φ₀ = (h/2) ω_k` with Jacobian
//! `s J − Jφ φᵀ / s + [φ]× J − [Jφ]×`.
//!
//! # Translation
//!
//! The same construction for `L_d = h [½ m |Δx/h|²] ` with trapezoidal forcing gives
//! velocity Verlet: `v_½ = v_k + (h/2m) F_k`, `x_{k+1} = x_k + h v_½`,
//! `v_{k+1} = v_½ + (h/2m) F_{k+1}`. `F` is gravity, thrust rotated by the attitude at
//! each end of the step, and linear drag `c (w − v)` against the airspeed; the drag at
//! `k+1` depends on `v_{k+1}` linearly, so that end is solved exactly.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Standard gravity, m/s² (down in NED).
pub const GRAVITY_M_S2: f64 = params::GRAVITY_M_S2;

/// Newton stops when the step is this small relative to |φ|; error then is ~its square.
const NEWTON_REL_TOL: f64 = 1e-12;
const NEWTON_MAX_ITER: u32 = 20;

/// Kinematic state of the body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBodyState {
    /// Position of the centre of mass, NED, m (altitude is `-z`).
    pub pos_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub vel_ned_m_s: Vector3<f64>,
    /// Attitude, body (FRD) → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Angular rate of the body relative to NED, in body axes (FRD), rad/s.
    pub rate_rad_s: Vector3<f64>,
}

impl Default for RigidBodyState {
    /// At rest on the ground at the origin, level, facing north.
    fn default() -> Self {
        RigidBodyState {
            pos_ned_m: Vector3::zeros(),
            vel_ned_m_s: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            rate_rad_s: Vector3::zeros(),
        }
    }
}

impl RigidBodyState {
    /// At rest in the air at `alt_m` above the origin, level, facing north.
    pub fn hovering_at(alt_m: f64) -> Self {
        RigidBodyState {
            pos_ned_m: Vector3::new(0.0, 0.0, -alt_m),
            ..Default::default()
        }
    }
}

/// Force and torque on the body, body axes (FRD): N and N·m, about the centre of mass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    pub force_body_n: Vector3<f64>,
    pub torque_body_n_m: Vector3<f64>,
}

/// Result of one attitude step.
#[derive(Clone, Copy, Debug)]
pub struct AttitudeStep {
    /// Body → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Body rate, rad/s.
    pub rate_rad_s: Vector3<f64>,
    /// Newton iterations spent on φ (including the one that met the tolerance).
    pub newton_iterations: u32,
}

/// One step of the quaternion variational integrator (see the module docs).
///
/// `inertia` and `inertia_inv` are the body inertia (kg·m²) and its inverse; `h_s` the
/// step, s; `torque_start` / `torque_end` the body torque (N·m) at the two ends of the
/// step (pass the same value for a zero-order hold).
pub fn variational_attitude_step(
    attitude: &UnitQuaternion<f64>,
    rate_rad_s: &Vector3<f64>,
    inertia: &Matrix3<f64>,
    inertia_inv: &Matrix3<f64>,
    h_s: f64,
    torque_start: &Vector3<f64>,
    torque_end: &Vector3<f64>,
) -> AttitudeStep {
    let h = h_s;
    // Residual g(φ) = s Jφ + φ × Jφ − (h/2)(Jω_k + (h/2) τ_k).
    let target = (inertia * rate_rad_s + torque_start * (h / 2.0)) * (h / 2.0);
    let mut phi = rate_rad_s * (h / 2.0);
    let mut iterations = 0;
    while iterations < NEWTON_MAX_ITER {
        iterations += 1;
        let j_phi = inertia * phi;
        // Clamped so a wild input cannot give NaN; a rotation near π per step is
        // already far outside the integrator's validity.
        let s = (1.0 - phi.norm_squared()).max(1e-12).sqrt();
        let residual = j_phi * s + phi.cross(&j_phi) - target;
        let jacobian = inertia * s - j_phi * phi.transpose() / s + phi.cross_matrix() * inertia
            - j_phi.cross_matrix();
        let Some(jac_inv) = jacobian.try_inverse() else {
            break;
        };
        let delta = jac_inv * residual;
        phi -= delta;
        if delta.norm() <= NEWTON_REL_TOL * phi.norm() {
            break;
        }
    }
    let s = (1.0 - phi.norm_squared()).max(0.0).sqrt();
    let j_phi = inertia * phi;
    let momentum_next = (j_phi * s - phi.cross(&j_phi)) * (2.0 / h) + torque_end * (h / 2.0);
    let f = Quaternion::new(s, phi.x, phi.y, phi.z);
    // No renormalisation: f is unit by construction, and the tests check that the norm
    // holds without help.
    let attitude = UnitQuaternion::new_unchecked(attitude.quaternion() * f);
    AttitudeStep {
        attitude,
        rate_rad_s: inertia_inv * momentum_next,
        newton_iterations: iterations,
    }
}

/// The airframe as a rigid body on a flat ground at z = 0 NED.
///
/// Contact is a sticky, levelling ground: the body resting on it stays put, level, with
/// no sliding, until the upward force exceeds its weight; a body coming down through
/// z = 0 stops there, is set level (keeping its heading) and rests.
#[derive(Clone, Debug)]
pub struct RigidBody {
    state: RigidBodyState,
    mass_kg: f64,
    inertia: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
    drag_n_per_m_s: f64,
    on_ground: bool,
    newton_iterations: u32,
}

impl RigidBody {
    /// A body at rest on the ground. `inertia_kg_m2` is the body-frame inertia matrix,
    /// `drag_n_per_m_s` the linear drag coefficient against airspeed, N·s/m.
    pub fn new(mass_kg: f64, inertia_kg_m2: Matrix3<f64>, drag_n_per_m_s: f64) -> Self {
        let inertia_inv = inertia_kg_m2
            .try_inverse()
            .expect("inertia matrix must be invertible");
        RigidBody {
            state: RigidBodyState::default(),
            mass_kg,
            inertia: inertia_kg_m2,
            inertia_inv,
            drag_n_per_m_s,
            on_ground: true,
            newton_iterations: 0,
        }
    }

    /// The vehicle file's airframe, at rest on the ground.
    pub fn from_vehicle(vehicle: &params::Vehicle) -> Self {
        let inertia = Matrix3::from_diagonal(&Vector3::from(vehicle.inertia_kg_m2));
        Self::new(vehicle.mass_kg, inertia, vehicle.drag.linear_n_per_m_s)
    }

    pub fn state(&self) -> &RigidBodyState {
        &self.state
    }

    /// Places the body. At or below z = 0 it is put on the ground: z = 0, at rest,
    /// level with its heading kept.
    pub fn set_state(&mut self, state: RigidBodyState) {
        self.state = state;
        self.on_ground = false;
        if state.pos_ned_m.z >= 0.0 {
            self.rest_on_ground();
        }
    }

    pub fn on_ground(&self) -> bool {
        self.on_ground
    }

    /// Turns a body resting on the ground to `attitude` at `rate_rad_s` (body), as a hand
    /// holding it does: the ground keeps it in place. Ignored in the air.
    pub fn turn_on_ground(&mut self, attitude: UnitQuaternion<f64>, rate_rad_s: Vector3<f64>) {
        if self.on_ground {
            self.state.attitude = attitude;
            self.state.rate_rad_s = rate_rad_s;
        }
    }

    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    /// Newton iterations of the last attitude step (0 while resting on the ground).
    pub fn newton_iterations(&self) -> u32 {
        self.newton_iterations
    }

    /// Linear drag on the body from the air, NED, N; `wind_ned_m_s` is the air velocity.
    pub fn drag_force_ned_n(&self, wind_ned_m_s: &Vector3<f64>) -> Vector3<f64> {
        (wind_ned_m_s - self.state.vel_ned_m_s) * self.drag_n_per_m_s
    }

    /// What an ideal accelerometer at the centre of mass measures, NED, m/s²: the
    /// acceleration minus gravity (resting on the ground it is `(0, 0, −g)`).
    pub fn specific_force_ned_m_s2(
        &self,
        wrench: &Wrench,
        wind_ned_m_s: &Vector3<f64>,
    ) -> Vector3<f64> {
        if self.on_ground {
            return Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
        }
        (self.state.attitude * wrench.force_body_n + self.drag_force_ned_n(wind_ned_m_s))
            / self.mass_kg
    }

    /// Advances by `h_s` seconds. The wrenches and winds are the values at the start
    /// and the end of the step (trapezoidal forcing).
    pub fn step(
        &mut self,
        h_s: f64,
        wrench_start: &Wrench,
        wrench_end: &Wrench,
        wind_start_ned_m_s: &Vector3<f64>,
        wind_end_ned_m_s: &Vector3<f64>,
    ) {
        let m = self.mass_kg;
        let c = self.drag_n_per_m_s;
        let gravity_n = Vector3::new(0.0, 0.0, m * GRAVITY_M_S2);
        let s0 = self.state;
        let force_start = s0.attitude * wrench_start.force_body_n
            + gravity_n
            + (wind_start_ned_m_s - s0.vel_ned_m_s) * c;

        if self.on_ground {
            // The ground pushes back as hard as needed; only a net upward force lifts off.
            if force_start.z >= 0.0 {
                self.newton_iterations = 0;
                return;
            }
            self.on_ground = false;
        }

        let att = variational_attitude_step(
            &s0.attitude,
            &s0.rate_rad_s,
            &self.inertia,
            &self.inertia_inv,
            h_s,
            &wrench_start.torque_body_n_m,
            &wrench_end.torque_body_n_m,
        );
        self.newton_iterations = att.newton_iterations;

        let vel_half = s0.vel_ned_m_s + force_start * (h_s / (2.0 * m));
        let pos = s0.pos_ned_m + vel_half * h_s;
        // v₁ = v½ + (h/2m)(R₁F + mg + c(w₁ − v₁)), solved for v₁.
        let force_end_no_drag =
            att.attitude * wrench_end.force_body_n + gravity_n + wind_end_ned_m_s * c;
        let vel = (vel_half + force_end_no_drag * (h_s / (2.0 * m))) / (1.0 + h_s * c / (2.0 * m));

        self.state = RigidBodyState {
            pos_ned_m: pos,
            vel_ned_m_s: vel,
            attitude: att.attitude,
            rate_rad_s: att.rate_rad_s,
        };
        if pos.z > 0.0 {
            self.rest_on_ground();
        }
    }

    /// Stops the body on the ground: z = 0, at rest, level, heading kept.
    fn rest_on_ground(&mut self) {
        let (_, _, yaw) = self.state.attitude.euler_angles();
        self.state.pos_ned_m.z = 0.0;
        self.state.vel_ned_m_s = Vector3::zeros();
        self.state.rate_rad_s = Vector3::zeros();
        self.state.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        self.on_ground = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn asymmetric_inertia() -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(0.05, 0.10, 0.15))
    }

    fn world_momentum(q: &UnitQuaternion<f64>, j: &Matrix3<f64>, w: &Vector3<f64>) -> Vector3<f64> {
        q * (j * w)
    }

    fn kinetic_energy(j: &Matrix3<f64>, w: &Vector3<f64>) -> f64 {
        0.5 * w.dot(&(j * w))
    }

    /// Classic RK4 of q̇ = ½ q ⊗ [0, ω], Jω̇ = τ − ω × Jω, normalising q each step.
    fn rk4_step(
        q: &UnitQuaternion<f64>,
        w: &Vector3<f64>,
        j: &Matrix3<f64>,
        j_inv: &Matrix3<f64>,
        tau: &Vector3<f64>,
        h: f64,
    ) -> (UnitQuaternion<f64>, Vector3<f64>) {
        let deriv = |q: &Quaternion<f64>, w: &Vector3<f64>| {
            let qd = q * Quaternion::from_imag(*w) * 0.5;
            let wd = j_inv * (tau - w.cross(&(j * w)));
            (qd, wd)
        };
        let q0 = *q.quaternion();
        let (k1q, k1w) = deriv(&q0, w);
        let (k2q, k2w) = deriv(&(q0 + k1q * (h / 2.0)), &(w + k1w * (h / 2.0)));
        let (k3q, k3w) = deriv(&(q0 + k2q * (h / 2.0)), &(w + k2w * (h / 2.0)));
        let (k4q, k4w) = deriv(&(q0 + k3q * h), &(w + k3w * h));
        let q1 = q0 + (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (h / 6.0);
        let w1 = w + (k1w + k2w * 2.0 + k3w * 2.0 + k4w) * (h / 6.0);
        (UnitQuaternion::from_quaternion(q1), w1)
    }

    #[test]
    fn vi_conserves_momentum_and_bounds_energy_near_the_intermediate_axis() {
        let j = asymmetric_inertia();
        let j_inv = j.try_inverse().unwrap();
        let h: f64 = 0.01;
        let w0 = Vector3::new(0.02, 4.0, 0.02);
        let zero = Vector3::zeros();
        let l0 = world_momentum(&UnitQuaternion::identity(), &j, &w0);
        let e0 = kinetic_energy(&j, &w0);

        let (mut q, mut w) = (UnitQuaternion::identity(), w0);
        let (mut q_rk, mut w_rk) = (q, w);
        let (mut vi_l_err, mut vi_e_err, mut vi_norm_err) = (0.0_f64, 0.0_f64, 0.0_f64);
        let mut rk_l_err = 0.0_f64;
        let mut rk_e_end = 0.0;
        let mut rk_e_at_10s = 0.0;
        let steps = (100.0 / h).round() as usize;
        for k in 1..=steps {
            let s = variational_attitude_step(&q, &w, &j, &j_inv, h, &zero, &zero);
            q = s.attitude;
            w = s.rate_rad_s;
            vi_l_err = vi_l_err.max((world_momentum(&q, &j, &w) - l0).norm() / l0.norm());
            vi_e_err = vi_e_err.max((kinetic_energy(&j, &w) - e0).abs() / e0);
            vi_norm_err = vi_norm_err.max((q.quaternion().norm() - 1.0).abs());

            (q_rk, w_rk) = rk4_step(&q_rk, &w_rk, &j, &j_inv, &zero, h);
            rk_l_err = rk_l_err.max((world_momentum(&q_rk, &j, &w_rk) - l0).norm() / l0.norm());
            rk_e_end = (kinetic_energy(&j, &w_rk) - e0) / e0;
            if k == steps / 10 {
                rk_e_at_10s = rk_e_end;
            }
        }
        // Energy of the VI at the end, to show it has not drifted.
        let vi_e_end = (kinetic_energy(&j, &w) - e0) / e0;
        println!(
            "VI: |ΔL|/L max {vi_l_err:.2e}, |ΔE|/E max {vi_e_err:.2e}, end {vi_e_end:.2e}, \
             norm err {vi_norm_err:.2e}; RK4: |ΔL|/L max {rk_l_err:.2e}, ΔE/E {rk_e_at_10s:.2e} \
             at 10 s, {rk_e_end:.2e} at 100 s"
        );
        // README: "angular momentum to 1e-12"; margin 2x for platform rounding.
        assert!(vi_l_err < 2e-12, "VI momentum error {vi_l_err:e}");
        assert!(vi_e_err < 2e-3, "VI energy error {vi_e_err:e}");
        assert!(
            vi_norm_err < 1e-12,
            "VI quaternion norm error {vi_norm_err:e}"
        );
        assert!(
            rk_l_err > 1e3 * vi_l_err,
            "RK4 momentum error {rk_l_err:e} vs VI {vi_l_err:e}"
        );
        assert!(
            rk_e_end.abs() > 100.0 * vi_e_err,
            "RK4 energy drift {rk_e_end:e} vs VI {vi_e_err:e}"
        );
        // RK4's error is a drift: it keeps growing, one-signed.
        assert!(rk_e_end.abs() > 5.0 * rk_e_at_10s.abs() && rk_e_end * rk_e_at_10s > 0.0);
    }

    #[test]
    fn vi_matches_fine_rk4_under_constant_torque() {
        let j = asymmetric_inertia();
        let j_inv = j.try_inverse().unwrap();
        let tau = Vector3::new(0.02, -0.03, 0.01);
        let w0 = Vector3::new(1.0, -2.0, 0.5);
        let q0 = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);

        let (mut q, mut w) = (q0, w0);
        let h: f64 = 0.0005;
        let mut max_iter = 0;
        for _ in 0..(1.0 / h).round() as usize {
            let s = variational_attitude_step(&q, &w, &j, &j_inv, h, &tau, &tau);
            (q, w) = (s.attitude, s.rate_rad_s);
            max_iter = max_iter.max(s.newton_iterations);
        }
        let (mut q_rk, mut w_rk) = (q0, w0);
        let h_fine: f64 = 1e-5;
        for _ in 0..(1.0 / h_fine).round() as usize {
            (q_rk, w_rk) = rk4_step(&q_rk, &w_rk, &j, &j_inv, &tau, h_fine);
        }
        let angle_err = q.angle_to(&q_rk);
        let rate_err = (w - w_rk).norm();
        println!("after 1 s: angle error {angle_err:.2e} rad, rate error {rate_err:.2e} rad/s, Newton ≤ {max_iter}");
        assert!(angle_err < 1e-5, "angle error {angle_err:e}");
        assert!(rate_err < 1e-5, "rate error {rate_err:e}");
        assert!(max_iter <= 5, "Newton took {max_iter} iterations");
    }

    #[test]
    fn newton_converges_within_five_iterations_at_flight_rates() {
        let j = Matrix3::from_diagonal(&Vector3::new(0.081, 0.081, 0.142));
        let j_inv = j.try_inverse().unwrap();
        let tau = Vector3::new(0.5, -0.5, 0.05);
        for w in [
            Vector3::new(0.1, 0.0, 0.0),
            Vector3::new(3.0, -2.0, 1.0),
            Vector3::new(10.0, 10.0, 5.0),
        ] {
            let s = variational_attitude_step(
                &UnitQuaternion::identity(),
                &w,
                &j,
                &j_inv,
                0.0005,
                &tau,
                &tau,
            );
            println!(
                "ω = {:?} rad/s: {} Newton iterations",
                w.as_slice(),
                s.newton_iterations
            );
            assert!(
                s.newton_iterations <= 5,
                "{} iterations at ω = {w:?}",
                s.newton_iterations
            );
        }
    }

    #[test]
    fn positive_roll_torque_rolls_right_wing_down() {
        let j = Matrix3::from_diagonal(&Vector3::new(0.081, 0.081, 0.142));
        let j_inv = j.try_inverse().unwrap();
        let tau = Vector3::new(0.1, 0.0, 0.0);
        let (mut q, mut w) = (UnitQuaternion::identity(), Vector3::zeros());
        for _ in 0..200 {
            let s = variational_attitude_step(&q, &w, &j, &j_inv, 0.0005, &tau, &tau);
            (q, w) = (s.attitude, s.rate_rad_s);
        }
        // The right wing (body +y) now points partly down (NED +z).
        let right_wing_ned = q * Vector3::y();
        assert!(right_wing_ned.z > 0.0, "right wing at {right_wing_ned:?}");
        // θ = ½ (τ/J) t² after 0.1 s.
        let (roll, _, _) = q.euler_angles();
        assert!(
            (roll - 0.5 * 0.1 / 0.081 * 0.01).abs() < 1e-6,
            "roll {roll}"
        );
    }

    fn still_air() -> Vector3<f64> {
        Vector3::zeros()
    }

    #[test]
    fn free_fall_matches_half_g_t_squared() {
        let mut body = RigidBody::new(1.0, Matrix3::identity() * 0.1, 0.0);
        body.set_state(RigidBodyState::hovering_at(100.0));
        let off = Wrench::default();
        let h: f64 = 0.0005;
        for _ in 0..(2.0 / h).round() as usize {
            body.step(h, &off, &off, &still_air(), &still_air());
        }
        let fallen_m = body.state().pos_ned_m.z + 100.0;
        let expected_m = 0.5 * GRAVITY_M_S2 * 4.0;
        assert!(
            (fallen_m - expected_m).abs() < 1e-9,
            "fell {fallen_m} m, expected {expected_m}"
        );
        assert!((body.state().vel_ned_m_s.z - 2.0 * GRAVITY_M_S2).abs() < 1e-9);
    }

    #[test]
    fn drag_gives_terminal_velocity_mg_over_c() {
        let mut body = RigidBody::new(1.0, Matrix3::identity() * 0.1, 0.25);
        body.set_state(RigidBodyState::hovering_at(10_000.0));
        let off = Wrench::default();
        for _ in 0..60_000 {
            body.step(0.001, &off, &off, &still_air(), &still_air());
        }
        let v = body.state().vel_ned_m_s.z;
        assert!(
            (v - GRAVITY_M_S2 / 0.25).abs() < 1e-3 * v,
            "terminal {v} m/s"
        );
    }

    #[test]
    fn ground_holds_a_body_whose_thrust_is_below_its_weight() {
        let mut body = RigidBody::new(1.0, Matrix3::identity() * 0.1, 0.25);
        let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0);
        body.set_state(RigidBodyState {
            attitude: heading,
            ..Default::default()
        });
        // 90 % of the weight, a roll torque and a crosswind: still nothing moves.
        let push = Wrench {
            force_body_n: Vector3::new(0.0, 0.0, -0.9 * GRAVITY_M_S2),
            torque_body_n_m: Vector3::new(0.2, 0.0, 0.0),
        };
        let wind = Vector3::new(5.0, 0.0, 0.0);
        for _ in 0..2000 {
            body.step(0.0005, &push, &push, &wind, &wind);
        }
        assert!(body.on_ground());
        assert_eq!(body.state().pos_ned_m, Vector3::zeros());
        assert!(body.state().attitude.angle_to(&heading) < 1e-12);
        // Then 110 % of the weight lifts it: x(t) = (a/k)(t − (1 − e^(−kt))/k) with
        // a = 0.1 g and k = c/m under drag.
        let lift = Wrench {
            force_body_n: Vector3::new(0.0, 0.0, -1.1 * GRAVITY_M_S2),
            ..Default::default()
        };
        for _ in 0..2000 {
            body.step(0.0005, &lift, &lift, &still_air(), &still_air());
        }
        assert!(!body.on_ground());
        let alt = -body.state().pos_ned_m.z;
        let (a, k) = (0.1 * GRAVITY_M_S2, 0.25);
        let expected = a / k * (1.0 - (1.0 - (-k).exp()) / k);
        assert!(
            (alt - expected).abs() < 1e-3 * expected,
            "alt {alt}, expected {expected}"
        );
    }

    #[test]
    fn a_dropped_body_lands_and_stays_level() {
        let mut body = RigidBody::new(1.0, Matrix3::identity() * 0.1, 0.0);
        let tilted = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.5);
        body.set_state(RigidBodyState {
            attitude: tilted,
            ..RigidBodyState::hovering_at(1.0)
        });
        let off = Wrench::default();
        for _ in 0..4000 {
            body.step(0.0005, &off, &off, &still_air(), &still_air());
        }
        let s = body.state();
        assert!(body.on_ground());
        assert_eq!(s.pos_ned_m.z, 0.0);
        assert_eq!(s.vel_ned_m_s, Vector3::zeros());
        let (roll, pitch, yaw) = s.attitude.euler_angles();
        assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12 && (yaw - 0.5).abs() < 1e-9);
    }
}
