//! The bench commands (rcmotor): MAV_CMD_DO_MOTOR_TEST, and the RC range (param4 = 1) and
//! ESC (param7 = 1) calibrations of MAV_CMD_PREFLIGHT_CALIBRATION with PX4's `[cal]`
//! STATUSTEXT protocol. A calibration answers IN_PROGRESS, then a second COMMAND_ACK with
//! the result (ACCEPTED, FAILED or CANCELLED); all-zero parameters cancel it.
//! The state machines are pure (`crate::bringup::rc`, `crate::bringup::esc_cal`); this is their glue.

use super::Services;
use crate::bringup::esc_cal::{EscCalConfig, EscCalibration, EscUpdate};
use crate::bringup::motor_test::MotorTest;
use crate::bringup::rc::{RcCalStatus, RcCalibration, RcConfig};
use crate::flight::{FlightCore, Refusal};
use link_protocol::RefusalReason;
use link_protocol::RefusalReason as R;
use mavlink::dialects::common::*;

/// A calibration in progress, with whom to answer.
#[derive(Clone, Debug)]
enum Running {
    Rc(RcCalibration),
    Esc(EscCalibration),
}

#[derive(Clone, Debug, Default)]
pub(super) struct State {
    running: Option<(Running, (u8, u8))>,
    last_progress: Option<u8>,
    /// The power monitor was stale at the last poll (warned once per stall).
    monitor_stale: bool,
}

/// The final COMMAND_ACK of a calibration.
fn final_ack(result: MavResult, to: (u8, u8)) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
        result,
        progress: if result == MavResult::MAV_RESULT_ACCEPTED {
            100
        } else {
            0
        },
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
}

/// Whether the power monitor sees a connected pack; `None` without a power monitor.
fn battery_connected(core: &FlightCore) -> Option<bool> {
    core.pack_voltage_v()
        .map(|v| v > crate::bringup::esc_cal::CONNECTED_V)
}

/// Which of ours a PREFLIGHT_CALIBRATION asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchCal {
    Rc,
    Esc,
    /// All parameters 0: cancel what runs.
    Cancel,
}

/// PREFLIGHT_CALIBRATION's parameters as ours: RC is param4 = 1, ESC param7 = 1 (PX4).
pub fn bench_calibration(p: &[f32; 7]) -> Option<BenchCal> {
    if p.iter().all(|v| *v == 0.0) {
        Some(BenchCal::Cancel)
    } else if p[3] == 1.0 {
        Some(BenchCal::Rc)
    } else if p[6] == 1.0 {
        Some(BenchCal::Esc)
    } else {
        None
    }
}

impl Services {
    /// MAV_CMD_DO_MOTOR_TEST: param1 motor (1-based), param2 throttle type (percent only),
    /// param3 throttle, param4 timeout s, param5 motor count (0 = 1), param6 order.
    pub(super) fn motor_test_command(
        &mut self,
        core: &mut FlightCore,
        p: [f32; 7],
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        let percent = MotorTestThrottleType::MOTOR_TEST_THROTTLE_PERCENT as u32;
        let kind = p[1] as u32;
        if p[1] != kind as f32 || kind != percent {
            let name = match kind {
                1 => "MOTOR_TEST_THROTTLE_PWM",
                2 => "MOTOR_TEST_THROTTLE_PILOT",
                3 => "MOTOR_TEST_COMPASS_CAL",
                _ => "unknown",
            };
            let r = Refusal::denied(R::BadParameter, format!("Command denied: motor test throttle type {} ({name}) not supported, only MOTOR_TEST_THROTTLE_PERCENT",
                p[1]
            ));
            return self.refusal(&r, out);
        }
        // Unset (NaN, as MAVSDK sends) count and order are 0: one motor, default order.
        let p = p.map(|v| if v.is_nan() { 0.0 } else { v });
        // Every order numbers the motors as the report does: 1 front-left, 2 rear-left,
        // 3 rear-right, 4 front-right (sequence and board order are the same outputs here).
        if !matches!(p[5] as i32, 0..=2) || p[5] != (p[5] as i32) as f32 {
            let r = Refusal::denied(R::BadParameter, format!("Command denied: motor test order {} not MOTOR_TEST_ORDER_DEFAULT, _SEQUENCE or _BOARD",
                p[5]
            ));
            return self.refusal(&r, out);
        }
        let whole = |v: f32| v.is_finite() && v == v.trunc() && v >= 0.0;
        if !whole(p[0]) || !whole(p[4]) {
            let r = Refusal::denied(
                R::BadParameter,
                format!(
                    "Command denied: motor test instance {} / count {} not whole numbers",
                    p[0], p[4]
                ),
            );
            return self.refusal(&r, out);
        }
        let test = MotorTest {
            first: p[0] as usize,
            count: (p[4] as usize).max(1),
            throttle_pct: f64::from(p[2]),
            each_s: f64::from(p[3]),
        };
        match core.start_motor_test(test, now_us) {
            Ok(()) => {
                let cap = core.params().get(params::Param::COM_MOT_TEST_T);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!(
                        "Motor test: motor {} at {:.0} % for {:.1} s",
                        test.first,
                        test.throttle_pct,
                        test.each_s.min(cap)
                    ),
                    out,
                );
                MavResult::MAV_RESULT_ACCEPTED
            }
            Err(r) => self.refusal(&r, out),
        }
    }

    /// PREFLIGHT_CALIBRATION for RC, ESC or a cancel; `None` when the request is not ours
    /// (the sensor calibrations).
    pub(super) fn bench_calibration_command(
        &mut self,
        core: &mut FlightCore,
        p: [f32; 7],
        from: (u8, u8),
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Option<MavResult> {
        let which = bench_calibration(&p)?;
        if which == BenchCal::Cancel {
            let (_, to) = self.bench_cal.running.take()?;
            core.stop_bench();
            self.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                "[cal] calibration cancelled",
                out,
            );
            out.push(final_ack(MavResult::MAV_RESULT_CANCELLED, to));
            return Some(MavResult::MAV_RESULT_ACCEPTED);
        }
        let refuse =
            |s: &mut Services, why: &str, code: RefusalReason, out: &mut Vec<MavMessage>| {
                s.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("Calibration denied: {why}"),
                    out,
                );
                s.refusal = Some(code);
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            };
        if core.telemetry().armed {
            return Some(refuse(self, "armed", RefusalReason::Armed, out));
        }
        if self.bench_cal.running.is_some() {
            return Some(refuse(
                self,
                "a calibration is running",
                RefusalReason::Other,
                out,
            ));
        }
        self.bench_cal.last_progress = None;
        let running = match which {
            BenchCal::Rc => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "[cal] calibration started: 2 rc",
                    out,
                );
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "[cal] Move all sticks to their extremes, then centre them with the throttle low",
                    out,
                );
                let cfg = RcConfig::from_params(core.params());
                let timeout = core.params().get(params::Param::CAL_RC_TIMEOUT);
                Running::Rc(RcCalibration::start(&cfg, timeout, now_us))
            }
            _ => {
                let cfg = EscCalConfig::from_params(core.params());
                let (c, u) = EscCalibration::start(cfg, battery_connected(core), now_us);
                if let Err(result) = self.esc_output(core, &u, from, now_us, out) {
                    return Some(result);
                }
                Running::Esc(c)
            }
        };
        self.bench_cal.running = Some((running, from));
        Some(MavResult::MAV_RESULT_IN_PROGRESS)
    }

    /// Sends an ESC update's texts and puts its pulse out; `Err` with the final result when
    /// it ended (the caller forgets the calibration).
    fn esc_output(
        &mut self,
        core: &mut FlightCore,
        u: &EscUpdate,
        to: (u8, u8),
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Result<(), MavResult> {
        for t in &u.texts {
            self.statustext(MavSeverity::MAV_SEVERITY_INFO, t, out);
        }
        if let Some(done) = &u.finished {
            core.stop_bench();
            return Err(if done.is_ok() {
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_FAILED
            });
        }
        let Some(pw) = u.pulse_us else { return Ok(()) };
        // Renewed every poll; a stalled link lets it lapse within half a second.
        if let Err(r) = core.bench_lease([pw; 4], now_us + 500_000) {
            let _ = to;
            let why = r.to_string();
            let why = why.split_once(": ").map_or(why.as_str(), |(_, w)| w);
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("[cal] calibration failed: {why}"),
                out,
            );
            return Err(MavResult::MAV_RESULT_FAILED);
        }
        Ok(())
    }

    /// Advances a running RC or ESC calibration; sends its `[cal]` lines and final ACK.
    pub(super) fn poll_bench_cal(
        &mut self,
        core: &mut FlightCore,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let stale = core.power_monitor_stale(now_us);
        if stale && !self.bench_cal.monitor_stale {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Power monitor stale: no battery reading (INA219 not answering)",
                out,
            );
        }
        self.bench_cal.monitor_stale = stale;
        let Some((mut running, to)) = self.bench_cal.running.take() else {
            return;
        };
        let result = match &mut running {
            Running::Rc(c) => {
                let fresh = core
                    .ages(now_us)
                    .rc_s
                    .is_some_and(|a| a < core.params().get(params::Param::RC_LOSS_T));
                let rc = core.last_rc_raw().filter(|_| fresh);
                let status = if core.telemetry().armed {
                    RcCalStatus::Failed("armed")
                } else {
                    c.update(rc.as_ref(), now_us)
                };
                match status {
                    RcCalStatus::Running(p) => {
                        if self.bench_cal.last_progress != Some(p) {
                            self.bench_cal.last_progress = Some(p);
                            self.statustext(
                                MavSeverity::MAV_SEVERITY_INFO,
                                &format!("[cal] progress <{p}>"),
                                out,
                            );
                        }
                        None
                    }
                    RcCalStatus::Done(values) => {
                        let set = values
                            .iter()
                            .try_for_each(|(p, v)| core.set_param(*p, *v).map(|_| ()));
                        match set {
                            Ok(()) => {
                                self.effects.params_changed = true;
                                for t in ["[cal] progress <100>", "[cal] calibration done: rc"] {
                                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, t, out);
                                }
                                Some(MavResult::MAV_RESULT_ACCEPTED)
                            }
                            Err(e) => {
                                self.statustext(
                                    MavSeverity::MAV_SEVERITY_CRITICAL,
                                    &format!("[cal] calibration failed: to set parameters ({e})"),
                                    out,
                                );
                                Some(MavResult::MAV_RESULT_FAILED)
                            }
                        }
                    }
                    RcCalStatus::Failed(why) => {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            &format!("[cal] calibration failed: {why}"),
                            out,
                        );
                        Some(MavResult::MAV_RESULT_FAILED)
                    }
                }
            }
            Running::Esc(c) => {
                let u = c.update(battery_connected(core), now_us);
                self.esc_output(core, &u, to, now_us, out).err()
            }
        };
        match result {
            Some(r) => out.push(final_ack(r, to)),
            None => self.bench_cal.running = Some((running, to)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::bringup::tests::on_the_ground as sensors;
    use crate::link::services::test_support::core;
    use mavlink::MavHeader;

    fn send(
        s: &mut Services,
        c: &mut FlightCore,
        cmd: COMMAND_LONG_DATA,
        t: u64,
    ) -> Vec<MavMessage> {
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let mut out = vec![];
        s.handle(c, &gcs, &MavMessage::COMMAND_LONG(cmd), t, t, &mut out);
        out
    }

    fn acks(out: &[MavMessage]) -> Vec<(MavResult, i32)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.result_param2)),
                _ => None,
            })
            .collect()
    }

    use crate::link::services::test_support::texts;

    fn motor_test(motor: f32, kind: f32, pct: f32, s: f32) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_MOTOR_TEST,
            param1: motor,
            param2: kind,
            param3: pct,
            param4: s,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        }
    }

    fn calibrate(p4: f32, p7: f32) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
            param4: p4,
            param7: p7,
            target_system: 1,
            ..COMMAND_LONG_DATA::DEFAULT
        }
    }

    #[test]
    fn motor_test_refusals_carry_their_codes() {
        use MavResult::*;
        let (mut s, mut c) = (Services::new(), core());
        c.step(&sensors([1500, 1500, 1500, 1000, 2000]), 0);
        let out = send(&mut s, &mut c, motor_test(1.0, 0.0, 10.0, 2.0), 0);
        assert_eq!(
            acks(&out),
            [(
                MAV_RESULT_TEMPORARILY_REJECTED,
                RefusalReason::RcSwitchAtArm.code()
            )]
        );
        assert_eq!(texts(&out), ["Motor test denied: RC switch at ARM"]);
        c.step(&sensors([1500, 1500, 1500, 1000, 1000]), 1000);
        let out = send(&mut s, &mut c, motor_test(1.0, 1.0, 1200.0, 2.0), 1000);
        assert_eq!(
            acks(&out),
            [(MAV_RESULT_DENIED, RefusalReason::BadParameter.code())]
        );
        assert!(texts(&out)
            .concat()
            .contains("(MOTOR_TEST_THROTTLE_PWM) not supported"));
        let out = send(&mut s, &mut c, motor_test(3.0, 0.0, 10.0, 2.0), 1000);
        assert_eq!(acks(&out), [(MAV_RESULT_ACCEPTED, 0)]);
        assert_eq!(
            c.step(&sensors([1500, 1500, 1500, 1000, 1000]), 2000)
                .motor_pw_us[2],
            1100.0
        );
    }

    #[test]
    fn rc_calibration_over_mavlink_writes_the_swept_ranges() {
        use MavResult::*;
        let (mut s, mut c) = (Services::new(), core());
        let mut t = 0u64;
        c.step(&sensors([1500, 1500, 1500, 1000, 1000]), t);
        let out = send(&mut s, &mut c, calibrate(1.0, 0.0), t);
        assert_eq!(acks(&out), [(MAV_RESULT_IN_PROGRESS, 0)]);
        assert_eq!(texts(&out)[0], "[cal] calibration started: 2 rc");
        let mut all = vec![];
        let mut frames = vec![
            [1100, 1500, 1500, 1050, 1000],
            [1900, 1500, 1500, 1050, 1000],
            [1500, 1120, 1500, 1050, 1000],
            [1500, 1880, 1500, 1050, 1000],
            [1500, 1500, 1140, 1050, 1000],
            [1500, 1500, 1860, 1950, 1000],
        ];
        frames.extend([[1500, 1500, 1500, 1050, 1000]; 80]);
        for f in frames {
            t += 20_000;
            c.step(&sensors(f), t);
            let mut out = vec![];
            s.poll(&mut c, t, t, &mut out);
            all.extend(out);
        }
        let tx = texts(&all);
        assert!(
            tx.contains(&"[cal] calibration done: rc".to_string()),
            "{tx:?}"
        );
        assert_eq!(acks(&all), [(MAV_RESULT_ACCEPTED, 0)]);
        assert!(s.take_effects().params_changed);
        let p = c.params();
        assert_eq!(
            [
                p.get(params::Param::RC1_MIN),
                p.get(params::Param::RC1_TRIM),
                p.get(params::Param::RC1_MAX)
            ],
            [1100.0, 1500.0, 1900.0]
        );
        assert_eq!(p.get(params::Param::RC4_MAX), 1950.0);
        assert_eq!(p.get(params::Param::RC4_TRIM), 1050.0);
    }

    #[test]
    fn calibrations_are_refused_armed_and_cancel_with_all_zero() {
        use MavResult::*;
        let (mut s, mut c) = (Services::new(), core());
        c.step(&sensors([1500, 1500, 1500, 1000, 1000]), 0);
        send(&mut s, &mut c, calibrate(1.0, 0.0), 0);
        // A second one while the first runs is refused.
        let out = send(&mut s, &mut c, calibrate(0.0, 1.0), 0);
        assert_eq!(
            acks(&out),
            [(MAV_RESULT_TEMPORARILY_REJECTED, RefusalReason::Other.code())]
        );
        let out = send(&mut s, &mut c, calibrate(0.0, 0.0), 0);
        assert_eq!(
            acks(&out),
            [(MAV_RESULT_CANCELLED, 0), (MAV_RESULT_ACCEPTED, 0)]
        );
        assert_eq!(texts(&out), ["[cal] calibration cancelled"]);
        // ESC without a power monitor: fails at once, saying why.
        let out = send(&mut s, &mut c, calibrate(0.0, 1.0), 0);
        assert_eq!(acks(&out), [(MAV_RESULT_FAILED, 0)]);
        assert!(texts(&out)
            .concat()
            .contains("[cal] calibration failed: no power monitor"));
    }

    #[test]
    fn esc_calibration_puts_maximum_then_minimum_out() {
        use crate::bringup::battery::BatterySample;
        use MavResult::*;
        let (mut s, mut c) = (Services::new(), core());
        let pack = |v: f64| BatterySample {
            voltage_v: v,
            current_a: 0.0,
        };
        c.battery_sample(&pack(0.0), 0);
        c.step(&sensors([1500, 1500, 1500, 1000, 1000]), 0);
        let out = send(&mut s, &mut c, calibrate(0.0, 1.0), 0);
        assert_eq!(acks(&out), [(MAV_RESULT_IN_PROGRESS, 0)]);
        assert_eq!(
            texts(&out),
            [
                "[cal] calibration started: 2 esc",
                "[cal] Connect battery now"
            ]
        );
        let mut pulses = vec![];
        let mut all = vec![];
        for i in 1..=200u64 {
            let t = i * 100_000;
            if i == 30 {
                c.battery_sample(&pack(12.4), t);
            }
            let a = c.step(&sensors([1500, 1500, 1500, 1000, 1000]), t);
            let pw = if a.armed { a.motor_pw_us[0] } else { 0.0 };
            if pulses.last() != Some(&pw) {
                pulses.push(pw);
            }
            let mut out = vec![];
            s.poll(&mut c, t, t, &mut out);
            all.extend(out);
        }
        assert_eq!(pulses, [2000.0, 1000.0, 0.0]);
        let tx: Vec<String> = texts(&all)
            .into_iter()
            .filter(|t| t.starts_with("[cal]"))
            .collect();
        assert_eq!(tx[0], "[cal] Battery connected");
        assert_eq!(tx.last().unwrap(), "[cal] calibration done: esc");
        assert_eq!(acks(&all), [(MAV_RESULT_ACCEPTED, 0)]);
    }
}
