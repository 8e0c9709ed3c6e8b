//! Heartbeat and telemetry: the streams at PX4-like rates (changed by
//! SET_MESSAGE_INTERVAL), the flight events as STATUSTEXT, the ground station's heartbeat
//! timer, and the messages built from the core's telemetry.

use super::Services;
use crate::flight::{AutoDisarm, Event, FailsafeAction, FlightCore, LandedState};
use crate::link::manual_control;
use crate::safety::KillReason;
use link_protocol as protocol;
use mavlink::dialects::common::*;
use mavlink::MessageData;
use nalgebra::Vector3;

/// One telemetry stream: message id and interval in vehicle time (0 = off).
#[derive(Clone, Copy, Debug)]
pub(super) struct Stream {
    pub(super) id: u32,
    pub(super) interval_us: u64,
    pub(super) default_us: u64,
    pub(super) next_us: u64,
}

const fn stream(id: u32, hz: u64) -> Stream {
    Stream {
        id,
        interval_us: 1_000_000 / hz,
        default_us: 1_000_000 / hz,
        next_us: 0,
    }
}

/// The streams, with PX4-like default rates.
const STREAMS: [Stream; 21] = [
    stream(HEARTBEAT_DATA::ID, 1),
    stream(SYS_STATUS_DATA::ID, 2),
    stream(GPS_RAW_INT_DATA::ID, 2),
    stream(ATTITUDE_DATA::ID, 25),
    stream(ATTITUDE_QUATERNION_DATA::ID, 25),
    stream(LOCAL_POSITION_NED_DATA::ID, 10),
    stream(GLOBAL_POSITION_INT_DATA::ID, 5),
    stream(SERVO_OUTPUT_RAW_DATA::ID, 10),
    stream(MISSION_CURRENT_DATA::ID, 1),
    stream(RC_CHANNELS_DATA::ID, 5),
    stream(POSITION_TARGET_LOCAL_NED_DATA::ID, 10),
    stream(DISTANCE_SENSOR_DATA::ID, 5),
    stream(HOME_POSITION_DATA::ID, 1), // when known
    stream(EXTENDED_SYS_STATE_DATA::ID, 2),
    stream(NAMED_VALUE_FLOAT_DATA::ID, 1), // "LQR_AGE": age of the attitude gain in use, s
    stream(NAMED_VALUE_INT_DATA::ID, 1),   // "LQR_FAIL": attitude re-solve failures since boot
    stream(BATTERY_STATUS_DATA::ID, 1),    // bring-up (issue 10): once the monitor reports
    stream(ESTIMATOR_STATUS_DATA::ID, 1),  // the estimate's health, as PX4 streams it
    stream(ALTITUDE_DATA::ID, 1),          // PX4's normal-mode rate (odometry.rs)
    off(ODOMETRY_DATA::ID),                // on request only, as in PX4's normal mode
    stream(ATTITUDE_TARGET_DATA::ID, 10),  // while Offboard flies an attitude (offboard.rs)
];

/// A stream that is off until SET_MESSAGE_INTERVAL asks for it.
const fn off(id: u32) -> Stream {
    Stream {
        id,
        interval_us: 0,
        default_us: 0,
        next_us: 0,
    }
}

/// Least wall time between two "attitude re-solve failed" STATUSTEXTs, µs.
const LQR_WARN_INTERVAL_US: u64 = 5_000_000;

pub(super) struct State {
    pub(super) streams: [Stream; 21],
    pub(super) last_gcs_heartbeat_wall_us: Option<u64>,
    pub(super) last_heartbeat_wall_us: u64,
    last_mission_current: Option<(u16, crate::mission::MissionState)>,
    /// Attitude re-solve failures already announced, and when the last warning went.
    lqr_failures_reported: u64,
    lqr_warned_wall_us: Option<u64>,
}

impl State {
    pub(super) fn new() -> Self {
        State {
            streams: STREAMS,
            last_gcs_heartbeat_wall_us: None,
            last_heartbeat_wall_us: 0,
            last_mission_current: None,
            lqr_failures_reported: 0,
            lqr_warned_wall_us: None,
        }
    }

    /// Whether `id` is one of the streams (REQUEST_MESSAGE answers TEMPORARILY_REJECTED for
    /// a stream with no data yet, UNSUPPORTED otherwise).
    pub(super) fn is_stream(&self, id: u32) -> bool {
        self.streams.iter().any(|s| s.id == id)
    }

    /// SET_MESSAGE_INTERVAL: `interval_us` 0 restores the default, < 0 stops the stream.
    /// `None` if `id` is not a stream; `Some(false)` if the interval is not a number.
    pub(super) fn set_interval(&mut self, id: u32, interval_us: f32, now_us: u64) -> Option<bool> {
        let s = self.streams.iter_mut().find(|s| s.id == id)?;
        s.interval_us = match interval_us {
            0.0 => s.default_us,
            v if v < 0.0 => 0,
            v if v.is_finite() => (v as u64).max(1000),
            _ => return Some(false),
        };
        s.next_us = now_us;
        Some(true)
    }
}

impl Services {
    /// A REQUEST_MESSAGE or SET_MESSAGE_INTERVAL refused, named in a STATUSTEXT so a
    /// person sees which message and why (the ack alone says neither).
    pub(super) fn message_refused(
        &mut self,
        command: &str,
        id: u32,
        result: MavResult,
        out: &mut Vec<MavMessage>,
    ) -> MavResult {
        let why = match result {
            MavResult::MAV_RESULT_DENIED => "DENIED: the interval is not a number",
            _ => "UNSUPPORTED: not a message this vehicle streams",
        };
        let text = format!("{command} {id}: {why}");
        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, out);
        result
    }

    /// The ground station's heartbeat restarts its loss timer.
    pub(super) fn handle_telemetry(&mut self, msg: &MavMessage, wall_us: u64) -> bool {
        match msg {
            MavMessage::HEARTBEAT(hb) if hb.mavtype == MavType::MAV_TYPE_GCS => {
                self.tele.last_gcs_heartbeat_wall_us = Some(wall_us);
                true
            }
            _ => false,
        }
    }

    /// TIMESYNC: a request (tc1 = 0) for this vehicle is answered with the vehicle's clock
    /// in ns and the requester's ts1 mirrored, as PX4 and ArduPilot answer, so MAVSDK,
    /// MAVROS and QGC can map their clocks onto the vehicle's. Replies from others are not
    /// ours to answer.
    pub(super) fn handle_timesync(
        &self,
        msg: &MavMessage,
        from: (u8, u8),
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        let MavMessage::TIMESYNC(t) = msg else {
            return false;
        };
        if t.tc1 == 0 && super::header_target_ok(t.target_system) {
            out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: (now_us as i64).saturating_mul(1000),
                ts1: t.ts1,
                target_system: from.0,
                target_component: from.1,
            }));
        }
        true
    }

    /// Flight events, the GCS-loss timer and the streams.
    pub(super) fn poll_telemetry(
        &mut self,
        core: &mut FlightCore,
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let gcs_age = self
            .tele
            .last_gcs_heartbeat_wall_us
            .map(|t| wall_us.saturating_sub(t) as f64 * 1e-6);
        core.set_gcs_heartbeat_age(gcs_age, now_us);
        self.manual_control.poll(core, wall_us);
        let events: Vec<Event> = core.drain_events().collect();
        let mut arming_changed = false;
        for e in events {
            arming_changed |= matches!(
                e,
                Event::Armed | Event::Disarmed | Event::TookOff | Event::Landed
            );
            self.event(core, e, now_us, out);
        }
        // Clients time arming and landing from the heartbeat and EXTENDED_SYS_STATE (the
        // ground station's auto-disarm countdown): send both at once, not up to 1 s late.
        if arming_changed {
            out.push(heartbeat(core));
            out.extend(self.stream_message(core, EXTENDED_SYS_STATE_DATA::ID, now_us));
        }
        let tel = core.telemetry();
        let quiet = self
            .tele
            .lqr_warned_wall_us
            .is_none_or(|t| wall_us.saturating_sub(t) >= LQR_WARN_INTERVAL_US);
        if tel.att_solve_failures > self.tele.lqr_failures_reported && quiet {
            let text = format!(
                "Attitude LQR re-solve failed {} times; flying a gain {:.2} s old",
                tel.att_solve_failures, tel.att_gain_age_s
            );
            self.tele.lqr_failures_reported = tel.att_solve_failures;
            self.tele.lqr_warned_wall_us = Some(wall_us);
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, out);
        }
        // Sent at once when the item or the state changes (MAVSDK follows it).
        let p = core.mission_progress();
        let current = (p.current as u16, p.state);
        if self.tele.last_mission_current != Some(current) && core.mission().is_some() {
            self.tele.last_mission_current = Some(current);
            if let Some(m) = self.stream_message(core, MISSION_CURRENT_DATA::ID, now_us) {
                out.push(m);
            }
        }
        for i in 0..self.tele.streams.len() {
            let s = self.tele.streams[i];
            // The heartbeat also keeps a 1 Hz wall-clock floor: peers drop links after 3 s.
            let wall_due = s.id == HEARTBEAT_DATA::ID
                && wall_us.saturating_sub(self.tele.last_heartbeat_wall_us) >= 1_000_000;
            if (s.interval_us == 0 || now_us < s.next_us) && !wall_due {
                continue;
            }
            self.tele.streams[i].next_us = now_us + s.interval_us.max(1);
            if s.id == HEARTBEAT_DATA::ID {
                self.tele.last_heartbeat_wall_us = wall_us;
            }
            if let Some(m) = self.stream_message(core, s.id, now_us) {
                out.push(m);
            }
        }
    }

    /// A flight event: STATUSTEXT in words, then EVENT with its code (`link_protocol::codes`).
    fn event(&mut self, core: &FlightCore, e: Event, now_us: u64, out: &mut Vec<MavMessage>) {
        use protocol::EventId as Id;
        use MavSeverity::*;
        match e {
            Event::Armed => {
                // Say when the ground timer will disarm, so nobody is surprised by it.
                let prflt_s = core.params().get(params::Param::COM_DISARM_PRFLT);
                let text = if prflt_s > 0.0 {
                    format!("Armed: disarms in {prflt_s:.0} s unless it takes off")
                } else {
                    "Armed".to_string()
                };
                self.announce(MAV_SEVERITY_INFO, &text, Id::Armed, &[], now_us, out)
            }
            Event::AutoDisarmed(why) => {
                let (text, arg) = match why {
                    AutoDisarm::Preflight => (
                        format!(
                            "Auto-disarm: no take-off within {:.0} s of arming (COM_DISARM_PRFLT)",
                            core.params().get(params::Param::COM_DISARM_PRFLT)
                        ),
                        0,
                    ),
                    AutoDisarm::Landed => (
                        format!(
                            "Auto-disarm: landed for {:.1} s (COM_DISARM_LAND)",
                            core.params().get(params::Param::COM_DISARM_LAND)
                        ),
                        1,
                    ),
                };
                self.announce(
                    MAV_SEVERITY_INFO,
                    &text,
                    Id::AutoDisarmed,
                    &[arg],
                    now_us,
                    out,
                )
            }
            Event::Disarmed => self.announce(
                MAV_SEVERITY_INFO,
                "Disarmed",
                Id::Disarmed,
                &[],
                now_us,
                out,
            ),
            Event::Killed(reason) => self.announce(
                MAV_SEVERITY_EMERGENCY,
                &format!("Motors cut: {}", reason.as_str()),
                Id::MotorsCut,
                &[kill_cause(reason) as u8],
                now_us,
                out,
            ),
            Event::TookOff => self.announce(
                MAV_SEVERITY_INFO,
                "Takeoff detected",
                Id::TookOff,
                &[],
                now_us,
                out,
            ),
            Event::Landed => self.announce(
                MAV_SEVERITY_INFO,
                "Landing detected",
                Id::Landed,
                &[],
                now_us,
                out,
            ),
            Event::MissionItemReached(i) => {
                out.push(MavMessage::MISSION_ITEM_REACHED(
                    MISSION_ITEM_REACHED_DATA { seq: i as u16 },
                ));
            }
            Event::MissionTakeoff { alt_m, before } => self.statustext(
                MAV_SEVERITY_INFO,
                &format!("Mission: taking off to {alt_m:.1} m before item {before}"),
                out,
            ),
            Event::MissionFinished => self.announce(
                MAV_SEVERITY_INFO,
                "Mission finished",
                Id::MissionFinished,
                &[],
                now_us,
                out,
            ),
            // The manual-flight events' words are in link/manual_control.rs.
            Event::GcsLost(_)
            | Event::PilotLost(_)
            | Event::StickOverride(_)
            | Event::StickSource(_)
            | Event::SticksIgnored(..)
            | Event::PositionFallback
            | Event::RtlLandingInPlace
            | Event::SwitchRefused(_) => {
                let Some((sev, text)) = manual_control::event_text(&e) else {
                    return;
                };
                let id = match e {
                    Event::GcsLost(a) if a != FailsafeAction::None => Some(Id::FailsafeGcsLost),
                    Event::PilotLost(_) => Some(Id::FailsafePilotLost),
                    Event::StickOverride(_) => Some(Id::StickOverride),
                    _ => None,
                };
                match id {
                    Some(id) => self.announce(sev, &text, id, &[], now_us, out),
                    None => self.statustext(sev, &text, out),
                }
            }
            Event::LoopStalled(ms) => self.announce(
                MAV_SEVERITY_CRITICAL,
                &format!("Control loop stalled for {:.2} s", ms as f64 * 1e-3),
                Id::LoopStalled,
                &ms.to_le_bytes(),
                now_us,
                out,
            ),
            Event::GcsRegained => self.announce(
                MAV_SEVERITY_INFO,
                "Ground station regained",
                Id::GcsRegained,
                &[],
                now_us,
                out,
            ),
            Event::OffboardLost(..) => {
                if let Some((sev, text)) = super::offboard::event_text(core, &e) {
                    self.statustext(sev, &text, out);
                }
            }
            Event::FenceBreach { .. } | Event::FenceUnchecked | Event::ReturnToRally(_) => {
                if let Some((sev, text)) = super::fence::event_text(&e) {
                    self.statustext(sev, &text, out);
                }
            }
            Event::PositionLost(_) | Event::PositionLossLanding | Event::PositionRegained => {
                if let Some((sev, text)) = super::position::event_text(&e) {
                    self.statustext(sev, &text, out);
                }
            }
            // Battery failsafe events.
            Event::Battery(level, action) => {
                let (sev, text) = super::battery::level_text(level, action, core.battery());
                self.statustext(sev, &text, out)
            }
            Event::ThrustScaleOutOfBand(wanted) => self.statustext(
                MAV_SEVERITY_CRITICAL,
                &format!("Failsafe: thrust scale out of band (measured {wanted:.2} of commanded), landing"),
                out,
            ),
            Event::ThrustDropped => self.statustext(
                MAV_SEVERITY_CRITICAL,
                "Thrust fell away from the command: motor fault suspected, thrust scale frozen",
                out,
            ),
            Event::NonFiniteLanding(stage) => self.announce(
                MAV_SEVERITY_CRITICAL,
                &format!(
                    "Failsafe: non-finite {}, state reset, landing",
                    stage.as_str()
                ),
                Id::FailsafeNonFinite,
                &[],
                now_us,
                out,
            ),
        }
    }

    pub fn stream_message(&self, core: &FlightCore, id: u32, now_us: u64) -> Option<MavMessage> {
        let t = core.telemetry();
        let time_boot_ms = (now_us / 1000) as u32;
        let (roll, pitch, yaw) = t.attitude.euler_angles();
        Some(match id {
            HEARTBEAT_DATA::ID => heartbeat(core),
            SYS_STATUS_DATA::ID => sys_status(core, self.hal_health, now_us),
            // bring-up (issue 10): battery.
            BATTERY_STATUS_DATA::ID => super::battery::battery_status(core.battery()?),
            ESTIMATOR_STATUS_DATA::ID => estimator_status(&core.estimator_health(now_us), now_us),
            // The receiver's own fix and figures, not the estimate (position.rs).
            GPS_RAW_INT_DATA::ID => {
                super::position::gps_raw_int(core.last_gps_fix()?, self.home?, now_us)
            }
            ATTITUDE_DATA::ID => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: t.rate_rad_s.x as f32,
                pitchspeed: t.rate_rad_s.y as f32,
                yawspeed: t.rate_rad_s.z as f32,
            }),
            ATTITUDE_QUATERNION_DATA::ID => {
                let q = t.attitude.into_inner();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: t.rate_rad_s.x as f32,
                    pitchspeed: t.rate_rad_s.y as f32,
                    yawspeed: t.rate_rad_s.z as f32,
                    repr_offset_q: [0.0; 4],
                })
            }
            LOCAL_POSITION_NED_DATA::ID => {
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    x: t.pos_ned_m.x as f32,
                    y: t.pos_ned_m.y as f32,
                    z: t.pos_ned_m.z as f32,
                    vx: t.vel_ned_m_s.x as f32,
                    vy: t.vel_ned_m_s.y as f32,
                    vz: t.vel_ned_m_s.z as f32,
                })
            }
            GLOBAL_POSITION_INT_DATA::ID => {
                let home = self.home?;
                let (lat, lon, rel) = home.to_global(&t.pos_ned_m);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: (lat * 1e7) as i32,
                    lon: (lon * 1e7) as i32,
                    alt: ((home.alt_m + rel) * 1000.0) as i32,
                    relative_alt: (rel * 1000.0) as i32,
                    vx: (t.vel_ned_m_s.x * 100.0) as i16,
                    vy: (t.vel_ned_m_s.y * 100.0) as i16,
                    vz: (t.vel_ned_m_s.z * 100.0) as i16,
                    hdg: ((yaw.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                })
            }
            SERVO_OUTPUT_RAW_DATA::ID => {
                let pw = t
                    .motor_pw_us
                    .map(|v| v.round().clamp(0.0, u16::MAX as f64) as u16);
                MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
                    time_usec: now_us as u32,
                    servo1_raw: pw[0],
                    servo2_raw: pw[1],
                    servo3_raw: pw[2],
                    servo4_raw: pw[3],
                    ..SERVO_OUTPUT_RAW_DATA::DEFAULT
                })
            }
            MISSION_CURRENT_DATA::ID => {
                use crate::mission::MissionState as S;
                let progress = core.mission_progress();
                // `total` is UINT16_MAX without a mission, as the message defines.
                let (total, state) = match core.mission() {
                    None => (u16::MAX, MissionState::MISSION_STATE_NO_MISSION),
                    Some(m) => (
                        m.len() as u16,
                        match progress.state {
                            S::NotStarted => MissionState::MISSION_STATE_NOT_STARTED,
                            S::Active => MissionState::MISSION_STATE_ACTIVE,
                            S::Paused => MissionState::MISSION_STATE_PAUSED,
                            S::Complete => MissionState::MISSION_STATE_COMPLETE,
                        },
                    ),
                };
                // 1: in Mission mode, 2: suspended (another mode).
                let mission_mode = if t.mode == crate::flight::Mode::Mission {
                    1
                } else {
                    2
                };
                MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
                    seq: progress.current as u16,
                    total,
                    mission_state: state,
                    mission_mode,
                    ..MISSION_CURRENT_DATA::DEFAULT
                })
            }
            RC_CHANNELS_DATA::ID => {
                let rc = core.last_rc()?;
                let c = rc.channels_us;
                MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
                    time_boot_ms,
                    chan1_raw: c[0],
                    chan2_raw: c[1],
                    chan3_raw: c[2],
                    chan4_raw: c[3],
                    chan5_raw: c[4],
                    chan6_raw: c[5],
                    chan7_raw: c[6],
                    chan8_raw: c[7],
                    chancount: c.iter().filter(|w| **w != 0).count() as u8,
                    rssi: 255,
                    ..RC_CHANNELS_DATA::DEFAULT
                })
            }
            POSITION_TARGET_LOCAL_NED_DATA::ID => {
                MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms,
                    x: t.target.pos_ned_m.x as f32,
                    y: t.target.pos_ned_m.y as f32,
                    z: t.target.pos_ned_m.z as f32,
                    vx: t.target.vel_ned_m_s.x as f32,
                    vy: t.target.vel_ned_m_s.y as f32,
                    vz: t.target.vel_ned_m_s.z as f32,
                    afx: t.target.acc_ned_m_s2.x as f32,
                    afy: t.target.acc_ned_m_s2.y as f32,
                    afz: t.target.acc_ned_m_s2.z as f32,
                    yaw: t.target.yaw_rad as f32,
                    type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
                })
            }
            DISTANCE_SENSOR_DATA::ID => {
                let range = self.lidar_range_m?;
                MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms,
                    min_distance: 1,
                    max_distance: 4000,
                    current_distance: (range * 100.0).round().clamp(0.0, 65535.0) as u16,
                    mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    covariance: 255,
                    ..DISTANCE_SENSOR_DATA::DEFAULT
                })
            }
            HOME_POSITION_DATA::ID => {
                let home = self.home?;
                let h: Vector3<f64> = core.home_ned_m();
                let (lat, lon, rel) = home.to_global(&h);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7) as i32,
                    longitude: (lon * 1e7) as i32,
                    altitude: ((home.alt_m + rel) * 1000.0) as i32,
                    x: h.x as f32,
                    y: h.y as f32,
                    z: h.z as f32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: now_us,
                    ..HOME_POSITION_DATA::DEFAULT
                })
            }
            NAMED_VALUE_FLOAT_DATA::ID => MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms,
                value: t.att_gain_age_s as f32,
                name: "LQR_AGE".into(),
            }),
            NAMED_VALUE_INT_DATA::ID => MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                time_boot_ms,
                value: t.att_solve_failures.min(i32::MAX as u64) as i32,
                name: "LQR_FAIL".into(),
            }),
            EXTENDED_SYS_STATE_DATA::ID => {
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: match core.landed_state() {
                        LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                        LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                        LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                        LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                    },
                })
            }
            ATTITUDE_TARGET_DATA::ID => super::offboard::attitude_target(core, time_boot_ms)?,
            _ => return self.odometry_message(core, id, now_us),
        })
    }
}

/// ESTIMATOR_STATUS from the navigator's health. The range finder is the height source,
/// so its test ratio is both the vertical position's and the height above ground's; the
/// attitude EKF fuses FQA's quaternion through no gate, so there is no magnetometer ratio,
/// and no airspeed: both are 0, as PX4 sends for a check it does not run.
pub fn estimator_status(h: &crate::nav::EstimatorHealth, now_us: u64) -> MavMessage {
    use EstimatorStatusFlags as F;
    let mut flags = F::empty();
    for (on, f) in [
        (h.attitude, F::ESTIMATOR_ATTITUDE),
        (h.horiz, F::ESTIMATOR_VELOCITY_HORIZ),
        (h.horiz, F::ESTIMATOR_POS_HORIZ_REL),
        (h.horiz, F::ESTIMATOR_PRED_POS_HORIZ_REL),
        (h.horiz_abs, F::ESTIMATOR_POS_HORIZ_ABS),
        (h.horiz_abs, F::ESTIMATOR_PRED_POS_HORIZ_ABS),
        (h.vert, F::ESTIMATOR_VELOCITY_VERT),
        (h.vert, F::ESTIMATOR_POS_VERT_ABS),
        (h.vert, F::ESTIMATOR_POS_VERT_AGL),
        (h.const_pos, F::ESTIMATOR_CONST_POS_MODE),
        (h.gps_glitch, F::ESTIMATOR_GPS_GLITCH),
    ] {
        flags.set(f, on);
    }
    MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
        time_usec: now_us,
        vel_ratio: h.vel_ratio as f32,
        pos_horiz_ratio: h.pos_horiz_ratio as f32,
        pos_vert_ratio: h.hagl_ratio as f32,
        mag_ratio: 0.0,
        hagl_ratio: h.hagl_ratio as f32,
        tas_ratio: 0.0,
        pos_horiz_accuracy: h.pos_horiz_sigma_m as f32,
        pos_vert_accuracy: h.pos_vert_sigma_m as f32,
        flags,
    })
}

/// The shared code of a kill reason (argument 0 of EventId::MotorsCut).
pub fn kill_cause(reason: KillReason) -> protocol::KillCause {
    use protocol::KillCause as K;
    match reason {
        KillReason::RcSwitch => K::RcSwitch,
        KillReason::RcLost => K::RcLost,
        KillReason::ImuLost => K::ImuLost,
        KillReason::LidarLost => K::LidarLost,
        KillReason::Commanded => K::Commanded,
        KillReason::Watchdog => K::Watchdog,
        KillReason::NonFinite => K::NonFinite,
        KillReason::ManualControlLost => K::ManualControlLost,
        KillReason::Geofence => K::Geofence,
    }
}

pub fn heartbeat(core: &FlightCore) -> MavMessage {
    let t = core.telemetry();
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
    if t.armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let status = match (
        t.armed,
        t.last_kill.is_some() && !t.armed,
        core.gcs_failsafe(),
    ) {
        (true, _, true) => MavState::MAV_STATE_CRITICAL,
        (true, _, false) => MavState::MAV_STATE_ACTIVE,
        (false, _, _) => MavState::MAV_STATE_STANDBY,
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: crate::link::px4_mode::custom_mode(t.mode),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: status,
        mavlink_version: 3,
    })
}

fn sys_status(core: &FlightCore, hal: Option<crate::hal::Health>, now_us: u64) -> MavMessage {
    use MavSysStatusSensor as S;
    let ages = core.ages(now_us);
    let fresh = |a: Option<f64>, limit: f64| a.is_some_and(|a| a <= limit);
    let p = core.params();
    let t = core.telemetry();
    let mut present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_3D_MAG
        | S::MAV_SYS_STATUS_SENSOR_LASER_POSITION
        | S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        | S::MAV_SYS_STATUS_AHRS
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | S::MAV_SYS_STATUS_PREARM_CHECK;
    // Vision, GPS and flow: present once seen, enabled by EKF2_*_CTRL, healthy while fused.
    let [pos_present, pos_enabled, pos_health] = super::position::sensor_bits(core, now_us);
    present |= pos_present;
    let enabled = present | pos_enabled;
    let mut health = pos_health;
    if fresh(ages.imu_s, p.get(params::Param::IMU_LOSS_T)) {
        health |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S::MAV_SYS_STATUS_SENSOR_3D_MAG;
    }
    if fresh(ages.lidar_s, p.get(params::Param::LIDAR_LOSS_T)) {
        health |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
    }
    if fresh(ages.rc_s, p.get(params::Param::RC_LOSS_T)) {
        health |= S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER;
    }
    if t.estimator_converged {
        health |= S::MAV_SYS_STATUS_AHRS;
    }
    health |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    if core.prearm_failures(now_us).is_empty() {
        health |= S::MAV_SYS_STATUS_PREARM_CHECK;
    }
    if let Some(h) = hal {
        health &= !hal_unhealthy(h);
    }
    health &= !super::calibration::uncalibrated_bits(p);
    // bring-up (issue 10): battery.
    let (voltage_battery, current_battery, battery_remaining) =
        super::battery::sys_status_fields(core.battery());
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: enabled,
        onboard_control_sensors_health: health,
        load: 0,
        voltage_battery,
        current_battery,
        battery_remaining,
        ..SYS_STATUS_DATA::DEFAULT
    })
}

/// The SYS_STATUS sensors a hardware fault makes unhealthy.
pub fn hal_unhealthy(h: crate::hal::Health) -> MavSysStatusSensor {
    use crate::hal::Health as H;
    use MavSysStatusSensor as S;
    let mut bad = S::empty();
    if h.has(H::IMU_BUS) {
        bad |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
    }
    if h.has(H::MAG) {
        bad |= S::MAV_SYS_STATUS_SENSOR_3D_MAG;
    }
    if h.has(H::RC_LOST) {
        bad |= S::MAV_SYS_STATUS_SENSOR_RC_RECEIVER;
    }
    if h.has(H::LIDAR_LOST) {
        bad |= S::MAV_SYS_STATUS_SENSOR_LASER_POSITION;
    }
    if h.has(H::MOTOR_OUTPUT) || h.has(H::WATCHDOG) {
        bad |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    }
    bad
}

/// A STATUSTEXT for latched hardware faults that have just appeared (`new` = flags not seen
/// before). Receiver and LIDAR loss have their own failsafe messages; overruns are in the
/// loop statistics sent every 5 s.
pub fn hal_fault_text(new: u32) -> Option<String> {
    use crate::hal::Health as H;
    let names: Vec<&str> = [
        (H::IMU_BUS, "IMU read failed"),
        (H::MAG, "magnetometer read failed"),
        (H::MOTOR_OUTPUT, "motor write failed"),
        (H::WATCHDOG, "watchdog cut the motors"),
    ]
    .iter()
    .filter(|(f, _)| new & f != 0)
    .map(|(_, n)| *n)
    .collect();
    (!names.is_empty()).then(|| format!("HAL: {}", names.join(", ")))
}

pub fn autopilot_version() -> MavMessage {
    use MavProtocolCapability as C;
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        // PX4's version layout: major.minor.patch.type (0xff = release).
        flight_sw_version: 0x0001_00ff,
        uid: 0x5049_5155_4144,
        ..AUTOPILOT_VERSION_DATA::DEFAULT
    })
}

pub(super) fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timesync_request_is_answered_with_the_vehicle_clock_and_its_own_stamp() {
        let mut core = crate::link::services::test_support::core();
        let mut s = Services::new();
        let mut out = Vec::new();
        let gcs = mavlink::MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let request = |tc1, target_system| {
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1,
                ts1: 1_234_567_890,
                target_system,
                target_component: 0,
            })
        };
        s.handle(&mut core, &gcs, &request(0, 0), 2_500_000, 0, &mut out);
        let [MavMessage::TIMESYNC(r)] = &out[..] else {
            panic!("{out:?}")
        };
        assert_eq!((r.tc1, r.ts1), (2_500_000_000, 1_234_567_890));
        assert_eq!((r.target_system, r.target_component), (255, 190));
        // Another component's reply, and a request for another vehicle: no answer.
        out.clear();
        s.handle(&mut core, &gcs, &request(77, 0), 2_500_000, 0, &mut out);
        s.handle(&mut core, &gcs, &request(0, 9), 2_500_000, 0, &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    #[test]
    fn flight_events_go_out_as_words_then_code() {
        use protocol::{EventId, KillCause};
        let core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        let mut s = Services::new();
        let mut out = Vec::new();
        s.event(
            &core,
            Event::Killed(KillReason::RcSwitch),
            2_500_000,
            &mut out,
        );
        s.event(
            &core,
            Event::GcsLost(FailsafeAction::Land),
            3_000_000,
            &mut out,
        );
        s.event(&core, Event::LoopStalled(250), 3_100_000, &mut out);
        let kinds: Vec<_> = out
            .iter()
            .map(|m| match m {
                MavMessage::STATUSTEXT(_) => "text",
                MavMessage::EVENT(_) => "event",
                _ => "other",
            })
            .collect();
        assert_eq!(kinds, ["text", "event", "text", "event", "text", "event"]);
        let MavMessage::EVENT(e) = &out[1] else {
            panic!()
        };
        assert_eq!(e.id, EventId::MotorsCut.id());
        assert_eq!(e.id, 0x5100_0004, "the id table is pinned on this side too");
        assert_eq!(
            KillCause::from_code(e.arguments[0]),
            Some(KillCause::RcSwitch)
        );
        assert_eq!((e.event_time_boot_ms, e.sequence), (2500, 0));
        let MavMessage::EVENT(e) = &out[3] else {
            panic!()
        };
        assert_eq!((e.id, e.sequence), (0x5100_0008, 1));
        let MavMessage::EVENT(e) = &out[5] else {
            panic!()
        };
        assert_eq!(EventId::from_id(e.id), Some(EventId::LoopStalled));
        assert_eq!(
            u32::from_le_bytes(e.arguments[..4].try_into().unwrap()),
            250
        );
        // Every kill reason has a code of its own.
        let all = [
            KillReason::RcSwitch,
            KillReason::RcLost,
            KillReason::ImuLost,
            KillReason::LidarLost,
            KillReason::Commanded,
            KillReason::Watchdog,
            KillReason::NonFinite,
        ];
        let mut codes: Vec<u8> = all.iter().map(|r| kill_cause(*r) as u8).collect();
        codes.dedup();
        assert_eq!(codes, [1, 2, 3, 4, 5, 6, 7]);
    }

    #[test]
    fn hardware_faults_clear_their_sys_status_health_bits_and_are_announced_once() {
        use crate::hal::Health as H;
        use MavSysStatusSensor as S;
        let mut h = H::default();
        assert!(hal_unhealthy(h).is_empty());
        h.set(H::IMU_BUS);
        h.set(H::WATCHDOG);
        let bad = hal_unhealthy(h);
        assert_eq!(
            bad,
            S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        );
        assert_eq!(
            hal_fault_text(H::IMU_BUS | H::WATCHDOG).as_deref(),
            Some("HAL: IMU read failed, watchdog cut the motors")
        );
        // Receiver and LIDAR loss speak through their failsafes, overruns through the stats.
        assert_eq!(
            hal_fault_text(H::RC_LOST | H::LIDAR_LOST | H::OVERRUN),
            None
        );
    }
}
