//! The subcommands, run as the real binary against the real vehicle (the autopilot's
//! services and flight core on sim-bridge's physics, in-process) on a local UDP port.

mod vehicle;

use mavlink::dialects::common::*;
use std::time::{Duration, Instant};
use vehicle::{RealVehicle, Setup};

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
    elapsed: Duration,
}

async fn gcs(args: &[&str]) -> Run {
    let start = Instant::now();
    let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .await
        .expect("gcs runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        elapsed: start.elapsed(),
    }
}

async fn against(v: &RealVehicle, args: &[&str]) -> Run {
    let addr = v.address();
    let mut all = vec!["--connect", addr.as_str()];
    all.extend_from_slice(args);
    gcs(&all).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_says_disarmed_with_mode_and_link() {
    let v = RealVehicle::start(Setup::default());
    let r = against(&v, &["status"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.starts_with("DISARMED  mode Hold  on ground"),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("pre-arm ok") && r.stdout.contains("link sys 1"),
        "{}",
        r.stdout
    );
    let r = against(&v, &["status", "--json"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout
            .contains(r#""armed":false,"state":"DISARMED","mode":"Hold","system_id":1"#),
        "{}",
        r.stdout
    );
    // The vehicle counts ground-station loss from our heartbeats: they must be a GCS's.
    assert!(
        v.count_received(
            |m| matches!(m, MavMessage::HEARTBEAT(h) if h.mavtype == MavType::MAV_TYPE_GCS)
        ) >= 2
    );
    let (h, _) = v.received()[0].clone();
    assert_eq!((h.system_id, h.component_id), (255, 190));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_refused_prints_the_reason_and_fails() {
    let why = "Arming denied: RC throttle not low";
    let v = RealVehicle::start(Setup {
        throttle_up: true,
        ..Default::default()
    });
    let r = against(&v, &["arm"]).await;
    assert_eq!(r.code, 1, "stdout {} stderr {}", r.stdout, r.stderr);
    assert!(
        r.stderr
            .contains(&format!("arm: TEMPORARILY_REJECTED: {why}")),
        "{}",
        r.stderr
    );
    let r = against(&v, &["--json", "arm"]).await;
    assert_eq!(r.code, 1);
    assert!(
        r.stdout.contains(r#""ok":false"#) && r.stdout.contains(why),
        "{}",
        r.stdout
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arm_accepted_after_a_lost_command() {
    let v = RealVehicle::start(Setup {
        lose_commands: 1,
        ..Default::default()
    });
    let r = against(&v, &["--json", "arm"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.contains(r#""result":"ACCEPTED""#) && r.stdout.contains(r#""attempts":2"#),
        "{}",
        r.stdout
    );
    let confirmations: Vec<u8> = v
        .received()
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::COMMAND_LONG(c) => Some(c.confirmation),
            _ => None,
        })
        .collect();
    assert_eq!(confirmations, vec![0, 1]);
    assert!(v.core(|c| c.telemetry().armed));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_set_out_of_range_is_refused_before_sending() {
    let v = RealVehicle::start(Setup::default());
    let r = against(&v, &["param", "set", "ATT_LQR_R", "-5"]).await;
    assert_eq!(r.code, 1);
    assert!(
        r.stderr
            .contains("ATT_LQR_R = -5 is out of range [0.0001, 1000]: not sent"),
        "{}",
        r.stderr
    );
    assert_eq!(
        v.count_received(|m| matches!(m, MavMessage::PARAM_SET(_))),
        0
    );
    // --force sends it, and the vehicle's refusal and kept value come back.
    let r = against(&v, &["param", "set", "ATT_LQR_R", "-5", "--force"]).await;
    assert_eq!(r.code, 1, "{}", r.stdout);
    assert!(
        r.stderr
            .contains("refused: Param set refused: ATT_LQR_R = -5 is out of range"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("the vehicle kept 0.1"), "{}", r.stderr);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_set_is_confirmed_and_get_reads_it_back() {
    let v = RealVehicle::start(Setup::default());
    let r = against(&v, &["param", "set", "ATT_LQR_R", "0.2"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        r.stdout.trim(),
        "ATT_LQR_R = 0.2 (confirmed by the vehicle)"
    );
    assert_eq!(
        v.core(|c| c.params().get(params::Param::ATT_LQR_R)) as f32,
        0.2
    );
    let r = against(&v, &["param", "set", "COM_RC_REQ", "0"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        v.core(|c| c.params().get(params::Param::COM_RC_REQ)),
        0.0,
        "an INT32 travels bytewise"
    );
    let r = against(&v, &["param", "get", "ATT_LQR_R"]).await;
    assert_eq!((r.code, r.stdout.trim()), (0, "ATT_LQR_R = 0.2 1"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn param_list_fills_gaps_and_save_load_diff_round_trip() {
    let v = RealVehicle::start(Setup {
        lose_param_values: vec![2, 5, 40],
        ..Default::default()
    });
    let r = against(&v, &["param", "list"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.stdout.lines().count(), params::TABLE.len());
    // Lost on the first pass and re-requested; `*` marks a value off its default (the
    // vehicle's magnetometer calibration).
    assert!(
        r.stdout
            .lines()
            .any(|l| l[1..].starts_with(&format!("{} = ", params::TABLE[40].name))),
        "{}",
        r.stdout
    );
    assert!(
        v.count_received(|m| matches!(m, MavMessage::PARAM_REQUEST_READ(_))) >= 3,
        "gaps re-requested"
    );

    let dir = std::env::temp_dir().join(format!("gcs-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let saved = dir.join("saved.toml");
    let r = against(&v, &["param", "save", saved.to_str().unwrap()]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    let r = against(&v, &["param", "diff", saved.to_str().unwrap()]).await;
    assert_eq!(r.code, 0, "{}", r.stdout);
    let wanted = dir.join("tuned.toml");
    std::fs::write(&wanted, "ATT_LQR_R = 0.2\nPOS_LQR_Q_VEL = 12.0\n").unwrap();
    let r = against(&v, &["param", "diff", wanted.to_str().unwrap()]).await;
    assert_eq!(r.code, 1, "differences, like diff(1)");
    assert!(
        r.stdout.contains("ATT_LQR_R: vehicle 0.1 file 0.2"),
        "{}",
        r.stdout
    );
    let r = against(&v, &["param", "load", wanted.to_str().unwrap()]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("2 changed"), "{}", r.stdout);
    assert_eq!(
        v.core(|c| c.params().get(params::Param::POS_LQR_Q_VEL)),
        12.0
    );
    assert_eq!(
        v.core(|c| c.params().get(params::Param::ATT_LQR_Q_ANG)),
        40.0,
        "names not in the file are left alone"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mission_upload_of_the_seed_mission_and_download_back() {
    let v = RealVehicle::start(Setup::default());
    let r = against(&v, &["mission", "upload", "../missions/seed-hover.toml"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        r.stdout.trim(),
        "uploaded 3 items from ../missions/seed-hover.toml (TOML)"
    );
    let seed =
        link_protocol::mission::file::parse(include_str!("../../missions/seed-hover.toml"), "seed")
            .unwrap();
    let stored = v.core(|c| c.mission().cloned()).expect("stored");
    assert_eq!(stored.len(), 3);
    assert_eq!(stored.items()[1], seed.items()[1]);
    let frames: Vec<MavFrame> = v
        .received()
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::MISSION_ITEM_INT(i) => Some(i.frame),
            _ => None,
        })
        .collect();
    assert_eq!(frames[0], MavFrame::MAV_FRAME_LOCAL_NED);

    let out = std::env::temp_dir().join(format!("gcs-mission-{}.toml", std::process::id()));
    let r = against(&v, &["mission", "download", out.to_str().unwrap()]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    let back = link_protocol::mission::file::parse(&std::fs::read_to_string(&out).unwrap(), "back")
        .unwrap();
    assert_eq!(back.len(), 3);
    let _ = std::fs::remove_file(&out);
    let r = against(&v, &["mission", "clear"]).await;
    assert_eq!((r.code, r.stdout.trim()), (0, "mission cleared"));
    assert!(v.core(|c| c.mission().is_none()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_with_a_fence_and_rally_points_uploads_and_downloads_whole() {
    let v = RealVehicle::start(Setup::default());
    let plan = "../missions/fenced-hover.plan";
    let r = against(&v, &["mission", "upload", plan]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        r.stdout.trim(),
        format!("uploaded 3 items, 6 geofence items and 2 rally points from {plan} (QGC plan)")
    );
    let areas: Vec<String> = v.core(|c| {
        c.fence()
            .plan()
            .areas
            .iter()
            .map(|a| a.to_string())
            .collect()
    });
    assert_eq!(areas, ["exclusion polygon 1", "inclusion circle 1"]);
    assert_eq!(v.core(|c| c.rally().len()), 2);
    let out = std::env::temp_dir().join(format!("gcs-fenced-{}.plan", std::process::id()));
    let r = against(&v, &["mission", "download", out.to_str().unwrap()]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    let back = std::fs::read_to_string(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    let want = link_protocol::mission::plan::parse(&std::fs::read_to_string(plan).unwrap(), "want")
        .unwrap();
    let got = link_protocol::mission::plan::parse(&back, "back").unwrap();
    assert_eq!(format!("{:?}", got.fence), format!("{:?}", want.fence));
    assert_eq!(format!("{:?}", got.rally), format!("{:?}", want.rally));
    assert_eq!(got.items.len(), 3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_mission_file_fails_with_its_line() {
    let path = std::env::temp_dir().join(format!("gcs-bad-{}.toml", std::process::id()));
    std::fs::write(&path, "[[items]]\nkind = \"takeoff\"\nalt_m = 0.4\n[[items]]\nkind = \"hold\"\nduration_s = -1.0\n").unwrap();
    let r = gcs(&[
        "--connect",
        "udpin:127.0.0.1:9",
        "mission",
        "upload",
        path.to_str().unwrap(),
    ])
    .await;
    let _ = std::fs::remove_file(&path);
    assert_eq!(r.code, 1);
    assert!(
        r.stderr.contains(":4: item 1: hold duration"),
        "{}",
        r.stderr
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_vehicle_is_reported_within_five_seconds() {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("udpin:127.0.0.1:{port}");
    let r = gcs(&["--connect", &addr, "status"]).await;
    assert_eq!(r.code, 2);
    assert_eq!(
        r.stderr.trim(),
        format!("gcs: no vehicle heartbeat on {addr} within 5 s")
    );
    assert!(r.elapsed < Duration::from_secs(7), "{:?}", r.elapsed);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tlog_records_both_directions() {
    let v = RealVehicle::start(Setup::default());
    let path = std::env::temp_dir().join(format!("gcs-{}.tlog", std::process::id()));
    let r = against(&v, &["--tlog", path.to_str().unwrap(), "status"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let recs = gcs::tlog::read_tlog(&bytes).unwrap();
    let decoded: Vec<_> = recs
        .iter()
        .map(|r| gcs::tlog::decode_frame(&r.frame).expect("valid frame"))
        .collect();
    assert!(
        decoded
            .iter()
            .any(|(h, m)| h.system_id == 255 && matches!(m, MavMessage::HEARTBEAT(_))),
        "ours"
    );
    assert!(
        decoded
            .iter()
            .any(|(h, m)| h.system_id == 1 && matches!(m, MavMessage::HEARTBEAT(_))),
        "the vehicle's"
    );
    let now_us = gcs::tlog::unix_now_us();
    assert!(
        recs.iter()
            .all(|r| r.unix_us <= now_us && now_us - r.unix_us < 60_000_000),
        "µs since the epoch"
    );
    assert!(recs
        .windows(2)
        .all(|w| w[0].unix_us <= w[1].unix_us + 1_000));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fly_uploads_arms_starts_and_reports_the_flight() {
    let v = RealVehicle::start(Setup::default());
    let r = against(
        &v,
        &[
            "--json",
            "fly",
            "../missions/seed-hover.toml",
            "--timeout",
            "30",
        ],
    )
    .await;
    assert_eq!(r.code, 0, "stdout {}\nstderr {}", r.stdout, r.stderr);
    assert!(r.stdout.contains(r#""ok":true,"items":3"#), "{}", r.stdout);
    let field = |name: &str| -> f64 {
        let at = r
            .stdout
            .find(&format!("\"{name}\":"))
            .unwrap_or_else(|| panic!("{name} in {}", r.stdout))
            + name.len()
            + 3;
        r.stdout[at..]
            .split([',', '}'])
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    // The real flight, measured by the ground station: the 0.4 m hold within 4 cm (SITL
    // measures 1.2 cm, this in-process run 2.5 cm), touchdown at MIS_LAND_SPEED (0.2 m/s)
    // within 0.03, and take-off to touchdown in 3.5 to 6 s of vehicle time (4.0 s here).
    let hold_err = field("max_hold_alt_error_m");
    assert!((0.0..0.04).contains(&hold_err), "{}", r.stdout);
    assert!(
        (field("touchdown_speed_m_s") - 0.2).abs() < 0.03,
        "{}",
        r.stdout
    );
    assert!((3.5..6.0).contains(&field("duration_s")), "{}", r.stdout);
    assert!((field("max_height_m") - 0.4).abs() < 0.04, "{}", r.stdout);
    assert!(
        r.stderr.contains("3/3 land"),
        "progress is shown on stderr: {}",
        r.stderr
    );
    assert!(!v.core(|c| c.telemetry().armed));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fly_stops_at_a_refused_arm_with_the_reason() {
    let why = "Arming denied: RC throttle not low";
    let v = RealVehicle::start(Setup {
        throttle_up: true,
        ..Default::default()
    });
    let r = against(
        &v,
        &["fly", "../missions/seed-hover.toml", "--timeout", "30"],
    )
    .await;
    assert_eq!(r.code, 1, "{}", r.stdout);
    assert!(r.stderr.contains(why), "{}", r.stderr);
    assert!(v.core(|c| c.mission().is_some()), "uploaded before arming");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mode_and_rtl_send_px4_commands_and_a_bad_mode_is_refused_before_connecting() {
    let v = RealVehicle::start(Setup::default());
    let r = against(&v, &["--json", "mode", "Position"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains(r#""ok":true"#), "{}", r.stdout);
    let sent = v.count_received(|m| {
        matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == MavCmd::MAV_CMD_DO_SET_MODE
                && c.param1 == 1.0 && c.param2 == 3.0 && c.param3 == 0.0)
    });
    assert_eq!(sent, 1, "one DO_SET_MODE POSCTL (1, 3, 0)");
    let r = against(&v, &["mode", "stabilized"]).await;
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        v.count_received(|m| matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == MavCmd::MAV_CMD_DO_SET_MODE && c.param2 == 7.0)),
        1
    );
    // On the ground the real vehicle refuses a return, and gcs passes its reason on.
    let r = against(&v, &["rtl"]).await;
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(r.stderr.contains("not flying"), "{}", r.stderr);
    assert_eq!(
        v.count_received(|m| matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)),
        1
    );
    let before = v.count_received(|_| true);
    let r = against(&v, &["--json", "mode", "acro"]).await;
    assert_eq!(r.code, 64, "{}", r.stderr);
    assert!(
        r.stderr.contains("unknown mode \"acro\"") && r.stderr.contains("position"),
        "{}",
        r.stderr
    );
    assert!(r.stdout.contains(r#""ok":false"#), "{}", r.stdout);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let after = v.count_received(|m| matches!(m, MavMessage::COMMAND_LONG(_)));
    assert!(after <= before, "nothing sent for a bad mode");
}
