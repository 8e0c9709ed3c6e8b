//! The mission protocol, client side: upload (MISSION_COUNT → MISSION_REQUEST_INT(seq) →
//! MISSION_ITEM_INT … → MISSION_ACK), download (MISSION_REQUEST_LIST → MISSION_COUNT →
//! MISSION_REQUEST_INT … → MISSION_ACK from us) and clear (MISSION_CLEAR_ALL → MISSION_ACK).

use super::{for_us, Incoming, Service, ServiceError, Target};
use crate::timing::{MISSION_RETRIES, MISSION_TIMEOUT_US};
use mavlink::dialects::common::*;

const MISSION: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

fn ack(target: Target, result: MavMissionResult, mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: target.system,
        target_component: target.component,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}

fn request(target: Target, seq: u16, mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: target.system,
        target_component: target.component,
        mission_type,
    })
}

/// The list a transfer moves, in messages: "mission", "geofence", "rally points".
fn list_name(t: MavMissionType) -> &'static str {
    match t {
        MavMissionType::MAV_MISSION_TYPE_FENCE => "geofence",
        MavMissionType::MAV_MISSION_TYPE_RALLY => "rally",
        _ => "mission",
    }
}

/// Timeout bookkeeping shared by the three machines.
#[derive(Clone, Debug)]
struct Retry {
    deadline_us: u64,
    retries: u32,
}

impl Retry {
    fn new() -> Self {
        Retry {
            deadline_us: 0,
            retries: 0,
        }
    }

    fn answered(&mut self, now_us: u64) {
        self.deadline_us = now_us + MISSION_TIMEOUT_US;
        self.retries = 0;
    }

    /// `Some(true)` to resend, `Some(false)` when out of retries, `None` while waiting.
    fn expired(&mut self, now_us: u64) -> Option<bool> {
        if now_us < self.deadline_us {
            return None;
        }
        if self.retries >= MISSION_RETRIES {
            return Some(false);
        }
        self.retries += 1;
        self.deadline_us = now_us + MISSION_TIMEOUT_US;
        Some(true)
    }
}

#[derive(Clone, Debug)]
pub struct MissionUpload {
    target: Target,
    mission_type: MavMissionType,
    items: Vec<MISSION_ITEM_INT_DATA>,
    retry: Retry,
    last_requested: Option<u16>,
    reason: Option<String>,
}

impl MissionUpload {
    /// Items as `crate::mission_to_items` makes them.
    pub fn new(target: Target, mut items: Vec<MISSION_ITEM_INT_DATA>) -> Self {
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16;
            it.target_system = target.system;
            it.target_component = target.component;
            it.mission_type = MISSION;
        }
        MissionUpload {
            target,
            mission_type: MISSION,
            items,
            retry: Retry::new(),
            last_requested: None,
            reason: None,
        }
    }

    /// The same transfer for the geofence or the rally points (the items' types too).
    pub fn of_type(mut self, mission_type: MavMissionType) -> Self {
        self.mission_type = mission_type;
        for it in &mut self.items {
            it.mission_type = mission_type;
        }
        self
    }

    pub fn count(&self) -> u16 {
        self.items.len() as u16
    }

    /// Items the vehicle has asked for so far.
    pub fn sent(&self) -> u16 {
        self.last_requested.map_or(0, |s| s + 1)
    }

    fn count_msg(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type: self.mission_type,
            opaque_id: 0,
        })
    }

    fn resend(&self, out: &mut Vec<MavMessage>) {
        match self.last_requested {
            None => out.push(self.count_msg()),
            // The vehicle drops a repeated item and asks again for the one it needs.
            Some(seq) => out.push(MavMessage::MISSION_ITEM_INT(
                self.items[seq as usize].clone(),
            )),
        }
    }
}

impl Service for MissionUpload {
    /// The number of items stored by the vehicle.
    type Output = Result<u16, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.retry.answered(now_us);
        out.push(self.count_msg());
    }

    fn handle(&mut self, rx: Incoming<'_>, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        if !self.target.sent(header) {
            return None;
        }
        #[allow(deprecated)]
        let seq = match msg {
            MavMessage::MISSION_REQUEST_INT(r)
                if for_us(r.target_system) && r.mission_type == self.mission_type =>
            {
                r.seq
            }
            MavMessage::MISSION_REQUEST(r)
                if for_us(r.target_system) && r.mission_type == self.mission_type =>
            {
                r.seq
            }
            MavMessage::MISSION_ACK(a)
                if for_us(a.target_system) && a.mission_type == self.mission_type =>
            {
                if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                    let complete =
                        self.items.is_empty() || self.last_requested == Some(self.count() - 1);
                    // An early ACCEPTED is a stale answer to something else.
                    return complete.then_some(Ok(self.count()));
                }
                return Some(Err(ServiceError::MissionRefused {
                    result: a.mavtype,
                    seq: self.last_requested,
                    reason: self.reason.take(),
                }));
            }
            _ => return None,
        };
        let Some(item) = self.items.get(seq as usize) else {
            out.push(ack(
                self.target,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                self.mission_type,
            ));
            return Some(Err(ServiceError::Protocol(format!(
                "the vehicle asked for item {seq} of {}",
                self.count()
            ))));
        };
        out.push(MavMessage::MISSION_ITEM_INT(item.clone()));
        self.last_requested = Some(seq);
        self.retry.answered(now_us);
        None
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        match self.retry.expired(now_us)? {
            true => {
                self.resend(out);
                None
            }
            false => {
                let list = list_name(self.mission_type);
                let what = match self.last_requested {
                    None => format!("{list} upload (MISSION_COUNT)"),
                    Some(s) => format!("{list} upload after item {s}"),
                };
                ServiceError::timed_out(what, MISSION_RETRIES + 1, &mut self.reason)
            }
        }
    }

    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        Some(&mut self.reason)
    }
}

#[derive(Clone, Debug)]
pub struct MissionDownload {
    target: Target,
    mission_type: MavMissionType,
    count: Option<u16>,
    items: Vec<MISSION_ITEM_INT_DATA>,
    retry: Retry,
    reason: Option<String>,
}

impl MissionDownload {
    pub fn new(target: Target) -> Self {
        MissionDownload {
            target,
            mission_type: MISSION,
            count: None,
            items: Vec::new(),
            retry: Retry::new(),
            reason: None,
        }
    }

    /// The same transfer for the geofence or the rally points.
    pub fn of_type(mut self, mission_type: MavMissionType) -> Self {
        self.mission_type = mission_type;
        self
    }

    /// The list it fetches.
    pub fn mission_type(&self) -> MavMissionType {
        self.mission_type
    }

    /// (received, total) once the count is known.
    pub fn progress(&self) -> Option<(u16, u16)> {
        self.count.map(|c| (self.items.len() as u16, c))
    }

    fn list_msg(&self) -> MavMessage {
        MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type: self.mission_type,
        })
    }

    fn next(
        &mut self,
        now_us: u64,
        out: &mut Vec<MavMessage>,
    ) -> Option<<Self as Service>::Output> {
        self.retry.answered(now_us);
        if self.items.len() as u16 == self.count.unwrap_or(0) {
            out.push(ack(
                self.target,
                MavMissionResult::MAV_MISSION_ACCEPTED,
                self.mission_type,
            ));
            return Some(Ok(std::mem::take(&mut self.items)));
        }
        out.push(request(
            self.target,
            self.items.len() as u16,
            self.mission_type,
        ));
        None
    }
}

impl Service for MissionDownload {
    type Output = Result<Vec<MISSION_ITEM_INT_DATA>, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.retry.answered(now_us);
        out.push(self.list_msg());
    }

    fn handle(&mut self, rx: Incoming<'_>, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        if !self.target.sent(header) {
            return None;
        }
        match msg {
            MavMessage::MISSION_COUNT(c)
                if for_us(c.target_system)
                    && c.mission_type == self.mission_type
                    && self.count.is_none() =>
            {
                self.count = Some(c.count);
                self.next(now_us, out)
            }
            MavMessage::MISSION_ITEM_INT(it)
                if for_us(it.target_system)
                    && it.mission_type == self.mission_type
                    && self.count.is_some() =>
            {
                if it.seq as usize != self.items.len() {
                    // Out of order: drop it and ask again for the one we need.
                    out.push(request(
                        self.target,
                        self.items.len() as u16,
                        self.mission_type,
                    ));
                    return None;
                }
                self.items.push(it.clone());
                self.next(now_us, out)
            }
            MavMessage::MISSION_ACK(a)
                if for_us(a.target_system) && a.mission_type == self.mission_type =>
            {
                if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                    return None;
                }
                let seq = self.count.map(|_| self.items.len() as u16);
                Some(Err(ServiceError::MissionRefused {
                    result: a.mavtype,
                    seq,
                    reason: self.reason.take(),
                }))
            }
            _ => None,
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        match self.retry.expired(now_us)? {
            true => {
                match self.count {
                    None => out.push(self.list_msg()),
                    Some(_) => out.push(request(
                        self.target,
                        self.items.len() as u16,
                        self.mission_type,
                    )),
                }
                None
            }
            false => {
                let list = list_name(self.mission_type);
                let what = match self.count {
                    None => format!("{list} download (MISSION_COUNT)"),
                    Some(_) => format!("{list} download at item {}", self.items.len()),
                };
                ServiceError::timed_out(what, MISSION_RETRIES + 1, &mut self.reason)
            }
        }
    }

    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        Some(&mut self.reason)
    }
}

#[derive(Clone, Debug)]
pub struct MissionClear {
    target: Target,
    retry: Retry,
    reason: Option<String>,
}

impl MissionClear {
    pub fn new(target: Target) -> Self {
        MissionClear {
            target,
            retry: Retry::new(),
            reason: None,
        }
    }

    fn msg(&self) -> MavMessage {
        MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
            mission_type: MISSION,
        })
    }
}

impl Service for MissionClear {
    type Output = Result<(), ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.retry.answered(now_us);
        out.push(self.msg());
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg) = (rx.header, rx.msg);
        match msg {
            MavMessage::MISSION_ACK(a)
                if self.target.sent(header)
                    && for_us(a.target_system)
                    && a.mission_type == MISSION =>
            {
                Some(match a.mavtype {
                    MavMissionResult::MAV_MISSION_ACCEPTED => Ok(()),
                    r => Err(ServiceError::MissionRefused {
                        result: r,
                        seq: None,
                        reason: self.reason.take(),
                    }),
                })
            }
            _ => None,
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        match self.retry.expired(now_us)? {
            true => {
                out.push(self.msg());
                None
            }
            false => {
                ServiceError::timed_out("mission clear", MISSION_RETRIES + 1, &mut self.reason)
            }
        }
    }

    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        Some(&mut self.reason)
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;
    use crate::mission::file::parse;
    use crate::mission_to_items;

    fn seed_items() -> Vec<MISSION_ITEM_INT_DATA> {
        let m = parse(include_str!("../../../missions/seed-hover.toml"), "seed").unwrap();
        mission_to_items(&m)
    }

    fn req(seq: u16) -> MavMessage {
        request(
            Target {
                system: 255,
                component: 190,
            },
            seq,
            MISSION,
        )
    }

    fn vehicle_ack(result: MavMissionResult) -> MavMessage {
        ack(
            Target {
                system: 255,
                component: 190,
            },
            result,
            MISSION,
        )
    }

    fn item_seq(out: &[MavMessage]) -> u16 {
        match out {
            [MavMessage::MISSION_ITEM_INT(i)] => i.seq,
            other => panic!("expected one item, got {other:?}"),
        }
    }

    #[test]
    fn upload_answers_requests_and_finishes_on_ack() {
        let mut up = MissionUpload::new(VEHICLE, seed_items());
        let mut out = Vec::new();
        up.start(0, &mut out);
        assert!(
            matches!(&out[..], [MavMessage::MISSION_COUNT(c)] if c.count == 3 && c.target_system == 1)
        );
        for seq in 0..3 {
            let (out, done) = feed(&mut up, req(seq), 100 + seq as u64);
            assert!(done.is_none());
            assert_eq!(item_seq(&out), seq);
        }
        let (_, done) = feed(
            &mut up,
            vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED),
            200,
        );
        assert_eq!(done, Some(Ok(3)));
    }

    #[test]
    fn upload_error_names_the_item_last_requested_and_the_reason() {
        let mut up = MissionUpload::new(VEHICLE, seed_items());
        up.start(0, &mut Vec::new());
        feed(&mut up, req(0), 1);
        feed(&mut up, req(1), 2);
        up.status_text(
            MavSeverity::MAV_SEVERITY_ERROR,
            "Mission refused: item 1: loiter time must be 0 s or more",
        );
        let (_, done) = feed(
            &mut up,
            vehicle_ack(MavMissionResult::MAV_MISSION_INVALID_PARAM1),
            3,
        );
        let err = done.unwrap().unwrap_err();
        assert_eq!(
            err.to_string(),
            "mission refused at item 1: INVALID_PARAM1 (vehicle: Mission refused: item 1: loiter time must be 0 s or more)"
        );
    }

    #[test]
    fn upload_resends_count_then_item_and_gives_up_after_five_retries() {
        let mut up = MissionUpload::new(VEHICLE, seed_items());
        up.start(0, &mut Vec::new());
        let (out, _) = poll_at(&mut up, MISSION_TIMEOUT_US);
        assert!(matches!(&out[..], [MavMessage::MISSION_COUNT(_)]));
        feed(&mut up, req(0), 2_000_000);
        let (out, _) = poll_at(&mut up, 2_000_000 + MISSION_TIMEOUT_US);
        assert_eq!(item_seq(&out), 0, "the last requested item is sent again");
        let mut t = 2_000_000 + MISSION_TIMEOUT_US;
        for _ in 1..MISSION_RETRIES {
            t += MISSION_TIMEOUT_US;
            assert!(poll_at(&mut up, t).1.is_none());
        }
        let (_, done) = poll_at(&mut up, t + MISSION_TIMEOUT_US);
        assert!(
            matches!(done, Some(Err(ServiceError::Timeout { .. }))),
            "{done:?}"
        );
    }

    #[test]
    fn early_accept_is_not_completion() {
        let mut up = MissionUpload::new(VEHICLE, seed_items());
        up.start(0, &mut Vec::new());
        assert!(feed(
            &mut up,
            vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED),
            1
        )
        .1
        .is_none());
    }

    #[test]
    fn download_requests_each_item_rerequests_out_of_order_and_acks() {
        let items = seed_items();
        let mut dl = MissionDownload::new(VEHICLE);
        let mut out = Vec::new();
        dl.start(0, &mut out);
        assert!(matches!(&out[..], [MavMessage::MISSION_REQUEST_LIST(_)]));
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 3,
            target_system: 255,
            ..MISSION_COUNT_DATA::DEFAULT
        });
        let (out, _) = feed(&mut dl, count, 1);
        assert!(matches!(&out[..], [MavMessage::MISSION_REQUEST_INT(r)] if r.seq == 0));
        let item = |i: usize| {
            let mut it = items[i].clone();
            it.target_system = 255;
            MavMessage::MISSION_ITEM_INT(it)
        };
        feed(&mut dl, item(0), 2);
        let (out, done) = feed(&mut dl, item(2), 3);
        assert!(done.is_none());
        assert!(
            matches!(&out[..], [MavMessage::MISSION_REQUEST_INT(r)] if r.seq == 1),
            "{out:?}"
        );
        assert_eq!(dl.progress(), Some((1, 3)));
        feed(&mut dl, item(1), 4);
        let (out, done) = feed(&mut dl, item(2), 5);
        assert!(
            matches!(&out[..], [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)
        );
        let got = done.unwrap().unwrap();
        assert_eq!(got.len(), 3);
        assert_eq!(got[2].command, MavCmd::MAV_CMD_NAV_LAND);
    }

    #[test]
    fn empty_download_and_clear() {
        let mut dl = MissionDownload::new(VEHICLE);
        dl.start(0, &mut Vec::new());
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 0,
            ..MISSION_COUNT_DATA::DEFAULT
        });
        let (out, done) = feed(&mut dl, count, 1);
        assert_eq!(done, Some(Ok(vec![])));
        assert!(matches!(&out[..], [MavMessage::MISSION_ACK(_)]));

        let mut clear = MissionClear::new(VEHICLE);
        clear.start(0, &mut Vec::new());
        let (out, _) = poll_at(&mut clear, MISSION_TIMEOUT_US);
        assert!(matches!(&out[..], [MavMessage::MISSION_CLEAR_ALL(_)]));
        clear.status_text(
            MavSeverity::MAV_SEVERITY_WARNING,
            "Mission clear denied: mission running",
        );
        let (_, done) = feed(
            &mut clear,
            vehicle_ack(MavMissionResult::MAV_MISSION_DENIED),
            2_000_000,
        );
        assert!(done
            .unwrap()
            .unwrap_err()
            .to_string()
            .contains("mission running"));
    }
}
