//! `hal::pi::run` on a machine that is not a Raspberry Pi returns a clear error, with no
//! panic; a bad pin map is refused before any hardware is touched.

use autopilot::hal::pi::{run, PiOptions};
use std::path::PathBuf;

fn example_pins() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../params/pi-pins.toml"
    ))
}

fn on_a_pi() -> bool {
    std::fs::read_to_string("/proc/device-tree/model").is_ok_and(|m| m.contains("Raspberry Pi"))
}

#[test]
fn off_a_pi_run_is_a_clear_error() {
    if on_a_pi() {
        eprintln!("skipped: this machine is a Raspberry Pi and would start flying");
        return;
    }
    let opts = PiOptions {
        pin_map: example_pins(),
        gcs: "udpout:192.168.1.10:14550".into(),
        ..PiOptions::default()
    };
    let result = std::panic::catch_unwind(|| run(opts)).expect("run must not panic");
    let text = format!("{:#}", result.expect_err("not a Pi"));
    eprintln!("run() off a Pi: {text}");
    #[cfg(feature = "pi")]
    assert!(
        text.contains("cannot open the Raspberry Pi's GPIO") && text.contains("/dev/gpiomem"),
        "{text}"
    );
    #[cfg(not(feature = "pi"))]
    assert!(text.contains("--features pi"), "{text}");
}

#[test]
fn the_reports_pin_table_is_refused_before_any_hardware() {
    let path = std::env::temp_dir().join(format!("report-table-3-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        "[imu]\nbus = \"i2c\"\n[rc]\npins = [17, 27, 22, 18, 11]\n[lidar]\npin = 7\n[motors]\ndriver = \"gpio\"\npins = [10, 9, 25, 11]\n",
    )
    .unwrap();
    let err = run(PiOptions {
        pin_map: path.clone(),
        ..PiOptions::default()
    })
    .unwrap_err();
    let _ = std::fs::remove_file(&path);
    let text = format!("{err:#}");
    assert!(
        text.contains("GPIO 11 is used twice: RC channel 5 (arm/kill) and motor 4"),
        "{text}"
    );
}

#[test]
fn a_bad_ground_station_address_is_refused() {
    let err = run(PiOptions {
        pin_map: example_pins(),
        gcs: "192.168.1.10".into(),
        ..PiOptions::default()
    })
    .unwrap_err();
    assert!(format!("{err:#}").contains("udpout:HOST:PORT"), "{err:#}");
}
