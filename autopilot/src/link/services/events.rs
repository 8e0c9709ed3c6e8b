//! The events interface, vehicle side: flight events go out as EVENT (see
//! [`Services::announce`]); a receiver that saw a gap asks with REQUEST_EVENT and is told
//! the events are no longer held.

use super::{header_target_ok, Services};
use mavlink::dialects::common::MavMessage;

impl Services {
    pub(super) fn handle_events(
        &mut self,
        msg: &MavMessage,
        from: (u8, u8),
        out: &mut Vec<MavMessage>,
    ) -> bool {
        match msg {
            MavMessage::REQUEST_EVENT(r) if header_target_ok(r.target_system) => {
                out.push(self.events.answer(r, from));
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavSeverity, REQUEST_EVENT_DATA};
    use mavlink::MavHeader;

    #[test]
    fn a_request_for_a_missed_event_is_answered_unavailable() {
        let mut core = crate::link::services::test_support::core();
        let mut s = Services::new();
        let mut out = Vec::new();
        s.announce(
            MavSeverity::MAV_SEVERITY_INFO,
            "Armed",
            link_protocol::EventId::Armed,
            &[],
            0,
            &mut out,
        );
        out.clear();
        let gcs = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let req = MavMessage::REQUEST_EVENT(REQUEST_EVENT_DATA {
            first_sequence: 0,
            last_sequence: 0,
            target_system: 1,
            target_component: 1,
        });
        s.handle(&mut core, &gcs, &req, 0, 0, &mut out);
        let [MavMessage::RESPONSE_EVENT_ERROR(r)] = &out[..] else {
            panic!("{out:?}")
        };
        assert_eq!((r.sequence, r.sequence_oldest_available), (0, 1));
        assert_eq!((r.target_system, r.target_component), (255, 190));
        // Addressed to another vehicle: not ours to answer.
        out.clear();
        let other = MavMessage::REQUEST_EVENT(REQUEST_EVENT_DATA {
            target_system: 9,
            ..REQUEST_EVENT_DATA::DEFAULT
        });
        s.handle(&mut core, &gcs, &other, 0, 0, &mut out);
        assert!(out.is_empty());
    }
}
