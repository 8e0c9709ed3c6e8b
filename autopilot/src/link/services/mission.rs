//! The mission microservice: upload (MISSION_COUNT, then MISSION_REQUEST_INT for each
//! item, resent on a timeout), download, clear, and the MISSION_ACK errors for items the
//! vehicle cannot fly, for the three lists: the mission, the geofence and the rally
//! points (what the last two become is `fence.rs`).

use super::{header_target_ok, Services};
use crate::flight::{Command, FlightCore};
use crate::link::raw::ItemProblem;
use crate::mission::{Mission, MAX_ITEMS};
use link_protocol::{self as protocol, ItemRefusal};
use mavlink::dialects::common::*;
use mavlink::MessageData;

/// Mission protocol timing (MAVLink mission service), the same table the clients use: a
/// request unanswered this long is sent again, at most this many times.
pub use link_protocol::timing::{MISSION_RETRIES, MISSION_TIMEOUT_US};

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

#[derive(Clone, Debug)]
struct Upload {
    mission_type: MavMissionType,
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    partner: (u8, u8),
    last_request_wall_us: u64,
    retries: u32,
}

#[derive(Debug, Default)]
pub(super) struct State {
    upload: Option<Upload>,
    /// The last accepted upload as received, with the mission made from it: a download
    /// returns these items (frames, commands, params, x/y/z) while that mission is loaded.
    uploaded: Option<(Mission, Vec<MISSION_ITEM_INT_DATA>)>,
    /// How the last upload ended: (sender, its last item's seq, the MISSION_ACK result,
    /// the list).
    last_ack: Option<((u8, u8), u16, MavMissionResult, MavMissionType)>,
}

fn mission_ack(result: MavMissionResult, to: (u8, u8), mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: to.0,
        target_component: to.1,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}

fn request_item(seq: u16, to: (u8, u8), mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: to.0,
        target_component: to.1,
        mission_type,
    })
}

/// The list's name at the start of a STATUSTEXT.
pub(super) fn list_title(t: MavMissionType) -> &'static str {
    match t {
        MavMissionType::MAV_MISSION_TYPE_FENCE => "Geofence",
        MavMissionType::MAV_MISSION_TYPE_RALLY => "Rally points",
        _ => "Mission",
    }
}

impl Services {
    pub(super) fn handle_mission(
        &mut self,
        core: &mut FlightCore,
        msg: &MavMessage,
        from: (u8, u8),
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        match msg {
            MavMessage::MISSION_COUNT(c) if header_target_ok(c.target_system) => {
                self.mission_count(core, c, from, wall_us, out);
                true
            }
            MavMessage::MISSION_ITEM_INT(item) if header_target_ok(item.target_system) => {
                self.mission_item(core, item, from, now_us, wall_us, out);
                true
            }
            // The float item is deprecated: ask for the INT form of the same item.
            MavMessage::MISSION_ITEM(item)
                if header_target_ok(item.target_system) && self.mission.upload.is_some() =>
            {
                out.push(request_item(item.seq, from, item.mission_type));
                true
            }
            MavMessage::MISSION_REQUEST_LIST(r) if header_target_ok(r.target_system) => {
                let count = if r.mission_type == MISSION {
                    core.mission().map_or(0, |m| m.len() as u16)
                } else {
                    self.fence_list(r.mission_type).len() as u16
                };
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count,
                    target_system: from.0,
                    target_component: from.1,
                    mission_type: r.mission_type,
                    opaque_id: 0,
                }));
                true
            }
            MavMessage::MISSION_REQUEST_INT(r) if header_target_ok(r.target_system) => {
                self.send_item(core, r.seq, r.mission_type, from, out);
                true
            }
            MavMessage::MISSION_REQUEST(r) if header_target_ok(r.target_system) => {
                self.send_item(core, r.seq, r.mission_type, from, out);
                true
            }
            // Answered with MISSION_CURRENT (the mission protocol's reply), or a STATUSTEXT.
            MavMessage::MISSION_SET_CURRENT(c) if header_target_ok(c.target_system) => {
                match core.command(Command::SetMissionCurrent(c.seq.into()), now_us) {
                    Ok(()) => {
                        out.extend(self.stream_message(core, MISSION_CURRENT_DATA::ID, now_us))
                    }
                    Err(r) => {
                        self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &r.to_string(), out)
                    }
                }
                true
            }
            MavMessage::MISSION_CLEAR_ALL(c) if header_target_ok(c.target_system) => {
                if c.mission_type != MISSION {
                    self.clear_fence_lists(core, c.mission_type, now_us);
                }
                let result = if c.mission_type != MISSION
                    && c.mission_type != MavMissionType::MAV_MISSION_TYPE_ALL
                {
                    MavMissionResult::MAV_MISSION_ACCEPTED
                } else {
                    match core.command(Command::ClearMission, now_us) {
                        Ok(()) => {
                            self.mission.uploaded = None;
                            MavMissionResult::MAV_MISSION_ACCEPTED
                        }
                        Err(r) => {
                            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &r.to_string(), out);
                            MavMissionResult::MAV_MISSION_DENIED
                        }
                    }
                };
                out.push(mission_ack(result, from, c.mission_type));
                true
            }
            _ => false,
        }
    }

    /// An item the dialect could not parse cancels the upload it belongs to.
    pub(super) fn mission_item_unparsed(
        &mut self,
        seq: u16,
        problem: ItemProblem,
        from: (u8, u8),
        out: &mut Vec<MavMessage>,
    ) {
        let Some(up) = self.mission.upload.as_ref() else {
            return;
        };
        if seq != up.items.len() as u16 {
            return;
        }
        let mission_type = up.mission_type;
        self.mission.upload = None;
        let (result, why) = match problem {
            ItemProblem::Frame(f) => (
                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                format!("unknown frame {f}"),
            ),
            ItemProblem::Command(c) => (
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                format!("unknown command {c}"),
            ),
            ItemProblem::Other => (
                MavMissionResult::MAV_MISSION_INVALID,
                "unknown mission type".to_string(),
            ),
        };
        self.statustext(
            MavSeverity::MAV_SEVERITY_ERROR,
            &format!("{} refused: item {seq}: {why}", list_title(mission_type)),
            out,
        );
        out.push(mission_ack(result, from, mission_type));
    }

    /// Resends an unanswered item request; cancels the upload after the last retry.
    pub(super) fn poll_mission(&mut self, wall_us: u64, out: &mut Vec<MavMessage>) {
        let mut cancelled = None;
        if let Some(up) = self.mission.upload.as_mut() {
            if wall_us.saturating_sub(up.last_request_wall_us) >= MISSION_TIMEOUT_US {
                if up.retries >= MISSION_RETRIES {
                    cancelled = Some((up.partner, up.mission_type));
                } else {
                    up.retries += 1;
                    up.last_request_wall_us = wall_us;
                    out.push(request_item(
                        up.items.len() as u16,
                        up.partner,
                        up.mission_type,
                    ));
                }
            }
        }
        if let Some((partner, mission_type)) = cancelled {
            self.mission.upload = None;
            let title = list_title(mission_type);
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("{title} upload timed out; the old one stays"),
                out,
            );
            out.push(mission_ack(
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                partner,
                mission_type,
            ));
        }
    }

    fn send_item(
        &mut self,
        core: &FlightCore,
        seq: u16,
        mission_type: MavMissionType,
        to: (u8, u8),
        out: &mut Vec<MavMessage>,
    ) {
        let converted;
        let items = match (core.mission(), &self.mission.uploaded) {
            _ if mission_type != MISSION => self.fence_list(mission_type),
            (Some(m), Some((up, items))) if m == up => items.as_slice(),
            (m, _) => {
                // Loaded some other way (TOML through sim-bridge, a take-off command).
                converted = m.map(protocol::mission_to_items).unwrap_or_default();
                converted.as_slice()
            }
        };
        match items.get(seq as usize) {
            Some(item) if mission_type != MavMissionType::MAV_MISSION_TYPE_ALL => {
                let mut item = item.clone();
                item.target_system = to.0;
                item.target_component = to.1;
                item.mission_type = mission_type;
                item.current = (mission_type == MISSION
                    && seq as usize == core.telemetry().mission_current)
                    as u8;
                out.push(MavMessage::MISSION_ITEM_INT(item));
            }
            _ => out.push(mission_ack(
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                to,
                mission_type,
            )),
        }
    }

    fn mission_count(
        &mut self,
        core: &mut FlightCore,
        c: &MISSION_COUNT_DATA,
        from: (u8, u8),
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let fence_list = c.mission_type != MISSION;
        if fence_list && (c.count == 0 || c.mission_type == MavMissionType::MAV_MISSION_TYPE_ALL) {
            // An empty geofence or rally list clears it; ALL is no list to upload.
            let result = if c.count == 0 {
                self.clear_fence_lists(core, c.mission_type, 0);
                MavMissionResult::MAV_MISSION_ACCEPTED
            } else {
                MavMissionResult::MAV_MISSION_UNSUPPORTED
            };
            out.push(mission_ack(result, from, c.mission_type));
            return;
        }
        if c.count == 0 {
            let result = match core.command(Command::ClearMission, 0) {
                Ok(()) => {
                    self.mission.uploaded = None;
                    MavMissionResult::MAV_MISSION_ACCEPTED
                }
                Err(_) => MavMissionResult::MAV_MISSION_DENIED,
            };
            out.push(mission_ack(result, from, c.mission_type));
            return;
        }
        let max = match c.mission_type {
            MavMissionType::MAV_MISSION_TYPE_FENCE => protocol::mission::fence::MAX_FENCE_ITEMS,
            MavMissionType::MAV_MISSION_TYPE_RALLY => protocol::mission::fence::MAX_RALLY_POINTS,
            _ => MAX_ITEMS,
        };
        if c.count as usize > max {
            self.statustext(
                MavSeverity::MAV_SEVERITY_ERROR,
                &format!(
                    "{} refused: {} items, at most {max} fit",
                    list_title(c.mission_type),
                    c.count
                ),
                out,
            );
            out.push(mission_ack(
                MavMissionResult::MAV_MISSION_NO_SPACE,
                from,
                c.mission_type,
            ));
            return;
        }
        self.mission.last_ack = None;
        self.mission.upload = Some(Upload {
            mission_type: c.mission_type,
            count: c.count,
            items: Vec::with_capacity(c.count as usize),
            partner: from,
            last_request_wall_us: wall_us,
            retries: 0,
        });
        out.push(request_item(0, from, c.mission_type));
    }

    fn mission_item(
        &mut self,
        core: &mut FlightCore,
        item: &MISSION_ITEM_INT_DATA,
        from: (u8, u8),
        now_us: u64,
        wall_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        let Some(up) = self.mission.upload.as_mut() else {
            // The last item again after the upload ended: its MISSION_ACK was lost, so the
            // sender is still waiting for it. Answer it again (the mission protocol's rule).
            if let Some((partner, seq, result, mission_type)) = self.mission.last_ack {
                if partner == from && seq == item.seq && mission_type == item.mission_type {
                    out.push(mission_ack(result, from, mission_type));
                }
            }
            return;
        };
        let expected = up.items.len() as u16;
        if item.seq != expected || item.mission_type != up.mission_type {
            // Out of order, or of another list: drop it and ask again for the one we need.
            up.last_request_wall_us = wall_us;
            out.push(request_item(expected, up.partner, up.mission_type));
            return;
        }
        up.items.push(item.clone());
        up.last_request_wall_us = wall_us;
        up.retries = 0;
        if up.items.len() < up.count as usize {
            out.push(request_item(
                up.items.len() as u16,
                up.partner,
                up.mission_type,
            ));
            return;
        }
        let up = self.mission.upload.take().expect("checked above");
        if up.mission_type != MISSION {
            let result = self.store_fence_list(core, up.mission_type, up.items, now_us, out);
            self.mission.last_ack = Some((from, item.seq, result, up.mission_type));
            out.push(mission_ack(result, from, up.mission_type));
            return;
        }
        let result = match protocol::items_to_mission(&up.items, self.home.as_ref()) {
            Ok(mission) => {
                let result = self.store_mission(core, mission.clone(), now_us, out);
                if result == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.mission.uploaded = Some((mission, up.items));
                }
                result
            }
            Err(ItemRefusal { seq, result, why }) => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("Mission refused: item {seq}: {why}"),
                    out,
                );
                result
            }
        };
        self.mission.last_ack = Some((from, item.seq, result, MISSION));
        out.push(mission_ack(result, from, MISSION));
    }

    fn store_mission(
        &mut self,
        core: &mut FlightCore,
        mission: Mission,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavMissionResult {
        match core.command(Command::SetMission(mission), now_us) {
            Ok(()) => MavMissionResult::MAV_MISSION_ACCEPTED,
            Err(r) => {
                self.statustext(MavSeverity::MAV_SEVERITY_ERROR, &r.to_string(), out);
                MavMissionResult::MAV_MISSION_DENIED
            }
        }
    }
}

#[cfg(test)]
mod tests {

    use super::*;
    use crate::link::services::{test_support, Services};
    use crate::mission::MissionItem;
    use link_protocol::GeoOrigin;
    use test_support::gcs;

    fn download(s: &mut Services, core: &mut FlightCore) -> Vec<MISSION_ITEM_INT_DATA> {
        test_support::download(s, core, MavMissionType::MAV_MISSION_TYPE_MISSION)
    }

    const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;

    /// A land item in place.
    fn land(seq: u16) -> MISSION_ITEM_INT_DATA {
        item(
            seq,
            MavCmd::MAV_CMD_NAV_LAND,
            MavFrame::MAV_FRAME_MISSION,
            0,
            0,
            0.0,
        )
    }

    fn item(
        seq: u16,
        command: MavCmd,
        frame: MavFrame,
        x: i32,
        y: i32,
        z: f32,
    ) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            seq,
            command,
            frame,
            x,
            y,
            z,
            target_system: 1,
            target_component: 1,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..MISSION_ITEM_INT_DATA::DEFAULT
        }
    }

    fn upload(
        s: &mut Services,
        core: &mut FlightCore,
        items: &[MISSION_ITEM_INT_DATA],
    ) -> MavMissionResult {
        test_support::upload(s, core, MavMissionType::MAV_MISSION_TYPE_MISSION, items).0
    }

    #[test]
    fn the_last_item_sent_again_after_a_lost_ack_is_acked_again() {
        let mut core = crate::link::services::test_support::core();
        let mut s = crate::link::services::test_support::services_at(HOME);
        let items = [
            item(
                0,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                0,
                0,
                1.0,
            ),
            item(
                1,
                MavCmd::MAV_CMD_NAV_LAND,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                0,
                0,
                0.0,
            ),
        ];
        assert_eq!(
            upload(&mut s, &mut core, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        let again = |s: &mut Services, core: &mut FlightCore, seq: usize| {
            let mut out = vec![];
            let m = MavMessage::MISSION_ITEM_INT(items[seq].clone());
            s.handle(core, &gcs(), &m, 0, 0, &mut out);
            out
        };
        // The ACK went missing: the sender resends the last item and gets the same ACK.
        let out = again(&mut s, &mut core, 1);
        assert!(matches!(
            out.as_slice(),
            [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED
        ));
        // An earlier item is no resend of the last: nothing.
        assert!(again(&mut s, &mut core, 0).is_empty());
    }

    #[test]
    fn uploaded_items_download_as_received() {
        let mut core = crate::link::services::test_support::core();
        let mut s = crate::link::services::test_support::services_at(HOME);
        let rel = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
        let (lat, lon) = ((HOME.lat_deg * 1e7) as i32, (HOME.lon_deg * 1e7) as i32);
        let mut wp = item(
            1,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            rel,
            lat + 99,
            lon - 50,
            1.5,
        );
        wp.param4 = f32::NAN;
        wp.param2 = 0.25;
        let mut loiter = item(2, MavCmd::MAV_CMD_NAV_LOITER_TIME, rel, lat + 99, lon, 1.2);
        loiter.param1 = 3.0;
        let items = vec![
            item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, rel, 0, 0, 1.0),
            wp,
            loiter,
            land(3),
        ];
        assert_eq!(
            upload(&mut s, &mut core, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        test_support::same(&download(&mut s, &mut core), &items);
        // The loiter flies to its point: 99e-7° of latitude north, 1.2 m up.
        let MissionItem::Hold { at: Some(at), .. } = core.mission().unwrap().items()[2] else {
            panic!()
        };
        let ne = at.ne_m.unwrap();
        assert!((ne.x - 1.1008).abs() < 1e-3 && ne.y.abs() < 1e-9, "{ne}");
        assert!((at.down_m + 1.2).abs() < 1e-6);

        // A refused upload keeps the mission, and its items as received.
        let mut bad = items.clone();
        bad[1].command = MavCmd::MAV_CMD_DO_SET_SERVO;
        assert_eq!(
            upload(&mut s, &mut core, &bad),
            MavMissionResult::MAV_MISSION_UNSUPPORTED
        );
        assert_eq!(download(&mut s, &mut core)[1].frame, rel);

        // A refusal by the mission's checks says which check, in the STATUSTEXT.
        let mut far = items.clone();
        far[1].x = lat + 200_000; // 2.2 km north
        let mut out = vec![];
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 4,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        });
        s.handle(&mut core, &gcs(), &count, 0, 0, &mut out);
        for it in &far {
            let msg = MavMessage::MISSION_ITEM_INT(it.clone());
            s.handle(&mut core, &gcs(), &msg, 0, 0, &mut out);
        }
        let text: String = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => {
                    Some(String::from_utf8_lossy(&t.text.to_vec()).into_owned())
                }
                _ => None,
            })
            .collect();
        assert!(
            text.contains("item 1: waypoint must be finite and within 1000 m"),
            "{text}"
        );
        assert_eq!(download(&mut s, &mut core)[1].x, items[1].x);
    }

    #[test]
    fn mission_set_current_sets_the_item_a_start_begins_at() {
        let mut core = crate::link::services::test_support::core();
        let mut s = Services::new();
        let local = MavFrame::MAV_FRAME_LOCAL_NED;
        let items = [
            item(0, MavCmd::MAV_CMD_NAV_TAKEOFF, local, 0, 0, -1.0),
            item(1, MavCmd::MAV_CMD_NAV_WAYPOINT, local, 10_000, 0, -1.0),
            land(2),
        ];
        assert_eq!(
            upload(&mut s, &mut core, &items),
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        let set = |seq| {
            MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
            })
        };
        let mut out = vec![];
        s.handle(&mut core, &gcs(), &set(1), 0, 0, &mut out);
        let current: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::MISSION_CURRENT(c) => Some((c.seq, c.mission_state)),
                _ => None,
            })
            .collect();
        assert_eq!(current, [(1, MissionState::MISSION_STATE_NOT_STARTED)]);
        assert_eq!(core.mission_progress().current, 1);
        let mut out = vec![];
        s.handle(&mut core, &gcs(), &set(5), 0, 0, &mut out);
        let text = crate::link::services::test_support::joined_text(&out);
        assert_eq!(text, "Set current denied: item 5 is past the last (2)");
        assert_eq!(core.mission_progress().current, 1);
    }
}
