//! `update` without a terminal, and the screens on ratatui's TestBackend.

use super::message::*;
use super::model::*;
use super::update::update;
use super::view::view;
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use link_protocol::client::testing::command_ack as ack;
use link_protocol::{encode_param, param_id, param_type, px4};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use ratatui::backend::TestBackend;
use ratatui::Terminal;

struct Harness {
    m: Model,
    seq: u8,
}

impl Harness {
    fn new() -> Self {
        Harness {
            m: Model::new("udpin:0.0.0.0:14550", Some("logs/test.tlog".into()), None),
            seq: 0,
        }
    }

    /// A harness whose vehicle has been heard from, with the connect-time requests done.
    fn connected() -> Self {
        let mut h = Harness::new();
        let fx = h.vehicle(heartbeat(false));
        assert!(sent(&fx)
            .iter()
            .any(|m| matches!(m, MavMessage::PARAM_REQUEST_LIST(_))));
        assert!(sent(&fx)
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_REQUEST_LIST(_))));
        // The vehicle has no mission, geofence or rally points yet and sends no
        // parameters: drop those jobs. The three lists come one after the other.
        for t in [
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            MavMissionType::MAV_MISSION_TYPE_FENCE,
            MavMissionType::MAV_MISSION_TYPE_RALLY,
        ] {
            assert_eq!(h.m.mission.download_type, t);
            h.vehicle(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 0,
                target_system: 255,
                mission_type: t,
                ..MISSION_COUNT_DATA::DEFAULT
            }));
        }
        assert!(h.m.mission.job.is_none());
        h.m.params.download = None;
        h
    }

    fn vehicle(&mut self, msg: MavMessage) -> Vec<Effect> {
        self.seq = self.seq.wrapping_add(1);
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: self.seq,
        };
        let now_us = self.m.now_us;
        update(
            &mut self.m,
            Message::Mavlink {
                header,
                msg,
                now_us,
            },
        )
    }

    fn at(&mut self, now_us: u64) -> Vec<Effect> {
        update(&mut self.m, Message::Tick { now_us })
    }

    fn press(&mut self, code: KeyCode) -> Vec<Effect> {
        update(
            &mut self.m,
            Message::Key(KeyEvent::new(code, KeyModifiers::NONE)),
        )
    }

    fn keys(&mut self, s: &str) -> Vec<Effect> {
        s.chars()
            .flat_map(|c| self.press(KeyCode::Char(c)))
            .collect()
    }

    fn log_has(&self, s: &str) -> bool {
        self.m.log.iter().any(|l| l.text.contains(s))
    }
}

fn heartbeat(armed: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_LOITER),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn sent(fx: &[Effect]) -> Vec<MavMessage> {
    fx.iter()
        .filter_map(|e| match e {
            Effect::Send(m) => Some(m.clone()),
            _ => None,
        })
        .collect()
}

fn command_long(fx: &[Effect]) -> COMMAND_LONG_DATA {
    match &sent(fx)[..] {
        [MavMessage::COMMAND_LONG(c)] => c.clone(),
        other => panic!("expected one COMMAND_LONG, got {other:?}"),
    }
}

fn text(severity: MavSeverity, s: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: s.into(),
        id: 0,
        chunk_seq: 0,
    })
}

fn param_value(name: &str, value: f64) -> MavMessage {
    let i = params::index_of(name).unwrap();
    let d = &params::TABLE[i];
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: encode_param(d.kind, value),
        param_count: params::TABLE.len() as u16,
        param_index: i as u16,
        param_id: param_id(name),
        param_type: param_type(d.kind),
    })
}

#[test]
fn arm_asks_for_y_and_a_refusal_shows_the_reason_and_the_result() {
    let mut h = Harness::connected();
    assert!(sent(&h.keys("a")).is_empty(), "nothing is sent before y");
    assert!(matches!(
        h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::Arm,
            ..
        })
    ));
    assert!(sent(&h.keys("n")).is_empty());
    assert!(h.log_has("Cancelled"));
    h.keys("a");
    let c = command_long(&h.keys("y"));
    assert_eq!(
        (c.command, c.param1, c.target_system),
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 1)
    );
    let why = "Arming denied: RC switch not at ARM";
    h.vehicle(text(MavSeverity::MAV_SEVERITY_CRITICAL, why));
    h.vehicle(ack(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
    ));
    assert!(
        h.m.log.iter().any(|l| l.text == why),
        "the vehicle's STATUSTEXT is shown"
    );
    assert!(
        h.log_has(&format!("arm: TEMPORARILY_REJECTED: {why}")),
        "and the result with it"
    );
    assert!(h.m.commands.is_empty());
}

#[test]
fn kill_is_a_confirmed_force_disarm_that_overrides_a_pending_arm() {
    let mut h = Harness::connected();
    h.keys("a");
    h.keys("y");
    h.keys("k");
    let c = command_long(&h.keys("y"));
    assert_eq!((c.param1, c.param2), (0.0, 21196.0));
    assert_eq!(h.m.commands.len(), 1);
    assert_eq!(h.m.commands[0].label(), "kill");
}

#[test]
fn commands_are_resent_on_ticks_and_time_out() {
    let mut h = Harness::connected();
    let c = command_long(&h.keys("l"));
    assert_eq!(c.command, MavCmd::MAV_CMD_NAV_LAND);
    assert!(sent(&h.at(500_000)).is_empty());
    assert_eq!(command_long(&h.at(1_000_000)).confirmation, 1);
    let retries = link_protocol::timing::COMMAND_RETRIES as u64;
    for k in 2..=retries + 1 {
        h.at(k * 1_000_000);
    }
    assert!(
        h.log_has(&format!(
            "land: no answer from the vehicle after {} attempts",
            retries + 1
        )),
        "{:?}",
        h.m.log
    );
}

#[test]
fn takeoff_prompt_default_altitude_and_home() {
    let mut h = Harness::connected();
    h.vehicle(heartbeat(true));
    h.keys("t");
    let c = command_long(&h.press(KeyCode::Enter));
    assert_eq!(c.command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert!(c.param7.is_nan(), "Enter takes MIS_TAKEOFF_ALT");
    h.vehicle(ack(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        MavResult::MAV_RESULT_ACCEPTED,
    ));
    // Out of MIS_TAKEOFF_ALT's range: refused in the prompt.
    h.keys("t99");
    assert!(sent(&h.press(KeyCode::Enter)).is_empty());
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { error: Some(e), .. }) if e.contains("out of range"))
    );
    h.press(KeyCode::Esc);
    h.vehicle(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        altitude: 488_000,
        ..HOME_POSITION_DATA::DEFAULT
    }));
    h.keys("t2");
    let c = command_long(&h.press(KeyCode::Enter));
    assert_eq!(c.param7, 490.0, "param7 is above mean sea level");
}

#[test]
fn takeoff_altitude_without_home_goes_through_mis_takeoff_alt() {
    let mut h = Harness::connected();
    h.vehicle(heartbeat(true));
    h.keys("t1.5");
    let fx = h.press(KeyCode::Enter);
    assert!(matches!(&sent(&fx)[..], [MavMessage::PARAM_SET(p)] if p.param_value == 1.5));
    let c = command_long(&h.vehicle(param_value("MIS_TAKEOFF_ALT", 1.5)));
    assert!(c.command == MavCmd::MAV_CMD_NAV_TAKEOFF && c.param7.is_nan());
}

#[test]
fn param_edit_is_range_checked_then_confirmed_or_refused() {
    let mut h = Harness::connected();
    h.keys("p/ATT_LQR_R");
    h.press(KeyCode::Enter);
    assert_eq!(
        h.m.params.selected_index(),
        Some(params::Param::ATT_LQR_R.index())
    );
    h.vehicle(param_value("ATT_LQR_R", 0.1));
    h.press(KeyCode::Enter);
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { text, .. }) if text == "0.1"),
        "prefilled with the value"
    );
    for _ in 0..3 {
        h.press(KeyCode::Backspace);
    }
    h.keys("-5");
    assert!(
        sent(&h.press(KeyCode::Enter)).is_empty(),
        "refused before sending"
    );
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { error: Some(e), .. }) if e.contains("out of range [0.0001, 1000]"))
    );
    h.press(KeyCode::Backspace);
    h.press(KeyCode::Backspace);
    h.keys("0.2");
    let fx = h.press(KeyCode::Enter);
    assert!(matches!(&sent(&fx)[..], [MavMessage::PARAM_SET(p)] if p.param_value == 0.2));
    assert!(h.m.params.pending(params::Param::ATT_LQR_R.index()));
    h.vehicle(param_value("ATT_LQR_R", 0.2));
    assert_eq!(
        h.m.params.status,
        "ATT_LQR_R = 0.2 (confirmed by the vehicle)"
    );
    assert_eq!(h.m.param("ATT_LQR_R").map(|v| v as f32), Some(0.2));

    h.press(KeyCode::Enter);
    h.press(KeyCode::Backspace);
    h.keys("5");
    h.press(KeyCode::Enter);
    h.vehicle(text(
        MavSeverity::MAV_SEVERITY_ERROR,
        "Param set refused: CARE has no solution",
    ));
    h.vehicle(param_value("ATT_LQR_R", 0.2));
    assert_eq!(
        h.m.params.status,
        "ATT_LQR_R = 0.5 refused: Param set refused: CARE has no solution; the vehicle kept 0.2"
    );
}

#[test]
fn param_file_load_shows_a_diff_and_y_sends_the_changes() {
    let mut h = Harness::connected();
    h.vehicle(param_value("ATT_LQR_R", 0.1));
    h.vehicle(param_value("POS_LQR_Q_VEL", 10.0));
    h.keys("po");
    let fx = h.press(KeyCode::Enter);
    assert_eq!(
        fx,
        vec![Effect::ReadFile {
            path: "params.toml".into(),
            purpose: FilePurpose::ParamLoad
        }]
    );
    let read = Message::FileRead {
        purpose: FilePurpose::ParamLoad,
        path: "params.toml".into(),
        result: Ok("ATT_LQR_R = 0.1\nPOS_LQR_Q_VEL = 12.0\n".into()),
    };
    update(&mut h.m, read);
    let Some(Overlay::Diff {
        rows,
        apply: Some(changes),
        ..
    }) = &h.m.overlay
    else {
        panic!("{:?}", h.m.overlay)
    };
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(changes, &vec![("POS_LQR_Q_VEL".to_string(), 12.0)]);
    let fx = h.keys("y");
    assert!(matches!(&sent(&fx)[..], [MavMessage::PARAM_SET(p)] if p.param_value == 12.0));
    let bad = Message::FileRead {
        purpose: FilePurpose::ParamDiff,
        path: "x".into(),
        result: Ok("ATT_LQR_R = -1\n".into()),
    };
    update(&mut h.m, bad);
    assert!(
        h.m.params.status.contains("line 1"),
        "{}",
        h.m.params.status
    );
}

#[test]
fn link_loss_is_announced_and_recovers() {
    let mut h = Harness::connected();
    h.at(2_000_000);
    assert_eq!(h.m.link_state, crate::vehicle::LinkState::Up);
    h.at(3_100_000);
    assert!(h.log_has("Link lost"));
    h.m.now_us = 5_000_000;
    h.vehicle(heartbeat(false));
    h.at(5_050_000);
    assert!(h.log_has("Link regained"));
}

#[test]
fn link_status_is_a_code_worded_in_the_log_with_its_level() {
    use crate::link::LinkStatus;
    let mut h = Harness::connected();
    let last = |h: &Harness| h.m.log.back().map(|l| (l.level, l.text.clone())).unwrap();
    let address = "tcpout:127.0.0.1:5760".to_string();
    let lost = LinkStatus::Lost {
        address: address.clone(),
        why: "connection reset".into(),
    };
    assert!(update(&mut h.m, Message::LinkStatus(lost)).is_empty());
    assert_eq!(
        last(&h),
        (
            Level::Warn,
            "Link lost: connection reset; reconnecting to tcpout:127.0.0.1:5760".into()
        )
    );
    let back = LinkStatus::Reconnected {
        address,
        down_s: 1.54,
    };
    update(&mut h.m, Message::LinkStatus(back));
    assert_eq!(
        last(&h),
        (
            Level::Info,
            "Link reconnected to tcpout:127.0.0.1:5760 after 1.5 s".into()
        )
    );
    let refused = LinkStatus::SigningRefused {
        frames: 3,
        last: link_protocol::signing::Refusal::BadSignature,
        message_id: 76,
        system_id: 1,
        component_id: 1,
    };
    update(&mut h.m, Message::LinkStatus(refused));
    let (level, text) = last(&h);
    assert_eq!(level, Level::Warn);
    assert!(
        text.starts_with("Signing: refused 3 frame(s), last "),
        "{text}"
    );
    assert!(text.ends_with(" message 76 from 1/1"), "{text}");
}

#[test]
fn mission_editing_upload_error_names_the_item() {
    let mut h = Harness::connected();
    h.keys("m");
    assert_eq!(h.m.screen, Screen::Mission);
    for item in ["takeoff 0.4", "hold 2", "land"] {
        h.keys("i");
        h.keys(item);
        h.press(KeyCode::Enter);
    }
    assert_eq!(h.m.mission.items.len(), 3);
    let fx = h.keys("u");
    assert!(matches!(&sent(&fx)[..], [MavMessage::MISSION_COUNT(c)] if c.count == 3));
    let req = |seq| {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 255,
            ..MISSION_REQUEST_INT_DATA::DEFAULT
        })
    };
    let fx = h.vehicle(req(0));
    assert!(
        matches!(&sent(&fx)[..], [MavMessage::MISSION_ITEM_INT(i)] if i.command == MavCmd::MAV_CMD_NAV_TAKEOFF && i.frame == MavFrame::MAV_FRAME_LOCAL_NED)
    );
    h.vehicle(req(1));
    h.vehicle(text(
        MavSeverity::MAV_SEVERITY_ERROR,
        "Mission refused: item 1: bad loiter time",
    ));
    h.vehicle(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        mavtype: MavMissionResult::MAV_MISSION_INVALID_PARAM1,
        target_system: 255,
        ..MISSION_ACK_DATA::DEFAULT
    }));
    assert_eq!(
        h.m.mission.status,
        "upload failed: mission refused at item 1: INVALID_PARAM1 (vehicle: Mission refused: item 1: bad loiter time)"
    );
    assert!(h.m.mission.job.is_none());
    // A bad item is refused in the prompt; an invalid list is not uploaded.
    h.keys("i");
    h.keys("hold -1");
    h.press(KeyCode::Enter);
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { error: Some(e), .. }) if e.contains("hold duration"))
    );
    h.press(KeyCode::Esc);
    h.m.mission.items.clear();
    assert!(sent(&h.keys("u")).is_empty());
    assert!(h.m.mission.status.contains("empty"));
}

#[test]
fn mission_load_save_and_start() {
    let mut h = Harness::connected();
    h.keys("mo");
    let fx = h.press(KeyCode::Enter);
    assert_eq!(
        fx,
        vec![Effect::ReadFile {
            path: "missions/seed-hover.toml".into(),
            purpose: FilePurpose::MissionLoad
        }]
    );
    let seed = include_str!("../../../missions/seed-hover.toml").to_string();
    update(
        &mut h.m,
        Message::FileRead {
            purpose: FilePurpose::MissionLoad,
            path: "missions/seed-hover.toml".into(),
            result: Ok(seed),
        },
    );
    assert_eq!(h.m.mission.items.len(), 3);
    h.keys("w");
    for _ in 0.."missions/seed-hover.toml".len() {
        h.press(KeyCode::Backspace);
    }
    h.keys("out.toml");
    let fx = h.press(KeyCode::Enter);
    let [Effect::WriteFile { path, contents }] = &fx[..] else {
        panic!("{fx:?}")
    };
    assert_eq!(path, "out.toml");
    assert_eq!(
        link_protocol::mission::file::parse(contents, "out")
            .unwrap()
            .len(),
        3
    );
    h.vehicle(heartbeat(true));
    let c = command_long(&h.keys("s"));
    assert_eq!(c.command, MavCmd::MAV_CMD_MISSION_START);
    let fx = h.keys("cy");
    assert!(matches!(&sent(&fx)[..], [MavMessage::MISSION_CLEAR_ALL(_)]));
}

#[test]
fn quit_asks_when_armed() {
    let mut h = Harness::connected();
    h.vehicle(heartbeat(true));
    assert!(!h.keys("q").contains(&Effect::Quit));
    assert!(matches!(
        h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::Quit,
            ..
        })
    ));
    assert!(h.keys("y").contains(&Effect::Quit));
    let mut h = Harness::connected();
    assert!(h.keys("q").contains(&Effect::Quit));
    let mut h = Harness::new();
    let fx = update(
        &mut h.m,
        Message::Key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
    );
    assert!(fx.contains(&Effect::Quit) && h.m.quit);
}

fn screen(m: &Model, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| view(m, f)).unwrap();
    let buf = t.backend().buffer();
    (0..h)
        .map(|y| (0..w).map(|x| buf[(x, y)].symbol()).collect::<String>())
        .collect::<Vec<_>>()
        .join("\n")
}

/// A model with a flying vehicle and a few seconds of telemetry.
fn flying() -> Harness {
    let mut h = Harness::connected();
    h.vehicle(heartbeat(true));
    for i in 0..50u64 {
        h.m.now_us = i * 100_000;
        if i % 10 == 0 {
            h.vehicle(heartbeat(true));
        }
        let a = i as f32 * 0.002;
        h.vehicle(MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: a,
            pitch: -a,
            yaw: std::f32::consts::FRAC_PI_2,
            ..ATTITUDE_DATA::DEFAULT
        }));
        h.vehicle(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            z: -(i as f32) * 0.008,
            vz: -0.08,
            ..LOCAL_POSITION_NED_DATA::DEFAULT
        }));
        h.vehicle(MavMessage::POSITION_TARGET_LOCAL_NED(
            POSITION_TARGET_LOCAL_NED_DATA {
                z: -0.4,
                ..POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
            },
        ));
    }
    h.vehicle(MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
        servo1_raw: 1500,
        servo2_raw: 1510,
        servo3_raw: 1490,
        servo4_raw: 1505,
        ..SERVO_OUTPUT_RAW_DATA::DEFAULT
    }));
    h.vehicle(MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
        chan5_raw: 1900,
        chancount: 8,
        ..RC_CHANNELS_DATA::DEFAULT
    }));
    h.vehicle(MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
        seq: 1,
        total: 3,
        mission_state: MissionState::MISSION_STATE_ACTIVE,
        ..MISSION_CURRENT_DATA::DEFAULT
    }));
    h.vehicle(MavMessage::MISSION_ITEM_REACHED(
        MISSION_ITEM_REACHED_DATA { seq: 0 },
    ));
    let bit = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
    h.vehicle(MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: bit,
        onboard_control_sensors_health: bit,
        ..SYS_STATUS_DATA::DEFAULT
    }));
    h.vehicle(MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        landed_state: MavLandedState::MAV_LANDED_STATE_IN_AIR,
        ..EXTENDED_SYS_STATE_DATA::DEFAULT
    }));
    h.vehicle(text(MavSeverity::MAV_SEVERITY_INFO, "Takeoff detected"));
    let seed = link_protocol::mission::file::parse(
        include_str!("../../../missions/seed-hover.toml"),
        "seed",
    )
    .unwrap();
    h.m.mission.items = seed.items().to_vec();
    h
}

#[test]
fn main_screen_80x24_shows_the_vitals() {
    let h = flying();
    let s = screen(&h.m, 80, 24);
    for want in [
        "LINK OK sys 1",
        "ARMED",
        "Hold",
        "RC ARM",
        "in air",
        "Pre-arm OK",
        "Failsafe none",
        "roll +5.6°",
        "pitch -5.6°",
        "yaw 90.0°",
        "0.39 m",
        "sp 0.40",
        "M1 1500",
        "M4 1505",
        "item 2/3 hold 2.0 s",
        "Takeoff detected",
        "a arm  d disarm  t takeoff  l land  k KILL",
    ] {
        assert!(s.contains(want), "missing {want:?} in\n{s}");
    }
    assert!(
        s.contains('⣿') || s.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
        "the charts are drawn\n{s}"
    );
}

#[test]
fn main_screen_uses_a_large_terminal() {
    let h = flying();
    let small = screen(&h.m, 80, 24);
    let large = screen(&h.m, 160, 48);
    assert!(large.contains("LINK OK") && large.contains("M3 1490"));
    let braille = |s: &str| {
        s.chars()
            .filter(|c| ('\u{2801}'..='\u{28ff}').contains(c))
            .count()
    };
    assert!(
        braille(&large) > braille(&small) * 2,
        "the charts grow with the terminal"
    );
}

#[test]
fn link_states_are_shown_clearly() {
    let h = Harness::new();
    assert!(screen(&h.m, 80, 24).contains("WAITING FOR VEHICLE on udpin:0.0.0.0:14550"));
    let mut h = Harness::connected();
    h.at(4_000_000);
    let s = screen(&h.m, 80, 24);
    assert!(s.contains("LINK LOST: no heartbeat for 4 s"), "{s}");
    assert!(s.contains("Link lost"), "and in the log\n{s}");
}

#[test]
fn mission_screen_lists_items_and_keeps_a_chart() {
    let mut h = flying();
    h.keys("m");
    for (w, hh) in [(80, 24), (160, 48)] {
        let s = screen(&h.m, w, hh);
        for want in [
            "Mission editor: 3 items",
            "take off to 0.40 m",
            "hold 2.0 s",
            "land",
            "+5.6°",
            "0.39 m",
            "u upload",
        ] {
            assert!(s.contains(want), "missing {want:?} at {w}x{hh}\n{s}");
        }
        assert!(s.contains("▶ 1"), "the current item is marked\n{s}");
    }
}

#[test]
fn param_screen_shows_table_docs_and_charts() {
    let mut h = flying();
    h.vehicle(param_value("ATT_LQR_Q_ANG", 40.0));
    h.keys("p");
    let s = screen(&h.m, 80, 24);
    // The range is a column where it fits, else in the panel below for the selected row.
    assert!(
        s.contains("0.001..1e6") || s.contains("ATT_LQR_Q_ANG 0.001 .. 1e6"),
        "no range shown\n{s}"
    );
    for want in ["ATT_LQR_Q_ANG", "40", "r+5.6°", "0.39 m", "/ search"] {
        assert!(s.contains(want), "missing {want:?}\n{s}");
    }
    assert!(
        s.contains(&format!(
            "Parameters {}/{}",
            params::TABLE.len(),
            params::TABLE.len()
        )),
        "{s}"
    );
    assert!(
        s.contains("Attitude LQR") && s.contains("error-quaternion"),
        "the selected row's doc\n{s}"
    );
    let large = screen(&h.m, 160, 48);
    let rows = |s: &str| params::TABLE.iter().filter(|p| s.contains(p.name)).count();
    assert!(
        rows(&large) > rows(&s) + 15,
        "more rows in a taller terminal: {} vs {}",
        rows(&large),
        rows(&s)
    );
    h.keys("/lqr_r");
    let s = screen(&h.m, 80, 24);
    assert!(
        s.contains("/lqr_r")
            && s.contains("ATT_LQR_R")
            && s.contains("POS_LQR_R")
            && !s.contains("MIS_TAKEOFF_ALT"),
        "{s}"
    );
}

#[test]
fn overlays_and_tiny_terminals_do_not_break() {
    let mut h = flying();
    h.keys("?");
    let s = screen(&h.m, 80, 24);
    assert!(
        s.contains("Keys (any key closes)") && s.contains("KILL"),
        "{s}"
    );
    h.keys("x");
    h.keys("k");
    assert!(screen(&h.m, 80, 24).contains("KILL: cut the motors now"));
    h.keys("n");
    h.keys("t");
    assert!(screen(&h.m, 80, 24).contains("Take-off altitude"));
    for screen_key in ["", "m", "p"] {
        h.press(KeyCode::Esc);
        h.press(KeyCode::Esc);
        h.keys(screen_key);
        for (w, hh) in [(20, 5), (1, 1), (40, 12)] {
            screen(&h.m, w, hh);
        }
    }
}

#[test]
fn a_wide_param_screen_shows_docs_in_the_table() {
    let mut h = flying();
    h.keys("p");
    let s = screen(&h.m, 160, 48);
    assert!(
        s.contains("doc") && s.contains("Attitude LQR weight on each body-rate"),
        "{s}"
    );
}

fn arm_command(fx: &[Effect]) -> COMMAND_LONG_DATA {
    let c = command_long(fx);
    assert!(
        c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && c.param1 == 1.0,
        "{c:?}"
    );
    c
}

#[test]
fn takeoff_when_disarmed_arms_waits_for_the_ack_then_takes_off() {
    let mut h = Harness::connected();
    h.vehicle(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        altitude: 488_000,
        ..HOME_POSITION_DATA::DEFAULT
    }));
    h.keys("t1");
    assert!(sent(&h.press(KeyCode::Enter)).is_empty(), "asks first");
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Confirm { question, .. }) if question.contains("arm and take off to 1 m")),
        "{:?}",
        h.m.overlay
    );
    arm_command(&h.keys("y"));
    // Nothing more until the vehicle accepts the arming.
    assert!(sent(&h.at(100_000)).is_empty());
    let c = command_long(&h.vehicle(ack(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
    )));
    assert_eq!((c.command, c.param7), (MavCmd::MAV_CMD_NAV_TAKEOFF, 489.0));
    assert!(h.log_has("arm and take off: step 2 of 2"));
}

#[test]
fn a_refused_arming_stops_arm_and_take_off_and_says_so() {
    let mut h = Harness::connected();
    h.keys("t");
    h.press(KeyCode::Enter);
    arm_command(&h.keys("y"));
    h.vehicle(text(
        MavSeverity::MAV_SEVERITY_CRITICAL,
        "Arming denied: RC switch at KILL",
    ));
    let fx = h.vehicle(ack(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_DENIED,
    ));
    assert!(sent(&fx).is_empty(), "no take-off after a refused arming");
    assert!(h.log_has("arm and take off: stopped at step 1, arming failed"));
    assert!(h.log_has("RC switch at KILL"));
}

#[test]
fn mission_start_when_disarmed_arms_first_in_one_confirmation() {
    let mut h = Harness::connected();
    h.keys("m");
    assert!(sent(&h.keys("s")).is_empty());
    assert!(matches!(
        &h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::ArmThenMissionStart,
            ..
        })
    ));
    arm_command(&h.keys("y"));
    let c = command_long(&h.vehicle(ack(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        MavResult::MAV_RESULT_ACCEPTED,
    )));
    assert_eq!(c.command, MavCmd::MAV_CMD_MISSION_START);
    // `a` arms from the mission screen too.
    h.vehicle(heartbeat(false));
    h.keys("a");
    arm_command(&h.keys("y"));
}

#[test]
fn the_kill_key_works_inside_every_prompt_and_gives_the_prompt_back() {
    let mut h = Harness::connected();
    // A mission item being typed: `k` is a letter there ("takeoff")…
    h.keys("mitak");
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { text, .. }) if text == "tak"),
        "{:?}",
        h.m.overlay
    );
    // …and Ctrl-K asks to kill.
    update(
        &mut h.m,
        Message::Key(KeyEvent::new(KeyCode::Char('k'), KeyModifiers::CONTROL)),
    );
    assert!(matches!(
        &h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::Kill,
            ..
        })
    ));
    // Cancelled: the prompt comes back with its text.
    h.keys("n");
    assert!(
        matches!(&h.m.overlay, Some(Overlay::Input { text, .. }) if text == "tak"),
        "{:?}",
        h.m.overlay
    );
    // Confirmed: force disarm (param2 21196), from the parameter screen's search too.
    h.press(KeyCode::Esc);
    h.keys("p/");
    update(
        &mut h.m,
        Message::Key(KeyEvent::new(KeyCode::Char('k'), KeyModifiers::CONTROL)),
    );
    let c = command_long(&h.keys("y"));
    assert_eq!((c.param1, c.param2), (0.0, 21196.0));
    // On a screen, or over a confirmation, a plain `k` is the kill key.
    h.press(KeyCode::Esc);
    h.keys("a");
    h.keys("k");
    assert!(matches!(
        &h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::Kill,
            ..
        })
    ));
}

fn attitude_at(ms: u32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: ms,
        ..ATTITUDE_DATA::DEFAULT
    })
}

fn landed(state: MavLandedState) -> MavMessage {
    MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
        landed_state: state,
        ..EXTENDED_SYS_STATE_DATA::DEFAULT
    })
}

fn header_line(h: &Harness) -> String {
    let mut term = Terminal::new(TestBackend::new(120, 30)).unwrap();
    term.draw(|f| view(&h.m, f)).unwrap();
    let buf = term.backend().buffer().clone();
    (0..buf.area.width)
        .map(|x| buf[(x, 0)].symbol().to_string())
        .collect()
}

#[test]
fn the_header_counts_down_to_the_vehicles_own_disarm() {
    let mut h = Harness::connected();
    h.vehicle(attitude_at(1_000));
    h.vehicle(landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND));
    h.vehicle(heartbeat(true));
    // COM_DISARM_PRFLT = 10 s (the table's default until the vehicle's value arrives).
    h.vehicle(attitude_at(4_500));
    assert!(
        header_line(&h).contains("DISARMS IN 7 s (no take-off)"),
        "{}",
        header_line(&h)
    );
    h.vehicle(param_value("COM_DISARM_PRFLT", 20.0));
    assert!(
        header_line(&h).contains("DISARMS IN 17 s"),
        "{}",
        header_line(&h)
    );
    // In the air: no countdown. Landed again: COM_DISARM_LAND (2 s) from the touchdown.
    h.vehicle(landed(MavLandedState::MAV_LANDED_STATE_IN_AIR));
    assert!(!header_line(&h).contains("DISARMS"));
    h.vehicle(attitude_at(30_000));
    h.vehicle(landed(MavLandedState::MAV_LANDED_STATE_ON_GROUND));
    h.vehicle(attitude_at(30_600));
    assert!(
        header_line(&h).contains("DISARMS IN 2 s (landed)"),
        "{}",
        header_line(&h)
    );
    h.vehicle(heartbeat(false));
    assert!(!header_line(&h).contains("DISARMS"));
}

#[test]
fn parameter_columns_show_whole_units_at_80_columns() {
    let mut h = Harness::connected();
    h.keys("p/ATT_I_GAIN");
    h.press(KeyCode::Enter);
    let unit = params::Param::ATT_I_GAIN.def().unit;
    let mut term = Terminal::new(TestBackend::new(80, 24)).unwrap();
    term.draw(|f| view(&h.m, f)).unwrap();
    let buf = term.backend().buffer().clone();
    let screen: String = (0..buf.area.height)
        .map(|y| {
            (0..buf.area.width)
                .map(|x| buf[(x, y)].symbol().to_string())
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert!(screen.contains(unit), "unit {unit} cut:\n{screen}");
}

#[test]
fn mission_screen_loads_and_saves_plan_and_wpl_files() {
    let mut h = Harness::connected();
    h.keys("m");
    let plan = include_str!("../../../missions/seed-hover.plan").to_string();
    update(
        &mut h.m,
        Message::FileRead {
            purpose: FilePurpose::MissionLoad,
            path: "missions/seed-hover.plan".into(),
            result: Ok(plan),
        },
    );
    assert_eq!(h.m.mission.items.len(), 3, "{}", h.m.mission.status);
    let save = |h: &mut Harness, name: &str| {
        h.keys("w");
        for _ in 0..h.m.mission.path.len() + 40 {
            h.press(KeyCode::Backspace);
        }
        h.keys(name);
        h.press(KeyCode::Enter)
    };
    // A .plan needs the vehicle's home for its plannedHomePosition.
    assert!(save(&mut h, "out.plan").is_empty());
    h.vehicle(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: 473_977_420,
        longitude: 85_455_940,
        altitude: 488_000,
        ..HOME_POSITION_DATA::DEFAULT
    }));
    for name in ["out.plan", "out.waypoints"] {
        let fx = save(&mut h, name);
        let [Effect::WriteFile { path, contents }] = &fx[..] else {
            panic!("{name}: {fx:?} {}", h.m.mission.status)
        };
        assert_eq!(path, name);
        let back = crate::mission_files::load(contents, name, h.m.vehicle.home.as_ref()).unwrap();
        assert_eq!(back.mission.len(), 3);
        assert!(back
            .wire
            .items
            .iter()
            .take(2)
            .all(|i| link_protocol::mission::formats::is_global(i.frame)));
    }
}

#[test]
fn manual_screen_sends_the_sticks_at_20_hz_and_a_released_key_centres() {
    let mut h = Harness::connected();
    let t0 = h.m.now_us + 1_000_000;
    h.at(t0);
    assert!(h.press(KeyCode::Char('j')).is_empty());
    assert_eq!(h.m.screen, Screen::Manual);
    h.press(KeyCode::Up);
    h.press(KeyCode::Char('w'));
    let mc = |fx: &[Effect]| -> Vec<MANUAL_CONTROL_DATA> {
        sent(fx)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::MANUAL_CONTROL(d) => Some(d),
                _ => None,
            })
            .collect()
    };
    let first = mc(&h.at(t0 + 50_000));
    assert_eq!(first.len(), 1);
    assert_eq!((first[0].x, first[0].z, first[0].y), (500, 750, 0));
    // The runtime's 50 ms frames: one message per frame, none in between.
    assert!(mc(&h.at(t0 + 60_000)).is_empty());
    assert_eq!(mc(&h.at(t0 + 100_000)).len(), 1);
    // No press for 0.6 s: centred (z 500 holds height).
    let later = mc(&h.at(t0 + 700_000));
    assert_eq!((later[0].x, later[0].z), (0, 500));
    // `3` asks for Position with DO_SET_MODE (1, 3, 0).
    let c = command_long(&h.press(KeyCode::Char('3')));
    assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!((c.param1, c.param2, c.param3), (1.0, 3.0, 0.0));
    // Leaving stops the stream; `k` still asks to kill from the manual screen.
    h.press(KeyCode::Esc);
    assert_eq!(h.m.screen, Screen::Main);
    assert!(mc(&h.at(t0 + 800_000)).is_empty());
    h.press(KeyCode::Char('j'));
    h.press(KeyCode::Char('k'));
    assert!(matches!(
        h.m.overlay,
        Some(Overlay::Confirm {
            action: Action::Kill,
            ..
        })
    ));
    // The screen shows the sticks.
    let mut term = Terminal::new(TestBackend::new(100, 30)).unwrap();
    h.m.overlay = None;
    term.draw(|f| view(&h.m, f)).unwrap();
    let text: String = term
        .backend()
        .buffer()
        .content()
        .iter()
        .map(|c| c.symbol())
        .collect();
    assert!(
        text.contains("Manual flight") && text.contains("throttle w/s"),
        "{text}"
    );
}

use crate::log_services::tests::Mem as MemLogs;

/// Runs the vehicle's log server against what the TUI sent, every 4th LOG_DATA lost, ticking
/// 20 ms at a time, until the log screen's transfer ends (at most 60 s of ticks); returns
/// every effect on the way.
fn serve_logs(
    h: &mut Harness,
    server: &mut autopilot::link::log_transfer::LogServer,
    store: &mut MemLogs,
    mut fx: Vec<Effect>,
) -> Vec<Effect> {
    let mut all = Vec::new();
    let mut n = 0usize;
    for _ in 0..3000 {
        let mut replies = Vec::new();
        for m in sent(&fx) {
            server.handle(&m, store, &mut replies);
        }
        all.append(&mut fx);
        if h.m.logs.job.is_none() {
            return all;
        }
        server.poll(store, 40, &mut replies);
        for r in replies {
            n += 1;
            if matches!(r, MavMessage::LOG_DATA(_)) && n.is_multiple_of(4) {
                continue;
            }
            fx.extend(h.vehicle(r));
        }
        let now = h.m.now_us + 20_000;
        h.m.now_us = now;
        fx.extend(h.at(now));
    }
    panic!("the log transfer never finished: {}", h.m.logs.status);
}

#[test]
fn log_screen_lists_downloads_through_loss_plots_and_erases() {
    let mut h = Harness::connected();
    let logs: Vec<Vec<u8>> = [700usize, 23_456]
        .iter()
        .map(|&n| (0..n).map(|i| (i * 7 % 253) as u8).collect())
        .collect();
    let mut store = MemLogs(logs.clone());
    let mut server = autopilot::link::log_transfer::LogServer::new();

    // L opens the screen and lists; the newest log is selected.
    let fx = h.press(KeyCode::Char('L'));
    assert_eq!(h.m.screen, Screen::Logs);
    assert!(sent(&fx)
        .iter()
        .any(|m| matches!(m, MavMessage::LOG_REQUEST_LIST(_))));
    serve_logs(&mut h, &mut server, &mut store, fx);
    assert_eq!(h.m.logs.entries.len(), 2, "{}", h.m.logs.status);
    assert_eq!(h.m.logs.selected, 1);
    let s = screen(&h.m, 80, 24);
    assert!(s.contains("Flight logs on the vehicle: 2"), "{s}");
    assert!(
        s.contains("23456") && s.contains("2026-12-15 05:40:16"),
        "{s}"
    );

    // Enter downloads the selected log: a gauge while it runs, the exact bytes at the end.
    let fx = h.press(KeyCode::Enter);
    assert!(h.m.logs.progress(h.m.now_us).is_some());
    assert!(screen(&h.m, 80, 24).contains("kB/s"));
    let fx = serve_logs(&mut h, &mut server, &mut store, fx);
    let Some(Effect::WriteBytes { path, bytes }) = fx
        .into_iter()
        .find(|e| matches!(e, Effect::WriteBytes { .. }))
    else {
        unreachable!()
    };
    assert_eq!(path, "log_2_2026-12-15-05-40-16.ulg");
    assert!(bytes == logs[1], "{} bytes, not the vehicle's", bytes.len());
    update(
        &mut h.m,
        Message::FileWritten {
            path: path.clone(),
            result: Ok(()),
        },
    );
    assert_eq!(h.m.logs.status, format!("saved {path}"));

    // g plots it off the UI thread; the files come back in a message.
    let fx = h.press(KeyCode::Char('g'));
    assert_eq!(fx, vec![Effect::Plot { log: path.clone() }]);
    assert!(h.press(KeyCode::Char('g')).is_empty(), "one plot at a time");
    update(
        &mut h.m,
        Message::Plotted {
            log: path.clone(),
            result: Ok(vec!["x_plots/attitude.svg".into()]),
        },
    );
    assert!(screen(&h.m, 80, 24).contains("attitude.svg"));

    // e asks, y erases and lists again: the vehicle has none left.
    assert!(h.press(KeyCode::Char('e')).is_empty());
    let fx = h.press(KeyCode::Char('y'));
    assert!(sent(&fx)
        .iter()
        .any(|m| matches!(m, MavMessage::LOG_ERASE(_))));
    serve_logs(&mut h, &mut server, &mut store, fx);
    assert!(h.m.logs.entries.is_empty());
    assert_eq!(h.m.logs.status, "0 log(s) on the vehicle");
}

#[test]
fn setup_screen_starts_calibrations_confirms_esc_and_follows_the_cal_texts() {
    let mut h = Harness::connected();
    h.press(KeyCode::Char('S'));
    assert_eq!(h.m.screen, Screen::Setup);
    // 4: the magnetometer, PREFLIGHT_CALIBRATION param2 = 1.
    let fx = h.press(KeyCode::Char('4'));
    let c = command_long(&fx);
    assert_eq!(c.command, MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION);
    assert_eq!(
        [c.param1, c.param2, c.param5, c.param7],
        [0.0, 1.0, 0.0, 0.0]
    );
    h.vehicle(text(
        MavSeverity::MAV_SEVERITY_INFO,
        "[cal] calibration started: 2 mag",
    ));
    h.vehicle(text(MavSeverity::MAV_SEVERITY_INFO, "[cal] progress <65>"));
    let s = screen(&h.m, 80, 24);
    assert!(s.contains("65 % running"), "{s}");
    h.vehicle(text(
        MavSeverity::MAV_SEVERITY_INFO,
        "[cal] calibration done: mag",
    ));
    assert!(screen(&h.m, 80, 24).contains("100 % done"));
    h.vehicle(ack(
        MavCmd::MAV_CMD_PREFLIGHT_CALIBRATION,
        MavResult::MAV_RESULT_ACCEPTED,
    ));
    // 6: ESC asks first; n sends nothing, y sends param7 = 1.
    assert!(sent(&h.press(KeyCode::Char('6'))).is_empty());
    assert!(matches!(h.m.overlay, Some(Overlay::Confirm { .. })));
    assert!(sent(&h.press(KeyCode::Char('n'))).is_empty());
    h.press(KeyCode::Char('6'));
    let c = command_long(&h.press(KeyCode::Char('y')));
    assert_eq!(c.param7, 1.0);
    // x cancels: all zeros.
    let c = command_long(&h.press(KeyCode::Char('x')));
    assert_eq!(
        [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7],
        [0.0; 7]
    );
}

#[test]
#[allow(deprecated)]
fn mission_screen_shows_the_vehicles_geofence_and_rally_points() {
    let mut h = Harness::new();
    h.vehicle(heartbeat(false));
    let home = link_protocol::GeoOrigin::PX4_SITL_HOME;
    h.m.vehicle.home = Some(home);
    let geo = |seq, command, t, p1: f32, z: f32| {
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq,
            command,
            param1: p1,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x: 473977420 + 180,
            y: 85455940,
            z,
            target_system: 255,
            mission_type: t,
            ..MISSION_ITEM_INT_DATA::DEFAULT
        })
    };
    let count = |t, count| {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: 255,
            mission_type: t,
            ..MISSION_COUNT_DATA::DEFAULT
        })
    };
    let (fence, rally) = (
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
    );
    h.vehicle(count(MavMissionType::MAV_MISSION_TYPE_MISSION, 0));
    // The fence is asked for next, then the rally points.
    let fx = h.vehicle(count(fence, 1));
    assert!(
        matches!(&sent(&fx)[..], [MavMessage::MISSION_REQUEST_INT(r)] if r.mission_type == fence)
    );
    h.vehicle(geo(
        0,
        MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        fence,
        5.0,
        0.0,
    ));
    h.vehicle(count(rally, 1));
    h.vehicle(geo(0, MavCmd::MAV_CMD_NAV_RALLY_POINT, rally, 0.0, 2.0));
    assert!(h.m.mission.job.is_none());
    h.keys("m");
    let s = screen(&h.m, 100, 30);
    for want in [
        "Geofence and rally points",
        "inclusion circle 1: radius 5.0 m at 2.0 m N 0.0 m E of home",
        "rally point 1: 2.0 m N 0.0 m E of home at 2.0 m",
    ] {
        assert!(s.contains(want), "missing {want:?}\n{s}");
    }
}
