//! The parameter microservice: PARAM_REQUEST_LIST streams the whole table a few values
//! per poll, PARAM_REQUEST_READ answers one, and PARAM_SET answers with the value in force,
//! refused or not (the table in `params/` holds names, ranges and docs).
//!
//! An attitude LQR weight is checked over the whole flight envelope, a few hundred Riccati
//! solves (milliseconds; more than a control period on the Pi). With
//! [`Services::offload_param_checks`] that check leaves the control thread: the change
//! waits in a queue, the glue runs [`ParamCheck::run`] elsewhere, and the PARAM_VALUE
//! answers when [`Services::finish_param_check`] applies it.

use super::{header_target_ok, Services};
use crate::flight::{FlightCore, ParamCheck, SetParamError};
use link_protocol as protocol;
use mavlink::dialects::common::*;
use params::{Param, TABLE};
use std::collections::VecDeque;

/// PARAM_VALUEs sent per poll while streaming the whole table.
const PARAMS_PER_POLL: usize = 8;
/// Attitude-weight changes that may wait for their check; more are refused as busy.
const MAX_QUEUED_CHECKS: usize = 16;

#[derive(Debug, Default)]
pub(super) struct State {
    /// Next table index to stream after PARAM_REQUEST_LIST.
    cursor: Option<usize>,
    offload: bool,
    /// Changes waiting for their envelope check, oldest first, and whether one is out.
    queue: VecDeque<(Param, f64)>,
    checking: bool,
}

impl Services {
    pub(super) fn handle_param(
        &mut self,
        core: &mut FlightCore,
        msg: &MavMessage,
        out: &mut Vec<MavMessage>,
    ) -> bool {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(r) if header_target_ok(r.target_system) => {
                self.param.cursor = Some(0);
                true
            }
            MavMessage::PARAM_REQUEST_READ(r) if header_target_ok(r.target_system) => {
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < TABLE.len())
                } else {
                    params::index_of(&protocol::param_name(&r.param_id))
                };
                match index {
                    Some(i) => out.push(param_value(core, i)),
                    None => {
                        let name = protocol::param_name(&r.param_id);
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("no parameter {name}"),
                            out,
                        );
                    }
                }
                true
            }
            MavMessage::PARAM_SET(s) if header_target_ok(s.target_system) => {
                let name = protocol::param_name(&s.param_id);
                let Some(param) = params::Param::by_name(&name) else {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("Param set refused: no parameter {name}"),
                        out,
                    );
                    return true;
                };
                let kind = params::TABLE[param.index()].kind;
                if !protocol::set_type_ok(kind, s.param_type) {
                    // Read in the wrong type the bits are another number: change nothing.
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_ERROR,
                        &format!(
                            "Param set refused: {name} is {}, not {}",
                            protocol::param::type_name(protocol::param_type(kind)),
                            protocol::param::type_name(s.param_type)
                        ),
                        out,
                    );
                    out.push(param_value(core, param.index()));
                    return true;
                }
                let value = protocol::decode_param(s.param_type, s.param_value);
                if self.param.offload {
                    match core.begin_set_param(param, value) {
                        Ok(None) => {}
                        Ok(Some(_)) if self.param.queue.len() < MAX_QUEUED_CHECKS => {
                            // Answered when its check has run.
                            self.param.queue.push_back((param, value));
                            return true;
                        }
                        Ok(Some(_)) => {
                            self.statustext(
                                MavSeverity::MAV_SEVERITY_ERROR,
                                &format!("Param set refused: {} busy, try again", param.name()),
                                out,
                            );
                            out.push(param_value(core, param.index()));
                            return true;
                        }
                        Err(e) => {
                            self.param_refused(&e, out);
                            out.push(param_value(core, param.index()));
                            return true;
                        }
                    }
                }
                match core.set_param(param, value) {
                    Ok(_) => self.effects.params_changed = true,
                    Err(e) => self.param_refused(&e, out),
                }
                // Accepted or refused, the answer is the value now in force.
                out.push(param_value(core, param.index()));
                true
            }
            _ => false,
        }
    }

    fn param_refused(&mut self, e: &SetParamError, out: &mut Vec<MavMessage>) {
        let why = match e {
            SetParamError::Param(p) => p.to_string(),
            other => other.to_string(),
        };
        self.statustext(
            MavSeverity::MAV_SEVERITY_ERROR,
            &format!("Param set refused: {why}"),
            out,
        );
    }

    /// The glue on the control thread calls this: attitude-weight changes then wait for
    /// [`Services::next_param_check`] instead of being checked inside the tick.
    pub fn offload_param_checks(&mut self, on: bool) {
        self.param.offload = on;
    }

    /// The next queued change's envelope check, to run off the control thread; one at a
    /// time, so each check sees the weights the previous change left.
    pub fn next_param_check(
        &mut self,
        core: &FlightCore,
        out: &mut Vec<MavMessage>,
    ) -> Option<ParamCheck> {
        while !self.param.checking {
            let (param, value) = self.param.queue.pop_front()?;
            match core.begin_set_param(param, value) {
                Ok(Some(check)) => {
                    self.param.checking = true;
                    return Some(check);
                }
                Ok(None) => unreachable!("only attitude weights are queued"),
                Err(e) => {
                    self.param_refused(&e, out);
                    out.push(param_value(core, param.index()));
                }
            }
        }
        None
    }

    /// Applies (or refuses) a change whose check has run, and answers its PARAM_VALUE.
    pub fn finish_param_check(
        &mut self,
        core: &mut FlightCore,
        check: &ParamCheck,
        out: &mut Vec<MavMessage>,
    ) {
        self.param.checking = false;
        match core.finish_set_param(check) {
            Ok(_) => self.effects.params_changed = true,
            Err(SetParamError::Stale(_)) => {
                // The weights moved under it: check it again against the new ones.
                self.param.queue.push_front((check.param, check.value));
                return;
            }
            Err(e) => self.param_refused(&e, out),
        }
        out.push(param_value(core, check.param.index()));
    }

    /// The next few values of a table download.
    pub(super) fn poll_params(&mut self, core: &FlightCore, out: &mut Vec<MavMessage>) {
        if let Some(start) = self.param.cursor {
            let end = (start + PARAMS_PER_POLL).min(TABLE.len());
            for i in start..end {
                out.push(param_value(core, i));
            }
            self.param.cursor = (end < TABLE.len()).then_some(end);
        }
    }
}

fn param_value(core: &FlightCore, index: usize) -> MavMessage {
    let (def, value) = core
        .params()
        .get_index(index)
        .expect("index within the table");
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: protocol::encode_param(def.kind, value),
        param_count: TABLE.len() as u16,
        param_index: index as u16,
        param_id: protocol::param_id(def.name),
        param_type: protocol::param_type(def.kind),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::services::test_support::core;
    use mavlink::MavHeader;

    const GCS: MavHeader = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };

    /// A PARAM_SET for this vehicle, `raw` sent as the wire carries it for `ty`.
    fn set_typed(param: Param, raw: f32, ty: MavParamType) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: raw,
            target_system: 1,
            target_component: 1,
            param_id: protocol::param_id(param.name()),
            param_type: ty,
        })
    }

    /// Every STATUSTEXT in `out`, joined.
    use crate::link::services::test_support::joined_text as texts;

    fn values(out: &[MavMessage]) -> Vec<PARAM_VALUE_DATA> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(v) => Some(v.clone()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn request_list_streams_every_parameter_once_with_its_index() {
        let (mut s, mut c) = (Services::new(), core());
        let mut out = vec![];
        let req = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        });
        s.handle(&mut c, &GCS, &req, 0, 0, &mut out);
        for _ in 0..TABLE.len() {
            s.poll_params(&c, &mut out);
        }
        let v = values(&out);
        assert_eq!(v.len(), TABLE.len());
        for (i, p) in v.iter().enumerate() {
            assert_eq!(p.param_index as usize, i);
            assert_eq!(p.param_count as usize, TABLE.len());
            assert_eq!(protocol::param_name(&p.param_id), TABLE[i].name);
        }
    }

    #[test]
    fn an_out_of_range_set_is_refused_by_name_and_answered_with_the_old_value() {
        let (mut s, mut c) = (Services::new(), core());
        let before = c.params().get(params::Param::ATT_LQR_R);
        let mut out = vec![];
        let set = set_typed(Param::ATT_LQR_R, 1.0e9, MavParamType::MAV_PARAM_TYPE_REAL32);
        s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
        let v = values(&out);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].param_value, before as f32);
        let text = texts(&out);
        assert!(text.contains("ATT_LQR_R"), "{text}");
        assert!(!s.take_effects().params_changed);
        assert_eq!(c.params().get(params::Param::ATT_LQR_R), before);
    }

    #[test]
    fn a_good_set_changes_the_value_and_asks_the_glue_to_persist() {
        let (mut s, mut c) = (Services::new(), core());
        let mut out = vec![];
        let set = set_typed(Param::ATT_LQR_R, 0.2, MavParamType::MAV_PARAM_TYPE_REAL32);
        s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
        assert!((c.params().get(params::Param::ATT_LQR_R) - 0.2).abs() < 1e-6);
        assert!(s.take_effects().params_changed);
        assert!((values(&out)[0].param_value - 0.2).abs() < 1e-6);
    }

    #[test]
    fn a_set_of_the_wrong_type_is_refused_and_answered_with_the_old_value_and_real_type() {
        let (mut s, mut c) = (Services::new(), core());
        let before = c.params().get(Param::ATT_LQR_R);
        let mut out = vec![];
        // MAVSDK's set_param_int on a float: INT32 bits of 1.
        let set = set_typed(
            Param::ATT_LQR_R,
            f32::from_bits(1),
            MavParamType::MAV_PARAM_TYPE_INT32,
        );
        s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
        let v = values(&out);
        assert_eq!(v.len(), 1);
        assert_eq!(
            (v[0].param_value, v[0].param_type),
            (before as f32, MavParamType::MAV_PARAM_TYPE_REAL32)
        );
        let text = texts(&out);
        assert_eq!(text, "Param set refused: ATT_LQR_R is REAL32, not INT32");
        assert!(!s.take_effects().params_changed);
        assert_eq!(c.params().get(Param::ATT_LQR_R), before);
        // An INT32 parameter takes INT32 and pymavlink's REAL32, not a UINT8.
        for (t, raw, want) in [
            (
                MavParamType::MAV_PARAM_TYPE_INT32,
                f32::from_bits(-1i32 as u32),
                -1.0,
            ),
            (MavParamType::MAV_PARAM_TYPE_REAL32, 1.0, 1.0),
            (MavParamType::MAV_PARAM_TYPE_UINT8, f32::from_bits(0), 1.0),
        ] {
            let set = set_typed(Param::RC3_REV, raw, t);
            out.clear();
            s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
            assert_eq!(c.params().get(Param::RC3_REV), want, "{t:?}");
            assert_eq!(
                values(&out)[0].param_type,
                MavParamType::MAV_PARAM_TYPE_INT32
            );
        }
    }

    fn set_msg(param: Param, value: f32) -> MavMessage {
        set_typed(param, value, MavParamType::MAV_PARAM_TYPE_REAL32)
    }

    /// The ground station sets `param` to `value` at t = 0.
    fn send_set(
        s: &mut Services,
        c: &mut FlightCore,
        param: Param,
        value: f32,
        out: &mut Vec<MavMessage>,
    ) {
        s.handle(c, &GCS, &set_msg(param, value), 0, 0, out);
    }

    #[test]
    fn offloaded_weight_changes_answer_after_their_check_in_order() {
        let (mut s, mut c) = (Services::new(), core());
        s.offload_param_checks(true);
        let mut out = vec![];
        send_set(&mut s, &mut c, Param::ATT_LQR_R, 0.2, &mut out);
        send_set(&mut s, &mut c, Param::ATT_LQR_Q_ANG, 80.0, &mut out);
        // Nothing is applied or answered inside the tick.
        assert!(values(&out).is_empty());
        assert_eq!(c.params().get(Param::ATT_LQR_R), 0.1);
        let mut first = s.next_param_check(&c, &mut out).expect("a check");
        assert_eq!(first.param, Param::ATT_LQR_R);
        // One at a time: the second waits until the first is applied.
        assert!(s.next_param_check(&c, &mut out).is_none());
        first.run();
        s.finish_param_check(&mut c, &first, &mut out);
        assert!((c.params().get(Param::ATT_LQR_R) - 0.2).abs() < 1e-6);
        assert!(s.take_effects().params_changed);
        let mut second = s.next_param_check(&c, &mut out).expect("the second check");
        second.run();
        s.finish_param_check(&mut c, &second, &mut out);
        assert_eq!(c.params().get(Param::ATT_LQR_Q_ANG), 80.0);
        let v = values(&out);
        assert_eq!(v.len(), 2);
        assert_eq!(protocol::param_name(&v[0].param_id), "ATT_LQR_R");
        assert_eq!(v[1].param_value, 80.0);
    }

    #[test]
    fn offloaded_changes_out_of_range_are_refused_at_once_and_cheap_ones_apply_at_once() {
        let (mut s, mut c) = (Services::new(), core());
        s.offload_param_checks(true);
        let mut out = vec![];
        send_set(&mut s, &mut c, Param::ATT_LQR_R, 1.0e9, &mut out);
        assert_eq!(values(&out).len(), 1);
        assert!(s.next_param_check(&c, &mut out).is_none());
        out.clear();
        send_set(&mut s, &mut c, Param::MIS_TAKEOFF_ALT, 1.5, &mut out);
        assert_eq!(values(&out)[0].param_value, 1.5);
        assert_eq!(c.params().get(Param::MIS_TAKEOFF_ALT), 1.5);
    }

    #[test]
    fn an_offloaded_change_that_fails_in_flight_is_refused_and_the_old_weights_stay() {
        // Weights that solve at hover and fail at a flight point of this vehicle.
        let vehicle = params::Vehicle {
            inertia_kg_m2: [
                0.0010526768920833221,
                0.00010415626547421935,
                0.9354071672124552,
            ],
            ..params::Vehicle::default()
        };
        let mut set = params::ParamSet::default();
        set.set(Param::ATT_LQR_Q_YAW, 1.0).unwrap();
        let mut c = FlightCore::new(vehicle, set).unwrap();
        let mut s = Services::new();
        s.offload_param_checks(true);
        let mut out = vec![];
        let mut check = None;
        for (p, v) in [
            (Param::ATT_LQR_R, 825.4615),
            (Param::ATT_LQR_Q_YAW, 0.22565608),
            (Param::ATT_LQR_Q_RATE, 0.0),
            (Param::ATT_LQR_Q_ANG, 0.008891272),
        ] {
            s.handle(&mut c, &GCS, &set_msg(p, v), 0, 0, &mut out);
            let mut k = s.next_param_check(&c, &mut out).expect("a check");
            k.run();
            s.finish_param_check(&mut c, &k, &mut out);
            check = Some(k);
        }
        let last = check.unwrap();
        assert_eq!(last.param, Param::ATT_LQR_Q_ANG);
        let text = texts(&out);
        assert!(text.contains("ATT_LQR_Q_ANG"), "{text}");
        assert!(text.contains("in flight"), "{text}");
        assert_eq!(c.params().get(Param::ATT_LQR_Q_ANG), 40.0);
        assert_eq!(values(&out).last().unwrap().param_value, 40.0);
    }
}
