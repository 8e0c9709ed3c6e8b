//! Horizontal source updates: one tick of the navigator with a vision, GPS or flow sample
//! fused at its delay (re-propagating the ticks since). Each asserts it allocates nothing.
//!
//! Run one with `cargo bench -p autopilot --bench position -- position/vision`.

use std::hint::black_box;

use autopilot::estimator::sources::{FlowSample, VisionSample};
use autopilot::nav::{Navigator, NavigatorConfig};
use autopilot::{ImuSample, PositionFix};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;

mod common;
use common::assert_no_allocation;

const IMU: ImuSample = ImuSample {
    gyro_rad_s: Vector3::new(0.0, 0.0, 0.0),
    accel_m_s2: Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2),
    mag: None,
};

fn vision() -> VisionSample {
    VisionSample {
        pos_m: Vector3::new(0.1, -0.2, -1.0),
        vel_m_s: None,
        yaw_rad: Some(0.0),
        pos_var_m2: None,
        vel_var_m2_s2: None,
        yaw_var_rad2: None,
        quality: None,
    }
}

fn flow() -> FlowSample {
    FlowSample {
        integration_time_us: 10_000,
        integrated_x_rad: 0.0005,
        integrated_y_rad: -0.0003,
        integrated_xgyro_rad: f64::NAN,
        integrated_ygyro_rad: f64::NAN,
        quality: 200,
        distance_m: -1.0,
    }
}

/// A navigator that has flown 2 s at 1 kHz with all three sources.
fn warmed() -> (Navigator, u64) {
    let mut nav = Navigator::new(NavigatorConfig::from_params(&params::ParamSet::default()));
    let fix = PositionFix::default();
    let mut t = 0;
    for k in 0..2000u64 {
        t = k * 1000;
        nav.update(
            Some(&IMU),
            Some(1.0),
            (k % 100 == 0).then_some(&fix),
            0.001,
            t,
        );
        if k % 20 == 0 {
            nav.vision(&vision(), t);
        }
        if k % 10 == 0 {
            nav.flow(&flow(), t);
        }
    }
    (nav, t)
}

fn bench(c: &mut Criterion, name: &str, mut f: impl FnMut(&mut Navigator, u64)) {
    let (mut nav, mut t) = warmed();
    t += 1000;
    assert_no_allocation(name, || f(&mut nav, t));
    c.bench_function(name, |b| {
        b.iter(|| {
            t += 1000;
            f(black_box(&mut nav), t);
        })
    });
}

fn sources(c: &mut Criterion) {
    bench(c, "position/predict", |nav, t| {
        nav.update(Some(&IMU), None, None, 0.001, t)
    });
    bench(c, "position/vision", |nav, t| {
        nav.update(Some(&IMU), None, None, 0.001, t);
        nav.vision(&vision(), t);
    });
    let fix = PositionFix::default();
    bench(c, "position/gps", |nav, t| {
        nav.update(Some(&IMU), None, Some(&fix), 0.001, t)
    });
    bench(c, "position/flow", |nav, t| {
        nav.update(Some(&IMU), Some(1.0), None, 0.001, t);
        nav.flow(&flow(), t);
    });
}

criterion_group!(benches, sources);
criterion_main!(benches);
