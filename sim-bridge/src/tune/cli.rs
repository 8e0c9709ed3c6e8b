//! The `sim-bridge tune` command line: its arguments, the sweep they build, the run with a
//! progress bar and the lines it prints.

use super::choice::{Limits, PointRow};
use super::flight::ExperimentSet;
use super::report::{runs_csv, summary, write_atomic, write_outputs};
use super::sample::{draws, sample_points, Axis, Sampling};
use super::shard::{merge, shard_json, Shard, SHARD_FILE};
use super::sweep::{fly_points, outcome, Outcome, Sweep};
use params::{ParamSet, Vehicle};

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
On a batch cluster, --shard K/N flies only the K-th of N slices of the points and writes \
runs.csv and shard.json; `sim-bridge tune merge DIR... --out DIR` joins the shards into the \
files one run writes (see docs/sitl.md).\n\n\
Example (the README's map):\n  sim-bridge tune --axis ATT_LQR_Q_ANG=5:400 --axis ATT_LQR_Q_RATE=0.01:2 --grid 12 \
--seeds 4 --experiments pitch,hover --hover-s 10 --out docs/tune"
)]
#[command(args_conflicts_with_subcommands = true)]
pub struct TuneArgs {
    #[command(subcommand)]
    pub command: Option<TuneCommand>,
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
    /// Fly only shard K of N (K/N, 1-based: the K-th of N contiguous slices of the points)
    /// and write its runs.csv and shard.json for `tune merge`. With N alone, K comes from
    /// SLURM_ARRAY_TASK_ID (counted from SLURM_ARRAY_TASK_MIN) or JOB_COMPLETION_INDEX + 1.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum TuneCommand {
    /// Join the shards' runs (folders written by `tune --shard`) into the files one run
    /// writes: the same points.csv, runs.csv, choice, heat maps and Pareto plot.
    Merge {
        /// The shards' output folders, all N of them, in any order.
        #[arg(required = true, value_name = "DIR")]
        shards: Vec<std::path::PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "tune-out", value_name = "DIR")]
        out: std::path::PathBuf,
    },
}

/// Largest number of runs one sweep may ask for (points × draws), so a typo in --grid
/// cannot occupy the machine for days.
pub const MAX_RUNS: usize = 1_000_000;

/// Builds the sweep from the command line; every bad argument is an error naming it.
pub fn sweep_from_args(args: &TuneArgs) -> Result<Sweep, String> {
    let axes = axes_from_args(args)?;
    let sampling = sampling_from_args(args)?;
    if args.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    check_run_count(&axes, sampling, args.seeds)?;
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
    let limits = limits_from_args(args)?;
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

/// The `--axis` specs parsed (the README's two by default), each named once.
fn axes_from_args(args: &TuneArgs) -> Result<Vec<Axis>, String> {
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
    Ok(axes)
}

/// `--lhs N` or `--grid N` (5 per axis by default).
fn sampling_from_args(args: &TuneArgs) -> Result<Sampling, String> {
    match (args.grid, args.lhs) {
        (_, Some(0)) => Err("--lhs must be at least 1".into()),
        (_, Some(n)) => Ok(Sampling::LatinHypercube {
            points: n,
            seed: args.sample_seed,
        }),
        (Some(0), None) => Err("--grid must be at least 1".into()),
        (Some(n), None) => Ok(Sampling::Grid { per_axis: n }),
        (None, None) => Ok(Sampling::Grid { per_axis: 5 }),
    }
}

/// Refuses a sweep of more than [`MAX_RUNS`] runs, counted without overflowing.
fn check_run_count(axes: &[Axis], sampling: Sampling, seeds: usize) -> Result<(), String> {
    let n_points = match sampling {
        Sampling::Grid { per_axis } => per_axis
            .checked_pow(axes.len() as u32)
            .filter(|n| *n <= MAX_RUNS),
        Sampling::LatinHypercube { points, .. } => Some(points),
    };
    match n_points.and_then(|n| n.checked_mul(seeds)) {
        Some(n) if n <= MAX_RUNS => Ok(()),
        _ => Err(format!(
            "the sweep asks for more than {MAX_RUNS} runs; use fewer points or seeds"
        )),
    }
}

/// The choice's limits from `--max-overshoot`, `--max-hover-rms` and `--max-pulse-us`.
fn limits_from_args(args: &TuneArgs) -> Result<Limits, String> {
    let limit = |v: f64, flag: &str| {
        if v.is_nan() || v < 0.0 {
            Err(format!("{flag} must be a non-negative number, not {v}"))
        } else {
            Ok(v)
        }
    };
    Ok(Limits {
        max_overshoot_pct: limit(args.max_overshoot, "--max-overshoot")?,
        max_hover_tilt_rms_deg: limit(args.max_hover_rms, "--max-hover-rms")?,
        max_peak_pw_us: limit(args.max_pulse_us.unwrap_or(f64::INFINITY), "--max-pulse-us")?,
    })
}

/// The index of the axis `--x`/`--y` names, or `default` (clamped to the axes swept).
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

/// Runs the subcommand: builds the sweep, flies it with a progress bar, writes the files,
/// prints one summary line per file and the chosen point.
pub fn main(args: &TuneArgs) -> Result<(), String> {
    if let Some(TuneCommand::Merge { shards, out }) = &args.command {
        return merge_main(shards, out);
    }
    let shard = args
        .shard
        .as_deref()
        .map(|s| Shard::parse(s, |name| std::env::var(name).ok()))
        .transpose()?;
    let sweep = sweep_from_args(args)?;
    let x = axis_index(&sweep, &args.x, 0, "--x")?;
    let y = axis_index(&sweep, &args.y, 1, "--y")?;
    if sweep.axes.len() >= 2 && x == y {
        return Err("--x and --y name the same axis".into());
    }
    let share = match shard {
        Some(s) => s.share(sweep.points.len()),
        None => 0..sweep.points.len(),
    };
    let total = share.len() * sweep.draws.len();
    let bar = progress_bar(total)?;
    let pool = thread_pool(args.jobs)?;
    // Failed flights are results of the sweep (their message is in the table), so their
    // panics must not scribble over the progress bar.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let started = std::time::Instant::now();
    let runs = pool.install(|| fly_points(&sweep, share.clone(), || bar.inc(1)));
    std::panic::set_hook(hook);
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let failed = runs.iter().filter(|r| r.result.is_err()).count();
    let points = match shard {
        Some(s) => format!(
            "shard {}/{}: points {}..{} of {}",
            s.k,
            s.n,
            share.start,
            share.end,
            sweep.points.len()
        ),
        None => format!("{} points", sweep.points.len()),
    };
    println!(
        "tune: {points} × {} draws = {total} runs on {} threads in {elapsed:.1} s ({failed} failed)",
        sweep.draws.len(),
        pool.current_num_threads()
    );
    if let Some(s) = shard {
        for p in write_shard(&args.out, &sweep, s, x, y, runs)? {
            println!("wrote {}", p.display());
        }
        println!("merge the shards with: sim-bridge tune merge DIR... --out DIR");
        return Ok(());
    }
    let out = outcome(&sweep, runs);
    let written = write_outputs(&args.out, &sweep, &out, x, y)?;
    for p in &written {
        println!("wrote {}", p.display());
    }
    println!("{}", choice_line(&sweep, &out));
    Ok(())
}

/// A shard's files: its runs.csv and shard.json (its runs with the sweep's definition).
fn write_shard(
    dir: &std::path::Path,
    sweep: &Sweep,
    shard: Shard,
    x: usize,
    y: usize,
    runs: Vec<super::choice::Run>,
) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let doc = shard_json(sweep, shard, x, y, &runs);
    let partial = Outcome {
        runs,
        rows: Vec::new(),
        chosen: None,
    };
    let mut written = Vec::new();
    for (name, text) in [
        ("runs.csv", runs_csv(sweep, &partial)),
        (
            SHARD_FILE,
            serde_json::to_string(&doc).map_err(|e| e.to_string())?,
        ),
    ] {
        let p = dir.join(name);
        write_atomic(&p, &text).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        written.push(p);
    }
    Ok(written)
}

/// `tune merge`: the shards joined, and the files one run writes.
fn merge_main(shards: &[std::path::PathBuf], out_dir: &std::path::Path) -> Result<(), String> {
    let (sweep, out, x, y) = merge(shards)?;
    let written = write_outputs(out_dir, &sweep, &out, x, y)?;
    println!(
        "tune merge: {} shards, {} points × {} draws = {} runs",
        shards.len(),
        sweep.points.len(),
        sweep.draws.len(),
        out.runs.len()
    );
    for p in &written {
        println!("wrote {}", p.display());
    }
    println!("{}", choice_line(&sweep, &out));
    Ok(())
}

/// The progress bar over `total` runs, with rate and ETA (drawn only on a terminal).
fn progress_bar(total: usize) -> Result<indicatif::ProgressBar, String> {
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs, {per_sec}, ETA {eta}",
        )
        .map_err(|e| e.to_string())?
        .progress_chars("=> "),
    );
    Ok(bar)
}

/// The worker pool: `--jobs` threads, else one per core.
fn thread_pool(jobs: Option<usize>) -> Result<rayon::ThreadPool, String> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = jobs {
        if n == 0 {
            return Err("--jobs must be at least 1".into());
        }
        b = b.num_threads(n);
    }
    b.build().map_err(|e| e.to_string())
}

/// The last line printed: the chosen point's weights and worst case, or why none was chosen.
fn choice_line(sweep: &Sweep, out: &Outcome) -> String {
    match out.chosen {
        Some(c) => {
            let r = &out.rows[c];
            let weights: Vec<String> = sweep
                .axes
                .iter()
                .zip(&r.values)
                .map(|(a, v)| format!("{} = {v:.4}", a.name))
                .collect();
            format!(
                "chosen point {c}: {}; worst over the draws: {}",
                weights.join(", "),
                summary(r)
            )
        }
        None if out.rows.iter().any(PointRow::complete) => {
            "nothing chosen: the choice ranks by the pitch step or the hover, and neither was flown"
                .into()
        }
        None => "no point completed every run: nothing chosen".into(),
    }
}
