//! PWM lines as edge timestamps, for the same pulse decoders the Pi's GPIO interrupts
//! feed: a pulse starts when asked and the line is free, and its falling edge lies in the
//! future until its width has passed, as on a wire.

/// One PWM output (a receiver channel, the LIDAR-Lite's mode pin).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PwmLine {
    /// The line is low again, and may start a pulse, from this time on, µs.
    free_from_us: u64,
    /// Least low time between two pulses, µs.
    gap_us: u64,
}

impl PwmLine {
    pub fn new(gap_us: u64) -> Self {
        PwmLine {
            free_from_us: 0,
            gap_us,
        }
    }

    /// The (rise, fall) edges of a pulse `width_us` wide starting at `now_us`, or `None`
    /// while the previous pulse and its gap are still on the line.
    pub fn pulse(&mut self, now_us: u64, width_us: f64) -> Option<(u64, u64)> {
        if now_us < self.free_from_us || !(width_us.is_finite() && width_us > 0.0) {
            return None;
        }
        let fall = now_us + width_us.round() as u64;
        self.free_from_us = fall + self.gap_us;
        Some((now_us, fall))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pulse_waits_for_the_line() {
        let mut l = PwmLine::new(100);
        assert_eq!(l.pulse(1000, 1500.4), Some((1000, 2500)));
        assert_eq!(l.pulse(2000, 1500.0), None, "still high");
        assert_eq!(l.pulse(2599, 1500.0), None, "inside the gap");
        assert_eq!(l.pulse(2600, 1000.0), Some((2600, 3600)));
        assert_eq!(l.pulse(9000, f64::NAN), None);
    }
}
