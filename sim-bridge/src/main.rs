//! `sim-bridge`: the physics as a MAVLink SITL. It listens on TCP 4560, starts the
//! `autopilot --hal sim` beside it, and exchanges PX4's simulator messages in lockstep:
//! one HIL_SENSOR (plus HIL_GPS, HIL_RC_INPUTS_RAW and DISTANCE_SENSOR when due) per
//! 1 ms step, then waits for HIL_ACTUATOR_CONTROLS. Faults come from `--scenario` or
//! standard input. `--mission FILE` flies a mission headless and prints a summary.

mod sitl;

use anyhow::Result;
use clap::Parser;
use sitl::inputs::{stdin_faults, MissionRun};
use sitl::options::{Cli, Command};
use sitl::step_loop::StepInputs;
use sitl::truth::TruthCsv;
use sitl::{factory_cal, launch, options, step_loop, summary};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            autopilot::say!("sim-bridge: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The run, stage by stage: options, calibration, autopilot, step loop, summary.
fn run(cli: Cli) -> Result<ExitCode> {
    if let Some(Command::Tune(args)) = &cli.command {
        sim_bridge::tune::main(args).map_err(|e| anyhow::anyhow!(e))?;
        return Ok(ExitCode::SUCCESS);
    }
    let checked = options::check(&cli)?;
    let inst = &checked.instance;
    if let Some(dir) = inst.params.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    }
    if !cli.uncalibrated {
        factory_cal::ensure_calibrated_params(
            &inst.params,
            &checked.vehicle,
            cli.seed,
            cli.board == options::Board::Pi,
        )?;
    }
    let started = std::time::SystemTime::now();
    let mut truth = cli.truth.as_deref().map(TruthCsv::create).transpose()?;
    let mut link = launch::start(&cli, inst)?;
    let log_dir = inst.log_dir.clone();
    let faults = stdin_faults();
    let mission = MissionRun::start(checked.mission.as_ref(), inst.layout.gcs_local);
    let mut sim = step_loop::new_sim(&checked.vehicle, cli.seed);
    let inputs = StepInputs {
        scenario: checked.scenario,
        faults,
        companion: checked.companion,
        home: checked.home,
        step_s: checked.step_s,
        speed: checked.speed,
        duration_s: cli.duration,
        mission: &mission,
        truth: truth.as_mut(),
    };
    let Some(flight) = step_loop::fly(&mut sim, &mut link, inputs)? else {
        return Ok(ExitCode::FAILURE);
    };
    summary::finish(flight, mission, truth, link, &log_dir, started)
}
