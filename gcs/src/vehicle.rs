//! What the ground station knows about the vehicle, fed one MAVLink message at a time: the
//! link (heartbeat age, packet loss from sequence numbers), mode, arming, health and
//! telemetry. Pure: the caller passes the time.

use link_protocol::codes::{EventId, RefusalReason};
use link_protocol::{self as protocol, heartbeat, StatusTextJoiner};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::collections::{HashMap, VecDeque};

use crate::services::Target;

/// No heartbeat this long and the link counts as lost, µs (MAVSDK drops a link after 3 s).
pub use link_protocol::timing::LINK_TIMEOUT_US;
/// RC_CHANNELS chan5 above this is the switch at ARM, µs.
pub const RC_ARM_THRESHOLD_US: u16 = 1400;
/// Packets over which the loss percentage is computed.
const LOSS_WINDOW: usize = 256;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkState {
    /// No vehicle heartbeat yet.
    Waiting,
    Up,
    Lost,
}

/// A complete STATUSTEXT (chunks joined).
#[derive(Clone, Debug, PartialEq)]
pub struct StatusText {
    pub severity: MavSeverity,
    pub text: String,
}

/// Packet loss from each sender's sequence numbers.
#[derive(Clone, Debug, Default)]
pub struct LinkStats {
    last_seq: HashMap<(u32, u8), u8>,
    /// Packets lost before each of the last packets received.
    window: VecDeque<u8>,
    pub received: u64,
    pub lost: u64,
}

impl LinkStats {
    pub fn record(&mut self, system: u32, component: u8, seq: u8) {
        self.received += 1;
        let gap = match self.last_seq.insert((system, component), seq) {
            // A jump backwards is a restart or a duplicate, not a loss.
            Some(prev) => Some(seq.wrapping_sub(prev).wrapping_sub(1))
                .filter(|g| *g < 128)
                .unwrap_or(0),
            None => 0,
        };
        self.lost += gap as u64;
        self.window.push_back(gap);
        if self.window.len() > LOSS_WINDOW {
            self.window.pop_front();
        }
    }

    /// Loss over the recent window, %.
    pub fn loss_pct(&self) -> f64 {
        let lost: u64 = self.window.iter().map(|g| *g as u64).sum();
        let total = lost + self.window.len() as u64;
        if total == 0 {
            0.0
        } else {
            100.0 * lost as f64 / total as f64
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Prearm {
    Unknown,
    Ok,
    Failing,
}

#[derive(Clone, Debug, Default)]
pub struct VehicleState {
    /// The vehicle followed and commanded: `wanted`, else the first one heard.
    pub system_id: Option<u8>,
    /// The system id to follow (`--sysid`); `None` takes the first vehicle heard.
    pub wanted: Option<u8>,
    /// Every vehicle's system id heard on the link (several SITL instances share 14550).
    pub heard: std::collections::BTreeSet<u8>,
    pub component_id: u8,
    pub last_heartbeat_us: Option<u64>,
    pub heartbeat: Option<HEARTBEAT_DATA>,
    pub link: LinkStats,
    pub attitude: Option<ATTITUDE_DATA>,
    pub position: Option<LOCAL_POSITION_NED_DATA>,
    pub target: Option<POSITION_TARGET_LOCAL_NED_DATA>,
    pub sys_status: Option<SYS_STATUS_DATA>,
    pub landed_state: Option<MavLandedState>,
    pub rc_chan5_us: Option<u16>,
    pub servo_us: Option<[u16; 4]>,
    pub mission_current: Option<MISSION_CURRENT_DATA>,
    pub mission_reached: Option<u16>,
    /// HOME_POSITION altitude above mean sea level, m (NAV_TAKEOFF's param7 is AMSL).
    pub home_alt_amsl_m: Option<f64>,
    /// HOME_POSITION on the globe: the origin of global-frame mission items.
    pub home: Option<link_protocol::GeoOrigin>,
    /// The last arming refusal for failing pre-arm checks (COMMAND_ACK result_param2
    /// PrearmFailed), in the words of the STATUSTEXT that came with it.
    pub prearm_text: Option<String>,
    /// The last failsafe (a failsafe EVENT), cleared by EventId::GcsRegained.
    pub failsafe_text: Option<String>,
    /// The last motor cut (EventId::MotorsCut), cleared on arming.
    pub kill_text: Option<String>,
    /// The last complete STATUSTEXT: the vehicle sends its words right before the code
    /// (COMMAND_ACK or EVENT) that they explain.
    pub last_text: Option<String>,
    /// The last event the vehicle announced.
    pub last_event: Option<EventId>,
    /// The vehicle's clock (time_boot_ms of its telemetry), ms: the ground timers run on it,
    /// so a countdown is right at any SITL speed-up.
    pub vehicle_time_ms: Option<u32>,
    /// Vehicle time of the last arming, ms.
    pub armed_at_ms: Option<u32>,
    /// In the air at some point since the last arming.
    pub flown_since_arm: bool,
    /// Vehicle time at which the landed state last became ON_GROUND, ms.
    pub on_ground_since_ms: Option<u32>,
    joiner: StatusTextJoiner,
}

/// Which ground timer will disarm the vehicle, and in how long.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoDisarmCountdown {
    /// COM_DISARM_LAND after a landing; COM_DISARM_PRFLT when it never took off.
    pub after_landing: bool,
    pub remaining_s: f64,
}

impl VehicleState {
    pub fn new() -> Self {
        Self::default()
    }

    /// Follows vehicle `system` only (`None`: the first heard).
    pub fn following(system: Option<u8>) -> Self {
        VehicleState {
            wanted: system,
            ..Self::default()
        }
    }

    /// A fresh state that follows the next vehicle heard after this one, keeping the list.
    pub fn next_vehicle(&self) -> Option<Self> {
        let current = self.system_id?;
        let next = self
            .heard
            .range(current.saturating_add(1)..)
            .next()
            .or_else(|| self.heard.iter().next())
            .copied()?;
        (next != current).then(|| VehicleState {
            heard: self.heard.clone(),
            ..Self::following(Some(next))
        })
    }

    /// The vehicle to address, once its heartbeat has been seen.
    pub fn target(&self) -> Option<Target> {
        self.system_id.map(|system| Target {
            system,
            component: self.component_id,
        })
    }

    /// Feeds one message received at `now_us`; returns a STATUSTEXT once it is complete.
    pub fn handle(
        &mut self,
        header: &MavHeader,
        msg: &MavMessage,
        now_us: u64,
    ) -> Option<StatusText> {
        if let MavMessage::HEARTBEAT(hb) = msg {
            if heartbeat::is_vehicle(hb) {
                let system = header.system_id as u8;
                self.heard.insert(system);
                if self.system_id.is_none() && self.wanted.is_none_or(|w| w == system) {
                    self.system_id = Some(system);
                    self.component_id = header.component_id;
                }
            }
        }
        if self.system_id.map(u32::from) != Some(header.system_id) {
            return None;
        }
        self.link
            .record(header.system_id, header.component_id, header.sequence);
        match msg {
            // Armed state and mode come from the autopilot component only (MAVSDK's rule).
            MavMessage::HEARTBEAT(hb) if header.component_id == self.component_id => {
                let was_armed = self.armed() == Some(true);
                self.heartbeat = Some(hb.clone());
                self.last_heartbeat_us = Some(now_us);
                if !was_armed && self.armed() == Some(true) {
                    self.armed_at_ms = self.vehicle_time_ms;
                    self.flown_since_arm = false;
                    // A new arming clears the refusals and the kill of the last attempt.
                    self.prearm_text = None;
                    self.kill_text = None;
                }
            }
            MavMessage::ATTITUDE(a) => {
                self.vehicle_time_ms = Some(a.time_boot_ms);
                self.attitude = Some(a.clone())
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.vehicle_time_ms = Some(p.time_boot_ms);
                self.position = Some(p.clone())
            }
            MavMessage::POSITION_TARGET_LOCAL_NED(t) => self.target = Some(t.clone()),
            MavMessage::SYS_STATUS(s) => self.sys_status = Some(s.clone()),
            MavMessage::EXTENDED_SYS_STATE(e) => {
                use MavLandedState::*;
                if matches!(
                    e.landed_state,
                    MAV_LANDED_STATE_IN_AIR | MAV_LANDED_STATE_LANDING
                ) {
                    self.flown_since_arm = true;
                }
                if e.landed_state == MAV_LANDED_STATE_ON_GROUND
                    && self.landed_state != Some(MAV_LANDED_STATE_ON_GROUND)
                {
                    self.on_ground_since_ms = self.vehicle_time_ms;
                }
                self.landed_state = Some(e.landed_state)
            }
            MavMessage::RC_CHANNELS(rc) => {
                self.rc_chan5_us =
                    (rc.chancount >= 5 && rc.chan5_raw != 0 && rc.chan5_raw != u16::MAX)
                        .then_some(rc.chan5_raw)
            }
            MavMessage::SERVO_OUTPUT_RAW(s) => {
                self.servo_us = Some([s.servo1_raw, s.servo2_raw, s.servo3_raw, s.servo4_raw])
            }
            MavMessage::MISSION_CURRENT(m) => self.mission_current = Some(m.clone()),
            MavMessage::MISSION_ITEM_REACHED(r) => self.mission_reached = Some(r.seq),
            MavMessage::HOME_POSITION(h) => {
                self.home_alt_amsl_m = Some(h.altitude as f64 * 1e-3);
                self.home = Some(link_protocol::GeoOrigin {
                    lat_deg: h.latitude as f64 * 1e-7,
                    lon_deg: h.longitude as f64 * 1e-7,
                    alt_m: h.altitude as f64 * 1e-3,
                });
            }
            MavMessage::COMMAND_ACK(a) if protocol::for_gcs(a.target_system) => self.command_ack(a),
            MavMessage::EVENT(e) => self.event(e),
            MavMessage::STATUSTEXT(st) => {
                let text = self.joiner.push(st)?;
                self.last_text = Some(text.clone());
                return Some(StatusText {
                    severity: st.severity,
                    text,
                });
            }
            _ => {}
        }
        None
    }

    /// Decides on the refusal code; the words are only shown.
    fn command_ack(&mut self, a: &COMMAND_ACK_DATA) {
        let refused = matches!(
            a.result,
            MavResult::MAV_RESULT_DENIED | MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
            && refused
            && RefusalReason::from_code(a.result_param2) == Some(RefusalReason::PrearmFailed)
        {
            self.prearm_text = Some(
                self.last_text
                    .clone()
                    .unwrap_or_else(|| "Arming denied: pre-arm checks failing".into()),
            );
        }
    }

    /// Decides on the event id; the words are only shown.
    fn event(&mut self, e: &EVENT_DATA) {
        let Some(id) = EventId::from_id(e.id) else {
            return;
        };
        self.last_event = Some(id);
        let words = |fallback: &str| self.last_text.clone().unwrap_or_else(|| fallback.into());
        match id {
            EventId::FailsafeGcsLost => {
                self.failsafe_text = Some(words("Failsafe: ground station lost"))
            }
            EventId::FailsafeNonFinite => {
                self.failsafe_text = Some(words("Failsafe: non-finite values"))
            }
            EventId::GcsRegained => self.failsafe_text = None,
            EventId::MotorsCut => self.kill_text = Some(words("Motors cut")),
            _ => {}
        }
    }

    /// How long until an armed vehicle on the ground disarms by itself, given the
    /// vehicle's COM_DISARM_PRFLT and COM_DISARM_LAND (s; 0 = never, as on the vehicle).
    pub fn auto_disarm(&self, prflt_s: f64, land_s: f64) -> Option<AutoDisarmCountdown> {
        if self.armed() != Some(true)
            || self.landed_state != Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
        {
            return None;
        }
        let (start_ms, delay_s) = if self.flown_since_arm {
            (self.on_ground_since_ms?, land_s)
        } else {
            (self.armed_at_ms?, prflt_s)
        };
        if delay_s <= 0.0 {
            return None;
        }
        let elapsed_s = self.vehicle_time_ms?.wrapping_sub(start_ms) as f64 * 1e-3;
        Some(AutoDisarmCountdown {
            after_landing: self.flown_since_arm,
            remaining_s: (delay_s - elapsed_s).max(0.0),
        })
    }

    pub fn heartbeat_age_s(&self, now_us: u64) -> Option<f64> {
        self.last_heartbeat_us
            .map(|t| now_us.saturating_sub(t) as f64 * 1e-6)
    }

    pub fn link_state(&self, now_us: u64) -> LinkState {
        match self.last_heartbeat_us {
            None => LinkState::Waiting,
            Some(t) if now_us.saturating_sub(t) > LINK_TIMEOUT_US => LinkState::Lost,
            Some(_) => LinkState::Up,
        }
    }

    pub fn armed(&self) -> Option<bool> {
        self.heartbeat.as_ref().map(|h| {
            h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        })
    }

    /// PX4 mode name; the custom mode counts only with CUSTOM_MODE_ENABLED.
    pub fn mode_name(&self) -> Option<&'static str> {
        let h = self.heartbeat.as_ref()?;
        Some(
            if h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            {
                protocol::mode_name(h.custom_mode)
            } else {
                "Unknown"
            },
        )
    }

    /// Whether the RC switch (channel 5) is at ARM.
    pub fn rc_switch_armed(&self) -> Option<bool> {
        self.rc_chan5_us.map(|us| us > RC_ARM_THRESHOLD_US)
    }

    /// SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK: present and healthy means it may arm.
    pub fn prearm(&self) -> Prearm {
        let Some(s) = &self.sys_status else {
            return Prearm::Unknown;
        };
        let bit = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        if !s.onboard_control_sensors_present.contains(bit) {
            Prearm::Unknown
        } else if s.onboard_control_sensors_health.contains(bit) {
            Prearm::Ok
        } else {
            Prearm::Failing
        }
    }

    /// The failsafe in force, if any: the vehicle's announcement or its CRITICAL state.
    pub fn failsafe(&self) -> Option<String> {
        let critical = self.heartbeat.as_ref().is_some_and(|h| {
            matches!(
                h.system_status,
                MavState::MAV_STATE_CRITICAL | MavState::MAV_STATE_EMERGENCY
            )
        });
        match (&self.failsafe_text, critical) {
            (Some(t), _) => Some(t.clone()),
            (None, true) => Some("vehicle state CRITICAL".into()),
            (None, false) => None,
        }
    }

    /// Altitude above the local origin, m (−z of LOCAL_POSITION_NED).
    pub fn alt_m(&self) -> Option<f64> {
        self.position.as_ref().map(|p| -p.z as f64)
    }

    /// Vertical speed, m/s, down positive (NED vz).
    pub fn vz_m_s(&self) -> Option<f64> {
        self.position.as_ref().map(|p| p.vz as f64)
    }

    pub fn setpoint_alt_m(&self) -> Option<f64> {
        self.target
            .as_ref()
            .map(|t| -t.z as f64)
            .filter(|a| a.is_finite())
    }

    pub fn landed_name(&self) -> &'static str {
        match self.landed_state {
            Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND) => "on ground",
            Some(MavLandedState::MAV_LANDED_STATE_IN_AIR) => "in air",
            Some(MavLandedState::MAV_LANDED_STATE_TAKEOFF) => "taking off",
            Some(MavLandedState::MAV_LANDED_STATE_LANDING) => "landing",
            _ => "unknown",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(sys: u32, comp: u8, seq: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: seq,
        }
    }

    pub fn vehicle_heartbeat(armed: bool, custom_mode: u32) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn text(id: u16, chunk_seq: u8, s: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: s.into(),
            id,
            chunk_seq,
        })
    }

    #[test]
    fn follows_the_wanted_vehicle_lists_them_all_and_steps_to_the_next() {
        let mut v = VehicleState::following(Some(2));
        v.handle(&hdr(1, 1, 0), &vehicle_heartbeat(false, 0), 0);
        assert_eq!(v.system_id, None, "system 1 is not the one asked for");
        v.handle(&hdr(3, 1, 0), &vehicle_heartbeat(false, 0), 1);
        v.handle(&hdr(2, 1, 0), &vehicle_heartbeat(true, 0), 2);
        assert_eq!(v.target().map(|t| t.system), Some(2));
        assert_eq!(v.armed(), Some(true));
        // Another vehicle's state does not leak into the one followed.
        v.handle(&hdr(1, 1, 1), &vehicle_heartbeat(false, 0), 3);
        assert_eq!(v.armed(), Some(true));
        assert_eq!(v.heard.iter().copied().collect::<Vec<_>>(), [1, 2, 3]);
        let next = v.next_vehicle().unwrap();
        assert_eq!(
            (next.wanted, next.system_id, next.heard.len()),
            (Some(3), None, 3)
        );
        let mut last = VehicleState::following(Some(3));
        last.handle(&hdr(3, 1, 0), &vehicle_heartbeat(false, 0), 0);
        last.heard.insert(1);
        assert_eq!(last.next_vehicle().unwrap().wanted, Some(1), "wraps around");
        let mut alone = VehicleState::new();
        alone.handle(&hdr(1, 1, 0), &vehicle_heartbeat(false, 0), 0);
        assert!(alone.next_vehicle().is_none());
    }

    #[test]
    fn locks_on_the_autopilot_and_ignores_other_systems() {
        let mut v = VehicleState::new();
        let gcs = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..HEARTBEAT_DATA::DEFAULT
        });
        v.handle(&hdr(200, 190, 0), &gcs, 0);
        assert_eq!(v.system_id, None);
        let mode =
            protocol::px4::custom_mode(protocol::px4::MAIN_AUTO, protocol::px4::AUTO_MISSION);
        v.handle(&hdr(1, 1, 0), &vehicle_heartbeat(true, mode), 10);
        assert_eq!(
            v.target(),
            Some(Target {
                system: 1,
                component: 1
            })
        );
        assert_eq!((v.armed(), v.mode_name()), (Some(true), Some("Mission")));
        v.handle(&hdr(2, 1, 0), &vehicle_heartbeat(false, 0), 20);
        assert_eq!(
            v.armed(),
            Some(true),
            "another vehicle does not change ours"
        );
    }

    #[test]
    fn link_state_and_loss_from_sequence_numbers() {
        let mut v = VehicleState::new();
        assert_eq!(v.link_state(0), LinkState::Waiting);
        v.handle(&hdr(1, 1, 250), &vehicle_heartbeat(false, 0), 0);
        // 251..=255 and 0 arrive except 253 and 254: 2 lost of 7 sent after the first.
        for seq in [251u8, 252, 255, 0, 1] {
            v.handle(
                &hdr(1, 1, seq),
                &MavMessage::ATTITUDE(ATTITUDE_DATA::DEFAULT),
                1000,
            );
        }
        assert_eq!((v.link.received, v.link.lost), (6, 2));
        assert!(
            (v.link.loss_pct() - 25.0).abs() < 1e-9,
            "{}",
            v.link.loss_pct()
        );
        assert_eq!(v.link_state(LINK_TIMEOUT_US), LinkState::Up);
        assert_eq!(v.link_state(LINK_TIMEOUT_US + 1), LinkState::Lost);
        v.handle(&hdr(1, 1, 2), &vehicle_heartbeat(false, 0), 5_000_000);
        assert_eq!(v.link_state(5_000_001), LinkState::Up, "recovers by itself");
    }

    #[test]
    fn statustext_chunks_join_and_codes_classify() {
        let mut v = VehicleState::new();
        v.handle(&hdr(1, 1, 0), &vehicle_heartbeat(false, 0), 0);
        let long = "Arming denied: RC switch not at ARM, attitude estimator not converged";
        let (a, b) = long.split_at(50);
        assert_eq!(v.handle(&hdr(1, 1, 1), &text(7, 0, a), 1), None);
        let t = v.handle(&hdr(1, 1, 2), &text(7, 1, b), 2).unwrap();
        assert_eq!(t.text, long);
        assert_eq!(v.prearm_text, None, "words alone decide nothing");
        let ack = |param2: i32| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                result_param2: param2,
                target_system: protocol::GCS_SYSTEM_ID,
                ..COMMAND_ACK_DATA::DEFAULT
            })
        };
        v.handle(&hdr(1, 1, 3), &ack(RefusalReason::Disarmed.code()), 3);
        assert_eq!(
            v.prearm_text, None,
            "another refusal is not a pre-arm failure"
        );
        v.handle(&hdr(1, 1, 4), &ack(RefusalReason::PrearmFailed.code()), 4);
        assert_eq!(v.prearm_text.as_deref(), Some(long));
        let event = |id: EventId| {
            MavMessage::EVENT(EVENT_DATA {
                id: id.id(),
                ..EVENT_DATA::DEFAULT
            })
        };
        // Reworded: the code still decides.
        v.handle(&hdr(1, 1, 5), &text(0, 0, "GCS link lost: landing now"), 5);
        assert_eq!(v.failsafe(), None);
        v.handle(&hdr(1, 1, 6), &event(EventId::FailsafeGcsLost), 6);
        assert_eq!(v.failsafe().as_deref(), Some("GCS link lost: landing now"));
        v.handle(&hdr(1, 1, 7), &text(0, 0, "Failsafe over"), 7);
        v.handle(&hdr(1, 1, 8), &event(EventId::GcsRegained), 8);
        assert_eq!(v.failsafe(), None);
        v.handle(
            &hdr(1, 1, 9),
            &text(0, 0, "Motors cut: RC switch at KILL"),
            9,
        );
        assert_eq!(v.kill_text, None);
        v.handle(&hdr(1, 1, 10), &event(EventId::MotorsCut), 10);
        assert_eq!(
            v.kill_text.as_deref(),
            Some("Motors cut: RC switch at KILL")
        );
        assert_eq!(v.last_event, Some(EventId::MotorsCut));
    }

    #[test]
    fn rc_switch_prearm_and_altitude() {
        let mut v = VehicleState::new();
        v.handle(&hdr(1, 1, 0), &vehicle_heartbeat(false, 0), 0);
        let rc = |ch5| {
            MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
                chan5_raw: ch5,
                chancount: 5,
                ..RC_CHANNELS_DATA::DEFAULT
            })
        };
        v.handle(&hdr(1, 1, 1), &rc(1900), 0);
        assert_eq!(v.rc_switch_armed(), Some(true));
        v.handle(&hdr(1, 1, 2), &rc(1000), 0);
        assert_eq!(v.rc_switch_armed(), Some(false));
        let bit = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        let st = |healthy: bool| {
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                onboard_control_sensors_present: bit,
                onboard_control_sensors_health: if healthy {
                    bit
                } else {
                    MavSysStatusSensor::empty()
                },
                ..SYS_STATUS_DATA::DEFAULT
            })
        };
        assert_eq!(v.prearm(), Prearm::Unknown);
        v.handle(&hdr(1, 1, 3), &st(false), 0);
        assert_eq!(v.prearm(), Prearm::Failing);
        v.handle(&hdr(1, 1, 4), &st(true), 0);
        assert_eq!(v.prearm(), Prearm::Ok);
        let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            z: -0.4,
            vz: 0.1,
            ..LOCAL_POSITION_NED_DATA::DEFAULT
        });
        v.handle(&hdr(1, 1, 5), &pos, 0);
        assert!((v.alt_m().unwrap() - 0.4).abs() < 1e-6);
    }
}
