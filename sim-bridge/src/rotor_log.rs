//! Simulator truth about the rotors and the ESCs, for tests to read from sim-bridge's log:
//! a line whenever the set of spinning rotors changes (each with its spin direction and
//! speed), and a model of the ESCs' power-up calibration (an ESC powered up on the maximum
//! pulse enters calibration, beeps, and stores the range when the minimum follows; in
//! calibration it does not spin its motor).

/// A rotor above this counts as spinning, rad/s.
pub const SPINNING_RAD_S: f64 = 30.0;
/// Pulses at or above this at power-up enter calibration; at or below the low one end it, µs.
pub const CAL_HIGH_US: f64 = 1900.0;
pub const CAL_LOW_US: f64 = 1100.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Esc {
    Unpowered,
    Running,
    /// Powered up on the maximum; waiting for the minimum.
    Calibrating,
}

#[derive(Clone, Debug)]
pub struct RotorLog {
    spinning: [bool; 4],
    esc: Esc,
    high_us: f64,
}

impl Default for RotorLog {
    fn default() -> Self {
        RotorLog {
            spinning: [false; 4],
            esc: Esc::Running,
            high_us: 0.0,
        }
    }
}

impl RotorLog {
    /// The pulses the motors get this step: what the ESCs let through (none while they
    /// calibrate). Lines for the log go into `lines`.
    pub fn escs(&mut self, pw_us: [f64; 4], powered: bool, lines: &mut Vec<String>) -> [f64; 4] {
        match (self.esc, powered) {
            (Esc::Unpowered, true) => {
                if pw_us.iter().all(|w| *w >= CAL_HIGH_US) {
                    self.esc = Esc::Calibrating;
                    self.high_us = pw_us.iter().cloned().fold(f64::MAX, f64::min);
                    lines.push(format!(
                        "ESCs: powered up at {:.0} us: calibration mode, maximum stored (beep)",
                        self.high_us
                    ));
                } else {
                    self.esc = Esc::Running;
                    lines.push(format!(
                        "ESCs: powered up at {:.0} us: normal start",
                        pw_us[0]
                    ));
                }
            }
            (Esc::Running | Esc::Calibrating, false) => {
                self.esc = Esc::Unpowered;
                lines.push("ESCs: unpowered".to_string());
            }
            (Esc::Calibrating, true) if pw_us.iter().all(|w| *w <= CAL_LOW_US) => {
                let low = pw_us.iter().cloned().fold(0.0, f64::max);
                self.esc = Esc::Running;
                lines.push(format!(
                    "ESCs: minimum {low:.0} us stored: range {low:.0}-{:.0} us (beep beep)",
                    self.high_us
                ));
            }
            _ => {}
        }
        if self.esc == Esc::Running {
            pw_us
        } else {
            [1000.0; 4]
        }
    }

    /// Logs the spinning set when it changes: `rotors spinning: 2 ccw 412 rad/s` (motor
    /// numbers 1..4; cw/ccw seen from above).
    pub fn rotors(&mut self, omega_rad_s: [f64; 4], spin: [f64; 4], lines: &mut Vec<String>) {
        let now = omega_rad_s.map(|w| w > SPINNING_RAD_S);
        if now == self.spinning {
            return;
        }
        self.spinning = now;
        let parts: Vec<String> = (0..4)
            .filter(|i| now[*i])
            .map(|i| {
                let dir = if spin[i] > 0.0 { "cw" } else { "ccw" };
                format!("{} {dir} {:.0} rad/s", i + 1, omega_rad_s[i])
            })
            .collect();
        lines.push(if parts.is_empty() {
            "rotors spinning: none".to_string()
        } else {
            format!("rotors spinning: {}", parts.join(", "))
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn esc_power_up_on_the_maximum_calibrates_and_the_minimum_stores_the_range() {
        let mut r = RotorLog::default();
        let mut lines = vec![];
        assert_eq!(r.escs([2000.0; 4], false, &mut lines), [1000.0; 4]);
        assert_eq!(lines, ["ESCs: unpowered"]);
        lines.clear();
        // Powered up on the maximum: calibrating, motors still.
        assert_eq!(r.escs([2000.0; 4], true, &mut lines), [1000.0; 4]);
        assert_eq!(r.escs([2000.0; 4], true, &mut lines), [1000.0; 4]);
        assert_eq!(r.escs([1000.0; 4], true, &mut lines), [1000.0; 4]);
        assert_eq!(
            lines,
            [
                "ESCs: powered up at 2000 us: calibration mode, maximum stored (beep)",
                "ESCs: minimum 1000 us stored: range 1000-2000 us (beep beep)"
            ]
        );
        // Then they run.
        assert_eq!(r.escs([1200.0; 4], true, &mut lines), [1200.0; 4]);
    }

    #[test]
    fn the_spinning_set_is_logged_on_change_with_directions() {
        let mut r = RotorLog::default();
        let mut lines = vec![];
        let spin = [1.0, -1.0, 1.0, -1.0];
        r.rotors([0.0; 4], spin, &mut lines);
        assert!(lines.is_empty());
        r.rotors([0.0, 400.4, 0.0, 0.0], spin, &mut lines);
        r.rotors([0.0, 410.0, 0.0, 0.0], spin, &mut lines);
        r.rotors([300.0, 0.0, 0.0, 0.0], spin, &mut lines);
        r.rotors([0.0; 4], spin, &mut lines);
        assert_eq!(
            lines,
            [
                "rotors spinning: 2 ccw 400 rad/s",
                "rotors spinning: 1 cw 300 rad/s",
                "rotors spinning: none"
            ]
        );
    }
}
