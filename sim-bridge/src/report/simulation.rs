//! The report's own simulator (§3): attitude only, perfect attitude knowledge, the
//! controller's torque fed straight to the propagator (no motors, no mixing), held for
//! one loop period (the zero-order hold "simulated by the timestep size"), integrated
//! with the quaternion variational integrator in sub-steps.

use crate::rigid_body::variational_attitude_step;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use super::controller::{ReportController, ReportControllerConfig};

/// Which propagator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Propagator {
    /// Manchester & Peck's discrete Euler–Lagrange step (`rigid_body`).
    Variational,
    /// Algorithm 1 as printed: `f(φ) = √(1−φᵀφ)Jφ + φ×Jφ − (h/2)p_k + (h²/2)τ` and
    /// `ω⁺ = J⁻¹((2/h)√(1−φᵀφ)Jφ + φ×Jφ + hτ)`. Its printed f′ has a stray 2/h that would
    /// stall Newton, so φ is found with the Jacobian of the printed f: the root, not the
    /// iteration, is what the printed equations fix.
    Algorithm1AsPrinted,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReportSimConfig {
    pub controller: ReportControllerConfig,
    pub propagator: Propagator,
    /// Controller period = zero-order hold, s.
    pub loop_period_s: f64,
    /// Integration sub-step, s.
    pub integration_step_s: f64,
    /// Torque the propagator receives per N·m the controller asks for (1/g if the
    /// controller's output was in kgf·m, as the report's thrust fit "in kg" suggests).
    pub torque_scale: f64,
    pub inertia_kg_m2: [f64; 3],
}

impl ReportSimConfig {
    /// Our reading of what the report simulated: R = 0.1, the variational integrator, a
    /// 4 ms loop (its 100 kbps I²C loop, see `timing`), 1 ms sub-steps.
    pub fn report() -> Self {
        ReportSimConfig {
            controller: ReportControllerConfig::simulation(),
            propagator: Propagator::Variational,
            loop_period_s: 0.004,
            integration_step_s: 0.001,
            torque_scale: 1.0,
            inertia_kg_m2: [0.081, 0.081, 0.142],
        }
    }
}

/// One printed Algorithm 1 step.
fn algorithm1_step(
    q: &UnitQuaternion<f64>,
    w: &Vector3<f64>,
    j: &Matrix3<f64>,
    j_inv: &Matrix3<f64>,
    h: f64,
    tau: &Vector3<f64>,
) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let p = j * w;
    let mut phi = w * (h / 2.0);
    for _ in 0..50 {
        let jp = j * phi;
        let s = (1.0 - phi.norm_squared()).max(1e-12).sqrt();
        let f = jp * s + phi.cross(&jp) - p * (h / 2.0) + tau * (h * h / 2.0);
        let df = j * s - jp * phi.transpose() / s + phi.cross_matrix() * j - jp.cross_matrix();
        let Some(inv) = df.try_inverse() else { break };
        let d = inv * f;
        phi -= d;
        if d.norm() <= 1e-15 + 1e-13 * phi.norm() {
            break;
        }
    }
    let s = (1.0 - phi.norm_squared()).max(0.0).sqrt();
    let jp = j * phi;
    let w_next = j_inv * (jp * (s * 2.0 / h) + phi.cross(&jp) + tau * h);
    let f = Quaternion::new(s, phi.x, phi.y, phi.z);
    (UnitQuaternion::new_normalize(q.quaternion() * f), w_next)
}

/// Result of a simulated step.
#[derive(Clone, Debug)]
pub struct SimStep {
    /// (s since the step, pitch deg) at each loop pass.
    pub response: Vec<(f64, f64)>,
    /// Passes on which the CARE refused (the last gain was kept; zero torque before any).
    pub care_refusals: u32,
}

/// A `step_deg` pitch step from level rest, `duration_s` long.
pub fn pitch_step(cfg: &ReportSimConfig, step_deg: f64, duration_s: f64) -> SimStep {
    let j = Matrix3::from_diagonal(&Vector3::from(cfg.inertia_kg_m2));
    let j_inv = j.try_inverse().expect("positive inertia");
    let mut ctrl = ReportController::new(cfg.controller, cfg.inertia_kg_m2);
    let tilt_ref = UnitQuaternion::from_euler_angles(0.0, step_deg.to_radians(), 0.0);
    let (mut q, mut w) = (UnitQuaternion::identity(), Vector3::zeros());
    let substeps = (cfg.loop_period_s / cfg.integration_step_s)
        .round()
        .max(1.0) as usize;
    let h = cfg.loop_period_s / substeps as f64;
    let passes = (duration_s / cfg.loop_period_s).round() as usize;
    let mut response = Vec::with_capacity(passes);
    for k in 0..passes {
        let tau = ctrl.torque(&q, &w, &tilt_ref, cfg.loop_period_s) * cfg.torque_scale;
        for _ in 0..substeps {
            (q, w) = match cfg.propagator {
                Propagator::Variational => {
                    let s = variational_attitude_step(&q, &w, &j, &j_inv, h, &tau, &tau);
                    (s.attitude, s.rate_rad_s)
                }
                Propagator::Algorithm1AsPrinted => algorithm1_step(&q, &w, &j, &j_inv, h, &tau),
            };
        }
        response.push((
            (k + 1) as f64 * cfg.loop_period_s,
            q.euler_angles().1.to_degrees(),
        ));
    }
    SimStep {
        response,
        care_refusals: ctrl.refusals,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printed_algorithm_1_leaves_the_rate_untouched_by_torque() {
        // About a principal axis the printed τ terms cancel in ω⁺ exactly, and the
        // attitude moves the wrong way by h²τ/J per step.
        let j = Matrix3::from_diagonal(&Vector3::new(0.081, 0.081, 0.142));
        let ji = j.try_inverse().unwrap();
        let tau = Vector3::new(0.0, 1.0, 0.0);
        // At rest and level.
        let (q0, w0) = (UnitQuaternion::identity(), Vector3::zeros());
        let (q, w) = algorithm1_step(&q0, &w0, &j, &ji, 0.001, &tau);
        assert!(w.norm() < 1e-12, "{w}");
        let pitch = q.euler_angles().1;
        assert!((pitch + 1e-6 / 0.081).abs() < 1e-9, "{pitch}");
        // The variational step spins it up by hτ/J and pitches it by +h²τ/(2J).
        let s = variational_attitude_step(&q0, &w0, &j, &ji, 0.001, &tau, &tau);
        assert!((s.rate_rad_s.y - 0.001 / 0.081).abs() < 1e-9);
        assert!((s.attitude.euler_angles().1 - 0.5e-6 / 0.081).abs() < 1e-9);
    }

    #[test]
    fn the_lqr_alone_is_well_damped_and_a_kgf_torque_rings_at_48_percent() {
        use super::super::controller::ErrorForm;
        use super::super::StepMetrics;
        let difference = ReportSimConfig {
            loop_period_s: 0.001,
            controller: ReportControllerConfig {
                error_form: ErrorForm::Difference,
                ..ReportControllerConfig::simulation()
            },
            ..ReportSimConfig::report()
        };
        let m = StepMetrics::of(&pitch_step(&difference, 10.0, 4.0).response, 10.0);
        // Q = 100 on q_v only gives ζ = 1/√2 per axis: 4.3 % continuous.
        assert!((m.overshoot_pct - 4.3).abs() < 1.0, "{m:?}");
        let kgf = ReportSimConfig {
            torque_scale: 1.0 / params::GRAVITY_M_S2,
            ..difference
        };
        let m = StepMetrics::of(&pitch_step(&kgf, 10.0, 4.0).response, 10.0);
        // Both gains /g: ζ = 0.707/√g = 0.226, e^(−πζ/√(1−ζ²)) = 48 %.
        assert!((m.overshoot_pct - 48.2).abs() < 2.0, "{m:?}");
        // The literal law stops at half the command.
        let literal = ReportSimConfig {
            controller: ReportControllerConfig::simulation(),
            ..difference
        };
        let m = StepMetrics::of(&pitch_step(&literal, 10.0, 4.0).response, 10.0);
        assert!((m.settled - 5.0).abs() < 0.05, "{m:?}");
    }
}
