//! How the MPU-9250 driver reaches its two chips: a small register-bus trait with an I²C
//! and an SPI implementation over embedded-hal 1.0's `I2c` and `SpiDevice`.
//!
//! - I²C (the report's wiring): the MPU-9250 at 0x68 (0x69 with AD0 high) and, once the
//!   MPU-9250's bypass is open, the AK8963 magnetometer directly at 0x0C on the same bus.
//!   At 400 kHz a 14-byte burst takes ~0.38 ms, so about 2.6 kHz of reads at best; the
//!   report raised the bus to an out-of-spec 600 kHz to reach a 1 kHz loop.
//! - SPI (the report's recommendation): registers at ≤ 1 MHz, sensor-data bursts at up to
//!   20 MHz (datasheet limits), read bit 0x80. The AK8963 is not on the SPI bus: it is
//!   reached through the MPU-9250's own I²C master (slave 4 for set-up, slave 0 copying
//!   ST1..ST2 into EXT_SENS_DATA every sample).

use super::mpu9250_regs::{ak, reg};
use super::Error;
use embedded_hal::delay::DelayNs;
use embedded_hal::i2c::I2c;
use embedded_hal::spi::{Operation, SpiDevice};

/// Register access to the MPU-9250 and its AK8963.
pub trait ImuBus {
    /// The bus's own error (`I2c::Error`, `SpiDevice::Error`), kept in [`Error::Bus`].
    type Error: core::fmt::Debug;
    /// Where the MPU-9250 is, for error messages ("I2C bus 1 address 0x68").
    fn mpu_location(&self) -> String;
    /// Where the AK8963 is reached.
    fn mag_location(&self) -> String;
    fn write(&mut self, reg: u8, value: u8) -> Result<(), Error<Self::Error>>;
    fn read(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<Self::Error>>;
    /// A sensor-data burst; SPI clocks these faster than register access.
    fn read_data(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<Self::Error>> {
        self.read(reg, buf)
    }
    /// Right after the reset: SPI disables the MPU-9250's I²C slave interface.
    fn after_reset(&mut self) -> Result<(), Error<Self::Error>> {
        Ok(())
    }
    /// Makes the AK8963 reachable: I²C opens the bypass (INT_PIN_CFG |= 0x02); SPI starts
    /// the MPU-9250's I²C master.
    fn mag_enable(&mut self, delay: &mut dyn DelayNs) -> Result<(), Error<Self::Error>>;
    fn mag_write(
        &mut self,
        reg: u8,
        value: u8,
        delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>>;
    fn mag_read(
        &mut self,
        reg: u8,
        buf: &mut [u8],
        delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>>;
    /// After the AK8963 is configured: SPI points slave 0 at ST1..ST2.
    fn mag_stream_start(&mut self) -> Result<(), Error<Self::Error>> {
        Ok(())
    }
    /// The latest ST1, HXL..HZH, ST2 (8 bytes).
    fn mag_stream_read(&mut self, buf: &mut [u8; 8]) -> Result<(), Error<Self::Error>>;
}

fn bus_error<E>(device: &'static str, bus: String, op: String, error: E) -> Error<E> {
    Error::Bus {
        device,
        bus,
        op,
        error,
    }
}

/// The MPU-9250 on I²C, with the AK8963 behind the bypass on the same bus.
pub struct I2cImuBus<I> {
    i2c: I,
    bus_name: String,
    mpu_address: u8,
}

impl<I: I2c> I2cImuBus<I> {
    /// `bus_name` names the bus in errors ("I2C bus 1"); `mpu_address` is 0x68 or 0x69.
    pub fn new(i2c: I, bus_name: impl Into<String>, mpu_address: u8) -> Self {
        I2cImuBus {
            i2c,
            bus_name: bus_name.into(),
            mpu_address,
        }
    }

    pub fn release(self) -> I {
        self.i2c
    }

    fn mpu_err(&self, op: String, e: I::Error) -> Error<I::Error> {
        bus_error("MPU-9250", self.mpu_location(), op, e)
    }

    fn mag_err(&self, op: String, e: I::Error) -> Error<I::Error> {
        bus_error("AK8963", self.mag_location(), op, e)
    }
}

impl<I: I2c> ImuBus for I2cImuBus<I> {
    type Error = I::Error;

    fn mpu_location(&self) -> String {
        format!("{} address {:#04x}", self.bus_name, self.mpu_address)
    }

    fn mag_location(&self) -> String {
        format!(
            "{} address {:#04x} (MPU-9250 bypass)",
            self.bus_name,
            ak::ADDRESS
        )
    }

    fn write(&mut self, reg: u8, value: u8) -> Result<(), Error<Self::Error>> {
        let addr = self.mpu_address;
        self.i2c
            .write(addr, &[reg, value])
            .map_err(|e| self.mpu_err(format!("write {value:#04x} to register {reg:#04x}"), e))
    }

    fn read(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<Self::Error>> {
        let addr = self.mpu_address;
        let n = buf.len();
        self.i2c
            .write_read(addr, &[reg], buf)
            .map_err(|e| self.mpu_err(format!("read {n} bytes from register {reg:#04x}"), e))
    }

    fn mag_enable(&mut self, _delay: &mut dyn DelayNs) -> Result<(), Error<Self::Error>> {
        // The report's sequence: read INT_PIN_CFG, set BYPASS_EN, write it back.
        let mut cfg = [0u8];
        self.read(reg::INT_PIN_CFG, &mut cfg)?;
        self.write(reg::INT_PIN_CFG, cfg[0] | reg::BYPASS_EN)
    }

    fn mag_write(
        &mut self,
        reg: u8,
        value: u8,
        _delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>> {
        self.i2c
            .write(ak::ADDRESS, &[reg, value])
            .map_err(|e| self.mag_err(format!("write {value:#04x} to register {reg:#04x}"), e))
    }

    fn mag_read(
        &mut self,
        reg: u8,
        buf: &mut [u8],
        _delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>> {
        let n = buf.len();
        self.i2c
            .write_read(ak::ADDRESS, &[reg], buf)
            .map_err(|e| self.mag_err(format!("read {n} bytes from register {reg:#04x}"), e))
    }

    fn mag_stream_read(&mut self, buf: &mut [u8; 8]) -> Result<(), Error<Self::Error>> {
        self.i2c
            .write_read(ak::ADDRESS, &[ak::ST1], buf)
            .map_err(|e| self.mag_err("read ST1..ST2".into(), e))
    }
}

/// The MPU-9250 on SPI: `registers` at ≤ 1 MHz, optional `data` (the same chip select)
/// at up to 20 MHz for sensor bursts.
pub struct SpiImuBus<D> {
    registers: D,
    data: Option<D>,
    bus_name: String,
}

/// Polls of I2C_MST_STATUS, 1 ms apart, before a slave-4 transfer counts as failed; the
/// I²C master runs once per sample (1 ms), so two are usually enough.
const SLV4_POLLS: usize = 10;

impl<D: SpiDevice> SpiImuBus<D> {
    /// `bus_name` names the bus in errors ("SPI0 CE0").
    pub fn new(registers: D, bus_name: impl Into<String>) -> Self {
        SpiImuBus {
            registers,
            data: None,
            bus_name: bus_name.into(),
        }
    }

    /// Sensor-data bursts go through `data`, a handle on the same chip at a faster clock.
    pub fn with_data_device(mut self, data: D) -> Self {
        self.data = Some(data);
        self
    }

    fn err(&self, op: String, e: D::Error) -> Error<D::Error> {
        bus_error("MPU-9250", self.mpu_location(), op, e)
    }

    /// One single-byte transfer through the MPU-9250's I²C master slave 4.
    fn slv4(
        &mut self,
        address: u8,
        reg: u8,
        out: Option<u8>,
        delay: &mut dyn DelayNs,
    ) -> Result<u8, Error<D::Error>> {
        self.write(reg::I2C_SLV4_ADDR, address)?;
        self.write(reg::I2C_SLV4_REG, reg)?;
        if let Some(v) = out {
            self.write(reg::I2C_SLV4_DO, v)?;
        }
        self.write(reg::I2C_SLV4_CTRL, reg::I2C_SLV_EN)?;
        for _ in 0..SLV4_POLLS {
            delay.delay_ms(1);
            let mut status = [0u8];
            self.read(reg::I2C_MST_STATUS, &mut status)?;
            if status[0] & reg::I2C_SLV4_NACK != 0 {
                return Err(Error::Relay {
                    device: "AK8963",
                    bus: self.mag_location(),
                    op: format!("register {reg:#04x}"),
                    why: "no acknowledge (I2C_SLV4_NACK)",
                });
            }
            if status[0] & reg::I2C_SLV4_DONE != 0 {
                let mut di = [0u8];
                self.read(reg::I2C_SLV4_DI, &mut di)?;
                return Ok(di[0]);
            }
        }
        Err(Error::Relay {
            device: "AK8963",
            bus: self.mag_location(),
            op: format!("register {reg:#04x}"),
            why: "I2C master timeout (I2C_SLV4_DONE never set)",
        })
    }
}

impl<D: SpiDevice> ImuBus for SpiImuBus<D> {
    type Error = D::Error;

    fn mpu_location(&self) -> String {
        self.bus_name.clone()
    }

    fn mag_location(&self) -> String {
        format!(
            "the MPU-9250's I2C master (address {:#04x}) behind {}",
            ak::ADDRESS,
            self.bus_name
        )
    }

    fn write(&mut self, reg: u8, value: u8) -> Result<(), Error<Self::Error>> {
        self.registers
            .transaction(&mut [Operation::Write(&[reg & 0x7f, value])])
            .map_err(|e| self.err(format!("write {value:#04x} to register {reg:#04x}"), e))
    }

    fn read(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<Self::Error>> {
        let n = buf.len();
        self.registers
            .transaction(&mut [
                Operation::Write(&[reg | reg::SPI_READ]),
                Operation::Read(buf),
            ])
            .map_err(|e| self.err(format!("read {n} bytes from register {reg:#04x}"), e))
    }

    fn read_data(&mut self, reg: u8, buf: &mut [u8]) -> Result<(), Error<Self::Error>> {
        let n = buf.len();
        let Some(dev) = self.data.as_mut() else {
            return self.read(reg, buf);
        };
        let r = dev.transaction(&mut [
            Operation::Write(&[reg | reg::SPI_READ]),
            Operation::Read(buf),
        ]);
        r.map_err(|e| self.err(format!("read {n} bytes from register {reg:#04x}"), e))
    }

    fn after_reset(&mut self) -> Result<(), Error<Self::Error>> {
        // Without this the chip may take SPI traffic for I²C and drop into I²C mode.
        self.write(reg::USER_CTRL, reg::I2C_IF_DIS)
    }

    fn mag_enable(&mut self, delay: &mut dyn DelayNs) -> Result<(), Error<Self::Error>> {
        self.write(reg::USER_CTRL, reg::I2C_IF_DIS | reg::I2C_MST_EN)?;
        self.write(reg::I2C_MST_CTRL, reg::I2C_MST_400KHZ)?;
        delay.delay_ms(1);
        Ok(())
    }

    fn mag_write(
        &mut self,
        reg: u8,
        value: u8,
        delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>> {
        self.slv4(ak::ADDRESS, reg, Some(value), delay).map(|_| ())
    }

    fn mag_read(
        &mut self,
        reg: u8,
        buf: &mut [u8],
        delay: &mut dyn DelayNs,
    ) -> Result<(), Error<Self::Error>> {
        for (i, b) in buf.iter_mut().enumerate() {
            *b = self.slv4(ak::ADDRESS | reg::I2C_READ, reg + i as u8, None, delay)?;
        }
        Ok(())
    }

    fn mag_stream_start(&mut self) -> Result<(), Error<Self::Error>> {
        self.write(reg::I2C_SLV0_ADDR, ak::ADDRESS | reg::I2C_READ)?;
        self.write(reg::I2C_SLV0_REG, ak::ST1)?;
        self.write(reg::I2C_SLV0_CTRL, reg::I2C_SLV_EN | 8)
    }

    fn mag_stream_read(&mut self, buf: &mut [u8; 8]) -> Result<(), Error<Self::Error>> {
        self.read_data(reg::EXT_SENS_DATA_00, buf)
    }
}
