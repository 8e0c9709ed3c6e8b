//! The attitude estimator on the twelve BROAD trials in `shared/data/broad` (eight) and
//! `shared/data/broad-extra` (four; real IMU data with optical truth), with the default
//! configuration: one fixed parameter set for every trial. The tests assert this file's
//! figures (each within [`MARGIN_DEG`]): per trial and the mean with the defaults, per trial
//! and the mean of the leave-one-out and leave-category-out choices; and compare with causal
//! VQF's per-trial figures that `scripts/broad_vqf.py` wrote to `docs/broad_vqf.csv`.
//!
//! `cargo test --release -p autopilot --test broad -- --nocapture` prints the figures.

use autopilot::estimator::metrics::{
    broad_errors, parse_imu_csv, parse_truth_csv, BroadErrors, ImuRow, TruthRow,
};
use autopilot::estimator::{replay, AttitudeEstimator, AttitudeEstimatorConfig};
use std::path::{Path, PathBuf};

/// Madgwick's mean total RMSE on the twelve trials (β = 0.12; `broad-extra/README.md`), deg.
const MADGWICK_MEAN_DEG: f64 = 5.26;

/// How far a run may be above this file's figure, degrees.
const MARGIN_DEG: f64 = 0.05;

/// Total RMSE per trial with the defaults, degrees, in file-name order (01 04 06 10 12 15 21
/// 24 25 28 32 35).
const CLAIM_TOTAL_DEG: [f64; 12] = [
    1.40, 1.25, 3.88, 1.33, 1.62, 2.29, 4.28, 1.37, 1.82, 2.24, 1.36, 0.89,
];
/// ... and their mean.
const CLAIM_MEAN_DEG: f64 = 1.98;
/// Held-out total RMSE per trial under leave-one-out, degrees.
const CLAIM_LOO_DEG: [f64; 12] = [
    1.17, 1.59, 3.75, 1.07, 1.75, 2.01, 4.05, 1.31, 2.04, 2.09, 1.29, 1.27,
];
/// ... and their mean.
const CLAIM_LOO_MEAN_DEG: f64 = 1.95;
/// Held-out total RMSE per trial under leave-category-out, degrees.
const CLAIM_LCO_DEG: [f64; 12] = [
    1.17, 1.59, 3.75, 1.24, 1.63, 2.15, 4.28, 1.31, 2.04, 2.09, 1.29, 1.27,
];
/// ... and their mean.
const CLAIM_LCO_MEAN_DEG: f64 = 1.98;
/// The goal: the mean (with the defaults, and held out) at most this times causal
/// VQF's.
const VQF_RATIO_MEAN: f64 = 0.85;
/// ... and no trial above this times VQF's, except those listed below.
const VQF_RATIO_TRIAL: f64 = 1.2;
/// The trials above [`VQF_RATIO_TRIAL`] × VQF with the defaults (none: the goal is met on
/// every trial). Any other trial there fails the test.
const CLAIM_BEHIND_VQF: &[&str] = &[];

/// The kind of trial, from its name: "disturbed_…" trials are disturbed, "…with_breaks…"
/// ones have rests, the other "…rotation…" ones turn in place, and the rest (translation and
/// the combined trial) move through the room.
fn category(name: &str) -> &'static str {
    let kind = name.split_once('_').map_or(name, |(_, rest)| rest);
    if kind.starts_with("disturbed_") {
        "disturbed"
    } else if kind.contains("with_breaks") {
        "with rests"
    } else if kind.contains("rotation") {
        "rotation"
    } else {
        "translation"
    }
}

/// Causal VQF's total RMSE per trial (name, degrees), from `docs/broad_vqf.csv`.
fn vqf_totals() -> Vec<(String, f64)> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/broad_vqf.csv");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/broad_vqf.py)", path.display()));
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_string(), f[1].parse().unwrap())
        })
        .collect()
}

struct Trial {
    name: String,
    imu: Vec<ImuRow>,
    truth: Vec<TruthRow>,
}

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/broad")
}

/// The four trials kept apart from the first eight, read with them.
fn extra_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/broad-extra")
}

/// The twelve trials, ordered by name (the names start with the trial number).
fn load_trials() -> Vec<Trial> {
    load_from(&[data_dir(), extra_dir()], 12)
}

/// The trials in `dirs`, ordered by name; there must be `expected` of them.
fn load_from(dirs: &[PathBuf], expected: usize) -> Vec<Trial> {
    let mut names: Vec<(PathBuf, String)> = vec![];
    for dir in dirs {
        names.extend(
            std::fs::read_dir(dir)
                .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter_map(|n| {
                    n.strip_suffix(".imu.csv")
                        .map(|n| (dir.clone(), n.to_string()))
                }),
        );
    }
    names.sort_by(|a, b| a.1.cmp(&b.1));
    assert_eq!(
        names.len(),
        expected,
        "BROAD trials (NAME.imu.csv) in {dirs:?}"
    );
    std::thread::scope(|s| {
        let handles: Vec<_> = names
            .iter()
            .map(|(dir, name)| {
                s.spawn(move || {
                    let imu_path = dir.join(format!("{name}.imu.csv"));
                    let truth_path = dir.join(format!("{name}.truth.csv"));
                    let imu =
                        parse_imu_csv(&std::fs::read_to_string(&imu_path).unwrap(), &imu_path)
                            .unwrap();
                    let truth = parse_truth_csv(
                        &std::fs::read_to_string(&truth_path).unwrap(),
                        &truth_path,
                    )
                    .unwrap();
                    Trial {
                        name: name.clone(),
                        imu,
                        truth,
                    }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn run(trial: &Trial, cfg: AttitudeEstimatorConfig) -> BroadErrors {
    broad_errors(&replay(cfg, &trial.imu), &trial.truth).unwrap()
}

/// Runs every trial (two threads) and returns the per-trial errors.
fn run_all(trials: &[Trial], cfg: AttitudeEstimatorConfig) -> Vec<BroadErrors> {
    std::thread::scope(|s| {
        let half = trials.len().div_ceil(2);
        let handles: Vec<_> = trials
            .chunks(half)
            .map(|c| s.spawn(move || c.iter().map(|t| run(t, cfg)).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    })
}

fn mean(errors: &[BroadErrors]) -> BroadErrors {
    let n = errors.len() as f64;
    BroadErrors {
        total_deg: errors.iter().map(|e| e.total_deg).sum::<f64>() / n,
        heading_deg: errors.iter().map(|e| e.heading_deg).sum::<f64>() / n,
        inclination_deg: errors.iter().map(|e| e.inclination_deg).sum::<f64>() / n,
        rows: errors.iter().map(|e| e.rows).sum(),
    }
}

#[test]
fn broad_mean_total_rmse_beats_madgwick() {
    let trials = load_trials();
    let errors = run_all(&trials, AttitudeEstimatorConfig::default());
    let vqf = vqf_totals();
    println!(
        "{:<44} {:>8} {:>8} {:>8} {:>8} {:>6}",
        "trial (RMSE, deg)", "total", "heading", "incl.", "VQF", "ratio"
    );
    let mut behind = vec![];
    for ((t, e), (vqf_name, vqf_deg)) in trials.iter().zip(&errors).zip(&vqf) {
        assert_eq!(vqf_name, &t.name, "docs/broad_vqf.csv is for other trials");
        println!(
            "{:<44} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>6.2}",
            t.name,
            e.total_deg,
            e.heading_deg,
            e.inclination_deg,
            vqf_deg,
            e.total_deg / vqf_deg
        );
        if e.total_deg > VQF_RATIO_TRIAL * vqf_deg {
            behind.push(t.name.as_str());
        }
    }
    let m = mean(&errors);
    let vqf_mean = vqf.iter().map(|(_, v)| v).sum::<f64>() / vqf.len() as f64;
    println!(
        "{:<44} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>6.3}",
        "mean",
        m.total_deg,
        m.heading_deg,
        m.inclination_deg,
        vqf_mean,
        m.total_deg / vqf_mean
    );
    println!("above {VQF_RATIO_TRIAL} x VQF: {behind:?}");
    assert!(
        m.total_deg < MADGWICK_MEAN_DEG,
        "mean total RMSE {:.2}° ≥ {MADGWICK_MEAN_DEG}°",
        m.total_deg
    );
    assert_eq!(errors.len(), CLAIM_TOTAL_DEG.len(), "twelve trials");
    for ((t, e), claim) in trials.iter().zip(&errors).zip(CLAIM_TOTAL_DEG) {
        assert!(
            e.total_deg <= claim + MARGIN_DEG,
            "{}: {:.3}° > {claim}° + {MARGIN_DEG}°",
            t.name,
            e.total_deg
        );
    }
    assert!(
        m.total_deg <= CLAIM_MEAN_DEG + MARGIN_DEG,
        "mean {:.3}° > {CLAIM_MEAN_DEG}° + {MARGIN_DEG}°",
        m.total_deg
    );
    assert!(
        m.total_deg <= VQF_RATIO_MEAN * vqf_mean,
        "mean {:.3}° > {VQF_RATIO_MEAN} × causal VQF's {vqf_mean:.3}°",
        m.total_deg
    );
    let new: Vec<&&str> = behind
        .iter()
        .filter(|n| !CLAIM_BEHIND_VQF.contains(n))
        .collect();
    assert!(new.is_empty(), "above {VQF_RATIO_TRIAL} × VQF: {new:?}");
}

/// Parameter sweep used to choose the defaults; not part of the normal run. Set
/// `BROAD_SWEEP="EKF_TILT_NOISE=0.01,0.02;EKF_HEAD_NOISE=0.05,0.1"` (the full grid is run).
#[test]
#[ignore]
fn broad_sweep() {
    let spec = std::env::var("BROAD_SWEEP").unwrap_or_default();
    let axes: Vec<(String, Vec<f64>)> = spec
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .map(|axis| {
            let (name, values) = axis.split_once('=').expect("NAME=v1,v2");
            (
                name.trim().to_string(),
                values
                    .split(',')
                    .map(|v| v.trim().parse().unwrap())
                    .collect(),
            )
        })
        .collect();
    let trials = load_trials();
    let mut index = vec![0usize; axes.len()];
    loop {
        let mut set = params::ParamSet::default();
        let mut label = String::new();
        for (k, (name, values)) in axes.iter().enumerate() {
            set.set_by_name(name, values[index[k]]).unwrap();
            label.push_str(&format!("{name}={} ", values[index[k]]));
        }
        let errors = run_all(&trials, AttitudeEstimatorConfig::from_params(&set));
        let m = mean(&errors);
        let per: Vec<String> = errors
            .iter()
            .map(|e| format!("{:.2}", e.total_deg))
            .collect();
        println!(
            "{label}| mean {:.3} (head {:.2} incl {:.2}) | {}",
            m.total_deg,
            m.heading_deg,
            m.inclination_deg,
            per.join(" ")
        );
        // Odometer over the grid.
        let mut k = 0;
        loop {
            if k == axes.len() {
                return;
            }
            index[k] += 1;
            if index[k] < axes[k].1.len() {
                break;
            }
            index[k] = 0;
            k += 1;
        }
    }
}

/// The mean total RMSE over the trials with rests spliced in: rests with the field
/// where the body stops, and with the opening rest's field, degrees.
const CLAIM_BREAKS_LOCAL_DEG: f64 = 2.20;
const CLAIM_BREAKS_TABLE_DEG: f64 = 2.10;
/// ... and per trial.
const CLAIM_BREAKS_LOCAL_PER_DEG: [f64; 8] = [1.46, 3.60, 1.56, 2.15, 3.98, 1.48, 2.12, 1.23];
const CLAIM_BREAKS_TABLE_PER_DEG: [f64; 8] = [1.32, 3.67, 1.01, 2.12, 3.98, 1.22, 2.13, 1.32];

/// Motion between spliced rests, s, and each rest's length, s.
const BREAK_EVERY_S: f64 = 20.0;
const BREAK_S: f64 = 20.0;
/// A rest is spliced in only where the body turns slower than this (50 ms mean), rad/s.
const BREAK_SLOW_RAD_S: f64 = 0.2;

/// The trial with a rest of BREAK_S spliced in after every BREAK_EVERY_S of motion, at the
/// next slow moment, as `scripts/broad_breaks.py` builds them: the gyro replays the opening
/// rest (its bias and noise), the accelerometer replays it turned by the truth from the
/// opening rest's attitude to the splice point's, and the magnetometer either holds its
/// 50 ms mean at the splice point plus the opening rest's noise (`table = false`) or
/// replays the opening rest turned the same way (`table = true`). The rests are scored
/// with the splice point's truth.
fn with_breaks(trial: &Trial, table: bool) -> (Vec<ImuRow>, Vec<TruthRow>) {
    use nalgebra::{UnitQuaternion, Vector3};
    let (imu, truth) = (&trial.imu, &trial.truth);
    let n = imu.len();
    let dt = (imu[n - 1].t_s - imu[0].t_s) / (n - 1) as f64;
    let first = truth.iter().position(|t| t.moving).unwrap();
    let last = truth.iter().rposition(|t| t.moving).unwrap();
    let finite = |t: &TruthRow| t.q.coords.iter().all(|v| v.is_finite());
    let rest = &imu[(2.0 / dt) as usize..first - (1.0 / dt) as usize];
    let rest_truth = &truth[(2.0 / dt) as usize..first - (1.0 / dt) as usize];
    let q0 = rest_truth
        .iter()
        .filter(|t| finite(t))
        .fold(nalgebra::Quaternion::new(0.0, 0.0, 0.0, 0.0), |a, t| {
            a + t.q
        });
    let r0 = UnitQuaternion::from_quaternion(q0);
    let mean_mag = rest
        .iter()
        .map(|r| r.imu.mag.unwrap())
        .sum::<Vector3<f64>>()
        / rest.len() as f64;
    let win = (0.05 / dt) as usize;
    let slow = |i: usize| {
        let (a, b) = (i.saturating_sub(win), (i + win).min(n - 1));
        let mean_rate = imu[a..=b]
            .iter()
            .map(|r| r.imu.gyro_rad_s.norm())
            .sum::<f64>()
            / (b - a + 1) as f64;
        mean_rate < BREAK_SLOW_RAD_S
    };
    let n_rest = (BREAK_S / dt) as usize;
    let (mut out_imu, mut out_truth) = (vec![], vec![]);
    let mut next_break = truth[first].t_s + BREAK_EVERY_S;
    for i in 0..n {
        if i > first && i < last && imu[i].t_s >= next_break && slow(i) && finite(&truth[i]) {
            next_break = imu[i].t_s + BREAK_EVERY_S;
            let turn = UnitQuaternion::from_quaternion(truth[i].q).inverse() * r0;
            let local = imu[i - win..=i + win]
                .iter()
                .map(|r| r.imu.mag.unwrap())
                .sum::<Vector3<f64>>()
                / (2 * win + 1) as f64;
            for k in 0..n_rest {
                let r = &rest[k % rest.len()].imu;
                let m = r.mag.unwrap();
                out_imu.push(autopilot::ImuSample {
                    gyro_rad_s: r.gyro_rad_s,
                    accel_m_s2: turn * r.accel_m_s2,
                    mag: Some(if table {
                        turn * m
                    } else {
                        local + m - mean_mag
                    }),
                });
                out_truth.push(truth[i]);
            }
        }
        out_imu.push(imu[i].imu);
        out_truth.push(truth[i]);
    }
    let rows = out_imu
        .into_iter()
        .enumerate()
        .map(|(k, imu)| ImuRow {
            t_s: k as f64 * dt,
            imu,
        })
        .collect();
    (rows, out_truth)
}

/// The shared eight with long rests spliced in: the means and every trial at most this
/// file's figures. Causal VQF's figures on the same data come from `scripts/broad_vqf.py`'s twin,
/// `scripts/broad_breaks.py`.
#[test]
fn broad_with_breaks() {
    // The shared eight: the claims below are theirs (trial 04 has real rests).
    let trials = load_from(&[data_dir()], 8);
    for (table, claim, per_claim) in [
        (false, CLAIM_BREAKS_LOCAL_DEG, CLAIM_BREAKS_LOCAL_PER_DEG),
        (true, CLAIM_BREAKS_TABLE_DEG, CLAIM_BREAKS_TABLE_PER_DEG),
    ] {
        let totals: Vec<f64> = std::thread::scope(|s| {
            let handles: Vec<_> = trials
                .chunks(trials.len().div_ceil(2))
                .map(|c| {
                    s.spawn(move || {
                        c.iter()
                            .map(|t| {
                                let (imu, truth) = with_breaks(t, table);
                                let cfg = AttitudeEstimatorConfig::default();
                                broad_errors(&replay(cfg, &imu), &truth).unwrap().total_deg
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap())
                .collect()
        });
        let m = totals.iter().sum::<f64>() / totals.len() as f64;
        let per: Vec<String> = totals.iter().map(|v| format!("{v:.2}")).collect();
        let kind = if table {
            "opening-rest field"
        } else {
            "local field"
        };
        println!("with breaks ({kind}): mean {m:.3} | {}", per.join(" "));
        assert!(
            m <= claim + MARGIN_DEG,
            "with breaks ({kind}): mean {m:.3}° > {claim}° + {MARGIN_DEG}°"
        );
        for ((t, v), c) in trials.iter().zip(&totals).zip(per_claim) {
            assert!(
                *v <= c + MARGIN_DEG,
                "{} with breaks ({kind}): {v:.3}° > {c}° + {MARGIN_DEG}°",
                t.name
            );
        }
    }
}

/// The grid searched by the held-out choices: the steady-field mechanism's trust and two of
/// its tolerances, which every kind of trial informs (each has steady and uneven stretches);
/// the other parameters are set from the sensor's data sheet and the flight case.
const LOO_GRID: [(&str, &[f64]); 3] = [
    ("EKF_HEAD_STEADY", &[0.07, 0.1, 0.14]),
    ("EKF_STEADY_NORM", &[0.015, 0.02]),
    ("EKF_STEADY_DIP", &[1.0, 1.5]),
];

/// Held-out parameter choice: for each trial, the grid point with the best mean on the
/// trials `train(k, j)` allows, and that point's score on trial k. Leave-one-out trains on
/// the other eleven; leave-category-out on the trials of the other kinds ([`category`]).
/// About 20 s on 2 cores (12 grid points × 12 trials, run once for both).
#[test]
fn broad_leave_one_out() {
    let trials = load_trials();
    let mut points: Vec<Vec<f64>> = vec![vec![]];
    for (_, values) in LOO_GRID {
        points = points
            .iter()
            .flat_map(|p| {
                values.iter().map(move |v| {
                    let mut p = p.clone();
                    p.push(*v);
                    p
                })
            })
            .collect();
    }
    let results: Vec<(Vec<f64>, Vec<f64>)> = points
        .into_iter()
        .map(|p| {
            let mut set = params::ParamSet::default();
            for ((name, _), v) in LOO_GRID.iter().zip(&p) {
                set.set_by_name(name, *v).unwrap();
            }
            let errors = run_all(&trials, AttitudeEstimatorConfig::from_params(&set));
            (p, errors.iter().map(|e| e.total_deg).collect())
        })
        .collect();
    let names: Vec<&str> = LOO_GRID.iter().map(|(n, _)| *n).collect();
    let vqf = vqf_totals();
    let vqf_mean = vqf.iter().map(|(_, v)| v).sum::<f64>() / vqf.len() as f64;
    let kinds: Vec<&str> = trials.iter().map(|t| category(&t.name)).collect();
    for (kind, n) in [
        ("rotation", 2),
        ("with rests", 1),
        ("translation", 4),
        ("disturbed", 5),
    ] {
        assert_eq!(kinds.iter().filter(|k| **k == kind).count(), n, "{kind}");
    }
    let held_out = |train: &dyn Fn(usize, usize) -> bool| -> Vec<(f64, Vec<f64>)> {
        (0..trials.len())
            .map(|k| {
                let score = |r: &(Vec<f64>, Vec<f64>)| {
                    r.1.iter()
                        .enumerate()
                        .filter(|(j, _)| train(k, *j))
                        .map(|(_, e)| e)
                        .sum::<f64>()
                };
                let best = results
                    .iter()
                    .min_by(|a, b| score(a).total_cmp(&score(b)))
                    .unwrap();
                (best.1[k], best.0.clone())
            })
            .collect()
    };
    let loo = held_out(&|k, j| j != k);
    let lco = held_out(&|k, j| kinds[j] != kinds[k]);
    println!(
        "held-out trial: chosen {} -> leave-one-out | chosen -> leave-category-out (causal VQF)",
        names.join(", ")
    );
    let mut over = vec![];
    for (k, trial) in trials.iter().enumerate() {
        let (vqf_name, vqf_deg) = &vqf[k];
        assert_eq!(
            vqf_name, &trial.name,
            "docs/broad_vqf.csv is for other trials"
        );
        println!(
            "{:<44} {:<12} {:?} -> {:.2} | {:?} -> {:.2} ({vqf_deg:.2})",
            trial.name, kinds[k], loo[k].1, loo[k].0, lco[k].1, lco[k].0
        );
        for (what, v, claim) in [
            ("leave-one-out", loo[k].0, CLAIM_LOO_DEG[k]),
            ("leave-category-out", lco[k].0, CLAIM_LCO_DEG[k]),
        ] {
            if v > claim + MARGIN_DEG {
                over.push(format!(
                    "{}: {what} {v:.3}° > {claim}° + {MARGIN_DEG}°",
                    trial.name
                ));
            }
        }
    }
    let mean_of = |v: &[(f64, Vec<f64>)]| v.iter().map(|(e, _)| e).sum::<f64>() / v.len() as f64;
    let (m_loo, m_lco) = (mean_of(&loo), mean_of(&lco));
    println!(
        "mean leave-one-out {m_loo:.3} ({:.3} x VQF), leave-category-out {m_lco:.3} ({:.3} x VQF); causal VQF {vqf_mean:.3}",
        m_loo / vqf_mean,
        m_lco / vqf_mean
    );
    assert!(over.is_empty(), "{}", over.join("; "));
    assert!(
        m_loo <= CLAIM_LOO_MEAN_DEG + MARGIN_DEG,
        "mean leave-one-out {m_loo:.3}° > {CLAIM_LOO_MEAN_DEG}° + {MARGIN_DEG}°"
    );
    assert!(
        m_lco <= CLAIM_LCO_MEAN_DEG + MARGIN_DEG,
        "mean leave-category-out {m_lco:.3}° > {CLAIM_LCO_MEAN_DEG}° + {MARGIN_DEG}°"
    );
    assert!(
        m_loo <= VQF_RATIO_MEAN * vqf_mean,
        "mean leave-one-out {m_loo:.3}° > {VQF_RATIO_MEAN} × causal VQF's {vqf_mean:.3}°"
    );
}

/// Writes `t, signed heading error (deg), inclination error (deg), mag used, at rest, bias
/// (deg/s)` per row to `$BROAD_DUMP/NAME.csv`, for looking at where the error comes from.
#[test]
#[ignore]
fn broad_dump() {
    let Ok(dir) = std::env::var("BROAD_DUMP") else {
        return;
    };
    let trials = load_trials();
    for trial in &trials {
        let mut set = params::ParamSet::default();
        for kv in std::env::var("BROAD_PARAMS")
            .unwrap_or_default()
            .split(',')
            .filter(|s| !s.is_empty())
        {
            let (k, v) = kv.split_once('=').unwrap();
            set.set_by_name(k, v.parse().unwrap()).unwrap();
        }
        let mut est = AttitudeEstimator::new(AttitudeEstimatorConfig::from_params(&set));
        let mut text = String::from("t,head,incl,mag,rest,bx,by,bz,moving,rate,sh\n");
        let mut last_t = trial.imu[0].t_s;
        for (row, truth) in trial.imu.iter().zip(&trial.truth) {
            let q = est.update(&row.imu, row.t_s - last_t);
            last_t = row.t_s;
            let e = q.into_inner() * truth.q.conjugate();
            let e = if e.w < 0.0 { -e } else { e };
            let (_, _, incl) = autopilot::estimator::metrics::attitude_errors_rad(&q, &truth.q);
            let b = est.gyro_bias() * 57.29578;
            text.push_str(&format!(
                "{},{:.3},{:.3},{},{},{:.4},{:.4},{:.4},{},{:.3},{:.3}\n",
                row.t_s,
                (2.0 * e.k.atan2(e.w)).to_degrees(),
                incl.to_degrees(),
                est.mag_used() as u8,
                est.at_rest() as u8,
                b.x,
                b.y,
                b.z,
                truth.moving as u8,
                est.rate_rad_s().norm().to_degrees(),
                est.attitude_sigma_rad().z.to_degrees()
            ));
        }
        std::fs::write(Path::new(&dir).join(format!("{}.csv", trial.name)), text).unwrap();
    }
}

/// The `autopilot estimate` command on one trial: one output row per input row, the metric
/// printed with `--truth`, and a bad row named by file and line with a non-zero exit.
#[test]
fn estimate_command_replays_a_trial() {
    let dir = data_dir();
    let trial = "10_undisturbed_slow_translation_A";
    let imu = dir.join(format!("{trial}.imu.csv"));
    if !imu.exists() {
        return;
    }
    let out = std::env::temp_dir().join(format!("broad-estimate-{}.csv", std::process::id()));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_autopilot"))
        .arg("estimate")
        .arg(&imu)
        .arg(&out)
        .arg("--truth")
        .arg(dir.join(format!("{trial}.truth.csv")))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("total") && stdout.contains("heading"),
        "{stdout}"
    );
    let written = std::fs::read_to_string(&out).unwrap();
    let input_rows = std::fs::read_to_string(&imu).unwrap().lines().count();
    assert_eq!(written.lines().count(), input_rows);
    assert_eq!(written.lines().next(), Some("t,qw,qx,qy,qz"));

    let bad = std::env::temp_dir().join(format!("broad-bad-{}.csv", std::process::id()));
    std::fs::write(
        &bad,
        "t,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,-9.8,1,2,3\n0.01,0,0,0\n",
    )
    .unwrap();
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_autopilot"))
        .arg("estimate")
        .arg(&bad)
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(
        stderr.contains(&format!("{}:3: 4 columns, expected 10", bad.display())),
        "{stderr}"
    );
    // The earlier output is left alone by the failed run.
    assert_eq!(std::fs::read_to_string(&out).unwrap(), written);
    let _ = std::fs::remove_file(&out);
    let _ = std::fs::remove_file(&bad);
}
