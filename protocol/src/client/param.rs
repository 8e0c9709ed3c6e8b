//! The parameter protocol, client side: download the whole table (PARAM_REQUEST_LIST, then
//! PARAM_REQUEST_READ for the indices missing once the stream stops), read one by name, and
//! set one (PARAM_SET, confirmed by the PARAM_VALUE the vehicle answers with). Values use
//! PX4's bytewise encoding (`crate::{encode_param, decode_param}`).

use super::{is_reason, Incoming, Service, ServiceError, Target};
use crate::timing::{
    PARAM_GAP_BATCH, PARAM_GAP_ROUNDS, PARAM_GAP_WAIT_US, PARAM_RETRIES, PARAM_TIMEOUT_US,
};
use crate::{decode_param, encode_param, param_id, param_name, param_type};
use mavlink::dialects::common::*;
use params::ParamKind;

/// One parameter as the vehicle reported it.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamValue {
    pub name: String,
    pub index: u16,
    pub count: u16,
    pub value: f64,
    pub param_type: MavParamType,
}

impl ParamValue {
    pub fn from_msg(v: &PARAM_VALUE_DATA) -> Self {
        ParamValue {
            name: param_name(&v.param_id),
            index: v.param_index,
            count: v.param_count,
            value: decode(v.param_type, v.param_value),
            param_type: v.param_type,
        }
    }
}

/// A PARAM_VALUE's value. A float comes back as the shortest decimal that is the same f32
/// (0.2, not 0.20000000298023224), so files and screens show what was typed.
pub fn decode(t: MavParamType, raw: f32) -> f64 {
    match t {
        MavParamType::MAV_PARAM_TYPE_REAL32 => raw.to_string().parse().unwrap_or(raw as f64),
        _ => decode_param(t, raw),
    }
}

/// The MAV_PARAM_TYPE to send a parameter with: the table's kind, REAL32 for unknown names.
pub fn type_of(name: &str) -> MavParamType {
    params::def(name).map_or(MavParamType::MAV_PARAM_TYPE_REAL32, |d| param_type(d.kind))
}

fn kind_of(t: MavParamType) -> ParamKind {
    match t {
        MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64 => {
            ParamKind::Real32
        }
        _ => ParamKind::Int32,
    }
}

/// Whether two values are the same once sent as `t` (a float travels as f32).
pub fn same_value(t: MavParamType, a: f64, b: f64) -> bool {
    encode_param(kind_of(t), a).to_bits() == encode_param(kind_of(t), b).to_bits()
}

#[derive(Clone, Debug)]
pub struct ParamDownload {
    target: Target,
    values: Vec<Option<ParamValue>>,
    count: Option<u16>,
    last_rx_us: u64,
    list_requests: u32,
    gap_rounds: u32,
    /// Indices missing when the last gap round was sent.
    missing_before_round: Option<usize>,
}

impl ParamDownload {
    pub fn new(target: Target) -> Self {
        ParamDownload {
            target,
            values: Vec::new(),
            count: None,
            last_rx_us: 0,
            list_requests: 0,
            gap_rounds: 0,
            missing_before_round: None,
        }
    }

    /// (received, total) once the count is known.
    pub fn progress(&self) -> Option<(usize, usize)> {
        self.count.map(|c| {
            (
                self.values.iter().filter(|v| v.is_some()).count(),
                c as usize,
            )
        })
    }

    fn missing(&self) -> Vec<u16> {
        self.values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_none())
            .map(|(i, _)| i as u16)
            .collect()
    }

    fn list(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.list_requests += 1;
        self.last_rx_us = now_us;
        out.push(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: self.target.system,
            target_component: self.target.component,
        }));
    }
}

impl Service for ParamDownload {
    /// Every parameter, in index order.
    type Output = Result<Vec<ParamValue>, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.list(now_us, out);
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg, now_us) = (rx.header, rx.msg, rx.now_us);
        let MavMessage::PARAM_VALUE(v) = msg else {
            return None;
        };
        if !self.target.sent(header) {
            return None;
        }
        let count = *self.count.get_or_insert(v.param_count);
        if self.values.len() != count as usize {
            self.values.resize(count as usize, None);
        }
        // Index 65535 answers a PARAM_SET of a parameter outside the list.
        if v.param_index < count {
            self.values[v.param_index as usize] = Some(ParamValue::from_msg(v));
            self.last_rx_us = now_us;
        }
        if self.values.iter().all(Option::is_some) {
            return Some(Ok(self.values.drain(..).flatten().collect()));
        }
        None
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let quiet = now_us.saturating_sub(self.last_rx_us);
        if self.count.is_none() {
            if quiet < PARAM_TIMEOUT_US {
                return None;
            }
            if self.list_requests > PARAM_RETRIES {
                return ServiceError::timed_out("parameter list", self.list_requests, &mut None);
            }
            self.list(now_us, out);
            return None;
        }
        if quiet < PARAM_GAP_WAIT_US {
            return None;
        }
        let missing = self.missing();
        // Count only rounds that brought nothing back: on a lossy link every round still
        // fills some gaps, and giving up then would throw away a download that is working.
        if self.missing_before_round.is_some_and(|m| missing.len() < m) {
            self.gap_rounds = 0;
        }
        self.missing_before_round = Some(missing.len());
        if self.gap_rounds >= PARAM_GAP_ROUNDS {
            let names: Vec<String> = missing.iter().take(8).map(|i| format!("#{i}")).collect();
            return ServiceError::timed_out(
                format!(
                    "parameter list ({} missing: {})",
                    missing.len(),
                    names.join(", ")
                ),
                self.gap_rounds + 1,
                &mut None,
            );
        }
        self.gap_rounds += 1;
        self.last_rx_us = now_us;
        for index in missing.into_iter().take(PARAM_GAP_BATCH) {
            out.push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: index as i16,
                target_system: self.target.system,
                target_component: self.target.component,
                param_id: param_id(""),
            }));
        }
        None
    }
}

/// PARAM_REQUEST_READ by name.
#[derive(Clone, Debug)]
pub struct ParamGet {
    target: Target,
    name: String,
    deadline_us: u64,
    attempts: u32,
    reason: Option<String>,
}

impl ParamGet {
    pub fn new(target: Target, name: &str) -> Self {
        ParamGet {
            target,
            name: name.to_string(),
            deadline_us: 0,
            attempts: 0,
            reason: None,
        }
    }

    fn send(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.attempts += 1;
        self.deadline_us = now_us + PARAM_TIMEOUT_US;
        out.push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.target.system,
            target_component: self.target.component,
            param_id: param_id(&self.name),
        }));
    }
}

impl Service for ParamGet {
    type Output = Result<ParamValue, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.send(now_us, out);
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg) = (rx.header, rx.msg);
        match msg {
            MavMessage::PARAM_VALUE(v)
                if self.target.sent(header) && param_name(&v.param_id) == self.name =>
            {
                Some(Ok(ParamValue::from_msg(v)))
            }
            _ => None,
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us < self.deadline_us {
            return None;
        }
        // The vehicle says so when it has no such parameter: no point asking again.
        if self.attempts <= PARAM_RETRIES && self.reason.is_none() {
            self.send(now_us, out);
            return None;
        }
        ServiceError::timed_out(
            format!("read {}", self.name),
            self.attempts,
            &mut self.reason,
        )
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        if is_reason(severity) && text.contains(&self.name) {
            self.reason = Some(text.to_string());
        }
    }
}

/// The vehicle's answer to a PARAM_SET.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSetReply {
    pub name: String,
    pub requested: f64,
    /// The value now in force (the PARAM_VALUE's).
    pub value: f64,
    pub accepted: bool,
    /// The STATUSTEXT that came with a refusal.
    pub reason: Option<String>,
}

impl ParamSetReply {
    pub fn summary(&self) -> String {
        if self.accepted {
            format!(
                "{} = {} (confirmed by the vehicle)",
                self.name,
                fmt_value(self.value)
            )
        } else {
            let why = self.reason.as_deref().unwrap_or("no reason given");
            format!(
                "{} = {} refused: {why}; the vehicle kept {}",
                self.name,
                fmt_value(self.requested),
                fmt_value(self.value)
            )
        }
    }
}

/// A value as people write it: integers without a fraction, floats to f32 precision.
pub fn fmt_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{}", v as f32)
    }
}

#[derive(Clone, Debug)]
pub struct ParamSetService {
    target: Target,
    name: String,
    value: f64,
    param_type: MavParamType,
    deadline_us: u64,
    attempts: u32,
    reason: Option<String>,
    /// A different value seen for the name: a refusal, or a stale value streamed before
    /// the set arrived, told apart by the STATUSTEXT or the timeout.
    kept: Option<f64>,
}

impl ParamSetService {
    pub fn new(target: Target, name: &str, value: f64, param_type: MavParamType) -> Self {
        ParamSetService {
            target,
            name: name.to_string(),
            value,
            param_type,
            deadline_us: 0,
            attempts: 0,
            reason: None,
            kept: None,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn value(&self) -> f64 {
        self.value
    }

    fn send(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.attempts += 1;
        self.deadline_us = now_us + PARAM_TIMEOUT_US;
        out.push(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: encode_param(kind_of(self.param_type), self.value),
            target_system: self.target.system,
            target_component: self.target.component,
            param_id: param_id(&self.name),
            param_type: self.param_type,
        }));
    }

    fn refused(&mut self, value: f64) -> Result<ParamSetReply, ServiceError> {
        Ok(ParamSetReply {
            name: self.name.clone(),
            requested: self.value,
            value,
            accepted: false,
            reason: self.reason.take(),
        })
    }
}

impl Service for ParamSetService {
    type Output = Result<ParamSetReply, ServiceError>;

    fn start(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        self.send(now_us, out);
    }

    fn handle(&mut self, rx: Incoming<'_>, _out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        let (header, msg) = (rx.header, rx.msg);
        let MavMessage::PARAM_VALUE(v) = msg else {
            return None;
        };
        if !self.target.sent(header) || param_name(&v.param_id) != self.name {
            return None;
        }
        let now = decode(v.param_type, v.param_value);
        if same_value(v.param_type, now, self.value) {
            return Some(Ok(ParamSetReply {
                name: self.name.clone(),
                requested: self.value,
                value: now,
                accepted: true,
                reason: None,
            }));
        }
        self.kept = Some(now);
        self.reason.is_some().then(|| self.refused(now))
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Self::Output> {
        if now_us < self.deadline_us {
            return None;
        }
        if let Some(kept) = self.kept {
            return Some(self.refused(kept));
        }
        if self.attempts <= PARAM_RETRIES {
            self.send(now_us, out);
            return None;
        }
        ServiceError::timed_out(
            format!("set {}", self.name),
            self.attempts,
            &mut self.reason,
        )
    }

    fn reason_slot(&mut self) -> Option<&mut Option<String>> {
        Some(&mut self.reason)
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;
    use params::TABLE;

    fn value_msg(index: usize, value: f64) -> MavMessage {
        let d = &TABLE[index];
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: encode_param(d.kind, value),
            param_count: TABLE.len() as u16,
            param_index: index as u16,
            param_id: param_id(d.name),
            param_type: param_type(d.kind),
        })
    }

    #[test]
    fn download_rerequests_gaps_after_the_stream_stops() {
        let mut dl = ParamDownload::new(VEHICLE);
        let mut out = Vec::new();
        dl.start(0, &mut out);
        assert!(matches!(&out[..], [MavMessage::PARAM_REQUEST_LIST(_)]));
        // The stream loses indices 3 and 7.
        for i in (0..TABLE.len()).filter(|i| *i != 3 && *i != 7) {
            assert!(
                feed(&mut dl, value_msg(i, TABLE[i].default), 1000 + i as u64)
                    .1
                    .is_none()
            );
        }
        assert_eq!(dl.progress(), Some((TABLE.len() - 2, TABLE.len())));
        assert!(
            poll_at(&mut dl, 1100 + PARAM_GAP_WAIT_US / 2).0.is_empty(),
            "the stream may still be running"
        );
        let (out, _) = poll_at(&mut dl, 2000 + PARAM_GAP_WAIT_US);
        let asked: Vec<i16> = out
            .iter()
            .map(|m| match m {
                MavMessage::PARAM_REQUEST_READ(r) => r.param_index,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(asked, vec![3, 7]);
        feed(&mut dl, value_msg(7, TABLE[7].default), 600_000);
        let done = feed(&mut dl, value_msg(3, TABLE[3].default), 600_001)
            .1
            .unwrap()
            .unwrap();
        assert_eq!(done.len(), TABLE.len());
        assert_eq!(done[3].name, TABLE[3].name);
        assert!(done.iter().enumerate().all(|(i, p)| p.index as usize == i));
    }

    #[test]
    fn download_gives_up_after_the_gap_rounds_and_resends_list_when_silent() {
        let mut dl = ParamDownload::new(VEHICLE);
        dl.start(0, &mut Vec::new());
        let (out, _) = poll_at(&mut dl, PARAM_TIMEOUT_US);
        assert!(
            matches!(&out[..], [MavMessage::PARAM_REQUEST_LIST(_)]),
            "silence: ask for the list again"
        );
        feed(&mut dl, value_msg(0, 1.0), PARAM_TIMEOUT_US + 1);
        let mut t = PARAM_TIMEOUT_US + 1;
        for _ in 0..PARAM_GAP_ROUNDS {
            t += PARAM_GAP_WAIT_US;
            let (out, done) = poll_at(&mut dl, t);
            assert!(done.is_none());
            assert_eq!(out.len(), PARAM_GAP_BATCH.min(TABLE.len() - 1));
        }
        let (_, done) = poll_at(&mut dl, t + PARAM_GAP_WAIT_US);
        assert!(done.unwrap().unwrap_err().to_string().contains("missing"));
    }

    #[test]
    fn floats_read_back_as_typed() {
        let v = ParamValue::from_msg(&PARAM_VALUE_DATA {
            param_value: 0.2,
            param_id: param_id("ATT_LQR_R"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            ..PARAM_VALUE_DATA::DEFAULT
        });
        assert_eq!(v.value, 0.2);
        assert_eq!(
            decode(MavParamType::MAV_PARAM_TYPE_INT32, f32::from_bits(7)),
            7.0
        );
    }

    #[test]
    fn ints_are_bytewise_and_set_is_confirmed_by_param_value() {
        let i = params::Param::COM_RC_REQ.index();
        let mut set = ParamSetService::new(VEHICLE, "COM_RC_REQ", 0.0, type_of("COM_RC_REQ"));
        let mut out = Vec::new();
        set.start(0, &mut out);
        let MavMessage::PARAM_SET(s) = &out[0] else {
            panic!()
        };
        assert_eq!(
            (s.param_value.to_bits(), s.param_type),
            (0, MavParamType::MAV_PARAM_TYPE_INT32)
        );
        let reply = feed(&mut set, value_msg(i, 0.0), 10).1.unwrap().unwrap();
        assert!(reply.accepted);
        assert_eq!(reply.summary(), "COM_RC_REQ = 0 (confirmed by the vehicle)");
    }

    #[test]
    fn refused_set_reports_reason_and_kept_value() {
        let i = params::Param::ATT_LQR_R.index();
        let mut set = ParamSetService::new(VEHICLE, "ATT_LQR_R", -5.0, type_of("ATT_LQR_R"));
        set.start(0, &mut Vec::new());
        set.status_text(
            MavSeverity::MAV_SEVERITY_ERROR,
            "Param set refused: ATT_LQR_R = -5 is out of range [0.0001, 1000]",
        );
        let reply = feed(&mut set, value_msg(i, 0.1), 10).1.unwrap().unwrap();
        assert!(!reply.accepted);
        assert_eq!(reply.value as f32, 0.1);
        assert_eq!(
            reply.summary(),
            "ATT_LQR_R = -5 refused: Param set refused: ATT_LQR_R = -5 is out of range [0.0001, 1000]; the vehicle kept 0.1"
        );
    }

    #[test]
    fn a_stale_value_waits_for_the_answer_then_counts_as_kept() {
        let i = params::Param::ATT_LQR_R.index();
        let mut set = ParamSetService::new(VEHICLE, "ATT_LQR_R", 0.2, type_of("ATT_LQR_R"));
        set.start(0, &mut Vec::new());
        assert!(
            feed(&mut set, value_msg(i, 0.1), 10).1.is_none(),
            "maybe streamed before the set arrived"
        );
        assert!(
            feed(&mut set, value_msg(i, 0.2), 20)
                .1
                .unwrap()
                .unwrap()
                .accepted
        );

        let mut set = ParamSetService::new(VEHICLE, "ATT_LQR_R", 0.2, type_of("ATT_LQR_R"));
        set.start(0, &mut Vec::new());
        feed(&mut set, value_msg(i, 0.1), 10);
        let reply = poll_at(&mut set, PARAM_TIMEOUT_US).1.unwrap().unwrap();
        assert!(!reply.accepted && reply.reason.is_none());
    }

    #[test]
    fn set_and_get_retry_then_time_out() {
        let mut set = ParamSetService::new(VEHICLE, "ATT_LQR_R", 0.2, type_of("ATT_LQR_R"));
        set.start(0, &mut Vec::new());
        let mut t = 0;
        for _ in 0..PARAM_RETRIES {
            t += PARAM_TIMEOUT_US;
            assert_eq!(poll_at(&mut set, t).0.len(), 1);
        }
        assert!(matches!(
            poll_at(&mut set, t + PARAM_TIMEOUT_US).1,
            Some(Err(ServiceError::Timeout { attempts, .. })) if attempts == PARAM_RETRIES + 1
        ));

        let mut get = ParamGet::new(VEHICLE, "NO_SUCH");
        get.start(0, &mut Vec::new());
        get.status_text(MavSeverity::MAV_SEVERITY_WARNING, "no parameter NO_SUCH");
        let err = poll_at(&mut get, PARAM_TIMEOUT_US).1.unwrap().unwrap_err();
        assert!(err.to_string().contains("no parameter NO_SUCH"), "{err}");
    }
}
