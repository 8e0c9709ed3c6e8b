//! Pulse widths from timestamped GPIO edges, as the report's Algorithm 3 measures them
//! with pigpio callbacks: on a rising edge remember the time, on the falling edge the
//! width is the difference. Pure: edges in as (level, timestamp µs), widths out.
//!
//! On the Pi the timestamps come from the kernel's GPIO character device, taken in the
//! interrupt handler (rppal `Event::timestamp`, CLOCK_MONOTONIC), so the width does not
//! depend on when the callback thread runs.
//!
//! Robustness the report's three lines lack:
//! - a spike shorter than the glitch window (a high spike, or a low drop inside a pulse)
//!   is dropped or merged, so it neither produces a short pulse nor cuts a real one;
//! - widths outside the plausible range are rejected and counted;
//! - a missed edge (two rising edges in a row) restarts the measurement;
//! - a channel with no plausible pulse for the loss timeout reads as lost.

use super::{RangeSource, RcSource};
use crate::types::RcInput;
use std::sync::{Arc, Mutex};

/// Plausible receiver pulse widths, µs.
pub const RC_MIN_US: u32 = 800;
pub const RC_MAX_US: u32 = 2200;
/// Spikes shorter than this are noise on a receiver line, µs.
pub const RC_GLITCH_US: u64 = 20;
/// LIDAR-Lite PWM output: 10 µs per cm.
pub const LIDAR_US_PER_M: f64 = 1000.0;
/// Plausible LIDAR-Lite pulses, µs: 2 cm to 45 m (its range is 40 m).
pub const LIDAR_MIN_US: u32 = 20;
pub const LIDAR_MAX_US: u32 = 45_000;
pub const LIDAR_GLITCH_US: u64 = 5;
/// Largest stick angle, rad: the report maps roll and pitch sticks to ±10°.
pub const STICK_MAX_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// One PWM line.
#[derive(Clone, Debug, PartialEq)]
pub struct PulseDecoder {
    min_us: u32,
    max_us: u32,
    glitch_us: u64,
    rise_us: Option<u64>,
    /// A finished pulse (rise, fall) waiting out the glitch window before it counts.
    pending: Option<(u64, u64)>,
    width_us: Option<u32>,
    /// Falling-edge time of the last plausible pulse, µs.
    last_valid_us: Option<u64>,
    fresh: bool,
    rejected: u32,
    glitches: u32,
}

impl PulseDecoder {
    /// Accepts widths in [min_us, max_us]; spikes under `glitch_us` are noise.
    pub fn new(min_us: u32, max_us: u32, glitch_us: u64) -> Self {
        PulseDecoder {
            min_us,
            max_us,
            glitch_us,
            rise_us: None,
            pending: None,
            width_us: None,
            last_valid_us: None,
            fresh: false,
            rejected: 0,
            glitches: 0,
        }
    }

    /// A receiver channel: 800–2200 µs.
    pub fn rc() -> Self {
        Self::new(RC_MIN_US, RC_MAX_US, RC_GLITCH_US)
    }

    /// A LIDAR-Lite PWM output.
    pub fn lidar() -> Self {
        Self::new(LIDAR_MIN_US, LIDAR_MAX_US, LIDAR_GLITCH_US)
    }

    /// One edge: `high` is the level after it, `t_us` its timestamp.
    pub fn edge(&mut self, high: bool, t_us: u64) {
        if high {
            if let Some((rise, fall)) = self.pending.take() {
                if t_us.saturating_sub(fall) < self.glitch_us {
                    // A drop inside a pulse: keep measuring from the original rise.
                    self.glitches += 1;
                    self.rise_us = Some(rise);
                    return;
                }
                self.finish(rise, fall);
            }
            // A second rise without a fall means an edge was missed: restart from here.
            self.rise_us = Some(t_us);
        } else {
            match self.rise_us.take() {
                Some(rise) if t_us.saturating_sub(rise) < self.glitch_us => self.glitches += 1,
                Some(rise) => self.pending = Some((rise, t_us)),
                // A fall with no rise: the first edge seen, or a missed rise.
                None => {}
            }
        }
    }

    /// Edges were lost (the kernel's sequence number jumped): forget the half-measured pulse.
    pub fn resync(&mut self) {
        self.rise_us = None;
        self.pending = None;
    }

    /// Counts a finished pulse once its low gap has outlasted the glitch window.
    pub fn poll(&mut self, now_us: u64) {
        if let Some((rise, fall)) = self.pending {
            if now_us.saturating_sub(fall) >= self.glitch_us {
                self.pending = None;
                self.finish(rise, fall);
            }
        }
    }

    fn finish(&mut self, rise: u64, fall: u64) {
        let width = fall.saturating_sub(rise);
        if (u64::from(self.min_us)..=u64::from(self.max_us)).contains(&width) {
            self.width_us = Some(width as u32);
            self.last_valid_us = Some(fall);
            self.fresh = true;
        } else {
            self.rejected += 1;
        }
    }

    /// A plausible width not taken before, µs.
    pub fn take(&mut self, now_us: u64) -> Option<u32> {
        self.poll(now_us);
        std::mem::take(&mut self.fresh)
            .then_some(self.width_us)
            .flatten()
    }

    /// The last plausible width, µs.
    pub fn latest(&self) -> Option<u32> {
        self.width_us
    }

    /// No plausible pulse for longer than `timeout_us` (or never).
    pub fn lost(&self, now_us: u64, timeout_us: u64) -> bool {
        self.last_valid_us
            .is_none_or(|t| now_us.saturating_sub(t) > timeout_us)
    }

    /// Pulses refused as implausible.
    pub fn rejected(&self) -> u32 {
        self.rejected
    }

    /// Spikes dropped or merged.
    pub fn glitches(&self) -> u32 {
        self.glitches
    }
}

/// Collects the five channels into frames: a frame is complete when every channel has a
/// new plausible pulse, so one dead channel stops the frames as a dead receiver does.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RcFrame {
    widths_us: [u16; 5],
    updated: u8,
}

impl RcFrame {
    pub fn offer(&mut self, channel: usize, width_us: u32) {
        self.widths_us[channel] = width_us as u16;
        self.updated |= 1 << channel;
    }

    pub fn complete(&mut self) -> Option<RcInput> {
        (self.updated == 0x1f).then(|| {
            self.updated = 0;
            RcInput::five(self.widths_us)
        })
    }
}

/// The receiver: one pulse decoder per wire (roll, pitch, yaw, throttle, arm/kill).
#[derive(Clone, Debug, PartialEq)]
pub struct RcDecoder {
    pub channels: [PulseDecoder; 5],
    frame: RcFrame,
    loss_us: u64,
}

impl RcDecoder {
    /// `loss_s` is RC_LOSS_T.
    pub fn new(loss_s: f64) -> Self {
        RcDecoder {
            channels: std::array::from_fn(|_| PulseDecoder::rc()),
            frame: RcFrame::default(),
            loss_us: (loss_s * 1e6) as u64,
        }
    }

    pub fn edge(&mut self, channel: usize, high: bool, t_us: u64) {
        self.channels[channel].edge(high, t_us);
    }
}

impl RcSource for RcDecoder {
    fn sample(&mut self, now_us: u64) -> Option<RcInput> {
        for (i, ch) in self.channels.iter_mut().enumerate() {
            if let Some(w) = ch.take(now_us) {
                self.frame.offer(i, w);
            }
        }
        self.frame.complete()
    }

    fn lost_mask(&self, now_us: u64) -> u8 {
        self.channels.iter().enumerate().fold(0, |m, (i, c)| {
            m | (u8::from(c.lost(now_us, self.loss_us)) << i)
        })
    }
}

/// A decoder fed from an interrupt thread and read by the control loop. The loop only
/// ever `try_lock`s, so a callback thread holding the lock never delays a tick (it has no
/// real-time priority, and std's mutex has no priority inheritance).
pub type SharedPulse = Arc<Mutex<PulseDecoder>>;

/// Feeds one edge into a shared decoder from an interrupt callback.
pub fn feed(pulse: &SharedPulse, high: bool, t_us: u64, edges_lost: bool) {
    let mut d = pulse.lock().unwrap_or_else(|p| p.into_inner());
    if edges_lost {
        d.resync();
    }
    d.edge(high, t_us);
}

/// The receiver with each channel fed by its own interrupt thread.
pub struct SharedRc {
    channels: [SharedPulse; 5],
    frame: RcFrame,
    loss_us: u64,
    lost: u8,
}

impl SharedRc {
    pub fn new(loss_s: f64) -> Self {
        SharedRc {
            channels: std::array::from_fn(|_| Arc::new(Mutex::new(PulseDecoder::rc()))),
            frame: RcFrame::default(),
            loss_us: (loss_s * 1e6) as u64,
            lost: 0x1f,
        }
    }

    /// The decoder of channel 0..5, to hand to its interrupt callback.
    pub fn channel(&self, i: usize) -> SharedPulse {
        self.channels[i].clone()
    }
}

impl RcSource for SharedRc {
    fn sample(&mut self, now_us: u64) -> Option<RcInput> {
        for (i, ch) in self.channels.iter().enumerate() {
            // A busy lock is an edge being written; this channel is read next tick.
            if let Ok(mut d) = ch.try_lock() {
                if let Some(w) = d.take(now_us) {
                    self.frame.offer(i, w);
                }
                let bit = 1 << i;
                self.lost = if d.lost(now_us, self.loss_us) {
                    self.lost | bit
                } else {
                    self.lost & !bit
                };
            }
        }
        self.frame.complete()
    }

    fn lost_mask(&self, _now_us: u64) -> u8 {
        self.lost
    }
}

/// A LIDAR-Lite in PWM mode (10 µs/cm), fed by an interrupt thread.
pub struct SharedLidar {
    pulse: SharedPulse,
    loss_us: u64,
    lost: bool,
    /// The reading on the ground, m (SENS_LIDAR_OFF), taken off every range.
    offset_m: f64,
}

impl SharedLidar {
    /// `loss_s` is LIDAR_LOSS_T.
    pub fn new(loss_s: f64) -> Self {
        SharedLidar {
            pulse: Arc::new(Mutex::new(PulseDecoder::lidar())),
            loss_us: (loss_s * 1e6) as u64,
            lost: true,
            offset_m: 0.0,
        }
    }

    /// Ranges less the reading on the ground, `offset_m` (SENS_LIDAR_OFF).
    pub fn with_offset(mut self, offset_m: f64) -> Self {
        self.offset_m = offset_m;
        self
    }

    pub fn pulse(&self) -> SharedPulse {
        self.pulse.clone()
    }
}

/// The range a LIDAR-Lite pulse stands for, m.
pub fn lidar_range_m(width_us: u32) -> f64 {
    f64::from(width_us) / LIDAR_US_PER_M
}

impl RangeSource for SharedLidar {
    fn range_m(&mut self, now_us: u64) -> Option<f64> {
        let mut d = self.pulse.try_lock().ok()?;
        let width = d.take(now_us);
        self.lost = d.lost(now_us, self.loss_us);
        width.map(|w| lidar_range_m(w) - self.offset_m)
    }

    fn lost(&self, _now_us: u64) -> bool {
        self.lost
    }
}

/// A roll or pitch stick as an angle, rad: 1000..2000 µs ↦ −10°..+10°, 1500 µs = 0
/// (report 6.1.3). Outside 1000..2000 it saturates.
pub fn stick_angle_rad(pw_us: u16) -> f64 {
    ((f64::from(pw_us) - 1500.0) / 500.0).clamp(-1.0, 1.0) * STICK_MAX_RAD
}

/// The throttle stick as a fraction, 1000..2000 µs ↦ 0..1.
pub fn throttle_fraction(pw_us: u16) -> f64 {
    ((f64::from(pw_us) - 1000.0) / 1000.0).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Edges of a pulse of `width` starting at `t`.
    fn pulse(d: &mut PulseDecoder, t: u64, width: u64) {
        d.edge(true, t);
        d.edge(false, t + width);
    }

    #[test]
    fn algorithm_3_width_is_fall_minus_rise() {
        let mut d = PulseDecoder::rc();
        pulse(&mut d, 10_000, 1_500);
        // Not counted until the glitch window after the fall has passed.
        assert_eq!(d.take(11_505), None);
        assert_eq!(d.take(11_520), Some(1_500));
        assert_eq!(d.take(11_600), None, "taken once");
        pulse(&mut d, 30_000, 1_234);
        // The next rise also closes the window.
        d.edge(true, 50_000);
        assert_eq!(d.take(50_000), Some(1_234));
    }

    #[test]
    fn glitches_are_dropped_or_merged() {
        let mut d = PulseDecoder::rc();
        // A 3 µs high spike in the low time: no pulse.
        pulse(&mut d, 1_000, 3);
        assert_eq!(d.take(5_000), None);
        // A 1500 µs pulse with a 4 µs drop at 600 µs: one 1500 µs pulse, not 600.
        d.edge(true, 10_000);
        d.edge(false, 10_600);
        d.edge(true, 10_604);
        d.edge(false, 11_500);
        assert_eq!(d.take(12_000), Some(1_500));
        assert_eq!(d.glitches(), 2);
        assert_eq!(d.rejected(), 0);
    }

    #[test]
    fn implausible_widths_and_missed_edges() {
        let mut d = PulseDecoder::rc();
        pulse(&mut d, 0, 700);
        pulse(&mut d, 20_000, 2_300);
        assert_eq!(d.take(40_000), None);
        assert_eq!(d.rejected(), 2);
        // A missed fall: rise, rise, fall measures from the second rise.
        d.edge(true, 50_000);
        d.edge(true, 60_000);
        d.edge(false, 61_400);
        assert_eq!(d.take(62_000), Some(1_400));
        // A fall with no rise is ignored.
        d.edge(false, 70_000);
        assert_eq!(d.take(71_000), None);
        // Lost edges reported by the kernel forget the half pulse.
        d.edge(true, 80_000);
        d.resync();
        d.edge(false, 81_500);
        assert_eq!(d.take(82_000), None);
    }

    #[test]
    fn a_silent_channel_is_lost_after_the_timeout() {
        let mut d = PulseDecoder::rc();
        assert!(d.lost(0, 500_000), "never seen");
        pulse(&mut d, 0, 1_500);
        d.poll(2_000);
        assert!(!d.lost(501_500, 500_000));
        assert!(d.lost(501_501, 500_000));
        // Implausible pulses do not keep it alive.
        pulse(&mut d, 600_000, 5_000);
        d.poll(700_000);
        assert!(d.lost(700_000, 500_000));
    }

    #[test]
    fn rc_frames_need_every_channel() {
        let mut rc = RcDecoder::new(0.5);
        let widths = [1500u64, 1600, 1400, 1000, 1900];
        for (ch, w) in widths.iter().enumerate().take(4) {
            rc.edge(ch, true, 1_000);
            rc.edge(ch, false, 1_000 + w);
        }
        assert_eq!(rc.sample(5_000), None, "switch channel missing");
        rc.edge(4, true, 6_000);
        rc.edge(4, false, 7_900);
        let frame = rc.sample(8_000).unwrap();
        assert_eq!(frame, RcInput::five([1500, 1600, 1400, 1000, 1900]));
        assert!(frame.switch_armed());
        assert_eq!(rc.sample(9_000), None, "nothing new");
        assert_eq!(rc.lost_mask(9_000), 0);
        // Channel 2 goes quiet; the others go on: no more frames, channel 2 lost.
        let mut t = 20_000;
        while t < 700_000 {
            for ch in [0, 1, 3, 4] {
                rc.edge(ch, true, t);
                rc.edge(ch, false, t + 1_500);
            }
            t += 20_000;
            assert_eq!(rc.sample(t), None);
        }
        assert_eq!(rc.lost_mask(t), 1 << 2);
    }

    #[test]
    fn shared_decoders_feed_from_other_threads() {
        let mut rc = SharedRc::new(0.5);
        let handles: Vec<_> = (0..5)
            .map(|i| {
                let ch = rc.channel(i);
                std::thread::spawn(move || {
                    feed(&ch, true, 1_000, false);
                    feed(&ch, false, 2_000 + 100 * i as u64, false);
                })
            })
            .collect();
        handles.into_iter().for_each(|h| h.join().unwrap());
        assert_eq!(
            rc.sample(3_000).unwrap(),
            RcInput::five([1000, 1100, 1200, 1300, 1400])
        );
        assert_eq!(rc.lost_mask(3_000), 0);

        let mut lidar = SharedLidar::new(0.1);
        feed(&lidar.pulse(), true, 0, false);
        feed(&lidar.pulse(), false, 1_234, false);
        assert_eq!(lidar.range_m(2_000), Some(1.234));
        assert!(!lidar.lost(2_000));
        assert_eq!(lidar.range_m(200_000), None);
        assert!(lidar.lost(200_000));

        // Mounted 5 cm up: a 5 cm pulse is the ground, height 0.
        let mut lidar = SharedLidar::new(0.1).with_offset(0.05);
        feed(&lidar.pulse(), true, 0, false);
        feed(&lidar.pulse(), false, 450, false);
        assert!((lidar.range_m(1_000).unwrap() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn sticks_map_to_ten_degrees() {
        assert_eq!(stick_angle_rad(1500), 0.0);
        assert!((stick_angle_rad(2000) - 10f64.to_radians()).abs() < 1e-12);
        assert!((stick_angle_rad(1000) + 10f64.to_radians()).abs() < 1e-12);
        assert!((stick_angle_rad(2100) - 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(throttle_fraction(1500), 0.5);
        assert!(!RcInput::five([1500, 1500, 1500, 1000, 1400]).switch_armed());
        assert!(RcInput::five([1500, 1500, 1500, 1000, 1401]).switch_armed());
    }
}
