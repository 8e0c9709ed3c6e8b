//! The SITL in lockstep, both processes: `sim-bridge --mission missions/seed-hover.toml
//! --speedup max` (the report's altitude mission, through shared memory). Each sample is
//! the run's own wall time, excluding process start-up, scaled to 10 s of simulated flight:
//! 100 ms here is 100x real time. Needs the autopilot built beside sim-bridge
//! (`cargo build --release -p autopilot`).

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// One seed mission's speed, × real time, from its summary line. The speed, not the wall
/// time: the line gives the wall time to 1 ms, a seventieth of a 70 ms run.
fn seed_mission(sim_bridge: &Path, mission: &Path, log_dir: &Path) -> f64 {
    let out = Command::new(sim_bridge)
        .args(["--speedup", "max", "--mission"])
        .arg(mission)
        .arg("--log-dir")
        .arg(log_dir)
        .output()
        .expect("run sim-bridge");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("mission complete:"))
        .unwrap_or_else(|| {
            panic!(
                "no summary line: {text}{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    // "mission complete: sim 10.87 s, wall 0.07 s, 155.3x real time, ..."
    let speed = line
        .split(", ")
        .find_map(|f| f.strip_suffix("x real time"))
        .unwrap_or_else(|| panic!("no speed in: {line}"));
    speed
        .parse()
        .unwrap_or_else(|e| panic!("speed {speed:?} in {line:?}: {e}"))
}

fn sitl(c: &mut Criterion) {
    let sim_bridge = Path::new(env!("CARGO_BIN_EXE_sim-bridge"));
    let autopilot = sim_bridge.with_file_name("autopilot");
    assert!(
        autopilot.exists(),
        "{} is missing: cargo build --release -p autopilot first",
        autopilot.display()
    );
    let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("../missions/seed-hover.toml");
    // Each run's flight log (~0.4 MB) goes here, not into the checkout, and is removed.
    let log_dir = std::env::temp_dir().join(format!("sitl-bench-logs-{}", std::process::id()));
    let mut group = c.benchmark_group("sitl");
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .measurement_time(Duration::from_secs(3));
    group.bench_function("seed_mission_per_10s", |b| {
        b.iter_custom(|iters| {
            (0..iters)
                .map(|_| {
                    let speed = seed_mission(sim_bridge, &mission, &log_dir);
                    let _ = std::fs::remove_dir_all(&log_dir);
                    Duration::from_secs_f64(10.0 / speed)
                })
                .sum()
        })
    });
    group.finish();
}

criterion_group!(benches, sitl);
criterion_main!(benches);
