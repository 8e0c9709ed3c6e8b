//! The report's experiments flown in one process with noise and delays on (see
//! `sim_bridge::experiments`); each asserts the goals, and prints its figures
//! (`cargo test -- --nocapture`).

use sim_bridge::experiments as ex;

#[test]
fn hover_60_s_holds_attitude_and_altitude() {
    let h = ex::hover(60.0, 11);
    println!(
        "hover: attitude RMS {:.3} deg, altitude RMS {:.4} m, horizontal RMS {:.4} m",
        h.attitude_rms_deg, h.altitude_rms_m, h.horizontal_rms_m
    );
    // Measured 0.522° at this seed: 0.416° before the horizontal filter took PX4's
    // EKF2_ACC_NOISE (0.35) instead of the altitude filter's 0.05. It follows the 2 cm GPS
    // more and tilts more for it; the price of GPS holds that no longer drift 5-10 cm.
    assert!(
        h.attitude_rms_deg < 0.56,
        "attitude RMS {:.3} deg",
        h.attitude_rms_deg
    );
    // Measured 0.30 cm at this seed, 0.28–0.37 cm over seeds 1–10; margin 0.03 cm over
    // that spread's top.
    assert!(
        h.altitude_rms_m < 0.004,
        "altitude RMS {:.4} m",
        h.altitude_rms_m
    );
    assert!(
        h.horizontal_rms_m < 0.1,
        "horizontal RMS {:.4} m",
        h.horizontal_rms_m
    );
}

/// Peak beyond the commanded step, % of the step (not beyond the settled value, which
/// may sit below the command and hide an overshoot of the command).
fn overshoot_of_command_pct(response: &[(f64, f64)], step: f64) -> f64 {
    let peak = response
        .iter()
        .map(|p| p.1)
        .fold(f64::NEG_INFINITY, f64::max);
    ((peak - step) / step * 100.0).max(0.0)
}

fn check_pitch_step(yaw_deg: f64) {
    let p = ex::pitch_step(yaw_deg, 10.0, 12);
    let over_cmd = overshoot_of_command_pct(&p.response, 10.0);
    println!(
        "pitch step at yaw {yaw_deg}: rise {:.3} s, overshoot {:.2} % of settled, {over_cmd:.2} % of command, final {:.3}",
        p.rise_s, p.overshoot_pct, p.final_fraction
    );
    // docs/results.md: rise 0.20–0.22 s; margin 0.04 s.
    assert!(p.rise_s <= 0.26, "rise {:.3} s", p.rise_s);
    // docs/results.md: 0.44–0.51 % of the command, 0.04–0.05 % of the settled value;
    // margin 0.3 %. (0 % and 0.2–0.3 % while the estimate started 0.7° off level and the
    // step settled short of the command.)
    assert!(over_cmd <= 0.8, "overshoot of the command {over_cmd:.2} %");
    assert!(
        p.overshoot_pct <= 0.35,
        "overshoot {:.2} %",
        p.overshoot_pct
    );
    // docs/results.md: settles at 100.4–100.5 % (98.2–98.9 % before); margin 0.5 %.
    assert!(
        (0.999..=1.010).contains(&p.final_fraction),
        "settled at {:.3} of the step",
        p.final_fraction
    );
}

#[test]
fn pitch_step_10_deg_at_yaw_0() {
    check_pitch_step(0.0);
}

#[test]
fn pitch_step_10_deg_at_yaw_90() {
    check_pitch_step(90.0);
}

#[test]
fn pitch_step_10_deg_at_yaw_170() {
    check_pitch_step(170.0);
}

#[test]
fn altitude_mission_takeoff_hold_land() {
    let m = ex::altitude_mission(13);
    println!(
        "mission: hold max error {:.4} m, touchdown {:.3} m/s, duration {:.2} s",
        m.hold_max_error_m, m.touchdown_speed_m_s, m.duration_s
    );
    assert!(m.disarmed, "did not land and disarm");
    // Measured 0.87 cm at this seed; bound as the twenty draws below.
    assert!(
        m.hold_max_error_m < 0.014,
        "hold error {:.4} m",
        m.hold_max_error_m
    );
    assert!(
        m.touchdown_speed_m_s < 0.3,
        "touchdown {:.3} m/s",
        m.touchdown_speed_m_s
    );
    assert!(m.duration_s < 15.0, "took {:.1} s", m.duration_s);
}

/// The seed mission's hold error is a draw from the sensor noise: over SITL runs it spreads
/// as the take-off falls on a different noise sample (the lockstep is seeded, but when the
/// client arms depends on wall time). Twenty draws give its spread: 0.43-1.30 cm, mean
/// 0.72 cm (1.14-1.84 cm before the climb's drag feed-forward and the ground readings at
/// and below zero); bound at 1.4 cm, the 1.5 cm under it.
#[test]
fn seed_mission_hold_error_over_twenty_noise_draws() {
    let errs: Vec<f64> = (1..=20)
        .map(|seed| {
            let m = ex::altitude_mission(seed);
            assert!(m.disarmed, "seed {seed}: did not land and disarm");
            m.hold_max_error_m
        })
        .collect();
    let max = errs.iter().cloned().fold(0.0, f64::max);
    let min = errs.iter().cloned().fold(f64::INFINITY, f64::min);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    println!("seed mission over 20 draws: hold max error {min:.4}-{max:.4} m, mean {mean:.4} m");
    assert!(
        max < 0.014,
        "hold error {max:.4} m in one of 20 draws: {errs:.4?}"
    );
    assert!(mean < 0.009, "mean hold error {mean:.4} m: {errs:.4?}");
}

fn check_position_step(yaw_deg: f64) {
    // Without sensor noise the response must not overshoot beyond the slow drift of the
    // estimator's residual tilt error (about 1 cm; see the README).
    let clean = ex::position_step(yaw_deg, 14, false);
    println!(
        "position step at yaw {yaw_deg}, noise off: north rise {:.2} s overshoot {:.2} %, up rise {:.2} s overshoot {:.2} %",
        clean.north.rise_s, clean.north.overshoot_pct, clean.up.rise_s, clean.up.overshoot_pct
    );
    assert!(
        clean.north.overshoot_pct < 1.5 && clean.up.overshoot_pct < 1.5,
        "overshoot without noise"
    );
    // With noise the peak stays within the hover wander (2 cm RMS).
    let p = ex::position_step(yaw_deg, 14, true);
    println!(
        "position step at yaw {yaw_deg}: north rise {:.2} s overshoot {:.2} %, up rise {:.2} s overshoot {:.2} %, max tilt {:.1} deg",
        p.north.rise_s, p.north.overshoot_pct, p.up.rise_s, p.up.overshoot_pct, p.max_tilt_deg
    );
    // README: N 0.15–0.4 %, up 0.4–0.75 %; margin 0.2 % and 0.15 %.
    assert!(
        p.north.overshoot_pct < 0.6 && p.up.overshoot_pct < 0.9,
        "overshoot with noise"
    );
    assert!(p.north.rise_s < 4.0 && p.up.rise_s < 4.0);
    assert!(
        (p.north.final_fraction - 1.0).abs() < 0.05 && (p.up.final_fraction - 1.0).abs() < 0.05
    );
}

#[test]
fn position_step_1_m_north_1_m_up_at_yaw_0() {
    check_position_step(0.0);
}

#[test]
fn position_step_at_yaw_90() {
    check_position_step(90.0);
}

#[test]
fn position_step_at_yaw_170() {
    check_position_step(170.0);
}

#[test]
fn yaw_control_at_any_heading() {
    for yaw in [0.0, 90.0, 170.0, 180.0] {
        let y = ex::yaw_step(yaw, 15);
        println!(
            "yaw to {yaw}: final error {:.2} deg, settle {:.2} s, max tilt {:.2} deg",
            y.final_error_deg, y.settle_s, y.max_tilt_deg
        );
        // README: error ≤ 0.3° (measured ≤ 0.08°); the claim itself is the bound.
        assert!(
            y.final_error_deg <= 0.3,
            "yaw {yaw}: error {:.2} deg",
            y.final_error_deg
        );
        // The report's controller rang in roll/pitch when yawed; here tilt stays small.
        // Measured 1.42–1.47° over the four headings at this seed, 1.47° at yaw 0 (no turn:
        // it is the hover's tilt noise, 1.10–1.15° before EKF2_ACC_NOISE 0.35, see the
        // hover test); margin 0.08°.
        assert!(
            y.max_tilt_deg < 1.55,
            "yaw {yaw}: tilt {:.2} deg",
            y.max_tilt_deg
        );
        // README: settled in 2.9 / 4.7 / 4.9 s; margin 0.5 s.
        assert!(y.settle_s < 5.4, "yaw {yaw}: settle {:.2} s", y.settle_s);
    }
}

#[test]
fn gust_of_2_m_s_is_rejected() {
    let g = ex::gust(2.0, 16);
    println!(
        "gust: max deviation {:.3} m, after 5 s {:.3} m, max tilt {:.1} deg",
        g.max_deviation_m, g.final_deviation_m, g.max_tilt_deg
    );
    // README: max drift 8.9 cm (seed 1; 7.4 cm here); margin 1 cm.
    assert!(g.max_deviation_m < 0.10, "blown {:.3} m", g.max_deviation_m);
    // README: 0.4 cm after 5 s at seed 1 and 2.4 cm at this seed, "≤ 3 cm" asserted.
    assert!(
        g.final_deviation_m < 0.03,
        "did not return: {:.3} m",
        g.final_deviation_m
    );
}

// ---- Issue 18: the report's 48 % and ~100 %, and robustness of the defaults ----
// Figures quoted in the README's "Closed loop in one process" ablation; margins here are
// a few times the seed-to-seed spread.

use sim_bridge::report::ablation::{self as ab, Row, RowResult};
use sim_bridge::report::StepMetrics;

fn find(rows: &[Row], prefix: &str) -> Row {
    rows.iter()
        .find(|r| r.label.starts_with(prefix))
        .unwrap_or_else(|| panic!("no row {prefix}"))
        .clone()
}

fn show(r: &RowResult) {
    println!(
        "{}: truth {:.1} % / {:.3} s, estimate {:.1} % / {:.3} s, settled {:.2} deg, stepinfo {:.0} %, clipped {:.1} %",
        r.label,
        r.truth_overshoot_pct.mean,
        r.truth_rise_s.mean,
        r.est_overshoot_pct.mean,
        r.est_rise_s.mean,
        r.est_settled_deg.mean,
        r.est_overshoot_vs_settled_pct.mean,
        r.saturated_share * 100.0
    );
}

#[test]
fn report_simulation_48_percent_comes_from_a_kgf_torque() {
    let rows = ab::simulation_rows();
    let run = |p: &str| {
        let r = ab::run_row(&find(&rows, p), &[1]);
        show(&r);
        r
    };
    // The LQR as designed: ζ = 1/√2, 4 %.
    let s7 = run("S7 ");
    assert!(s7.est_overshoot_pct.mean < 6.0);
    // Its torque divided by g: 48.9 % (report 48 %), rise 0.27 s 10–90 %, 0.41 s 0–100 %.
    let s8 = run("S8 ");
    assert!((s8.est_overshoot_pct.mean - 48.9).abs() < 3.0);
    assert!((s8.est_rise_s.mean - 0.27).abs() < 0.03);
    assert!((s8.est_rise_0_100_s.mean - 0.41).abs() < 0.03);
    // The law as written stops at half the command.
    let s2 = run("S2 ");
    assert!((s2.est_settled_deg.mean - 5.0).abs() < 0.1);
    // The printed slips give no step response at all.
    let s3 = run("S3 ");
    assert!(
        s3.est_settled_deg.mean < 0.0,
        "Algorithm 1 as printed drifts the wrong way"
    );
    let s4 = run("S4 ");
    assert!(
        s4.care_refusals >= 900,
        "eq. 40 as printed has no CARE solution at hover"
    );
}

#[test]
fn report_flight_overshoot_from_the_kg_reading_and_its_loop() {
    let rows = ab::flight_rows();
    let seeds = [1, 2];
    let run = |p: &str| {
        let r = ab::run_row(&find(&rows, p), &seeds);
        show(&r);
        r
    };
    // The shipped core with the report's weights (the measurement).
    let f0 = run("F0 ");
    // Measured 8.2 % (7.6 % before the estimate arrived level at take-off); margin 0.5 %.
    assert!(f0.truth_overshoot_pct.mean < 8.7 && f0.truth_rise_s.mean < 0.2);
    // With the N/ms reading the step clips the pulses; the report saw no clipping.
    let f1 = run("F1 ");
    assert!(f1.saturated_share > 0.02);
    // All the report's conditions, the law as written: settles near the report's 5°.
    let c2 = run("C2 ");
    assert_eq!(c2.saturated_share, 0.0);
    assert!((c2.est_settled_deg.mean - 5.1).abs() < 0.5);
    assert!((c2.est_overshoot_vs_settled_pct.mean - 70.0).abs() < 10.0);
    // The same with the difference law: the true pitch overshoots ~100 %, the logged
    // estimate ~42 %, rise 0.34 s.
    let c7 = run("C7 ");
    assert!((c7.truth_overshoot_pct.mean - 101.3).abs() < 10.0);
    assert!((c7.truth_rise_s.mean - 0.34).abs() < 0.04);
    assert!((c7.est_overshoot_pct.mean - 41.8).abs() < 6.0);
}

/// The uncertainty range a tuning sweep should use (README, "Weights and the report's"):
/// inertia ×0.1 (a Phantom 1 from its parts, 0.008 kg·m²) to ×1 (the report's 0.081, which
/// its data support), thrust per pulse ±12 % about the vehicle file's (a 3S pack from
/// 12.6 V to 11.1 V is ×0.78 in thrust), rotor lag 20–60 ms (the report's data cannot
/// tell 30 from 60 ms: rows C7 and C8). The flight core keeps the vehicle file.
const INERTIA_SCALE: [f64; 2] = [0.1, 1.0];
const THRUST_SCALE: [f64; 2] = [0.88, 1.12];

fn worst_default_overshoot(lags_s: &[f64]) -> f64 {
    let d = params::ParamSet::default();
    let (q_ang, q_rate, r) = (
        d.get(params::Param::ATT_LQR_Q_ANG),
        d.get(params::Param::ATT_LQR_Q_RATE),
        d.get(params::Param::ATT_LQR_R),
    );
    let mut worst = 0.0f64;
    for j in INERTIA_SCALE {
        for k in THRUST_SCALE {
            for &lag in lags_s {
                let mut v = params::Vehicle::default();
                v.inertia_kg_m2 = v.inertia_kg_m2.map(|x| x * j);
                v.motor.thrust_slope_n_per_ms *= k;
                v.motor.time_constant_s = lag;
                let (truth, _) = ab::shipped_core_step(q_ang, q_rate, r, v, 21);
                let m = StepMetrics::of(&truth, ab::STEP_DEG);
                println!(
                    "defaults at inertia ×{j}, thrust ×{k}, lag {lag} s: overshoot {:.2} %, rise {:.3} s",
                    m.overshoot_pct, m.rise_s
                );
                worst = worst.max(m.overshoot_pct);
            }
        }
    }
    worst
}

#[test]
fn default_weights_stay_below_5_percent_overshoot_across_the_uncertainty_range() {
    // With the in-flight thrust scale (MPC_USE_HTE) and ATT_LQR_Q_RATE = 0.1 the worst case
    // is 2.63 % at this seed (inertia ×1, thrust ×1.12, 60 ms; 2.48–3.30 % over seeds
    // 21–24, so the draw matters more than the margin). It was 1.79 % (1.55–3.15 %) before
    // the hover ahead of the step took the plan's acceleration and trusted its tilt more
    // (estimator/motion.rs), which the step starts from; 0.56 % before the estimate
    // arrived level at take-off, when the step settled ~1.5 % short and hid as much.
    // ATT_LQR_Q_RATE = 0.05 gave 9.05 % there. Margin 0.37 %.
    let worst = worst_default_overshoot(&[0.02, 0.04, 0.06]);
    println!("worst overshoot over the uncertainty range {worst:.2} %");
    assert!(worst < 3.0, "worst overshoot {worst:.2} %");
}
