//! `sim-bridge tune`: a sweep of the LQR weights (ATT_LQR_*, POS_LQR_*) over the report's
//! experiments, each point flown over Monte-Carlo draws of sensor noise and vehicle
//! uncertainty, in parallel.
//!
//! One *run* is one weight point flown by one draw: the selected experiments of
//! [`crate::experiments`] (pitch step, position step, yaw 90° and 170°, gust, hover), each
//! its own flight from the ground, by a [`Setup`] whose plant has the draw's mass, inertia
//! and motor lag while the flight core keeps the vehicle file (as a real vehicle's would).
//! A *point* aggregates its runs: the mean, and the worst case over the draws, of every
//! figure. The pure parts (sampling, draws, aggregation, Pareto front, choice, files) are
//! here and tested; [`run_sweep`] only adds the threads and the progress callback.

use crate::experiments::{gust_in, hover_in, pitch_step_in, position_step_in, yaw_step_in, Setup};
use params::{ParamSet, Vehicle};
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

/// Parameters a sweep may vary.
pub const TUNABLE_PREFIXES: [&str; 2] = ["ATT_LQR_", "POS_LQR_"];

/// Parameters that are not weights even though they share the prefix.
const NOT_WEIGHTS: [&str; 3] = ["ATT_LQR_SOLVE", "ATT_LQR_REUSE_Q", "ATT_LQR_REUSE_W"];

/// One swept parameter and its range.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    pub min: f64,
    pub max: f64,
    /// Sample evenly in log10 (weights span decades) rather than linearly.
    pub log: bool,
}

impl Axis {
    /// Parses `NAME`, `NAME=MIN:MAX` or `NAME=MIN:MAX:log|lin`. Without a range the
    /// parameter table's range is used. Log spacing is the default when MIN > 0 and
    /// MAX/MIN ≥ 10. The name must be an LQR weight, the range inside the table's.
    pub fn parse(spec: &str) -> Result<Axis, String> {
        let (name, range) = match spec.split_once('=') {
            Some((n, r)) => (n.trim(), Some(r.trim())),
            None => (spec.trim(), None),
        };
        let def = params::TABLE
            .iter()
            .find(|p| p.name == name)
            .ok_or_else(|| format!("--axis {spec}: no parameter named {name}"))?;
        if !TUNABLE_PREFIXES.iter().any(|p| name.starts_with(p)) || NOT_WEIGHTS.contains(&name) {
            return Err(format!(
                "--axis {spec}: {name} is not an LQR weight (ATT_LQR_Q_*, ATT_LQR_R, POS_LQR_*)"
            ));
        }
        let (min, max, scale) = match range {
            None => (def.min, def.max, None),
            Some(r) => {
                let parts: Vec<&str> = r.split(':').collect();
                if !(2..=3).contains(&parts.len()) {
                    return Err(format!(
                        "--axis {spec}: the range must be MIN:MAX or MIN:MAX:log|lin"
                    ));
                }
                let num = |s: &str| {
                    s.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| format!("--axis {spec}: {s:?} is not a number"))
                };
                (
                    num(parts[0])?,
                    num(parts[1])?,
                    parts.get(2).map(|s| s.trim()),
                )
            }
        };
        if min > max {
            return Err(format!("--axis {spec}: MIN {min} is above MAX {max}"));
        }
        if min < def.min || max > def.max {
            return Err(format!(
                "--axis {spec}: {min}..{max} leaves {name}'s range [{}, {}]",
                def.min, def.max
            ));
        }
        let log = match scale {
            Some("log") => {
                if min <= 0.0 {
                    return Err(format!("--axis {spec}: a log axis needs MIN > 0"));
                }
                true
            }
            Some("lin") => false,
            Some(other) => return Err(format!("--axis {spec}: scale {other:?} is not log or lin")),
            None => min > 0.0 && max >= 10.0 * min,
        };
        Ok(Axis {
            name: name.to_string(),
            min,
            max,
            log,
        })
    }

    /// The value at fraction `u` ∈ [0, 1] of the axis.
    pub fn at(&self, u: f64) -> f64 {
        if self.log {
            10f64.powf(self.min.log10() + u * (self.max.log10() - self.min.log10()))
        } else {
            self.min + u * (self.max - self.min)
        }
    }
}

/// How the weight points are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampling {
    /// `per_axis` values on every axis (ends included), every combination.
    Grid { per_axis: usize },
    /// `points` points by Latin-hypercube sampling: each axis cut into `points` equal
    /// strata, one point in each, strata paired at random.
    LatinHypercube { points: usize, seed: u64 },
}

/// The weight points: one vector of values per point, in `axes` order.
pub fn sample_points(axes: &[Axis], sampling: Sampling) -> Vec<Vec<f64>> {
    match sampling {
        Sampling::Grid { per_axis } => {
            let n = per_axis.max(1);
            let frac = |i: usize| {
                if n == 1 {
                    0.5
                } else {
                    i as f64 / (n - 1) as f64
                }
            };
            let total = n.pow(axes.len() as u32);
            (0..total)
                .map(|mut k| {
                    // The first axis varies slowest, so rows read as nested loops.
                    let mut idx = vec![0; axes.len()];
                    for slot in idx.iter_mut().rev() {
                        *slot = k % n;
                        k /= n;
                    }
                    axes.iter().zip(idx).map(|(a, i)| a.at(frac(i))).collect()
                })
                .collect()
        }
        Sampling::LatinHypercube { points, seed } => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let columns: Vec<Vec<f64>> = axes
                .iter()
                .map(|a| {
                    let mut strata: Vec<usize> = (0..points).collect();
                    // Fisher–Yates, so each axis pairs its strata at random.
                    for i in (1..points).rev() {
                        let j = rng.random_range(0..=i);
                        strata.swap(i, j);
                    }
                    strata
                        .into_iter()
                        .map(|s| a.at((s as f64 + rng.random::<f64>()) / points as f64))
                        .collect()
                })
                .collect();
            (0..points)
                .map(|p| columns.iter().map(|c| c[p]).collect())
                .collect()
        }
    }
}

/// The vehicle uncertainty of one Monte-Carlo draw, as factors on the vehicle file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Draw {
    /// Seed of the sensor noise and turbulence (and of the draw itself).
    pub seed: u64,
    pub mass_scale: f64,
    /// Per body axis x, y, z.
    pub inertia_scale: [f64; 3],
    /// Rotor spin-up lag of the plant, s.
    pub motor_lag_s: f64,
}

/// Mass ±10 %, inertia ±20 % per axis, motor lag 20–50 ms (issue 16's ranges).
pub const MASS_SPREAD: f64 = 0.10;
pub const INERTIA_SPREAD: f64 = 0.20;
pub const MOTOR_LAG_RANGE_S: (f64, f64) = (0.020, 0.050);

/// `n` draws with seeds 1..=n. With `uncertainty` off every draw flies the vehicle file
/// itself (only the sensor noise differs).
pub fn draws(n: usize, uncertainty: bool, vehicle: &Vehicle) -> Vec<Draw> {
    (1..=n as u64)
        .map(|seed| {
            if !uncertainty {
                return Draw {
                    seed,
                    mass_scale: 1.0,
                    inertia_scale: [1.0; 3],
                    motor_lag_s: vehicle.motor.time_constant_s,
                };
            }
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x7475_6e65);
            let mut spread = |s: f64| 1.0 + s * (2.0 * rng.random::<f64>() - 1.0);
            let mass_scale = spread(MASS_SPREAD);
            let inertia_scale = [
                spread(INERTIA_SPREAD),
                spread(INERTIA_SPREAD),
                spread(INERTIA_SPREAD),
            ];
            let (lo, hi) = MOTOR_LAG_RANGE_S;
            Draw {
                seed,
                mass_scale,
                inertia_scale,
                motor_lag_s: lo + (hi - lo) * rng.random::<f64>(),
            }
        })
        .collect()
}

impl Draw {
    /// The physics' vehicle for this draw.
    pub fn plant(&self, vehicle: &Vehicle) -> Vehicle {
        let mut v = vehicle.clone();
        v.mass_kg *= self.mass_scale;
        for (j, s) in v.inertia_kg_m2.iter_mut().zip(self.inertia_scale) {
            *j *= s;
        }
        v.motor.time_constant_s = self.motor_lag_s;
        v
    }
}

/// Which experiments each run flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExperimentSet {
    /// 10° pitch step at heading 0.
    pub pitch: bool,
    /// 1 m north + 1 m up position step at heading 0.
    pub position: bool,
    pub yaw90: bool,
    pub yaw170: bool,
    /// 2 m/s 1−cos gust.
    pub gust: bool,
    /// Hover this long, s; `None` skips it.
    pub hover_s: Option<f64>,
}

impl ExperimentSet {
    pub const ALL_NAMES: [&'static str; 6] =
        ["pitch", "position", "yaw90", "yaw170", "gust", "hover"];

    /// All six, the hover 60 s (the report's experiments).
    pub fn all() -> Self {
        ExperimentSet {
            pitch: true,
            position: true,
            yaw90: true,
            yaw170: true,
            gust: true,
            hover_s: Some(60.0),
        }
    }

    /// Parses a comma-separated list of [`Self::ALL_NAMES`]; the hover lasts `hover_s`.
    pub fn parse(list: &str, hover_s: f64) -> Result<Self, String> {
        let mut set = ExperimentSet {
            pitch: false,
            position: false,
            yaw90: false,
            yaw170: false,
            gust: false,
            hover_s: None,
        };
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match name {
                "pitch" => set.pitch = true,
                "position" => set.position = true,
                "yaw90" => set.yaw90 = true,
                "yaw170" => set.yaw170 = true,
                "gust" => set.gust = true,
                "hover" => set.hover_s = Some(hover_s),
                other => {
                    return Err(format!(
                        "--experiments: unknown experiment {other:?} (one of {})",
                        Self::ALL_NAMES.join(", ")
                    ))
                }
            }
        }
        if set == Self::parse_empty() {
            return Err("--experiments: name at least one experiment".into());
        }
        if !(hover_s.is_finite() && hover_s > 0.0) {
            return Err(format!("--hover-s must be positive, not {hover_s}"));
        }
        Ok(set)
    }

    fn parse_empty() -> Self {
        ExperimentSet {
            pitch: false,
            position: false,
            yaw90: false,
            yaw170: false,
            gust: false,
            hover_s: None,
        }
    }
}

/// The figures of one run; NaN where the experiment was not flown or failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Figures {
    pub pitch_overshoot_pct: f64,
    pub pitch_rise_s: f64,
    /// Largest motor pulse during the pitch step, µs.
    pub pitch_peak_pw_us: f64,
    pub pos_north_overshoot_pct: f64,
    pub pos_north_rise_s: f64,
    pub pos_up_overshoot_pct: f64,
    pub yaw90_settle_s: f64,
    pub yaw170_settle_s: f64,
    /// Largest tilt in either yaw step, deg.
    pub yaw_max_tilt_deg: f64,
    pub gust_max_dev_m: f64,
    pub hover_tilt_rms_deg: f64,
    pub hover_alt_rms_m: f64,
}

/// Column names of [`Figures`], in [`Figures::values`] order.
pub const FIGURE_NAMES: [&str; 12] = [
    "pitch_overshoot_pct",
    "pitch_rise_s",
    "pitch_peak_pw_us",
    "pos_north_overshoot_pct",
    "pos_north_rise_s",
    "pos_up_overshoot_pct",
    "yaw90_settle_s",
    "yaw170_settle_s",
    "yaw_max_tilt_deg",
    "gust_max_dev_m",
    "hover_tilt_rms_deg",
    "hover_alt_rms_m",
];

impl Figures {
    const NONE: Figures = Figures {
        pitch_overshoot_pct: f64::NAN,
        pitch_rise_s: f64::NAN,
        pitch_peak_pw_us: f64::NAN,
        pos_north_overshoot_pct: f64::NAN,
        pos_north_rise_s: f64::NAN,
        pos_up_overshoot_pct: f64::NAN,
        yaw90_settle_s: f64::NAN,
        yaw170_settle_s: f64::NAN,
        yaw_max_tilt_deg: f64::NAN,
        gust_max_dev_m: f64::NAN,
        hover_tilt_rms_deg: f64::NAN,
        hover_alt_rms_m: f64::NAN,
    };

    pub fn values(&self) -> [f64; 12] {
        [
            self.pitch_overshoot_pct,
            self.pitch_rise_s,
            self.pitch_peak_pw_us,
            self.pos_north_overshoot_pct,
            self.pos_north_rise_s,
            self.pos_up_overshoot_pct,
            self.yaw90_settle_s,
            self.yaw170_settle_s,
            self.yaw_max_tilt_deg,
            self.gust_max_dev_m,
            self.hover_tilt_rms_deg,
            self.hover_alt_rms_m,
        ]
    }
}

/// The setup a run flies: `base` with the point's weights, the draw's plant, the vehicle
/// file as the flight core's model.
pub fn setup_for(
    base: &ParamSet,
    vehicle: &Vehicle,
    axes: &[Axis],
    point: &[f64],
    draw: &Draw,
) -> Result<Setup, String> {
    let mut params = base.clone();
    for (a, v) in axes.iter().zip(point) {
        params
            .set_by_name(&a.name, *v)
            .map_err(|e| format!("{} = {v}: {e}", a.name))?;
    }
    Ok(Setup {
        plant: draw.plant(vehicle),
        model: vehicle.clone(),
        params,
        seed: draw.seed,
        noise: true,
    })
}

/// Flies the selected experiments by `setup`. A refused weight set or a flight that could
/// not finish (a take-off that never completes) is an `Err` naming why.
pub fn fly(setup: &Setup, set: &ExperimentSet) -> Result<Figures, String> {
    // Weights the Riccati solver refuses never fly: say so instead of panicking below.
    autopilot::flight::FlightCore::new(setup.model.clone(), setup.params.clone())
        .map_err(|e| format!("weights refused: {e}"))?;
    let setup = setup.clone();
    let set = *set;
    // An unflyable point panics inside the experiment (its take-off assertion); that is a
    // result of the sweep, not a bug of the tool.
    std::panic::catch_unwind(move || {
        let mut f = Figures::NONE;
        if set.pitch {
            let s = pitch_step_in(&setup, 0.0, 10.0);
            f.pitch_overshoot_pct = s.overshoot_pct;
            f.pitch_rise_s = s.rise_s;
            f.pitch_peak_pw_us = s.peak_pw_us;
        }
        if set.position {
            let p = position_step_in(&setup, 0.0);
            f.pos_north_overshoot_pct = p.north.overshoot_pct;
            f.pos_north_rise_s = p.north.rise_s;
            f.pos_up_overshoot_pct = p.up.overshoot_pct;
        }
        let mut yaw_tilt = f64::NAN;
        if set.yaw90 {
            let y = yaw_step_in(&setup, 90.0);
            f.yaw90_settle_s = y.settle_s;
            yaw_tilt = y.max_tilt_deg;
        }
        if set.yaw170 {
            let y = yaw_step_in(&setup, 170.0);
            f.yaw170_settle_s = y.settle_s;
            yaw_tilt = yaw_tilt.max(y.max_tilt_deg);
        }
        f.yaw_max_tilt_deg = yaw_tilt;
        if set.gust {
            f.gust_max_dev_m = gust_in(&setup, 2.0).max_deviation_m;
        }
        if let Some(s) = set.hover_s {
            let h = hover_in(&setup, s);
            f.hover_tilt_rms_deg = h.attitude_rms_deg;
            f.hover_alt_rms_m = h.altitude_rms_m;
        }
        f
    })
    .map_err(|payload| {
        let msg = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "panicked".into());
        format!("flight failed: {msg}")
    })
}

/// One run: a point flown by a draw.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    pub point: usize,
    pub draw: Draw,
    pub result: Result<Figures, String>,
}

/// One point with its runs aggregated.
#[derive(Clone, Debug, PartialEq)]
pub struct PointRow {
    pub index: usize,
    pub values: Vec<f64>,
    /// Runs that flew every experiment.
    pub ok_runs: usize,
    pub runs: usize,
    /// The first failure's reason, if any run failed.
    pub failure: Option<String>,
    /// Mean over the runs that finished, per [`FIGURE_NAMES`].
    pub mean: [f64; 12],
    /// Worst over the runs that finished: the largest value (every figure is better small).
    pub worst: [f64; 12],
    pub pareto: bool,
}

impl PointRow {
    pub fn complete(&self) -> bool {
        self.ok_runs == self.runs && self.runs > 0
    }
}

/// Aggregates runs (any order) into one row per point.
pub fn aggregate(n_points: usize, points: &[Vec<f64>], runs: &[Run]) -> Vec<PointRow> {
    (0..n_points)
        .map(|index| {
            let mine: Vec<&Run> = runs.iter().filter(|r| r.point == index).collect();
            let ok: Vec<[f64; 12]> = mine
                .iter()
                .filter_map(|r| r.result.as_ref().ok().map(Figures::values))
                .collect();
            let mut mean = [f64::NAN; 12];
            let mut worst = [f64::NAN; 12];
            for k in 0..12 {
                let col: Vec<f64> = ok.iter().map(|v| v[k]).collect();
                if !col.is_empty() {
                    mean[k] = col.iter().sum::<f64>() / col.len() as f64;
                    // NaN (experiment off) stays NaN; ∞ (never settled) is the worst.
                    worst[k] = col.iter().copied().fold(f64::NEG_INFINITY, |a, b| {
                        if a.is_nan() || b.is_nan() {
                            f64::NAN
                        } else {
                            a.max(b)
                        }
                    });
                }
            }
            PointRow {
                index,
                values: points[index].clone(),
                ok_runs: ok.len(),
                runs: mine.len(),
                failure: mine.iter().find_map(|r| r.result.as_ref().err().cloned()),
                mean,
                worst,
                pareto: false,
            }
        })
        .collect()
}

/// The figures the Pareto front and the choice trade off, all worst case over the draws:
/// pitch overshoot, pitch rise, hover tilt RMS, peak motor pulse.
pub const OBJECTIVES: [usize; 4] = [0, 1, 10, 2];

fn objectives(row: &PointRow, flown: &[usize]) -> Option<Vec<f64>> {
    let v: Vec<f64> = flown.iter().map(|&k| row.worst[k]).collect();
    (row.complete() && v.iter().all(|x| !x.is_nan())).then_some(v)
}

/// Marks the complete points that no other complete point beats on every objective (and
/// strictly on one). Objectives of experiments not flown (NaN in every row) are left out.
pub fn mark_pareto(rows: &mut [PointRow]) {
    let flown: Vec<usize> = OBJECTIVES
        .into_iter()
        .filter(|&k| rows.iter().any(|r| !r.worst[k].is_nan()))
        .collect();
    let objs: Vec<Option<Vec<f64>>> = rows.iter().map(|r| objectives(r, &flown)).collect();
    for i in 0..rows.len() {
        let Some(a) = &objs[i] else { continue };
        let dominated = objs.iter().enumerate().any(|(j, b)| {
            j != i
                && b.as_ref().is_some_and(|b| {
                    b.iter().zip(a).all(|(x, y)| x <= y) && b.iter().zip(a).any(|(x, y)| x < y)
                })
        });
        rows[i].pareto = !dominated;
    }
}

/// Limits the chosen point must meet, worst case over the draws. The defaults are the
/// README's goals (overshoot ≤ 5 %, hover attitude RMS < 0.5°) and no pulse limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    pub max_overshoot_pct: f64,
    pub max_hover_tilt_rms_deg: f64,
    /// Largest motor pulse allowed in the pitch step, µs (2000 is full throttle).
    pub max_peak_pw_us: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_overshoot_pct: 5.0,
            max_hover_tilt_rms_deg: 0.5,
            max_peak_pw_us: f64::INFINITY,
        }
    }
}

/// The chosen point: among complete Pareto points within `limits` (a figure not flown
/// does not limit), the fastest worst-case pitch rise; if none qualifies, the complete
/// point with the least worst overshoot; without a pitch step (`--experiments hover`), the
/// complete point with the steadiest worst-case hover within the pulse limit. `None` if no
/// point completed, or neither the pitch step nor the hover was flown.
pub fn choose(rows: &[PointRow], limits: &Limits) -> Option<usize> {
    let within = |v: f64, max: f64| v.is_nan() || v <= max;
    let ok = |r: &&PointRow| {
        r.pareto
            && within(r.worst[0], limits.max_overshoot_pct)
            && within(r.worst[10], limits.max_hover_tilt_rms_deg)
            && within(r.worst[2], limits.max_peak_pw_us)
    };
    let by = |k: usize| move |a: &&PointRow, b: &&PointRow| a.worst[k].total_cmp(&b.worst[k]);
    rows.iter()
        .filter(ok)
        .filter(|r| r.worst[1].is_finite())
        .min_by(by(1))
        .or_else(|| {
            rows.iter()
                .filter(|r| r.complete() && !r.worst[0].is_nan())
                .min_by(by(0))
        })
        .or_else(|| {
            rows.iter()
                .filter(|r| r.complete() && r.worst[0].is_nan() && r.worst[10].is_finite())
                .filter(|r| within(r.worst[2], limits.max_peak_pw_us))
                .min_by(by(10))
        })
        .map(|r| r.index)
}

/// Everything a sweep needs.
#[derive(Clone, Debug)]
pub struct Sweep {
    pub axes: Vec<Axis>,
    pub points: Vec<Vec<f64>>,
    pub draws: Vec<Draw>,
    pub experiments: ExperimentSet,
    pub base: ParamSet,
    pub vehicle: Vehicle,
    pub limits: Limits,
}

/// The sweep's results.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub runs: Vec<Run>,
    pub rows: Vec<PointRow>,
    pub chosen: Option<usize>,
}

/// Flies every (point, draw) pair on rayon's pool, calling `progress` after each run.
pub fn run_sweep(sweep: &Sweep, progress: impl Fn() + Sync) -> Outcome {
    let pairs: Vec<(usize, usize)> = (0..sweep.points.len())
        .flat_map(|p| (0..sweep.draws.len()).map(move |d| (p, d)))
        .collect();
    let runs: Vec<Run> = pairs
        .par_iter()
        .map(|&(p, d)| {
            let draw = sweep.draws[d];
            let result = setup_for(
                &sweep.base,
                &sweep.vehicle,
                &sweep.axes,
                &sweep.points[p],
                &draw,
            )
            .and_then(|setup| fly(&setup, &sweep.experiments));
            progress();
            Run {
                point: p,
                draw,
                result,
            }
        })
        .collect();
    let mut rows = aggregate(sweep.points.len(), &sweep.points, &runs);
    mark_pareto(&mut rows);
    let chosen = choose(&rows, &sweep.limits);
    Outcome { runs, rows, chosen }
}

fn num(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v}")
    }
}

fn json_num(v: f64) -> serde_json::Value {
    // JSON has no NaN or ∞: not flown is null, never settled is the string "inf".
    if v.is_nan() {
        serde_json::Value::Null
    } else if v.is_infinite() {
        serde_json::Value::from(if v > 0.0 { "inf" } else { "-inf" })
    } else {
        serde_json::Value::from(v)
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The per-point table: weights, runs, mean_* and worst_* of every figure, pareto, chosen.
pub fn points_csv(sweep: &Sweep, out: &Outcome) -> String {
    let mut s = String::from("point");
    for a in &sweep.axes {
        let _ = write!(s, ",{}", a.name);
    }
    s.push_str(",runs,ok_runs");
    for n in FIGURE_NAMES {
        let _ = write!(s, ",mean_{n}");
    }
    for n in FIGURE_NAMES {
        let _ = write!(s, ",worst_{n}");
    }
    s.push_str(",pareto,chosen,failure\n");
    for r in &out.rows {
        let _ = write!(s, "{}", r.index);
        for v in &r.values {
            let _ = write!(s, ",{v}");
        }
        let _ = write!(s, ",{},{}", r.runs, r.ok_runs);
        for v in r.mean.iter().chain(&r.worst) {
            let _ = write!(s, ",{}", num(*v));
        }
        let _ = writeln!(
            s,
            ",{},{},{}",
            r.pareto as u8,
            (out.chosen == Some(r.index)) as u8,
            csv_field(r.failure.as_deref().unwrap_or(""))
        );
    }
    s
}

/// The per-run table: point, draw (seed, mass and inertia factors, motor lag), figures.
pub fn runs_csv(sweep: &Sweep, out: &Outcome) -> String {
    let mut s = String::from("point");
    for a in &sweep.axes {
        let _ = write!(s, ",{}", a.name);
    }
    s.push_str(",seed,mass_scale,inertia_scale_x,inertia_scale_y,inertia_scale_z,motor_lag_s");
    for n in FIGURE_NAMES {
        let _ = write!(s, ",{n}");
    }
    s.push_str(",failure\n");
    for r in &out.runs {
        let _ = write!(s, "{}", r.point);
        for v in &sweep.points[r.point] {
            let _ = write!(s, ",{v}");
        }
        let d = &r.draw;
        let _ = write!(
            s,
            ",{},{},{},{},{},{}",
            d.seed,
            d.mass_scale,
            d.inertia_scale[0],
            d.inertia_scale[1],
            d.inertia_scale[2],
            d.motor_lag_s
        );
        let (vals, fail) = match &r.result {
            Ok(f) => (f.values(), String::new()),
            Err(e) => ([f64::NAN; 12], e.clone()),
        };
        for v in vals {
            let _ = write!(s, ",{}", num(v));
        }
        let _ = writeln!(s, ",{}", csv_field(&fail));
    }
    s
}

/// Both tables and the sweep's settings as one JSON document.
pub fn to_json(sweep: &Sweep, out: &Outcome) -> serde_json::Value {
    use serde_json::{json, Map, Value};
    let figures = |vals: &[f64; 12]| -> Value {
        let mut m = Map::new();
        for (n, v) in FIGURE_NAMES.iter().zip(vals) {
            m.insert(n.to_string(), json_num(*v));
        }
        Value::Object(m)
    };
    let weights = |p: &[f64]| -> Value {
        let mut m = Map::new();
        for (a, v) in sweep.axes.iter().zip(p) {
            m.insert(a.name.clone(), json!(v));
        }
        Value::Object(m)
    };
    json!({
        "axes": sweep.axes.iter().map(|a| json!({"name": a.name, "min": a.min, "max": a.max, "log": a.log})).collect::<Vec<_>>(),
        "experiments": format!("{:?}", sweep.experiments),
        "draws": sweep.draws.len(),
        "chosen": out.chosen,
        "points": out.rows.iter().map(|r| json!({
            "point": r.index,
            "weights": weights(&r.values),
            "runs": r.runs,
            "ok_runs": r.ok_runs,
            "mean": figures(&r.mean),
            "worst": figures(&r.worst),
            "pareto": r.pareto,
            "failure": r.failure,
        })).collect::<Vec<_>>(),
        "runs": out.runs.iter().map(|r| json!({
            "point": r.point,
            "seed": r.draw.seed,
            "mass_scale": r.draw.mass_scale,
            "inertia_scale": r.draw.inertia_scale,
            "motor_lag_s": r.draw.motor_lag_s,
            "figures": r.result.as_ref().ok().map(|f| figures(&f.values())),
            "failure": r.result.as_ref().err(),
        })).collect::<Vec<_>>(),
    })
}

/// The chosen point as a parameter file `gcs param load FILE` uploads: `NAME = value`
/// for the swept weights only, so nothing else on the vehicle changes.
pub fn chosen_params_toml(sweep: &Sweep, out: &Outcome) -> Option<String> {
    let row = &out.rows[out.chosen?];
    let l = &sweep.limits;
    let mut s = format!(
        "# Chosen by `sim-bridge tune`: fastest worst-case pitch rise on the Pareto front with,\n\
         # worst case over {} draws, pitch overshoot ≤ {} %, hover tilt RMS ≤ {}°, peak pulse ≤ {} µs.\n\
         # Weights rounded to 4 significant digits. Upload: gcs param load FILE\n",
        sweep.draws.len(),
        l.max_overshoot_pct,
        l.max_hover_tilt_rms_deg,
        l.max_peak_pw_us
    );
    let _ = writeln!(s, "# worst over the draws: {}", summary(row));
    for (a, v) in sweep.axes.iter().zip(&row.values) {
        let _ = writeln!(s, "{} = {:?}", a.name, round_significant(*v, 4));
    }
    Some(s)
}

/// `v` rounded to `digits` significant digits (a weight needs no more; the table is f32).
pub fn round_significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// Writes `text` to `path` atomically (a temporary file beside it, then a rename).
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

pub mod plots {
    //! SVG heat maps over two swept weights and the Pareto front.
    use super::{Outcome, Sweep};
    use plotters::prelude::*;

    /// A perceptually even blue→yellow ramp (viridis's ends and middle).
    fn ramp(u: f64) -> RGBColor {
        let stops = [
            (68.0, 1.0, 84.0),
            (33.0, 145.0, 140.0),
            (253.0, 231.0, 37.0),
        ];
        let u = u.clamp(0.0, 1.0) * 2.0;
        let (a, b, t) = if u < 1.0 {
            (stops[0], stops[1], u)
        } else {
            (stops[1], stops[2], u - 1.0)
        };
        let mix = |x: f64, y: f64| (x + (y - x) * t) as u8;
        RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
    }

    /// The base set's value of an axis (its name was checked against the table).
    fn base_value(sweep: &Sweep, name: &str) -> f64 {
        sweep
            .base
            .try_get(name)
            .expect("axis names are table parameters")
    }

    fn coord(sweep: &Sweep, axis: usize, v: f64) -> f64 {
        if sweep.axes[axis].log {
            v.log10()
        } else {
            v
        }
    }

    fn axis_label(sweep: &Sweep, axis: usize) -> String {
        let a = &sweep.axes[axis];
        if a.log {
            format!("log10 {}", a.name)
        } else {
            a.name.clone()
        }
    }

    /// Heat map of `figure` (worst case over the draws) over axes `x` and `y`; where other
    /// axes were swept too, each cell shows the best point over them. Points that did not
    /// complete are drawn grey.
    pub fn heat_map(
        sweep: &Sweep,
        out: &Outcome,
        figure: usize,
        title: &str,
        x: usize,
        y: usize,
    ) -> Result<String, String> {
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (700, 570)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let (main, bar) = root.split_horizontally(600);
            let (xa, ya) = (&sweep.axes[x], &sweep.axes[y]);
            let (x0, x1) = (coord(sweep, x, xa.min), coord(sweep, x, xa.max));
            let (y0, y1) = (coord(sweep, y, ya.min), coord(sweep, y, ya.max));
            let pad = |a: f64, b: f64| ((b - a).abs() * 0.06).max(1e-9);
            let (px, py) = (pad(x0, x1), pad(y0, y1));
            let vals: Vec<f64> = out
                .rows
                .iter()
                .filter(|r| r.complete())
                .map(|r| r.worst[figure])
                .filter(|v| v.is_finite())
                .collect();
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
            let mut chart = ChartBuilder::on(&main)
                .caption(
                    format!("{title}, worst over {} draws", sweep.draws.len()),
                    ("sans-serif", 17),
                )
                .margin(12)
                .margin_bottom(30)
                .x_label_area_size(50)
                .y_label_area_size(60)
                .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(axis_label(sweep, x))
                .y_desc(axis_label(sweep, y))
                .draw()
                .map_err(|e| e.to_string())?;
            // Cell size: the grid spacing when the sample is a grid, else a marker.
            let distinct = |axis: usize| {
                let mut v: Vec<f64> = out.rows.iter().map(|r| r.values[axis]).collect();
                v.sort_by(f64::total_cmp);
                v.dedup();
                v.len().max(1)
            };
            let (nx, ny) = (distinct(x), distinct(y));
            let grid_like = nx * ny <= out.rows.len() && nx > 1 && ny > 1;
            let (hw, hh) = if grid_like {
                (
                    (x1 - x0) / (nx - 1) as f64 / 2.0,
                    (y1 - y0) / (ny - 1) as f64 / 2.0,
                )
            } else {
                ((x1 - x0) / 60.0, (y1 - y0) / 60.0)
            };
            // Best over the other axes at each (x, y).
            let mut cells: Vec<((f64, f64), f64)> = Vec::new();
            for r in &out.rows {
                let at = (coord(sweep, x, r.values[x]), coord(sweep, y, r.values[y]));
                let v = if r.complete() {
                    r.worst[figure]
                } else {
                    f64::NAN
                };
                match cells.iter_mut().find(|c| c.0 == at) {
                    Some(c) => {
                        if !v.is_nan() && (c.1.is_nan() || v < c.1) {
                            c.1 = v;
                        }
                    }
                    None => cells.push((at, v)),
                }
            }
            let shade = |v: f64| {
                if v.is_finite() && hi > lo {
                    ramp((v - lo) / (hi - lo))
                } else if v == f64::INFINITY {
                    ramp(1.0)
                } else if v.is_finite() {
                    ramp(0.5)
                } else {
                    RGBColor(190, 190, 190)
                }
            };
            chart
                .draw_series(cells.iter().map(|((cx, cy), v)| {
                    Rectangle::new([(cx - hw, cy - hh), (cx + hw, cy + hh)], shade(*v).filled())
                }))
                .map_err(|e| e.to_string())?;
            // The base parameters (the defaults unless --params), where they fall in range.
            let base = (
                coord(sweep, x, base_value(sweep, &xa.name)),
                coord(sweep, y, base_value(sweep, &ya.name)),
            );
            if (x0..=x1).contains(&base.0) && (y0..=y1).contains(&base.1) {
                chart
                    .draw_series(std::iter::once(Cross::new(base, 6, WHITE.stroke_width(2))))
                    .map_err(|e| e.to_string())?;
            }
            if let Some(c) = out.chosen {
                let r = &out.rows[c];
                let at = (coord(sweep, x, r.values[x]), coord(sweep, y, r.values[y]));
                chart
                    .draw_series(std::iter::once(Circle::new(at, 7, RED.stroke_width(2))))
                    .map_err(|e| e.to_string())?;
            }
            main.draw_text(
                "red ○ chosen point, white × base parameters, grey: a run failed",
                &("sans-serif", 12).into_text_style(&main),
                (70, 552),
            )
            .map_err(|e| e.to_string())?;
            // The colour bar.
            let mut scale = ChartBuilder::on(&bar)
                .margin_top(44)
                .margin_bottom(92)
                .margin_left(8)
                .margin_right(52)
                .build_cartesian_2d(0.0..1.0, lo..hi.max(lo + 1e-9))
                .map_err(|e| e.to_string())?;
            let steps = 64;
            scale
                .draw_series((0..steps).map(|i| {
                    let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
                    let (va, vb) = (lo + a * (hi - lo), lo + b * (hi - lo));
                    Rectangle::new([(0.0, va), (1.0, vb)], ramp((a + b) / 2.0).filled())
                }))
                .map_err(|e| e.to_string())?;
            // Its labels, placed by hand beside the bar.
            for i in 0..=4 {
                let v = lo + (hi - lo) * i as f64 / 4.0;
                let (px, py) = scale.backend_coord(&(1.0, v));
                root.draw_text(
                    &format!("{v:.3}"),
                    &("sans-serif", 12).into_text_style(&root),
                    (px + 4, py - 6),
                )
                .map_err(|e| e.to_string())?;
            }
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    }

    /// (rise s, overshoot %, on the Pareto front, point index).
    type Dot = (f64, f64, bool, usize);

    /// Worst pitch rise against worst pitch overshoot for every complete point, the Pareto
    /// front (over the four objectives) in red, the chosen point circled.
    pub fn pareto(out: &Outcome) -> Result<String, String> {
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (640, 480)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let pts: Vec<Dot> = out
                .rows
                .iter()
                .filter(|r| r.complete() && r.worst[0].is_finite() && r.worst[1].is_finite())
                .map(|r| (r.worst[1], r.worst[0], r.pareto, r.index))
                .collect();
            let span = |f: &dyn Fn(&Dot) -> f64| {
                let lo = pts.iter().map(f).fold(f64::INFINITY, f64::min);
                let hi = pts.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
                if lo.is_finite() {
                    let pad = ((hi - lo) * 0.08).max(1e-3);
                    (lo - pad)..(hi + pad)
                } else {
                    0.0..1.0
                }
            };
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    "Pareto front: pitch step, worst over the draws",
                    ("sans-serif", 18),
                )
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(56)
                .build_cartesian_2d(span(&|p| p.0), span(&|p| p.1))
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("rise 10–90 %, s")
                .y_desc("overshoot, %")
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    pts.iter()
                        .filter(|p| !p.2)
                        .map(|p| Circle::new((p.0, p.1), 3, RGBColor(150, 150, 150).filled())),
                )
                .map_err(|e| e.to_string())?
                .label("dominated")
                .legend(|(x, y)| Circle::new((x, y), 3, RGBColor(150, 150, 150).filled()));
            chart
                .draw_series(
                    pts.iter()
                        .filter(|p| p.2)
                        .map(|p| Circle::new((p.0, p.1), 4, RED.filled())),
                )
                .map_err(|e| e.to_string())?
                .label("Pareto (overshoot, rise, hover RMS, peak pulse)")
                .legend(|(x, y)| Circle::new((x, y), 4, RED.filled()));
            if let Some(c) = out.chosen {
                if let Some(p) = pts.iter().find(|p| p.3 == c) {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            (p.0, p.1),
                            8,
                            BLACK.stroke_width(2),
                        )))
                        .map_err(|e| e.to_string())?
                        .label("chosen")
                        .legend(|(x, y)| Circle::new((x, y), 6, BLACK.stroke_width(2)));
                }
            }
            chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.8))
                .draw()
                .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    }
}

/// The heat maps written by [`write_outputs`]: file stem, figure index, title.
pub const HEAT_MAPS: [(&str, usize, &str); 4] = [
    ("overshoot", 0, "Pitch step overshoot, %"),
    ("rise", 1, "Pitch step rise 10–90 %, s"),
    ("hover_rms", 10, "Hover tilt RMS, deg"),
    ("effort", 2, "Peak motor pulse in the pitch step, µs"),
];

/// Writes points.csv, runs.csv, tune.json, the heat maps over axes (`x`, `y`) (when two
/// or more axes were swept), pareto.svg and, if a point was chosen, chosen-params.toml
/// into `dir`. Returns the paths written.
pub fn write_outputs(
    dir: &Path,
    sweep: &Sweep,
    out: &Outcome,
    x: usize,
    y: usize,
) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut put = |name: &str, text: &str| -> Result<(), String> {
        let p = dir.join(name);
        write_atomic(&p, text).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        written.push(p);
        Ok(())
    };
    put("points.csv", &points_csv(sweep, out))?;
    put("runs.csv", &runs_csv(sweep, out))?;
    put(
        "tune.json",
        &serde_json::to_string_pretty(&to_json(sweep, out)).map_err(|e| e.to_string())?,
    )?;
    if sweep.axes.len() >= 2 {
        for (stem, fig, title) in HEAT_MAPS {
            if out.rows.iter().any(|r| r.worst[fig].is_finite()) {
                put(
                    &format!("{stem}.svg"),
                    &plots::heat_map(sweep, out, fig, title, x, y)?,
                )?;
            }
        }
    }
    put("pareto.svg", &plots::pareto(out)?)?;
    if let Some(text) = chosen_params_toml(sweep, out) {
        put("chosen-params.toml", &text)?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}

/// `sim-bridge tune`: sweep the LQR weights over the report's experiments.
#[derive(clap::Args, Debug, Clone)]
#[command(
    about = "Sweep the LQR weights (ATT_LQR_*, POS_LQR_*) over the report's experiments, in parallel",
    long_about = "Sweep the LQR weights (ATT_LQR_*, POS_LQR_*) over the report's experiments, in parallel.\n\n\
Every weight point flies the selected experiments (10° pitch step, 1 m north + 1 m up position \
step, yaw steps to 90° and 170°, a 2 m/s gust, a hover), each from the ground, once per \
Monte-Carlo draw: draw k uses seed k for the sensor noise and turbulence and, unless \
--no-uncertainty, a plant with mass ±10 %, inertia ±20 % per axis and motor lag 20–50 ms while \
the flight core keeps the vehicle file. Runs go on all cores (rayon); a progress bar with an \
ETA is drawn on stderr when it is a terminal.\n\n\
Written to --out: points.csv (one row per point: weights, mean_* and worst_* over the draws of \
every figure, pareto, chosen), runs.csv (one row per point and draw), tune.json (both), \
heat maps over the first two axes (overshoot.svg, rise.svg, hover_rms.svg, effort.svg; worst \
case over the draws), pareto.svg, and chosen-params.toml: the chosen point's weights as a \
parameter file for `gcs param load`. The choice: among Pareto points (worst pitch overshoot, \
worst pitch rise, worst hover tilt RMS, worst peak motor pulse) within --max-overshoot, \
--max-hover-rms and --max-pulse-us, the fastest worst-case rise.\n\n\
Example (the README's map):\n  sim-bridge tune --axis ATT_LQR_Q_ANG=5:400 --axis ATT_LQR_Q_RATE=0.01:2 --grid 12 \
--seeds 4 --experiments pitch,hover --hover-s 10 --out docs/tune"
)]
pub struct TuneArgs {
    /// A swept weight: NAME (the parameter table's range), NAME=MIN:MAX or
    /// NAME=MIN:MAX:log|lin (log by default when MIN > 0 and MAX ≥ 10·MIN). Repeat for
    /// more axes. Default: ATT_LQR_Q_ANG=5:400 and ATT_LQR_Q_RATE=0.01:2.
    #[arg(long = "axis", value_name = "SPEC")]
    pub axes: Vec<String>,
    /// Grid of N values per axis (N^axes points).
    #[arg(long, value_name = "N", conflicts_with = "lhs")]
    pub grid: Option<usize>,
    /// Latin-hypercube sample of N points instead of a grid.
    #[arg(long, value_name = "N")]
    pub lhs: Option<usize>,
    /// Seed of the Latin-hypercube sample.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub sample_seed: u64,
    /// Monte-Carlo draws per point (seeds 1..=N).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub seeds: usize,
    /// Fly the vehicle file itself in every draw (only the sensor noise differs).
    #[arg(long)]
    pub no_uncertainty: bool,
    /// Experiments to fly: comma-separated from pitch, position, yaw90, yaw170, gust, hover.
    #[arg(
        long,
        default_value = "pitch,position,yaw90,yaw170,gust,hover",
        value_name = "LIST"
    )]
    pub experiments: String,
    /// Length of the hover experiment, s (the report's is 60).
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    pub hover_s: f64,
    /// Parameters the points start from (TOML `NAME = value`, as `gcs param save` writes);
    /// default: the table's defaults.
    #[arg(long, value_name = "FILE")]
    pub params: Option<std::path::PathBuf>,
    /// Vehicle file (TOML); default: the shipped vehicle.
    #[arg(long, value_name = "FILE")]
    pub vehicle: Option<std::path::PathBuf>,
    /// Output directory.
    #[arg(long, default_value = "tune-out", value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// Worker threads; default: one per core.
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// The chosen point's worst pitch overshoot may not exceed this, %.
    #[arg(long, default_value_t = 5.0, value_name = "PCT")]
    pub max_overshoot: f64,
    /// The chosen point's worst hover tilt RMS may not exceed this, deg.
    #[arg(long, default_value_t = 0.5, value_name = "DEG")]
    pub max_hover_rms: f64,
    /// The chosen point's worst motor pulse in the pitch step may not exceed this, µs
    /// (2000 is full throttle); default: no limit.
    #[arg(long, value_name = "US")]
    pub max_pulse_us: Option<f64>,
    /// Axes of the heat maps, by name; default: the first two.
    #[arg(long, value_name = "NAME")]
    pub x: Option<String>,
    #[arg(long, value_name = "NAME")]
    pub y: Option<String>,
}

/// Largest number of runs one sweep may ask for (points × draws), so a typo in --grid
/// cannot occupy the machine for days.
pub const MAX_RUNS: usize = 1_000_000;

/// Builds the sweep from the command line; every bad argument is an error naming it.
pub fn sweep_from_args(args: &TuneArgs) -> Result<Sweep, String> {
    let specs: Vec<String> = if args.axes.is_empty() {
        vec!["ATT_LQR_Q_ANG=5:400".into(), "ATT_LQR_Q_RATE=0.01:2".into()]
    } else {
        args.axes.clone()
    };
    let axes = specs
        .iter()
        .map(|s| Axis::parse(s))
        .collect::<Result<Vec<_>, _>>()?;
    for (i, a) in axes.iter().enumerate() {
        if axes[..i].iter().any(|b| b.name == a.name) {
            return Err(format!("--axis {} is given twice", a.name));
        }
    }
    let sampling = match (args.grid, args.lhs) {
        (_, Some(0)) => return Err("--lhs must be at least 1".into()),
        (_, Some(n)) => Sampling::LatinHypercube {
            points: n,
            seed: args.sample_seed,
        },
        (Some(0), None) => return Err("--grid must be at least 1".into()),
        (Some(n), None) => Sampling::Grid { per_axis: n },
        (None, None) => Sampling::Grid { per_axis: 5 },
    };
    if args.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    let n_points = match sampling {
        Sampling::Grid { per_axis } => per_axis
            .checked_pow(axes.len() as u32)
            .filter(|n| *n <= MAX_RUNS),
        Sampling::LatinHypercube { points, .. } => Some(points),
    };
    match n_points.and_then(|n| n.checked_mul(args.seeds)) {
        Some(n) if n <= MAX_RUNS => {}
        _ => {
            return Err(format!(
                "the sweep asks for more than {MAX_RUNS} runs; use fewer points or seeds"
            ))
        }
    }
    let experiments = ExperimentSet::parse(&args.experiments, args.hover_s)?;
    let base = match &args.params {
        None => ParamSet::default(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| format!("cannot read {}: {e}", p.display()))?;
            ParamSet::from_toml(&text).map_err(|e| format!("{}: {e}", p.display()))?
        }
    };
    let vehicle = match &args.vehicle {
        None => Vehicle::default(),
        Some(p) => Vehicle::load(p).map_err(|e| e.to_string())?,
    };
    let limit = |v: f64, flag: &str| {
        if v.is_nan() || v < 0.0 {
            Err(format!("{flag} must be a non-negative number, not {v}"))
        } else {
            Ok(v)
        }
    };
    let limits = Limits {
        max_overshoot_pct: limit(args.max_overshoot, "--max-overshoot")?,
        max_hover_tilt_rms_deg: limit(args.max_hover_rms, "--max-hover-rms")?,
        max_peak_pw_us: limit(args.max_pulse_us.unwrap_or(f64::INFINITY), "--max-pulse-us")?,
    };
    let points = sample_points(&axes, sampling);
    let draws = draws(args.seeds, !args.no_uncertainty, &vehicle);
    Ok(Sweep {
        axes,
        points,
        draws,
        experiments,
        base,
        vehicle,
        limits,
    })
}

fn axis_index(
    sweep: &Sweep,
    name: &Option<String>,
    default: usize,
    flag: &str,
) -> Result<usize, String> {
    match name {
        None => Ok(default.min(sweep.axes.len().saturating_sub(1))),
        Some(n) => sweep
            .axes
            .iter()
            .position(|a| &a.name == n)
            .ok_or_else(|| format!("{flag} {n}: not one of the swept axes")),
    }
}

/// The chosen point's worst-case objectives that were flown, as text.
fn summary(r: &PointRow) -> String {
    let parts: Vec<String> = [
        (0, "pitch overshoot", "%", 2),
        (1, "rise", "s", 3),
        (10, "hover tilt RMS", "°", 3),
        (2, "peak pulse", "µs", 0),
    ]
    .into_iter()
    .filter(|(k, ..)| !r.worst[*k].is_nan())
    .map(|(k, name, unit, digits)| format!("{name} {:.*} {unit}", digits, r.worst[k]))
    .collect();
    parts.join(", ")
}

/// Runs the subcommand: builds the sweep, flies it with a progress bar, writes the files,
/// prints one summary line per file and the chosen point.
pub fn main(args: &TuneArgs) -> Result<(), String> {
    let sweep = sweep_from_args(args)?;
    let x = axis_index(&sweep, &args.x, 0, "--x")?;
    let y = axis_index(&sweep, &args.y, 1, "--y")?;
    if sweep.axes.len() >= 2 && x == y {
        return Err("--x and --y name the same axis".into());
    }
    let total = sweep.points.len() * sweep.draws.len();
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs, {per_sec}, ETA {eta}",
        )
        .map_err(|e| e.to_string())?
        .progress_chars("=> "),
    );
    let pool = {
        let mut b = rayon::ThreadPoolBuilder::new();
        if let Some(n) = args.jobs {
            if n == 0 {
                return Err("--jobs must be at least 1".into());
            }
            b = b.num_threads(n);
        }
        b.build().map_err(|e| e.to_string())?
    };
    // Failed flights are results of the sweep (their message is in the table), so their
    // panics must not scribble over the progress bar.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let started = std::time::Instant::now();
    let out = pool.install(|| run_sweep(&sweep, || bar.inc(1)));
    std::panic::set_hook(hook);
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let written = write_outputs(&args.out, &sweep, &out, x, y)?;
    let failed = out.runs.iter().filter(|r| r.result.is_err()).count();
    println!(
        "tune: {} points × {} draws = {total} runs on {} threads in {elapsed:.1} s ({failed} failed)",
        sweep.points.len(),
        sweep.draws.len(),
        pool.current_num_threads()
    );
    for p in &written {
        println!("wrote {}", p.display());
    }
    match out.chosen {
        Some(c) => {
            let r = &out.rows[c];
            let weights: Vec<String> = sweep
                .axes
                .iter()
                .zip(&r.values)
                .map(|(a, v)| format!("{} = {v:.4}", a.name))
                .collect();
            println!(
                "chosen point {c}: {}; worst over the draws: {}",
                weights.join(", "),
                summary(r)
            );
        }
        None if out.rows.iter().any(PointRow::complete) => println!(
            "nothing chosen: the choice ranks by the pitch step or the hover, and neither was flown"
        ),
        None => println!("no point completed every run: nothing chosen"),
    }
    Ok(())
}
