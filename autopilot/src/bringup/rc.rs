//! RC set-up, pure: each channel's calibration (RCn_MIN / RCn_TRIM / RCn_MAX / RCn_REV),
//! the function mapping (RC_MAP_ROLL / PITCH / YAW / THROTTLE / ARM_SW), the pre-arm
//! plausibility check, and the range calibration run by PREFLIGHT_CALIBRATION param4.
//!
//! The receiver's raw frame is normalised once, where the flight core takes it in, into the
//! layout the rest of the stack reads ([`RcInput::ROLL`] .. [`RcInput::SWITCH`], then
//! channels 6..8 in place), on the nominal 1000–2000 µs scale with the sticks centred at
//! 1500 µs. With the default parameters the normalisation is the identity on 1000–2000 µs.

use crate::types::RcInput;
use params::{Param, ParamSet};

/// Channels with a calibration.
pub const CHANNELS: usize = RcInput::COUNT;
/// Pulses a plausible calibration stays within, µs.
pub const PLAUSIBLE_US: (f64, f64) = (800.0, 2200.0);
/// Narrowest plausible travel of a mapped channel, µs.
pub const MIN_RANGE_US: f64 = 300.0;

/// One channel's calibration, µs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelCal {
    pub min_us: f64,
    pub trim_us: f64,
    pub max_us: f64,
    pub reversed: bool,
}

impl ChannelCal {
    pub const DEFAULT: ChannelCal = ChannelCal {
        min_us: 1000.0,
        trim_us: 1500.0,
        max_us: 2000.0,
        reversed: false,
    };

    /// −1..1 about the trim (a stick): each side scaled by its own half of the travel.
    pub fn centred(&self, pulse_us: f64) -> f64 {
        let d = pulse_us - self.trim_us;
        let n = if d >= 0.0 {
            d / (self.max_us - self.trim_us).max(1.0)
        } else {
            d / (self.trim_us - self.min_us).max(1.0)
        };
        let n = n.clamp(-1.0, 1.0);
        if self.reversed {
            -n
        } else {
            n
        }
    }

    /// 0..1 over min..max (the throttle, switches).
    pub fn linear(&self, pulse_us: f64) -> f64 {
        let n = ((pulse_us - self.min_us) / (self.max_us - self.min_us).max(1.0)).clamp(0.0, 1.0);
        if self.reversed {
            1.0 - n
        } else {
            n
        }
    }

    /// What is implausible about it, if anything.
    pub fn problem(&self) -> Option<Problem> {
        let (lo, hi) = PLAUSIBLE_US;
        let vals = [self.min_us, self.trim_us, self.max_us];
        if vals.iter().any(|v| !(lo..=hi).contains(v)) {
            Some(Problem::OutsidePlausible)
        } else if self.min_us >= self.max_us {
            Some(Problem::MinNotBelowMax)
        } else if self.trim_us < self.min_us || self.trim_us > self.max_us {
            Some(Problem::TrimOutside)
        } else if self.max_us - self.min_us < MIN_RANGE_US {
            Some(Problem::RangeNarrow)
        } else {
            None
        }
    }
}

/// A pre-arm problem of one channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Problem {
    MinNotBelowMax = 0,
    TrimOutside = 1,
    RangeNarrow = 2,
    OutsidePlausible = 3,
    /// Two functions (roll, pitch, yaw, throttle, arm switch, mode switch) on one channel.
    MappedTwice = 4,
}

macro_rules! problem_texts {
    ($($n:literal),*) => {
        [$([
            concat!("RC", $n, " calibration implausible: RC", $n, "_MIN not below RC", $n, "_MAX"),
            concat!("RC", $n, " calibration implausible: RC", $n, "_TRIM outside MIN..MAX"),
            concat!("RC", $n, " calibration implausible: range under 300 us"),
            concat!("RC", $n, " calibration implausible: outside 800-2200 us"),
            concat!("RC", $n, " mapped to two functions"),
        ]),*]
    };
}

/// The pre-arm texts, by channel and problem (static: pre-arm reasons are `&'static str`).
static PROBLEM_TEXTS: [[&str; 5]; CHANNELS] = problem_texts!(1, 2, 3, 4, 5, 6, 7, 8);

/// The pre-arm text naming channel `ch` (1-based) and its problem.
pub fn problem_text(ch: usize, p: Problem) -> &'static str {
    PROBLEM_TEXTS[ch.clamp(1, CHANNELS) - 1][p as usize]
}

/// The parameters of channel `ch` (1-based): MIN, TRIM, MAX, REV.
pub fn channel_params(ch: usize) -> [Param; 4] {
    const P: [[Param; 4]; CHANNELS] = [
        [
            Param::RC1_MIN,
            Param::RC1_TRIM,
            Param::RC1_MAX,
            Param::RC1_REV,
        ],
        [
            Param::RC2_MIN,
            Param::RC2_TRIM,
            Param::RC2_MAX,
            Param::RC2_REV,
        ],
        [
            Param::RC3_MIN,
            Param::RC3_TRIM,
            Param::RC3_MAX,
            Param::RC3_REV,
        ],
        [
            Param::RC4_MIN,
            Param::RC4_TRIM,
            Param::RC4_MAX,
            Param::RC4_REV,
        ],
        [
            Param::RC5_MIN,
            Param::RC5_TRIM,
            Param::RC5_MAX,
            Param::RC5_REV,
        ],
        [
            Param::RC6_MIN,
            Param::RC6_TRIM,
            Param::RC6_MAX,
            Param::RC6_REV,
        ],
        [
            Param::RC7_MIN,
            Param::RC7_TRIM,
            Param::RC7_MAX,
            Param::RC7_REV,
        ],
        [
            Param::RC8_MIN,
            Param::RC8_TRIM,
            Param::RC8_MAX,
            Param::RC8_REV,
        ],
    ];
    P[ch.clamp(1, CHANNELS) - 1]
}

/// The receiver's calibration and mapping, resolved from the parameters once per change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RcConfig {
    pub channels: [ChannelCal; CHANNELS],
    /// Raw channel (1-based) of roll, pitch, yaw, throttle and the arm switch, in
    /// [`RcInput`]'s order.
    pub map: [usize; 5],
    /// Mode switch channel (RC_MAP_FLTMODE), 1-based; 0 none.
    pub fltmode: usize,
}

impl Default for RcConfig {
    fn default() -> Self {
        RcConfig {
            channels: [ChannelCal::DEFAULT; CHANNELS],
            map: [1, 2, 3, 4, 5],
            fltmode: 0,
        }
    }
}

impl RcConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        let channels = std::array::from_fn(|i| {
            let [min, trim, max, rev] = channel_params(i + 1);
            ChannelCal {
                min_us: p.get(min),
                trim_us: p.get(trim),
                max_us: p.get(max),
                reversed: p.get(rev) < 0.0,
            }
        });
        let ch = |q: Param| (p.get(q) as usize).clamp(1, CHANNELS);
        RcConfig {
            channels,
            map: [
                ch(Param::RC_MAP_ROLL),
                ch(Param::RC_MAP_PITCH),
                ch(Param::RC_MAP_YAW),
                ch(Param::RC_MAP_THROTTLE),
                ch(Param::RC_MAP_ARM_SW),
            ],
            fltmode: p.get(Param::RC_MAP_FLTMODE) as usize,
        }
    }

    /// The frame in the stack's layout and scale. A channel without a plausible pulse
    /// (0, or outside 800–2200 µs) passes through as it came, so loss checks still see it.
    pub fn normalise(&self, raw: &RcInput) -> RcInput {
        let mut out = *raw;
        let scaled = |ch: usize, stick: bool| -> u16 {
            let w = raw.channels_us[ch - 1];
            if !(PLAUSIBLE_US.0..=PLAUSIBLE_US.1).contains(&f64::from(w)) {
                return w;
            }
            let cal = &self.channels[ch - 1];
            let v = if stick {
                1500.0 + 500.0 * cal.centred(f64::from(w))
            } else {
                1000.0 + 1000.0 * cal.linear(f64::from(w))
            };
            v.round() as u16
        };
        // Channels 6..8 keep their place (RC_MAP_FLTMODE counts raw channels).
        for ch in RcInput::SWITCH + 2..=CHANNELS {
            out.channels_us[ch - 1] = scaled(ch, false);
        }
        for (slot, &ch) in self.map.iter().enumerate() {
            out.channels_us[slot] = scaled(ch, slot < RcInput::THROTTLE);
        }
        out
    }

    /// Channels in use: the five functions, and the mode switch when it is one.
    fn used(&self) -> impl Iterator<Item = usize> + '_ {
        self.map
            .iter()
            .copied()
            .chain((self.fltmode > RcInput::SWITCH + 1).then_some(self.fltmode))
            .filter(|c| (1..=CHANNELS).contains(c))
    }

    /// Pre-arm: the first implausible used channel, named; `None` when all are plausible.
    pub fn prearm_problem(&self) -> Option<&'static str> {
        let used: Vec<usize> = self.used().collect();
        for (i, &ch) in used.iter().enumerate() {
            if used[..i].contains(&ch) {
                return Some(problem_text(ch, Problem::MappedTwice));
            }
        }
        used.iter()
            .find_map(|&ch| self.channels[ch - 1].problem().map(|p| problem_text(ch, p)))
    }
}

/// How an RC range calibration stands.
#[derive(Clone, Debug, PartialEq)]
pub enum RcCalStatus {
    /// Still running; progress 0..100.
    Running(u8),
    /// Done: the parameters to write (RCn_MIN / TRIM / MAX of every channel that moved).
    Done(Vec<(Param, f64)>),
    /// Failed, with the reason for `[cal] calibration failed: ...`.
    Failed(&'static str),
}

/// The pilot's part: move every stick to its extremes, then centre the sticks with the
/// throttle low and hold them still. The vehicle records each channel's extremes, then the
/// trims from the held centre. Channels that never moved 300 µs keep their values.
#[derive(Clone, Debug, PartialEq)]
pub struct RcCalibration {
    started_us: u64,
    timeout_us: u64,
    lo_us: [u16; CHANNELS],
    hi_us: [u16; CHANNELS],
    map: [usize; 5],
    /// Since when the sticks have been held centred (within [`STILL_US`]), and where.
    held_since_us: Option<(u64, [u16; CHANNELS])>,
    last_progress: u8,
}

/// A stick counts as swept once it has travelled this far, µs.
pub const SWEEP_US: u16 = 700;
/// Sticks within this of where they were count as held still, µs.
pub const STILL_US: u16 = 15;
/// How long the centred sticks must be held, µs.
pub const HOLD_US: u64 = 1_000_000;

impl RcCalibration {
    pub fn start(cfg: &RcConfig, timeout_s: f64, now_us: u64) -> Self {
        RcCalibration {
            started_us: now_us,
            timeout_us: (timeout_s * 1e6) as u64,
            lo_us: [u16::MAX; CHANNELS],
            hi_us: [0; CHANNELS],
            map: cfg.map,
            held_since_us: None,
            last_progress: 0,
        }
    }

    fn travel(&self, ch: usize) -> u16 {
        self.hi_us[ch - 1].saturating_sub(self.lo_us[ch - 1])
    }

    fn sticks(&self) -> [usize; 4] {
        [self.map[0], self.map[1], self.map[2], self.map[3]]
    }

    /// Takes one raw receiver frame (or none) at `now_us`.
    pub fn update(&mut self, raw: Option<&RcInput>, now_us: u64) -> RcCalStatus {
        if now_us.saturating_sub(self.started_us) > self.timeout_us {
            return RcCalStatus::Failed(
                if self.sticks().iter().all(|c| self.travel(*c) >= SWEEP_US) {
                    "timeout: sticks not centred and held still"
                } else {
                    "timeout: sticks not moved to their extremes"
                },
            );
        }
        let Some(raw) = raw else {
            return RcCalStatus::Running(self.last_progress);
        };
        for (i, &w) in raw.channels_us.iter().enumerate() {
            if (PLAUSIBLE_US.0..=PLAUSIBLE_US.1).contains(&f64::from(w)) {
                self.lo_us[i] = self.lo_us[i].min(w);
                self.hi_us[i] = self.hi_us[i].max(w);
            }
        }
        let swept: f64 = self
            .sticks()
            .iter()
            .map(|c| (f64::from(self.travel(*c)) / f64::from(SWEEP_US)).min(1.0))
            .sum::<f64>()
            / 4.0;
        let mut progress = (swept * 80.0) as u8;
        if swept >= 1.0 {
            // Centred: roll, pitch and yaw mid-travel, the throttle at its low end.
            let centred = self.sticks().iter().enumerate().all(|(k, &c)| {
                let (lo, hi) = (self.lo_us[c - 1], self.hi_us[c - 1]);
                let w = raw.channels_us[c - 1];
                let tol = (hi - lo) / 10;
                if k == RcInput::THROTTLE {
                    w <= lo + tol
                } else {
                    w.abs_diff(lo + (hi - lo) / 2) <= tol
                }
            });
            let still = |a: &[u16; CHANNELS]| {
                self.sticks()
                    .iter()
                    .all(|&c| a[c - 1].abs_diff(raw.channels_us[c - 1]) <= STILL_US)
            };
            match self.held_since_us {
                Some((_, at)) if centred && still(&at) => {}
                _ if centred => self.held_since_us = Some((now_us, raw.channels_us)),
                _ => self.held_since_us = None,
            }
            let held_us = self
                .held_since_us
                .map_or(0, |(t, _)| now_us.saturating_sub(t));
            progress = 80 + (20 * held_us.min(HOLD_US) / HOLD_US) as u8;
            if held_us >= HOLD_US {
                return RcCalStatus::Done(self.result(&raw.channels_us));
            }
        }
        self.last_progress = progress.min(99);
        RcCalStatus::Running(self.last_progress)
    }

    fn result(&self, centre_us: &[u16; CHANNELS]) -> Vec<(Param, f64)> {
        let mut out = Vec::new();
        for ch in 1..=CHANNELS {
            if self.travel(ch) < MIN_RANGE_US as u16 {
                continue;
            }
            let (lo, hi) = (f64::from(self.lo_us[ch - 1]), f64::from(self.hi_us[ch - 1]));
            let [min, trim, max, _] = channel_params(ch);
            let sticks = [self.map[0], self.map[1], self.map[2]];
            // A stick's trim is where it was held; the throttle's is its low end (QGC does
            // the same); a switch's is mid-travel.
            let t = if sticks.contains(&ch) {
                f64::from(centre_us[ch - 1]).clamp(lo, hi)
            } else if ch == self.map[RcInput::THROTTLE] {
                lo
            } else {
                (lo + hi) / 2.0
            };
            out.extend([(min, lo), (trim, t), (max, hi)]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(c: [u16; 8]) -> RcInput {
        RcInput { channels_us: c }
    }

    #[test]
    fn defaults_are_the_identity_on_the_nominal_range() {
        let cfg = RcConfig::from_params(&ParamSet::default());
        assert_eq!(
            cfg,
            RcConfig {
                fltmode: 6,
                ..RcConfig::default()
            }
        );
        let raw = frame([1000, 1250, 1750, 2000, 1400, 1666, 0, 1500]);
        assert_eq!(cfg.normalise(&raw), raw);
        // No pulse and implausible pulses pass as they are.
        let raw = frame([0, 2500, 1500, 1000, 2000, 0, 0, 0]);
        assert_eq!(cfg.normalise(&raw), raw);
        assert_eq!(cfg.prearm_problem(), None);
    }

    #[test]
    fn calibration_reversal_and_mapping_are_applied() {
        let mut p = ParamSet::default();
        // A transmitter with 1100..1900 travel, roll trimmed at 1520, yaw reversed, and the
        // throttle on channel 1, roll on channel 4.
        for ch in 1..=8 {
            let [min, trim, max, _] = channel_params(ch);
            p.set(min, 1100.0).unwrap();
            p.set(trim, 1500.0).unwrap();
            p.set(max, 1900.0).unwrap();
        }
        p.set(Param::RC4_TRIM, 1520.0).unwrap();
        p.set(Param::RC3_REV, -1.0).unwrap();
        p.set(Param::RC_MAP_THROTTLE, 1.0).unwrap();
        p.set(Param::RC_MAP_ROLL, 4.0).unwrap();
        let cfg = RcConfig::from_params(&p);
        assert_eq!(cfg.prearm_problem(), None);
        // raw: ch1 throttle 1300 (25 %), ch2 pitch 1900 (full), ch3 yaw 1300 (half left,
        // reversed: half right), ch4 roll 1710 (half right of its 1520 trim), ch5 switch
        // 1900, ch6 mode 1500.
        let out = cfg.normalise(&frame([1300, 1900, 1300, 1710, 1900, 1500, 0, 0]));
        assert_eq!(out.channels_us, [1750, 2000, 1750, 1250, 2000, 1500, 0, 0]);
        // Roll left of trim uses the other half: 1520 - 210 = 1310 is half left.
        let out = cfg.normalise(&frame([1100, 1500, 1500, 1310, 1100, 1500, 0, 0]));
        assert_eq!(out.channels_us[RcInput::ROLL], 1250);
        assert_eq!(out.channels_us[RcInput::THROTTLE], 1000);
        assert!(!out.switch_armed());
        // Beyond the calibrated ends clamps to full deflection.
        let out = cfg.normalise(&frame([2000, 1000, 1500, 1500, 1950, 1500, 0, 0]));
        assert_eq!(out.channels_us[..5], [1476, 1000, 1500, 2000, 2000]);
    }

    #[test]
    fn prearm_names_the_implausible_channel() {
        let with = |f: &dyn Fn(&mut ParamSet)| {
            let mut p = ParamSet::default();
            f(&mut p);
            RcConfig::from_params(&p).prearm_problem()
        };
        assert_eq!(
            with(&|p| {
                p.set(Param::RC3_MIN, 1600.0).unwrap();
                p.set(Param::RC3_MAX, 1550.0).unwrap();
                p.set(Param::RC3_TRIM, 1550.0).unwrap();
            }),
            Some("RC3 calibration implausible: RC3_MIN not below RC3_MAX")
        );
        assert_eq!(
            with(&|p| {
                p.set(Param::RC2_TRIM, 2100.0).unwrap();
            }),
            Some("RC2 calibration implausible: RC2_TRIM outside MIN..MAX")
        );
        assert_eq!(
            with(&|p| {
                p.set(Param::RC1_MIN, 1400.0).unwrap();
                p.set(Param::RC1_MAX, 1600.0).unwrap();
            }),
            Some("RC1 calibration implausible: range under 300 us")
        );
        assert_eq!(
            with(&|p| {
                p.set(Param::RC5_MAX, 2300.0).unwrap();
            }),
            Some("RC5 calibration implausible: outside 800-2200 us")
        );
        assert_eq!(
            with(&|p| {
                p.set(Param::RC_MAP_YAW, 1.0).unwrap();
            }),
            Some("RC1 mapped to two functions")
        );
        // An unused channel may hold anything.
        assert_eq!(
            with(&|p| {
                p.set(Param::RC7_MAX, 900.0).unwrap();
            }),
            None
        );
        // The mode switch is used when it is on 6..8.
        assert_eq!(
            with(&|p| {
                p.set(Param::RC6_MAX, 1100.0).unwrap();
                p.set(Param::RC6_TRIM, 1050.0).unwrap();
            }),
            Some("RC6 calibration implausible: range under 300 us")
        );
    }

    /// Feeds `frames` at 20 ms spacing from `t_us`; the last status and the time after.
    fn feed(c: &mut RcCalibration, frames: &[[u16; 8]], t_us: &mut u64) -> RcCalStatus {
        let mut s = RcCalStatus::Running(0);
        for f in frames {
            s = c.update(Some(&frame(*f)), *t_us);
            *t_us += 20_000;
        }
        s
    }

    #[test]
    fn a_sweep_then_a_held_centre_records_ranges_and_trims() {
        let cfg = RcConfig::default();
        let mut c = RcCalibration::start(&cfg, 60.0, 0);
        let mut t = 0;
        // Centred at the start: nothing swept yet.
        let s = feed(
            &mut c,
            &[[1510, 1490, 1505, 1020, 1050, 1500, 0, 0]; 10],
            &mut t,
        );
        assert_eq!(s, RcCalStatus::Running(0));
        // Sweep each stick (1080..1930 roll, 1070..1940 pitch, 1060..1920 yaw, throttle
        // 1020..1950), flick the switch.
        let sweep = [
            [1080, 1490, 1505, 1020, 1050, 1500, 0, 0],
            [1930, 1490, 1505, 1020, 1050, 1500, 0, 0],
            [1510, 1070, 1505, 1020, 1950, 1500, 0, 0],
            [1510, 1940, 1505, 1020, 1950, 1500, 0, 0],
            [1510, 1490, 1060, 1950, 1050, 1500, 0, 0],
        ];
        let s = feed(&mut c, &sweep, &mut t);
        let RcCalStatus::Running(p) = s else {
            panic!("{s:?}")
        };
        assert!((60..80).contains(&p), "{p}");
        let s = feed(
            &mut c,
            &[[1510, 1490, 1920, 1950, 1050, 1500, 0, 0]],
            &mut t,
        );
        assert_eq!(s, RcCalStatus::Running(80));
        // Held centred (throttle low) for a second: done.
        let centre = [1512, 1495, 1488, 1022, 1050, 1500, 0, 0];
        let mut s = RcCalStatus::Running(0);
        for _ in 0..60 {
            s = feed(&mut c, &[centre], &mut t);
            if !matches!(s, RcCalStatus::Running(_)) {
                break;
            }
        }
        let RcCalStatus::Done(v) = s else {
            panic!("{s:?}")
        };
        let get = |q: Param| v.iter().find(|(p, _)| *p == q).map(|(_, x)| *x);
        assert_eq!(get(Param::RC1_MIN), Some(1080.0));
        assert_eq!(get(Param::RC1_TRIM), Some(1512.0));
        assert_eq!(get(Param::RC1_MAX), Some(1930.0));
        assert_eq!(get(Param::RC2_MIN), Some(1070.0));
        assert_eq!(get(Param::RC2_MAX), Some(1940.0));
        assert_eq!(get(Param::RC3_TRIM), Some(1488.0));
        assert_eq!(get(Param::RC4_MIN), Some(1020.0));
        assert_eq!(get(Param::RC4_TRIM), Some(1020.0));
        assert_eq!(get(Param::RC4_MAX), Some(1950.0));
        assert_eq!(get(Param::RC5_TRIM), Some(1500.0));
        // The mode switch never moved: its values stay.
        assert_eq!(get(Param::RC6_MIN), None);
        // The result passes pre-arm.
        let mut p = ParamSet::default();
        for (q, x) in &v {
            p.set(*q, *x).unwrap();
        }
        assert_eq!(RcConfig::from_params(&p).prearm_problem(), None);
    }

    #[test]
    fn a_calibration_without_a_sweep_times_out_naming_why() {
        let mut c = RcCalibration::start(&RcConfig::default(), 10.0, 1_000_000);
        let f = frame([1500, 1500, 1500, 1000, 1000, 0, 0, 0]);
        assert!(matches!(
            c.update(Some(&f), 5_000_000),
            RcCalStatus::Running(_)
        ));
        assert_eq!(c.update(None, 8_000_000), RcCalStatus::Running(0));
        assert_eq!(
            c.update(Some(&f), 11_000_001),
            RcCalStatus::Failed("timeout: sticks not moved to their extremes")
        );
    }
}
