//! rppal adapters: embedded-hal 1.0 `I2c` and `SpiDevice` over rppal's buses, edge
//! capture into the pulse decoders, and the two motor outputs. Only this and `backend`
//! need the `pi` feature.

use crate::hal::pulse::{feed, SharedPulse};
use crate::hal::{esc_clamp_us, BusText, HalError, Motors};
use crate::types::Actuators;
use embedded_hal::i2c::{
    ErrorKind as I2cErrorKind, ErrorType as I2cErrorType, I2c, Operation as I2cOperation,
};
use embedded_hal::spi::{
    ErrorKind as SpiErrorKind, ErrorType as SpiErrorType, Operation as SpiOperation, SpiDevice,
};
use rppal::gpio::{Event, Gpio, InputPin, OutputPin, Trigger};
use std::time::Duration;

/// An rppal error carried through embedded-hal.
#[derive(Debug)]
pub struct PiBusError(pub String);

impl embedded_hal::i2c::Error for PiBusError {
    fn kind(&self) -> I2cErrorKind {
        I2cErrorKind::Other
    }
}

impl embedded_hal::spi::Error for PiBusError {
    fn kind(&self) -> SpiErrorKind {
        SpiErrorKind::Other
    }
}

fn err(e: impl std::fmt::Display) -> PiBusError {
    PiBusError(e.to_string())
}

/// `/dev/i2c-N` as an embedded-hal `I2c`. `write_read` is one I2C_RDWR ioctl with a
/// repeated start (rppal's own embedded-hal impl does a write and a read as two
/// transfers with a STOP between).
pub struct PiI2c {
    i2c: rppal::i2c::I2c,
    address: Option<u8>,
}

impl PiI2c {
    pub fn open(bus: u8) -> Result<Self, HalError> {
        let i2c = rppal::i2c::I2c::with_bus(bus).map_err(|e| HalError::Config(format!("cannot open I2C bus {bus} (/dev/i2c-{bus}): {e}; enable it with dtparam=i2c_arm=on")))?;
        Ok(PiI2c { i2c, address: None })
    }

    /// The bus clock from the device tree, Hz, if the kernel says.
    pub fn clock_hz(&self) -> Option<u32> {
        self.i2c.clock_speed().ok()
    }

    fn select(&mut self, address: u8) -> Result<(), PiBusError> {
        if self.address != Some(address) {
            self.i2c
                .set_slave_address(u16::from(address))
                .map_err(err)?;
            self.address = Some(address);
        }
        Ok(())
    }
}

impl I2cErrorType for PiI2c {
    type Error = PiBusError;
}

impl I2c for PiI2c {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [I2cOperation<'_>],
    ) -> Result<(), PiBusError> {
        self.select(address)?;
        for op in operations {
            match op {
                I2cOperation::Read(buf) => {
                    self.i2c.read(buf).map_err(err)?;
                }
                I2cOperation::Write(buf) => {
                    self.i2c.write(buf).map_err(err)?;
                }
            }
        }
        Ok(())
    }

    fn write_read(&mut self, address: u8, write: &[u8], read: &mut [u8]) -> Result<(), PiBusError> {
        self.select(address)?;
        self.i2c.write_read(write, read).map_err(err)
    }
}

/// One chip select of `/dev/spidevB.C` at a fixed clock, as an embedded-hal `SpiDevice`.
/// Open two on the same chip select for two clocks: every transfer names its own speed.
pub struct PiSpiDevice {
    spi: rppal::spi::Spi,
    clock_hz: u32,
}

impl PiSpiDevice {
    /// MPU-9250: SPI mode 0 (or 3), MSB first.
    pub fn open(bus: u8, chip_select: u8, clock_hz: u32) -> Result<Self, HalError> {
        Self::open_mode(bus, chip_select, clock_hz, rppal::spi::Mode::Mode0)
    }

    /// A chip select in another SPI mode (the PMW3901 is mode 3).
    pub fn open_mode(
        bus: u8,
        chip_select: u8,
        clock_hz: u32,
        mode: rppal::spi::Mode,
    ) -> Result<Self, HalError> {
        use rppal::spi::{Bus, SlaveSelect, Spi};
        let b = match bus {
            0 => Bus::Spi0,
            1 => Bus::Spi1,
            _ => {
                return Err(HalError::Config(format!(
                    "SPI bus {bus}: the Pi 3 header has SPI0 and SPI1"
                )))
            }
        };
        let ss = match chip_select {
            0 => SlaveSelect::Ss0,
            1 => SlaveSelect::Ss1,
            2 => SlaveSelect::Ss2,
            _ => {
                return Err(HalError::Config(format!(
                    "SPI chip select {chip_select}: 0, 1 or 2"
                )))
            }
        };
        let spi = Spi::new(b, ss, clock_hz, mode)
            .map_err(|e| HalError::Config(format!("cannot open SPI{bus} CE{chip_select} (/dev/spidev{bus}.{chip_select}): {e}; enable it with dtparam=spi=on")))?;
        Ok(PiSpiDevice { spi, clock_hz })
    }
}

impl SpiErrorType for PiSpiDevice {
    type Error = PiBusError;
}

impl SpiDevice for PiSpiDevice {
    fn transaction(&mut self, operations: &mut [SpiOperation<'_, u8>]) -> Result<(), PiBusError> {
        use rppal::spi::Segment;
        let hz = self.clock_hz;
        // The driver only issues [Write] and [Write, Read]; those go out in one ioctl
        // without allocating. Anything else goes segment by segment.
        match operations {
            [SpiOperation::Write(w)] => self
                .spi
                .transfer_segments(&[Segment::with_settings(None, Some(w), hz, 0, 8, false)])
                .map_err(err),
            [SpiOperation::Write(w), SpiOperation::Read(r)] => self
                .spi
                .transfer_segments(&[
                    Segment::with_settings(None, Some(w), hz, 0, 8, false),
                    Segment::with_settings(Some(r), None, hz, 0, 8, false),
                ])
                .map_err(err),
            // The PMW3901's register access: a pause after the address or the write, with
            // the chip select held (spidev's per-transfer delay).
            [SpiOperation::Write(w), SpiOperation::DelayNs(ns), SpiOperation::Read(r)] => self
                .spi
                .transfer_segments(&[
                    Segment::with_settings(None, Some(w), hz, delay_us(*ns), 8, false),
                    Segment::with_settings(Some(r), None, hz, 0, 8, false),
                ])
                .map_err(err),
            [SpiOperation::Write(w), SpiOperation::DelayNs(ns)] => self
                .spi
                .transfer_segments(&[Segment::with_settings(
                    None,
                    Some(w),
                    hz,
                    delay_us(*ns),
                    8,
                    false,
                )])
                .map_err(err),
            ops => {
                let mut segments = Vec::with_capacity(ops.len());
                let mut copies: Vec<Vec<u8>> = Vec::new();
                for op in ops.iter() {
                    if let SpiOperation::TransferInPlace(buf) = op {
                        copies.push(buf.to_vec());
                    }
                }
                let mut copy_iter = copies.iter();
                for op in ops.iter_mut() {
                    segments.push(match op {
                        SpiOperation::Read(r) => {
                            Segment::with_settings(Some(r), None, hz, 0, 8, false)
                        }
                        SpiOperation::Write(w) => {
                            Segment::with_settings(None, Some(w), hz, 0, 8, false)
                        }
                        SpiOperation::Transfer(r, w) => {
                            Segment::with_settings(Some(r), Some(w), hz, 0, 8, false)
                        }
                        SpiOperation::TransferInPlace(buf) => Segment::with_settings(
                            Some(buf),
                            Some(copy_iter.next().expect("copied above")),
                            hz,
                            0,
                            8,
                            false,
                        ),
                        SpiOperation::DelayNs(ns) => Segment::with_settings(
                            None,
                            None,
                            hz,
                            (*ns / 1000).min(u32::from(u16::MAX)) as u16,
                            8,
                            false,
                        ),
                    });
                }
                self.spi.transfer_segments(&segments).map_err(err)
            }
        }
    }
}

/// A pause in ns as spidev's delay in whole µs, rounded up.
fn delay_us(ns: u32) -> u16 {
    ns.div_ceil(1000).min(u32::from(u16::MAX)) as u16
}

/// A serial port (`/dev/serial0`, `/dev/ttyACM0`) for the GPS, 8N1, reads waiting at most
/// 100 ms.
pub struct PiUart {
    uart: rppal::uart::Uart,
    device: String,
}

impl PiUart {
    pub fn open(device: &str, baud: u32) -> Result<Self, HalError> {
        let mut uart = rppal::uart::Uart::with_path(device, baud, rppal::uart::Parity::None, 8, 1)
            .map_err(|e| {
                HalError::Config(format!(
                    "cannot open {device}: {e}; for the header UART enable it (enable_uart=1, dtoverlay=disable-bt on a Pi 3) and turn the serial console off"
                ))
            })?;
        uart.set_read_mode(0, Duration::from_millis(100))
            .and_then(|_| uart.set_write_mode(true))
            .map_err(|e| HalError::Config(format!("{device}: cannot set its read mode: {e}")))?;
        Ok(PiUart {
            uart,
            device: device.to_string(),
        })
    }

    fn bus_err(&self, op: &str, e: impl std::fmt::Display) -> HalError {
        HalError::Bus {
            device: "GPS",
            bus: self.device.clone(),
            op: op.into(),
            error: BusText(e.to_string()),
        }
    }
}

impl crate::hal::gps::GpsPort for PiUart {
    fn set_baud(&mut self, baud: u32) -> Result<(), HalError> {
        // What was written at the old rate leaves at the old rate.
        self.uart.drain().map_err(|e| self.bus_err("drain", e))?;
        self.uart
            .set_baud_rate(baud)
            .map_err(|e| self.bus_err(&format!("set {baud} baud"), e))
    }

    fn write_all(&mut self, mut bytes: &[u8]) -> Result<(), HalError> {
        while !bytes.is_empty() {
            let n = self
                .uart
                .write(bytes)
                .map_err(|e| self.bus_err("write", e))?;
            if n == 0 {
                return Err(self.bus_err("write", "the port took no bytes"));
            }
            bytes = &bytes[n..];
        }
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8]) -> Result<usize, HalError> {
        self.uart.read(buf).map_err(|e| self.bus_err("read", e))
    }
}

/// Listens to both edges of `pin` and feeds their kernel timestamps into `pulse`. The
/// returned pin must be kept: dropping it stops the interrupt thread.
pub fn capture_edges(
    gpio: &Gpio,
    pin: u8,
    what: &str,
    pulse: SharedPulse,
) -> Result<InputPin, HalError> {
    let mut input = gpio
        .get(pin)
        .map_err(|e| HalError::Config(format!("GPIO {pin} ({what}): {e}")))?
        .into_input();
    let mut last_seq: Option<u32> = None;
    input
        .set_async_interrupt(Trigger::Both, None, move |ev: Event| {
            // A gap in the per-line sequence number means the kernel dropped edges.
            let lost = last_seq.is_some_and(|s| ev.seqno != s.wrapping_add(1));
            last_seq = Some(ev.seqno);
            feed(
                &pulse,
                ev.trigger == Trigger::RisingEdge,
                ev.timestamp.as_micros() as u64,
                lost,
            );
        })
        .map_err(|e| {
            HalError::Config(format!("GPIO {pin} ({what}): cannot watch its edges: {e}"))
        })?;
    Ok(input)
}

/// An rppal output pin as embedded-hal 1.0's `OutputPin` (rppal's own needs its `hal`
/// feature), for the PCA9685's OE line.
pub struct PiOutput(pub OutputPin);

impl embedded_hal::digital::ErrorType for PiOutput {
    type Error = core::convert::Infallible;
}

impl embedded_hal::digital::OutputPin for PiOutput {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.0.set_low();
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.0.set_high();
        Ok(())
    }
}

/// ESC frame period, µs (400 Hz).
const ESC_PERIOD_US: u64 = 2500;

/// Software-timed PWM on four GPIOs (rppal soft PWM: one thread per pin). Kept for the
/// report's wiring; its jitter is the scheduler's (see pca9685.rs).
pub struct SoftPwmMotors {
    pins: Vec<OutputPin>,
}

impl SoftPwmMotors {
    pub fn open(gpio: &Gpio, pins: [u8; 4]) -> Result<Self, HalError> {
        let mut out = Vec::with_capacity(4);
        for (i, p) in pins.iter().enumerate() {
            let pin = gpio
                .get(*p)
                .map_err(|e| HalError::Config(format!("GPIO {p} (motor {}): {e}", i + 1)))?
                .into_output_low();
            out.push(pin);
        }
        let mut m = SoftPwmMotors { pins: out };
        m.write_us([Actuators::OFF_US; 4])?;
        Ok(m)
    }
}

impl Motors for SoftPwmMotors {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        for (pin, pw) in self.pins.iter_mut().zip(pw_us) {
            let width = Duration::from_nanos((esc_clamp_us(pw) * 1000.0) as u64);
            let n = pin.pin();
            pin.set_pwm(Duration::from_micros(ESC_PERIOD_US), width)
                .map_err(|e| HalError::Bus {
                    device: "soft PWM",
                    bus: format!("GPIO {n}"),
                    op: "set pulse width".into(),
                    error: BusText(e.to_string()),
                })?;
        }
        Ok(())
    }

    fn off(&mut self) {
        for pin in &mut self.pins {
            let _ = pin.set_pwm(
                Duration::from_micros(ESC_PERIOD_US),
                Duration::from_micros(Actuators::OFF_US as u64),
            );
        }
    }
}
