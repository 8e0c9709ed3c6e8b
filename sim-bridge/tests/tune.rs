//! `sim-bridge tune` against direct runs of the same experiments, and the fast attitude
//! solve (ATT_LQR_SOLVE = 1) against the exact one in those experiments.

use params::{ParamSet, Vehicle};
use sim_bridge::experiments::{
    gust_in, hover_in, pitch_step_in, position_step_in, yaw_step_in, Setup,
};
use sim_bridge::tune::{
    self, draws, run_sweep, write_outputs, Axis, ExperimentSet, Sampling, Sweep,
};
use std::collections::HashMap;

/// Reads a CSV written by the sweep into (header, rows of fields).
fn read_csv(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn field(header: &[String], row: &[String], name: &str) -> f64 {
    let i = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    match row[i].as_str() {
        "" => f64::NAN,
        s => s.parse().unwrap_or_else(|_| panic!("{name}: {s:?}")),
    }
}

#[test]
fn a_small_sweep_matches_direct_runs_of_the_same_experiments() {
    // Three weight points, one draw with the vehicle perturbed (so the plant really is
    // the draw's), the pitch step and a short hover.
    let axes = vec![
        Axis::parse("ATT_LQR_Q_ANG=10:160").unwrap(),
        Axis::parse("ATT_LQR_Q_RATE=0.05:0.4").unwrap(),
    ];
    let points = tune::sample_points(&axes, Sampling::LatinHypercube { points: 3, seed: 5 });
    let vehicle = Vehicle::default();
    let sweep = Sweep {
        axes: axes.clone(),
        points: points.clone(),
        draws: draws(1, true, &vehicle),
        experiments: ExperimentSet::parse("pitch,hover", 2.0).unwrap(),
        base: ParamSet::default(),
        vehicle: vehicle.clone(),
        limits: tune::Limits::default(),
    };
    let out = run_sweep(&sweep, || {});
    let dir = std::env::temp_dir().join(format!("quadpilot-tune-test-{}", std::process::id()));
    write_outputs(&dir, &sweep, &out, 0, 1).unwrap();
    let (header, rows) = read_csv(&std::fs::read_to_string(dir.join("points.csv")).unwrap());
    let (run_header, run_rows) = read_csv(&std::fs::read_to_string(dir.join("runs.csv")).unwrap());
    assert_eq!(rows.len(), 3);
    assert_eq!(run_rows.len(), 3);

    for (row, run) in rows.iter().zip(&run_rows) {
        let p = field(&header, row, "point") as usize;
        assert_eq!(field(&run_header, run, "point") as usize, p);
        // The direct run, built here from the table's own columns, not from the sweep.
        let q_ang = field(&header, row, "ATT_LQR_Q_ANG");
        let q_rate = field(&header, row, "ATT_LQR_Q_RATE");
        assert_eq!((q_ang, q_rate), (points[p][0], points[p][1]));
        let mut params = ParamSet::default();
        params.set(params::Param::ATT_LQR_Q_ANG, q_ang).unwrap();
        params.set(params::Param::ATT_LQR_Q_RATE, q_rate).unwrap();
        let mut plant = vehicle.clone();
        plant.mass_kg *= field(&run_header, run, "mass_scale");
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            plant.inertia_kg_m2[k] *= field(&run_header, run, &format!("inertia_scale_{axis}"));
        }
        plant.motor.time_constant_s = field(&run_header, run, "motor_lag_s");
        assert_ne!(plant, vehicle, "the draw perturbs the plant");
        let setup = Setup {
            plant,
            model: vehicle.clone(),
            params,
            seed: field(&run_header, run, "seed") as u64,
            noise: true,
        };
        let step = pitch_step_in(&setup, 0.0, 10.0);
        let hover = hover_in(&setup, 2.0);
        // One draw: mean and worst are that run, to the digits the CSV keeps (all).
        for prefix in ["mean_", "worst_"] {
            let f = |n: &str| field(&header, row, &format!("{prefix}{n}"));
            assert_eq!(f("pitch_overshoot_pct"), step.overshoot_pct, "point {p}");
            assert_eq!(f("pitch_rise_s"), step.rise_s, "point {p}");
            assert_eq!(f("pitch_peak_pw_us"), step.peak_pw_us, "point {p}");
            assert_eq!(f("hover_tilt_rms_deg"), hover.attitude_rms_deg, "point {p}");
            assert_eq!(f("hover_alt_rms_m"), hover.altitude_rms_m, "point {p}");
            assert!(f("gust_max_dev_m").is_nan(), "not flown: empty");
        }
        assert_eq!(field(&run_header, run, "pitch_rise_s"), step.rise_s);
        // Real figures, not placeholders.
        assert!(step.rise_s > 0.05 && step.rise_s < 1.0, "{}", step.rise_s);
        assert!(step.peak_pw_us > 1100.0 && step.peak_pw_us <= 2000.0);
        assert!(hover.attitude_rms_deg > 0.0 && hover.attitude_rms_deg < 2.0);
    }
    // The stiffer the attitude weight, the faster the step: the table orders as physics does.
    let mut by_q: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| {
            (
                field(&header, r, "ATT_LQR_Q_ANG"),
                field(&header, r, "worst_pitch_rise_s"),
            )
        })
        .collect();
    by_q.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert!(by_q[0].1 > by_q[2].1, "{by_q:?}");

    // The chosen point is a row of the table and its file loads as a parameter file.
    let chosen: Vec<&Vec<String>> = rows
        .iter()
        .filter(|r| field(&header, r, "chosen") == 1.0)
        .collect();
    assert_eq!(chosen.len(), 1);
    let text = std::fs::read_to_string(dir.join("chosen-params.toml")).unwrap();
    let set = ParamSet::from_toml(&text).unwrap();
    // Written to 4 significant digits (and held as f32 by the table).
    assert_eq!(
        set.get(params::Param::ATT_LQR_Q_ANG) as f32,
        tune::round_significant(field(&header, chosen[0], "ATT_LQR_Q_ANG"), 4) as f32
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("tune.json")).unwrap()).unwrap();
    assert_eq!(json["points"].as_array().unwrap().len(), 3);
    assert_eq!(json["runs"].as_array().unwrap().len(), 3);
    for svg in [
        "overshoot.svg",
        "rise.svg",
        "hover_rms.svg",
        "effort.svg",
        "pareto.svg",
    ] {
        let s = std::fs::read_to_string(dir.join(svg)).unwrap();
        assert!(s.starts_with("<svg") && s.contains("<rect"), "{svg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The report's experiments' figures at one seed, by name.
fn figures(solve: f64, seed: u64) -> HashMap<&'static str, f64> {
    let mut setup = Setup::nominal(seed);
    setup
        .params
        .set(params::Param::ATT_LQR_SOLVE, solve)
        .unwrap();
    let step = pitch_step_in(&setup, 0.0, 10.0);
    let pos = position_step_in(&setup, 0.0);
    let yaw = yaw_step_in(&setup, 170.0);
    let gust = gust_in(&setup, 2.0);
    let hover = hover_in(&setup, 10.0);
    HashMap::from([
        ("pitch_overshoot_pct", step.overshoot_pct),
        ("pitch_rise_s", step.rise_s),
        ("pos_north_overshoot_pct", pos.north.overshoot_pct),
        ("pos_north_rise_s", pos.north.rise_s),
        ("yaw170_settle_s", yaw.settle_s),
        ("yaw_max_tilt_deg", yaw.max_tilt_deg),
        ("gust_max_dev_m", gust.max_deviation_m),
        ("hover_tilt_rms_deg", hover.attitude_rms_deg),
        ("hover_alt_rms_m", hover.altitude_rms_m),
    ])
}

#[test]
fn the_fast_solve_changes_the_experiments_less_than_their_seed_noise() {
    use rayon::prelude::*;
    // Noise: the spread of each figure over three seeds with the exact re-solve. The fast
    // path flown with the same seeds must stay within 5 % of it of the exact figure, per
    // seed (measured: at most 0.2 %, e.g. yaw tilt 1.0309° vs 1.0313°, spread 0.42°).
    let seeds = [1u64, 2, 3];
    let runs: Vec<(f64, u64, HashMap<&str, f64>)> = [0.0, 1.0]
        .into_par_iter()
        .flat_map(|solve| {
            seeds
                .into_par_iter()
                .map(move |s| (solve, s, figures(solve, s)))
        })
        .collect();
    let get = |solve: f64, s: u64| &runs.iter().find(|r| r.0 == solve && r.1 == s).unwrap().2;
    for name in get(0.0, 1).keys() {
        let exact: Vec<f64> = seeds.iter().map(|&s| get(0.0, s)[name]).collect();
        let spread = exact.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - exact.iter().copied().fold(f64::INFINITY, f64::min);
        for (&s, e) in seeds.iter().zip(&exact) {
            let f = get(1.0, s)[name];
            let diff = (f - e).abs();
            eprintln!("{name} seed {s}: exact {e:.5} fast {f:.5} (seed spread {spread:.5})");
            // A time is quantized to the 1 ms tick: one tick of slack.
            assert!(
                diff <= (0.05 * spread).max(0.0011),
                "{name} seed {s}: fast {f} vs exact {e}, seed spread {spread}"
            );
        }
    }
}
