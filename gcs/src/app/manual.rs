//! The manual-flight pad of the TUI (`j`): keys move virtual sticks that are sent as
//! MANUAL_CONTROL at 20 Hz. Terminals report key presses and their autorepeat, never a
//! release, so a stick springs back to centre `HOLD_US` after the last press of its key:
//! longer than the usual 500 ms autorepeat delay, so a held key never flickers to centre.
//!
//! Layout: ↑/↓ pitch forward/back, ←/→ roll left/right, w/s throttle up/down (climb and
//! descend in Altitude and Position; the centre holds), z/c yaw left/right, each at half
//! deflection; 1/2/3 switch to Stabilized, Altitude, Position; Esc or `j` leaves (the sticks
//! stop, and the vehicle's MAN_LOSS_T failsafe follows if it flies a manual mode on them).

use crate::services::Target;
use crossterm::event::KeyCode;
use mavlink::dialects::common::{MavMessage, MANUAL_CONTROL_DATA};

/// A stick returns to centre this long after its key's last press, µs.
pub const HOLD_US: u64 = 600_000;
/// MANUAL_CONTROL period, µs (20 Hz).
pub const SEND_INTERVAL_US: u64 = 50_000;
/// Deflection of a pressed key, of full stick.
pub const DEFLECTION: f64 = 0.5;

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Axis {
    value: f64,
    until_us: u64,
}

impl Axis {
    fn press(&mut self, value: f64, now_us: u64) {
        self.value = value;
        self.until_us = now_us + HOLD_US;
    }

    fn at(&self, now_us: u64) -> f64 {
        if now_us < self.until_us {
            self.value
        } else {
            0.0
        }
    }
}

/// Stick positions, −1..1 each (throttle 0 is the centre that holds height).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PadSticks {
    pub roll: f64,
    pub pitch: f64,
    pub throttle: f64,
    pub yaw: f64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pad {
    roll: Axis,
    pitch: Axis,
    throttle: Axis,
    yaw: Axis,
    next_send_us: u64,
}

impl Pad {
    /// A stick key; false for keys the pad does not use.
    pub fn key(&mut self, code: KeyCode, now_us: u64) -> bool {
        let d = DEFLECTION;
        match code {
            KeyCode::Up => self.pitch.press(d, now_us),
            KeyCode::Down => self.pitch.press(-d, now_us),
            KeyCode::Right => self.roll.press(d, now_us),
            KeyCode::Left => self.roll.press(-d, now_us),
            KeyCode::Char('w') => self.throttle.press(d, now_us),
            KeyCode::Char('s') => self.throttle.press(-d, now_us),
            KeyCode::Char('c') => self.yaw.press(d, now_us),
            KeyCode::Char('z') => self.yaw.press(-d, now_us),
            _ => return false,
        }
        true
    }

    pub fn sticks(&self, now_us: u64) -> PadSticks {
        PadSticks {
            roll: self.roll.at(now_us),
            pitch: self.pitch.at(now_us),
            throttle: self.throttle.at(now_us),
            yaw: self.yaw.at(now_us),
        }
    }

    /// The MANUAL_CONTROL due now (at most one per SEND_INTERVAL_US), PX4's axes: x pitch,
    /// y roll, r yaw ±1000, z throttle 0..1000 with 500 centred.
    pub fn poll(&mut self, now_us: u64, target: Target) -> Option<MavMessage> {
        if now_us < self.next_send_us {
            return None;
        }
        self.next_send_us = now_us + SEND_INTERVAL_US;
        let s = self.sticks(now_us);
        let axis = |v: f64| (v.clamp(-1.0, 1.0) * 1000.0).round() as i16;
        Some(MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            target: target.system,
            x: axis(s.pitch),
            y: axis(s.roll),
            z: (500.0 + 500.0 * s.throttle.clamp(-1.0, 1.0)).round() as i16,
            r: axis(s.yaw),
            ..MANUAL_CONTROL_DATA::DEFAULT
        }))
    }
}

/// A stick as a text bar: `[-----|--#--]` with the knob at `v` (−1..1).
pub fn bar(v: f64, width: usize) -> String {
    let w = width.max(3) | 1;
    let knob = (((v.clamp(-1.0, 1.0) + 1.0) / 2.0) * (w - 1) as f64).round() as usize;
    (0..w)
        .map(|i| {
            if i == knob {
                '#'
            } else if i == w / 2 {
                '|'
            } else {
                '-'
            }
        })
        .collect::<String>()
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Target = Target {
        system: 1,
        component: 1,
    };

    fn mc(m: Option<MavMessage>) -> MANUAL_CONTROL_DATA {
        match m {
            Some(MavMessage::MANUAL_CONTROL(d)) => d,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn keys_deflect_and_a_released_key_centres_after_the_hold() {
        let mut p = Pad::default();
        assert!(p.key(KeyCode::Up, 1_000_000));
        assert!(p.key(KeyCode::Char('w'), 1_000_000));
        assert!(!p.key(KeyCode::Char('x'), 1_000_000));
        let s = p.sticks(1_100_000);
        assert_eq!((s.pitch, s.throttle, s.roll), (0.5, 0.5, 0.0));
        // Autorepeat keeps it: a press every 30 ms after a 500 ms delay.
        p.key(KeyCode::Up, 1_500_000);
        assert_eq!(p.sticks(2_050_000).pitch, 0.5);
        assert_eq!(p.sticks(2_050_000).throttle, 0.0, "w released at 1.0 s");
        // No press for HOLD_US: centred.
        assert_eq!(p.sticks(1_500_000 + HOLD_US).pitch, 0.0);
        // The opposite key takes over at once.
        p.key(KeyCode::Left, 3_000_000);
        p.key(KeyCode::Right, 3_010_000);
        assert_eq!(p.sticks(3_020_000).roll, 0.5);
    }

    #[test]
    fn manual_control_goes_at_20_hz_with_px4_axes() {
        let mut p = Pad::default();
        p.key(KeyCode::Up, 0);
        p.key(KeyCode::Char('z'), 0);
        p.key(KeyCode::Char('s'), 0);
        let m = mc(p.poll(10_000, T));
        assert_eq!((m.x, m.y, m.z, m.r, m.target), (500, 0, 250, -500, 1));
        assert!(p.poll(40_000, T).is_none(), "not before 50 ms");
        let m = mc(p.poll(60_000, T));
        assert_eq!(m.x, 500);
        // Over one simulated second of 20 Hz frames: 20 messages.
        let mut p = Pad::default();
        let sent = (0..1000u64)
            .filter(|ms| p.poll(ms * 1000, T).is_some())
            .count();
        assert_eq!(sent, 20);
        // Centred sticks: x = y = r = 0, z = 500 (hold).
        let m = mc(Pad::default().poll(0, T));
        assert_eq!((m.x, m.y, m.z, m.r), (0, 0, 500, 0));
    }

    #[test]
    fn bars_show_the_knob() {
        assert_eq!(bar(0.0, 11), "-----#-----");
        assert_eq!(bar(1.0, 11), "-----|----#");
        assert_eq!(bar(-0.6, 11), "--#--|-----");
    }
}
