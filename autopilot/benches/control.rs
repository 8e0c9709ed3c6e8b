//! Control-loop benchmarks. Each group is one `fn(&mut Criterion)` listed in
//! `criterion_group!`; ids are `group/function` (e.g. `care/attitude`).
//!
//! Run one with `cargo bench -p autopilot --bench control -- care/attitude`.

use std::hint::black_box;

use autopilot::control::attitude::linearize;
use autopilot::control::care::{lqr, lqr_warm};
use autopilot::control::schur::RealSchur;
use autopilot::flight::{Command, FlightCore};
use autopilot::{ImuSample, PositionFix, Sensors};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{SMatrix, Vector3, Vector4};

mod common;
use common::assert_no_allocation;

const INERTIA_KG_M2: [f64; 3] = [0.081, 0.081, 0.142];

type AttitudeProblem = (
    SMatrix<f64, 7, 7>,
    SMatrix<f64, 7, 4>,
    SMatrix<f64, 7, 7>,
    SMatrix<f64, 4, 4>,
);

/// The attitude LQR problem at hover: x = [qw qx qy qz ωx ωy ωz], u = [τx τy τz u_virtual],
/// A = [0₄ₓ₄ ½E; 0 0], B = [0₄ₓ₃ q; I⁻¹ 0] at q = (1,0,0,0), Q = 100·I₇, R = 0.1·I₄.
fn attitude_problem() -> AttitudeProblem {
    attitude_problem_at(Vector4::new(1.0, 0.0, 0.0, 0.0), Vector3::zeros())
}

/// The attitude model linearized away from hover, as the controller re-solves it in flight:
/// q = 40° about (1, 2, 3)/√14, ω = (0.5, −0.3, 0.2) rad/s. No decoupling left to exploit.
fn attitude_problem_tilted() -> AttitudeProblem {
    let half_angle = 20f64.to_radians();
    let axis = Vector3::new(1.0, 2.0, 3.0).normalize() * half_angle.sin();
    let q = Vector4::new(half_angle.cos(), axis.x, axis.y, axis.z);
    attitude_problem_at(q, Vector3::new(0.5, -0.3, 0.2))
}

/// The flight controller's own linearization at `q` (w,x,y,z) and body rate `rate`, with
/// the benchmark weights Q = 100·I₇, R = 0.1·I₄.
fn attitude_problem_at(q: Vector4<f64>, rate: Vector3<f64>) -> AttitudeProblem {
    let (a, b) = linearize(&q, &rate, &Vector3::from(INERTIA_KG_M2));
    (a, b, SMatrix::identity() * 100.0, SMatrix::identity() * 0.1)
}

/// The Hamiltonian `[A, −B R⁻¹ Bᵀ; −Q, −Aᵀ]` that the CARE solver factors.
fn hamiltonian((a, b, q, r): AttitudeProblem) -> SMatrix<f64, 14, 14> {
    let g = b * r.try_inverse().expect("R invertible") * b.transpose();
    let mut z = SMatrix::<f64, 14, 14>::zeros();
    z.fixed_view_mut::<7, 7>(0, 0).copy_from(&a);
    z.fixed_view_mut::<7, 7>(0, 7).copy_from(&-g);
    z.fixed_view_mut::<7, 7>(7, 0).copy_from(&-q);
    z.fixed_view_mut::<7, 7>(7, 7).copy_from(&-a.transpose());
    z
}

/// The full LQR solve (Schur, reorder, S, verification, K) that the attitude loop runs
/// every tick: at hover (`care/attitude`) and at a general attitude and rate.
fn bench_care(c: &mut Criterion) {
    let mut group = c.benchmark_group("care");
    for (name, (a, b, q, r)) in [
        ("attitude", attitude_problem()),
        ("attitude_tilted", attitude_problem_tilted()),
    ] {
        assert_no_allocation(name, || lqr::<7, 4, 14>(&a, &b, &q, &r))
            .expect("attitude LQR solves");
        group.bench_function(name, |bench| {
            bench.iter(|| {
                lqr::<7, 4, 14>(black_box(&a), black_box(&b), black_box(&q), black_box(&r))
            })
        });
    }
    // The fast path's re-solve: Newton–Kleinman from the solution at a point two default
    // reuse radii away (0.01 of quaternion, 0.2 rad/s), as after a quick move.
    // With the shipped weights (ATT_LQR_Q_ANG 40, Q_YAW 0.25, Q_RATE 0.1, R 0.1).
    let q = SMatrix::<f64, 7, 7>::from_diagonal(&SMatrix::<f64, 7, 1>::from_column_slice(&[
        40.0, 40.0, 40.0, 10.0, 0.1, 0.1, 0.1,
    ]));
    let (a, b, _, r) = attitude_problem_tilted();
    let half_angle = 20f64.to_radians();
    let axis = Vector3::new(1.0, 2.0, 3.0).normalize() * half_angle.sin();
    let q_near = Vector4::new(half_angle.cos(), axis.x + 0.01, axis.y, axis.z).normalize();
    let (an, bn, _, _) = attitude_problem_at(q_near, Vector3::new(0.5 + 0.2, -0.3, 0.2));
    let (_, s_near) = lqr::<7, 4, 14>(&an, &bn, &q, &r).expect("solves");
    assert_no_allocation("warm", || lqr_warm::<7, 4>(&a, &b, &q, &r, &s_near, 3))
        .expect("warm start converges");
    group.bench_function("attitude_warm", |bench| {
        bench.iter(|| {
            lqr_warm::<7, 4>(
                black_box(&a),
                black_box(&b),
                black_box(&q),
                black_box(&r),
                black_box(&s_near),
                3,
            )
        })
    });
    group.finish();
}

/// The 14×14 Schur factorization alone (no reordering), ours against nalgebra's `Schur`
/// (which cannot reorder), at hover and tilted.
fn bench_schur(c: &mut Criterion) {
    let mut group = c.benchmark_group("schur");
    for (name, z) in [
        ("hover", hamiltonian(attitude_problem())),
        ("tilted", hamiltonian(attitude_problem_tilted())),
    ] {
        group.bench_function(format!("{name}_own"), |bench| {
            bench.iter(|| RealSchur::new(black_box(&z)))
        });
        group.bench_function(format!("{name}_nalgebra"), |bench| {
            bench.iter(|| nalgebra::Schur::new(black_box(z)))
        });
    }
    group.finish();
}

/// What a level vehicle at rest 1 m up senses on tick `i` of a 1 kHz loop: IMU every tick,
/// magnetometer and LIDAR at 100 Hz, a position fix at 10 Hz.
fn hover_sensors(i: u64) -> Sensors {
    let mag = i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866));
    Sensors {
        imu: Some(ImuSample::level(mag)),
        lidar_range_m: i.is_multiple_of(10).then_some(1.0),
        position: i.is_multiple_of(100).then(|| PositionFix {
            pos_ned_m: Vector3::new(0.0, 0.0, -1.0),
            vel_ned_m_s: Vector3::zeros(),
            quality: None,
        }),
        rc: i
            .is_multiple_of(20)
            .then_some(autopilot::RcInput::five([1500, 1500, 1500, 1000, 2000])),
    }
}

/// One whole control tick in flight: EKF, altitude and position filters, mission
/// setpoint, position LQR, attitude relinearization and Riccati re-solve, safety, mixer.
/// `tick/full` flies the defaults (ATT_LQR_SOLVE = 1, the fast path); `tick/full_exact`
/// the exact re-solve every tick (ATT_LQR_SOLVE = 0), as before issue 16.
fn bench_tick(c: &mut Criterion) {
    for (name, solve) in [("tick/full", 1.0), ("tick/full_exact", 0.0)] {
        bench_tick_with(c, name, solve);
    }
}

fn bench_tick_with(c: &mut Criterion, name: &str, solve: f64) {
    let mut params = params::ParamSet::default();
    params
        .set(params::Param::ATT_LQR_SOLVE, solve)
        .expect("in range");
    let mut core = FlightCore::new(params::Vehicle::default(), params).expect("defaults solve");
    let mut i = 0u64;
    let tick = |core: &mut FlightCore, i: &mut u64| {
        *i += 1;
        core.step(&hover_sensors(*i), *i * 1000)
    };
    for _ in 0..5000 {
        tick(&mut core, &mut i);
    }
    core.command(Command::Arm, i * 1000)
        .expect("converged at rest");
    core.command(Command::Takeoff { alt_m: Some(1.0) }, i * 1000)
        .expect("armed");
    for _ in 0..100 {
        tick(&mut core, &mut i);
    }
    assert_no_allocation(name, || tick(&mut core, &mut i));
    c.bench_function(name, |b| b.iter(|| black_box(tick(&mut core, &mut i))));
}

/// One attitude EKF update (FQA measurement, prediction, tilt and heading updates) on a
/// moving sample with a magnetometer reading.
fn bench_ekf(c: &mut Criterion) {
    use autopilot::estimator::{AttitudeEstimator, AttitudeEstimatorConfig};
    let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
    let sample = ImuSample {
        gyro_rad_s: Vector3::new(0.3, -0.2, 0.1),
        accel_m_s2: Vector3::new(0.4, -0.3, -9.7),
        mag: Some(Vector3::new(0.5, 0.05, 0.86)),
    };
    for _ in 0..1000 {
        est.update(&sample, 0.001);
    }
    assert_no_allocation("ekf", || est.update(&sample, 0.001));
    c.bench_function("ekf/update", |b| {
        b.iter(|| black_box(est.update(black_box(&sample), 0.001)))
    });
}

/// The full attitude estimator update at 1 kHz as it runs onboard: prediction, frame
/// low-passes, tilt and heading updates, field monitor, rest detection and zero-rate update.
/// The samples cycle through 2 s of turning (1 s out, 1 s back) and 4 s of rest, with noise,
/// so every branch runs;
/// the figure is the mean over the cycle.
fn bench_estimator_1khz(c: &mut Criterion) {
    use autopilot::estimator::{AttitudeEstimator, AttitudeEstimatorConfig};
    use nalgebra::UnitQuaternion;
    let dt = 0.001;
    let field = Vector3::new(18.0, 1.0, 45.0);
    let mut q = UnitQuaternion::from_euler_angles(0.1, -0.05, 0.4);
    let mut seed = 7u64;
    let mut noise = move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let samples: Vec<ImuSample> = (0..6000)
        .map(|k| {
            let t = k as f64 * dt;
            // Out and back along the same path, so the cycle closes on its first attitude.
            let turn = |t: f64| Vector3::new(0.8 * (3.0 * t).sin(), 0.5 * (2.0 * t).cos(), 0.6);
            let omega = if k < 1000 {
                turn(t)
            } else if k < 2000 {
                -turn((1999 - k) as f64 * dt)
            } else {
                Vector3::zeros()
            };
            q *= UnitQuaternion::from_scaled_axis(omega * dt);
            let inv = q.inverse();
            let n3 = |s: f64, f: &mut dyn FnMut() -> f64| Vector3::new(f(), f(), f()) * s;
            ImuSample {
                gyro_rad_s: omega + Vector3::new(0.002, -0.001, 0.003) + n3(0.01, &mut noise),
                accel_m_s2: inv * Vector3::new(0.0, 0.0, -9.81) + n3(0.1, &mut noise),
                mag: Some(inv * field + n3(0.5, &mut noise)),
            }
        })
        .collect();
    let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::default());
    for s in samples.iter().cycle().take(20_000) {
        est.update(s, dt);
    }
    assert!(
        est.converged(),
        "the bench estimator did not converge: sigma {:?} bias sigma {:?}",
        est.attitude_sigma_rad(),
        est.bias_sigma_rad_s()
    );
    let mut k = 0;
    assert_no_allocation("estimator", || est.update(&samples[0], dt));
    c.bench_function("estimator/update_1khz", |b| {
        b.iter(|| {
            k = (k + 1) % samples.len();
            black_box(est.update(black_box(&samples[k]), dt))
        })
    });
}

/// The mission runner's tick through every kind of item (automatic take-off, speed
/// change, turn in place, delay, jump, waypoint, loiter), followed perfectly at 1 kHz: the
/// whole flight must not allocate. `mission/update` times one tick of a leg.
fn bench_mission_runner(c: &mut Criterion) {
    use autopilot::mission::*;
    let waypoint = |n: f64| MissionItem::Waypoint {
        ned_m: Vector3::new(n, 0.0, -1.0),
        z_from_home: false,
        yaw_rad: None,
        hold_s: 0.5,
        acceptance_m: None,
    };
    let mission = Mission::new(vec![
        waypoint(1.0),
        MissionItem::ChangeSpeed {
            speed_type: 1,
            speed: SpeedChange::Set(1.0),
        },
        MissionItem::Yaw {
            angle_rad: 1.0,
            rate_rad_s: None,
            direction: YawDirection::Clockwise,
            relative: true,
        },
        MissionItem::Delay { delay_s: 0.5 },
        MissionItem::Jump {
            target: 0,
            repeat: 1,
        },
        waypoint(3.0),
        MissionItem::LoiterUnlimited { at: None },
    ])
    .expect("valid");
    let cfg = MissionConfig::SLOW;
    let mut nav = NavState {
        pos_ned_m: Vector3::zeros(),
        vel_ned_m_s: Vector3::zeros(),
        yaw_rad: 0.0,
        landed: true,
    };
    let at = StartAt {
        takeoff_alt_m: Some(1.0),
        ..StartAt::default()
    };
    let mut runner = MissionRunner::start_at(mission, at, cfg, &nav, Vector3::zeros(), 0);
    let mut t = 0u64;
    let reached = assert_no_allocation("mission/flight", || {
        let mut reached = 0;
        for _ in 0..120_000 {
            t += 1000;
            let st = runner.update(&nav, t);
            nav.pos_ned_m = st.target.pos_ned_m;
            nav.yaw_rad = st.target.yaw_rad;
            reached += usize::from(st.reached.is_some());
        }
        reached
    });
    // Items 0..5 twice (the jump), then 5 once; the loiter holds.
    assert_eq!(reached, 11, "the flight stopped short");
    c.bench_function("mission/update", |b| {
        b.iter(|| {
            t += 1000;
            black_box(runner.update(black_box(&nav), t))
        })
    });
}

criterion_group!(
    benches,
    bench_care,
    bench_schur,
    bench_tick,
    bench_ekf,
    bench_estimator_1khz,
    bench_mission_runner
);
criterion_main!(benches);
