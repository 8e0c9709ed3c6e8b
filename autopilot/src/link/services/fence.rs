//! The geofence and rally lists of the mission protocol (mission_type FENCE and RALLY):
//! an upload replaces a list whole once every item reads (else the old list stays and the
//! refusal names the item), a download returns the items as received, and the glue
//! persists them (`lists_text`, `restore_lists`). Also the fence events' STATUSTEXT.

use super::mission::list_title;
use super::Services;
use crate::flight::{Command, Event, FailsafeAction, FlightCore};
use crate::safety::geofence::{FenceAction, Geofence};
use link_protocol::mission::fence;
use mavlink::dialects::common::*;

#[derive(Debug, Default)]
pub(super) struct State {
    fence: Vec<MISSION_ITEM_INT_DATA>,
    rally: Vec<MISSION_ITEM_INT_DATA>,
    /// Lists read from the vehicle's file, waiting for home to place them.
    restored: Option<(Vec<MISSION_ITEM_INT_DATA>, Vec<MISSION_ITEM_INT_DATA>)>,
}

impl Services {
    /// The stored items of a list (empty for the mission's type: mission.rs has those).
    pub(super) fn fence_list(&self, t: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        match t {
            MavMissionType::MAV_MISSION_TYPE_FENCE => &self.fence.fence,
            MavMissionType::MAV_MISSION_TYPE_RALLY => &self.fence.rally,
            _ => &[],
        }
    }

    /// Clears the geofence, the rally points, or both (ALL).
    pub(super) fn clear_fence_lists(
        &mut self,
        core: &mut FlightCore,
        t: MavMissionType,
        now_us: u64,
    ) {
        let all = t == MavMissionType::MAV_MISSION_TYPE_ALL;
        if all || t == MavMissionType::MAV_MISSION_TYPE_FENCE {
            self.fence.fence.clear();
            let _ = core.command(Command::SetFence(Geofence::default()), now_us);
        }
        if all || t == MavMissionType::MAV_MISSION_TYPE_RALLY {
            self.fence.rally.clear();
            let _ = core.command(Command::SetRally(Vec::new()), now_us);
        }
        self.effects.fence_changed = true;
    }

    /// A whole uploaded list: stored when every item reads, else refused by item and reason.
    pub(super) fn store_fence_list(
        &mut self,
        core: &mut FlightCore,
        t: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> MavMissionResult {
        match self.apply_list(core, t, &items, now_us) {
            Ok(()) => {
                match t {
                    MavMissionType::MAV_MISSION_TYPE_FENCE => self.fence.fence = items,
                    _ => self.fence.rally = items,
                }
                self.effects.fence_changed = true;
                MavMissionResult::MAV_MISSION_ACCEPTED
            }
            Err(r) => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("{} refused: item {}: {}", list_title(t), r.seq, r.why),
                    out,
                );
                r.result
            }
        }
    }

    fn apply_list(
        &mut self,
        core: &mut FlightCore,
        t: MavMissionType,
        items: &[MISSION_ITEM_INT_DATA],
        now_us: u64,
    ) -> Result<(), link_protocol::ItemRefusal> {
        let home = self.home.as_ref();
        let cmd = match t {
            MavMissionType::MAV_MISSION_TYPE_FENCE => {
                Command::SetFence(Geofence::new(fence::fence_from_items(items, home)?))
            }
            _ => Command::SetRally(fence::rally_from_items(items, home)?),
        };
        core.command(cmd, now_us)
            .map_err(|r| link_protocol::ItemRefusal {
                seq: 0,
                result: MavMissionResult::MAV_MISSION_DENIED,
                why: r.text.into(),
            })
    }

    /// The stored lists, for the vehicle's file.
    pub fn lists_text(&self) -> String {
        fence::lists_to_json(&self.fence.fence, &self.fence.rally)
    }

    /// Lists read from the vehicle's file: placed once home is known. A file that does not
    /// read is named in the error and nothing is restored.
    pub fn restore_lists(&mut self, text: &str) -> Result<(), String> {
        self.fence.restored = Some(fence::lists_from_json(text)?);
        Ok(())
    }

    /// Places restored lists once home is known; a list that no longer reads is dropped
    /// with a STATUSTEXT naming the item.
    pub(super) fn poll_restored_lists(
        &mut self,
        core: &mut FlightCore,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) {
        if self.home.is_none() {
            return;
        }
        let Some((fence_items, rally_items)) = self.fence.restored.take() else {
            return;
        };
        for (t, items) in [
            (MavMissionType::MAV_MISSION_TYPE_FENCE, fence_items),
            (MavMissionType::MAV_MISSION_TYPE_RALLY, rally_items),
        ] {
            if !items.is_empty() {
                self.store_fence_list(core, t, items, now_us, out);
            }
        }
        // Restoring is no change to persist.
        self.effects.fence_changed = false;
    }
}

/// STATUSTEXT for the geofence events; `None` for the others.
pub fn event_text(e: &Event) -> Option<(MavSeverity, String)> {
    use MavSeverity::*;
    Some(match *e {
        Event::FenceBreach {
            breach,
            action,
            did,
        } => {
            let what = if breach.predicted {
                format!("predicted breach of {}", breach.boundary)
            } else {
                format!("outside {}", breach.boundary)
            };
            let doing = match (action, did) {
                (FenceAction::Warn, _) => "warning only",
                (_, FailsafeAction::Hold) => "holding",
                (_, d) => d.as_str(),
            };
            (MAV_SEVERITY_CRITICAL, format!("Geofence: {what}, {doing}"))
        }
        Event::FenceUnchecked => (
            MAV_SEVERITY_WARNING,
            "Geofence: no position estimate, only the height limit is checked".to_string(),
        ),
        Event::ReturnToRally(i) => (
            MAV_SEVERITY_INFO,
            format!("Return: to rally point {}, nearer than home", i + 1),
        ),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::{download, gcs, joined_text, same, upload};
    use link_protocol::GeoOrigin;
    use nalgebra::Vector3;

    const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;
    const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
    const RALLY: MavMissionType = MavMissionType::MAV_MISSION_TYPE_RALLY;

    fn geo_item(
        seq: u16,
        command: MavCmd,
        t: MavMissionType,
        p1: f32,
        n: f64,
        e: f64,
    ) -> MISSION_ITEM_INT_DATA {
        let (lat, lon, _) = HOME.to_global(&Vector3::new(n, e, 0.0));
        MISSION_ITEM_INT_DATA {
            seq,
            command,
            param1: p1,
            param2: f32::NAN,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x: (lat * 1e7).round() as i32,
            y: (lon * 1e7).round() as i32,
            z: 1.5,
            target_system: 1,
            target_component: 1,
            mission_type: t,
            autocontinue: 1, // as QGC sends every item
            ..MISSION_ITEM_INT_DATA::DEFAULT
        }
    }

    #[test]
    fn a_fence_and_rally_points_upload_download_exactly_replace_whole_and_persist() {
        let mut core = crate::link::services::test_support::core();
        let mut s = crate::link::services::test_support::services_at(HOME);
        let circle = geo_item(
            0,
            MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            FENCE,
            5.0,
            0.0,
            0.0,
        );
        let (r, _) = upload(&mut s, &mut core, FENCE, std::slice::from_ref(&circle));
        assert_eq!(r, MavMissionResult::MAV_MISSION_ACCEPTED);
        same(
            &download(&mut s, &mut core, FENCE),
            std::slice::from_ref(&circle),
        );
        assert_eq!(core.fence().plan().areas.len(), 1);
        assert!(s.take_effects().fence_changed);
        // The mission is another list: still empty.
        assert!(download(&mut s, &mut core, MavMissionType::MAV_MISSION_TYPE_MISSION).is_empty());

        // A bad polygon is refused at its item, with the reason; the circle stays.
        let v = MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION;
        let bad = [
            geo_item(0, v, FENCE, 3.0, 0.0, 0.0),
            geo_item(1, v, FENCE, 3.0, 1.0, 0.0),
            geo_item(
                2,
                MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                FENCE,
                3.0,
                0.0,
                1.0,
            ),
        ];
        let (r, out) = upload(&mut s, &mut core, FENCE, &bad);
        assert_eq!(r, MavMissionResult::MAV_MISSION_INVALID);
        assert_eq!(
            joined_text(&out),
            "Geofence refused: item 2: polygon of 3 vertices starting at item 0 ends early"
        );
        same(
            &download(&mut s, &mut core, FENCE),
            std::slice::from_ref(&circle),
        );
        assert!(!s.take_effects().fence_changed);

        let rally = [
            geo_item(0, MavCmd::MAV_CMD_NAV_RALLY_POINT, RALLY, 0.0, 3.0, 4.0),
            geo_item(1, MavCmd::MAV_CMD_NAV_RALLY_POINT, RALLY, 0.0, -3.0, 4.0),
        ];
        assert_eq!(
            upload(&mut s, &mut core, RALLY, &rally).0,
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        same(&download(&mut s, &mut core, RALLY), &rally);
        assert_eq!(core.rally().len(), 2);

        // Across a restart: the file's lists come back once home is known.
        let text = s.lists_text();
        let mut core2 = crate::link::services::test_support::core();
        let mut s2 = Services::new();
        s2.restore_lists(&text).unwrap();
        let mut out = vec![];
        s2.poll(&mut core2, 0, 0, &mut out);
        assert!(
            core2.fence().plan().areas.is_empty(),
            "placed before home is known"
        );
        s2.set_home(HOME);
        s2.poll(&mut core2, 0, 0, &mut out);
        same(
            &download(&mut s2, &mut core2, FENCE),
            std::slice::from_ref(&circle),
        );
        same(&download(&mut s2, &mut core2, RALLY), &rally);
        assert_eq!(core2.fence(), core.fence());
        assert!(!s2.take_effects().fence_changed);

        // An empty upload, or MISSION_CLEAR_ALL of the type, clears the list.
        assert_eq!(
            upload(&mut s, &mut core, FENCE, &[]).0,
            MavMissionResult::MAV_MISSION_ACCEPTED
        );
        assert!(core.fence().plan().areas.is_empty());
        let clear = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: RALLY,
        });
        s.handle(&mut core, &gcs(), &clear, 0, 0, &mut out);
        assert!(core.rally().is_empty() && download(&mut s, &mut core, RALLY).is_empty());
    }

    #[test]
    fn breach_texts_name_the_fence_and_the_action() {
        use crate::safety::geofence::{Boundary, Breach};
        use link_protocol::mission::fence::AreaKind;
        let e = |predicted, action, did| {
            event_text(&Event::FenceBreach {
                breach: Breach {
                    boundary: Boundary::Area {
                        kind: AreaKind::Inclusion,
                        circle: true,
                        number: 1,
                    },
                    predicted,
                },
                action,
                did,
            })
            .unwrap()
            .1
        };
        assert_eq!(
            e(false, FenceAction::Hold, FailsafeAction::Hold),
            "Geofence: outside inclusion circle 1, holding"
        );
        assert_eq!(
            e(true, FenceAction::Hold, FailsafeAction::Land),
            "Geofence: predicted breach of inclusion circle 1, landing"
        );
        assert_eq!(
            e(false, FenceAction::Warn, FailsafeAction::None),
            "Geofence: outside inclusion circle 1, warning only"
        );
    }
}
