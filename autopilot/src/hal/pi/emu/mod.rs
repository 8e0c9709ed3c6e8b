//! The Pi's devices emulated at the register level, behind the same embedded-hal 1.0
//! traits rppal gives the drivers (ArduPilot's SITL does this in `SIM_I2C.cpp`): the
//! MPU-9250 with its AK8963, the PCA9685 and its OE pin, the INA219, and the PWM lines of
//! the receiver and the LIDAR as edge timestamps. The unchanged drivers run on them.
//!
//! The models live in the autopilot crate because the drivers run in the autopilot's
//! process and call them on every transfer; sim-bridge only supplies the physics (the
//! lockstep stream's HIL messages) and the faults ([`BoardFault`]).

pub mod edges;
pub mod ina219;
pub mod mpu9250;
pub mod pca9685;

use crate::hal::mpu9250::ak;
use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// A fault on the emulated board, as sim-bridge sends it on the lockstep stream: DEBUG
/// with `ind` = [`BoardFault::code`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoardFault {
    /// `bus imu nack`: the MPU-9250 (and the AK8963 behind it) stop acknowledging.
    ImuNack,
    /// `bus imu stuck`: the MPU-9250 answers with frozen data.
    ImuStuck,
    /// `bus pwm nack`: the PCA9685 stops acknowledging.
    PwmNack,
    /// `lidar silent`: no more edges on the LIDAR's line.
    LidarSilent,
    /// `bus power nack`: the INA219 stops acknowledging.
    PowerNack,
}

impl BoardFault {
    pub const ALL: [BoardFault; 5] = [
        BoardFault::ImuNack,
        BoardFault::ImuStuck,
        BoardFault::PwmNack,
        BoardFault::LidarSilent,
        BoardFault::PowerNack,
    ];

    /// The code on the wire.
    pub fn code(self) -> u8 {
        match self {
            BoardFault::ImuNack => 1,
            BoardFault::ImuStuck => 2,
            BoardFault::PwmNack => 3,
            BoardFault::LidarSilent => 4,
            BoardFault::PowerNack => 5,
        }
    }

    pub fn from_code(code: u8) -> Option<BoardFault> {
        BoardFault::ALL.into_iter().find(|f| f.code() == code)
    }
}

/// Where the chips sit on the emulated I²C bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Addresses {
    pub mpu: u8,
    pub pca: u8,
    pub ina: Option<u8>,
}

/// Every chip on the emulated I²C bus, and the emulated clock, ns.
pub struct Chips {
    pub addresses: Addresses,
    pub mpu: mpu9250::Mpu9250Model,
    pub pca: pca9685::Pca9685Model,
    pub ina: Option<ina219::Ina219Model>,
    pub now_ns: u64,
}

impl Chips {
    pub fn new(addresses: Addresses, ina_shunt_ohm: f64) -> Self {
        Chips {
            addresses,
            mpu: mpu9250::Mpu9250Model::default(),
            pca: pca9685::Pca9685Model::default(),
            ina: addresses
                .ina
                .map(|_| ina219::Ina219Model::new(ina_shunt_ohm)),
            now_ns: 0,
        }
    }

    fn write(&mut self, address: u8, bytes: &[u8]) -> Result<(), ErrorKind> {
        let a = self.addresses;
        match address {
            x if x == a.mpu => self.mpu.write(bytes, self.now_ns),
            x if x == a.pca => self.pca.write(bytes),
            x if Some(x) == a.ina => self.ina.as_mut().map_or(Err(nack()), |i| i.write(bytes)),
            ak::ADDRESS if self.ak_reachable() => self.mpu.ak.write(bytes),
            _ => Err(nack()),
        }
    }

    fn read(&mut self, address: u8, buf: &mut [u8]) -> Result<(), ErrorKind> {
        let a = self.addresses;
        match address {
            x if x == a.mpu => self.mpu.read(buf, self.now_ns),
            x if x == a.pca => self.pca.read(buf),
            x if Some(x) == a.ina => self.ina.as_mut().map_or(Err(nack()), |i| i.read(buf)),
            ak::ADDRESS if self.ak_reachable() => self.mpu.ak.read(buf),
            _ => Err(nack()),
        }
    }

    /// The AK8963 is on the bus only through the MPU-9250's bypass, in the same package.
    fn ak_reachable(&self) -> bool {
        self.mpu.bypass_open() && !self.mpu.nack
    }

    /// Applies a fault from the simulator.
    pub fn apply(&mut self, fault: BoardFault) {
        match fault {
            BoardFault::ImuNack => self.mpu.nack = true,
            BoardFault::ImuStuck => self.mpu.freeze(),
            BoardFault::PwmNack => self.pca.nack = true,
            BoardFault::PowerNack => {
                if let Some(i) = self.ina.as_mut() {
                    i.nack = true;
                }
            }
            // Edges, not a bus: the board glue stops them.
            BoardFault::LidarSilent => {}
        }
    }
}

fn nack() -> ErrorKind {
    ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)
}

/// The shared bus: the drivers, the watchdog thread and the lockstep glue all reach it.
pub type SharedChips = Arc<Mutex<Chips>>;

/// An emulated bus error: the embedded-hal kind, as a real bus reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmuBusError(pub ErrorKind);

impl embedded_hal::i2c::Error for EmuBusError {
    fn kind(&self) -> ErrorKind {
        self.0
    }
}

/// `/dev/i2c-N` on the emulated board: an embedded-hal `I2c` onto [`Chips`]. A transaction
/// is atomic, as the kernel's I2C_RDWR ioctl is.
#[derive(Clone)]
pub struct EmuI2c {
    chips: SharedChips,
}

impl EmuI2c {
    pub fn new(chips: SharedChips) -> Self {
        EmuI2c { chips }
    }
}

impl ErrorType for EmuI2c {
    type Error = EmuBusError;
}

impl I2c for EmuI2c {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), EmuBusError> {
        let mut chips = self.chips.lock().unwrap_or_else(|p| p.into_inner());
        for op in operations {
            match op {
                Operation::Write(bytes) => chips.write(address, bytes),
                Operation::Read(buf) => chips.read(address, buf),
            }
            .map_err(EmuBusError)?;
        }
        Ok(())
    }
}

/// A GPIO output (the PCA9685's OE line): high disables every output.
#[derive(Clone, Default)]
pub struct EmuPin(Arc<AtomicBool>);

impl EmuPin {
    pub fn is_high(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }
}

impl embedded_hal::digital::ErrorType for EmuPin {
    type Error = core::convert::Infallible;
}

impl embedded_hal::digital::OutputPin for EmuPin {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.0.store(false, Ordering::Release);
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.0.store(true, Ordering::Release);
        Ok(())
    }
}

/// The pulses the ESCs see on the four motor channels, µs; `None`: no signal (asleep,
/// full off, or OE high), which an ESC takes as off.
pub fn esc_pulses_us(chips: &Chips, channels: [u8; 4], oe: &EmuPin) -> [Option<f64>; 4] {
    if oe.is_high() {
        return [None; 4];
    }
    channels.map(|c| chips.pca.pulse_us(c))
}

/// `DelayNs` on the emulated clock without sleeping, for start-up sequences run outside
/// the lockstep (unit tests).
#[derive(Clone)]
pub struct EmuClockDelay(pub SharedChips);

impl embedded_hal::delay::DelayNs for EmuClockDelay {
    fn delay_ns(&mut self, ns: u32) {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).now_ns += u64::from(ns);
    }
}

#[cfg(test)]
mod tests;
