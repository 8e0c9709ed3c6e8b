//! The ablation table of issue 18: a 10° pitch step with the report's weights, starting
//! from the shipped model and adding the report's conditions one at a time and together,
//! over several seeds. Printed by `cargo run --release -p sim-bridge --example experiments
//! -- --ablation`.

use crate::experiments::ClosedLoop;
use autopilot::flight::{Command, Setpoint};
use nalgebra::UnitQuaternion;
use params::{Param, ParamSet, Vehicle};

use super::controller::{ErrorForm, Linearization, ReportControllerConfig};
use super::estimator::ReportEstimatorConfig;
use super::flight::{self, Conditions, ThrustReading};
use super::simulation::{self, Propagator, ReportSimConfig};
use super::timing::LoopTiming;
use super::StepMetrics;

/// The report's figures: overshoot %, rise s (simulation R = 0.1, flight R = 0.2).
pub const REPORT_SIMULATION: (f64, f64) = (48.0, 0.5);
pub const REPORT_FLIGHT: (f64, f64) = (100.0, 0.5);
/// "Within ±25 %" of a figure.
pub const MATCH_TOLERANCE: f64 = 0.25;

/// Seconds of level hover before the step, and of response after it.
pub const SETTLE_S: f64 = 2.0;
pub const STEP_S: f64 = 4.0;
pub const STEP_DEG: f64 = 10.0;

/// What a row flies.
#[derive(Clone, Debug)]
pub enum Setup {
    /// The shipped flight core (estimator, LQR, mixer) with ATT_LQR_* set, on the shipped model.
    ShippedCore { q_ang: f64, q_rate: f64, r: f64 },
    /// The report's loop on the shipped vehicle model.
    Flight(Conditions),
    /// The report's own simulator (deterministic: one run).
    Simulation(ReportSimConfig),
}

#[derive(Clone, Debug)]
pub struct Row {
    pub label: String,
    pub setup: Setup,
}

/// Mean and range over seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(v: &[f64]) -> Self {
        Spread {
            mean: v.iter().sum::<f64>() / v.len().max(1) as f64,
            min: v.iter().cloned().fold(f64::INFINITY, f64::min),
            max: v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        }
    }

    fn show(&self, digits: usize) -> String {
        if !self.mean.is_finite() {
            return "—".into();
        }
        if (self.max - self.min).abs() < 0.5 * 10f64.powi(-(digits as i32)) {
            format!("{:.*}", digits, self.mean)
        } else {
            format!(
                "{:.*} ({:.*}–{:.*})",
                digits, self.mean, digits, self.min, digits, self.max
            )
        }
    }
}

/// Figures of one row: on the true pitch and on the estimate the loop logged.
#[derive(Clone, Debug)]
pub struct RowResult {
    pub label: String,
    pub truth_overshoot_pct: Spread,
    pub truth_rise_s: Spread,
    pub truth_end_deg: Spread,
    pub est_overshoot_pct: Spread,
    pub est_rise_s: Spread,
    pub est_rise_0_100_s: Spread,
    pub est_overshoot_vs_settled_pct: Spread,
    pub est_rise_vs_settled_s: Spread,
    pub est_settled_deg: Spread,
    pub est_peak_deg: Spread,
    pub est_peak_time_s: Spread,
    /// Share of passes after the step with a clipped pulse (the report: never saturated).
    pub saturated_share: f64,
    pub mean_period_ms: f64,
    /// Passes on which the CARE refused, summed over seeds.
    pub care_refusals: u32,
}

impl RowResult {
    /// Whether the means on the estimate (what the report logged), measured against the
    /// command, are within ±25 % of `target` (overshoot %, rise s).
    pub fn matches_against_command(&self, target: (f64, f64)) -> bool {
        within(self.est_overshoot_pct.mean, target.0) && within(self.est_rise_s.mean, target.1)
    }

    /// The same on the true pitch.
    pub fn truth_matches_against_command(&self, target: (f64, f64)) -> bool {
        within(self.truth_overshoot_pct.mean, target.0) && within(self.truth_rise_s.mean, target.1)
    }

    /// The same against the settled value, as MATLAB's `stepinfo` measures.
    pub fn matches_against_settled(&self, target: (f64, f64)) -> bool {
        within(self.est_overshoot_vs_settled_pct.mean, target.0)
            && within(self.est_rise_vs_settled_s.mean, target.1)
    }
}

fn within(x: f64, target: f64) -> bool {
    (x - target).abs() <= MATCH_TOLERANCE * target
}

/// (s since the step, pitch deg) samples.
pub type Response = Vec<(f64, f64)>;

/// The shipped flight core's 10° step with the given weights, its vehicle file the shipped
/// one and `plant` flown: (truth, estimate) responses.
pub fn shipped_core_step(
    q_ang: f64,
    q_rate: f64,
    r: f64,
    plant: Vehicle,
    seed: u64,
) -> (Response, Response) {
    let mut params = ParamSet::default();
    for (name, v) in [
        (Param::ATT_LQR_Q_ANG, q_ang),
        (Param::ATT_LQR_Q_RATE, q_rate),
        (Param::ATT_LQR_R, r),
        (Param::ATT_LQR_Q_YAW, 1.0),
    ] {
        params.set(name, v).expect("weights within range");
    }
    let cfg = crate::SimConfig {
        seed,
        ..crate::SimConfig::default()
    };
    let mut cl = ClosedLoop::with_plant(plant, Vehicle::default(), params, 0.0, cfg);
    // Not `take_off_and_settle`: a plant whose thrust differs from the vehicle file's
    // hovers off the take-off height (the altitude loop has no integrator during take-off),
    // and the attitude step does not need the take-off to finish.
    cl.run(crate::experiments::GROUND_SETTLE_S, |_| {});
    cl.command(Command::Arm);
    cl.command(Command::Takeoff { alt_m: Some(1.0) });
    let mut waited = 0.0;
    while cl.core.telemetry().mode != autopilot::flight::Mode::Hold && waited < 6.0 {
        cl.run(0.1, |_| {});
        waited += 0.1;
    }
    cl.run(SETTLE_S, |_| {});
    let alt_m = -cl.core.telemetry().target.pos_ned_m.z;
    let q_ref = UnitQuaternion::from_euler_angles(0.0, STEP_DEG.to_radians(), 0.0);
    cl.command(Command::Offboard(Setpoint::AttitudeAltitude {
        q_ref,
        alt_m,
    }));
    let t0 = cl.sim.time_s();
    let (mut truth, mut est) = (vec![], vec![]);
    cl.run(STEP_S, |s| {
        truth.push((s.t_s - t0, s.truth.attitude.euler_angles().1.to_degrees()));
        est.push((s.t_s - t0, s.est_attitude.euler_angles().1.to_degrees()));
    });
    (truth, est)
}

/// Flies `row` once per seed (once for the deterministic simulator).
pub fn run_row(row: &Row, seeds: &[u64]) -> RowResult {
    let mut truth = vec![];
    let mut est = vec![];
    let mut period_s = vec![];
    let mut saturated = vec![];
    let mut refusals = 0;
    match &row.setup {
        Setup::ShippedCore { q_ang, q_rate, r } => {
            for &seed in seeds {
                let (t, e) = shipped_core_step(*q_ang, *q_rate, *r, Vehicle::default(), seed);
                truth.push(StepMetrics::of(&t, STEP_DEG));
                est.push(StepMetrics::of(&e, STEP_DEG));
                period_s.push(0.001);
            }
        }
        Setup::Flight(cond) => {
            let vehicle = Vehicle::default();
            for &seed in seeds {
                let f = flight::pitch_step(&vehicle, cond, STEP_DEG, SETTLE_S, STEP_S, seed);
                truth.push(StepMetrics::of(&f.truth, STEP_DEG));
                est.push(StepMetrics::of(&f.estimate, STEP_DEG));
                period_s.push(f.mean_period_s);
                saturated.push(f.saturated_share);
                refusals += f.care_refusals;
            }
        }
        Setup::Simulation(cfg) => {
            let s = simulation::pitch_step(cfg, STEP_DEG, STEP_S);
            let m = StepMetrics::of(&s.response, STEP_DEG);
            truth.push(m);
            est.push(m);
            period_s.push(cfg.loop_period_s);
            refusals += s.care_refusals;
        }
    }
    let col = |v: &[StepMetrics], f: fn(&StepMetrics) -> f64| {
        Spread::of(&v.iter().map(f).collect::<Vec<_>>())
    };
    RowResult {
        label: row.label.clone(),
        truth_overshoot_pct: col(&truth, |m| m.overshoot_pct),
        truth_rise_s: col(&truth, |m| m.rise_s),
        truth_end_deg: col(&truth, |m| m.end),
        est_overshoot_pct: col(&est, |m| m.overshoot_pct),
        est_rise_s: col(&est, |m| m.rise_s),
        est_rise_0_100_s: col(&est, |m| m.rise_0_100_s),
        est_overshoot_vs_settled_pct: col(&est, |m| m.overshoot_vs_settled_pct),
        est_rise_vs_settled_s: col(&est, |m| m.rise_vs_settled_s),
        est_settled_deg: col(&est, |m| m.settled),
        est_peak_deg: col(&est, |m| m.peak),
        est_peak_time_s: col(&est, |m| m.peak_time_s),
        saturated_share: if saturated.is_empty() {
            f64::NAN
        } else {
            saturated.iter().sum::<f64>() / saturated.len() as f64
        },
        mean_period_ms: period_s.iter().sum::<f64>() / period_s.len().max(1) as f64 * 1e3,
        care_refusals: refusals,
    }
}

fn row(label: &str, setup: Setup) -> Row {
    Row {
        label: label.into(),
        setup,
    }
}

/// The report's own simulator, condition by condition (R = 0.1, perfect knowledge).
pub fn simulation_rows() -> Vec<Row> {
    let base = ReportSimConfig::report();
    let one_ms = ReportSimConfig {
        loop_period_s: 0.001,
        ..base
    };
    let kgf = 1.0 / params::GRAVITY_M_S2;
    let difference = ReportControllerConfig {
        error_form: ErrorForm::Difference,
        ..base.controller
    };
    let printed_lin = ReportControllerConfig {
        linearization: Linearization::AsPrinted,
        ..base.controller
    };
    vec![
        row(
            "S1 LQR + variational integrator, 1 ms ZOH",
            Setup::Simulation(one_ms),
        ),
        row("S2 + 4 ms ZOH (the 100 kbps loop)", Setup::Simulation(base)),
        row(
            "S3 S2 + Algorithm 1 as printed",
            Setup::Simulation(ReportSimConfig {
                propagator: Propagator::Algorithm1AsPrinted,
                ..base
            }),
        ),
        row(
            "S4 S2 + eqs. 40–41 as printed",
            Setup::Simulation(ReportSimConfig {
                controller: printed_lin,
                ..base
            }),
        ),
        row(
            "S5 S2 + torque in kgf·m (thrust fit read in kg)",
            Setup::Simulation(ReportSimConfig {
                torque_scale: kgf,
                ..base
            }),
        ),
        row(
            "S6 S5 at 1 ms ZOH",
            Setup::Simulation(ReportSimConfig {
                torque_scale: kgf,
                ..one_ms
            }),
        ),
        row(
            "S7 S2 with the difference law (settles at the command)",
            Setup::Simulation(ReportSimConfig {
                controller: difference,
                ..base
            }),
        ),
        row(
            "S8 S7 + torque in kgf·m",
            Setup::Simulation(ReportSimConfig {
                controller: difference,
                torque_scale: kgf,
                ..base
            }),
        ),
        row(
            "S9 S8 + Algorithm 1 as printed",
            Setup::Simulation(ReportSimConfig {
                controller: difference,
                torque_scale: kgf,
                propagator: Propagator::Algorithm1AsPrinted,
                ..base
            }),
        ),
    ]
}

/// The report's flight loop on the shipped model, condition by condition (R = 0.2).
pub fn flight_rows() -> Vec<Row> {
    let base = Conditions::shipped();
    let est = Some(ReportEstimatorConfig::default());
    let with = |f: &dyn Fn(&mut Conditions)| {
        let mut c = base;
        f(&mut c);
        Setup::Flight(c)
    };
    let all_but_units = |c: &mut Conditions| {
        c.estimator = est;
        c.timing = Some(LoopTiming::report(100.0));
        c.pwm_quantized = true;
        c.battery_thrust_scale = BATTERY_SAG_THRUST_SCALE;
    };
    vec![
        row(
            "F0 shipped flight core, ATT_LQR Q 100/0, R 0.2",
            Setup::ShippedCore {
                q_ang: 100.0,
                q_rate: 0.0,
                r: 0.2,
            },
        ),
        row(
            "F1 report controller, true attitude, 1 kHz, shipped plant",
            with(&|_| {}),
        ),
        row(
            "F2 F1 + report estimator (30 Hz LPF → FQA → EKF, no bias)",
            with(&|c| c.estimator = est),
        ),
        row(
            "F3 F1 + I²C loop at 100 kbps (4.2 ms, jitter)",
            with(&|c| c.timing = Some(LoopTiming::report(100.0))),
        ),
        row(
            "F4 F1 + I²C loop at 400 kbps (2.0 ms)",
            with(&|c| c.timing = Some(LoopTiming::report(400.0))),
        ),
        row(
            "F5 F1 + I²C loop at 600 kbps (1.7 ms)",
            with(&|c| c.timing = Some(LoopTiming::report(600.0))),
        ),
        row(
            "F6 F1 + pigpio 8-bit PWM (9.8 µs steps)",
            with(&|c| c.pwm_quantized = true),
        ),
        row(
            "F7 F1 + thrust fit read as kg/ms (torque ÷ g)",
            with(&|c| c.thrust_reading = ThrustReading::KgPerMs),
        ),
        row(
            "F8 F1 + thrust fit with its 1.16 intercept",
            with(&|c| c.thrust_reading = ThrustReading::NewtonPerMsWithIntercept),
        ),
        row(
            "F9 F1 + plant really kgf/ms (torque × g)",
            with(&|c| c.thrust_reading = ThrustReading::PlantKgPerMs),
        ),
        row(
            "F10 F1 + motor lag 60 ms (shipped 30)",
            with(&|c| c.motor_lag_s = 0.06),
        ),
        row(
            "F11 F1 + battery at 11.1 V (thrust × 0.78)",
            with(&|c| c.battery_thrust_scale = BATTERY_SAG_THRUST_SCALE),
        ),
        row(
            "F12 F1 + integrator (1/s)",
            with(&|c| c.controller.integrator_per_s = 1.0),
        ),
        row(
            "F13 F2 + gyro low-passed too",
            with(&|c| {
                c.estimator = Some(ReportEstimatorConfig {
                    filter_gyro: true,
                    ..ReportEstimatorConfig::default()
                })
            }),
        ),
        row("C1 F2+F3+F6+F11 (all but the units)", with(&all_but_units)),
        row(
            "C2 C1 + kg/ms",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
            }),
        ),
        row(
            "C3 C2 at 400 kbps",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.timing = Some(LoopTiming::report(400.0));
            }),
        ),
        row(
            "C4 C2 + motor lag 60 ms",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.motor_lag_s = 0.06;
            }),
        ),
        row(
            "C5 C2 + gyro low-passed",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.estimator = Some(ReportEstimatorConfig {
                    filter_gyro: true,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
        row(
            "C7 C2 with the difference law",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
            }),
        ),
        row(
            "C8 C7 + motor lag 60 ms",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.motor_lag_s = 0.06;
            }),
        ),
        row(
            "C9 C7 + gyro low-passed",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.estimator = Some(ReportEstimatorConfig {
                    filter_gyro: true,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
        row(
            "C10 C7 at 400 kbps",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.timing = Some(LoopTiming::report(400.0));
            }),
        ),
        row(
            "C11 C7 without the report estimator (true attitude)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.estimator = None;
            }),
        ),
        row(
            "C12 C7 with a physical Phantom inertia (×0.1: 0.008 kg·m²)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.plant_inertia_scale = 0.1;
            }),
        ),
        row(
            "C13 C12 with the N/ms reading",
            with(&|c| {
                all_but_units(c);
                c.controller.error_form = ErrorForm::Difference;
                c.plant_inertia_scale = 0.1;
            }),
        ),
        row(
            "C14 C5 + motor lag 60 ms",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.motor_lag_s = 0.06;
                c.estimator = Some(ReportEstimatorConfig {
                    filter_gyro: true,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
        row(
            "F14 F1 with ESCs latching at every 0.5 ms physics step (no 400 Hz hold)",
            with(&|c| c.esc_rate_hz = 2000.0),
        ),
        row(
            "C15 C2 + integrator (1/s)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.integrator_per_s = 1.0;
            }),
        ),
        row(
            "C16 C7 with the EKF trusting the FQA 3× more (Σz 0.003)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.estimator = Some(ReportEstimatorConfig {
                    fqa_noise: 0.003,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
        row(
            "C17 C7 with the EKF trusting the FQA 3× less (Σz 0.03)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.estimator = Some(ReportEstimatorConfig {
                    fqa_noise: 0.03,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
        row(
            "C18 C7 with eq. 58's α as printed (Δt/(2πf + Δt): a 0.0008 Hz cut-off)",
            with(&|c| {
                all_but_units(c);
                c.thrust_reading = ThrustReading::KgPerMs;
                c.controller.error_form = ErrorForm::Difference;
                c.estimator = Some(ReportEstimatorConfig {
                    lowpass_hz: PRINTED_EQ58_CUTOFF_HZ,
                    ..ReportEstimatorConfig::default()
                });
            }),
        ),
    ]
}

/// The cut-off the report's printed α = Δt/(2πf + Δt) amounts to for f = 30 Hz: an RC of
/// 2π·30 s.
pub const PRINTED_EQ58_CUTOFF_HZ: f64 =
    1.0 / (2.0 * std::f64::consts::PI * 2.0 * std::f64::consts::PI * 30.0);

/// Thrust per pulse at 11.1 V (the report's nominal 3S) relative to a full 12.6 V pack:
/// rotor speed scales with voltage, thrust with its square.
pub const BATTERY_SAG_THRUST_SCALE: f64 = (11.1 / 12.6) * (11.1 / 12.6);

fn yes(b: bool) -> &'static str {
    if b {
        "**yes**"
    } else {
        "no"
    }
}

/// Markdown table of `results`; the ±25 % columns mark rows within it of `target`.
pub fn table(results: &[RowResult], target: (f64, f64)) -> String {
    let mut s = String::from(
        "| row | true pitch: overshoot % | rise s | at 4 s ° | ±25 % | estimate: overshoot % | rise s | 0–100 % s | ±25 % | estimate settled ° | stepinfo overshoot % | stepinfo rise s | ±25 % | clipped | loop ms |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in results {
        let refused = if r.care_refusals > 0 {
            format!(" (CARE refused {}×)", r.care_refusals)
        } else {
            String::new()
        };
        let clipped = if r.saturated_share.is_nan() {
            "—".to_string()
        } else {
            format!("{:.0} %", r.saturated_share * 100.0)
        };
        s += &format!(
            "| {}{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} |\n",
            r.label,
            refused,
            r.truth_overshoot_pct.show(1),
            r.truth_rise_s.show(2),
            r.truth_end_deg.show(1),
            yes(r.truth_matches_against_command(target)),
            r.est_overshoot_pct.show(1),
            r.est_rise_s.show(2),
            r.est_rise_0_100_s.show(2),
            yes(r.matches_against_command(target)),
            r.est_settled_deg.show(1),
            r.est_overshoot_vs_settled_pct.show(0),
            r.est_rise_vs_settled_s.show(2),
            yes(r.matches_against_settled(target)),
            clipped,
            r.mean_period_ms,
        );
    }
    s
}
