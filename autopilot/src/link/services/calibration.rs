//! MAV_CMD_PREFLIGHT_CALIBRATION: starts or cancels a sensor calibration in the core,
//! answers COMMAND_ACK IN_PROGRESS, turns the core's progress into PX4's `[cal]` STATUSTEXT
//! (link_protocol::calibration), repeats IN_PROGRESS with the progress while it runs, and ends
//! with the final COMMAND_ACK (ACCEPTED, FAILED or CANCELLED) to whoever asked. A success marks the parameters changed, so the link writes
//! the table atomically; a failure or cancel leaves every old value in place.

use super::Services;
use crate::bringup::calibration::CalEvent;
use crate::flight::FlightCore;
use link_protocol::{calibration_request, CalKind, CalMessage, CalRequest};
use mavlink::dialects::common::*;

/// Wall time between two IN_PROGRESS acks while nothing changes, µs. MAVSDK gives up on a
/// command 10 s after its last IN_PROGRESS (mavlink_command_sender.cpp), whatever texts come.
pub const CAL_ACK_INTERVAL_US: u64 = 1_000_000;

/// The calibration being answered: its kind and who asked (system, component), the
/// progress told so far and the sides done (accel), and when the last IN_PROGRESS went.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct State {
    pending: Option<(CalKind, (u8, u8))>,
    progress: u8,
    sides_done: [bool; 6],
    /// `None` until the first poll after the command's own IN_PROGRESS ack.
    last_ack_wall_us: Option<u64>,
}

fn ack(result: MavResult, progress: u8, to: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
        result,
        progress,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}

fn final_ack(result: MavResult, to: (u8, u8)) -> MavMessage {
    ack(result, 100, to)
}

/// The SYS_STATUS sensors with no calibration (CAL_*_ID 0): unhealthy, as PX4 reports
/// them, so MAVSDK's health says "not calibrated".
pub(super) fn uncalibrated_bits(p: &params::ParamSet) -> MavSysStatusSensor {
    use params::Param;
    use MavSysStatusSensor as S;
    [
        (Param::CAL_GYRO_ID, S::MAV_SYS_STATUS_SENSOR_3D_GYRO),
        (Param::CAL_ACC_ID, S::MAV_SYS_STATUS_SENSOR_3D_ACCEL),
        (Param::CAL_MAG_ID, S::MAV_SYS_STATUS_SENSOR_3D_MAG),
    ]
    .into_iter()
    .filter(|(id, _)| p.get(*id) == 0.0)
    .fold(S::empty(), |bad, (_, bit)| bad | bit)
}

impl Services {
    fn cal_text(&mut self, severity: MavSeverity, m: CalMessage, out: &mut Vec<MavMessage>) {
        self.statustext(severity, &m.text(), out);
    }

    /// The command itself; the return value is its first COMMAND_ACK's result.
    pub(super) fn preflight_calibration(
        &mut self,
        core: &mut FlightCore,
        p: [f32; 7],
        from: (u8, u8),
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        match calibration_request(p) {
            CalRequest::Cancel => {
                if core.cancel_calibration().is_some() {
                    self.cal_text(MavSeverity::MAV_SEVERITY_INFO, CalMessage::Cancelled, out);
                    if let Some((_, to)) = self.cal.pending.take() {
                        out.push(final_ack(MavResult::MAV_RESULT_CANCELLED, to));
                    }
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            CalRequest::Unsupported => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "Calibration denied: not supported (gyro, mag, accel or level, one at a time)",
                    out,
                );
                MavResult::MAV_RESULT_UNSUPPORTED
            }
            CalRequest::Start(kind) => match core.start_calibration(kind) {
                Err(r) => self.refusal(&r, out),
                Ok(()) => {
                    self.cal = State {
                        pending: Some((kind, from)),
                        ..State::default()
                    };
                    self.cal_text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        CalMessage::Started(kind),
                        out,
                    );
                    if kind == CalKind::Accel {
                        self.cal_pending_sides(out);
                    }
                    MavResult::MAV_RESULT_IN_PROGRESS
                }
            },
        }
    }

    /// PX4's prompt between accelerometer sides: the sides still to do, then "hold still".
    fn cal_pending_sides(&mut self, out: &mut Vec<MavMessage>) {
        let text = link_protocol::calibration::pending_text(&self.cal.sides_done);
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, &text, out);
        let hold = link_protocol::calibration::HOLD_STILL_TEXT;
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, hold, out);
    }

    /// Progress texts, IN_PROGRESS acks, and the outcome once the calibration has ended.
    pub(super) fn poll_calibration(
        &mut self,
        core: &mut FlightCore,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let mut events = [None; 16];
        if let Some(c) = core.calibration_mut() {
            for slot in events.iter_mut() {
                match c.pop_event() {
                    Some(e) => *slot = Some(e),
                    None => break,
                }
            }
        }
        let mut advanced = false;
        for e in events.into_iter().flatten() {
            match e {
                // A side begun again (the vehicle moved) would set the bar back: hold it.
                CalEvent::Progress(n) if n < self.cal.progress => {}
                CalEvent::Progress(n) if n == self.cal.progress && n > 0 => {}
                CalEvent::Progress(n) => {
                    advanced |= n > self.cal.progress;
                    self.cal.progress = n;
                    self.cal_text(MavSeverity::MAV_SEVERITY_INFO, CalMessage::Progress(n), out);
                }
                CalEvent::OrientationDetected(s) => {
                    let m = CalMessage::OrientationDetected(s);
                    self.cal_text(MavSeverity::MAV_SEVERITY_INFO, m, out);
                }
                CalEvent::SideDone(s) => {
                    self.cal_text(MavSeverity::MAV_SEVERITY_INFO, CalMessage::SideDone(s), out);
                    self.cal.sides_done[link_protocol::calibration::px4_side_index(s)] = true;
                    if self.cal.sides_done.contains(&false) {
                        self.cal_pending_sides(out);
                    }
                }
            }
        }
        let Some((kind, result)) = core.finish_calibration() else {
            // MAVSDK times a command out unless IN_PROGRESS keeps coming (on wall time).
            let last = *self.cal.last_ack_wall_us.get_or_insert(wall_us);
            let quiet = wall_us.saturating_sub(last) >= CAL_ACK_INTERVAL_US;
            if let Some((_, to)) = self.cal.pending.filter(|_| advanced || quiet) {
                self.cal.last_ack_wall_us = Some(wall_us);
                out.push(ack(
                    MavResult::MAV_RESULT_IN_PROGRESS,
                    self.cal.progress,
                    to,
                ));
            }
            return;
        };
        let to = self.cal.pending.take().map(|(_, to)| to);
        let ack = match result {
            Ok(_) => {
                self.effects.params_changed = true;
                self.cal_text(MavSeverity::MAV_SEVERITY_INFO, CalMessage::Done(kind), out);
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(why) => {
                self.cal_text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    CalMessage::Failed(why.to_string()),
                    out,
                );
                MavResult::MAV_RESULT_FAILED
            }
        };
        if let Some(to) = to {
            out.push(final_ack(ack, to));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::core;
    use crate::types::{ImuSample, Sensors};
    use link_protocol::client::command::command_long;
    use link_protocol::client::Target;
    use mavlink::MavHeader;
    use nalgebra::Vector3;
    use params::Param;

    fn send(s: &mut Services, c: &mut FlightCore, p: [f32; 7]) -> Vec<MavMessage> {
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let vehicle = Target {
            system: 1,
            component: 0,
        };
        let cmd = command_long(vehicle, MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION, p);
        let mut out = vec![];
        s.handle(c, &gcs, &MavMessage::COMMAND_LONG(cmd), 0, 0, &mut out);
        out
    }

    fn texts(out: &[MavMessage]) -> Vec<String> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(
                    String::from_utf8_lossy(&t.text[..])
                        .trim_end_matches('\0')
                        .to_string(),
                ),
                _ => None,
            })
            .collect()
    }

    fn acks(out: &[MavMessage]) -> Vec<(MavResult, u8)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.target_system)),
                _ => None,
            })
            .collect()
    }

    /// IN_PROGRESS acks: (progress, target system).
    fn in_progress(out: &[MavMessage]) -> Vec<(u8, u8)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_IN_PROGRESS => {
                    Some((a.progress, a.target_system))
                }
                _ => None,
            })
            .collect()
    }

    /// [`run_all`] without the keep-alive IN_PROGRESS acks (their own test checks them).
    fn run(s: &mut Services, c: &mut FlightCore, from_ms: u64, ms: u64) -> Vec<MavMessage> {
        let mut out = run_all(s, c, from_ms, ms);
        out.retain(|m| in_progress(std::slice::from_ref(m)).is_empty());
        out
    }

    /// Ticks the core at 1 kHz still and level with a gyro bias, polling the services.
    fn run_all(s: &mut Services, c: &mut FlightCore, from_ms: u64, ms: u64) -> Vec<MavMessage> {
        let imu = ImuSample {
            gyro_rad_s: Vector3::new(0.0043, 0.0185, -0.0064),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.80665),
            mag: Some(Vector3::new(0.5, 0.0, 0.866)),
        };
        let mut out = vec![];
        for t in from_ms..from_ms + ms {
            let sensors = Sensors {
                imu: Some(imu),
                ..Sensors::default()
            };
            c.step(&sensors, t * 1000);
            s.poll(c, t * 1000, t * 1000, &mut out);
        }
        out
    }

    #[test]
    fn a_gyro_calibration_answers_in_progress_then_done_and_writes_the_offsets() {
        let (mut s, mut c) = (Services::new(), core());
        let out = send(&mut s, &mut c, CalKind::Gyro.command_params());
        assert_eq!(acks(&out), [(MavResult::MAV_RESULT_IN_PROGRESS, 255)]);
        assert_eq!(texts(&out), ["[cal] calibration started: 2 gyro"]);
        // A second one while it runs is refused.
        let out = send(&mut s, &mut c, CalKind::Mag.command_params());
        assert_eq!(acks(&out)[0].0, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        assert_eq!(
            texts(&out),
            ["Calibration denied: gyro calibration running"]
        );
        let out = run(&mut s, &mut c, 0, 3000);
        let t = texts(&out);
        assert_eq!(t.first().map(String::as_str), Some("[cal] progress <0>"));
        assert!(t.contains(&"[cal] progress <50>".to_string()), "{t:?}");
        assert_eq!(
            t.last().map(String::as_str),
            Some("[cal] calibration done: gyro")
        );
        assert_eq!(acks(&out), [(MavResult::MAV_RESULT_ACCEPTED, 255)]);
        assert!(s.take_effects().params_changed);
        assert!((c.params().get(Param::CAL_GYRO_YOFF) - 0.0185).abs() < 1e-9);
        assert_ne!(c.params().get(Param::CAL_GYRO_ID), 0.0);
    }

    #[test]
    fn in_progress_repeats_with_the_progress_so_mavsdk_never_times_out() {
        let (mut s, mut c) = (Services::new(), core());
        send(&mut s, &mut c, CalKind::Gyro.command_params());
        let out = run_all(&mut s, &mut c, 0, 3000);
        let keep = in_progress(&out);
        // One per 5 % step, and none after the final ACCEPTED.
        assert!(keep.len() >= 19, "{keep:?}");
        assert!(keep.windows(2).all(|w| w[0].0 <= w[1].0), "{keep:?}");
        // The 100 % text comes with the final ACCEPTED (progress 100) in the same poll.
        assert!(keep.last().is_some_and(|k| k.0 >= 95), "{keep:?}");
        assert!(keep.iter().all(|k| k.1 == 255));
        assert_eq!(
            acks(&out).last(),
            Some(&(MavResult::MAV_RESULT_ACCEPTED, 255))
        );
        // Nothing changing (accel, level, no side yet): one ack per second of wall time.
        let (mut s, mut c) = (Services::new(), core());
        let t = texts(&send(&mut s, &mut c, CalKind::Accel.command_params()));
        assert_eq!(
            t,
            [
                "[cal] calibration started: 2 accel",
                "[cal] pending: back front left right up down",
                "[cal] hold vehicle still on a pending side"
            ]
        );
        let imu = ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(4.0, 4.0, -4.0),
            mag: None,
        };
        let mut out = vec![];
        for t in 0..5000u64 {
            let sensors = Sensors {
                imu: Some(imu),
                ..Sensors::default()
            };
            c.step(&sensors, t * 1000);
            s.poll(&mut c, t * 1000, t * 1000, &mut out);
        }
        let n = in_progress(&out).len();
        assert!((4..=6).contains(&n), "{n}");
    }

    #[test]
    fn sys_status_calls_an_uncalibrated_sensor_unhealthy() {
        use MavSysStatusSensor as S;
        let mut p = params::ParamSet::default();
        let all = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG;
        assert_eq!(uncalibrated_bits(&p), all);
        p.set(Param::CAL_GYRO_ID, crate::bringup::calibration::DEVICE_ID)
            .unwrap();
        p.set(Param::CAL_ACC_ID, crate::bringup::calibration::DEVICE_ID)
            .unwrap();
        assert_eq!(uncalibrated_bits(&p), S::MAV_SYS_STATUS_SENSOR_3D_MAG);
    }

    #[test]
    fn a_cancel_keeps_the_old_values_and_acks_cancelled() {
        let (mut s, mut c) = (Services::new(), core());
        c.set_param(Param::CAL_MAG_XOFF, 0.25).unwrap();
        send(&mut s, &mut c, CalKind::Mag.command_params());
        run(&mut s, &mut c, 0, 500);
        let out = send(&mut s, &mut c, [0.0; 7]);
        assert_eq!(texts(&out), ["[cal] calibration cancelled"]);
        assert_eq!(
            acks(&out),
            [
                (MavResult::MAV_RESULT_CANCELLED, 255),
                (MavResult::MAV_RESULT_ACCEPTED, 255)
            ]
        );
        let out = run(&mut s, &mut c, 500, 100);
        assert!(texts(&out).is_empty());
        assert!(!s.take_effects().params_changed);
        assert_eq!(c.params().get(Param::CAL_MAG_XOFF), 0.25);
        assert_eq!(c.params().get(Param::CAL_MAG_ID), 0.0);
    }

    #[test]
    fn a_still_vehicle_fails_the_mag_calibration_for_coverage_at_the_timeout() {
        let (mut s, mut c) = (Services::new(), core());
        c.set_param(Param::CAL_TIMEOUT, 5.0).unwrap();
        send(&mut s, &mut c, CalKind::Mag.command_params());
        let out = run(&mut s, &mut c, 0, 5200);
        // The failure is longer than one STATUSTEXT: two chunks of one id.
        let t = texts(&out).concat();
        assert!(
            t.ends_with("[cal] calibration failed: mag poor coverage 0% (need 85%), rotate more"),
            "{t:?}"
        );
        assert_eq!(acks(&out), [(MavResult::MAV_RESULT_FAILED, 255)]);
        assert_eq!(c.params().get(Param::CAL_MAG_ID), 0.0);
    }

    #[test]
    fn a_level_calibration_levels_the_estimate_of_a_tilted_board() {
        let (mut s, mut c) = (Services::new(), core());
        let mount = crate::bringup::calibration::level::board_rotation(2.1213, 2.1213);
        let imu = ImuSample {
            gyro_rad_s: Vector3::new(0.0043, 0.0185, -0.0064),
            accel_m_s2: mount.inverse() * Vector3::new(0.0, 0.0, -9.80665)
                + Vector3::new(0.05, -0.04, 0.08),
            mag: Some(mount.inverse() * Vector3::new(0.5, 0.0, 0.866)),
        };
        let tilt = |c: &FlightCore| {
            (c.telemetry().attitude * Vector3::z())
                .z
                .acos()
                .to_degrees()
        };
        let mut out = vec![];
        let mut t = 0;
        let mut tick = |s: &mut Services, c: &mut FlightCore, ms: u64| {
            for _ in 0..ms {
                let sensors = Sensors {
                    imu: Some(imu),
                    ..Sensors::default()
                };
                c.step(&sensors, t * 1000);
                s.poll(c, t * 1000, t * 1000, &mut out);
                t += 1;
            }
        };
        tick(&mut s, &mut c, 20_000);
        let before = tilt(&c);
        assert!(before > 2.5, "{before}");
        send(&mut s, &mut c, CalKind::Level.command_params());
        tick(&mut s, &mut c, 20_000);
        let after = tilt(&c);
        assert!(
            after < 0.2,
            "before {before} after {after}: {:?}",
            c.params().get(Param::SENS_BOARD_X_OFF)
        );
    }

    #[test]
    fn pre_arm_names_uncalibrated_sensors_when_required() {
        let mut c = core();
        assert!(!c
            .prearm_failures(0)
            .iter()
            .any(|f| f.contains("not calibrated")));
        c.set_calibration_required(true);
        let f = c.prearm_failures(0);
        assert!(
            f.contains(&"Preflight Fail: Magnetometer not calibrated"),
            "{f:?}"
        );
        assert!(f.contains(&"Preflight Fail: Gyro not calibrated"), "{f:?}");
    }
}
