//! `sim-bridge tune`: a sweep of the LQR weights (ATT_LQR_*, POS_LQR_*) over the report's
//! experiments, each point flown over Monte-Carlo draws of sensor noise and vehicle
//! uncertainty, in parallel.
//!
//! One *run* is one weight point flown by one draw: the selected experiments of
//! [`crate::experiments`] (pitch step, position step, yaw 90° and 170°, gust, hover), each
//! its own flight from the ground, by a [`Setup`](crate::experiments::Setup) whose plant
//! has the draw's mass, inertia and motor lag while the flight core keeps the vehicle file
//! (as a real vehicle's would). A *point* aggregates its runs: the mean, and the worst case
//! over the draws, of every figure. The pure parts (sampling, draws, aggregation, Pareto
//! front, choice, files) are tested; [`run_sweep`] only adds the threads and the progress
//! callback.
//!
//! Layers, each using only those above it: `sample` (axes, grid / Latin hypercube,
//! Monte-Carlo draws) → `flight` (one run's experiments and figures) → `choice`
//! (aggregation, Pareto front, the chosen point) → `sweep` (the parallel run) → `shard`
//! (a slice of the points, and the merge of the slices) → `plots` and `report` (the
//! files) → `cli` (the subcommand).

mod choice;
mod cli;
mod flight;
pub mod plots;
mod report;
mod sample;
mod shard;
mod sweep;
#[cfg(test)]
mod tests;

pub use choice::{aggregate, choose, mark_pareto, Limits, PointRow, Run, OBJECTIVES};
pub use cli::{main, sweep_from_args, TuneArgs, MAX_RUNS};
pub use flight::{fly, setup_for, ExperimentSet, Figures, FIGURE_NAMES};
pub use report::{
    chosen_params_toml, points_csv, round_significant, runs_csv, to_json, write_atomic,
    write_outputs, HEAT_MAPS,
};
pub use sample::{
    draws, sample_points, Axis, Draw, Sampling, INERTIA_SPREAD, MASS_SPREAD, MOTOR_LAG_RANGE_S,
    TUNABLE_PREFIXES,
};
pub use shard::{merge, shard_json, Shard, SHARD_FILE};
pub use sweep::{fly_points, outcome, run_sweep, Outcome, Sweep};
