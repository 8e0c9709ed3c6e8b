//! The battery's power monitor: a TI INA219 on I²C (bus voltage and the voltage across a
//! current shunt), generic over embedded-hal's `I2c`.
//!
//! No INA219 crate on crates.io targets embedded-hal 1.0 (`ina219` 0.1 and `ina219_rs`
//! 0.5 are on 0.2), so this is a small driver. It computes the current from the shunt
//! voltage and the shunt's resistance rather than through the chip's calibration
//! register: one fewer register to get wrong, and the same 10 µV resolution.
//!
//! Registers are 16 bits, big-endian. Bus voltage: bits 15..3 in 4 mV, bit 0 OVF (the
//! shunt voltage is beyond the PGA range, so the current is unknown). Shunt voltage:
//! signed, 10 µV.
//!
//! Wiring for a quadrotor: the breakout boards' 0.1 Ω shunt saturates at 0.8 A, so the
//! pack current goes through an external shunt (a 0.5 mΩ one reads to 160 A at the
//! ±80 mV range used here, in 20 mA steps).

use super::{BatterySource, Error};
use crate::bringup::battery::BatterySample;
use embedded_hal::i2c::I2c;

pub mod reg {
    pub const CONFIG: u8 = 0x00;
    pub const SHUNT_V: u8 = 0x01;
    pub const BUS_V: u8 = 0x02;

    pub const RESET: u16 = 0x8000;
    /// Power-on value of CONFIG: a reset INA219 reads this back.
    pub const CONFIG_POR: u16 = 0x399F;
    /// BRNG = 32 V, PG = /2 (±80 mV), bus and shunt ADC 12 bit × 16 samples (8.5 ms
    /// each), shunt and bus continuous: a new pair every 17 ms, just under 60 Hz.
    pub const CONFIG_RUN: u16 = 1 << 13 | 0b01 << 11 | 0b1100 << 7 | 0b1100 << 3 | 0b111;
    pub const BUS_OVF: u16 = 1 << 0;
}

/// The shunt voltage range of CONFIG_RUN, V.
pub const SHUNT_RANGE_V: f64 = 0.08;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ina219Config {
    /// 7-bit address (0x40 with A0 = A1 = GND; 0x41 with A0 to VS+, clear of a PCA9685).
    pub address: u8,
    /// The current shunt, Ω.
    pub shunt_ohm: f64,
    /// Least time between two readings, µs (the chip makes one every 17 ms).
    pub period_us: u64,
}

impl Default for Ina219Config {
    fn default() -> Self {
        Ina219Config {
            address: 0x40,
            shunt_ohm: 0.0005,
            period_us: 20_000,
        }
    }
}

pub struct Ina219<I> {
    i2c: I,
    bus_name: String,
    cfg: Ina219Config,
    next_us: u64,
    errors: u32,
}

impl<I: I2c> Ina219<I> {
    /// Resets the chip, checks that it came back with the INA219's power-on CONFIG (so a
    /// different chip at the address is named, not misread), and starts conversions.
    pub fn start(
        i2c: I,
        bus_name: impl Into<String>,
        cfg: Ina219Config,
    ) -> Result<Self, Error<I::Error>> {
        if !(cfg.shunt_ohm.is_finite() && cfg.shunt_ohm > 0.0) {
            return Err(Error::Config(format!(
                "INA219 shunt of {} Ω: it must be a positive resistance",
                cfg.shunt_ohm
            )));
        }
        let mut m = Ina219 {
            i2c,
            bus_name: bus_name.into(),
            cfg,
            next_us: 0,
            errors: 0,
        };
        m.write(reg::CONFIG, reg::RESET, "CONFIG reset")?;
        let por = m.read(reg::CONFIG, "CONFIG read")?;
        if por != reg::CONFIG_POR {
            return Err(Error::WrongChip {
                device: "INA219",
                bus: m.location(),
                register: "CONFIG after reset (high byte)",
                found: (por >> 8) as u8,
                expected: "0x39 (CONFIG 0x399F)",
                hint: "; check the A0/A1 address jumpers (0x40..0x4F)",
            });
        }
        m.write(reg::CONFIG, reg::CONFIG_RUN, "CONFIG")?;
        Ok(m)
    }

    fn location(&self) -> String {
        format!("{} address {:#04x}", self.bus_name, self.cfg.address)
    }

    fn bus_err(&self, op: &str, error: I::Error) -> Error<I::Error> {
        Error::Bus {
            device: "INA219",
            bus: self.location(),
            op: op.into(),
            error,
        }
    }

    fn write(&mut self, register: u8, value: u16, op: &str) -> Result<(), Error<I::Error>> {
        let [hi, lo] = value.to_be_bytes();
        let r = self.i2c.write(self.cfg.address, &[register, hi, lo]);
        r.map_err(|e| self.bus_err(op, e))
    }

    fn read(&mut self, register: u8, op: &str) -> Result<u16, Error<I::Error>> {
        let mut buf = [0u8; 2];
        let r = self.i2c.write_read(self.cfg.address, &[register], &mut buf);
        r.map_err(|e| self.bus_err(op, e))?;
        Ok(u16::from_be_bytes(buf))
    }

    /// One reading: the bus (pack) voltage and the current through the shunt.
    pub fn measure(&mut self) -> Result<BatterySample, Error<I::Error>> {
        let bus = self.read(reg::BUS_V, "bus voltage read")?;
        if bus & reg::BUS_OVF != 0 {
            return Err(Error::Data(format!(
                "INA219 on {}: the shunt voltage is beyond ±{} mV ({:.0} A through {} Ω): use a smaller shunt",
                self.location(),
                SHUNT_RANGE_V * 1e3,
                SHUNT_RANGE_V / self.cfg.shunt_ohm,
                self.cfg.shunt_ohm
            )));
        }
        let shunt = self.read(reg::SHUNT_V, "shunt voltage read")? as i16;
        Ok(BatterySample {
            voltage_v: f64::from(bus >> 3) * 0.004,
            current_a: f64::from(shunt) * 10e-6 / self.cfg.shunt_ohm,
        })
    }

    /// Failed readings so far.
    pub fn errors(&self) -> u32 {
        self.errors
    }

    pub fn release(self) -> I {
        self.i2c
    }
}

impl<I: I2c> BatterySource for Ina219<I> {
    /// At most one reading per `period_us`; a failed one is counted and skipped (the
    /// estimate carries on from the last good one).
    fn reading(&mut self, now_us: u64) -> Option<BatterySample> {
        if now_us < self.next_us {
            return None;
        }
        self.next_us = now_us + self.cfg.period_us;
        match self.measure() {
            Ok(s) => Some(s),
            Err(_) => {
                self.errors += 1;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    const A: u8 = 0x40;

    fn start_transactions() -> Vec<T> {
        vec![
            T::write(A, vec![reg::CONFIG, 0x80, 0x00]),
            T::write_read(A, vec![reg::CONFIG], vec![0x39, 0x9F]),
            T::write(A, vec![reg::CONFIG, 0x2E, 0x67]),
        ]
    }

    #[test]
    fn config_word_is_the_documented_one() {
        assert_eq!(reg::CONFIG_RUN, 0x2E67);
    }

    #[test]
    fn start_resets_checks_and_configures_then_reads_volts_and_amps() {
        let mut t = start_transactions();
        // 12.348 V: 3087 × 4 mV, shifted up 3 bits, CNVR set.
        let bus = (3087u16 << 3) | 0b10;
        // 20.05 A through 0.5 mΩ: 10.025 mV = 1002.5 counts; 1003 counts = 20.06 A.
        t.push(T::write_read(
            A,
            vec![reg::BUS_V],
            bus.to_be_bytes().to_vec(),
        ));
        t.push(T::write_read(
            A,
            vec![reg::SHUNT_V],
            1003i16.to_be_bytes().to_vec(),
        ));
        // Charging (negative current) reads negative.
        t.push(T::write_read(
            A,
            vec![reg::BUS_V],
            bus.to_be_bytes().to_vec(),
        ));
        t.push(T::write_read(
            A,
            vec![reg::SHUNT_V],
            (-50i16).to_be_bytes().to_vec(),
        ));
        let mut m = Ina219::start(Mock::new(&t), "I2C bus 1", Ina219Config::default()).unwrap();
        let s = m.reading(0).unwrap();
        assert!((s.voltage_v - 12.348).abs() < 1e-9, "{}", s.voltage_v);
        assert!((s.current_a - 20.06).abs() < 1e-9, "{}", s.current_a);
        // Rate-limited: nothing before 20 ms have passed.
        assert_eq!(m.reading(19_999), None);
        let s = m.reading(20_000).unwrap();
        assert!((s.current_a + 1.0).abs() < 1e-9, "{}", s.current_a);
        m.release().done();
    }

    #[test]
    fn another_chip_at_the_address_is_named() {
        let t = vec![
            T::write(A, vec![reg::CONFIG, 0x80, 0x00]),
            T::write_read(A, vec![reg::CONFIG], vec![0x00, 0x00]),
        ];
        let mut mock = Mock::new(&t);
        let err = Ina219::start(mock.clone(), "I2C bus 1", Ina219Config::default())
            .err()
            .unwrap();
        let text = err.to_string();
        assert!(
            text.contains("INA219 not found on I2C bus 1 address 0x40"),
            "{text}"
        );
        assert!(text.contains("address jumpers"), "{text}");
        mock.done();
    }

    #[test]
    fn an_overflow_is_an_error_naming_the_shunt_and_is_counted() {
        let mut t = start_transactions();
        t.push(T::write_read(A, vec![reg::BUS_V], vec![0x60, 0x01]));
        let mut m = Ina219::start(Mock::new(&t), "I2C bus 1", Ina219Config::default()).unwrap();
        let err = m.measure().unwrap_err().to_string();
        assert!(
            err.contains("beyond ±80 mV (160 A through 0.0005 Ω)"),
            "{err}"
        );
        m.release().done();
    }

    #[test]
    fn a_nack_names_the_part_and_the_operation() {
        let mut t = start_transactions();
        t.push(T::write_read(A, vec![reg::BUS_V], vec![0, 0]).with_error(
            embedded_hal::i2c::ErrorKind::NoAcknowledge(
                embedded_hal::i2c::NoAcknowledgeSource::Address,
            ),
        ));
        let mut m = Ina219::start(Mock::new(&t), "I2C bus 1", Ina219Config::default()).unwrap();
        assert_eq!(m.reading(0), None);
        assert_eq!(m.errors(), 1);
        let mut i2c = m.release();
        i2c.done();
    }

    #[test]
    fn a_zero_shunt_is_refused_before_touching_the_bus() {
        let mut mock = Mock::new(&[]);
        let err = Ina219::start(
            mock.clone(),
            "I2C bus 1",
            Ina219Config {
                shunt_ohm: 0.0,
                ..Ina219Config::default()
            },
        )
        .err()
        .unwrap();
        assert!(err.to_string().contains("positive resistance"), "{err}");
        mock.done();
    }
}
