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
    assert!(
        h.attitude_rms_deg < 0.5,
        "attitude RMS {:.3} deg",
        h.attitude_rms_deg
    );
    assert!(
        h.altitude_rms_m < 0.01,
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
    // README: rise 0.18–0.19 s; margin 0.02 s.
    assert!(p.rise_s <= 0.21, "rise {:.3} s", p.rise_s);
    // README: overshoot 0.2–0.3 %; margin 0.2 %, against the command and the settled value.
    assert!(over_cmd <= 0.5, "overshoot of the command {over_cmd:.2} %");
    assert!(p.overshoot_pct <= 0.5, "overshoot {:.2} %", p.overshoot_pct);
    // README: settles at 98.2–98.9 % (the estimator's tilt error); margin 0.5 %.
    assert!(
        (0.977..=0.994).contains(&p.final_fraction),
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
    assert!(
        m.hold_max_error_m <= 0.02,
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
    // README: N 0.2–0.4 %, up ≤ 0.15 %; margin 0.2 % and 0.15 %.
    assert!(
        p.north.overshoot_pct < 0.6 && p.up.overshoot_pct < 0.3,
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
        // README: tilt ≤ 1.1°; margin 0.1°.
        assert!(
            y.max_tilt_deg < 1.2,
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
    // README: max drift 8.3 cm (seed 1; 7.9 cm here); margin 2 cm.
    assert!(g.max_deviation_m < 0.10, "blown {:.3} m", g.max_deviation_m);
    // README: 0.4 cm after 5 s at seed 1 and 2.4 cm at this seed, "≤ 3 cm" asserted.
    assert!(
        g.final_deviation_m < 0.03,
        "did not return: {:.3} m",
        g.final_deviation_m
    );
}
