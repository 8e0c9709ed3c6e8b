//! The flight log's cost in the control tick: `FlightLogger::record` (encode the tick's
//! topics into a stack buffer, one push into the ring) at SDLOG_RATE 0 (every topic every
//! tick, the worst case) and at the default 100 Hz with 1 kHz ticks. The ring is drained
//! between timed batches, outside the timing, as the writer thread does beside the loop.
//! Also prints the log's bytes per second of flight at both rates.
//!
//! `cargo bench -p autopilot --bench log`

use std::hint::black_box;
use std::time::{Duration, Instant};

use autopilot::flight::{FlightCore, Telemetry};
use autopilot::hal::Health;
use autopilot::log::logger::Detached;
use autopilot::log::{FlightLogger, TickInput};
use autopilot::{ImuSample, PositionFix, RcInput, Sensors};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;

mod common;
use common::assert_no_allocation;

/// Ticks per timed batch (the ring holds them all at SDLOG_RATE 0).
const BATCH: u64 = 1000;

fn sensors(i: u64) -> Sensors {
    Sensors {
        imu: Some(ImuSample {
            gyro_rad_s: Vector3::new(0.01, -0.02, 0.005),
            accel_m_s2: Vector3::new(0.1, 0.0, -9.8),
            mag: i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
        }),
        lidar_range_m: i.is_multiple_of(10).then_some(1.0),
        position: i.is_multiple_of(100).then(PositionFix::default),
        rc: i
            .is_multiple_of(20)
            .then_some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
    }
}

struct Rig {
    core: FlightCore,
    d: Detached,
    prior: Telemetry,
    t_us: u64,
    buf: Vec<u8>,
    bytes: u64,
}

impl Rig {
    fn new(rate_hz: f64) -> Rig {
        let mut p = params::ParamSet::default();
        p.set_by_name("SDLOG_MODE", 1.0).unwrap();
        p.set_by_name("SDLOG_RATE", rate_hz).unwrap();
        let mut core = FlightCore::new(params::Vehicle::default(), p).unwrap();
        for i in 1..=100 {
            core.step(&sensors(i), i * 1000);
        }
        let d = FlightLogger::detached(&core, 4 << 20);
        let prior = *core.telemetry();
        Rig {
            core,
            d,
            prior,
            t_us: 100_000,
            buf: vec![0; 1 << 20],
            bytes: 0,
        }
    }

    /// One tick's record; the core's state is the same each tick (the step is not timed).
    fn record(&mut self) {
        self.t_us += 1000;
        let s = sensors(self.t_us / 1000);
        self.d.logger.record(
            &self.core,
            &TickInput {
                now_us: self.t_us,
                sensors: &s,
                prior: &self.prior,
                motor_pw_us: [1500.0; 4],
                health: Health::default(),
            },
        );
        self.d.logger.record_loop_time(black_box(150), 3);
    }

    fn drain(&mut self) {
        loop {
            let n = self.d.ring.pop(&mut self.buf, u64::MAX);
            if n == 0 {
                break;
            }
            self.bytes += n as u64;
        }
    }
}

fn bench_record(c: &mut Criterion) {
    for (name, rate_hz) in [("log/record_every_tick", 0.0), ("log/record_100hz", 100.0)] {
        let mut rig = Rig::new(rate_hz);
        // The definitions are written at the first record; measure the steady state.
        rig.record();
        rig.drain();
        let bytes0 = rig.bytes;
        let t0 = rig.t_us;
        assert_no_allocation(name, || {
            for _ in 0..BATCH {
                rig.record();
            }
            rig.drain();
        });
        assert_eq!(rig.d.logger.dropouts, 0);
        let per_s = (rig.bytes - bytes0) as f64 / ((rig.t_us - t0) as f64 * 1e-6);
        eprintln!(
            "{name}: {:.0} bytes per second of flight at 1 kHz ticks",
            per_s
        );
        c.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                let mut left = iters;
                while left > 0 {
                    let n = left.min(BATCH);
                    let start = Instant::now();
                    for _ in 0..n {
                        rig.record();
                    }
                    total += start.elapsed();
                    rig.drain();
                    left -= n;
                }
                total
            })
        });
        assert_eq!(rig.d.logger.dropouts, 0, "the ring never filled");
    }
}

criterion_group!(benches, bench_record);
criterion_main!(benches);
