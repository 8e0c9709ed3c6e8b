//! Flies the report's experiments in-process, prints their figures, and with an output
//! folder draws them as SVG:
//! `cargo run --release -p sim-bridge --example experiments -- docs/plots`
//!
//! `-- --ablation [docs/plots]` prints instead the issue-18 ablation table: the report's
//! simulation and flight conditions added one at a time to the shipped model (see
//! `sim_bridge::report`), and with a folder draws `report_reproduction.svg`.

use plotters::prelude::*;
use sim_bridge::experiments as ex;
use std::path::{Path, PathBuf};

type Series<'a> = (&'a str, Vec<(f64, f64)>, RGBColor);

/// A line chart of `series` with a title and axis labels, written to `path`.
fn chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), Box<dyn std::error::Error>> {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (_, pts, _) in series {
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    let pad = 0.05 * (y1 - y0).max(1e-6);
    let root = SVGBackend::new(path, (800, 450)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    c.configure_mesh().x_desc(x_label).y_desc(y_label).draw()?;
    for (name, pts, color) in series {
        let color = *color;
        c.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Seeds of the ablation's noisy rows.
const ABLATION_SEEDS: [u64; 3] = [1, 2, 3];

/// The ablation table, and with `out` its plot of the key rows (seed 1).
fn ablation(out: Option<&Path>) -> Result<(), Box<dyn std::error::Error>> {
    use sim_bridge::report::ablation as ab;
    println!("10° pitch step, measured against the command; flight rows: mean (min–max) over seeds {ABLATION_SEEDS:?}\n");
    println!(
        "Report simulation (R = 0.1, perfect knowledge, torque input); the report: 48 %, 0.5 s\n"
    );
    let sim: Vec<_> = ab::simulation_rows()
        .iter()
        .map(|r| ab::run_row(r, &[1]))
        .collect();
    println!("{}", ab::table(&sim, ab::REPORT_SIMULATION));
    println!("Report flight (R = 0.2) on the shipped vehicle model; the report: ~100 %, 0.5 s\n");
    let flight: Vec<_> = ab::flight_rows()
        .iter()
        .map(|r| ab::run_row(r, &ABLATION_SEEDS))
        .collect();
    println!("{}", ab::table(&flight, ab::REPORT_FLIGHT));
    let Some(dir) = out else { return Ok(()) };
    let rows: Vec<ab::Row> = ab::simulation_rows()
        .into_iter()
        .chain(ab::flight_rows())
        .collect();
    let pick = |prefix: &str| {
        rows.iter()
            .find(|r| r.label.starts_with(prefix))
            .expect("row exists")
            .setup
            .clone()
    };
    let vehicle = params::Vehicle::default();
    let (f0, _) = ab::shipped_core_step(100.0, 0.0, 0.2, vehicle.clone(), 1);
    let ab::Setup::Simulation(s8) = pick("S8 ") else {
        unreachable!()
    };
    let s8 = sim_bridge::report::simulation::pitch_step(&s8, ab::STEP_DEG, ab::STEP_S).response;
    let flown = |prefix: &str| {
        let ab::Setup::Flight(c) = pick(prefix) else {
            unreachable!()
        };
        sim_bridge::report::flight::pitch_step(
            &vehicle,
            &c,
            ab::STEP_DEG,
            ab::SETTLE_S,
            ab::STEP_S,
            1,
        )
    };
    let c2 = flown("C2 ");
    let c7 = flown("C7 ");
    chart(
        &dir.join("report_reproduction.svg"),
        "10° pitch step with the report's weights (seed 1)",
        "s after step",
        "pitch, deg",
        &[
            ("F0 shipped flight core (truth)", f0, BLACK),
            ("S8 report simulation, torque in kgf·m", s8, BLUE),
            ("C7 report flight, difference law (truth)", c7.truth, RED),
            ("C7 same, logged estimate", c7.estimate, MAGENTA),
            (
                "C2 report flight, law as written (estimate)",
                c2.estimate,
                GREEN,
            ),
        ],
    )?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out: Option<PathBuf> = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .map(PathBuf::from);
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir)?;
    }
    if std::env::args().any(|a| a == "--ablation") {
        return ablation(out.as_deref());
    }
    let seed = 1;
    let h = ex::hover(60.0, seed);
    println!(
        "hover 60 s: attitude RMS {:.3} deg, altitude RMS {:.4} m, horizontal RMS {:.4} m",
        h.attitude_rms_deg, h.altitude_rms_m, h.horizontal_rms_m
    );
    let mut pitch = vec![];
    for (yaw, color) in [(0.0, BLUE), (90.0, RED), (170.0, GREEN)] {
        let p = ex::pitch_step(yaw, 10.0, seed);
        println!(
            "pitch step 10 deg at yaw {yaw}: rise {:.3} s, overshoot {:.2} %, settled at {:.3} of the step",
            p.rise_s, p.overshoot_pct, p.final_fraction
        );
        pitch.push((format!("yaw {yaw}°"), p.response, color));
    }
    let m = ex::altitude_mission(seed);
    println!(
        "altitude mission: hold max error {:.4} m, touchdown {:.3} m/s, duration {:.2} s, disarmed {}",
        m.hold_max_error_m, m.touchdown_speed_m_s, m.duration_s, m.disarmed
    );
    let mut pos = vec![];
    for yaw in [0.0, 90.0, 170.0] {
        let p = ex::position_step(yaw, seed, true);
        println!(
            "position step at yaw {yaw}: north rise {:.2} s overshoot {:.2} %, up rise {:.2} s overshoot {:.2} %, max tilt {:.1} deg",
            p.north.rise_s, p.north.overshoot_pct, p.up.rise_s, p.up.overshoot_pct, p.max_tilt_deg
        );
        if yaw == 0.0 {
            pos.push(p);
        }
    }
    for yaw in [0.0, 90.0, 170.0, 180.0] {
        let y = ex::yaw_step(yaw, seed);
        println!(
            "yaw step to {yaw}: final error {:.2} deg, settle {:.2} s, max tilt {:.2} deg",
            y.final_error_deg, y.settle_s, y.max_tilt_deg
        );
    }
    let g = ex::gust(2.0, seed);
    println!(
        "gust 2 m/s: max deviation {:.3} m, after 5 s {:.3} m, max tilt {:.1} deg",
        g.max_deviation_m, g.final_deviation_m, g.max_tilt_deg
    );

    let Some(dir) = out else { return Ok(()) };
    let series: Vec<Series> = pitch
        .iter()
        .map(|(n, r, c)| (n.as_str(), r.clone(), *c))
        .collect();
    chart(
        &dir.join("pitch_step.svg"),
        "10° pitch step (truth), noise and delays on",
        "s after step",
        "pitch, deg",
        &series,
    )?;
    let t0 = m.trace.first().map_or(0.0, |s| s.t_s);
    let alt: Vec<(f64, f64)> = m
        .trace
        .iter()
        .map(|s| (s.t_s - t0, -s.truth.pos_ned_m.z))
        .collect();
    let sp: Vec<(f64, f64)> = m
        .trace
        .iter()
        .map(|s| (s.t_s - t0, (-s.target.pos_ned_m.z).max(0.0)))
        .collect();
    let est: Vec<(f64, f64)> = m.trace.iter().map(|s| (s.t_s - t0, s.est_alt_m)).collect();
    chart(
        &dir.join("altitude_mission.svg"),
        "Take off to 0.4 m, hold 2 s, land",
        "s after arming",
        "altitude, m",
        &[
            ("truth", alt, BLUE),
            ("setpoint", sp, BLACK),
            ("estimate", est, RED),
        ],
    )?;
    let p = &pos[0];
    chart(
        &dir.join("position_step.svg"),
        "Position step to 1 m north, 1 m up (report fig. 15)",
        "s after step",
        "m",
        &[
            ("north", p.north.response.clone(), BLUE),
            ("up", p.up.response.clone(), RED),
        ],
    )?;
    let hover_alt: Vec<(f64, f64)> = h
        .trace
        .iter()
        .step_by(10)
        .map(|s| (s.t_s, 100.0 * (-s.truth.pos_ned_m.z - 1.0)))
        .collect();
    chart(
        &dir.join("hover_altitude.svg"),
        "Hover at 1 m: altitude error (truth)",
        "s",
        "cm",
        &[("altitude − 1 m", hover_alt, BLUE)],
    )?;
    println!("plots written to {}", dir.display());
    Ok(())
}
