//! `view(&Model, &mut Frame)`: draws the model, nothing else. Works in 80×24 and spreads
//! out in a larger terminal: charts and the log take the extra rows, tables the columns.

use super::edit;
use super::model::*;
use crate::services::param::fmt_value;
use crate::vehicle::{LinkState, Prearm};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Chart, Clear, Dataset, Gauge, GraphType, Paragraph, Row, Table, TableState, Wrap,
};
use ratatui::Frame;

pub const HELP_MAIN: &str =
    "a arm  d disarm  t takeoff  l land  k KILL  j manual  m mission  p params  L logs  ? help  q quit";
pub const HELP_MANUAL: &str =
    "↑↓ pitch  ←→ roll  w/s throttle  z/c yaw  1 stab 2 alt 3 pos  a arm  k KILL  Esc/j leave";
pub const HELP_MISSION: &str =
    "↑↓ select  i insert  e edit  x del  o load  w save  u upload  g get  s start  c clear  a arm  k KILL";
pub const HELP_LOGS: &str =
    "↑↓ select  Enter download  g plot  r refresh  e erase  L/Esc back  k KILL";
pub const HELP_SETUP: &str =
    "1 gyro 2 accel 3 level 4 mag 5 rc 6 esc  x cancel  S/Esc back  k KILL";
pub const HELP_PARAMS: &str =
    "↑↓ select  / search  Enter edit  r refresh  o load  w save  f diff  Esc back  k KILL";

/// The `?` overlay; gcs/README.md has the same key map.
pub const HELP_TEXT: &[&str] = &[
    "Every screen",
    " k KILL: force disarm, in flight too (asks y). Ctrl-K does it from inside a",
    "   text prompt too; a cancelled kill gives the prompt back",
    " a arm (asks y)   d disarm   l land   q quit (asks when armed)",
    " t take off: asks the altitude (Enter alone = MIS_TAKEOFF_ALT); when",
    "   disarmed, one y arms, waits for the ACK, then takes off",
    " m mission  p parameters  L flight logs  S set-up  Tab next  Esc main",
    " v next vehicle, when several push to this port (header: sys N of those heard)",
    "Mission screen",
    " ↑↓ select  i insert  e/Enter edit  x delete  o load  w save (TOML file)",
    " u upload  g download  c clear (asks y)  s start: when disarmed, one y",
    "   arms, waits for the ACK, then starts the mission",
    " takeoff ALT | hold S | waypoint N E D [yaw DEG] [hold S] [acc M] | land",
    "Parameter screen",
    " ↑↓ PgUp PgDn select  / search  Enter edit: range-checked here, then",
    " confirmed by the vehicle   r download all   o load (diff, y sends)",
    " w save   f diff with a file   The charts keep running on every screen.",
    "Set-up screen (S): calibrations in bring-up order, PX4's [cal] progress",
    " 1 gyro 2 accel 3 level 4 mag 5 rc 6 esc (asks y: props off)  x cancel",
    "Log screen (L): the vehicle's ULog flight logs",
    " ↑↓ select  Enter download (to log_ID_DATE.ulg, resumes through loss)",
    " g plot the downloaded log (SVGs beside it)  r list again  e erase (asks y)",
    "Armed on the ground, the header counts down to the vehicle's own disarm",
    " (COM_DISARM_PRFLT before take-off, COM_DISARM_LAND after a landing).",
];

/// ` of 1,2,3` when several vehicles push to this port (`v` steps through them).
fn others_heard(v: &crate::vehicle::VehicleState) -> String {
    if v.heard.len() < 2 {
        return String::new();
    }
    let ids: Vec<String> = v.heard.iter().map(u8::to_string).collect();
    format!(" of {}", ids.join(","))
}

fn level_style(l: Level) -> Style {
    match l {
        Level::Info => Style::default(),
        Level::Warn => Style::default().fg(Color::Yellow),
        Level::Error => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
    }
}

pub fn view(m: &Model, f: &mut Frame) {
    let [header, body, footer] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Min(0),
        Constraint::Length(1),
    ])
    .areas(f.area());
    draw_header(m, f, header);
    match m.screen {
        Screen::Main => draw_main(m, f, body),
        Screen::Mission => draw_mission(m, f, body),
        Screen::Params => draw_params(m, f, body),
        Screen::Manual => draw_manual(m, f, body),
        Screen::Logs => draw_logs(m, f, body),
        Screen::Setup => draw_setup(m, f, body),
    }
    let help = match m.screen {
        Screen::Main => HELP_MAIN,
        Screen::Mission => HELP_MISSION,
        Screen::Params => HELP_PARAMS,
        Screen::Manual => HELP_MANUAL,
        Screen::Logs => HELP_LOGS,
        Screen::Setup => HELP_SETUP,
    };
    f.render_widget(
        Paragraph::new(Line::from(help).style(Style::default().add_modifier(Modifier::REVERSED))),
        footer,
    );
    if let Some(ov) = &m.overlay {
        draw_overlay(m, ov, f);
    }
}

fn draw_header(m: &Model, f: &mut Frame, area: Rect) {
    let v = &m.vehicle;
    let link = match v.link_state(m.now_us) {
        LinkState::Waiting => Span::styled(
            format!(" WAITING FOR VEHICLE on {} ", m.address),
            Style::default().fg(Color::Black).bg(Color::Yellow),
        ),
        LinkState::Lost => Span::styled(
            format!(
                " LINK LOST: no heartbeat for {:.0} s ",
                v.heartbeat_age_s(m.now_us).unwrap_or(0.0)
            ),
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        ),
        LinkState::Up => Span::styled(
            format!(
                " LINK OK sys {}{} hb {:.1}s loss {:.1}% ",
                v.system_id.unwrap_or(0),
                others_heard(v),
                v.heartbeat_age_s(m.now_us).unwrap_or(0.0),
                v.link.loss_pct()
            ),
            Style::default().fg(Color::Black).bg(Color::Green),
        ),
    };
    let armed = match v.armed() {
        Some(true) => Span::styled(
            " ARMED ",
            Style::default()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
        ),
        Some(false) => Span::styled(
            " DISARMED ",
            Style::default().fg(Color::Black).bg(Color::Gray),
        ),
        None => Span::raw(" ? "),
    };
    let mode = format!(" {} ", v.mode_name().unwrap_or("—"));
    let rc = match v.rc_switch_armed() {
        Some(true) => " RC ARM ",
        Some(false) => " RC KILL ",
        None => " RC — ",
    };
    let mut line1 = vec![
        link,
        Span::raw(" "),
        armed,
        Span::styled(mode, Style::default().bold()),
        Span::raw(rc),
        Span::raw(v.landed_name()),
    ];
    // rcmotor: the battery, coloured by level (app/battery.rs).
    line1.extend(super::battery::header_span(m));
    if let Some(c) = m.auto_disarm() {
        let why = if c.after_landing {
            "landed"
        } else {
            "no take-off"
        };
        line1.push(Span::styled(
            format!(" DISARMS IN {:.0} s ({why}) ", c.remaining_s.ceil()),
            Style::default()
                .fg(Color::Black)
                .bg(Color::Yellow)
                .add_modifier(Modifier::BOLD),
        ));
    }
    let line1 = Line::from(line1);
    let prearm = match v.prearm() {
        Prearm::Ok => Span::styled("Pre-arm OK", Style::default().fg(Color::Green)),
        Prearm::Failing => Span::styled(
            format!(
                "Pre-arm FAIL: {}",
                v.prearm_text.as_deref().unwrap_or("checks failing")
            ),
            Style::default().fg(Color::Red),
        ),
        Prearm::Unknown => Span::raw(
            v.prearm_text
                .as_ref()
                .map_or("Pre-arm ?".to_string(), |t| format!("Pre-arm: {t}")),
        ),
    };
    let failsafe = match (v.failsafe(), &v.kill_text) {
        (Some(t), _) => Span::styled(
            format!(" │ FAILSAFE: {t}"),
            Style::default().fg(Color::White).bg(Color::Red),
        ),
        (None, Some(k)) => Span::styled(format!(" │ {k}"), Style::default().fg(Color::Red)),
        (None, None) => Span::raw(" │ Failsafe none"),
    };
    let mut spans = vec![Span::raw(" "), prearm, failsafe];
    if let Some(last) = m.log.back() {
        spans.push(Span::raw(" │ "));
        spans.push(Span::styled(last.text.clone(), level_style(last.level)));
    }
    f.render_widget(Paragraph::new(vec![line1, Line::from(spans)]), area);
}

/// (t, value) pairs of the chart window, x relative to now (negative seconds).
fn series(q: &std::collections::VecDeque<(f64, f64)>, now_s: f64) -> Vec<(f64, f64)> {
    q.iter()
        .map(|(t, v)| (t - now_s, *v))
        .filter(|(t, _)| *t >= -CHART_WINDOW_S)
        .collect()
}

fn bounds(sets: &[&[(f64, f64)]], min_span: f64, include_zero: bool) -> [f64; 2] {
    let vals = sets.iter().flat_map(|s| s.iter().map(|(_, v)| *v));
    let (mut lo, mut hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 0.0);
    }
    if include_zero {
        lo = lo.min(0.0);
        hi = hi.max(0.0);
    }
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) / 2.0 * 1.15).max(min_span / 2.0);
    [mid - half, mid + half]
}

fn chart<'a>(title: Line<'a>, sets: Vec<Dataset<'a>>, y: [f64; 2], unit: &str) -> Chart<'a> {
    let labels = |b: [f64; 2]| {
        vec![
            Line::from(format!("{:.2}", b[0])),
            Line::from(format!("{:.2}{unit}", b[1])),
        ]
    };
    Chart::new(sets)
        .block(Block::bordered().title(title))
        .x_axis(Axis::default().bounds([-CHART_WINDOW_S, 0.0]).labels(vec![
            Line::from(format!("-{CHART_WINDOW_S:.0}s")),
            Line::from("now"),
        ]))
        .y_axis(Axis::default().bounds(y).labels(labels(y)))
        .legend_position(None)
}

/// The first title that fits the block's top border, else the last (shortest) one.
fn fitting(area: Rect, mut titles: Vec<Vec<Span<'_>>>) -> Line<'_> {
    let fits =
        |t: &Vec<Span>| t.iter().map(|s| s.width()).sum::<usize>() + 2 <= area.width as usize;
    let i = titles.iter().position(fits).unwrap_or(titles.len() - 1);
    Line::from(titles.swap_remove(i))
}

fn draw_attitude(m: &Model, f: &mut Frame, area: Rect) {
    let now = m.now_s();
    let roll = series(&m.history.roll_deg, now);
    let pitch = series(&m.history.pitch_deg, now);
    let title = match &m.vehicle.attitude {
        Some(a) => {
            let (r, p, y) = (
                crate::tidy((a.roll as f64).to_degrees(), 1),
                crate::tidy((a.pitch as f64).to_degrees(), 1),
                crate::tidy((a.yaw as f64).to_degrees(), 1),
            );
            let full = vec![
                Span::raw("Attitude "),
                Span::styled(format!("roll {r:+.1}°"), Style::default().fg(Color::Cyan)),
                Span::raw(" "),
                Span::styled(
                    format!("pitch {p:+.1}°"),
                    Style::default().fg(Color::Magenta),
                ),
                Span::raw(format!(" yaw {y:.1}°")),
            ];
            let mut medium = full.clone();
            medium[0] = Span::raw("Att ");
            let compact = vec![
                Span::raw("Att "),
                Span::styled(format!("r{r:+.1}°"), Style::default().fg(Color::Cyan)),
                Span::raw(" "),
                Span::styled(format!("p{p:+.1}°"), Style::default().fg(Color::Magenta)),
                Span::raw(format!(" y{y:.0}°")),
            ];
            fitting(area, vec![full, medium, compact])
        }
        None => Line::from("Attitude (no ATTITUDE yet)"),
    };
    let y = bounds(&[&roll, &pitch], 4.0, true);
    let sets = vec![
        Dataset::default()
            .name("roll")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Cyan))
            .data(&roll),
        Dataset::default()
            .name("pitch")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Magenta))
            .data(&pitch),
    ];
    f.render_widget(chart(title, sets, y, "°"), area);
}

fn draw_altitude(m: &Model, f: &mut Frame, area: Rect) {
    let now = m.now_s();
    let alt = series(&m.history.alt_m, now);
    let sp = series(&m.history.setpoint_alt_m, now);
    let v = &m.vehicle;
    let title = match (v.alt_m(), v.vz_m_s()) {
        (Some(a), Some(vz)) => {
            let (a, vz) = (crate::tidy(a, 2), crate::tidy(vz, 2));
            let sp_text = |long: bool| match (v.setpoint_alt_m().map(|s| crate::tidy(s, 2)), long) {
                (Some(s), true) => format!(" sp {s:.2}"),
                (Some(s), false) => format!(" sp{s:.2}"),
                (None, _) => String::new(),
            };
            let full = vec![
                Span::raw("Altitude "),
                Span::styled(format!("{a:.2} m"), Style::default().fg(Color::Green)),
                Span::styled(sp_text(true), Style::default().fg(Color::Yellow)),
                Span::raw(format!(" vz {vz:+.2} m/s")),
            ];
            let compact = vec![
                Span::raw("Alt "),
                Span::styled(format!("{a:.2} m"), Style::default().fg(Color::Green)),
                Span::styled(sp_text(false), Style::default().fg(Color::Yellow)),
                Span::raw(format!(" vz{vz:+.2}")),
            ];
            fitting(area, vec![full, compact])
        }
        _ => Line::from("Altitude (no LOCAL_POSITION_NED yet)"),
    };
    let y = bounds(&[&alt, &sp], 0.5, true);
    let sets = vec![
        Dataset::default()
            .name("setpoint")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&sp),
        Dataset::default()
            .name("alt")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Green))
            .data(&alt),
    ];
    f.render_widget(chart(title, sets, y, "m"), area);
}

fn draw_motors(m: &Model, f: &mut Frame, area: Rect) {
    let block = Block::bordered().title("Motors (µs)");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let rows = Layout::vertical([Constraint::Length(1); 4]).split(inner);
    for (i, row) in rows.iter().enumerate() {
        let pw = m.vehicle.servo_us.map(|s| s[i]);
        let label = format!(
            "M{} {} ",
            i + 1,
            pw.map_or("----".into(), |p| format!("{p:4}"))
        );
        // Drawn with block characters so the bars read in a monochrome terminal too.
        let width = (row.width as usize).saturating_sub(label.chars().count());
        let ratio = pw.map_or(0.0, |p| ((p as f64 - 1000.0) / 1000.0).clamp(0.0, 1.0));
        let filled = (ratio * width as f64).round() as usize;
        let line = Line::from(vec![
            Span::raw(label),
            Span::styled("█".repeat(filled), Style::default().fg(Color::Cyan)),
            Span::styled(
                "░".repeat(width - filled),
                Style::default().fg(Color::DarkGray),
            ),
        ]);
        f.render_widget(Paragraph::new(line), *row);
    }
}

fn draw_mission_progress(m: &Model, f: &mut Frame, area: Rect) {
    let block = Block::bordered().title("Mission");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let v = &m.vehicle;
    let mut lines = Vec::new();
    let (ratio, label) = match &v.mission_current {
        Some(c) if c.total > 0 => {
            let seq = c.seq as usize;
            let what = m
                .mission
                .items
                .get(seq)
                .map(edit::describe)
                .unwrap_or_default();
            lines.push(Line::from(format!(
                "item {}/{} {what}",
                (seq + 1).min(c.total as usize),
                c.total
            )));
            let state = format!("{:?}", c.mission_state)
                .trim_start_matches("MISSION_STATE_")
                .to_ascii_lowercase()
                .replace('_', " ");
            let reached = v
                .mission_reached
                .map_or(String::new(), |r| format!(", reached {r}"));
            lines.push(Line::from(format!("{state}{reached}")));
            let done = v.mission_reached.map_or(0, |r| r as usize + 1);
            (done as f64 / c.total as f64, format!("{done}/{}", c.total))
        }
        _ => {
            lines.push(Line::from("no mission on the vehicle"));
            (0.0, String::new())
        }
    };
    let [text, gauge] = Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
    f.render_widget(Paragraph::new(lines), text);
    f.render_widget(
        Gauge::default()
            .ratio(ratio.clamp(0.0, 1.0))
            .label(label)
            .gauge_style(Style::default().fg(Color::Blue)),
        gauge,
    );
}

fn draw_log(m: &Model, f: &mut Frame, area: Rect) {
    let block = Block::bordered().title("Log");
    let rows = block.inner(area).height as usize;
    let lines: Vec<Line> = m
        .log
        .iter()
        .skip(m.log.len().saturating_sub(rows))
        .map(|l| {
            Line::from(vec![
                Span::raw(format!("{:7.1} ", l.t_s)),
                Span::styled(l.text.clone(), level_style(l.level)),
            ])
        })
        .collect();
    f.render_widget(Paragraph::new(lines).block(block), area);
}

fn draw_main(m: &Model, f: &mut Frame, area: Rect) {
    let log_h = (area.height / 4).max(4);
    let [charts, middle, log] = Layout::vertical([
        Constraint::Min(8),
        Constraint::Length(6),
        Constraint::Length(log_h),
    ])
    .areas(area);
    let [att, alt] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    draw_attitude(m, f, att);
    draw_altitude(m, f, alt);
    let [motors, mission] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(middle);
    draw_motors(m, f, motors);
    draw_mission_progress(m, f, mission);
    draw_log(m, f, log);
}

/// The charts beside the mission and parameter screens, so tuning shows at once.
fn draw_side_charts(m: &Model, f: &mut Frame, area: Rect) {
    let [att, alt] =
        Layout::vertical([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    draw_attitude(m, f, att);
    draw_altitude(m, f, alt);
}

fn side_width(area: Rect) -> u16 {
    (area.width * 38 / 100).max(30)
}

fn draw_mission(m: &Model, f: &mut Frame, area: Rect) {
    let [left, side] =
        Layout::horizontal([Constraint::Min(40), Constraint::Length(side_width(area))]).areas(area);
    let fence = crate::app::fence_view::fence_lines(
        &m.mission.fence,
        &m.mission.rally,
        m.vehicle.home.as_ref(),
    );
    let [list, fence_area, status] = Layout::vertical([
        Constraint::Min(5),
        Constraint::Length(fence.len() as u16 + 2),
        Constraint::Length(5),
    ])
    .areas(left);
    let fence: Vec<Line> = fence.into_iter().map(Line::from).collect();
    f.render_widget(
        Paragraph::new(fence).block(Block::bordered().title("Geofence and rally points")),
        fence_area,
    );
    let problem = edit::mission_problem(&m.mission.items);
    let current = m.vehicle.mission_current.as_ref().map(|c| c.seq as usize);
    let rows: Vec<Row> = m
        .mission
        .items
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let mark = match (&problem, current) {
                (Some((Some(bad), _)), _) if *bad == i => "✗",
                (_, Some(c)) if c == i => "▶",
                _ => " ",
            };
            Row::new(vec![format!("{mark}{i:>2}"), edit::describe(it)])
        })
        .collect();
    let title = format!(
        "Mission editor: {} items │ vehicle has {}",
        m.mission.items.len(),
        m.mission
            .vehicle_count
            .map_or("?".into(), |c| c.to_string())
    );
    let table = Table::new(rows, [Constraint::Length(4), Constraint::Min(10)])
        .header(Row::new(vec!["#", "item"]).style(Style::default().bold()))
        .block(Block::bordered().title(title))
        .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED));
    let mut state = TableState::default()
        .with_selected((!m.mission.items.is_empty()).then_some(m.mission.selected));
    f.render_stateful_widget(table, list, &mut state);
    let mut lines = vec![Line::from(format!("file {}", m.mission.path))];
    if let Some((_, why)) = &problem {
        lines.push(Line::styled(
            format!("cannot upload: {why}"),
            Style::default().fg(Color::Yellow),
        ));
    }
    let busy = match &m.mission.job {
        Some(MissionJob::Upload(u)) => Some(format!("uploading {}/{}", u.sent(), u.count())),
        Some(MissionJob::Download(d)) => {
            Some(d.progress().map_or("downloading".into(), |(a, b)| {
                format!("downloading {a}/{b}")
            }))
        }
        Some(MissionJob::Clear(_)) => Some("clearing".into()),
        None => None,
    };
    lines.push(Line::from(busy.unwrap_or_else(|| m.mission.status.clone())));
    f.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title("Status")),
        status,
    );
    draw_side_charts(m, f, side);
}

/// A range bound short enough for a column.
fn short(v: f64) -> String {
    if v.abs() >= 1e4 {
        format!("{v:e}")
    } else {
        fmt_value(v)
    }
}

fn draw_params(m: &Model, f: &mut Frame, area: Rect) {
    let [left, side] =
        Layout::horizontal([Constraint::Min(44), Constraint::Length(side_width(area))]).areas(area);
    let [table_area, doc] =
        Layout::vertical([Constraint::Min(5), Constraint::Length(5)]).areas(left);
    let p = &m.params;
    let indices = p.rows();
    let rows: Vec<(Vec<String>, Style)> = indices
        .iter()
        .map(|&i| {
            let d = &params::TABLE[i];
            let value = match (p.values[i], p.pending(i)) {
                (_, true) => "…".to_string(),
                (Some(v), false) => fmt_value(v),
                (None, false) => "—".to_string(),
            };
            let changed =
                p.values[i].is_some_and(|v| v != d.default && (v as f32) != (d.default as f32));
            let style = if changed {
                Style::default().fg(Color::Yellow)
            } else {
                Style::default()
            };
            let cells = vec![
                d.name.to_string(),
                value,
                d.unit.to_string(),
                format!("{}..{}", short(d.min), short(d.max)),
                d.doc.to_string(),
            ];
            (cells, style)
        })
        .collect();
    let header = ["name", "value", "unit", "range", "doc"];
    let shown = param_columns(&rows, &header, table_area.width.saturating_sub(2));
    let widths: Vec<Constraint> = shown.iter().map(|(_, c)| *c).collect();
    let header = Row::new(shown.iter().map(|(i, _)| header[*i]).collect::<Vec<_>>())
        .style(Style::default().bold());
    let rows: Vec<Row> = rows
        .into_iter()
        .map(|(cells, style)| {
            Row::new(
                shown
                    .iter()
                    .map(|(i, _)| cells[*i].clone())
                    .collect::<Vec<_>>(),
            )
            .style(style)
        })
        .collect();
    let progress = p.download.as_ref().map_or(String::new(), |d| {
        d.progress().map_or(" │ downloading".into(), |(a, b)| {
            format!(" │ downloading {a}/{b}")
        })
    });
    let search = if p.filter.is_empty() {
        String::new()
    } else {
        format!(" │ /{}", p.filter)
    };
    let title = format!(
        "Parameters {}/{}{search}{progress}",
        indices.len(),
        params::TABLE.len()
    );
    let table = Table::new(rows, widths)
        .header(header)
        .block(Block::bordered().title(title))
        .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED));
    let mut state =
        TableState::default().with_selected((!indices.is_empty()).then_some(p.selected));
    f.render_stateful_widget(table, table_area, &mut state);
    let mut lines = Vec::new();
    if let Some(i) = p.selected_index() {
        let d = &params::TABLE[i];
        lines.push(Line::from(vec![
            Span::styled(d.name, Style::default().bold()),
            Span::raw(format!(
                " {} .. {} {} default {} │ ",
                short(d.min),
                short(d.max),
                d.unit,
                fmt_value(d.default)
            )),
            Span::raw(d.doc),
        ]));
    }
    if !p.status.is_empty() {
        lines.push(Line::styled(
            p.status.clone(),
            Style::default().fg(Color::Cyan),
        ));
    }
    f.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered()),
        doc,
    );
    draw_side_charts(m, f, side);
}

/// The parameter table's columns, each as wide as its widest cell: name, value and unit
/// always; the range when it fits whole (the panel below shows it too); the doc with what
/// is left of a wide terminal. Returns (column index, width).
fn param_columns(
    rows: &[(Vec<String>, Style)],
    header: &[&str],
    width: u16,
) -> Vec<(usize, Constraint)> {
    let fit = |i: usize| {
        rows.iter()
            .map(|(c, _)| c[i].chars().count())
            .chain([header[i].chars().count()])
            .max()
            .unwrap_or(0) as u16
    };
    let mut shown: Vec<(usize, Constraint)> = Vec::new();
    // One column of spacing between cells.
    let mut used = 0u16;
    for i in 0..3 {
        let w = fit(i);
        used += w + u16::from(i > 0);
        shown.push((i, Constraint::Length(w)));
    }
    let range = fit(3);
    if used + 1 + range <= width {
        used += 1 + range;
        shown.push((3, Constraint::Length(range)));
    }
    if width.saturating_sub(used + 1) >= 20 {
        shown.push((4, Constraint::Min(20)));
    }
    shown
}

fn popup(area: Rect, width: u16, height: u16) -> Rect {
    let w = width.min(area.width);
    let h = height.min(area.height);
    Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    }
}

fn draw_overlay(m: &Model, ov: &Overlay, f: &mut Frame) {
    let area = f.area();
    let wide = (area.width * 4 / 5).clamp(40, 90);
    match ov {
        Overlay::Help => {
            let r = popup(area, 78, HELP_TEXT.len() as u16 + 2);
            f.render_widget(Clear, r);
            let lines: Vec<Line> = HELP_TEXT.iter().map(|l| Line::from(*l)).collect();
            f.render_widget(
                Paragraph::new(lines).block(Block::bordered().title("Keys (any key closes)")),
                r,
            );
        }
        Overlay::Confirm { question, action } => {
            let r = popup(area, wide, 3);
            f.render_widget(Clear, r);
            let style = match action {
                Action::Kill | Action::Arm => Style::default()
                    .fg(Color::White)
                    .bg(Color::Red)
                    .add_modifier(Modifier::BOLD),
                _ => Style::default().add_modifier(Modifier::BOLD),
            };
            f.render_widget(
                Paragraph::new(Line::styled(question.clone(), style))
                    .block(Block::bordered().title("Confirm")),
                r,
            );
        }
        Overlay::Input {
            purpose,
            text,
            error,
        } => {
            let (title, hint) = input_text(m, *purpose);
            let r = popup(area, wide, 5);
            f.render_widget(Clear, r);
            let mut lines = vec![Line::from(vec![
                Span::raw("> "),
                Span::styled(text.clone(), Style::default().bold()),
                Span::raw("▏"),
            ])];
            match error {
                Some(e) => lines.push(Line::styled(e.clone(), Style::default().fg(Color::Red))),
                None => lines.push(Line::styled(hint, Style::default().fg(Color::DarkGray))),
            }
            f.render_widget(
                Paragraph::new(lines)
                    .wrap(Wrap { trim: false })
                    .block(Block::bordered().title(title)),
                r,
            );
        }
        Overlay::Diff { title, rows, .. } => {
            let h = (rows.len() as u16 + 3)
                .min(area.height.saturating_sub(2))
                .max(4);
            let r = popup(area, wide, h);
            f.render_widget(Clear, r);
            let mut lines: Vec<Line> = rows.iter().map(|l| Line::from(l.as_str())).collect();
            lines.push(Line::styled(
                "any other key closes",
                Style::default().fg(Color::DarkGray),
            ));
            f.render_widget(
                Paragraph::new(lines).block(Block::bordered().title(title.as_str())),
                r,
            );
        }
    }
}

fn input_text(m: &Model, purpose: Input) -> (String, String) {
    match purpose {
        Input::TakeoffAlt => {
            let default = m
                .param("MIS_TAKEOFF_ALT")
                .map_or("MIS_TAKEOFF_ALT".into(), |v| {
                    format!("MIS_TAKEOFF_ALT = {} m", fmt_value(v))
                });
            (
                "Take-off altitude, m".into(),
                format!("Enter alone takes {default}; Esc cancels"),
            )
        }
        Input::MissionItem { insert, index } => (
            format!("{} item {index}", if insert { "Insert" } else { "Edit" }),
            edit::HINT.into(),
        ),
        Input::MissionLoad => ("Load mission from".into(), "a mission TOML file".into()),
        Input::MissionSave => ("Save mission to".into(), "a mission TOML file".into()),
        Input::ParamValue(i) => {
            let d = &params::TABLE[i];
            (
                format!(
                    "{} [{} .. {}] {}",
                    d.name,
                    short(d.min),
                    short(d.max),
                    d.unit
                ),
                d.doc.into(),
            )
        }
        Input::ParamSearch => (
            "Search parameters".into(),
            "filters names and docs as you type; Esc clears".into(),
        ),
        Input::ParamLoad => (
            "Load parameters from".into(),
            "shows the changes, then y sends them".into(),
        ),
        Input::ParamSave => ("Save parameters to".into(), "TOML, NAME = value".into()),
        Input::ParamDiff => ("Diff parameters with".into(), "TOML, NAME = value".into()),
    }
}

/// The manual-flight screen: the sticks being sent, the mode, and the vehicle's state.
fn draw_manual(m: &Model, f: &mut Frame, area: Rect) {
    use super::manual::bar;
    let s = m.pad.sticks(m.now_us);
    let v = &m.vehicle;
    let mode = v.mode_name().unwrap_or("Unknown");
    let alt = v
        .alt_m()
        .map_or("—".to_string(), |a| format!("{:.2} m", crate::tidy(a, 2)));
    let lines = vec![
        Line::from(format!("MANUAL_CONTROL at 20 Hz   mode {mode}   alt {alt}")),
        Line::from(""),
        Line::from(format!("roll     ←→  [{}] {:+.1}", bar(s.roll, 21), s.roll)),
        Line::from(format!(
            "pitch    ↑↓  [{}] {:+.1}",
            bar(s.pitch, 21),
            s.pitch
        )),
        Line::from(format!(
            "throttle w/s [{}] {:+.1}",
            bar(s.throttle, 21),
            s.throttle
        )),
        Line::from(format!("yaw      z/c [{}] {:+.1}", bar(s.yaw, 21), s.yaw)),
        Line::from(""),
        Line::from("A key deflects its stick by half; it centres 0.6 s after the key's last press"),
        Line::from("(terminals send no key release). Centred throttle holds height."),
    ];
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" Manual flight ")),
        area,
    );
}

fn draw_logs(m: &Model, f: &mut Frame, area: Rect) {
    use crate::log_services::utc_text;
    let [list, status] = Layout::vertical([Constraint::Min(5), Constraint::Length(7)]).areas(area);
    let rows: Vec<Row> = m
        .logs
        .entries
        .iter()
        .map(|e| {
            Row::new(vec![
                format!("{:>4}", e.id),
                format!("{:>12}", e.size),
                utc_text(e.time_utc),
            ])
        })
        .collect();
    let title = format!(" Flight logs on the vehicle: {} ", m.logs.entries.len());
    let table = Table::new(
        rows,
        [
            Constraint::Length(5),
            Constraint::Length(13),
            Constraint::Min(19),
        ],
    )
    .header(Row::new(vec!["  id", "       bytes", "start (UTC)"]).style(Style::default().bold()))
    .block(Block::bordered().title(title))
    .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED));
    let mut state = TableState::default()
        .with_selected((!m.logs.entries.is_empty()).then_some(m.logs.selected));
    f.render_stateful_widget(table, list, &mut state);

    let block = Block::bordered().title("Status");
    let inner = block.inner(status);
    f.render_widget(block, status);
    let [text, gauge] = Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
    let mut lines = vec![Line::from(m.logs.status.clone())];
    if let Some(d) = &m.logs.downloaded {
        lines.push(Line::from(format!("downloaded: {d}   (g plots it)")));
    }
    if !m.logs.plots.is_empty() {
        let names: Vec<&str> = m
            .logs
            .plots
            .iter()
            .map(|p| p.rsplit('/').next().unwrap_or(p))
            .collect();
        lines.push(Line::from(format!("plots: {}", names.join(", "))));
    }
    f.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), text);
    if let Some((got, total, rate)) = m.logs.progress(m.now_us) {
        let ratio = if total == 0 {
            1.0
        } else {
            got as f64 / total as f64
        };
        f.render_widget(
            Gauge::default()
                .ratio(ratio.clamp(0.0, 1.0))
                .label(format!("{got}/{total} bytes  {rate:.0} kB/s"))
                .gauge_style(Style::default().fg(Color::Blue)),
            gauge,
        );
    }
}

fn draw_setup(m: &Model, f: &mut Frame, area: Rect) {
    use super::setup::CALS;
    let block = Block::bordered().title(" Set-up: calibrations (disarmed, props off) ");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let mut rows = vec![Constraint::Length(1); CALS.len()];
    rows.push(Constraint::Length(1));
    rows.push(Constraint::Min(0));
    let areas = Layout::vertical(rows).split(inner);
    for (i, (_, key, what)) in CALS.iter().enumerate() {
        let r = &m.setup.rows[i];
        let [label, gauge] =
            Layout::horizontal([Constraint::Length(44), Constraint::Min(10)]).areas(areas[i]);
        f.render_widget(Paragraph::new(format!("{key} {what}")), label);
        let colour = match r.status.as_str() {
            "done" => Color::Green,
            s if s.starts_with("failed") || s == "cancelled" => Color::Red,
            _ => Color::Blue,
        };
        let text = if r.status.is_empty() {
            String::new()
        } else {
            format!("{} % {}", r.progress, r.status)
        };
        f.render_widget(
            Gauge::default()
                .ratio(f64::from(r.progress.min(100)) / 100.0)
                .label(text)
                .gauge_style(Style::default().fg(colour)),
            gauge,
        );
    }
    let lines: Vec<Line> = m
        .setup
        .messages
        .iter()
        .map(|t| Line::from(t.clone()))
        .collect();
    f.render_widget(
        Paragraph::new(lines).wrap(Wrap { trim: true }),
        areas[CALS.len() + 1],
    );
}
