//! The hardware layer: traits the flight loop talks to, drivers generic over embedded-hal
//! 1.0 (tested with embedded-hal-mock, no Pi needed), and one backend per target.
//!
//! ```text
//! ImuSource ──► Mounting (q_static) ──┐
//! RcSource (PulseDecoder × 5) ────────┼─► Sensors ─► FlightCore::step ─► Actuators ─► Motors
//! RangeSource (LIDAR PulseDecoder) ───┘
//! ```
//!
//! Everything here except `pi`'s rppal glue builds and is tested without the `pi` feature.

pub mod bus;
pub mod control_loop;
pub mod esc_cal_cli;
pub mod failsafe;
pub mod flow;
pub mod gps;
pub mod gps_local;
pub mod ina219;
pub mod loop_stats;
pub mod mailbox;
pub mod mount;
pub mod mpu9250;
pub mod mpu9250_regs;
pub mod pca9685;
pub mod pi;
pub mod pinmap;
pub mod pmw3901;
pub mod poller;
pub mod pulse;
pub mod rt;
pub mod sim;

pub use control_loop::{FlightLoop, LinkPort, NoLink};
pub use failsafe::{MotorGuard, SharedMotors, Watchdog};
pub use loop_stats::{LoopStats, LoopSummary};
pub use mount::Mounting;
pub use pinmap::PinMap;
pub use pulse::{PulseDecoder, RcDecoder};

use crate::types::{Actuators, ImuSample, PositionFix, RcInput};

/// A hardware failure, with enough context to find the part: the bus, the address and
/// what was being done. `E` is the bus's own error (the driver's `I2c::Error` or
/// `SpiDevice::Error`), kept so a caller can match on its kind, as eldruin's drivers do;
/// [`HalError`] carries it as text, for the traits the loop holds as `dyn`.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Error<E> {
    /// A transfer failed (NACK, arbitration loss, I/O error).
    #[error("{device} on {bus}: {op} failed: {error:?}")]
    Bus {
        device: &'static str,
        bus: String,
        op: String,
        error: E,
    },
    /// A transfer the chip's own I²C master made for us failed (the AK8963 behind the
    /// MPU-9250 on SPI): the bus to us worked, so there is no `E`.
    #[error("{device} on {bus}: {op} failed: {why:?}")]
    Relay {
        device: &'static str,
        bus: String,
        op: String,
        why: &'static str,
    },
    /// The chip at that address is not the one we drive.
    #[error(
        "{device} not found on {bus}: {register} read {found:#04x}, expected {expected}{hint}"
    )]
    WrongChip {
        device: &'static str,
        bus: String,
        register: &'static str,
        found: u8,
        expected: &'static str,
        hint: &'static str,
    },
    /// The hardware answered but the data is unusable (moved during calibration, overflow).
    #[error("{0}")]
    Data(String),
    /// A setting the hardware cannot do.
    #[error("{0}")]
    Config(String),
}

/// A driver error whose bus error is text: what the backend-independent traits
/// ([`ImuSource`], [`Motors`], [`BatterySource`]) return.
pub type HalError = Error<BusText>;

/// A bus error as the text its `Debug` gave; it prints as that text, so an erased error
/// reads exactly as the typed one did.
#[derive(Clone, PartialEq, Eq)]
pub struct BusText(pub String);

impl core::fmt::Debug for BusText {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A check that touches no bus (a setting out of range) fails with this.
pub type ConfigError = Error<core::convert::Infallible>;

impl<E> Error<E> {
    /// The same failure with the bus error turned by `f`; every other variant as it is.
    fn map_bus<F>(self, f: impl FnOnce(E) -> F) -> Error<F> {
        match self {
            Error::Bus {
                device,
                bus,
                op,
                error,
            } => Error::Bus {
                device,
                bus,
                op,
                error: f(error),
            },
            Error::Relay {
                device,
                bus,
                op,
                why,
            } => Error::Relay {
                device,
                bus,
                op,
                why,
            },
            Error::WrongChip {
                device,
                bus,
                register,
                found,
                expected,
                hint,
            } => Error::WrongChip {
                device,
                bus,
                register,
                found,
                expected,
                hint,
            },
            Error::Data(s) => Error::Data(s),
            Error::Config(s) => Error::Config(s),
        }
    }
}

impl ConfigError {
    /// The same failure as any driver's error, which has a bus error it can never hold.
    pub fn widen<E>(self) -> Error<E> {
        self.map_bus(|never| match never {})
    }
}

impl<E: core::fmt::Debug> Error<E> {
    /// The same failure with the bus error as text, for the `dyn` traits.
    pub fn erase(self) -> HalError {
        self.map_bus(|error| BusText(format!("{error:?}")))
    }
}

/// Which sensors or outputs misbehaved, for SYS_STATUS and STATUSTEXT. RC_LOST and
/// LIDAR_LOST follow the present state; the other bits latch until [`Health::clear`];
/// counters only grow.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Health {
    pub flags: u32,
    /// Accel/gyro reads that failed.
    pub imu_errors: u32,
    /// Magnetometer reads that failed or overflowed.
    pub mag_errors: u32,
    /// Motor writes that failed.
    pub motor_errors: u32,
}

impl Health {
    /// The accel/gyro read failed: the tick got no IMU sample.
    pub const IMU_BUS: u32 = 1 << 0;
    /// The magnetometer read failed or overflowed (ST2 HOFL).
    pub const MAG: u32 = 1 << 1;
    /// A receiver channel has had no plausible pulse for RC_LOSS_T.
    pub const RC_LOST: u32 = 1 << 2;
    /// The LIDAR has had no plausible pulse for LIDAR_LOSS_T.
    pub const LIDAR_LOST: u32 = 1 << 3;
    /// A motor write failed: the last pulse may still be on the wire.
    pub const MOTOR_OUTPUT: u32 = 1 << 4;
    /// The watchdog cut the motors.
    pub const WATCHDOG: u32 = 1 << 5;
    /// A tick overran its period.
    pub const OVERRUN: u32 = 1 << 6;

    pub fn set(&mut self, flag: u32) {
        self.flags |= flag;
    }

    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }

    pub fn clear(&mut self) {
        self.flags = 0;
    }
}

/// The accelerometer, gyro and magnetometer, in the sensor's own frame (see
/// [`mpu9250`] for the axes); the flight loop rotates it into the body with [`Mounting`].
pub trait ImuSource {
    /// One burst read. `with_mag` asks for a magnetometer read too (it updates at 100 Hz,
    /// so the loop asks less often than it ticks). A failed accel/gyro read is an error;
    /// a failed or stale magnetometer read leaves `mag = None`.
    fn sample(&mut self, with_mag: bool) -> Result<ImuSample, HalError>;

    /// Magnetometer reads that failed or overflowed since start-up.
    fn mag_errors(&self) -> u32 {
        0
    }
}

impl<S: ImuSource + ?Sized> ImuSource for Box<S> {
    fn sample(&mut self, with_mag: bool) -> Result<ImuSample, HalError> {
        (**self).sample(with_mag)
    }
    fn mag_errors(&self) -> u32 {
        (**self).mag_errors()
    }
}

/// The receiver: `Some` once per complete frame (every channel has a new plausible pulse),
/// `None` otherwise; the safety stage counts RC_LOSS_T from the last `Some`.
pub trait RcSource {
    fn sample(&mut self, now_us: u64) -> Option<RcInput>;
    /// Bit i set: channel i has had no plausible pulse for the loss timeout.
    fn lost_mask(&self, now_us: u64) -> u8;
}

/// A range finder along body z: `Some(range_m)` when a new reading arrived.
pub trait RangeSource {
    fn range_m(&mut self, now_us: u64) -> Option<f64>;
    fn lost(&self, now_us: u64) -> bool;
}

/// A position and velocity source in the local NED frame (GPS in SITL today; vision, flow
/// and GPS on the Pi with the position issue): `Some` when a new fix arrived.
pub trait PositionSource {
    fn fix(&mut self, now_us: u64) -> Option<PositionFix>;
    /// The geodetic origin of the local frame (home), once known.
    fn origin(&self) -> Option<link_protocol::GeoOrigin> {
        None
    }
    /// Good fixes are arriving but home is still their running average (no fix passed on).
    fn surveying(&self) -> bool {
        false
    }
}

/// The battery's power monitor (an INA219 on the Pi, the simulator's pack in SITL):
/// `Some` when a new reading arrived. The flight core estimates the charge from them.
pub trait BatterySource {
    fn reading(&mut self, now_us: u64) -> Option<crate::bringup::battery::BatterySample>;
}

/// No power monitor: the battery is not watched (and reported unknown).
pub struct NoBattery;

impl BatterySource for NoBattery {
    fn reading(&mut self, _now_us: u64) -> Option<crate::bringup::battery::BatterySample> {
        None
    }
}

/// No position source (the Pi until the position issue lands).
pub struct NoPosition;

impl PositionSource for NoPosition {
    fn fix(&mut self, _now_us: u64) -> Option<PositionFix> {
        None
    }
}

/// The four ESC outputs. The choice of hardware (PCA9685, software PWM) sits behind it.
pub trait Motors {
    /// Pulse widths, µs, motors 1..4 (1000 = off, 2000 = full). Values are clamped to
    /// [1000, 2000]; a NaN is the off pulse.
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError>;
    /// The off pulse (1000 µs) on every motor, best effort: it never panics, and the
    /// implementation tries every way it has.
    fn off(&mut self);
}

impl<M: Motors + ?Sized> Motors for Box<M> {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        (**self).write_us(pw_us)
    }
    fn off(&mut self) {
        (**self).off()
    }
}

/// Clamps a command to the ESC range, µs; NaN becomes the off pulse.
pub fn esc_clamp_us(pw_us: f64) -> f64 {
    if pw_us.is_nan() {
        Actuators::OFF_US
    } else {
        pw_us.clamp(Actuators::OFF_US, 2000.0)
    }
}

/// `embedded_hal::delay::DelayNs` over `std::thread::sleep`, for start-up sequences.
#[derive(Clone, Copy, Debug, Default)]
pub struct StdDelay;

impl embedded_hal::delay::DelayNs for StdDelay {
    fn delay_ns(&mut self, ns: u32) {
        std::thread::sleep(std::time::Duration::from_nanos(u64::from(ns)));
    }
}
