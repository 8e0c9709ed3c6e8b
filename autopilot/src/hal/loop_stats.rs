//! Loop-time statistics: mean, p99 and max tick time, wake-up lateness and missed
//! deadlines. Pure and allocation-free (a fixed histogram gives the p99), so the control
//! thread can record every tick; the link sends [`LoopStats::status_text`] as a STATUSTEXT.

use std::fmt::Write;

/// Histogram bin width, µs.
pub const BIN_US: u32 = 10;
/// Bins: 10 µs each up to 10 ms; longer ticks land in the last bin (the max still records
/// them exactly).
pub const BINS: usize = 1000;

#[derive(Clone, Debug, PartialEq)]
pub struct LoopStats {
    period_us: u32,
    ticks: u64,
    sum_us: u64,
    max_us: u32,
    max_late_us: u32,
    missed: u64,
    hist: [u32; BINS],
}

/// A snapshot, µs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopSummary {
    pub period_us: u32,
    pub ticks: u64,
    pub mean_us: f64,
    /// Upper edge of the histogram bin holding the 99th percentile (10 µs resolution).
    pub p99_us: u32,
    pub max_us: u32,
    /// Latest wake-up after the deadline the timer was asked for.
    pub max_late_us: u32,
    /// Ticks whose lateness plus work ran past the next deadline.
    pub missed: u64,
}

impl LoopStats {
    /// `period_us` is the tick period (1000 at 1 kHz).
    pub fn new(period_us: u32) -> Self {
        LoopStats {
            period_us,
            ticks: 0,
            sum_us: 0,
            max_us: 0,
            max_late_us: 0,
            missed: 0,
            hist: [0; BINS],
        }
    }

    /// One tick: `work_us` from wake-up to done, `late_us` the wake-up after its deadline.
    pub fn record(&mut self, work_us: u32, late_us: u32) {
        self.ticks += 1;
        self.sum_us += u64::from(work_us);
        self.max_us = self.max_us.max(work_us);
        self.max_late_us = self.max_late_us.max(late_us);
        if u64::from(work_us) + u64::from(late_us) > u64::from(self.period_us) {
            self.missed += 1;
        }
        let bin = ((work_us / BIN_US) as usize).min(BINS - 1);
        self.hist[bin] += 1;
    }

    /// Tick time at or below which 99% of ticks fall, µs (bin upper edge).
    pub fn p99_us(&self) -> u32 {
        if self.ticks == 0 {
            return 0;
        }
        // The smallest count covering 99%, rounded up.
        let target = (self.ticks * 99).div_ceil(100);
        let mut seen = 0u64;
        for (i, n) in self.hist.iter().enumerate() {
            seen += u64::from(*n);
            if seen >= target {
                return if i == BINS - 1 {
                    self.max_us
                } else {
                    (i as u32 + 1) * BIN_US
                };
            }
        }
        self.max_us
    }

    pub fn summary(&self) -> LoopSummary {
        LoopSummary {
            period_us: self.period_us,
            ticks: self.ticks,
            mean_us: if self.ticks == 0 {
                0.0
            } else {
                self.sum_us as f64 / self.ticks as f64
            },
            p99_us: self.p99_us(),
            max_us: self.max_us,
            max_late_us: self.max_late_us,
            missed: self.missed,
        }
    }

    /// Starts a new window (the link may reset after each report).
    pub fn reset(&mut self) {
        *self = LoopStats::new(self.period_us);
    }

    /// The summary as STATUSTEXT text (at most 50 bytes), written into `buf`:
    /// `loop 1000Hz avg 212 p99 480 max 1210us miss 3`.
    pub fn status_text<'a>(&self, buf: &'a mut [u8; 50]) -> &'a str {
        let s = self.summary();
        let rate = 1_000_000u32.checked_div(s.period_us).unwrap_or(0);
        let mut w = SliceWriter { buf, len: 0 };
        let _ = write!(
            w,
            "loop {rate}Hz avg {:.0} p99 {} max {}us miss {}",
            s.mean_us, s.p99_us, s.max_us, s.missed
        );
        let len = w.len;
        std::str::from_utf8(&buf[..len]).unwrap_or("")
    }
}

/// `fmt::Write` into a fixed buffer, cutting what does not fit.
struct SliceWriter<'a> {
    buf: &'a mut [u8; 50],
    len: usize,
}

impl Write for SliceWriter<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        // Cut at a character boundary; the text is ASCII anyway.
        for c in s.chars() {
            let mut tmp = [0u8; 4];
            let bytes = c.encode_utf8(&mut tmp).as_bytes();
            if self.len + bytes.len() > self.buf.len() {
                return Err(std::fmt::Error);
            }
            self.buf[self.len..self.len + bytes.len()].copy_from_slice(bytes);
            self.len += bytes.len();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_p99_max_and_missed() {
        let mut s = LoopStats::new(1000);
        for _ in 0..990 {
            s.record(200, 5);
        }
        for _ in 0..9 {
            s.record(450, 5);
        }
        s.record(1_250, 40);
        let m = s.summary();
        assert_eq!(m.ticks, 1000);
        assert!((m.mean_us - (990.0 * 200.0 + 9.0 * 450.0 + 1250.0) / 1000.0).abs() < 1e-9);
        // 990 ticks ≤ 210 µs bin edge: the 99th percentile is the 200 µs bin's upper edge.
        assert_eq!(m.p99_us, 210);
        assert_eq!(m.max_us, 1250);
        assert_eq!(m.max_late_us, 40);
        assert_eq!(m.missed, 1);
        // One more slow tick pushes the p99 into the 450 µs bin.
        s.record(450, 0);
        assert_eq!(s.p99_us(), 460);
    }

    #[test]
    fn overflow_bin_reports_the_max_and_reset_clears() {
        let mut s = LoopStats::new(2500);
        s.record(25_000, 0);
        assert_eq!(s.p99_us(), 25_000);
        assert_eq!(s.summary().missed, 1);
        s.reset();
        assert_eq!(
            s.summary(),
            LoopSummary {
                period_us: 2500,
                ..LoopSummary::default()
            }
        );
    }

    #[test]
    fn status_text_fits_statustext() {
        let mut s = LoopStats::new(2500);
        s.record(212, 35);
        let mut buf = [0u8; 50];
        assert_eq!(
            s.status_text(&mut buf),
            "loop 400Hz avg 212 p99 220 max 212us miss 0"
        );
        let mut s = LoopStats::new(1000);
        s.record(5_000, 0);
        let mut buf = [0u8; 50];
        assert_eq!(
            s.status_text(&mut buf),
            "loop 1000Hz avg 5000 p99 5010 max 5000us miss 1"
        );
        let mut big = LoopStats::new(1000);
        big.record(4_000_000_000, 4_000_000_000);
        let mut buf = [0u8; 50];
        assert!(big.status_text(&mut buf).len() <= 50);
    }
}
