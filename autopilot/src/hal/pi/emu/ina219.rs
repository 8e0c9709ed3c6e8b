//! The INA219 as a register model: CONFIG with its reset and power-on value, shunt and bus
//! voltage at the configured PGA range, and CALIBRATION, CURRENT and POWER as the
//! datasheet computes them (section 8.5), from the simulated pack.

use crate::hal::ina219::reg;
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};

const POWER: u8 = 0x03;
const CURRENT: u8 = 0x04;
const CALIBRATION: u8 = 0x05;
/// BUS_V bit 1: a conversion has completed.
const CNVR: u16 = 1 << 1;

#[derive(Clone, Debug)]
pub struct Ina219Model {
    config: u16,
    calibration: u16,
    ptr: u8,
    /// The shunt on the board, Ω.
    pub shunt_ohm: f64,
    /// The pack: voltage, V, and current, A.
    pub bus_v: f64,
    pub current_a: f64,
    /// `bus power nack`: no transfer is acknowledged.
    pub nack: bool,
}

impl Ina219Model {
    pub fn new(shunt_ohm: f64) -> Self {
        Ina219Model {
            config: reg::CONFIG_POR,
            calibration: 0,
            ptr: 0,
            shunt_ohm,
            bus_v: 0.0,
            current_a: 0.0,
            nack: false,
        }
    }

    /// The shunt range of CONFIG's PG bits, in 10 µV LSB (±40, 80, 160, 320 mV).
    fn shunt_range_lsb(&self) -> i32 {
        4000 << ((self.config >> 11) & 3)
    }

    /// SHUNT_V: signed, 10 µV, clipped at the PGA range.
    fn shunt_raw(&self) -> (i16, bool) {
        let lsb = (self.current_a * self.shunt_ohm / 10e-6).round();
        let range = f64::from(self.shunt_range_lsb());
        (lsb.clamp(-range, range) as i16, lsb.abs() > range)
    }

    fn register(&self, r: u8) -> u16 {
        let (shunt, over) = self.shunt_raw();
        match r {
            reg::CONFIG => self.config,
            reg::SHUNT_V => shunt as u16,
            reg::BUS_V => {
                let v = ((self.bus_v / 0.004).round().clamp(0.0, 8191.0) as u16) << 3;
                v | CNVR | if over { reg::BUS_OVF } else { 0 }
            }
            CURRENT => (i32::from(shunt) * i32::from(self.calibration) / 4096) as i16 as u16,
            POWER => {
                let current = i32::from(shunt) * i32::from(self.calibration) / 4096;
                let bus = i32::from(self.register(reg::BUS_V) >> 3);
                (current.abs() * bus / 5000) as u16
            }
            CALIBRATION => self.calibration,
            _ => 0,
        }
    }

    fn nack(&self) -> Result<(), ErrorKind> {
        if self.nack {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        }
        Ok(())
    }

    /// The pointer, then optionally a 16-bit big-endian value for it.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), ErrorKind> {
        self.nack()?;
        match *bytes {
            [p] => self.ptr = p,
            [p, hi, lo] => {
                self.ptr = p;
                let v = u16::from_be_bytes([hi, lo]);
                match p {
                    reg::CONFIG if v & reg::RESET != 0 => {
                        self.config = reg::CONFIG_POR;
                        self.calibration = 0;
                    }
                    reg::CONFIG => self.config = v,
                    // The LSB of CALIBRATION is always 0.
                    CALIBRATION => self.calibration = v & !1,
                    _ => return Err(ErrorKind::Other),
                }
            }
            _ => return Err(ErrorKind::Other),
        }
        Ok(())
    }

    pub fn read(&mut self, buf: &mut [u8]) -> Result<(), ErrorKind> {
        self.nack()?;
        let v = self.register(self.ptr).to_be_bytes();
        for (i, b) in buf.iter_mut().enumerate() {
            *b = v.get(i).copied().unwrap_or(0);
        }
        Ok(())
    }
}
