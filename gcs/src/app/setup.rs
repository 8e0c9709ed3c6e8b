//! The set-up screen's state: one row per calibration with its progress and outcome, fed
//! by the vehicle's PX4 `[cal]` texts (as QGroundControl's screens are), and the
//! PREFLIGHT_CALIBRATION parameters each key sends.

use std::collections::VecDeque;

/// The calibrations in bring-up order (PX4's), with the key that starts each.
pub const CALS: [(&str, char, &str); 6] = [
    ("gyro", '1', "Gyro (keep it still)"),
    ("accel", '2', "Accelerometer (six sides, as prompted)"),
    ("level", '3', "Level (on a level surface)"),
    ("mag", '4', "Magnetometer (turn it about every axis)"),
    ("rc", '5', "RC ranges (sweep the sticks, then centre)"),
    ("esc", '6', "ESC range (props off, battery unplugged)"),
];

/// `[cal]` texts kept for the screen.
const KEEP: usize = 8;

#[derive(Clone, Debug, Default, PartialEq)]
pub struct Row {
    pub progress: u8,
    /// "", "running", "done", "failed: …", "cancelled".
    pub status: String,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct SetupPane {
    pub rows: [Row; 6],
    /// The calibration the vehicle said it started, by index into [`CALS`].
    pub running: Option<usize>,
    pub messages: VecDeque<String>,
}

/// PREFLIGHT_CALIBRATION's parameters for a calibration (MAVLink's encoding, as PX4 reads
/// it): gyro p1, mag p2, rc p4, accel p5 = 1, level p5 = 2, esc p7; all zeros cancels.
pub fn command_params(name: &str) -> [f32; 7] {
    let mut p = [0.0; 7];
    match name {
        "gyro" => p[0] = 1.0,
        "mag" => p[1] = 1.0,
        "rc" => p[3] = 1.0,
        "accel" => p[4] = 1.0,
        "level" => p[4] = 2.0,
        "esc" => p[6] = 1.0,
        _ => {}
    }
    p
}

fn index_of(name: &str) -> Option<usize> {
    CALS.iter().position(|(n, _, _)| *n == name)
}

impl SetupPane {
    /// One STATUSTEXT; `[cal]` texts move the rows, others are ignored.
    pub fn take(&mut self, text: &str) {
        let Some(rest) = text.trim_end_matches('\0').strip_prefix("[cal] ") else {
            return;
        };
        self.messages.push_back(text.to_string());
        while self.messages.len() > KEEP {
            self.messages.pop_front();
        }
        if let Some(r) = rest.strip_prefix("calibration started: ") {
            let name = r.split_once(' ').map_or(r, |(_, n)| n);
            self.running = index_of(name);
            if let Some(i) = self.running {
                self.rows[i] = Row {
                    progress: 0,
                    status: "running".into(),
                };
            }
            return;
        }
        let Some(i) = self.running else { return };
        if let Some(n) = rest
            .strip_prefix("progress <")
            .and_then(|r| r.strip_suffix('>'))
            .and_then(|n| n.parse::<u8>().ok())
        {
            self.rows[i].progress = n.min(100).max(self.rows[i].progress);
        } else if rest.starts_with("calibration done") {
            self.rows[i] = Row {
                progress: 100,
                status: "done".into(),
            };
            self.running = None;
        } else if let Some(why) = rest.strip_prefix("calibration failed: ") {
            self.rows[i].status = format!("failed: {why}");
            self.running = None;
        } else if rest == "calibration cancelled" {
            self.rows[i].status = "cancelled".into();
            self.running = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cal_texts_move_the_rows_and_other_texts_do_not() {
        let mut s = SetupPane::default();
        s.take("Takeoff detected");
        assert!(s.messages.is_empty());
        s.take("[cal] calibration started: 2 mag");
        assert_eq!(s.running, Some(3));
        assert_eq!(s.rows[3].status, "running");
        s.take("[cal] progress <40>");
        s.take("[cal] progress <30>");
        assert_eq!(s.rows[3].progress, 40, "progress never goes back");
        s.take("[cal] calibration failed: mag poor coverage 28% (need 85%), rotate more");
        assert_eq!(
            s.rows[3].status,
            "failed: mag poor coverage 28% (need 85%), rotate more"
        );
        assert_eq!(s.running, None);
        s.take("[cal] calibration started: 2 esc");
        s.take("[cal] calibration done: esc");
        assert_eq!(
            s.rows[5],
            Row {
                progress: 100,
                status: "done".into()
            }
        );
        s.take("[cal] calibration started: 2 rc");
        s.take("[cal] calibration cancelled");
        assert_eq!(s.rows[4].status, "cancelled");
        for _ in 0..10 {
            s.take("[cal] progress <1>");
        }
        assert_eq!(s.messages.len(), KEEP);
    }

    #[test]
    fn each_key_sends_mavlinks_encoding() {
        assert_eq!(command_params("gyro")[0], 1.0);
        assert_eq!(command_params("mag")[1], 1.0);
        assert_eq!(command_params("rc")[3], 1.0);
        assert_eq!(command_params("accel")[4], 1.0);
        assert_eq!(command_params("level")[4], 2.0);
        assert_eq!(command_params("esc")[6], 1.0);
        assert_eq!(command_params("cancel"), [0.0; 7]);
        for (name, _, _) in CALS {
            assert_eq!(
                command_params(name).iter().filter(|v| **v != 0.0).count(),
                1,
                "{name}"
            );
        }
    }
}
