//! The files a sweep writes: the per-point and per-run tables (CSV and JSON), the plots
//! and the chosen point as a parameter file.

use super::choice::PointRow;
use super::flight::FIGURE_NAMES;
use super::plots;
use super::sweep::{Outcome, Sweep};
use std::fmt::Write as _;
use std::path::Path;

fn num(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v}")
    }
}

fn json_num(v: f64) -> serde_json::Value {
    // JSON has no NaN or ∞: not flown is null, never settled is the string "inf".
    if v.is_nan() {
        serde_json::Value::Null
    } else if v.is_infinite() {
        serde_json::Value::from(if v > 0.0 { "inf" } else { "-inf" })
    } else {
        serde_json::Value::from(v)
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The per-point table: weights, runs, mean_* and worst_* of every figure, pareto, chosen.
pub fn points_csv(sweep: &Sweep, out: &Outcome) -> String {
    let mut s = String::from("point");
    for a in &sweep.axes {
        let _ = write!(s, ",{}", a.name);
    }
    s.push_str(",runs,ok_runs");
    for n in FIGURE_NAMES {
        let _ = write!(s, ",mean_{n}");
    }
    for n in FIGURE_NAMES {
        let _ = write!(s, ",worst_{n}");
    }
    s.push_str(",pareto,chosen,failure\n");
    for r in &out.rows {
        let _ = write!(s, "{}", r.index);
        for v in &r.values {
            let _ = write!(s, ",{v}");
        }
        let _ = write!(s, ",{},{}", r.runs, r.ok_runs);
        for v in r.mean.iter().chain(&r.worst) {
            let _ = write!(s, ",{}", num(*v));
        }
        let _ = writeln!(
            s,
            ",{},{},{}",
            r.pareto as u8,
            (out.chosen == Some(r.index)) as u8,
            csv_field(r.failure.as_deref().unwrap_or(""))
        );
    }
    s
}

/// The per-run table: point, draw (seed, mass and inertia factors, motor lag), figures.
pub fn runs_csv(sweep: &Sweep, out: &Outcome) -> String {
    let mut s = String::from("point");
    for a in &sweep.axes {
        let _ = write!(s, ",{}", a.name);
    }
    s.push_str(",seed,mass_scale,inertia_scale_x,inertia_scale_y,inertia_scale_z,motor_lag_s");
    for n in FIGURE_NAMES {
        let _ = write!(s, ",{n}");
    }
    s.push_str(",failure\n");
    for r in &out.runs {
        let _ = write!(s, "{}", r.point);
        for v in &sweep.points[r.point] {
            let _ = write!(s, ",{v}");
        }
        let d = &r.draw;
        let _ = write!(
            s,
            ",{},{},{},{},{},{}",
            d.seed,
            d.mass_scale,
            d.inertia_scale[0],
            d.inertia_scale[1],
            d.inertia_scale[2],
            d.motor_lag_s
        );
        let (vals, fail) = match &r.result {
            Ok(f) => (f.values(), String::new()),
            Err(e) => ([f64::NAN; 12], e.clone()),
        };
        for v in vals {
            let _ = write!(s, ",{}", num(v));
        }
        let _ = writeln!(s, ",{}", csv_field(&fail));
    }
    s
}

/// Both tables and the sweep's settings as one JSON document.
pub fn to_json(sweep: &Sweep, out: &Outcome) -> serde_json::Value {
    use serde_json::{json, Map, Value};
    let figures = |vals: &[f64; 12]| -> Value {
        let mut m = Map::new();
        for (n, v) in FIGURE_NAMES.iter().zip(vals) {
            m.insert(n.to_string(), json_num(*v));
        }
        Value::Object(m)
    };
    let weights = |p: &[f64]| -> Value {
        let mut m = Map::new();
        for (a, v) in sweep.axes.iter().zip(p) {
            m.insert(a.name.clone(), json!(v));
        }
        Value::Object(m)
    };
    json!({
        "axes": sweep.axes.iter().map(|a| json!({"name": a.name, "min": a.min, "max": a.max, "log": a.log})).collect::<Vec<_>>(),
        "experiments": format!("{:?}", sweep.experiments),
        "draws": sweep.draws.len(),
        "chosen": out.chosen,
        "points": out.rows.iter().map(|r| json!({
            "point": r.index,
            "weights": weights(&r.values),
            "runs": r.runs,
            "ok_runs": r.ok_runs,
            "mean": figures(&r.mean),
            "worst": figures(&r.worst),
            "pareto": r.pareto,
            "failure": r.failure,
        })).collect::<Vec<_>>(),
        "runs": out.runs.iter().map(|r| json!({
            "point": r.point,
            "seed": r.draw.seed,
            "mass_scale": r.draw.mass_scale,
            "inertia_scale": r.draw.inertia_scale,
            "motor_lag_s": r.draw.motor_lag_s,
            "figures": r.result.as_ref().ok().map(|f| figures(&f.values())),
            "failure": r.result.as_ref().err(),
        })).collect::<Vec<_>>(),
    })
}

/// The chosen point as a parameter file `gcs param load FILE` uploads: `NAME = value`
/// for the swept weights only, so nothing else on the vehicle changes.
pub fn chosen_params_toml(sweep: &Sweep, out: &Outcome) -> Option<String> {
    let row = &out.rows[out.chosen?];
    let l = &sweep.limits;
    let mut s = format!(
        "# Chosen by `sim-bridge tune`: fastest worst-case pitch rise on the Pareto front with,\n\
         # worst case over {} draws, pitch overshoot ≤ {} %, hover tilt RMS ≤ {}°, peak pulse ≤ {} µs.\n\
         # Weights rounded to 4 significant digits. Upload: gcs param load FILE\n",
        sweep.draws.len(),
        l.max_overshoot_pct,
        l.max_hover_tilt_rms_deg,
        l.max_peak_pw_us
    );
    let _ = writeln!(s, "# worst over the draws: {}", summary(row));
    for (a, v) in sweep.axes.iter().zip(&row.values) {
        let _ = writeln!(s, "{} = {:?}", a.name, round_significant(*v, 4));
    }
    Some(s)
}

/// `v` rounded to `digits` significant digits (a weight needs no more; the table is f32).
pub fn round_significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// Writes `text` to `path` atomically (a temporary file beside it, then a rename).
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The heat maps written by [`write_outputs`]: file stem, figure index, title.
pub const HEAT_MAPS: [(&str, usize, &str); 4] = [
    ("overshoot", 0, "Pitch step overshoot, %"),
    ("rise", 1, "Pitch step rise 10–90 %, s"),
    ("hover_rms", 10, "Hover tilt RMS, deg"),
    ("effort", 2, "Peak motor pulse in the pitch step, µs"),
];

/// Writes points.csv, runs.csv, tune.json, the heat maps over axes (`x`, `y`) (when two
/// or more axes were swept), pareto.svg and, if a point was chosen, chosen-params.toml
/// into `dir`. Returns the paths written.
pub fn write_outputs(
    dir: &Path,
    sweep: &Sweep,
    out: &Outcome,
    x: usize,
    y: usize,
) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let mut written = Vec::new();
    let mut put = |name: &str, text: &str| -> Result<(), String> {
        let p = dir.join(name);
        write_atomic(&p, text).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        written.push(p);
        Ok(())
    };
    put("points.csv", &points_csv(sweep, out))?;
    put("runs.csv", &runs_csv(sweep, out))?;
    put(
        "tune.json",
        &serde_json::to_string_pretty(&to_json(sweep, out)).map_err(|e| e.to_string())?,
    )?;
    if sweep.axes.len() >= 2 {
        for (stem, fig, title) in HEAT_MAPS {
            if out.rows.iter().any(|r| r.worst[fig].is_finite()) {
                put(
                    &format!("{stem}.svg"),
                    &plots::heat_map(sweep, out, fig, title, x, y)?,
                )?;
            }
        }
    }
    put("pareto.svg", &plots::pareto(out)?)?;
    if let Some(text) = chosen_params_toml(sweep, out) {
        put("chosen-params.toml", &text)?;
    }
    Ok(written)
}

/// The chosen point's worst-case objectives that were flown, as text.
pub(super) fn summary(r: &PointRow) -> String {
    let parts: Vec<String> = [
        (0, "pitch overshoot", "%", 2),
        (1, "rise", "s", 3),
        (10, "hover tilt RMS", "°", 3),
        (2, "peak pulse", "µs", 0),
    ]
    .into_iter()
    .filter(|(k, ..)| !r.worst[*k].is_nan())
    .map(|(k, name, unit, digits)| format!("{name} {:.*} {unit}", digits, r.worst[k]))
    .collect();
    parts.join(", ")
}
