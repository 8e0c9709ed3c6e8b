//! The sweep itself: every (point, draw) pair flown on rayon's pool, then aggregated.

use super::choice::{aggregate, choose, mark_pareto, Limits, PointRow, Run};
use super::flight::{fly, setup_for, ExperimentSet};
use super::sample::{Axis, Draw};
use params::{ParamSet, Vehicle};
use rayon::prelude::*;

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
    outcome(sweep, fly_points(sweep, 0..sweep.points.len(), progress))
}

/// Flies the points `share` (indices into `sweep.points`) by every draw, point by point
/// and draw by draw in order, on rayon's pool.
pub fn fly_points(
    sweep: &Sweep,
    share: std::ops::Range<usize>,
    progress: impl Fn() + Sync,
) -> Vec<Run> {
    let pairs: Vec<(usize, usize)> = share
        .flat_map(|p| (0..sweep.draws.len()).map(move |d| (p, d)))
        .collect();
    pairs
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
        .collect()
}

/// The outcome of every point's runs (in point, then draw order): rows, front, choice.
pub fn outcome(sweep: &Sweep, runs: Vec<Run>) -> Outcome {
    let mut rows = aggregate(sweep.points.len(), &sweep.points, &runs);
    mark_pareto(&mut rows);
    let chosen = choose(&rows, &sweep.limits);
    Outcome { runs, rows, chosen }
}
