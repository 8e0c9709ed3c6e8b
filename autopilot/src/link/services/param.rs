//! The parameter microservice: PARAM_REQUEST_LIST streams the whole table a few values
//! per poll, PARAM_REQUEST_READ answers one, and PARAM_SET answers with the value in force,
//! refused or not (the table in `params/` holds names, ranges and docs).

use super::{header_target_ok, Services};
use crate::flight::{FlightCore, SetParamError};
use crate::link::protocol;
use mavlink::dialects::common::*;
use params::TABLE;

/// PARAM_VALUEs sent per poll while streaming the whole table.
const PARAMS_PER_POLL: usize = 8;

#[derive(Debug, Default)]
pub(super) struct State {
    /// Next table index to stream after PARAM_REQUEST_LIST.
    cursor: Option<usize>,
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
                let value = protocol::decode_param(s.param_type, s.param_value);
                match core.set_param(param, value) {
                    Ok(_) => self.effects.params_changed = true,
                    Err(e) => {
                        let why = match &e {
                            SetParamError::Param(p) => p.to_string(),
                            other => other.to_string(),
                        };
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_ERROR,
                            &format!("Param set refused: {why}"),
                            out,
                        );
                    }
                }
                // Accepted or refused, the answer is the value now in force.
                out.push(param_value(core, param.index()));
                true
            }
            _ => false,
        }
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
    use mavlink::MavHeader;

    const GCS: MavHeader = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };

    fn core() -> FlightCore {
        FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap()
    }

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
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1.0e9,
            target_system: 1,
            target_component: 1,
            param_id: protocol::param_id("ATT_LQR_R"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
        let v = values(&out);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].param_value, before as f32);
        let text: String = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect();
        assert!(text.contains("ATT_LQR_R"), "{text}");
        assert!(!s.take_effects().params_changed);
        assert_eq!(c.params().get(params::Param::ATT_LQR_R), before);
    }

    #[test]
    fn a_good_set_changes_the_value_and_asks_the_glue_to_persist() {
        let (mut s, mut c) = (Services::new(), core());
        let mut out = vec![];
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.2,
            target_system: 1,
            target_component: 1,
            param_id: protocol::param_id("ATT_LQR_R"),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        s.handle(&mut c, &GCS, &set, 0, 0, &mut out);
        assert!((c.params().get(params::Param::ATT_LQR_R) - 0.2).abs() < 1e-6);
        assert!(s.take_effects().params_changed);
        assert!((values(&out)[0].param_value - 0.2).abs() < 1e-6);
    }
}
