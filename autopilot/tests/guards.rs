//! The guards inside the control and estimation cores, each driven past `finite::sanitize`
//! through the public API, so that removing the guard fails a test here.

use autopilot::control::attitude::{AttitudeLqr, SolveConfig};
use autopilot::estimator::{AttitudeEstimator, AttitudeEstimatorConfig};
use autopilot::flight::config;
use autopilot::ImuSample;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use params::{ParamSet, GRAVITY_M_S2};

/// The shipped attitude controller (weights, integrator and kept-gain solve from the table).
fn shipped_attitude() -> AttitudeLqr {
    let p = ParamSet::default();
    let mut c = AttitudeLqr::new(
        Vector3::from(params::Vehicle::default().inertia_kg_m2),
        config::attitude_weights(&p),
        config::attitude_integrator(&p),
    )
    .unwrap();
    c.set_solve(SolveConfig::from_params(&p));
    c
}

/// A non-finite attitude or rate must leave no trace: the controller that saw it flies
/// every later tick exactly as a twin that never did (its integrator, kept gain and
/// solver counters untouched), and the bad tick's torque is not finite, for the caller's
/// guard to see.
#[test]
fn a_non_finite_input_leaves_the_attitude_controller_as_if_it_never_came() {
    let mut seen = shipped_attitude();
    let mut twin = shipped_attitude();
    let q_ref = UnitQuaternion::identity();
    let z = Vector3::zeros();
    let dt = 0.001;
    // A held 3° roll error for 2 s winds the integrator up to something worth losing.
    let q = UnitQuaternion::from_euler_angles(3f64.to_radians(), 0.0, 0.0);
    for _ in 0..2000 {
        let a = seen.update(&q, &z, &q_ref, &z, dt, true);
        let b = twin.update(&q, &z, &q_ref, &z, dt, true);
        assert_eq!(a, b);
    }
    let wound = seen.update(&q, &z, &q_ref, &z, dt, true);
    twin.update(&q, &z, &q_ref, &z, dt, true);
    let nan_q = UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    let bad_inputs = [
        (nan_q, z),
        (q, Vector3::new(f64::NAN, 0.0, 0.0)),
        (q, Vector3::new(0.0, f64::INFINITY, 0.0)),
    ];
    for (bad_q, bad_rate) in bad_inputs {
        let tau = seen.update(&bad_q, &bad_rate, &q_ref, &z, dt, true);
        assert!(
            !tau.iter().all(|v| v.is_finite()),
            "{tau}: the guard downstream must see it"
        );
    }
    let mut later = vec![];
    for _ in 0..500 {
        let a = seen.update(&q, &z, &q_ref, &z, dt, true);
        let b = twin.update(&q, &z, &q_ref, &z, dt, true);
        later.push((a, b));
    }
    for (a, b) in &later {
        assert!(a.iter().all(|v| v.is_finite()), "{a}");
        assert_eq!(
            a, b,
            "poisoned: the integrator or the gain kept the bad tick"
        );
    }
    assert_eq!(seen.solve_failures(), 0, "a NaN reached the solver");
    assert_eq!(
        seen.solve_stats(),
        twin.solve_stats(),
        "a NaN reached the kept gain"
    );
    assert!(wound.x.abs() > 0.0);
    assert_eq!(seen.non_finite_inputs(), 3);
}

/// 5 °/s: the estimator's largest accepted gyro bias (`MAX_BIAS_RAD_S` in ekf.rs).
const MAX_BIAS_RAD_S: f64 = 0.0873;

/// A gyro that reads 0.2 rad/s on a still vehicle is beyond any bias the MPU-9250 has:
/// the estimator must not take more than 5 °/s of it for bias, whatever it sees.
#[test]
fn a_gyro_offset_beyond_the_bias_clamp_is_not_learned_as_bias() {
    let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
    let field = Vector3::new(18.0, 0.0, 45.0);
    let offset = Vector3::new(0.2, -0.2, 0.2);
    let mut worst: f64 = 0.0;
    for k in 0..60_000 {
        let imu = ImuSample {
            gyro_rad_s: offset,
            accel_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            mag: (k % 10 == 0).then_some(field),
        };
        est.update(&imu, 0.001);
        worst = worst.max(est.gyro_bias().amax());
    }
    println!(
        "gyro offset 0.2 rad/s: largest bias estimate {worst:.4} rad/s, at 60 s {:.4?}",
        est.gyro_bias()
    );
    assert!(
        worst <= MAX_BIAS_RAD_S + 1e-12,
        "learned {worst} rad/s of bias"
    );
}
