//! Property tests (fuzzing) of the link services: arbitrary MAVLink messages, arbitrary
//! frames of the handled message ids with random payloads, and arbitrary byte streams go
//! through the same parsing and services as the UDP link, into one vehicle that keeps
//! flying its ticks in between. Nothing may panic, and after every input the state must be
//! sound: pulses finite and in range, telemetry finite, every parameter inside its range,
//! the mission within its size limit, and bounded output.
//!
//! `cargo test --release -p autopilot --test fuzz_link` runs 1e5 cases (CI); the ignored
//! `fuzz_link_long` runs 2e6 (`-- --ignored`, about 20× as long).

// The superseded commands are fuzzed because clients still send them.
#![allow(deprecated)]

use autopilot::flight::FlightCore;
use autopilot::link::raw::{self, Received};
use autopilot::link::services::Services;
use autopilot::{ImuSample, PositionFix, RcInput, Sensors};
use link_protocol::client::command::command_long;
use link_protocol::client::Target;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, Message};
use nalgebra::Vector3;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::cell::RefCell;

struct World {
    core: FlightCore,
    services: Services,
    t_us: u64,
    seq: u8,
    out: Vec<MavMessage>,
}

impl World {
    fn new() -> Self {
        World {
            core: FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap(),
            services: Services::new(),
            t_us: 0,
            seq: 0,
            out: Vec::with_capacity(1024),
        }
    }

    fn sensors(&self) -> Sensors {
        let i = self.t_us / 1000;
        Sensors {
            imu: Some(ImuSample::level(Some(Vector3::new(0.5, 0.0, 0.866)))),
            lidar_range_m: i.is_multiple_of(10).then_some(0.0),
            position: Some(PositionFix::default()),
            rc: Some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
        }
    }

    /// One datagram in, then a poll and a tick; checks the invariants.
    fn feed(&mut self, bytes: &[u8]) -> Result<(), TestCaseError> {
        self.out.clear();
        let wall = self.t_us;
        for r in raw::parse_frames(bytes) {
            match r {
                Received::Message(h, m) => {
                    self.services
                        .handle(&mut self.core, &h, &m, self.t_us, wall, &mut self.out)
                }
                Received::Unparsed(h, u) => {
                    let _ = self.services.handle_unparsed(&h, &u, wall, &mut self.out);
                }
            }
        }
        self.t_us += 1000;
        self.services
            .poll(&mut self.core, self.t_us, self.t_us, &mut self.out);
        let act = self.core.step(&self.sensors(), self.t_us);
        prop_assert!(self.out.len() < 4096, "{} messages out", self.out.len());
        for pw in act.motor_pw_us {
            prop_assert!(
                pw.is_finite() && (1000.0..=2000.0).contains(&pw),
                "pulse {pw}"
            );
        }
        let t = self.core.telemetry();
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        prop_assert!(t.attitude.coords.iter().all(|x| x.is_finite()));
        prop_assert!(finite(&t.pos_ned_m) && finite(&t.vel_ned_m_s) && finite(&t.torque_n_m));
        prop_assert!(t.thrust_n.is_finite());
        for def in params::TABLE {
            let v = self.core.params().try_get(def.name).unwrap();
            prop_assert!(
                v.is_finite() && v >= def.min && v <= def.max,
                "{} = {v} outside {}..{}",
                def.name,
                def.min,
                def.max
            );
        }
        if let Some(m) = self.core.mission() {
            prop_assert!(!m.items().is_empty() && m.items().len() <= autopilot::mission::MAX_ITEMS);
        }
        Ok(())
    }

    fn frame_of(&mut self, msg: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        self.seq = self.seq.wrapping_add(1);
        let h = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: self.seq,
        };
        mavlink::write_v2_msg(&mut v, h, msg).expect("serializes");
        v
    }
}

/// A CRC-valid MAVLink 2 frame of `id` with an arbitrary payload.
fn raw_frame(id: u32, payload: &[u8], seq: u8) -> Vec<u8> {
    let len = payload.len().min(255);
    let mut v = vec![mavlink::MAV_STX_V2, len as u8, 0, 0, seq, 255, 190];
    v.extend_from_slice(&id.to_le_bytes()[..3]);
    v.extend_from_slice(&payload[..len]);
    let crc = mavlink::calculate_crc(&v[1..], MavMessage::extra_crc(id));
    v.extend_from_slice(&crc.to_le_bytes());
    v
}

/// The message ids the services answer, plus a few they ignore.
const IDS: &[u32] = &[
    0, 11, 20, 21, 23, 39, 40, 41, 43, 44, 45, 47, 51, 69, 73, 75, 76, 77, 84, 86, 243, 511, 512,
    66,
];

const COMMANDS: &[MavCmd] = &[
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_DO_REPOSITION,
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_GET_HOME_POSITION,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_NAV_LAND,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_REQUEST_PROTOCOL_VERSION,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_DO_GRIPPER,
];

fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -10.0f32..10.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(21196.0f32),
        1 => Just(1.0f32),
        1 => Just(0.0f32),
        2 => any::<f32>(),
    ]
}

#[derive(Clone, Debug)]
enum Input {
    /// Any bytes at all.
    Bytes(Vec<u8>),
    /// A CRC-valid frame of a handled id with a random payload (often unparseable).
    Frame(u32, Vec<u8>),
    /// A well-formed command with arbitrary parameters.
    Command(usize, bool, [f32; 7], u8),
    /// PARAM_SET of a real name (or a near miss) to an arbitrary value.
    ParamSet(usize, f32, bool),
    /// A mission upload message: count or item with arbitrary fields.
    Mission(u16, u16, [f32; 4], i32, i32, f32, u8),
}

fn input() -> impl Strategy<Value = Input> {
    prop_oneof![
        2 => proptest::collection::vec(any::<u8>(), 0..300).prop_map(Input::Bytes),
        4 => (proptest::sample::select(IDS), proptest::collection::vec(any::<u8>(), 0..60))
            .prop_map(|(id, p)| Input::Frame(id, p)),
        4 => (0..COMMANDS.len(), any::<bool>(), [float(), float(), float(), float(), float(), float(), float()], 0..3u8)
            .prop_map(|(c, int, p, t)| Input::Command(c, int, p, t)),
        1 => (0..params::TABLE.len(), float(), any::<bool>()).prop_map(|(i, v, typo)| Input::ParamSet(i, v, typo)),
        3 => (0..4u16, 0..5u16, [float(), float(), float(), float()], any::<i32>(), any::<i32>(), float(), 0..20u8)
            .prop_map(|(count, seq, p, x, y, z, k)| Input::Mission(count, seq, p, x, y, z, k)),
    ]
}

fn bytes_of(w: &mut World, i: &Input) -> Vec<u8> {
    match i {
        Input::Bytes(b) => b.clone(),
        Input::Frame(id, p) => {
            w.seq = w.seq.wrapping_add(1);
            raw_frame(*id, p, w.seq)
        }
        Input::Command(c, int, p, target) => {
            let command = COMMANDS[*c];
            let target_system = [1, 0, 7][*target as usize];
            let msg = if *int {
                MavMessage::COMMAND_INT(COMMAND_INT_DATA {
                    command,
                    param1: p[0],
                    param2: p[1],
                    param3: p[2],
                    param4: p[3],
                    x: p[4] as i32,
                    y: (p[5] * 1e7) as i32,
                    z: p[6],
                    target_system,
                    target_component: 1,
                    frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    ..COMMAND_INT_DATA::DEFAULT
                })
            } else {
                let target = Target {
                    system: target_system,
                    component: 1,
                };
                MavMessage::COMMAND_LONG(command_long(target, command, *p))
            };
            w.frame_of(&msg)
        }
        Input::ParamSet(idx, v, typo) => {
            let name = params::TABLE[*idx].name;
            let name = if *typo {
                format!("{name}X")
            } else {
                name.to_string()
            };
            let name: String = name.chars().take(16).collect();
            let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: *v,
                target_system: 1,
                target_component: 1,
                param_id: name.as_str().into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            });
            w.frame_of(&msg)
        }
        Input::Mission(count, seq, p, x, y, z, kind) => {
            let msg = if *kind == 0 {
                MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: *count,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    opaque_id: 0,
                })
            } else {
                let command = [
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    MavCmd::MAV_CMD_NAV_WAYPOINT,
                    MavCmd::MAV_CMD_NAV_LAND,
                    MavCmd::MAV_CMD_NAV_LOITER_TIME,
                    MavCmd::MAV_CMD_DO_GRIPPER,
                ][*kind as usize % 5];
                let frame = [
                    MavFrame::MAV_FRAME_LOCAL_NED,
                    MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    MavFrame::MAV_FRAME_MISSION,
                    MavFrame::MAV_FRAME_GLOBAL,
                ][*kind as usize % 4];
                MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                    seq: *seq,
                    command,
                    frame,
                    param1: p[0],
                    param2: p[1],
                    param3: p[2],
                    param4: p[3],
                    x: *x,
                    y: *y,
                    z: *z,
                    target_system: 1,
                    target_component: 1,
                    autocontinue: 1,
                    ..MISSION_ITEM_INT_DATA::DEFAULT
                })
            };
            w.frame_of(&msg)
        }
    }
}

thread_local! {
    static WORLD: RefCell<Option<World>> = const { RefCell::new(None) };
    /// What the run reached: accepted commands, arms, stored missions, parameter changes.
    static REACHED: RefCell<[u64; 4]> = const { RefCell::new([0; 4]) };
}

fn note_reached(w: &mut World) {
    REACHED.with(|r| {
        let mut r = r.borrow_mut();
        for m in &w.out {
            match m {
                MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED => {
                    r[0] += 1
                }
                MavMessage::MISSION_ACK(a)
                    if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED =>
                {
                    r[2] += 1
                }
                _ => {}
            }
        }
        r[1] += u64::from(w.core.telemetry().armed);
        r[3] += u64::from(w.services.take_effects().params_changed);
    });
}

/// Runs `cases` cases of 1–6 inputs against one vehicle that lives across cases (a fresh
/// FlightCore validates its weights over 156 Riccati solves, too slow to build per case);
/// every 2000 cases it starts over so a long run also covers early states.
fn fuzz(cases: u32) {
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        // Shrinking replays against a changed vehicle: keep it short.
        max_shrink_iters: 256,
        ..Config::default()
    });
    let n = std::cell::Cell::new(0u32);
    runner
        .run(&proptest::collection::vec(input(), 1..6), |inputs| {
            WORLD.with(|cell| {
                let mut slot = cell.borrow_mut();
                n.set(n.get() + 1);
                if slot.is_none() || n.get().is_multiple_of(2000) {
                    *slot = Some(World::new());
                }
                let w = slot.as_mut().unwrap();
                for i in &inputs {
                    let bytes = bytes_of(w, i);
                    w.feed(&bytes)?;
                    note_reached(w);
                }
                Ok(())
            })
        })
        .unwrap();
    // The generators must reach the interesting states, or the run proves little.
    let reached = REACHED.with(|r| *r.borrow());
    eprintln!(
        "reached: accepted commands, armed ticks, missions stored, params changed = {reached:?}"
    );
    assert!(reached.iter().all(|&c| c > 0), "{reached:?}");
}

#[test]
fn fuzz_link_ci() {
    fuzz(100_000);
}

#[test]
#[ignore = "long fuzzing run (2e6 cases); run with -- --ignored"]
fn fuzz_link_long() {
    fuzz(2_000_000);
}
