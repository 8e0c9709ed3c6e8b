//! The figures of a flown mission, computed from the telemetry as it arrives: the largest
//! altitude error while holding, the touchdown speed and the duration. Pure: fed the
//! vehicle state after each message, with the time.

use crate::vehicle::VehicleState;
use link_protocol::mission::{Mission, MissionItem};
use mavlink::dialects::common::{MavLandedState, MavMessage};
use std::collections::VecDeque;

/// Below this height above the take-off point the vehicle counts as touching down, m.
const CONTACT_HEIGHT_M: f64 = 0.02;
/// The touchdown speed is the fastest descent over this long before contact, µs.
const TOUCHDOWN_WINDOW_US: u64 = 500_000;
/// Samples kept for the touchdown speed, µs.
const RECENT_US: u64 = 5_000_000;
/// Above this height the vehicle is flying even before the land detector says so, m.
const AIRBORNE_HEIGHT_M: f64 = 0.05;

/// The altitude a hold keeps: the take-off's (above the take-off point) or the waypoint's.
#[derive(Clone, Copy, Debug, PartialEq)]
enum HoldRef {
    AboveGround(f64),
    Absolute(f64),
}

fn height_ref(up_m: f64, from_home: bool) -> HoldRef {
    if from_home {
        HoldRef::AboveGround(up_m)
    } else {
        HoldRef::Absolute(up_m)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct FlightFigures {
    /// Largest |altitude − hold altitude| during hold (LOITER_TIME) items, m.
    pub max_hold_alt_error_m: Option<f64>,
    /// Fastest descent in the last 0.5 s before touchdown, m/s.
    pub touchdown_speed_m_s: Option<f64>,
    pub duration_s: f64,
    /// Highest altitude above the take-off point, m.
    pub max_height_m: f64,
}

#[derive(Clone, Debug)]
pub struct FlightRecorder {
    hold_refs: Vec<Option<HoldRef>>,
    start_us: u64,
    end_us: Option<u64>,
    ground_alt_m: Option<f64>,
    airborne: bool,
    touched_down: bool,
    max_height_m: f64,
    max_hold_err_m: Option<f64>,
    recent: VecDeque<(u64, f64, f64)>,
    touchdown_speed_m_s: Option<f64>,
}

impl FlightRecorder {
    pub fn new(mission: &Mission, start_us: u64) -> Self {
        let items = mission.items();
        let hold_refs = (0..items.len())
            .map(|i| {
                let at = match items[i] {
                    MissionItem::Hold { at, .. } => at,
                    _ => return None,
                };
                // A located hold keeps its own height; one in place, the last item's.
                if let Some(a) = at {
                    return Some(height_ref(-a.down_m, a.z_from_home));
                }
                items[..i].iter().rev().find_map(|it| match *it {
                    MissionItem::Takeoff { alt_m } => Some(HoldRef::AboveGround(alt_m)),
                    MissionItem::Waypoint {
                        ned_m, z_from_home, ..
                    } => Some(height_ref(-ned_m.z, z_from_home)),
                    _ => None,
                })
            })
            .collect();
        FlightRecorder {
            hold_refs,
            start_us,
            end_us: None,
            ground_alt_m: None,
            airborne: false,
            touched_down: false,
            max_height_m: 0.0,
            max_hold_err_m: None,
            recent: VecDeque::new(),
            touchdown_speed_m_s: None,
        }
    }

    /// The altitude of the take-off point, m, when known before the recorder starts (else
    /// the first sample is taken, which may already be climbing).
    pub fn with_ground(mut self, alt_m: Option<f64>) -> Self {
        self.ground_alt_m = alt_m;
        self
    }

    /// Call after `VehicleState::handle` with the same message.
    pub fn observe(&mut self, v: &VehicleState, msg: &MavMessage, now_us: u64) {
        use MavLandedState::*;
        match msg {
            MavMessage::LOCAL_POSITION_NED(p) => {
                let alt = -p.z as f64;
                let ground = *self.ground_alt_m.get_or_insert(alt);
                let height = alt - ground;
                self.max_height_m = self.max_height_m.max(height);
                if height > AIRBORNE_HEIGHT_M {
                    self.airborne = true;
                }
                self.recent.push_back((now_us, height, p.vz as f64));
                while self
                    .recent
                    .front()
                    .is_some_and(|(t, _, _)| now_us.saturating_sub(*t) > RECENT_US)
                {
                    self.recent.pop_front();
                }
                let current = v.mission_current.as_ref().map(|m| m.seq as usize);
                if let (true, Some(Some(r))) = (
                    self.airborne && !self.touched_down,
                    current.map(|c| self.hold_refs.get(c).copied().flatten()),
                ) {
                    let target = match r {
                        HoldRef::AboveGround(a) => ground + a,
                        HoldRef::Absolute(a) => a,
                    };
                    let err = (alt - target).abs();
                    self.max_hold_err_m = Some(self.max_hold_err_m.map_or(err, |m| m.max(err)));
                }
            }
            MavMessage::EXTENDED_SYS_STATE(e) => match e.landed_state {
                MAV_LANDED_STATE_TAKEOFF | MAV_LANDED_STATE_IN_AIR | MAV_LANDED_STATE_LANDING => {
                    self.airborne = true
                }
                MAV_LANDED_STATE_ON_GROUND if self.airborne && !self.touched_down => {
                    self.touched_down = true;
                    self.touchdown_speed_m_s = self.touchdown_speed();
                }
                _ => {}
            },
            _ => {}
        }
        if self.touched_down && self.end_us.is_none() && v.armed() == Some(false) {
            self.end_us = Some(now_us);
        }
    }

    fn touchdown_speed(&self) -> Option<f64> {
        let contact = self
            .recent
            .iter()
            .rposition(|(_, h, _)| *h > CONTACT_HEIGHT_M)?;
        let t_contact = self.recent[contact].0;
        self.recent
            .iter()
            .take(contact + 1)
            .filter(|(t, _, _)| t_contact - t <= TOUCHDOWN_WINDOW_US)
            .map(|(_, _, vz)| *vz)
            .reduce(f64::max)
    }

    pub fn airborne(&self) -> bool {
        self.airborne
    }

    /// Landed (EXTENDED_SYS_STATE ON_GROUND) and disarmed after having flown.
    pub fn finished(&self) -> bool {
        self.end_us.is_some()
    }

    pub fn figures(&self, now_us: u64) -> FlightFigures {
        FlightFigures {
            max_hold_alt_error_m: self.max_hold_err_m,
            touchdown_speed_m_s: self.touchdown_speed_m_s,
            duration_s: self.end_us.unwrap_or(now_us).saturating_sub(self.start_us) as f64 * 1e-6,
            max_height_m: self.max_height_m,
        }
    }
}

/// `[#####.....]` of `done` out of `total`.
pub fn progress_bar(done: usize, total: usize, width: usize) -> String {
    let filled = (done * width).checked_div(total).unwrap_or(0).min(width);
    format!("[{}{}]", "#".repeat(filled), ".".repeat(width - filled))
}

#[cfg(test)]
mod tests {
    use super::*;
    use link_protocol::px4;
    use mavlink::dialects::common::*;
    use mavlink::MavHeader;

    struct Sim {
        v: VehicleState,
        rec: FlightRecorder,
        seq: u8,
    }

    impl Sim {
        /// A recorder of the seed hover mission, nothing heard yet.
        fn seed_hover() -> Self {
            let mission = link_protocol::mission::file::parse(
                include_str!("../../missions/seed-hover.toml"),
                "seed",
            )
            .unwrap();
            Sim {
                v: VehicleState::new(),
                rec: FlightRecorder::new(&mission, 0),
                seq: 0,
            }
        }

        fn feed(&mut self, msg: MavMessage, t: u64) {
            self.seq = self.seq.wrapping_add(1);
            let h = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: self.seq,
            };
            self.v.handle(&h, &msg, t);
            self.rec.observe(&self.v, &msg, t);
        }
    }

    fn hb(armed: bool) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_MISSION),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            ..HEARTBEAT_DATA::DEFAULT
        })
    }

    fn pos(alt: f64, vz: f64) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            z: -alt as f32,
            vz: vz as f32,
            ..LOCAL_POSITION_NED_DATA::DEFAULT
        })
    }

    fn current(seq: u16) -> MavMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq,
            total: 3,
            ..MISSION_CURRENT_DATA::DEFAULT
        })
    }

    fn landed(s: MavLandedState) -> MavMessage {
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: s,
            ..EXTENDED_SYS_STATE_DATA::DEFAULT
        })
    }

    #[test]
    fn seed_flight_figures() {
        let mut s = Sim::seed_hover();
        s.feed(hb(true), 0);
        s.feed(pos(0.01, 0.0), 10_000);
        s.feed(current(0), 20_000);
        assert!(!s.rec.airborne());
        // Climb to 0.4 m, then hold with ±1.5 cm of error; the take-off's errors do not count.
        let mut t = 100_000;
        for i in 0..=40 {
            s.feed(pos(0.01 + i as f64 * 0.01, -0.5), t);
            t += 100_000;
        }
        s.feed(landed(MavLandedState::MAV_LANDED_STATE_IN_AIR), t);
        s.feed(current(1), t);
        for e in [0.015, -0.01, 0.005] {
            t += 100_000;
            s.feed(pos(0.41 + e, 0.0), t);
        }
        s.feed(current(2), t);
        // Descend at 0.2 m/s, then slow to 0.1 m/s in the last 2 cm.
        let mut alt = 0.41;
        while alt > 0.03 {
            t += 100_000;
            alt -= 0.02;
            s.feed(pos(alt, 0.2), t);
        }
        t += 100_000;
        s.feed(pos(0.01, 0.1), t);
        s.feed(
            landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND),
            t + 500_000,
        );
        assert!(!s.rec.finished(), "still armed");
        s.feed(hb(false), t + 1_500_000);
        assert!(s.rec.finished());
        let f = s.rec.figures(t + 9_000_000);
        assert!(
            (f.max_hold_alt_error_m.unwrap() - 0.015).abs() < 1e-6,
            "{f:?}"
        );
        assert!((f.touchdown_speed_m_s.unwrap() - 0.2).abs() < 1e-6, "{f:?}");
        assert!((f.duration_s - (t + 1_500_000) as f64 * 1e-6).abs() < 1e-9);
        assert!((f.max_height_m - 0.415).abs() < 1e-6);
    }

    #[test]
    fn disarmed_on_the_ground_before_flying_is_not_finished() {
        let mut s = Sim::seed_hover();
        s.feed(hb(false), 0);
        s.feed(landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND), 1);
        s.feed(pos(0.0, 0.0), 2);
        assert!(!s.rec.finished());
        assert_eq!(progress_bar(1, 3, 6), "[##....]");
        assert_eq!(progress_bar(0, 0, 4), "[....]");
    }
}
