//! Flies the report's experiments in-process and prints their figures.
//! `cargo run --release -p sim-bridge --example experiments [-- OUT_DIR]` also writes SVG plots.

use sim_bridge::experiments as ex;

fn main() {
    let seed = 1;
    let h = ex::hover(60.0, seed);
    println!("hover 60 s: attitude RMS {:.3} deg, altitude RMS {:.4} m, horizontal RMS {:.4} m", h.attitude_rms_deg, h.altitude_rms_m, h.horizontal_rms_m);
    for yaw in [0.0, 90.0, 170.0] {
        let p = ex::pitch_step(yaw, 10.0, seed);
        println!("pitch step 10 deg at yaw {yaw}: rise {:.3} s, overshoot {:.1} %, final {:.3}", p.rise_s, p.overshoot_pct, p.final_fraction);
    }
    let m = ex::altitude_mission(seed);
    println!("altitude mission: hold max error {:.4} m, touchdown {:.3} m/s, duration {:.2} s, disarmed {}", m.hold_max_error_m, m.touchdown_speed_m_s, m.duration_s, m.disarmed);
    for yaw in [0.0, 90.0, 170.0] {
        let p = ex::position_step(yaw, seed, true);
        println!("position step at yaw {yaw}: north rise {:.2} s overshoot {:.1} %, up rise {:.2} s overshoot {:.1} %, max tilt {:.1} deg", p.north.rise_s, p.north.overshoot_pct, p.up.rise_s, p.up.overshoot_pct, p.max_tilt_deg);
    }
    for yaw in [0.0, 90.0, 170.0, 180.0] {
        let y = ex::yaw_step(yaw, seed);
        println!("yaw step to {yaw}: final error {:.2} deg, settle {:.2} s, max tilt {:.2} deg", y.final_error_deg, y.settle_s, y.max_tilt_deg);
    }
    let g = ex::gust(2.0, seed);
    println!("gust 2 m/s: max deviation {:.3} m, after 5 s {:.3} m, max tilt {:.1} deg", g.max_deviation_m, g.final_deviation_m, g.max_tilt_deg);
}
