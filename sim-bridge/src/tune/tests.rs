use super::*;
use params::{ParamSet, Vehicle};

fn row(index: usize, worst: [f64; 12]) -> PointRow {
    PointRow {
        index,
        values: vec![index as f64],
        ok_runs: 1,
        runs: 1,
        failure: None,
        mean: worst,
        worst,
        pareto: false,
    }
}

fn fig(overshoot: f64, rise: f64, effort: f64, hover: f64) -> [f64; 12] {
    let mut v = [0.0; 12];
    v[0] = overshoot;
    v[1] = rise;
    v[2] = effort;
    v[10] = hover;
    v
}

#[test]
fn axes_parse_with_table_ranges_and_refuse_what_is_not_a_weight() {
    let a = Axis::parse("ATT_LQR_Q_ANG=5:400").unwrap();
    assert!(a.log && a.min == 5.0 && a.max == 400.0);
    assert!(!Axis::parse("ATT_LQR_Q_YAW=0:1").unwrap().log);
    let t = Axis::parse("POS_LQR_R").unwrap();
    assert_eq!((t.min, t.max), (0.0001, 1.0e3));
    for (spec, says) in [
        ("ATT_LQR_SOLVE=0:1", "not an LQR weight"),
        ("MIS_TAKEOFF_ALT=1:2", "not an LQR weight"),
        ("ATT_LQR_Q_AN=1:2", "no parameter named"),
        ("ATT_LQR_R=0:1:log", "leaves ATT_LQR_R's range"),
        ("ATT_LQR_R=0.1:1:log2", "not log or lin"),
        ("ATT_LQR_R=2:1", "above MAX"),
        ("ATT_LQR_R=x:1", "not a number"),
    ] {
        let e = Axis::parse(spec).unwrap_err();
        assert!(e.contains(says), "{spec}: {e}");
    }
}

#[test]
fn grid_covers_the_ends_and_every_combination() {
    let axes = [
        Axis::parse("ATT_LQR_Q_ANG=1:100:log").unwrap(),
        Axis::parse("ATT_LQR_R=0.1:0.3:lin").unwrap(),
    ];
    let pts = sample_points(&axes, Sampling::Grid { per_axis: 3 });
    assert_eq!(pts.len(), 9);
    assert!((pts[0][0] - 1.0).abs() < 1e-12 && (pts[0][1] - 0.1).abs() < 1e-12);
    assert!((pts[4][0] - 10.0).abs() < 1e-9 && (pts[4][1] - 0.2).abs() < 1e-12);
    assert!((pts[8][0] - 100.0).abs() < 1e-9 && (pts[8][1] - 0.3).abs() < 1e-12);
}

#[test]
fn latin_hypercube_puts_one_point_in_each_stratum_of_each_axis() {
    let axes = [
        Axis::parse("ATT_LQR_Q_YAW=0:10:lin").unwrap(),
        Axis::parse("POS_LQR_Q_POS=1:1000:log").unwrap(),
    ];
    let n = 50;
    let pts = sample_points(&axes, Sampling::LatinHypercube { points: n, seed: 3 });
    assert_eq!(pts.len(), n);
    let mut a: Vec<usize> = pts
        .iter()
        .map(|p| (p[0] / 10.0 * n as f64) as usize)
        .collect();
    let mut b: Vec<usize> = pts
        .iter()
        .map(|p| (p[1].log10() / 3.0 * n as f64) as usize)
        .collect();
    a.sort();
    b.sort();
    assert_eq!(a, (0..n).collect::<Vec<_>>());
    assert_eq!(b, (0..n).collect::<Vec<_>>());
    // Reproducible from its seed, different with another.
    assert_eq!(
        pts,
        sample_points(&axes, Sampling::LatinHypercube { points: n, seed: 3 })
    );
    assert_ne!(
        pts,
        sample_points(&axes, Sampling::LatinHypercube { points: n, seed: 4 })
    );
}

#[test]
fn draws_stay_in_the_issue_ranges_and_reach_their_ends() {
    let v = Vehicle::default();
    let d = draws(400, true, &v);
    let within = |x: f64, lo: f64, hi: f64| (lo..=hi).contains(&x);
    assert!(d.iter().all(|d| within(d.mass_scale, 0.9, 1.1)
        && d.inertia_scale.iter().all(|s| within(*s, 0.8, 1.2))
        && within(d.motor_lag_s, 0.020, 0.050)));
    let max_mass = d.iter().map(|d| d.mass_scale).fold(0.0, f64::max);
    let min_lag = d.iter().map(|d| d.motor_lag_s).fold(1.0, f64::min);
    assert!(max_mass > 1.09 && min_lag < 0.0205, "{max_mass} {min_lag}");
    let plant = d[0].plant(&v);
    assert!((plant.mass_kg - v.mass_kg * d[0].mass_scale).abs() < 1e-12);
    assert_eq!(plant.motor.time_constant_s, d[0].motor_lag_s);
    let nominal = draws(2, false, &v);
    assert_eq!(nominal[1].plant(&v), v);
    assert_eq!(nominal[1].seed, 2);
}

#[test]
fn aggregation_takes_the_mean_and_the_worst_and_counts_failures() {
    let mk = |point, seed, r: Result<[f64; 12], &str>| Run {
        point,
        draw: Draw {
            seed,
            mass_scale: 1.0,
            inertia_scale: [1.0; 3],
            motor_lag_s: 0.03,
        },
        result: r
            .map(|v| {
                let mut f = Figures::NONE;
                f.pitch_overshoot_pct = v[0];
                f.pitch_rise_s = v[1];
                f
            })
            .map_err(String::from),
    };
    let runs = vec![
        mk(0, 1, Ok(fig(1.0, 0.2, 0.0, 0.0))),
        mk(0, 2, Ok(fig(3.0, 0.4, 0.0, 0.0))),
        mk(1, 1, Ok(fig(2.0, f64::INFINITY, 0.0, 0.0))),
        mk(1, 2, Err("flight failed: take-off did not finish")),
    ];
    let rows = aggregate(2, &[vec![1.0], vec![2.0]], &runs);
    assert_eq!(rows[0].mean[0], 2.0);
    assert_eq!(rows[0].worst[0], 3.0);
    assert!((rows[0].worst[1] - 0.4).abs() < 1e-12);
    assert!(rows[0].worst[2].is_nan(), "not flown stays NaN");
    assert!(rows[0].complete());
    assert!(!rows[1].complete());
    assert_eq!(rows[1].worst[1], f64::INFINITY);
    assert!(rows[1].failure.as_deref().unwrap().contains("take-off"));
}

#[test]
fn pareto_front_and_choice() {
    let mut rows = vec![
        row(0, fig(1.0, 0.30, 1500.0, 0.3)),
        row(1, fig(0.5, 0.25, 1500.0, 0.3)), // dominates 0
        row(2, fig(8.0, 0.10, 1600.0, 0.3)), // fastest, overshoots too much
        row(3, fig(0.1, 0.40, 1400.0, 0.3)),
        row(4, fig(4.0, 0.20, 1500.0, 0.6)), // hover too rough
    ];
    mark_pareto(&mut rows);
    let front: Vec<usize> = rows.iter().filter(|r| r.pareto).map(|r| r.index).collect();
    assert_eq!(front, vec![1, 2, 3, 4]);
    assert_eq!(choose(&rows, &Limits::default()), Some(1));
    // A pulse limit takes out the points that reach it.
    rows[1].worst[2] = 2000.0;
    let pulse = Limits {
        max_peak_pw_us: 1950.0,
        ..Limits::default()
    };
    assert_eq!(choose(&rows, &pulse), Some(3));
    // Nothing within the limits: the least overshoot.
    for r in rows.iter_mut() {
        r.worst[0] += 10.0;
    }
    assert_eq!(choose(&rows, &Limits::default()), Some(3));
    // Only the hover flown: the steadiest hover; nothing to rank by, nothing chosen.
    let mut hover: Vec<PointRow> = (0..3)
        .map(|i| row(i, fig(f64::NAN, f64::NAN, 1500.0, [0.4, 0.2, 0.3][i])))
        .collect();
    mark_pareto(&mut hover);
    assert_eq!(choose(&hover, &Limits::default()), Some(1));
    for r in hover.iter_mut() {
        r.worst[10] = f64::NAN;
    }
    assert_eq!(choose(&hover, &Limits::default()), None);
}

#[test]
fn chosen_params_load_as_a_parameter_file() {
    let axes = vec![
        Axis::parse("ATT_LQR_Q_ANG=5:400").unwrap(),
        Axis::parse("POS_LQR_Q_VEL=1:100").unwrap(),
    ];
    let sweep = Sweep {
        axes,
        points: vec![vec![12.5, 3.0]],
        draws: draws(1, false, &Vehicle::default()),
        experiments: ExperimentSet::all(),
        base: ParamSet::default(),
        vehicle: Vehicle::default(),
        limits: Limits::default(),
    };
    let mut rows = vec![row(0, fig(1.0, 0.2, 1500.0, 0.3))];
    rows[0].values = vec![12.5, 3.0];
    let out = Outcome {
        runs: vec![],
        rows,
        chosen: Some(0),
    };
    let text = chosen_params_toml(&sweep, &out).unwrap();
    let set = ParamSet::from_toml(&text).unwrap();
    assert_eq!(set.get(params::Param::ATT_LQR_Q_ANG), 12.5);
    assert_eq!(round_significant(151.06056, 4), 151.1);
    assert_eq!(round_significant(0.0105361, 4), 0.01054);
    assert_eq!(set.get(params::Param::POS_LQR_Q_VEL), 3.0);
    assert_eq!(
        set.get(params::Param::ATT_LQR_R),
        ParamSet::default().get(params::Param::ATT_LQR_R)
    );
    let table: toml::Table = text.parse().unwrap();
    assert_eq!(table.len(), 2, "only the swept weights: {text}");
}

#[test]
fn experiment_lists_parse_and_refuse_unknown_names() {
    let s = ExperimentSet::parse("pitch, hover", 5.0).unwrap();
    assert!(s.pitch && !s.position && s.hover_s == Some(5.0));
    assert!(ExperimentSet::parse("pitch,roll", 60.0)
        .unwrap_err()
        .contains("unknown experiment \"roll\""));
    assert!(ExperimentSet::parse("", 60.0).is_err());
    assert!(ExperimentSet::parse("hover", -1.0).is_err());
}
