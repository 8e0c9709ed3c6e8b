//! `gcs plot LOG.ulg`: SVG charts of a flight log, for tuning and for a crash: attitude
//! and body rates against their setpoints, altitude and position against theirs, the
//! motor pulses, the estimator's innovations, and the loop timing.

use crate::log_ulog::{Topic, Ulog};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

type Series = (String, Vec<(f64, f64)>, RGBColor);

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One panel: y label and its lines.
struct Panel {
    y_label: String,
    series: Vec<Series>,
}

fn bounds(panel: &Panel) -> Option<(f64, f64, f64, f64)> {
    let pts = panel
        .series
        .iter()
        .flat_map(|(_, p, _)| p.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let mut b: Option<(f64, f64, f64, f64)> = None;
    for &(x, y) in pts {
        b = Some(match b {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        });
    }
    b
}

/// Stacked panels sharing the time axis, written to `path`.
fn chart(path: &Path, title: &str, panels: &[Panel]) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let root = SVGBackend::new(path, (900, 260 * panels.len() as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    for (area, panel) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
        let Some((x0, x1, y0, y1)) = bounds(panel) else {
            continue;
        };
        let pad = 0.05 * (y1 - y0).max(1e-6);
        let mut c = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-3), (y0 - pad)..(y1 + pad))
            .map_err(|e| err(&e))?;
        c.configure_mesh()
            .x_desc("time, s")
            .y_desc(panel.y_label.as_str())
            .draw()
            .map_err(|e| err(&e))?;
        for (name, pts, color) in &panel.series {
            let color = *color;
            let finite = pts
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite());
            c.draw_series(LineSeries::new(finite, color.stroke_width(1)))
                .map_err(|e| err(&e))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Roll, pitch, yaw (deg) of the quaternion fields `prefix[0..4]` (w, x, y, z; body→NED).
fn euler_deg(t: &Topic, prefix: &str) -> [Vec<(f64, f64)>; 3] {
    let q: Vec<Vec<(f64, f64)>> = (0..4)
        .map(|i| t.series(&format!("{prefix}[{i}]")))
        .collect();
    let mut out: [Vec<(f64, f64)>; 3] = Default::default();
    for (k, &(time, w)) in q[0].iter().enumerate() {
        let (x, y, z) = (q[1][k].1, q[2][k].1, q[3][k].1);
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        for (o, v) in out.iter_mut().zip([roll, pitch, yaw]) {
            o.push((time, v.to_degrees()));
        }
    }
    out
}

fn scaled(pts: Vec<(f64, f64)>, k: f64) -> Vec<(f64, f64)> {
    pts.into_iter().map(|(t, v)| (t, v * k)).collect()
}

/// Writes the plots of `log` into `dir`; returns the files written. Plots whose topics
/// the log lacks are left out.
pub fn plot(log: &Ulog, dir: &Path) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut emit = |name: &str, title: &str, panels: Vec<Panel>| -> Result<(), String> {
        if panels
            .iter()
            .all(|p| p.series.iter().all(|(_, s, _)| s.is_empty()))
        {
            return Ok(());
        }
        let path = dir.join(name);
        chart(&path, title, &panels)?;
        written.push(path);
        Ok(())
    };
    let c = COLORS;
    if let (Some(att), sp) = (
        log.topic("vehicle_attitude"),
        log.topic("vehicle_attitude_setpoint"),
    ) {
        let est = euler_deg(att, "q");
        let set = sp.map(|s| euler_deg(s, "q_d"));
        let panels = ["roll", "pitch", "yaw"]
            .iter()
            .enumerate()
            .map(|(i, axis)| {
                let mut series = vec![(format!("{axis} estimate"), est[i].clone(), c[0])];
                if let Some(set) = &set {
                    series.push((format!("{axis} setpoint"), set[i].clone(), c[1]));
                }
                Panel {
                    y_label: format!("{axis}, deg"),
                    series,
                }
            })
            .collect();
        emit("attitude.svg", "Attitude: estimate vs setpoint", panels)?;
    }
    if let Some(rates) = log.topic("vehicle_angular_velocity") {
        let sp = log.topic("vehicle_rates_setpoint");
        let panels = [("x", "roll"), ("y", "pitch"), ("z", "yaw")]
            .iter()
            .enumerate()
            .map(|(i, (axis, name))| {
                let mut series = vec![(
                    format!("{name} rate"),
                    scaled(rates.series(&format!("xyz[{i}]")), 57.29578),
                    c[0],
                )];
                if let Some(sp) = sp {
                    series.push((
                        format!("{name} rate setpoint"),
                        scaled(sp.series(name), 57.29578),
                        c[1],
                    ));
                }
                Panel {
                    y_label: format!("body {axis} rate, deg/s"),
                    series,
                }
            })
            .collect();
        emit("rates.svg", "Body rates vs setpoint", panels)?;
    }
    if let Some(pos) = log.topic("vehicle_local_position") {
        let sp = log.topic("vehicle_local_position_setpoint");
        let mut panels = Vec::new();
        let mut alt = vec![
            (
                "altitude (−z)".to_string(),
                scaled(pos.series("z"), -1.0),
                c[0],
            ),
            (
                "height above ground".to_string(),
                pos.series("dist_bottom"),
                c[2],
            ),
        ];
        if let Some(sp) = sp {
            alt.push((
                "altitude setpoint".into(),
                scaled(sp.series("z"), -1.0),
                c[1],
            ));
        }
        panels.push(Panel {
            y_label: "altitude, m".into(),
            series: alt,
        });
        for axis in ["x", "y"] {
            let mut series = vec![(format!("{axis} (north/east)"), pos.series(axis), c[0])];
            if let Some(sp) = sp {
                series.push((format!("{axis} setpoint"), sp.series(axis), c[1]));
            }
            panels.push(Panel {
                y_label: format!("{axis}, m"),
                series,
            });
        }
        emit(
            "position.svg",
            "Altitude and position vs setpoint (NED)",
            panels,
        )?;
    }
    if let Some(out) = log.topic("actuator_outputs") {
        let series = (0..4)
            .map(|i| {
                (
                    format!("motor {}", i + 1),
                    out.series(&format!("output[{i}]")),
                    c[i],
                )
            })
            .collect();
        let mut panels = vec![Panel {
            y_label: "pulse, µs".into(),
            series,
        }];
        if let Some(w) = log.topic("control_wrench") {
            panels.push(Panel {
                y_label: "thrust, N".into(),
                series: vec![
                    ("thrust".into(), w.series("thrust_n"), c[0]),
                    (
                        "saturated ×10".into(),
                        scaled(w.series("saturated"), 10.0),
                        c[1],
                    ),
                ],
            });
        }
        emit("motors.svg", "Motor outputs", panels)?;
    }
    if let Some(inn) = log.topic("estimator_innovations") {
        let panels = vec![
            Panel {
                y_label: "position, m".into(),
                series: vec![
                    ("north".into(), inn.series("gps_hpos[0]"), c[0]),
                    ("east".into(), inn.series("gps_hpos[1]"), c[1]),
                    ("down".into(), inn.series("gps_vpos"), c[2]),
                ],
            },
            Panel {
                y_label: "velocity, m/s".into(),
                series: vec![
                    ("north".into(), inn.series("gps_hvel[0]"), c[0]),
                    ("east".into(), inn.series("gps_hvel[1]"), c[1]),
                    ("down".into(), inn.series("gps_vvel"), c[2]),
                ],
            },
            Panel {
                y_label: "height above ground, m".into(),
                series: vec![("range finder".into(), inn.series("hagl"), c[3])],
            },
        ];
        emit(
            "innovations.svg",
            "Estimator innovations (measurement − prediction)",
            panels,
        )?;
    }
    if let Some(t) = log.topic("loop_timing") {
        let panels = vec![Panel {
            y_label: "µs".into(),
            series: vec![
                (
                    "work (max per record)".into(),
                    t.series("work_us_max"),
                    c[0],
                ),
                ("late wake-up (max)".into(), t.series("late_us_max"), c[1]),
            ],
        }];
        emit("loop_timing.svg", "Control loop timing", panels)?;
    }
    Ok(written)
}

/// The default folder for a log's plots: `LOG_plots` beside it.
pub fn default_dir(log: &Path) -> PathBuf {
    let stem = log
        .file_stem()
        .map_or("log".into(), |s| s.to_string_lossy().into_owned());
    log.with_file_name(format!("{stem}_plots"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use autopilot::log::ulog;

    /// A log with attitude (a 10° roll ramp) and its setpoint, as the vehicle writes them.
    fn attitude_log() -> Vec<u8> {
        let mut v = ulog::file_header(0).to_vec();
        let mut b = [0u8; 512];
        let mut put =
            |r: Result<usize, ulog::TooLong>, b: &[u8]| v.extend_from_slice(&b[..r.unwrap()]);
        put(ulog::flag_bits(&mut b), &b);
        put(
            ulog::format(&mut b, "vehicle_attitude:uint64_t timestamp;float[4] q;"),
            &b,
        );
        put(
            ulog::format(
                &mut b,
                "vehicle_attitude_setpoint:uint64_t timestamp;float[4] q_d;",
            ),
            &b,
        );
        put(ulog::add_logged(&mut b, 0, 0, "vehicle_attitude"), &b);
        put(
            ulog::add_logged(&mut b, 0, 1, "vehicle_attitude_setpoint"),
            &b,
        );
        for i in 0..100u64 {
            let half = (i as f64 * 0.1f64).to_radians() / 2.0;
            for id in [0u16, 1] {
                put(
                    ulog::data(&mut b, id, |e| {
                        e.u64(i * 10_000)
                            .f32s(&[half.cos() as f32, half.sin() as f32, 0.0, 0.0]);
                    }),
                    &b,
                );
            }
        }
        v
    }

    #[test]
    fn attitude_plot_has_both_lines_in_degrees() {
        let log = crate::log_ulog::parse(&attitude_log()).unwrap();
        let roll = euler_deg(log.topic("vehicle_attitude").unwrap(), "q")[0].clone();
        assert!((roll[99].1 - 9.9).abs() < 1e-3, "{:?}", roll[99]);
        let dir = std::env::temp_dir().join(format!("gcs-plot-{}", std::process::id()));
        let files = plot(&log, &dir).unwrap();
        assert_eq!(
            files,
            vec![dir.join("attitude.svg")],
            "only what the log has"
        );
        let svg = std::fs::read_to_string(&files[0]).unwrap();
        assert!(svg.contains("roll estimate") && svg.contains("roll setpoint"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_log_without_plottable_topics_writes_nothing() {
        let log = crate::log_ulog::parse(&ulog::file_header(0)).unwrap();
        let dir = std::env::temp_dir().join(format!("gcs-plot-empty-{}", std::process::id()));
        assert!(plot(&log, &dir).unwrap().is_empty());
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(
            default_dir(Path::new("logs/a.ulg")),
            Path::new("logs/a_plots")
        );
    }
}
