//! ESC range calibration as a pure sequencer (PX4's esc_calibration): the maximum pulse goes
//! out with the flight battery disconnected; the user connects it, the ESCs power up on
//! the maximum and beep; after a while the minimum pulse goes out, the ESCs beep again and
//! store the range. The same sequencer runs over MAVLink (PREFLIGHT_CALIBRATION param7,
//! the battery seen by the power monitor) and in `autopilot esc-calibrate` on the Pi (the
//! user confirms the battery at the prompt).

/// Pulses of the calibrated range, µs.
pub const MAX_US: f64 = 2000.0;
pub const MIN_US: f64 = 1000.0;
/// A pack above this is connected, V (PX4's 3 V).
pub const CONNECTED_V: f64 = 3.0;

/// Timings, s (CAL_ESC_BAT_T, CAL_ESC_HIGH_T, CAL_ESC_LOW_T).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EscCalConfig {
    pub battery_wait_s: f64,
    pub high_s: f64,
    pub low_s: f64,
}

impl EscCalConfig {
    pub fn from_params(p: &params::ParamSet) -> Self {
        EscCalConfig {
            battery_wait_s: p.get(params::Param::CAL_ESC_BAT_T),
            high_s: p.get(params::Param::CAL_ESC_HIGH_T),
            low_s: p.get(params::Param::CAL_ESC_LOW_T),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Maximum out, waiting for the battery.
    WaitBattery,
    /// Battery connected: maximum held while the ESCs take it.
    High,
    /// Minimum out while the ESCs take it.
    Low,
    Done,
    Failed,
}

/// What one update says.
#[derive(Clone, Debug, PartialEq)]
pub struct EscUpdate {
    /// The pulse for every motor now; `None` once finished (outputs off).
    pub pulse_us: Option<f64>,
    /// `[cal]` lines to send, in order (PX4's strings).
    pub texts: Vec<String>,
    /// Set once: Ok when done, Err with the reason when failed.
    pub finished: Option<Result<(), String>>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct EscCalibration {
    cfg: EscCalConfig,
    phase: Phase,
    since_us: u64,
    progress: u8,
}

impl EscCalibration {
    /// Starts it: fails at once if the battery is connected (ESCs that are powered do not
    /// enter calibration) or cannot be seen at all.
    pub fn start(
        cfg: EscCalConfig,
        battery_connected: Option<bool>,
        now_us: u64,
    ) -> (Self, EscUpdate) {
        let mut texts = vec!["[cal] calibration started: 2 esc".to_string()];
        let fail = match battery_connected {
            Some(true) => Some("Disconnect battery and try again"),
            None => Some("no power monitor to see the battery (use autopilot esc-calibrate)"),
            Some(false) => None,
        };
        let mut c = EscCalibration {
            cfg,
            phase: Phase::WaitBattery,
            since_us: now_us,
            progress: 0,
        };
        if let Some(why) = fail {
            c.phase = Phase::Failed;
            texts.push(format!("[cal] calibration failed: {why}"));
            let u = EscUpdate {
                pulse_us: None,
                texts,
                finished: Some(Err(why.to_string())),
            };
            return (c, u);
        }
        texts.push("[cal] Connect battery now".to_string());
        let u = EscUpdate {
            pulse_us: Some(MAX_US),
            texts,
            finished: None,
        };
        (c, u)
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    fn elapsed_s(&self, now_us: u64) -> f64 {
        now_us.saturating_sub(self.since_us) as f64 * 1e-6
    }

    /// Advances with the battery's state now.
    pub fn update(&mut self, battery_connected: Option<bool>, now_us: u64) -> EscUpdate {
        let mut texts = Vec::new();
        let mut finished = None;
        match self.phase {
            Phase::WaitBattery => {
                if battery_connected == Some(true) {
                    self.phase = Phase::High;
                    self.since_us = now_us;
                    texts.push("[cal] Battery connected".to_string());
                } else if self.elapsed_s(now_us) > self.cfg.battery_wait_s {
                    self.phase = Phase::Failed;
                    let why = "Timeout waiting for battery";
                    texts.push(format!("[cal] calibration failed: {why}"));
                    finished = Some(Err(why.to_string()));
                }
            }
            Phase::High if self.elapsed_s(now_us) >= self.cfg.high_s => {
                self.phase = Phase::Low;
                self.since_us = now_us;
            }
            Phase::Low if self.elapsed_s(now_us) >= self.cfg.low_s => {
                self.phase = Phase::Done;
                texts.push("[cal] progress <100>".to_string());
                texts.push("[cal] calibration done: esc".to_string());
                finished = Some(Ok(()));
            }
            _ => {}
        }
        // Progress: half while the maximum is held, the rest over the minimum.
        let p = match self.phase {
            Phase::High => (50.0 * (self.elapsed_s(now_us) / self.cfg.high_s).min(1.0)) as u8,
            Phase::Low => 50 + (49.0 * (self.elapsed_s(now_us) / self.cfg.low_s).min(1.0)) as u8,
            _ => self.progress,
        };
        if p / 10 != self.progress / 10 && finished.is_none() {
            texts.push(format!("[cal] progress <{p}>"));
        }
        self.progress = p;
        EscUpdate {
            pulse_us: self.pulse_us(),
            texts,
            finished,
        }
    }

    /// The pulse for this phase.
    pub fn pulse_us(&self) -> Option<f64> {
        match self.phase {
            Phase::WaitBattery | Phase::High => Some(MAX_US),
            Phase::Low => Some(MIN_US),
            Phase::Done | Phase::Failed => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: EscCalConfig = EscCalConfig {
        battery_wait_s: 30.0,
        high_s: 4.0,
        low_s: 4.0,
    };

    #[test]
    fn maximum_then_battery_then_minimum_then_done() {
        let (mut c, u) = EscCalibration::start(CFG, Some(false), 0);
        assert_eq!(u.pulse_us, Some(2000.0));
        assert_eq!(
            u.texts,
            [
                "[cal] calibration started: 2 esc",
                "[cal] Connect battery now"
            ]
        );
        // Waiting: the maximum stays out.
        let u = c.update(Some(false), 10_000_000);
        assert_eq!((u.pulse_us, u.texts.len()), (Some(2000.0), 0));
        let u = c.update(Some(true), 12_000_000);
        assert_eq!(u.texts, ["[cal] Battery connected"]);
        assert_eq!(u.pulse_us, Some(2000.0));
        assert_eq!(c.update(Some(true), 15_999_999).pulse_us, Some(2000.0));
        let u = c.update(Some(true), 16_000_000);
        assert_eq!(u.pulse_us, Some(1000.0));
        assert_eq!(c.phase(), Phase::Low);
        assert_eq!(c.update(Some(true), 19_999_999).pulse_us, Some(1000.0));
        let u = c.update(Some(true), 20_000_000);
        assert_eq!(u.pulse_us, None);
        assert_eq!(u.finished, Some(Ok(())));
        assert_eq!(u.texts.last().unwrap(), "[cal] calibration done: esc");
    }

    #[test]
    fn a_connected_battery_or_none_seen_fails_at_once_and_a_missing_one_times_out() {
        let (_, u) = EscCalibration::start(CFG, Some(true), 0);
        assert_eq!(u.pulse_us, None);
        assert_eq!(
            u.texts[1],
            "[cal] calibration failed: Disconnect battery and try again"
        );
        let (_, u) = EscCalibration::start(CFG, None, 0);
        assert!(u.finished.unwrap().is_err());
        let (mut c, _) = EscCalibration::start(CFG, Some(false), 0);
        assert_eq!(c.update(Some(false), 30_000_000).finished, None);
        let u = c.update(Some(false), 30_000_001);
        assert_eq!(u.pulse_us, None);
        assert_eq!(
            u.texts,
            ["[cal] calibration failed: Timeout waiting for battery"]
        );
    }

    #[test]
    fn progress_is_reported_in_tens() {
        let (mut c, _) = EscCalibration::start(CFG, Some(false), 0);
        c.update(Some(true), 0);
        let mut seen = vec![];
        for t in (0..=8_000_000u64).step_by(100_000) {
            seen.extend(c.update(Some(true), t).texts);
        }
        let progress: Vec<&str> = seen
            .iter()
            .filter(|t| t.starts_with("[cal] progress"))
            .map(String::as_str)
            .collect();
        assert_eq!(progress.first(), Some(&"[cal] progress <10>"));
        assert_eq!(progress.last(), Some(&"[cal] progress <100>"));
        assert!(progress.len() >= 9, "{progress:?}");
    }
}
