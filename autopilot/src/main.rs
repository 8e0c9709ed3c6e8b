//! The `autopilot` command line. `estimate` replays an IMU log through the attitude
//! estimator; the flight subcommands join it here.

use anyhow::{bail, Context, Result};
use autopilot::estimator::metrics::{
    broad_errors, format_estimate_csv, parse_imu_csv, parse_truth_csv,
};
use autopilot::estimator::{replay, AttitudeEstimatorConfig};
use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "autopilot",
    version,
    about = "Flight stack for a Raspberry-Pi quadrotor"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Replay a logged IMU file through the attitude estimator.
    Estimate(EstimateArgs),
}

#[derive(Args, Debug)]
struct EstimateArgs {
    /// IMU log, CSV `t,gx,gy,gz,ax,ay,az,mx,my,mz` (s, rad/s, m/s² of specific force,
    /// magnetometer in any unit; empty magnetometer fields mean no reading).
    imu: PathBuf,
    /// Output, CSV `t,qw,qx,qy,qz`, one row per input row, body→NED. Written atomically.
    out: PathBuf,
    /// Truth, CSV `t,qw,qx,qy,qz,moving`: print the BROAD error metric against it.
    #[arg(long, value_name = "FILE")]
    truth: Option<PathBuf>,
    /// Parameter file (TOML, `NAME = value`) applied over the defaults.
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Estimate(args) => estimate(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autopilot: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
}

fn estimate(args: &EstimateArgs) -> Result<()> {
    let params = match &args.params {
        Some(path) => params::ParamSet::from_toml(&read(path)?)
            .with_context(|| format!("{}", path.display()))?,
        None => params::ParamSet::default(),
    };
    let rows = parse_imu_csv(&read(&args.imu)?, &args.imu)?;
    // Read the truth before the long part so a bad file fails early.
    let truth = match &args.truth {
        Some(path) => {
            let truth = parse_truth_csv(&read(path)?, path)?;
            if truth.len() != rows.len() {
                bail!(
                    "{}: {} rows, but {} has {}",
                    path.display(),
                    truth.len(),
                    args.imu.display(),
                    rows.len()
                );
            }
            Some(truth)
        }
        None => None,
    };
    let attitudes = replay(AttitudeEstimatorConfig::from_params(&params), &rows);
    let out: Vec<_> = rows
        .iter()
        .map(|r| r.t_s)
        .zip(attitudes.iter().copied())
        .collect();
    write_atomically(&args.out, format_estimate_csv(&out).as_bytes())?;
    if let (Some(truth), Some(path)) = (truth, &args.truth) {
        let e = broad_errors(&attitudes, &truth)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{}", path.display()))?;
        println!(
            "RMSE over {} scored rows: total {:.2}°, heading {:.2}°, inclination {:.2}°",
            e.rows, e.total_deg, e.heading_deg, e.inclination_deg
        );
    }
    Ok(())
}

/// Writes to a temporary file beside `path`, then renames it over `path`, so a reader never
/// sees half a file and a failed run leaves the old one.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file name", path.display()))?;
    let tmp = path.with_file_name(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let write = || -> std::io::Result<()> {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        anyhow::Error::new(e).context(format!("cannot write {}", path.display()))
    })
}
