//! What the Pi's drivers met, kept as codes for the ground station: bus failures per I²C
//! address (embedded-hal's error kinds, from any bus), and an IMU whose data stopped
//! changing. The board glue turns them into STATUSTEXTs that name the part.

use crate::hal::{HalError, ImuSource};
use crate::types::ImuSample;
use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, Operation};
use nalgebra::Vector3;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The first failure seen at each 7-bit address.
#[derive(Clone)]
pub struct BusLog(Arc<Mutex<[Option<ErrorKind>; 128]>>);

impl Default for BusLog {
    fn default() -> Self {
        BusLog(Arc::new(Mutex::new([None; 128])))
    }
}

impl BusLog {
    pub fn record(&self, address: u8, kind: ErrorKind) {
        let mut log = self.0.lock().unwrap_or_else(|p| p.into_inner());
        log[usize::from(address & 0x7f)].get_or_insert(kind);
    }

    /// The first failure at `address`, if any.
    pub fn failed(&self, address: u8) -> Option<ErrorKind> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())[usize::from(address & 0x7f)]
    }
}

/// An `I2c` whose failed transfers are recorded in a [`BusLog`]; the error still reaches
/// the driver unchanged.
pub struct WatchedI2c<I> {
    inner: I,
    log: BusLog,
}

impl<I> WatchedI2c<I> {
    pub fn new(inner: I, log: BusLog) -> Self {
        WatchedI2c { inner, log }
    }
}

impl<I: ErrorType> ErrorType for WatchedI2c<I> {
    type Error = I::Error;
}

impl<I: I2c> WatchedI2c<I> {
    fn seen<T>(&self, address: u8, r: Result<T, I::Error>) -> Result<T, I::Error> {
        use embedded_hal::i2c::Error as _;
        r.inspect_err(|e| self.log.record(address, e.kind()))
    }
}

// Every method forwarded: a bus's own `write_read` (one ioctl with a repeated start on the
// Pi) stays what the driver gets.
impl<I: I2c> I2c for WatchedI2c<I> {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), Self::Error> {
        let r = self.inner.transaction(address, operations);
        self.seen(address, r)
    }
    fn write(&mut self, address: u8, bytes: &[u8]) -> Result<(), Self::Error> {
        let r = self.inner.write(address, bytes);
        self.seen(address, r)
    }
    fn read(&mut self, address: u8, buf: &mut [u8]) -> Result<(), Self::Error> {
        let r = self.inner.read(address, buf);
        self.seen(address, r)
    }
    fn write_read(&mut self, address: u8, bytes: &[u8], buf: &mut [u8]) -> Result<(), Self::Error> {
        let r = self.inner.write_read(address, bytes, buf);
        self.seen(address, r)
    }
}

/// Consecutive identical accel + gyro bursts that mean the chip is stuck: a live
/// MPU-9250's noise moves several LSB on every axis from one sample to the next.
pub const FROZEN_BURSTS: u32 = 10;

/// An IMU source that fails once its data has stopped changing for [`FROZEN_BURSTS`]
/// reads, and stays failed (a chip that froze once is not trusted again in this flight).
pub struct FrozenGuard<I> {
    inner: I,
    last: Option<(Vector3<f64>, Vector3<f64>)>,
    repeats: u32,
    frozen: Arc<AtomicBool>,
    part: &'static str,
}

impl<I: ImuSource> FrozenGuard<I> {
    /// `part` names the chip in the error ("MPU-9250").
    pub fn new(inner: I, part: &'static str) -> Self {
        FrozenGuard {
            inner,
            last: None,
            repeats: 0,
            frozen: Arc::new(AtomicBool::new(false)),
            part,
        }
    }

    /// Set once the data froze.
    pub fn frozen_flag(&self) -> Arc<AtomicBool> {
        self.frozen.clone()
    }
}

impl<I: ImuSource> ImuSource for FrozenGuard<I> {
    fn sample(&mut self, with_mag: bool) -> Result<ImuSample, HalError> {
        let s = self.inner.sample(with_mag)?;
        let now = (s.accel_m_s2, s.gyro_rad_s);
        if self.last == Some(now) {
            self.repeats += 1;
        } else {
            self.repeats = 0;
            self.last = Some(now);
        }
        if self.repeats + 1 >= FROZEN_BURSTS {
            self.frozen.store(true, Ordering::Release);
        }
        if self.frozen.load(Ordering::Acquire) {
            return Err(HalError::Data(format!(
                "{}: the same accelerometer and gyro data {FROZEN_BURSTS} times in a row: stuck",
                self.part
            )));
        }
        Ok(s)
    }

    fn mag_errors(&self) -> u32 {
        self.inner.mag_errors()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    struct Replay(Vec<ImuSample>);

    impl ImuSource for Replay {
        fn sample(&mut self, _with_mag: bool) -> Result<ImuSample, HalError> {
            Ok(self.0.remove(0))
        }
    }

    fn s(gx: f64) -> ImuSample {
        ImuSample {
            gyro_rad_s: Vector3::new(gx, 0.0, 0.0),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.8),
            mag: None,
        }
    }

    #[test]
    fn ten_identical_bursts_are_stuck_and_it_latches() {
        let mut seq: Vec<ImuSample> = (0..5).map(|i| s(f64::from(i))).collect();
        seq.extend((0..FROZEN_BURSTS).map(|_| s(7.0)));
        seq.push(s(8.0));
        let mut g = FrozenGuard::new(Replay(seq), "MPU-9250");
        for _ in 0..5 + FROZEN_BURSTS - 1 {
            g.sample(false).unwrap();
        }
        assert!(!g.frozen_flag().load(Ordering::Acquire));
        let e = g.sample(false).unwrap_err().to_string();
        assert!(e.contains("MPU-9250") && e.contains("stuck"), "{e}");
        assert!(g.sample(false).is_err(), "changing data does not clear it");
    }

    #[test]
    fn a_failed_transfer_is_logged_by_address_and_still_reaches_the_driver() {
        use embedded_hal::i2c::NoAcknowledgeSource;
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let mut mock = Mock::new(&[
            T::write(0x40, vec![1]),
            T::write(0x41, vec![2]).with_error(nack),
            T::write(0x41, vec![3]).with_error(ErrorKind::Other),
        ]);
        let log = BusLog::default();
        let mut i2c = WatchedI2c::new(mock.clone(), log.clone());
        i2c.write(0x40, &[1]).unwrap();
        assert!(i2c.write(0x41, &[2]).is_err());
        assert!(i2c.write(0x41, &[3]).is_err());
        assert_eq!(log.failed(0x40), None);
        assert_eq!(log.failed(0x41), Some(nack), "the first failure is kept");
        mock.done();
    }
}
