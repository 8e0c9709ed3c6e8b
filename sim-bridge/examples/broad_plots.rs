//! The attitude estimator on every BROAD trial, drawn as SVG:
//! `cargo run --release -p sim-bridge --example broad_plots -- docs/plots`
//!
//! For each trial NN it writes
//! - `broad_NN_error.svg`: total, heading and inclination error over the scored rows, one
//!   panel each, with causal VQF's error on the same axes when `scripts/broad_vqf.py` has
//!   written `target/broad_vqf/NAME.csv`;
//! - `broad_NN_angles.svg`: a 5 s window of roll, pitch and heading, unwrapped (no ±180°
//!   streaks), the truth as a wide pale band under the estimate.

use autopilot::estimator::metrics::{attitude_errors_rad, parse_imu_csv, parse_truth_csv};
use nalgebra::UnitQuaternion;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

type Points = Vec<(f64, f64)>;

/// Start of the zoomed window, s after the motion starts, and its length, s.
const ZOOM_START_S: f64 = 30.0;
const ZOOM_LEN_S: f64 = 5.0;
/// Every how many rows the error panels and the zoomed window take a point (the trials are
/// at 285.7 Hz).
const ERROR_STEP: usize = 20;
const ZOOM_STEP: usize = 1;

fn range(series: &[&Points]) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for pts in series {
        for &(x, y) in pts.iter() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = 0.05 * (y1 - y0).max(1e-6);
    (x0, x1.max(x0 + 1e-6), y0 - pad, y1 + pad)
}

/// Wraps an angle into (−180°, 180°].
fn wrap_deg(a: f64) -> f64 {
    a - 360.0 * ((a + 180.0) / 360.0).floor()
}

/// Unwraps a sequence of angles (deg) so consecutive values differ by less than 180°.
fn unwrap_deg(values: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len());
    for &v in values {
        out.push(match out.last() {
            Some(&p) => p + wrap_deg(v - p),
            None => v,
        });
    }
    out
}

/// Per-row (t, total, heading, inclination) errors of causal VQF, deg, if the script ran.
fn vqf_errors(name: &str) -> Option<Vec<[f64; 4]>> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../target/broad_vqf")
        .join(format!("{name}.csv"));
    let text = std::fs::read_to_string(path).ok()?;
    Some(
        text.lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<f64> = l.split(',').filter_map(|v| v.parse().ok()).collect();
                (f.len() == 4).then(|| [f[0], f[1], f[2], f[3]])
            })
            .collect(),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir: PathBuf = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .ok_or("usage: broad_plots OUT_DIR")?;
    std::fs::create_dir_all(&dir)?;
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    let mut count = 0;
    // The shared eight and the four kept apart from them.
    for data in [shared.join("broad"), shared.join("broad-extra")] {
        let mut names: Vec<String> = std::fs::read_dir(&data)
            .map_err(|e| format!("{}: {e}", data.display()))?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter_map(|n| n.strip_suffix(".imu.csv").map(str::to_string))
            .collect();
        names.sort();
        for name in &names {
            plot_trial(&data, name, &dir)?;
        }
        count += names.len();
    }
    println!("{count} trials plotted into {}", dir.display());
    Ok(())
}

fn plot_trial(data: &Path, name: &str, dir: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let imu_path = data.join(format!("{name}.imu.csv"));
    let truth_path = data.join(format!("{name}.truth.csv"));
    let rows = parse_imu_csv(&std::fs::read_to_string(&imu_path)?, &imu_path)?;
    let truth = parse_truth_csv(&std::fs::read_to_string(&truth_path)?, &truth_path)?;
    let est = autopilot::estimator::replay(
        autopilot::estimator::AttitudeEstimatorConfig::default(),
        &rows,
    );
    let number = name.split('_').next().unwrap_or(name);
    let start_t = truth.iter().find(|t| t.moving).map_or(0.0, |t| t.t_s);
    let finite = |q: &nalgebra::Quaternion<f64>| q.coords.iter().all(|v| v.is_finite());

    // Errors over the scored rows.
    let mut ours: [Points; 3] = Default::default();
    for (i, tr) in truth.iter().enumerate().step_by(ERROR_STEP) {
        if !tr.moving || !finite(&tr.q) {
            continue;
        }
        let (t, h, inc) = attitude_errors_rad(&est[i], &tr.q);
        for (k, v) in [t, h, inc].into_iter().enumerate() {
            ours[k].push((tr.t_s - start_t, v.to_degrees()));
        }
    }
    let mut vqf: [Points; 3] = Default::default();
    let have_vqf = if let Some(v) = vqf_errors(name) {
        for r in v.iter().step_by(ERROR_STEP) {
            if r[1].is_finite() {
                for k in 0..3 {
                    vqf[k].push((r[0] - start_t, r[k + 1]));
                }
            }
        }
        true
    } else {
        false
    };
    let error_path = dir.join(format!("broad_{number}_error.svg"));
    let root = SVGBackend::new(&error_path, (900, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, panels) = root.split_vertically(40);
    title.titled(
        &format!("BROAD {name}: error over the scored motion"),
        ("sans-serif", 20),
    )?;
    for (k, (panel, label)) in panels
        .split_evenly((3, 1))
        .iter()
        .zip(["total", "heading", "inclination"])
        .enumerate()
    {
        let (x0, x1, _, y1) = range(&[&ours[k], &vqf[k]]);
        let mut c = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(x0..x1, 0.0..y1)?;
        c.configure_mesh()
            .x_desc("s after motion starts")
            .y_desc(format!("{label} error, deg"))
            .draw()?;
        if have_vqf {
            let col = RGBColor(230, 120, 20);
            c.draw_series(LineSeries::new(vqf[k].iter().copied(), col.stroke_width(1)))?
                .label("causal VQF")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col));
        }
        c.draw_series(LineSeries::new(
            ours[k].iter().copied(),
            BLUE.stroke_width(1),
        ))?
        .label("this estimator (defaults)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;

    // Zoomed window of unwrapped angles.
    let window: Vec<usize> = (0..truth.len())
        .step_by(ZOOM_STEP)
        .filter(|&i| {
            let t = truth[i].t_s - start_t;
            (ZOOM_START_S..ZOOM_START_S + ZOOM_LEN_S).contains(&t) && finite(&truth[i].q)
        })
        .collect();
    let euler = |q: &UnitQuaternion<f64>| {
        let (r, p, y) = q.euler_angles();
        [r.to_degrees(), p.to_degrees(), y.to_degrees()]
    };
    let mut truth_angles: [Vec<f64>; 3] = Default::default();
    let mut est_angles: [Vec<f64>; 3] = Default::default();
    for &i in &window {
        let t = euler(&UnitQuaternion::from_quaternion(truth[i].q));
        let e = euler(&est[i]);
        for k in 0..3 {
            truth_angles[k].push(t[k]);
            est_angles[k].push(e[k]);
        }
    }
    let angles_path = dir.join(format!("broad_{number}_angles.svg"));
    let root = SVGBackend::new(&angles_path, (900, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, panels) = root.split_vertically(40);
    title.titled(
        &format!("BROAD {name}: {ZOOM_LEN_S:.0} s of motion, unwrapped (truth pale and wide)"),
        ("sans-serif", 20),
    )?;
    for (k, (panel, label)) in panels
        .split_evenly((3, 1))
        .iter()
        .zip(["roll", "pitch", "heading (yaw)"])
        .enumerate()
    {
        let tu = unwrap_deg(&truth_angles[k]);
        // The estimate is drawn on the truth's branch, so a wrap never separates them.
        let xs: Vec<f64> = window.iter().map(|&i| truth[i].t_s - start_t).collect();
        let truth_pts: Points = xs.iter().copied().zip(tu.iter().copied()).collect();
        let est_pts: Points = xs
            .iter()
            .zip(tu.iter().zip(&est_angles[k]))
            .map(|(&x, (&t, &e))| (x, t + wrap_deg(e - t)))
            .collect();
        let (x0, x1, y0, y1) = range(&[&truth_pts, &est_pts]);
        let mut c = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        c.configure_mesh()
            .x_desc("s after motion starts")
            .y_desc(format!("{label}, deg"))
            .draw()?;
        let pale = RGBColor(150, 210, 150);
        c.draw_series(LineSeries::new(truth_pts, pale.stroke_width(6)))?
            .label("optical truth")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], pale.stroke_width(6))
            });
        c.draw_series(LineSeries::new(est_pts, BLACK.stroke_width(1)))?
            .label("estimate")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
