//! The `autopilot` binary's refusals: clear messages, non-zero exits, no panics.

use std::process::Command;

fn autopilot(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autopilot"))
        .args(args)
        .output()
        .expect("run autopilot");
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    (out.status.success(), text)
}

#[test]
fn hal_pi_off_a_pi_fails_cleanly() {
    let dir = std::env::temp_dir().join(format!("ap-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let params = dir.join("p.toml");
    let pins = concat!(env!("CARGO_MANIFEST_DIR"), "/../params/pi-pins.toml");
    let (ok, text) = autopilot(&[
        "--hal",
        "pi",
        "--pins",
        pins,
        "--params",
        params.to_str().unwrap(),
        "--gcs-bind",
        "udpin:127.0.0.1:0",
        "--api-bind",
        "udpin:127.0.0.1:0",
    ]);
    assert!(!ok, "{text}");
    assert!(
        text.contains("Raspberry Pi") && !text.contains("panicked"),
        "{text}"
    );
}

#[test]
fn sim_without_simulator_names_the_address() {
    let (ok, text) = autopilot(&[
        "--hal",
        "sim",
        "--sim",
        "tcpout:127.0.0.1:1",
        "--gcs-bind",
        "udpin:127.0.0.1:0",
        "--api-bind",
        "udpin:127.0.0.1:0",
        "--params",
        "/nonexistent-dir/p.toml",
    ]);
    assert!(!ok && text.contains("127.0.0.1:1"), "{text}");
}

#[test]
fn nothing_to_do_is_explained() {
    let (ok, text) = autopilot(&[]);
    assert!(!ok && text.contains("--hal"), "{text}");
}
