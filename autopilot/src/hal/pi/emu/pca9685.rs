//! The PCA9685 as a register model: MODE1 (SLEEP, AI, RESTART), MODE2, PRE_SCALE (only
//! written while asleep, as the chip does), LEDn_ON/OFF and ALL_LED, and the pulses the
//! outputs put out. The OE pin is applied by whoever reads the outputs.

use crate::hal::pca9685::reg;
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};

/// MODE1 at power-up: SLEEP and ALLCALL.
const MODE1_POR: u8 = 0x11;
/// MODE2 at power-up: OUTDRV.
const MODE2_POR: u8 = 0x04;
/// PRE_SCALE at power-up: 200 Hz from 25 MHz.
const PRE_SCALE_POR: u8 = 0x1E;
/// LEDn_ON_H / LEDn_OFF_H bit 4: full on / full off.
const FULL: u8 = 0x10;

#[derive(Clone, Debug)]
pub struct Pca9685Model {
    regs: [u8; 256],
    ptr: u8,
    /// The chip's real oscillator, Hz (nominally 25 MHz; PI_PCA_OSC_HZ measures it).
    pub oscillator_hz: f64,
    /// PRE_SCALE writes refused because the chip was awake.
    pub refused_prescale: u32,
    /// `bus pwm nack`: no transfer is acknowledged.
    pub nack: bool,
}

impl Default for Pca9685Model {
    fn default() -> Self {
        let mut regs = [0u8; 256];
        regs[usize::from(reg::MODE1)] = MODE1_POR;
        regs[usize::from(reg::MODE2)] = MODE2_POR;
        regs[usize::from(reg::PRE_SCALE)] = PRE_SCALE_POR;
        // Every output starts full off.
        for ch in 0..16 {
            regs[usize::from(reg::LED0_ON_L + 4 * ch + 3)] = FULL;
        }
        Pca9685Model {
            regs,
            ptr: 0,
            oscillator_hz: 25.0e6,
            refused_prescale: 0,
            nack: false,
        }
    }
}

impl Pca9685Model {
    pub fn register(&self, r: u8) -> u8 {
        self.regs[usize::from(r)]
    }

    fn store(&mut self, r: u8, v: u8) {
        match r {
            reg::PRE_SCALE if self.register(reg::MODE1) & reg::SLEEP == 0 => {
                self.refused_prescale += 1;
            }
            // ALL_LED_ON_L..ALL_LED_OFF_H: the same byte into every channel.
            0xFA..=0xFD => {
                for ch in 0..16u8 {
                    self.regs[usize::from(reg::LED0_ON_L + 4 * ch + (r - 0xFA))] = v;
                }
            }
            reg::MODE1 => {
                // RESTART is cleared by writing 1 and reads back 0 once restarted.
                self.regs[usize::from(r)] = v & !reg::RESTART;
            }
            _ => self.regs[usize::from(r)] = v,
        }
    }

    pub fn write(&mut self, bytes: &[u8]) -> Result<(), ErrorKind> {
        if self.nack {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        }
        let Some((&first, data)) = bytes.split_first() else {
            return Ok(());
        };
        self.ptr = first;
        for &v in data {
            self.store(self.ptr, v);
            if self.register(reg::MODE1) & reg::AI != 0 {
                self.ptr = self.ptr.wrapping_add(1);
            }
        }
        Ok(())
    }

    pub fn read(&mut self, buf: &mut [u8]) -> Result<(), ErrorKind> {
        if self.nack {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        }
        for b in buf.iter_mut() {
            *b = self.register(self.ptr);
            if self.register(reg::MODE1) & reg::AI != 0 {
                self.ptr = self.ptr.wrapping_add(1);
            }
        }
        Ok(())
    }

    /// The PWM period, µs, from PRE_SCALE and the real oscillator.
    pub fn period_us(&self) -> f64 {
        4096.0 * (f64::from(self.register(reg::PRE_SCALE)) + 1.0) / self.oscillator_hz * 1e6
    }

    /// The high time of channel `ch` each period, µs; `None` while asleep or full off
    /// (the line stays low: an ESC sees no signal).
    pub fn pulse_us(&self, ch: u8) -> Option<f64> {
        if self.register(reg::MODE1) & reg::SLEEP != 0 {
            return None;
        }
        let base = reg::LED0_ON_L + 4 * ch;
        let word = |i: u8| {
            u16::from_le_bytes([self.register(base + i), self.register(base + i + 1) & 0x0f])
        };
        let (on_h, off_h) = (self.register(base + 1), self.register(base + 3));
        if off_h & FULL != 0 {
            return None;
        }
        if on_h & FULL != 0 {
            return Some(self.period_us());
        }
        let counts = (i32::from(word(2)) - i32::from(word(0))).rem_euclid(4096);
        Some(f64::from(counts) * self.period_us() / 4096.0)
    }
}
