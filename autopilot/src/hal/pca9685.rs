//! ESC output through a PCA9685 16-channel PWM board on I²C, generic over embedded-hal's
//! `I2c`.
//!
//! # Why a PCA9685
//! The ESCs want 400 Hz, 1–2 ms. The Pi's hardware PWM has two channels and we need four.
//! The options:
//! - **Software timing** (rppal's soft PWM): a thread per pin at top SCHED_RR priority
//!   that sleeps, then busy-waits 0.2 ms before each edge. Its jitter is the kernel's
//!   scheduling latency: tens of µs on a loaded Pi 3 with rare millisecond outliers
//!   (stock kernel, not PREEMPT_RT), and four such threads burn about 0.4 ms of CPU every
//!   2.5 ms each, at a priority above the control loop. Measured on the 2-core x86
//!   development VM under a build load (not a Pi; the hypervisor adds stalls of its own),
//!   400 Hz edges timed rppal's way (sleep, then busy-wait, SCHED_FIFO) were on time at
//!   the median but 0.66–0.81 ms late at p99 and up to 4.8–10 ms late; plain sleeps were
//!   128 µs late at the median, 1.2 ms at p99. A 1 ms error is the whole throttle range.
//! - **DMA** (pigpio, the report's choice): ±6 µs as the report found, but it needs
//!   /dev/mem, claims a DMA channel and the PWM/PCM clock, and rppal does not offer it.
//! - **PCA9685** (chosen): hardware-timed by its own counter. At 400 Hz the prescaler
//!   gives a 2.458 ms period (406.9 Hz) of 4096 counts: **0.60 µs per count, so ±0.3 µs
//!   quantisation and period-to-period jitter expected below one count (< 0.6 µs)**, with
//!   no CPU time and no dependence on the scheduler. Not measured here (no Pi or scope in
//!   this workspace): these are the expected figures from the counter's resolution. The
//!   one real error is the gain of its internal oscillator, nominally 25 MHz but anywhere
//!   in about 23–27 MHz (±8%): uncorrected, a 1000 µs command could come out as 1090 µs
//!   and spin the rotors. Measure the 1000 µs off pulse once (it is out while disarmed)
//!   and set PI_PCA_OSC_HZ = 25e6 · 1000 / measured_µs (see DEPLOY.md).
//!
//! Bus cost: one 17-byte write per tick (~0.43 ms at 400 kHz). Sharing the I²C bus with
//! the IMU, a tick needs ~0.85 ms of bus time, so 400 Hz is the safe rate; with the IMU
//! on SPI the I²C bus carries only the motors and 1 kHz fits.
//!
//! Outputs change at the end of a PWM cycle after the I²C STOP (MODE2 OCH = 0), so the
//! four motors change together and a pulse is never cut short.

use super::{esc_clamp_us, ConfigError, Error, HalError, Motors};
use crate::types::Actuators;
use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;

pub mod reg {
    pub const MODE1: u8 = 0x00;
    pub const MODE2: u8 = 0x01;
    pub const LED0_ON_L: u8 = 0x06;
    pub const ALL_LED_ON_L: u8 = 0xFA;
    pub const PRE_SCALE: u8 = 0xFE;

    pub const RESTART: u8 = 0x80;
    pub const AI: u8 = 0x20;
    pub const SLEEP: u8 = 0x10;
    pub const OUTDRV: u8 = 0x04;
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pca9685Config {
    /// 7-bit I²C address (0x40 with no address jumpers).
    pub address: u8,
    /// Output channel (0..16) of motors 1..4.
    pub channels: [u8; 4],
    /// The internal oscillator, Hz, as measured (PI_PCA_OSC_HZ).
    pub oscillator_hz: f64,
    /// The ESC frame rate, Hz (the DJI ESCs: 400).
    pub frame_hz: f64,
}

impl Default for Pca9685Config {
    fn default() -> Self {
        Pca9685Config {
            address: 0x40,
            channels: [0, 1, 2, 3],
            oscillator_hz: 25.0e6,
            frame_hz: 400.0,
        }
    }
}

/// PRE_SCALE for a frame rate (datasheet eq. 1), and the period it really gives, µs.
pub fn prescale(oscillator_hz: f64, frame_hz: f64) -> Result<(u8, f64), ConfigError> {
    let p = (oscillator_hz / (4096.0 * frame_hz)).round() - 1.0;
    if !(3.0..=255.0).contains(&p) {
        return Err(Error::Config(format!(
            "PCA9685 cannot make {frame_hz} Hz from a {oscillator_hz} Hz oscillator"
        )));
    }
    Ok((p as u8, 4096.0 * (p + 1.0) / oscillator_hz * 1e6))
}

pub struct Pca9685Motors<I> {
    i2c: I,
    bus_name: String,
    cfg: Pca9685Config,
    period_us: f64,
    errors: u32,
}

impl<I: I2c> Pca9685Motors<I> {
    /// Sets the frame rate and puts the off pulse on every channel *before* the outputs
    /// start, so the ESCs never see anything but 1 ms at power-up.
    pub fn start(
        i2c: I,
        bus_name: impl Into<String>,
        cfg: Pca9685Config,
        delay: &mut impl DelayNs,
    ) -> Result<Self, Error<I::Error>> {
        if let Some(c) = cfg.channels.iter().find(|c| **c > 15) {
            return Err(Error::Config(format!(
                "PCA9685 channel {c} does not exist (0..15)"
            )));
        }
        let (pre, period_us) = prescale(cfg.oscillator_hz, cfg.frame_hz).map_err(Error::widen)?;
        let mut m = Pca9685Motors {
            i2c,
            bus_name: bus_name.into(),
            cfg,
            period_us,
            errors: 0,
        };
        // PRE_SCALE can only be written while asleep.
        m.write(&[reg::MODE1, reg::SLEEP | reg::AI], "MODE1 sleep")?;
        m.write(&[reg::PRE_SCALE, pre], "PRE_SCALE")?;
        m.write(&[reg::MODE2, reg::OUTDRV], "MODE2")?;
        m.write(&m.all_off_frame(), "ALL_LED off pulse")?;
        m.write(&[reg::MODE1, reg::AI], "MODE1 wake")?;
        // The oscillator needs 500 µs after waking before a restart.
        delay.delay_us(500);
        m.write(&[reg::MODE1, reg::RESTART | reg::AI], "MODE1 restart")?;
        Ok(m)
    }

    /// The frame period after the prescaler, µs.
    pub fn period_us(&self) -> f64 {
        self.period_us
    }

    /// OFF count for a pulse width (ON at count 0).
    pub fn counts(&self, pw_us: f64) -> u16 {
        ((esc_clamp_us(pw_us) / self.period_us * 4096.0).round() as u16).min(4095)
    }

    /// Failed writes so far.
    pub fn errors(&self) -> u32 {
        self.errors
    }

    pub fn release(self) -> I {
        self.i2c
    }

    fn all_off_frame(&self) -> [u8; 5] {
        let off = self.counts(Actuators::OFF_US).to_le_bytes();
        [reg::ALL_LED_ON_L, 0, 0, off[0], off[1]]
    }

    fn write(&mut self, bytes: &[u8], what: &str) -> Result<(), Error<I::Error>> {
        let address = self.cfg.address;
        self.i2c.write(address, bytes).map_err(|error| {
            self.errors += 1;
            Error::Bus {
                device: "PCA9685",
                bus: format!("{} address {address:#04x}", self.bus_name),
                op: format!("write {what}"),
                error,
            }
        })
    }

    /// Sets the four pulse widths, µs; a failure keeps the I²C error's type.
    pub fn set_pulses_us(&mut self, pw_us: [f64; 4]) -> Result<(), Error<I::Error>> {
        let ch = self.cfg.channels;
        let counts = pw_us.map(|p| self.counts(p));
        if ch.windows(2).all(|w| w[1] == w[0] + 1) {
            // Consecutive channels: one burst, so all four change in the same cycle.
            let mut frame = [0u8; 17];
            frame[0] = reg::LED0_ON_L + 4 * ch[0];
            for (i, c) in counts.iter().enumerate() {
                frame[1 + 4 * i + 2..1 + 4 * i + 4].copy_from_slice(&c.to_le_bytes());
            }
            self.write(&frame, "LEDn pulse widths")
        } else {
            for (c, n) in ch.iter().zip(counts) {
                let off = n.to_le_bytes();
                self.write(
                    &[reg::LED0_ON_L + 4 * c, 0, 0, off[0], off[1]],
                    "LEDn pulse width",
                )?;
            }
            Ok(())
        }
    }
}

impl<I: I2c> Motors for Pca9685Motors<I> {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.set_pulses_us(pw_us).map_err(Error::erase)
    }

    fn off(&mut self) {
        // ALL_LED reaches every channel in one 5-byte write; retry once on a bus error.
        let frame = self.all_off_frame();
        if self.write(&frame, "ALL_LED off pulse").is_err() {
            let _ = self.write(&frame, "ALL_LED off pulse");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal::i2c::ErrorKind;
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    /// The board started on the mocked I²C bus 1 with the default wiring.
    fn started(i2c: &Mock) -> Pca9685Motors<Mock> {
        let cfg = Pca9685Config::default();
        Pca9685Motors::start(i2c.clone(), "I2C bus 1", cfg, &mut NoopDelay::new()).unwrap()
    }

    #[test]
    fn prescale_and_resolution_at_400_hz() {
        let (pre, period) = prescale(25.0e6, 400.0).unwrap();
        assert_eq!(pre, 14);
        assert!((period - 2457.6).abs() < 1e-9);
        // 0.6 µs per count.
        assert!((period / 4096.0 - 0.6).abs() < 1e-12);
        assert!(prescale(25.0e6, 5000.0).is_err());
    }

    fn startup() -> Vec<T> {
        // 1000 µs = 1666.7 counts → 1667 = 0x0683.
        vec![
            T::write(0x40, vec![0x00, 0x30]),
            T::write(0x40, vec![0xFE, 14]),
            T::write(0x40, vec![0x01, 0x04]),
            T::write(0x40, vec![0xFA, 0, 0, 0x83, 0x06]),
            T::write(0x40, vec![0x00, 0x20]),
            T::write(0x40, vec![0x00, 0xA0]),
        ]
    }

    #[test]
    fn start_puts_the_off_pulse_out_before_waking() {
        let mut i2c = Mock::new(&startup());
        let m = started(&i2c);
        assert_eq!(m.counts(1000.0), 1667);
        assert_eq!(m.counts(2000.0), 3333);
        assert_eq!(m.counts(2500.0), 3333, "clamped to full");
        assert_eq!(m.counts(f64::NAN), 1667, "NaN is off");
        i2c.done();
    }

    #[test]
    fn one_burst_for_consecutive_channels_and_off_through_all_led() {
        let mut ex = startup();
        // 1000, 1500, 2000, 1200 µs → 1667, 2500, 3333, 2000 counts.
        let mut frame = vec![0x06];
        for c in [1667u16, 2500, 3333, 2000] {
            frame.extend([0, 0]);
            frame.extend(c.to_le_bytes());
        }
        ex.push(T::write(0x40, frame));
        ex.push(T::write(0x40, vec![0xFA, 0, 0, 0x83, 0x06]).with_error(ErrorKind::Bus));
        ex.push(T::write(0x40, vec![0xFA, 0, 0, 0x83, 0x06]));
        let mut i2c = Mock::new(&ex);
        let mut m = started(&i2c);
        m.write_us([1000.0, 1500.0, 2000.0, 1200.0]).unwrap();
        m.off();
        assert_eq!(m.errors(), 1);
        i2c.done();
    }

    #[test]
    fn scattered_channels_are_written_one_by_one_and_errors_name_the_board() {
        let mut ex = startup();
        ex.push(T::write(0x40, vec![0x06 + 4 * 8, 0, 0, 0x83, 0x06]));
        ex.push(
            T::write(0x40, vec![0x06 + 4 * 3, 0, 0, 0x83, 0x06]).with_error(
                ErrorKind::NoAcknowledge(embedded_hal::i2c::NoAcknowledgeSource::Address),
            ),
        );
        let mut i2c = Mock::new(&ex);
        let cfg = Pca9685Config {
            channels: [8, 3, 4, 5],
            ..Pca9685Config::default()
        };
        let mut m =
            Pca9685Motors::start(i2c.clone(), "I2C bus 1", cfg, &mut NoopDelay::new()).unwrap();
        let err = m.write_us([1000.0; 4]).unwrap_err().to_string();
        assert!(err.contains("PCA9685 on I2C bus 1 address 0x40"), "{err}");
        i2c.done();
    }

    #[test]
    fn a_bus_error_keeps_its_kind_and_its_message() {
        let nack = ErrorKind::NoAcknowledge(embedded_hal::i2c::NoAcknowledgeSource::Address);
        let mut ex = startup();
        ex.push(
            T::write(
                0x40,
                vec![
                    0x06, 0, 0, 0x83, 0x06, 0, 0, 0x83, 0x06, 0, 0, 0x83, 0x06, 0, 0, 0x83, 0x06,
                ],
            )
            .with_error(nack),
        );
        let mut i2c = Mock::new(&ex);
        let mut m = started(&i2c);
        let err = m.set_pulses_us([1000.0; 4]).unwrap_err();
        // The caller can tell a missing board (NACK) from a disturbed bus.
        assert!(
            matches!(err, Error::Bus { error, .. } if error == nack),
            "{err:?}"
        );
        assert_eq!(
            err.clone().erase().to_string(),
            err.to_string(),
            "erasing the type keeps the text"
        );
        i2c.done();
    }
}
