//! Faults injected into the simulation, typed on standard input one per line or timed in
//! a scenario file:
//!
//! ```toml
//! [[events]]
//! at_s = 5.0
//! do = "rc lost"
//! ```
//!
//! Commands: `rc kill`, `rc arm`, `rc lost`, `rc restored`, `imu lost`, `imu restored`,
//! `lidar lost`, `lidar restored`, `gps lost`, `gps restored`, `vision lost`,
//! `vision restored`, `flow lost`, `flow restored` (the companion's sources, `--position`), `wind N E D` (m/s),
//! `rc sticks ROLL PITCH THROTTLE YAW` (each −1..1: roll right, pitch forward, throttle
//! −1 low, 0 centre, 1 full, yaw right; sent as 1000–2000 µs pulses on channels 1–4) and
//! `rc mode N` (the mode switch on channel 6 at position 1, 2 or 3: 1000, 1500, 2000 µs).
//! Both travel in HIL_RC_INPUTS_RAW as a real receiver's frames do.
//! `battery PCT` (the pack's state of charge, 0-100 %); `battery disconnect` and
//! `battery connect` unplug and plug the pack (the ESC calibration's steps).
//! On the `pi` board (`--board pi`), faults of the emulated chips: `bus imu nack`,
//! `bus imu stuck`, `bus pwm nack`, `bus power nack` and `lidar silent`.

use crate::Sim;
pub use autopilot::hal::pi::emu::BoardFault;
use autopilot::RcInput;
use nalgebra::Vector3;
use serde::Deserialize;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    RcKill,
    RcArm,
    RcLost,
    RcRestored,
    ImuLost,
    ImuRestored,
    LidarLost,
    LidarRestored,
    GpsLost,
    GpsRestored,
    VisionLost,
    VisionRestored,
    FlowLost,
    FlowRestored,
    /// Steady wind, NED, m/s.
    Wind(Vector3<f64>),
    /// Stick positions, each −1..1: roll, pitch, throttle, yaw.
    RcSticks([f64; 4]),
    /// Mode switch position 1..3.
    RcMode(u8),
    /// The pack's state of charge, 0..1 (a pack that drained faster than modelled).
    Battery(f64),
    /// The pack plugged in (true) or out: `battery connect` / `battery disconnect`.
    BatteryConnected(bool),
    /// `cal dance [mag|accel]`: turn the vehicle through a calibration's motions.
    CalDance(crate::cal_dance::DanceKind),
    /// `cal dance stop`: put it down.
    CalDanceStop,
    /// `cal dance auto|off`: whether a calibration's start (its `[cal]` text) starts the
    /// dance by itself (default auto; off leaves a calibration without motion).
    CalDanceAuto(bool),
    /// A fault of the `pi` board's emulated chips, sent to the autopilot that runs them.
    Board(BoardFault),
}

/// The mode switch's channel in the simulated receiver (RC_MAP_FLTMODE's default), 1-based.
pub const RC_MODE_CHANNEL: usize = 6;

pub const COMMANDS: &str =
    "rc kill | rc arm | rc lost | rc restored | rc sticks ROLL PITCH THROTTLE YAW | rc mode 1|2|3 | imu lost | imu restored | lidar lost | lidar restored | gps lost | gps restored | vision lost | vision restored | flow lost | flow restored | wind N E D | battery PCT | battery connect | battery disconnect | cal dance [mag|accel|stop|auto|off] | bus imu nack | bus imu stuck | bus pwm nack | bus power nack | lidar silent";

/// One command line; the error says what was expected.
pub fn parse_fault(line: &str) -> Result<Fault, String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    Ok(match words.as_slice() {
        ["rc", "kill"] => Fault::RcKill,
        ["rc", "arm"] => Fault::RcArm,
        ["rc", "lost"] => Fault::RcLost,
        ["rc", "restored"] => Fault::RcRestored,
        ["imu", "lost"] => Fault::ImuLost,
        ["imu", "restored"] => Fault::ImuRestored,
        ["lidar", "lost"] => Fault::LidarLost,
        ["lidar", "restored"] => Fault::LidarRestored,
        ["gps", "lost"] => Fault::GpsLost,
        ["gps", "restored"] => Fault::GpsRestored,
        ["vision", "lost"] => Fault::VisionLost,
        ["vision", "restored"] => Fault::VisionRestored,
        ["flow", "lost"] => Fault::FlowLost,
        ["flow", "restored"] => Fault::FlowRestored,
        ["bus", "imu", "nack"] => Fault::Board(BoardFault::ImuNack),
        ["bus", "imu", "stuck"] => Fault::Board(BoardFault::ImuStuck),
        ["bus", "pwm", "nack"] => Fault::Board(BoardFault::PwmNack),
        ["bus", "power", "nack"] => Fault::Board(BoardFault::PowerNack),
        ["lidar", "silent"] => Fault::Board(BoardFault::LidarSilent),
        ["rc", "sticks", r, p, t, y] => {
            let v: Result<Vec<f64>, _> = [r, p, t, y].iter().map(|s| s.parse::<f64>()).collect();
            match v {
                Ok(v) if v.iter().all(|x| x.is_finite() && x.abs() <= 1.0) => {
                    Fault::RcSticks([v[0], v[1], v[2], v[3]])
                }
                _ => {
                    return Err(format!(
                    "rc sticks takes ROLL PITCH THROTTLE YAW, four numbers within -1..1, got {:?}",
                    &words[2..]
                ))
                }
            }
        }
        ["rc", "mode", n] => match n.parse::<u8>() {
            Ok(n @ 1..=3) => Fault::RcMode(n),
            _ => {
                return Err(format!(
                    "rc mode takes a switch position 1, 2 or 3, got {n:?}"
                ))
            }
        },
        ["battery", "connect"] => Fault::BatteryConnected(true),
        ["battery", "disconnect"] => Fault::BatteryConnected(false),
        ["cal", "dance"] | ["cal", "dance", "mag"] => {
            Fault::CalDance(crate::cal_dance::DanceKind::Mag)
        }
        ["cal", "dance", "accel"] => Fault::CalDance(crate::cal_dance::DanceKind::Accel),
        ["cal", "dance", "stop"] => Fault::CalDanceStop,
        ["cal", "dance", "auto"] => Fault::CalDanceAuto(true),
        ["cal", "dance", "off"] => Fault::CalDanceAuto(false),
        ["battery", pct] => match pct.trim_end_matches('%').parse::<f64>() {
            Ok(p) if (0.0..=100.0).contains(&p) => Fault::Battery(p / 100.0),
            _ => {
                return Err(format!(
                    "battery takes a state of charge in percent, 0 to 100, got {pct:?}"
                ))
            }
        },
        ["wind", n, e, d] => {
            let v: Result<Vec<f64>, _> = [n, e, d].iter().map(|s| s.parse::<f64>()).collect();
            match v {
                Ok(v) if v.iter().all(|x| x.is_finite() && x.abs() <= 50.0) => {
                    Fault::Wind(Vector3::new(v[0], v[1], v[2]))
                }
                _ => {
                    return Err(format!(
                        "wind takes three numbers within ±50 m/s, got {:?}",
                        &words[1..]
                    ))
                }
            }
        }
        _ => {
            return Err(format!(
                "unknown command {line:?}; expected one of: {COMMANDS}"
            ))
        }
    })
}

impl Fault {
    pub fn apply(&self, sim: &mut Sim) {
        let f = sim.faults_mut();
        match *self {
            Fault::RcKill => f.rc_kill = true,
            Fault::RcArm => f.rc_kill = false,
            Fault::RcLost => f.rc_lost = true,
            Fault::RcRestored => f.rc_lost = false,
            Fault::ImuLost => f.imu_lost = true,
            Fault::ImuRestored => f.imu_lost = false,
            Fault::LidarLost => f.lidar_lost = true,
            Fault::LidarRestored => f.lidar_lost = false,
            Fault::GpsLost => f.position_lost = true,
            Fault::GpsRestored => f.position_lost = false,
            Fault::VisionLost => f.vision_lost = true,
            Fault::VisionRestored => f.vision_lost = false,
            Fault::FlowLost => f.flow_lost = true,
            Fault::FlowRestored => f.flow_lost = false,
            Fault::Wind(v) => sim.wind_mut().steady_ned_m_s = v,
            Fault::RcSticks([roll, pitch, throttle, yaw]) => {
                let us = |v: f64| (1500.0 + 500.0 * v).round() as u16;
                let mut c = sim.rc_channels_us();
                c[RcInput::ROLL] = us(roll);
                c[RcInput::PITCH] = us(pitch);
                c[RcInput::THROTTLE] = us(throttle);
                c[RcInput::YAW] = us(yaw);
                sim.set_rc_channels_us(c);
            }
            Fault::RcMode(n) => {
                let mut c = sim.rc_channels_us();
                c[RC_MODE_CHANNEL - 1] = autopilot::manual::switch_pulse_us(n);
                sim.set_rc_channels_us(c);
            }
            Fault::Battery(soc) => sim.battery_mut().set_soc(soc),
            Fault::BatteryConnected(c) => sim.battery_mut().set_connected(c),
            Fault::CalDance(kind) => sim.start_dance(kind),
            Fault::CalDanceStop => sim.stop_dance(),
            Fault::CalDanceAuto(on) => sim.set_dance_auto(on),
            // The chips are in the autopilot's process: the step loop sends it the fault.
            Fault::Board(_) => {}
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEvent {
    at_s: f64,
    #[serde(rename = "do")]
    action: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    events: Vec<FileEvent>,
}

/// A scenario: faults at simulated times, sorted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scenario {
    pub events: Vec<(f64, Fault)>,
}

impl Scenario {
    /// Parses a scenario file; errors name `origin`, the line and the problem.
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, String> {
        let file: File = toml::from_str(text).map_err(|e| {
            let line = e.span().map_or(0, |s| {
                text[..s.start.min(text.len())].matches('\n').count() + 1
            });
            format!("{origin}:{line}: {}", e.message())
        })?;
        let header_lines: Vec<usize> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| l.trim_start().starts_with("[[events]]"))
            .map(|(i, _)| i + 1)
            .collect();
        let mut events = Vec::with_capacity(file.events.len());
        for (i, e) in file.events.iter().enumerate() {
            let line = header_lines.get(i).copied().unwrap_or(0);
            if !(e.at_s.is_finite() && e.at_s >= 0.0) {
                return Err(format!(
                    "{origin}:{line}: at_s must be a time of 0 s or more, got {}",
                    e.at_s
                ));
            }
            let fault = parse_fault(&e.action).map_err(|why| format!("{origin}:{line}: {why}"))?;
            events.push((e.at_s, fault));
        }
        events.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(Scenario { events })
    }

    /// Faults due at or before `t_s`, removed from the list.
    pub fn due(&mut self, t_s: f64) -> Vec<Fault> {
        let n = self.events.iter().take_while(|(t, _)| *t <= t_s).count();
        self.events.drain(..n).map(|(_, f)| f).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_command_parses_and_bad_ones_say_why() {
        for c in [
            "rc kill",
            "rc arm",
            "rc lost",
            "rc restored",
            "imu lost",
            "imu restored",
            "lidar lost",
            "lidar restored",
            "gps lost",
            "gps restored",
        ] {
            assert!(parse_fault(c).is_ok(), "{c}");
        }
        for (c, f) in [
            ("bus imu nack", BoardFault::ImuNack),
            ("bus imu stuck", BoardFault::ImuStuck),
            ("bus pwm nack", BoardFault::PwmNack),
            ("bus power nack", BoardFault::PowerNack),
            ("lidar silent", BoardFault::LidarSilent),
        ] {
            assert_eq!(parse_fault(c), Ok(Fault::Board(f)), "{c}");
        }
        assert_eq!(
            parse_fault("wind 2 0 -0.5"),
            Ok(Fault::Wind(Vector3::new(2.0, 0.0, -0.5)))
        );
        assert!(parse_fault("wind 2 x 0")
            .unwrap_err()
            .contains("three numbers"));
        assert_eq!(parse_fault("battery 14"), Ok(Fault::Battery(0.14)));
        assert_eq!(parse_fault("battery 6%"), Ok(Fault::Battery(0.06)));
        for bad in ["battery 101", "battery -1", "battery x", "battery NaN"] {
            assert!(parse_fault(bad).unwrap_err().contains("0 to 100"), "{bad}");
        }
        assert!(parse_fault("rc explode")
            .unwrap_err()
            .contains("expected one of"));
        assert_eq!(
            parse_fault("rc sticks 0.5 0 -1 0"),
            Ok(Fault::RcSticks([0.5, 0.0, -1.0, 0.0]))
        );
        assert!(parse_fault("rc sticks 0.5 0 1.5 0")
            .unwrap_err()
            .contains("within -1..1"));
        assert!(parse_fault("rc sticks 0.5 0 0").is_err());
        assert_eq!(parse_fault("rc mode 2"), Ok(Fault::RcMode(2)));
        assert!(parse_fault("rc mode 4").unwrap_err().contains("1, 2 or 3"));
    }

    #[test]
    fn scenario_sorted_and_errors_name_the_line() {
        let text = "[[events]]\nat_s = 5.0\ndo = \"rc lost\"\n\n[[events]]\nat_s = 1.0\ndo = \"wind 1 0 0\"\n";
        let mut s = Scenario::parse(text, "s.toml").unwrap();
        assert_eq!(s.events[0].0, 1.0);
        assert_eq!(s.due(2.0), vec![Fault::Wind(Vector3::new(1.0, 0.0, 0.0))]);
        assert_eq!(s.due(2.0), vec![]);
        assert_eq!(s.due(5.0), vec![Fault::RcLost]);
        let bad =
            "[[events]]\nat_s = 1.0\ndo = \"rc lost\"\n[[events]]\nat_s = 2.0\ndo = \"imu melt\"\n";
        let e = Scenario::parse(bad, "s.toml").unwrap_err();
        assert!(e.starts_with("s.toml:4:") && e.contains("imu melt"), "{e}");
        let e = Scenario::parse("[[events]]\nat_s = -1\ndo = \"rc lost\"\n", "s.toml").unwrap_err();
        assert!(e.starts_with("s.toml:1:"), "{e}");
        let e = Scenario::parse("[[events]]\nat = 1\n", "s.toml").unwrap_err();
        assert!(e.contains("s.toml:2"), "{e}");
    }

    #[test]
    fn faults_switch_the_sim() {
        let mut sim = Sim::new(&params::Vehicle::default(), crate::SimConfig::default());
        Fault::ImuLost.apply(&mut sim);
        sim.advance(0.001);
        assert!(sim.sensors().imu.is_none());
        Fault::ImuRestored.apply(&mut sim);
        sim.advance(0.001);
        assert!(sim.sensors().imu.is_some());
        Fault::Wind(Vector3::new(3.0, 0.0, 0.0)).apply(&mut sim);
        assert_eq!(sim.wind_ned_m_s(), Vector3::new(3.0, 0.0, 0.0));
        parse_fault("rc sticks 0.5 -1 0 1").unwrap().apply(&mut sim);
        parse_fault("rc mode 3").unwrap().apply(&mut sim);
        sim.advance(0.02);
        let rc = sim.sensors().rc.unwrap();
        assert_eq!(&rc.channels_us[..6], &[1750, 1000, 2000, 1500, 2000, 2000]);
        // The receiver's sticks read back as the console typed them.
        let st = autopilot::manual::Sticks::from_rc(&rc);
        assert_eq!(
            (st.roll, st.pitch, st.yaw, st.throttle),
            (0.5, -1.0, 1.0, 0.5)
        );
    }
}
