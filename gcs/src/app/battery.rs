//! The battery in the header's status line (rcmotor): SYS_STATUS's voltage and remaining
//! charge, coloured green / yellow / red against the vehicle's BAT_LOW_THR, BAT_CRIT_THR
//! and BAT_EMERGEN_THR (their defaults until the parameters have been read).

use super::model::Model;
use mavlink::dialects::common::SYS_STATUS_DATA;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Span;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Ok,
    Low,
    Critical,
    Emergency,
}

/// Thresholds, remaining charge 0..1: low, critical, emergency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thresholds {
    pub low: f64,
    pub critical: f64,
    pub emergency: f64,
}

impl Thresholds {
    /// The vehicle's, where known, else the table's defaults.
    pub fn of(m: &Model) -> Self {
        let get = |p: params::Param| m.param(p.name()).unwrap_or(p.def().default);
        Thresholds {
            low: get(params::Param::BAT_LOW_THR),
            critical: get(params::Param::BAT_CRIT_THR),
            emergency: get(params::Param::BAT_EMERGEN_THR),
        }
    }
}

pub fn level(remaining: f64, t: &Thresholds) -> Level {
    if remaining <= t.emergency {
        Level::Emergency
    } else if remaining <= t.critical {
        Level::Critical
    } else if remaining <= t.low {
        Level::Low
    } else {
        Level::Ok
    }
}

pub fn style(level: Level) -> Style {
    match level {
        Level::Ok => Style::default().fg(Color::Green),
        Level::Low => Style::default().fg(Color::Yellow),
        Level::Critical => Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        Level::Emergency => Style::default()
            .fg(Color::White)
            .bg(Color::Red)
            .add_modifier(Modifier::BOLD),
    }
}

/// " BAT 11.74 V 54 % " in its level's colour; `None` when SYS_STATUS carries no battery.
pub fn span(s: &SYS_STATUS_DATA, t: &Thresholds) -> Option<Span<'static>> {
    let volts = (s.voltage_battery != u16::MAX && s.voltage_battery > 0)
        .then(|| f64::from(s.voltage_battery) / 1000.0);
    let pct = (s.battery_remaining >= 0).then_some(s.battery_remaining);
    match (volts, pct) {
        (None, None) => None,
        (v, p) => {
            let mut text = String::from(" BAT");
            if let Some(v) = v {
                text.push_str(&format!(" {v:.2} V"));
            }
            if let Some(p) = p {
                text.push_str(&format!(" {p} %"));
            }
            text.push(' ');
            let lvl = p.map_or(Level::Ok, |p| level(f64::from(p) / 100.0, t));
            Some(Span::styled(text, style(lvl)))
        }
    }
}

/// The header's battery span for this model.
pub fn header_span(m: &Model) -> Option<Span<'static>> {
    span(m.vehicle.sys_status.as_ref()?, &Thresholds::of(m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    const T: Thresholds = Thresholds {
        low: 0.15,
        critical: 0.07,
        emergency: 0.05,
    };

    fn sys(mv: u16, pct: i8) -> SYS_STATUS_DATA {
        SYS_STATUS_DATA {
            voltage_battery: mv,
            battery_remaining: pct,
            ..SYS_STATUS_DATA::DEFAULT
        }
    }

    #[test]
    fn colour_follows_the_thresholds() {
        let colour = |pct: i8| span(&sys(11_800, pct), &T).unwrap().style;
        assert_eq!(colour(54).fg, Some(Color::Green));
        assert_eq!(colour(16).fg, Some(Color::Green));
        assert_eq!(colour(15).fg, Some(Color::Yellow));
        assert_eq!(colour(8).fg, Some(Color::Yellow));
        assert_eq!(colour(7).fg, Some(Color::Red));
        assert_eq!(colour(5).bg, Some(Color::Red));
        assert_eq!(
            span(&sys(11_740, 54), &T).unwrap().content,
            " BAT 11.74 V 54 % "
        );
        // No power monitor: nothing shown; voltage alone is shown uncoloured by level.
        assert_eq!(span(&sys(u16::MAX, -1), &T), None);
        assert_eq!(span(&sys(12_000, -1), &T).unwrap().content, " BAT 12.00 V ");
    }

    #[test]
    fn the_header_shows_the_battery_in_colour_with_the_vehicles_thresholds() {
        let mut m = Model::new("udpin:0.0.0.0:14550", None, None);
        m.vehicle.sys_status = Some(sys(11_100, 12));
        // The table's BAT_LOW_THR is 15 %: 12 % is low.
        assert_eq!(header_span(&m).unwrap().style.fg, Some(Color::Yellow));
        // The vehicle's own BAT_LOW_THR of 10 % makes 12 % fine.
        let i = params::index_of("BAT_LOW_THR").unwrap();
        m.params.values[i] = Some(0.10);
        assert_eq!(header_span(&m).unwrap().style.fg, Some(Color::Green));
        let mut t = Terminal::new(TestBackend::new(140, 30)).unwrap();
        t.draw(|f| super::super::view(&m, f)).unwrap();
        let buf = t.backend().buffer();
        let row: String = (0..140).map(|x| buf[(x, 0)].symbol()).collect();
        let x = row
            .find(" BAT 11.10 V 12 % ")
            .unwrap_or_else(|| panic!("{row}")) as u16;
        assert_eq!(buf[(x + 2, 0)].fg, Color::Green);
    }
}
