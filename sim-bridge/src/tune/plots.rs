//! SVG heat maps over two swept weights and the Pareto front.

use super::sweep::{Outcome, Sweep};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

/// A drawing area of the SVG being written.
type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
/// A chart with plain f64 axes on such an area.
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A perceptually even blue→yellow ramp (viridis's ends and middle).
fn ramp(u: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (33.0, 145.0, 140.0),
        (253.0, 231.0, 37.0),
    ];
    let u = u.clamp(0.0, 1.0) * 2.0;
    let (a, b, t) = if u < 1.0 {
        (stops[0], stops[1], u)
    } else {
        (stops[1], stops[2], u - 1.0)
    };
    let mix = |x: f64, y: f64| (x + (y - x) * t) as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The base set's value of an axis (its name was checked against the table).
fn base_value(sweep: &Sweep, name: &str) -> f64 {
    sweep
        .base
        .try_get(name)
        .expect("axis names are table parameters")
}

/// Where `v` falls on an axis of the plot: log10 on a log axis.
fn coord(sweep: &Sweep, axis: usize, v: f64) -> f64 {
    if sweep.axes[axis].log {
        v.log10()
    } else {
        v
    }
}

/// An axis's title, naming the log10 where the axis is logarithmic.
fn axis_label(sweep: &Sweep, axis: usize) -> String {
    let a = &sweep.axes[axis];
    if a.log {
        format!("log10 {}", a.name)
    } else {
        a.name.clone()
    }
}

/// Heat map of `figure` (worst case over the draws) over axes `x` and `y`; where other
/// axes were swept too, each cell shows the best point over them. Points that did not
/// complete are drawn grey.
pub fn heat_map(
    sweep: &Sweep,
    out: &Outcome,
    figure: usize,
    title: &str,
    x: usize,
    y: usize,
) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (700, 570)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (main, bar) = root.split_horizontally(600);
        let values = value_span(out, figure);
        let mut chart = map_chart(&main, sweep, title, x, y)?;
        draw_cells(&mut chart, sweep, out, figure, (x, y), values)?;
        draw_markers(&mut chart, sweep, out, x, y)?;
        main.draw_text(
            "red ○ chosen point, white × base parameters, grey: a run failed",
            &("sans-serif", 12).into_text_style(&main),
            (70, 552),
        )
        .map_err(|e| e.to_string())?;
        draw_colour_bar(&root, &bar, values)?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// An axis's plotted extent, in [`coord`]s.
fn span(sweep: &Sweep, axis: usize) -> (f64, f64) {
    let a = &sweep.axes[axis];
    (coord(sweep, axis, a.min), coord(sweep, axis, a.max))
}

/// The colour scale's ends: the finite values of the complete points, else 0..1.
fn value_span(out: &Outcome, figure: usize) -> (f64, f64) {
    let vals: Vec<f64> = out
        .rows
        .iter()
        .filter(|r| r.complete())
        .map(|r| r.worst[figure])
        .filter(|v| v.is_finite())
        .collect();
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if lo.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    }
}

/// The heat map's chart over axes `x` and `y`, padded 6 %, with its caption and labels.
fn map_chart<'a, 'b>(
    main: &'a Area<'b>,
    sweep: &Sweep,
    title: &str,
    x: usize,
    y: usize,
) -> Result<Chart<'a, 'b>, String> {
    let ((x0, x1), (y0, y1)) = (span(sweep, x), span(sweep, y));
    let pad = |a: f64, b: f64| ((b - a).abs() * 0.06).max(1e-9);
    let (px, py) = (pad(x0, x1), pad(y0, y1));
    let mut chart = ChartBuilder::on(main)
        .caption(
            format!("{title}, worst over {} draws", sweep.draws.len()),
            ("sans-serif", 17),
        )
        .margin(12)
        .margin_bottom(30)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(axis_label(sweep, x))
        .y_desc(axis_label(sweep, y))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

/// Half the width and height of a cell: the grid spacing when the sample is a grid, else
/// a marker's.
fn cell_half_size(sweep: &Sweep, out: &Outcome, x: usize, y: usize) -> (f64, f64) {
    let distinct = |axis: usize| {
        let mut v: Vec<f64> = out.rows.iter().map(|r| r.values[axis]).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v.len().max(1)
    };
    let ((x0, x1), (y0, y1)) = (span(sweep, x), span(sweep, y));
    let (nx, ny) = (distinct(x), distinct(y));
    let grid_like = nx * ny <= out.rows.len() && nx > 1 && ny > 1;
    if grid_like {
        (
            (x1 - x0) / (nx - 1) as f64 / 2.0,
            (y1 - y0) / (ny - 1) as f64 / 2.0,
        )
    } else {
        ((x1 - x0) / 60.0, (y1 - y0) / 60.0)
    }
}

/// One value per plotted (x, y): the best over the other axes; NaN where no point there
/// completed.
fn cells(
    sweep: &Sweep,
    out: &Outcome,
    figure: usize,
    x: usize,
    y: usize,
) -> Vec<((f64, f64), f64)> {
    let mut cells: Vec<((f64, f64), f64)> = Vec::new();
    for r in &out.rows {
        let at = (coord(sweep, x, r.values[x]), coord(sweep, y, r.values[y]));
        let v = if r.complete() {
            r.worst[figure]
        } else {
            f64::NAN
        };
        match cells.iter_mut().find(|c| c.0 == at) {
            Some(c) => {
                if !v.is_nan() && (c.1.is_nan() || v < c.1) {
                    c.1 = v;
                }
            }
            None => cells.push((at, v)),
        }
    }
    cells
}

/// A cell's colour on the `lo..hi` scale: ∞ (never settled) at the top, grey for NaN.
fn shade(v: f64, (lo, hi): (f64, f64)) -> RGBColor {
    if v.is_finite() && hi > lo {
        ramp((v - lo) / (hi - lo))
    } else if v == f64::INFINITY {
        ramp(1.0)
    } else if v.is_finite() {
        ramp(0.5)
    } else {
        RGBColor(190, 190, 190)
    }
}

/// The cells of the heat map, coloured on the `values` scale.
fn draw_cells(
    chart: &mut Chart<'_, '_>,
    sweep: &Sweep,
    out: &Outcome,
    figure: usize,
    (x, y): (usize, usize),
    values: (f64, f64),
) -> Result<(), String> {
    let (hw, hh) = cell_half_size(sweep, out, x, y);
    chart
        .draw_series(
            cells(sweep, out, figure, x, y)
                .into_iter()
                .map(|((cx, cy), v)| {
                    Rectangle::new(
                        [(cx - hw, cy - hh), (cx + hw, cy + hh)],
                        shade(v, values).filled(),
                    )
                }),
        )
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// The base parameters (the defaults unless --params) where they fall in range, and the
/// chosen point.
fn draw_markers(
    chart: &mut Chart<'_, '_>,
    sweep: &Sweep,
    out: &Outcome,
    x: usize,
    y: usize,
) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = (span(sweep, x), span(sweep, y));
    let base = (
        coord(sweep, x, base_value(sweep, &sweep.axes[x].name)),
        coord(sweep, y, base_value(sweep, &sweep.axes[y].name)),
    );
    if (x0..=x1).contains(&base.0) && (y0..=y1).contains(&base.1) {
        chart
            .draw_series(std::iter::once(Cross::new(base, 6, WHITE.stroke_width(2))))
            .map_err(|e| e.to_string())?;
    }
    if let Some(c) = out.chosen {
        let r = &out.rows[c];
        let at = (coord(sweep, x, r.values[x]), coord(sweep, y, r.values[y]));
        chart
            .draw_series(std::iter::once(Circle::new(at, 7, RED.stroke_width(2))))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// The colour bar in `bar` and its five labels, placed by hand on `root` beside it.
fn draw_colour_bar(root: &Area<'_>, bar: &Area<'_>, (lo, hi): (f64, f64)) -> Result<(), String> {
    let mut scale = ChartBuilder::on(bar)
        .margin_top(44)
        .margin_bottom(92)
        .margin_left(8)
        .margin_right(52)
        .build_cartesian_2d(0.0..1.0, lo..hi.max(lo + 1e-9))
        .map_err(|e| e.to_string())?;
    let steps = 64;
    scale
        .draw_series((0..steps).map(|i| {
            let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
            let (va, vb) = (lo + a * (hi - lo), lo + b * (hi - lo));
            Rectangle::new([(0.0, va), (1.0, vb)], ramp((a + b) / 2.0).filled())
        }))
        .map_err(|e| e.to_string())?;
    for i in 0..=4 {
        let v = lo + (hi - lo) * i as f64 / 4.0;
        let (px, py) = scale.backend_coord(&(1.0, v));
        root.draw_text(
            &format!("{v:.3}"),
            &("sans-serif", 12).into_text_style(root),
            (px + 4, py - 6),
        )
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// (rise s, overshoot %, on the Pareto front, point index).
type Dot = (f64, f64, bool, usize);

/// Worst pitch rise against worst pitch overshoot for every complete point, the Pareto
/// front (over the four objectives) in red, the chosen point circled.
pub fn pareto(out: &Outcome) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (640, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let pts: Vec<Dot> = out
            .rows
            .iter()
            .filter(|r| r.complete() && r.worst[0].is_finite() && r.worst[1].is_finite())
            .map(|r| (r.worst[1], r.worst[0], r.pareto, r.index))
            .collect();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Pareto front: pitch step, worst over the draws",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(dot_span(&pts, |p| p.0), dot_span(&pts, |p| p.1))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("rise 10–90 %, s")
            .y_desc("overshoot, %")
            .draw()
            .map_err(|e| e.to_string())?;
        draw_dots(&mut chart, &pts, out.chosen)?;
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// The range of one coordinate of the dots, padded 8 %; 0..1 without dots.
fn dot_span(pts: &[Dot], f: impl Fn(&Dot) -> f64) -> std::ops::Range<f64> {
    let lo = pts.iter().map(&f).fold(f64::INFINITY, f64::min);
    let hi = pts.iter().map(&f).fold(f64::NEG_INFINITY, f64::max);
    if lo.is_finite() {
        let pad = ((hi - lo) * 0.08).max(1e-3);
        (lo - pad)..(hi + pad)
    } else {
        0.0..1.0
    }
}

/// The dominated points in grey, the Pareto front in red and the chosen point circled,
/// each with its legend entry.
fn draw_dots(chart: &mut Chart<'_, '_>, pts: &[Dot], chosen: Option<usize>) -> Result<(), String> {
    chart
        .draw_series(
            pts.iter()
                .filter(|p| !p.2)
                .map(|p| Circle::new((p.0, p.1), 3, RGBColor(150, 150, 150).filled())),
        )
        .map_err(|e| e.to_string())?
        .label("dominated")
        .legend(|(x, y)| Circle::new((x, y), 3, RGBColor(150, 150, 150).filled()));
    chart
        .draw_series(
            pts.iter()
                .filter(|p| p.2)
                .map(|p| Circle::new((p.0, p.1), 4, RED.filled())),
        )
        .map_err(|e| e.to_string())?
        .label("Pareto (overshoot, rise, hover RMS, peak pulse)")
        .legend(|(x, y)| Circle::new((x, y), 4, RED.filled()));
    if let Some(p) = chosen.and_then(|c| pts.iter().find(|p| p.3 == c)) {
        chart
            .draw_series(std::iter::once(Circle::new(
                (p.0, p.1),
                8,
                BLACK.stroke_width(2),
            )))
            .map_err(|e| e.to_string())?
            .label("chosen")
            .legend(|(x, y)| Circle::new((x, y), 6, BLACK.stroke_width(2)));
    }
    Ok(())
}
