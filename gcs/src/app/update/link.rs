//! What arrives from the link, whatever the screen: the vehicle's messages into the model
//! and the charts, the 1 Hz link check, and the link's own reports, worded here for the log.

use super::mission::start_mission_job;
use super::params::start_param_download;
use crate::app::message::Effect;
use crate::app::model::*;
use crate::link::LinkStatus;
use crate::services::*;
use crate::vehicle::LinkState;
use link_protocol::param_name;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;

/// One message into the model; true if it came from the vehicle (its services then step).
pub(super) fn mavlink_in(
    m: &mut Model,
    header: &MavHeader,
    msg: &MavMessage,
    fx: &mut Vec<Effect>,
) -> bool {
    let had_target = m.vehicle.target().is_some();
    let text = m.vehicle.handle(header, msg, m.now_us);
    let Some(target) = m.vehicle.target() else {
        return false;
    };
    if !target.sent(header) {
        return false;
    }
    if !had_target {
        m.log(
            Level::Info,
            format!("Vehicle {} found on {}", target.system, m.address),
        );
        // Fill the parameter screen and the mission editor, as QGC does on connect.
        start_param_download(m, fx);
        if !m.mission.touched {
            start_mission_job(
                m,
                MissionJob::Download(MissionDownload::new(target)),
                "downloading",
                fx,
            );
        }
    }
    let t = m.now_s();
    match msg {
        MavMessage::ATTITUDE(a) => {
            m.history
                .roll_deg
                .push_back((t, (a.roll as f64).to_degrees()));
            m.history
                .pitch_deg
                .push_back((t, (a.pitch as f64).to_degrees()));
        }
        MavMessage::LOCAL_POSITION_NED(p) => m.history.alt_m.push_back((t, -p.z as f64)),
        MavMessage::POSITION_TARGET_LOCAL_NED(p) if p.z.is_finite() => {
            m.history.setpoint_alt_m.push_back((t, -p.z as f64))
        }
        MavMessage::PARAM_VALUE(v) => {
            if let Some(i) = params::index_of(&param_name(&v.param_id)) {
                m.params.values[i] =
                    Some(crate::services::param::decode(v.param_type, v.param_value));
            }
        }
        MavMessage::MISSION_ITEM_REACHED(r) => {
            m.log(Level::Info, format!("Mission item {} reached", r.seq))
        }
        MavMessage::MISSION_CURRENT(c) => m.mission.vehicle_count = Some(c.total),
        _ => {}
    }
    if let Some(st) = &text {
        m.log(Level::of(st.severity), st.text.clone());
        m.setup.take(&st.text);
        for c in &mut m.commands {
            c.status_text(st.severity, &st.text);
        }
        match &mut m.mission.job {
            Some(MissionJob::Upload(s)) => s.status_text(st.severity, &st.text),
            Some(MissionJob::Download(s)) => s.status_text(st.severity, &st.text),
            Some(MissionJob::Clear(s)) => s.status_text(st.severity, &st.text),
            None => {}
        }
        for j in &mut m.params.sets {
            j.svc.status_text(st.severity, &st.text);
        }
    }
    true
}

/// The frame tick: manual sticks out, link loss and recovery announced, charts trimmed.
pub(super) fn tick(m: &mut Model, fx: &mut Vec<Effect>) {
    if m.screen == Screen::Manual {
        if let Some(msg) = m.vehicle.target().and_then(|t| m.pad.poll(m.now_us, t)) {
            fx.push(Effect::Send(msg));
        }
    }
    let state = m.vehicle.link_state(m.now_us);
    if state != m.link_state {
        match (m.link_state, state) {
            (_, LinkState::Lost) => m.log(Level::Error, "Link lost: no heartbeat for 3 s"),
            (LinkState::Lost, LinkState::Up) => m.log(Level::Info, "Link regained"),
            _ => {}
        }
        m.link_state = state;
    }
    let now_s = m.now_s();
    m.history.trim(now_s);
}

/// The link's own report, into the log: a loss is a warning, a reconnection news.
pub(super) fn link_status(m: &mut Model, status: &LinkStatus) {
    let level = match status {
        LinkStatus::Reconnected { .. } => Level::Info,
        LinkStatus::Lost { .. } | LinkStatus::SigningRefused { .. } => Level::Warn,
    };
    m.log(level, status_text(status));
}

/// The words for a link report, as the log shows them.
pub fn status_text(status: &LinkStatus) -> String {
    match status {
        LinkStatus::Lost { address, why } => format!("Link lost: {why}; reconnecting to {address}"),
        LinkStatus::Reconnected { address, down_s } => {
            format!("Link reconnected to {address} after {down_s:.1} s")
        }
        LinkStatus::SigningRefused {
            frames,
            last,
            message_id,
            system_id,
            component_id,
        } => format!(
            "Signing: refused {frames} frame(s), last {} message {message_id} from {system_id}/{component_id}",
            last.text()
        ),
    }
}
