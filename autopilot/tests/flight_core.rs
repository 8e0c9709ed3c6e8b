//! FlightCore commands, pre-arm checks and failsafes case by case, on synthetic sensors
//! of a vehicle at rest (level, still, 0 m up) with a receiver at ARM.

use autopilot::flight::{Command, Event, FlightCore, Mode, Refusal, RefusalKind};
use autopilot::link::services::Services;
use autopilot::safety::KillReason;
use autopilot::{ImuSample, PositionFix, RcInput, Sensors};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;

mod common;

struct Bench {
    core: FlightCore,
    t_us: u64,
    rc: Option<[u16; 5]>,
    imu: bool,
    lidar: bool,
}

impl Bench {
    fn new() -> Self {
        let core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        Bench {
            core,
            t_us: 0,
            rc: Some([1500, 1500, 1500, 1000, 2000]),
            imu: true,
            lidar: true,
        }
    }

    fn sensors(&self) -> Sensors {
        let i = self.t_us / 1000;
        Sensors {
            imu: self.imu.then(|| {
                ImuSample::level(i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)))
            }),
            lidar_range_m: (self.lidar && i.is_multiple_of(10)).then_some(0.0),
            position: i.is_multiple_of(100).then(PositionFix::default),
            rc: self.rc.filter(|_| i.is_multiple_of(20)).map(RcInput::five),
        }
    }

    /// Runs `s` seconds of 1 kHz ticks; returns the last motor pulses.
    fn run(&mut self, s: f64) -> [f64; 4] {
        let mut pw = [0.0; 4];
        for _ in 0..(s * 1000.0) as u64 {
            self.t_us += 1000;
            pw = self.core.step(&self.sensors(), self.t_us).motor_pw_us;
        }
        pw
    }

    fn cmd(&mut self, c: Command) -> Result<(), Refusal> {
        self.core.command(c, self.t_us)
    }
}

#[test]
fn arming_waits_for_the_estimator_and_names_the_reason() {
    let mut b = Bench::new();
    b.run(0.1);
    let err = b.cmd(Command::Arm).unwrap_err().to_string();
    assert!(err.contains("estimator not converged"), "{err}");
    b.run(4.0);
    b.cmd(Command::Arm).unwrap();
    b.run(0.001);
    assert!(b.core.telemetry().armed);
    // The receiver became the stick source on its first frame; then the arming.
    assert_eq!(
        b.core.drain_events().collect::<Vec<_>>(),
        vec![
            Event::StickSource(Some(autopilot::flight::StickSource::Rc)),
            Event::Armed
        ]
    );
}

#[test]
fn prearm_requires_switch_at_arm_and_throttle_low() {
    let mut b = Bench::new();
    b.rc = Some([1500, 1500, 1500, 1500, 1000]);
    b.run(4.0);
    let err = b.cmd(Command::Arm).unwrap_err().to_string();
    assert!(err.contains("RC switch at KILL"), "{err}");
    b.rc = Some([1500, 1500, 1500, 1500, 2000]);
    b.run(0.1);
    let err = b.cmd(Command::Arm).unwrap_err().to_string();
    assert!(err.contains("throttle not low"), "{err}");
    b.rc = Some([1500, 1500, 1500, 1000, 2000]);
    b.run(0.1);
    b.cmd(Command::Arm).unwrap();
}

#[test]
fn takeoff_needs_arming_and_idle_disarms_itself() {
    let mut b = Bench::new();
    b.run(4.0);
    assert!(matches!(
        b.cmd(Command::Takeoff { alt_m: None }),
        Err(Refusal {
            kind: RefusalKind::NotNow,
            ..
        })
    ));
    b.cmd(Command::Arm).unwrap();
    let pw = b.run(0.5);
    assert!(pw.iter().all(|p| *p == 1080.0), "armed idle: {pw:?}");
    // COM_DISARM_PRFLT = 10 s: armed and never taken off, it stays armed at a person's pace…
    b.run(9.0);
    assert!(b.core.telemetry().armed, "disarmed before COM_DISARM_PRFLT");
    // …and disarms by itself once the 10 s have passed.
    b.run(0.6);
    assert!(!b.core.telemetry().armed);
}

#[test]
fn zero_disarm_delays_never_disarm() {
    let mut b = Bench::new();
    b.core
        .set_param(params::Param::COM_DISARM_PRFLT, 0.0)
        .unwrap();
    b.run(4.0);
    b.cmd(Command::Arm).unwrap();
    b.run(30.0);
    assert!(b.core.telemetry().armed);
}

#[test]
fn each_source_loss_kills_within_0_1_s_of_its_timeout() {
    for (what, limit_s, reason) in [
        ("imu", 0.05, KillReason::ImuLost),
        ("lidar", 0.1, KillReason::LidarLost),
        ("rc", 0.5, KillReason::RcLost),
        ("switch", 0.0, KillReason::RcSwitch),
    ] {
        let mut b = Bench::new();
        b.run(4.0);
        b.cmd(Command::Arm).unwrap();
        b.cmd(Command::Takeoff { alt_m: Some(1.0) }).unwrap();
        b.run(0.2);
        match what {
            "imu" => b.imu = false,
            "lidar" => b.lidar = false,
            "rc" => b.rc = None,
            _ => b.rc = Some([1500, 1500, 1500, 1000, 1000]),
        }
        let start = b.t_us;
        while b.core.telemetry().armed {
            b.run(0.001);
            assert!(
                b.t_us - start <= ((limit_s + 0.1) * 1e6) as u64 + 20_000,
                "{what}: still armed"
            );
        }
        assert_eq!(b.core.telemetry().last_kill, Some(reason), "{what}");
        assert_eq!(b.core.telemetry().motor_pw_us, [1000.0; 4], "{what}");
    }
}

#[test]
fn kill_cuts_the_motors_during_takeoff() {
    let mut b = Bench::new();
    b.run(4.0);
    b.cmd(Command::Arm).unwrap();
    b.cmd(Command::Takeoff { alt_m: Some(1.0) }).unwrap();
    let pw = b.run(0.01);
    assert_eq!(b.core.telemetry().mode, Mode::Takeoff);
    assert!(pw.iter().all(|p| *p > 1080.0), "spooling up: {pw:?}");
    b.cmd(Command::Kill).unwrap();
    b.run(0.001);
    assert!(!b.core.telemetry().armed);
    assert_eq!(b.core.telemetry().motor_pw_us, [1000.0; 4]);
    assert_eq!(b.core.telemetry().last_kill, Some(KillReason::Commanded));
}

fn hdr() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

#[test]
fn services_answer_arm_refusal_with_reason_and_ack() {
    let mut b = Bench::new();
    let mut s = Services::new();
    let mut out = vec![];
    b.run(0.1);
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..COMMAND_LONG_DATA::DEFAULT
    });
    s.handle(&mut b.core, &hdr(), &cmd, b.t_us, 0, &mut out);
    let text = out.iter().find_map(|m| match m {
        MavMessage::STATUSTEXT(t) => {
            Some(String::from_utf8_lossy(&<[u8; 50]>::from(t.text)).into_owned())
        }
        _ => None,
    });
    assert!(text.unwrap().contains("Arming denied"));
    let ack = out.iter().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) => Some(a.result),
        _ => None,
    });
    assert_eq!(ack, Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED));
}

#[test]
fn services_keep_the_old_value_of_a_refused_parameter_and_unknown_commands_are_unsupported() {
    let mut b = Bench::new();
    let mut s = Services::new();
    let mut out = vec![];
    let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.0e9,
        target_system: 1,
        target_component: 1,
        param_id: "ATT_LQR_Q_ANG".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    s.handle(&mut b.core, &hdr(), &set, 0, 0, &mut out);
    let value = out.iter().find_map(|m| match m {
        MavMessage::PARAM_VALUE(v) => Some(v.param_value),
        _ => None,
    });
    assert_eq!(value, Some(40.0));
    assert!(!s.take_effects().params_changed);
    out.clear();
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_GRIPPER,
        target_system: 1,
        ..COMMAND_LONG_DATA::DEFAULT
    });
    s.handle(&mut b.core, &hdr(), &cmd, 0, 0, &mut out);
    assert!(
        matches!(out.last(), Some(MavMessage::COMMAND_ACK(a)) if a.result == MavResult::MAV_RESULT_UNSUPPORTED)
    );
}

#[test]
fn mission_upload_retries_then_gives_up_keeping_the_old_mission() {
    let mut b = Bench::new();
    let mut s = Services::new();
    let mut out = vec![];
    let count = common::mission_count(2);
    s.handle(&mut b.core, &hdr(), &count, 0, 0, &mut out);
    assert!(matches!(out.last(), Some(MavMessage::MISSION_REQUEST_INT(r)) if r.seq == 0));
    let mut requests = 0;
    let mut cancelled = false;
    let retries = autopilot::link::services::MISSION_RETRIES as u64;
    for k in 1..=retries + 3 {
        out.clear();
        s.poll(&mut b.core, k * 1000, k * 1_600_000, &mut out);
        requests += out
            .iter()
            .filter(|m| matches!(m, MavMessage::MISSION_REQUEST_INT(_)))
            .count();
        cancelled |= out.iter().any(|m| {
            matches!(m, MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED)
        });
    }
    assert_eq!(requests as u64, retries, "every retry, then it gives up");
    assert!(cancelled);
    assert!(b.core.mission().is_none());
}

#[test]
fn weights_without_a_stabilizing_solution_are_refused_and_gains_kept() {
    let mut b = Bench::new();
    let before = *b.core.attitude_controller().gain();
    let err = b
        .core
        .set_param(params::Param::ATT_LQR_Q_YAW, 0.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("imaginary axis"), "{err}");
    assert_eq!(b.core.params().get(params::Param::ATT_LQR_Q_YAW), 0.25);
    assert_eq!(*b.core.attitude_controller().gain(), before);
    // An accepted change re-solves at once.
    b.core
        .set_param(params::Param::ATT_LQR_Q_ANG, 160.0)
        .unwrap();
    assert!(b.core.attitude_controller().gain()[(0, 1)] > 1.9 * before[(0, 1)]);
}
