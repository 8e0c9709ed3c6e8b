//! The logger on a FlightCore fed synthetic sensors at 1 kHz, with the ring drained by
//! hand, so every byte it produced can be checked.

use super::*;
use crate::flight::Command;
use crate::log::ulog::{self, kind};
use crate::types::{ImuSample, PositionFix, RcInput};
use nalgebra::Vector3;
use std::sync::mpsc::Receiver;

struct Rig {
    core: FlightCore,
    log: Option<FlightLogger>,
    tap: TextTap,
    ring: Consumer,
    cmds: Receiver<WriterCmd>,
    t_us: u64,
    bytes: Vec<u8>,
}

fn sensors(t_us: u64) -> Sensors {
    let i = t_us / 1000;
    Sensors {
        imu: Some(ImuSample {
            gyro_rad_s: Vector3::new(0.001, -0.002, 0.0005),
            accel_m_s2: Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2),
            mag: i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
        }),
        lidar_range_m: i.is_multiple_of(10).then_some(0.05),
        position: i.is_multiple_of(100).then(|| PositionFix {
            pos_ned_m: Vector3::new(0.2, -0.1, 0.0),
            vel_ned_m_s: Vector3::zeros(),
            quality: None,
        }),
        rc: i
            .is_multiple_of(20)
            .then_some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
    }
}

impl Rig {
    fn new(params: &[(&str, f64)], ring_bytes: usize) -> Rig {
        let mut p = params::ParamSet::default();
        for (n, v) in params {
            p.set_by_name(n, *v).unwrap();
        }
        let core = FlightCore::new(params::Vehicle::default(), p).unwrap();
        let (producer, ring) = ring::ring(ring_bytes);
        let (tx, cmds) = std::sync::mpsc::sync_channel(16);
        let shared = Arc::new(WriterShared::new(1 << 30));
        let (tap, text) = text_channel();
        let log = Some(FlightLogger::with_parts(
            producer, tx, None, shared, text, "TEST", &core,
        ));
        Rig {
            core,
            log,
            tap,
            ring,
            cmds,
            t_us: 0,
            bytes: Vec::new(),
        }
    }

    fn run(&mut self, ticks: u64) {
        for _ in 0..ticks {
            let prior = *self.core.telemetry();
            self.t_us += 1000;
            let s = sensors(self.t_us);
            let act = self.core.step(&s, self.t_us);
            let log = self.log.as_mut().unwrap();
            log.record(
                &self.core,
                &TickInput {
                    now_us: self.t_us,
                    sensors: &s,
                    prior: &prior,
                    motor_pw_us: act.motor_pw_us,
                    health: Health::default(),
                },
            );
            log.record_loop_time(120, 3);
        }
    }

    fn drain(&mut self) {
        let mut buf = vec![0u8; 1 << 16];
        loop {
            let n = self.ring.pop(&mut buf, u64::MAX);
            if n == 0 {
                break;
            }
            self.bytes.extend_from_slice(&buf[..n]);
        }
    }

    fn commands(&self) -> Vec<WriterCmd> {
        self.cmds.try_iter().collect()
    }
}

/// (type, payload) of every message after the header.
fn messages(bytes: &[u8]) -> Vec<(u8, Vec<u8>)> {
    assert_eq!(&bytes[..7], &ulog::MAGIC, "starts with the ULog magic");
    let msgs: Vec<_> = ulog::messages(&bytes[ulog::HEADER_LEN..])
        .map(|(t, p)| (t, p.to_vec()))
        .collect();
    let used: usize = msgs.iter().map(|(_, p)| p.len() + 3).sum();
    assert_eq!(used + ulog::HEADER_LEN, bytes.len(), "no partial message");
    msgs
}

fn data_of(msgs: &[(u8, Vec<u8>)], id: u16) -> Vec<Vec<u8>> {
    msgs.iter()
        .filter(|(t, p)| *t == kind::DATA && u16::from_le_bytes([p[0], p[1]]) == id)
        .map(|(_, p)| p[2..].to_vec())
        .collect()
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Bytes of one record of a format: ULog's types are packed without padding.
fn record_len(fields: &str) -> usize {
    fields
        .split(';')
        .filter(|f| !f.is_empty())
        .map(|f| {
            let ty = f.split(' ').next().unwrap();
            let (base, n) = match ty.split_once('[') {
                Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<usize>().unwrap()),
                None => (ty, 1),
            };
            let size = match base {
                "uint64_t" | "int64_t" | "double" => 8,
                "uint32_t" | "int32_t" | "float" => 4,
                "uint16_t" | "int16_t" => 2,
                "uint8_t" | "int8_t" | "bool" | "char" => 1,
                other => panic!("type {other}"),
            };
            size * n
        })
        .sum()
}

#[test]
fn a_boot_log_has_definitions_then_every_topic_at_tick_rate() {
    let mut rig = Rig::new(&[("SDLOG_MODE", 1.0), ("SDLOG_RATE", 0.0)], 1 << 20);
    rig.run(400);
    rig.core
        .set_param(params::Param::MIS_TAKEOFF_ALT, 3.5)
        .unwrap();
    rig.tap.push(4, "low battery");
    rig.run(200);
    let final_q = *rig.core.telemetry().attitude.quaternion();
    rig.log = None;
    rig.drain();
    let cmds: Vec<_> = rig.cmds.try_iter().collect();
    assert_eq!(
        cmds,
        vec![
            WriterCmd::Open { at: 0 },
            WriterCmd::Close {
                at: rig.bytes.len() as u64
            }
        ]
    );
    let msgs = messages(&rig.bytes);
    assert_eq!(msgs[0].0, kind::FLAG_BITS, "flag bits come first");
    let count = |k: u8| msgs.iter().filter(|(t, _)| *t == k).count();
    assert_eq!(count(kind::FORMAT), TOPICS.len());
    assert_eq!(count(kind::ADD_LOGGED), TOPICS.len());
    assert_eq!(count(kind::PARAMETER_DEFAULT), TABLE.len());
    let first_data = msgs.iter().position(|(t, _)| *t == kind::DATA).unwrap();
    let defs_params = msgs[..first_data]
        .iter()
        .filter(|(t, _)| *t == kind::PARAMETER)
        .count();
    assert_eq!(defs_params, TABLE.len(), "every parameter before the data");

    // Every data record has exactly the size its format says.
    for (id, (name, fields)) in TOPICS.iter().enumerate() {
        for d in data_of(&msgs, id as u16) {
            assert_eq!(d.len(), record_len(fields), "{name}");
        }
    }
    let att = data_of(&msgs, VEHICLE_ATTITUDE);
    assert_eq!(att.len(), 600, "one attitude per tick at SDLOG_RATE 0");
    let last = att.last().unwrap();
    assert_eq!(u64::from_le_bytes(last[..8].try_into().unwrap()), 600_000);
    let q = [
        f32_at(last, 16),
        f32_at(last, 20),
        f32_at(last, 24),
        f32_at(last, 28),
    ];
    assert_eq!(
        q,
        [
            final_q.w as f32,
            final_q.i as f32,
            final_q.j as f32,
            final_q.k as f32
        ]
    );
    assert_eq!(data_of(&msgs, SENSOR_COMBINED).len(), 600);
    let gyro_x = f32_at(&data_of(&msgs, SENSOR_COMBINED)[10], 8);
    assert_eq!(gyro_x, 0.001);
    // 600 ticks at a quarter of the rate: 150 position records.
    assert_eq!(data_of(&msgs, LOCAL_POSITION).len(), 150);
    let timing = data_of(&msgs, LOOP_TIMING);
    assert_eq!(
        u32::from_le_bytes(timing[5][8..12].try_into().unwrap()),
        120
    );

    // The change in flight comes after the data started, as PX4 logs it.
    let key = b"float MIS_TAKEOFF_ALT";
    let change = msgs[first_data..]
        .iter()
        .find(|(t, p)| *t == kind::PARAMETER && &p[1..1 + key.len()] == key)
        .expect("the change is logged");
    assert_eq!(f32_at(&change.1, 1 + key.len()), 3.5);
    let text = msgs
        .iter()
        .find(|(t, _)| *t == kind::LOGGING)
        .expect("STATUSTEXT logged");
    assert_eq!(text.1[0], b'4');
    assert_eq!(&text.1[9..], b"low battery");

    // Innovations: the fix 0.2 m north of an estimate at the origin.
    let inn = data_of(&msgs, INNOVATIONS);
    let with_fix: Vec<f32> = inn
        .iter()
        .map(|r| f32_at(r, 28))
        .filter(|v| !v.is_nan())
        .collect();
    // One per fix (every 100 ticks); the last tick's fix waits for the next record.
    assert_eq!(with_fix.len(), 5);
    assert!(
        (with_fix[0] - 0.2).abs() < 1e-3,
        "gps_hpos[0] = {}",
        with_fix[0]
    );
    let hagl: Vec<f32> = inn
        .iter()
        .map(|r| f32_at(r, 40))
        .filter(|v| !v.is_nan())
        .collect();
    assert!(hagl.len() >= 50, "range-finder innovations: {}", hagl.len());
}

#[test]
fn mode_0_logs_from_arming_to_disarming_only() {
    let mut rig = Rig::new(&[], 1 << 20);
    rig.run(3000);
    assert!(rig.commands().is_empty(), "nothing while disarmed");
    assert_eq!(rig.ring.available(), 0);
    rig.core.command(Command::Arm, rig.t_us).unwrap();
    rig.run(500);
    assert_eq!(rig.commands(), vec![WriterCmd::Open { at: 0 }]);
    assert!(rig.log.as_ref().unwrap().is_logging());
    rig.core.command(Command::Disarm, rig.t_us).unwrap();
    rig.run(10);
    rig.drain();
    assert_eq!(
        rig.commands(),
        vec![WriterCmd::Close {
            at: rig.bytes.len() as u64
        }]
    );
    let msgs = messages(&rig.bytes);
    // At the default 100 Hz: 50 attitude records over 0.5 s, and the disarming tick.
    let att = data_of(&msgs, VEHICLE_ATTITUDE).len();
    assert!((50..=52).contains(&att), "{att}");
    let status = data_of(&msgs, VEHICLE_STATUS);
    let arming: Vec<u8> = status.iter().map(|s| s[17]).collect();
    assert_eq!(
        (arming[0], *arming.last().unwrap()),
        (2, 1),
        "armed, then standby"
    );
}

#[test]
fn a_full_ring_loses_ticks_counts_them_and_writes_a_dropout() {
    let mut rig = Rig::new(&[("SDLOG_MODE", 1.0), ("SDLOG_RATE", 0.0)], 64 << 10);
    // Nobody drains: the ring fills, then 100 ms more are lost.
    let mut full_at = None;
    for _ in 0..2000 {
        rig.run(1);
        if full_at.is_none() && rig.log.as_ref().unwrap().dropouts > 0 {
            full_at = Some(rig.t_us);
        }
        if full_at.is_some_and(|t| rig.t_us - t == 100_000) {
            break;
        }
    }
    let full_at = full_at.expect("the ring filled");
    assert_eq!(
        rig.log.as_ref().unwrap().dropouts,
        1,
        "one episode, however many ticks"
    );
    rig.drain();
    let before = rig.bytes.len();
    rig.run(1);
    rig.drain();
    let msgs = messages(&rig.bytes);
    let tail: Vec<_> = ulog::messages(&rig.bytes[before..]).collect();
    assert_eq!(
        tail[0].0,
        kind::DROPOUT,
        "the next push starts with the dropout"
    );
    let ms = u16::from_le_bytes([tail[0].1[0], tail[0].1[1]]);
    assert_eq!(u64::from(ms), (rig.t_us - full_at) / 1000, "{ms} ms");
    assert!(msgs.iter().filter(|(t, _)| *t == kind::DROPOUT).count() == 1);
}

/// SDLOG_RATE set on the arming tick (after the step's parameter sweep has passed it) is
/// the rate of that flight: every tick, not the default 100 Hz.
#[test]
fn a_rate_set_just_before_arming_applies_to_the_flight_it_precedes() {
    let mut rig = Rig::new(&[], 1 << 20);
    rig.run(3000);
    rig.core.set_param(params::Param::SDLOG_RATE, 0.0).unwrap();
    rig.core.command(Command::Arm, rig.t_us).unwrap();
    rig.run(500);
    rig.core.command(Command::Disarm, rig.t_us).unwrap();
    rig.run(10);
    rig.drain();
    let msgs = messages(&rig.bytes);
    let att = data_of(&msgs, VEHICLE_ATTITUDE).len();
    // 500 armed ticks and the disarming one, each logged.
    assert!(
        (500..=502).contains(&att),
        "{att} attitude records in 0.5 s"
    );
    // And the other way: back to 10 Hz, set and armed at once, the next flight.
    rig.core.set_param(params::Param::SDLOG_RATE, 10.0).unwrap();
    rig.core.command(Command::Arm, rig.t_us).unwrap();
    let before = rig.bytes.len();
    rig.run(1000);
    rig.core.command(Command::Disarm, rig.t_us).unwrap();
    rig.run(10);
    rig.drain();
    // The second session starts with its own header.
    let msgs = messages(&rig.bytes[before..]);
    let att = data_of(&msgs, VEHICLE_ATTITUDE).len();
    assert!(
        (10..=12).contains(&att),
        "{att} attitude records in 1 s at 10 Hz"
    );
}

/// The power monitor's readings are logged as PX4's battery_status, whose field names
/// pyulog and Flight Review read.
#[test]
fn battery_readings_are_logged_as_px4_battery_status() {
    let mut rig = Rig::new(&[("SDLOG_MODE", 1.0), ("SDLOG_RATE", 0.0)], 1 << 20);
    let reading = crate::bringup::battery::BatterySample {
        voltage_v: 11.7,
        current_a: 8.0,
    };
    for _ in 0..40 {
        let now = rig.t_us;
        rig.core.battery_sample(&reading, now);
        rig.run(20);
    }
    let state = *rig.core.battery().expect("the monitor's state");
    rig.log = None;
    rig.drain();
    let msgs = messages(&rig.bytes);
    let (_, fields) = TOPICS[BATTERY_STATUS as usize];
    assert_eq!(TOPICS[BATTERY_STATUS as usize].0, "battery_status");
    for name in [
        "voltage_v",
        "current_a",
        "discharged_mah",
        "remaining",
        "warning",
    ] {
        assert!(fields.contains(&format!(" {name};")), "{name}");
    }
    let recs = data_of(&msgs, BATTERY_STATUS);
    // Logged with the slow topics: a quarter of the 800 ticks from the first reading.
    assert!((195..=201).contains(&recs.len()), "{} records", recs.len());
    let last = recs.last().unwrap();
    assert_eq!(last.len(), record_len(fields));
    assert_eq!(last[8], 1, "connected");
    assert_eq!(f32_at(last, 9), 11.7, "voltage_v");
    assert_eq!(f32_at(last, 13), 8.0, "current_a");
    assert_eq!(
        f32_at(last, 17),
        state.consumed_mah as f32,
        "discharged_mah"
    );
    assert!(state.consumed_mah > 0.0);
    assert_eq!(f32_at(last, 21), state.remaining as f32, "remaining");
    assert_eq!(last[last.len() - 3], 3, "cell_count");
    assert_eq!(last[last.len() - 1], 0, "warning: none at 3.9 V per cell");
}
