//! Codes, not prose: what the ground station decides on. The vehicle's STATUSTEXT stays
//! for people; a program reads
//! - COMMAND_ACK `result` and `result_param2`, a [`RefusalReason`] when the command was
//!   refused (MAV_RESULT_DENIED or MAV_RESULT_TEMPORARILY_REJECTED), and
//! - EVENT (MAVLink's events interface, id 410, as PX4 sends it) with an [`EventId`], sent
//!   right after the STATUSTEXT that says the same in words.
//!
//! Both tables are append-only: a number, once given, keeps its meaning. The unit tests
//! pin every number, here and on both sides of the link.

use mavlink::dialects::common::{
    MavEventErrorReason, MavMessage, MavSeverity, EVENT_DATA, REQUEST_EVENT_DATA,
    RESPONSE_EVENT_ERROR_DATA,
};

/// Why a command was refused, in COMMAND_ACK.result_param2 (0 with no refusal).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum RefusalReason {
    /// Refused for a reason without a code of its own; the STATUSTEXT says which.
    Other = 1,
    /// A parameter of the command is out of range or not finite.
    BadParameter = 2,
    /// Arming refused: pre-arm checks fail (listed in the STATUSTEXT).
    PrearmFailed = 3,
    /// Needs an armed vehicle.
    Disarmed = 4,
    /// Needs a vehicle on the ground.
    InFlight = 5,
    /// Needs a vehicle in the air.
    NotFlying = 6,
    /// Not while a mission is being flown.
    MissionRunning = 7,
    /// No mission is stored.
    NoMission = 8,
    /// On the ground, the mission's item 0 must be a take-off.
    FirstItemNotTakeoff = 9,
    /// A mode this vehicle cannot fly.
    UnsupportedMode = 10,
    /// Needs a disarmed vehicle (motor test, calibrations).
    Armed = 11,
    /// Not with the transmitter's switch at ARM (motor test, ESC calibration).
    RcSwitchAtArm = 12,
    /// Offboard needs a setpoint stream (faster than 2 Hz, the last within COM_OF_LOSS_T).
    NoSetpointStream = 13,
}

impl RefusalReason {
    pub const ALL: [RefusalReason; 13] = [
        RefusalReason::Other,
        RefusalReason::BadParameter,
        RefusalReason::PrearmFailed,
        RefusalReason::Disarmed,
        RefusalReason::InFlight,
        RefusalReason::NotFlying,
        RefusalReason::MissionRunning,
        RefusalReason::NoMission,
        RefusalReason::FirstItemNotTakeoff,
        RefusalReason::UnsupportedMode,
        RefusalReason::Armed,
        RefusalReason::RcSwitchAtArm,
        RefusalReason::NoSetpointStream,
    ];

    /// The value of COMMAND_ACK.result_param2.
    pub const fn code(self) -> i32 {
        self as i32
    }

    /// The reason behind a result_param2; `None` for 0 (no reason given) and unknown codes.
    pub fn from_code(code: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.code() == code)
    }
}

/// Namespace byte of our event ids (PX4's ids carry the component's namespace in the top 8
/// bits and the event in the low 24; 0 is MAVLink's common set, 1 PX4's).
pub const EVENT_NAMESPACE: u32 = 0x51;

/// What happened, in EVENT.id (`EVENT_NAMESPACE << 24 | event`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum EventId {
    Armed = 1,
    Disarmed = 2,
    /// Disarmed by a ground timer; argument 0: 0 = COM_DISARM_PRFLT, 1 = COM_DISARM_LAND.
    AutoDisarmed = 3,
    /// The motors were cut in flight or armed; argument 0: a [`KillCause`].
    MotorsCut = 4,
    TookOff = 5,
    Landed = 6,
    MissionFinished = 7,
    /// Failsafe: the ground station went quiet in flight; the vehicle is landing.
    FailsafeGcsLost = 8,
    /// Failsafe: non-finite values in a control stage; the vehicle is landing.
    FailsafeNonFinite = 9,
    /// The ground station is heard again; the ground-station failsafe is over.
    GcsRegained = 10,
    /// The control loop stalled; arguments 0..4: the stall, ms (u32 little-endian).
    LoopStalled = 11,
    /// Failsafe: the sticks in use (receiver or MANUAL_CONTROL) went quiet in a manual mode.
    FailsafePilotLost = 12,
    /// The pilot moved the sticks in an automatic mode and took over (COM_RC_OVERRIDE).
    StickOverride = 13,
}

impl EventId {
    pub const ALL: [EventId; 13] = [
        EventId::Armed,
        EventId::Disarmed,
        EventId::AutoDisarmed,
        EventId::MotorsCut,
        EventId::TookOff,
        EventId::Landed,
        EventId::MissionFinished,
        EventId::FailsafeGcsLost,
        EventId::FailsafeNonFinite,
        EventId::GcsRegained,
        EventId::LoopStalled,
        EventId::FailsafePilotLost,
        EventId::StickOverride,
    ];

    /// The value of EVENT.id.
    pub const fn id(self) -> u32 {
        EVENT_NAMESPACE << 24 | self as u32
    }

    /// The event behind an EVENT.id; `None` for other namespaces and unknown events.
    pub fn from_id(id: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.id() == id)
    }

    /// A failsafe that lands the vehicle.
    pub fn is_failsafe(self) -> bool {
        matches!(
            self,
            EventId::FailsafeGcsLost | EventId::FailsafeNonFinite | EventId::FailsafePilotLost
        )
    }
}

/// Why the motors were cut, in argument 0 of [`EventId::MotorsCut`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum KillCause {
    RcSwitch = 1,
    RcLost = 2,
    ImuLost = 3,
    LidarLost = 4,
    Commanded = 5,
    Watchdog = 6,
    NonFinite = 7,
    /// A manual mode's sticks went quiet with NAV_RCL_ACT = terminate.
    ManualControlLost = 8,
    /// A geofence breach with GF_ACTION = terminate.
    Geofence = 9,
}

impl KillCause {
    pub const ALL: [KillCause; 9] = [
        KillCause::RcSwitch,
        KillCause::RcLost,
        KillCause::ImuLost,
        KillCause::LidarLost,
        KillCause::Commanded,
        KillCause::Watchdog,
        KillCause::NonFinite,
        KillCause::ManualControlLost,
        KillCause::Geofence,
    ];

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == code)
    }
}

/// The sending side of the events interface: numbers the events.
#[derive(Clone, Debug, Default)]
pub struct EventWriter {
    sequence: u16,
}

impl EventWriter {
    /// EVENT for `event` at `time_boot_ms`, broadcast; `args` fill the argument bytes (at
    /// most 40). The log level follows PX4's `events::Log`, whose numbers are
    /// MAV_SEVERITY's: external in the low nibble, internal in the high.
    pub fn event(
        &mut self,
        event: EventId,
        severity: MavSeverity,
        time_boot_ms: u32,
        args: &[u8],
    ) -> MavMessage {
        let mut arguments = [0u8; 40];
        let n = args.len().min(40);
        arguments[..n].copy_from_slice(&args[..n]);
        let level = severity as u8;
        let msg = MavMessage::EVENT(EVENT_DATA {
            id: event.id(),
            event_time_boot_ms: time_boot_ms,
            sequence: self.sequence,
            destination_component: 0,
            destination_system: 0,
            log_levels: level << 4 | level,
            arguments,
        });
        self.sequence = self.sequence.wrapping_add(1);
        msg
    }

    /// The sequence number the next event will carry.
    pub fn next_sequence(&self) -> u16 {
        self.sequence
    }

    /// The answer to REQUEST_EVENT (a receiver saw a gap in the sequence): no event is kept
    /// for resending (the STATUSTEXT carried the words already), so every request gets
    /// RESPONSE_EVENT_ERROR UNAVAILABLE, as PX4 answers for events it no longer holds.
    pub fn answer(&self, req: &REQUEST_EVENT_DATA, to: (u8, u8)) -> MavMessage {
        MavMessage::RESPONSE_EVENT_ERROR(RESPONSE_EVENT_ERROR_DATA {
            sequence: req.first_sequence,
            sequence_oldest_available: self.sequence,
            target_system: to.0,
            target_component: to.1,
            reason: MavEventErrorReason::MAV_EVENT_ERROR_REASON_UNAVAILABLE,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusal_codes_are_pinned() {
        let codes: Vec<i32> = RefusalReason::ALL.iter().map(|r| r.code()).collect();
        assert_eq!(codes, (1..=13).collect::<Vec<_>>());
        assert_eq!(RefusalReason::PrearmFailed.code(), 3);
        assert_eq!(RefusalReason::UnsupportedMode.code(), 10);
        assert_eq!(RefusalReason::Armed.code(), 11);
        assert_eq!(RefusalReason::RcSwitchAtArm.code(), 12);
        assert_eq!(RefusalReason::NoSetpointStream.code(), 13);
        for r in RefusalReason::ALL {
            assert_eq!(RefusalReason::from_code(r.code()), Some(r));
        }
        assert_eq!(RefusalReason::from_code(0), None);
        assert_eq!(RefusalReason::from_code(14), None);
    }

    #[test]
    fn event_ids_are_pinned() {
        assert_eq!(EventId::Armed.id(), 0x5100_0001);
        assert_eq!(EventId::MotorsCut.id(), 0x5100_0004);
        assert_eq!(EventId::FailsafeGcsLost.id(), 0x5100_0008);
        assert_eq!(EventId::GcsRegained.id(), 0x5100_000a);
        assert_eq!(EventId::LoopStalled.id(), 0x5100_000b);
        assert_eq!(EventId::StickOverride.id(), 0x5100_000d);
        for (i, e) in EventId::ALL.iter().enumerate() {
            assert_eq!(e.id() & 0xff_ffff, i as u32 + 1);
            assert_eq!(EventId::from_id(e.id()), Some(*e));
        }
        // PX4's namespace (1) and the common set (0) are not ours.
        assert_eq!(EventId::from_id(0x0100_0001), None);
        assert_eq!(EventId::from_id(1), None);
        let causes: Vec<u8> = KillCause::ALL.iter().map(|k| *k as u8).collect();
        assert_eq!(causes, (1..=9).collect::<Vec<_>>());
    }

    #[test]
    fn events_carry_sequence_level_and_arguments() {
        let mut w = EventWriter::default();
        let a = w.event(EventId::Armed, MavSeverity::MAV_SEVERITY_INFO, 1500, &[]);
        let b = w.event(
            EventId::LoopStalled,
            MavSeverity::MAV_SEVERITY_CRITICAL,
            2000,
            &250u32.to_le_bytes(),
        );
        let (MavMessage::EVENT(a), MavMessage::EVENT(b)) = (a, b) else {
            panic!()
        };
        assert_eq!((a.sequence, b.sequence), (0, 1));
        assert_eq!(a.log_levels, 0x66, "INFO is PX4's Log::Info (6)");
        assert_eq!(b.log_levels, 0x22, "CRITICAL is Log::Critical (2)");
        assert_eq!(
            (b.event_time_boot_ms, &b.arguments[..4]),
            (2000, &[250, 0, 0, 0][..])
        );
        assert_eq!(w.next_sequence(), 2);
        let req = REQUEST_EVENT_DATA {
            first_sequence: 0,
            last_sequence: 1,
            ..REQUEST_EVENT_DATA::DEFAULT
        };
        let MavMessage::RESPONSE_EVENT_ERROR(r) = w.answer(&req, (255, 190)) else {
            panic!()
        };
        assert_eq!(
            (r.sequence, r.sequence_oldest_available, r.target_system),
            (0, 2, 255)
        );
    }
}
