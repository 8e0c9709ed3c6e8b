//! `sim-bridge tune --shard K/N` and `tune merge`, through the binary as a batch job runs
//! them: the merged files are byte for byte one run's.

use std::path::{Path, PathBuf};
use std::process::Command;

/// A tiny sweep: 5 points (so the shards are uneven), 2 draws, the pitch step and a hover.
const SWEEP: [&str; 9] = [
    "tune",
    "--lhs",
    "5",
    "--seeds",
    "2",
    "--experiments",
    "pitch,hover",
    "--hover-s",
    "2",
];

fn tune(args: &[&str], env: &[(&str, &str)]) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sim-bridge"));
    cmd.args(args)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("SLURM_ARRAY_TASK_MIN")
        .env_remove("JOB_COMPLETION_INDEX");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "sim-bridge {args:?}: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn sweep_into(dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> String {
    let d = dir.to_str().unwrap();
    let args: Vec<&str> = SWEEP
        .iter()
        .copied()
        .chain(extra.iter().copied())
        .chain(["--out", d])
        .collect();
    tune(&args, env)
}

fn read(p: PathBuf) -> String {
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn two_shards_merged_give_one_runs_files() {
    let root = std::env::temp_dir().join(format!("quadpilot-shards-{}", std::process::id()));
    let (one, s1, s2, merged) = (
        root.join("one"),
        root.join("s1"),
        root.join("s2"),
        root.join("merged"),
    );
    sweep_into(&one, &[], &[]);
    let said = sweep_into(&s1, &["--shard", "1/2"], &[]);
    assert!(said.contains("shard 1/2: points 0..2 of 5"), "{said}");
    // K from Kubernetes' 0-based index.
    let said = sweep_into(&s2, &["--shard", "2"], &[("JOB_COMPLETION_INDEX", "1")]);
    assert!(said.contains("shard 2/2: points 2..5 of 5"), "{said}");
    assert!(
        !s1.join("points.csv").exists(),
        "a shard makes no choice of its own"
    );
    // Merge in either order.
    tune(
        &[
            "tune",
            "merge",
            s2.to_str().unwrap(),
            s1.to_str().unwrap(),
            "--out",
            merged.to_str().unwrap(),
        ],
        &[],
    );
    for name in [
        "points.csv",
        "runs.csv",
        "tune.json",
        "pareto.svg",
        "overshoot.svg",
        "chosen-params.toml",
    ] {
        assert_eq!(
            read(one.join(name)),
            read(merged.join(name)),
            "{name} differs"
        );
    }
    assert_eq!(read(merged.join("points.csv")).lines().count(), 6);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn merge_refuses_a_missing_or_repeated_shard() {
    let root = std::env::temp_dir().join(format!("quadpilot-shards-bad-{}", std::process::id()));
    let s1 = root.join("s1");
    // K from Slurm's array index, counted from the array's first index.
    let said = sweep_into(
        &s1,
        &["--shard", "3"],
        &[
            ("SLURM_ARRAY_TASK_ID", "10"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
        ],
    );
    assert!(said.contains("shard 1/3"), "{said}");
    let merge = |dirs: &[&Path]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_sim-bridge"));
        cmd.args(["tune", "merge"])
            .args(dirs)
            .args(["--out", root.join("m").to_str().unwrap()]);
        let out = cmd.output().unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(merge(&[&s1]).contains("shard 2/3 is missing"));
    assert!(merge(&[&s1, &s1]).contains("shard 1/3 is given twice"));
    assert!(
        !root.join("m").exists(),
        "nothing is written from a refused merge"
    );
    let _ = std::fs::remove_dir_all(&root);
}
