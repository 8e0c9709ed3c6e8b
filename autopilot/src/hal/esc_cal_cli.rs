//! `autopilot esc-calibrate`: the ESC calibration at the Pi's console, over any [`Motors`]
//! (the Pi's PCA9685 or GPIO PWM; a fake in the tests). The pure sequencer
//! (`crate::bringup::esc_cal`) runs the steps; the user confirms props-off and the battery at the
//! prompt, since the Pi runs on its own supply while the flight battery is unplugged.

use super::Motors;
use crate::bringup::esc_cal::{EscCalConfig, EscCalibration, Phase};
use anyhow::{bail, Context, Result};
use std::io::{BufRead, Write};
use std::time::Duration;

/// The off pulse on drop, whatever happens (an error, a panic).
struct OffOnDrop<'a>(&'a mut dyn Motors);

impl Drop for OffOnDrop<'_> {
    fn drop(&mut self) {
        self.0.off();
    }
}

/// Runs the calibration; `now_us` and `sleep` are the clock (a virtual one in tests).
pub fn run(
    motors: &mut dyn Motors,
    cfg: EscCalConfig,
    input: &mut dyn BufRead,
    out: &mut dyn Write,
    now_us: &mut dyn FnMut() -> u64,
    sleep: &mut dyn FnMut(Duration),
) -> Result<()> {
    let mut line = String::new();
    writeln!(
        out,
        "ESC calibration: the ESCs learn 1000-2000 us as their throttle range."
    )?;
    writeln!(
        out,
        "  1. REMOVE ALL PROPELLERS: the motors may spin at full throttle."
    )?;
    writeln!(
        out,
        "  2. Unplug the flight battery (the Pi stays on its own supply)."
    )?;
    write!(out, "Propellers off and battery unplugged? Type yes: ")?;
    out.flush()?;
    input
        .read_line(&mut line)
        .context("reading the confirmation")?;
    if line.trim() != "yes" {
        bail!(
            "not confirmed (typed {:?}): nothing was sent to the ESCs",
            line.trim()
        );
    }
    let guard = OffOnDrop(motors);
    let (mut cal, u) = EscCalibration::start(cfg, Some(false), now_us());
    let pw = u.pulse_us.context("the sequencer refused to start")?;
    guard
        .0
        .write_us([pw; 4])
        .context("writing the maximum pulse")?;
    writeln!(
        out,
        "  3. Maximum pulse ({pw:.0} us) is out on all four ESCs."
    )?;
    write!(
        out,
        "     Plug the flight battery in now; when the ESCs have beeped, press Enter: "
    )?;
    out.flush()?;
    line.clear();
    input
        .read_line(&mut line)
        .context("waiting for the battery")?;
    let mut shown = Phase::WaitBattery;
    loop {
        let u = cal.update(Some(true), now_us());
        if cal.phase() != shown {
            shown = cal.phase();
            match shown {
                Phase::High => writeln!(
                    out,
                    "  4. Battery connected: holding the maximum while the ESCs store it."
                )?,
                Phase::Low => writeln!(
                    out,
                    "  5. Minimum pulse (1000 us) out: the ESCs beep to confirm the range."
                )?,
                _ => {}
            }
        }
        if let Some(done) = u.finished {
            drop(guard);
            return match done {
                Ok(()) => {
                    writeln!(out, "ESC calibration done: motors off. Unplug the battery before fitting the propellers.")?;
                    Ok(())
                }
                Err(why) => bail!("ESC calibration failed: {why}"),
            };
        }
        if let Some(pw) = u.pulse_us {
            guard
                .0
                .write_us([pw; 4])
                .context("writing the ESC pulses")?;
        }
        sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::HalError;
    use std::cell::Cell;

    #[derive(Default)]
    struct Fake {
        writes: Vec<f64>,
        offs: u32,
    }

    impl Motors for Fake {
        fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
            assert!(
                pw_us.iter().all(|w| *w == pw_us[0]),
                "every ESC gets the same pulse"
            );
            if self.writes.last() != Some(&pw_us[0]) {
                self.writes.push(pw_us[0]);
            }
            Ok(())
        }
        fn off(&mut self) {
            self.offs += 1;
        }
    }

    const CFG: EscCalConfig = EscCalConfig {
        battery_wait_s: 30.0,
        high_s: 4.0,
        low_s: 4.0,
    };

    #[test]
    fn confirmed_it_sends_maximum_then_minimum_then_off() {
        let mut m = Fake::default();
        let t = Cell::new(0u64);
        let mut out = Vec::new();
        let mut input: &[u8] = b"yes\n\n";
        run(
            &mut m,
            CFG,
            &mut input,
            &mut out,
            &mut || t.get(),
            &mut |d| t.set(t.get() + d.as_micros() as u64),
        )
        .unwrap();
        assert_eq!(m.writes, [2000.0, 1000.0]);
        assert_eq!(m.offs, 1);
        let text = String::from_utf8(out).unwrap();
        assert!(text.contains("REMOVE ALL PROPELLERS"), "{text}");
        assert!(text.contains("Plug the flight battery in now"), "{text}");
        assert!(text.contains("ESC calibration done"), "{text}");
        // 4 s high after the battery, 4 s low.
        assert!((8_000_000..8_200_000).contains(&t.get()), "{}", t.get());
    }

    #[test]
    fn not_confirmed_nothing_is_sent() {
        let mut m = Fake::default();
        let mut input: &[u8] = b"no\n";
        let err = run(
            &mut m,
            CFG,
            &mut input,
            &mut Vec::new(),
            &mut || 0,
            &mut |_| {},
        )
        .unwrap_err();
        assert!(err.to_string().contains("not confirmed"), "{err}");
        assert!(m.writes.is_empty());
    }
}
