//! A point's runs aggregated (mean and worst case over the draws), the Pareto front and
//! the chosen point.

use super::flight::Figures;
use super::sample::Draw;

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
