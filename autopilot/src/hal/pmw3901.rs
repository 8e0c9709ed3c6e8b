//! PixArt PMW3901 optical flow sensor on SPI (mode 3, ≤ 2 MHz), generic over
//! embedded-hal 1.0's `SpiDevice`.
//!
//! Why a driver here: the crates.io drivers do not fit. `pmw3901` 1.0 talks to spidev
//! directly (no embedded-hal, so no mock tests) and panics on bad replies;
//! `pmw3901-ehal` 0.1 is on embedded-hal 0.2 and marked work in progress.
//!
//! Start-up (the datasheet and Bitcraze's PMW3901 library, which PX4's driver follows):
//! write 0x5A to Power_Up_Reset, wait 5 ms, check Product_ID (0x49) and
//! Inverse_Product_ID (0xB6), read the motion registers once to clear them, then write
//! PixArt's performance-optimisation register sequence (undocumented values, given to
//! integrators by PixArt and published in Bitcraze's library) with a 100 ms pause.
//!
//! Reads: one Motion_Burst (register 0x16, 12 bytes: Motion, Observation, Delta_X L/H,
//! Delta_Y L/H, SQUAL, RawData_Sum, Maximum/Minimum_RawData, Shutter_Upper/Lower).
//!
//! Scale: [`RAD_PER_COUNT`] = 1/500 rad per count, PX4's value (its pmw3901 driver divides
//! the summed counts by 500.0, "proportional factor + convert from pixels to radians").
//! It depends on the lens; calibrate by rotating the vehicle over a textured floor and
//! comparing the flow with the gyro.

use super::flow::{FlowAccumulator, FlowAccumulatorConfig, FlowSample, FlowSource, MotionCounts};
use super::Error;
use embedded_hal::delay::DelayNs;
use embedded_hal::spi::{Operation, SpiDevice};

pub mod reg {
    pub const PRODUCT_ID: u8 = 0x00;
    pub const MOTION: u8 = 0x02;
    pub const DELTA_X_L: u8 = 0x03;
    pub const DELTA_X_H: u8 = 0x04;
    pub const DELTA_Y_L: u8 = 0x05;
    pub const DELTA_Y_H: u8 = 0x06;
    pub const MOTION_BURST: u8 = 0x16;
    pub const POWER_UP_RESET: u8 = 0x3A;
    pub const INVERSE_PRODUCT_ID: u8 = 0x5F;

    pub const PRODUCT_ID_VALUE: u8 = 0x49;
    pub const INVERSE_PRODUCT_ID_VALUE: u8 = 0xB6;
    pub const RESET_VALUE: u8 = 0x5A;
    /// Register address bit 7: 1 writes, 0 reads.
    pub const WRITE: u8 = 0x80;
}

/// Radians of flow per motion count (PX4's pmw3901 driver: counts / 500).
pub const RAD_PER_COUNT: f64 = 1.0 / 500.0;

/// Pause between the address byte and the data of a read (datasheet tSRAD 35 µs;
/// Bitcraze waits 50).
pub const READ_GAP_NS: u32 = 50_000;
/// Pause after a write before the next access (datasheet tSWW/tSWR; Bitcraze waits 50).
pub const WRITE_GAP_NS: u32 = 50_000;

/// The datasheet's condition for false motion (bright mode): SQUAL below 0x19 with the
/// shutter at its limit means the sensor sees no usable texture.
pub const SQUAL_MIN: u8 = 0x19;
pub const SHUTTER_MAX: u16 = 0x1FF0;

/// PixArt's performance-optimisation writes, part one (before the 100 ms pause).
pub const INIT_1: [(u8, u8); 59] = [
    (0x7F, 0x00),
    (0x61, 0xAD),
    (0x7F, 0x03),
    (0x40, 0x00),
    (0x7F, 0x05),
    (0x41, 0xB3),
    (0x43, 0xF1),
    (0x45, 0x14),
    (0x5B, 0x32),
    (0x5F, 0x34),
    (0x7B, 0x08),
    (0x7F, 0x06),
    (0x44, 0x1B),
    (0x40, 0xBF),
    (0x4E, 0x3F),
    (0x7F, 0x08),
    (0x65, 0x20),
    (0x6A, 0x18),
    (0x7F, 0x09),
    (0x4F, 0xAF),
    (0x5F, 0x40),
    (0x48, 0x80),
    (0x49, 0x80),
    (0x57, 0x77),
    (0x60, 0x78),
    (0x61, 0x78),
    (0x62, 0x08),
    (0x63, 0x50),
    (0x7F, 0x0A),
    (0x45, 0x60),
    (0x7F, 0x00),
    (0x4D, 0x11),
    (0x55, 0x80),
    (0x74, 0x1F),
    (0x75, 0x1F),
    (0x4A, 0x78),
    (0x4B, 0x78),
    (0x44, 0x08),
    (0x45, 0x50),
    (0x64, 0xFF),
    (0x65, 0x1F),
    (0x7F, 0x14),
    (0x65, 0x60),
    (0x66, 0x08),
    (0x63, 0x78),
    (0x7F, 0x15),
    (0x48, 0x58),
    (0x7F, 0x07),
    (0x41, 0x0D),
    (0x43, 0x14),
    (0x4B, 0x0E),
    (0x45, 0x0F),
    (0x44, 0x42),
    (0x4C, 0x80),
    (0x7F, 0x10),
    (0x5B, 0x02),
    (0x7F, 0x07),
    (0x40, 0x41),
    (0x70, 0x00),
];

/// Part two, after the 100 ms pause.
pub const INIT_2: [(u8, u8); 14] = [
    (0x32, 0x44),
    (0x7F, 0x07),
    (0x40, 0x40),
    (0x7F, 0x06),
    (0x62, 0xF0),
    (0x63, 0x00),
    (0x7F, 0x0D),
    (0x48, 0xC0),
    (0x6F, 0xD5),
    (0x7F, 0x00),
    (0x5B, 0xA0),
    (0x4E, 0xA8),
    (0x5A, 0x50),
    (0x40, 0x80),
];

/// Settings of the driver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pmw3901Config {
    pub rad_per_count: f64,
    /// Integration window, µs.
    pub window_us: u32,
    /// Sensor yaw relative to the body, degrees (0, 90, 180, 270).
    pub yaw_deg: i32,
}

impl Default for Pmw3901Config {
    fn default() -> Self {
        Pmw3901Config {
            rad_per_count: RAD_PER_COUNT,
            window_us: 10_000,
            yaw_deg: 0,
        }
    }
}

/// The quality of one read: SQUAL, or 0 under the datasheet's false-motion condition.
pub fn read_quality(m: &MotionCounts) -> u8 {
    if m.squal < SQUAL_MIN && m.shutter >= SHUTTER_MAX {
        0
    } else {
        m.squal
    }
}

/// Decodes a 12-byte Motion_Burst.
pub fn parse_burst(b: &[u8; 12]) -> MotionCounts {
    MotionCounts {
        delta_x: i16::from_le_bytes([b[2], b[3]]),
        delta_y: i16::from_le_bytes([b[4], b[5]]),
        squal: b[6],
        shutter: u16::from_be_bytes([b[10], b[11]]),
    }
}

pub struct Pmw3901<D> {
    spi: D,
    bus_name: String,
    acc: FlowAccumulator,
    errors: u32,
}

impl<D: SpiDevice> Pmw3901<D> {
    /// Resets the sensor, checks it is a PMW3901 and writes the init sequence. `bus_name`
    /// names the bus in errors ("SPI0 CE0").
    pub fn start(
        spi: D,
        bus_name: impl Into<String>,
        cfg: Pmw3901Config,
        delay: &mut impl DelayNs,
    ) -> Result<Self, Error<D::Error>> {
        if !(cfg.rad_per_count.is_finite() && cfg.rad_per_count > 0.0) {
            return Err(Error::Config(format!(
                "PMW3901 scale of {} rad per count: it must be positive",
                cfg.rad_per_count
            )));
        }
        if cfg.yaw_deg.rem_euclid(90) != 0 {
            return Err(Error::Config(format!(
                "PMW3901 yaw of {}°: use 0, 90, 180 or 270",
                cfg.yaw_deg
            )));
        }
        let mut s = Pmw3901 {
            spi,
            bus_name: bus_name.into(),
            acc: FlowAccumulator::new(FlowAccumulatorConfig {
                rad_per_count: cfg.rad_per_count,
                window_us: cfg.window_us,
                yaw_deg: cfg.yaw_deg,
            }),
            errors: 0,
        };
        s.write(reg::POWER_UP_RESET, reg::RESET_VALUE)?;
        delay.delay_ms(5);
        let id = s.read(reg::PRODUCT_ID)?;
        let inverse = s.read(reg::INVERSE_PRODUCT_ID)?;
        if id != reg::PRODUCT_ID_VALUE {
            return Err(s.wrong_chip("Product_ID (0x00)", id, "0x49"));
        }
        if inverse != reg::INVERSE_PRODUCT_ID_VALUE {
            return Err(s.wrong_chip("Inverse_Product_ID (0x5F)", inverse, "0xb6"));
        }
        for r in [
            reg::MOTION,
            reg::DELTA_X_L,
            reg::DELTA_X_H,
            reg::DELTA_Y_L,
            reg::DELTA_Y_H,
        ] {
            s.read(r)?;
        }
        delay.delay_ms(1);
        for (r, v) in INIT_1 {
            s.write(r, v)?;
        }
        delay.delay_ms(100);
        for (r, v) in INIT_2 {
            s.write(r, v)?;
        }
        Ok(s)
    }

    fn wrong_chip(
        &self,
        register: &'static str,
        found: u8,
        expected: &'static str,
    ) -> Error<D::Error> {
        Error::WrongChip {
            device: "PMW3901 optical flow sensor",
            bus: self.bus_name.clone(),
            register,
            found,
            expected,
            hint: if found == 0x00 || found == 0xFF {
                "; nothing answered: check its wiring, its chip select and that SPI is on (dtparam=spi=on)"
            } else {
                "; another chip answers on this chip select"
            },
        }
    }

    fn bus_err(&self, op: String, error: D::Error) -> Error<D::Error> {
        Error::Bus {
            device: "PMW3901",
            bus: self.bus_name.clone(),
            op,
            error,
        }
    }

    fn write(&mut self, register: u8, value: u8) -> Result<(), Error<D::Error>> {
        let r = self.spi.transaction(&mut [
            Operation::Write(&[register | reg::WRITE, value]),
            Operation::DelayNs(WRITE_GAP_NS),
        ]);
        r.map_err(|e| self.bus_err(format!("write {value:#04x} to register {register:#04x}"), e))
    }

    fn read(&mut self, register: u8) -> Result<u8, Error<D::Error>> {
        let mut buf = [0u8];
        let r = self.spi.transaction(&mut [
            Operation::Write(&[register & !reg::WRITE]),
            Operation::DelayNs(READ_GAP_NS),
            Operation::Read(&mut buf),
        ]);
        r.map_err(|e| self.bus_err(format!("read register {register:#04x}"), e))?;
        Ok(buf[0])
    }

    /// One Motion_Burst: the counts since the previous read.
    pub fn read_motion(&mut self) -> Result<MotionCounts, Error<D::Error>> {
        let mut buf = [0u8; 12];
        let r = self.spi.transaction(&mut [
            Operation::Write(&[reg::MOTION_BURST]),
            Operation::DelayNs(READ_GAP_NS),
            Operation::Read(&mut buf),
        ]);
        r.map_err(|e| self.bus_err("motion burst read".into(), e))?;
        Ok(parse_burst(&buf))
    }

    /// Reads failed or dropped as unusable since start-up.
    pub fn errors(&self) -> u32 {
        self.errors
    }

    pub fn rejected(&self) -> u32 {
        self.acc.rejected()
    }

    pub fn release(self) -> D {
        self.spi
    }
}

impl<D: SpiDevice> FlowSource for Pmw3901<D> {
    /// One read, folded into the window; a failed read is counted and adds nothing (the
    /// window then spans it, so its motion is lost, not misplaced).
    fn sample(&mut self, now_us: u64) -> Option<FlowSample> {
        match self.read_motion() {
            Ok(m) => {
                let q = read_quality(&m);
                self.acc.add(m, q, now_us)
            }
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
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::spi::{Mock, Transaction as T};

    fn read_t(register: u8, value: u8) -> Vec<T<u8>> {
        vec![
            T::transaction_start(),
            T::write_vec(vec![register]),
            T::delay(READ_GAP_NS),
            T::read_vec(vec![value]),
            T::transaction_end(),
        ]
    }

    fn write_t(register: u8, value: u8) -> Vec<T<u8>> {
        vec![
            T::transaction_start(),
            T::write_vec(vec![register | 0x80, value]),
            T::delay(WRITE_GAP_NS),
            T::transaction_end(),
        ]
    }

    fn burst_t(bytes: [u8; 12]) -> Vec<T<u8>> {
        vec![
            T::transaction_start(),
            T::write_vec(vec![0x16]),
            T::delay(READ_GAP_NS),
            T::read_vec(bytes.to_vec()),
            T::transaction_end(),
        ]
    }

    fn start_t() -> Vec<T<u8>> {
        let mut t = write_t(0x3A, 0x5A);
        t.extend(read_t(0x00, 0x49));
        t.extend(read_t(0x5F, 0xB6));
        for r in 0x02..=0x06 {
            t.extend(read_t(r, 0));
        }
        for (r, v) in INIT_1.iter().chain(INIT_2.iter()) {
            t.extend(write_t(*r, *v));
        }
        t
    }

    fn burst(dx: i16, dy: i16, squal: u8, shutter: u16) -> [u8; 12] {
        let [xl, xh] = dx.to_le_bytes();
        let [yl, yh] = dy.to_le_bytes();
        let [su, sl] = shutter.to_be_bytes();
        [0x80, 0, xl, xh, yl, yh, squal, 0, 0, 0, su, sl]
    }

    #[test]
    fn start_resets_checks_the_ids_and_writes_the_vendor_sequence() {
        let t = start_t();
        // Reset, two id reads, five clearing reads, 73 init writes.
        assert_eq!(t.len(), 4 + 2 * 5 + 5 * 5 + 73 * 4);
        let s = Pmw3901::start(
            Mock::new(&t),
            "SPI0 CE0",
            Pmw3901Config::default(),
            &mut NoopDelay,
        )
        .unwrap();
        // The sequence's first and last writes are the ones Bitcraze's library makes.
        assert_eq!(INIT_1[0], (0x7F, 0x00));
        assert_eq!(INIT_1[58], (0x70, 0x00));
        assert_eq!(INIT_2[13], (0x40, 0x80));
        s.release().done();
    }

    /// Asserts the start-up's refusal, when the chip on `bus` answers the power-up reset
    /// with these Product_ID and Inverse_Product_ID values, says each of `says`.
    fn assert_start_refused(bus: &'static str, product_id: u8, inverse_id: u8, says: &[&str]) {
        let mut t = write_t(0x3A, 0x5A);
        t.extend(read_t(0x00, product_id));
        t.extend(read_t(0x5F, inverse_id));
        let mut mock = Mock::new(&t);
        let err = Pmw3901::start(mock.clone(), bus, Pmw3901Config::default(), &mut NoopDelay)
            .err()
            .unwrap()
            .to_string();
        for part in says {
            assert!(err.contains(part), "{err}");
        }
        mock.done();
    }

    #[test]
    fn a_missing_sensor_is_named_with_the_bus() {
        assert_start_refused(
            "SPI0 CE0",
            0x00,
            0x00,
            &[
                "PMW3901 optical flow sensor not found on SPI0 CE0: Product_ID (0x00) read 0x00, expected 0x49",
                "nothing answered",
            ],
        );
    }

    #[test]
    fn another_chip_is_named_by_its_inverse_id() {
        assert_start_refused(
            "SPI1 CE2",
            0x49,
            0x12,
            &[
                "Inverse_Product_ID (0x5F) read 0x12, expected 0xb6",
                "another chip",
            ],
        );
    }

    #[test]
    fn a_bad_configuration_is_refused_before_the_bus() {
        let mut mock = Mock::new(&[]);
        let cfg = Pmw3901Config {
            yaw_deg: 45,
            ..Pmw3901Config::default()
        };
        let err = Pmw3901::start(mock.clone(), "SPI0 CE0", cfg, &mut NoopDelay)
            .err()
            .unwrap();
        assert!(err.to_string().contains("use 0, 90, 180 or 270"), "{err}");
        mock.done();
    }

    #[test]
    fn bursts_are_decoded_scaled_and_integrated_per_window() {
        let mut t = start_t();
        t.extend(burst_t(burst(0, 0, 0x40, 0x0100)));
        t.extend(burst_t(burst(120, -40, 0x60, 0x0100)));
        t.extend(burst_t(burst(130, -60, 0x20, 0x0100)));
        // Dark floor: SQUAL 0x10 with the shutter at its limit; its motion is dropped.
        t.extend(burst_t(burst(900, 900, 0x10, 0x1FF0)));
        t.extend(burst_t(burst(-250, 0, 0x80, 0x0200)));
        let mut s = Pmw3901::start(
            Mock::new(&t),
            "SPI0 CE0",
            Pmw3901Config::default(),
            &mut NoopDelay,
        )
        .unwrap();
        assert_eq!(s.sample(0), None, "the first read opens the window");
        assert_eq!(s.sample(5_000), None);
        let f = s.sample(10_000).unwrap();
        assert_eq!(f.integration_time_us, 10_000);
        // 250 counts / 500 = 0.5 rad; -100 / 500 = -0.2 rad.
        assert!((f.integrated_x_rad - 0.5).abs() < 1e-12, "{f:?}");
        assert!((f.integrated_y_rad + 0.2).abs() < 1e-12, "{f:?}");
        assert_eq!(f.quality, (0x60 + 0x20) / 2);
        assert_eq!(f.integrated_xgyro_rad, 0.0);
        assert_eq!(s.sample(15_000), None);
        let f = s.sample(20_000).unwrap();
        assert!((f.integrated_x_rad + 0.5).abs() < 1e-12, "{f:?}");
        assert_eq!(f.quality, 0x80 / 2, "the dark read counts as quality 0");
        assert_eq!(s.rejected(), 1);
        s.release().done();
    }

    /// A bus that fails every transfer after start-up (embedded-hal-mock's SPI has no errors).
    struct Failing(Mock<u8>, bool);

    impl embedded_hal::spi::ErrorType for Failing {
        type Error = embedded_hal::spi::ErrorKind;
    }

    impl SpiDevice for Failing {
        fn transaction(&mut self, ops: &mut [Operation<'_, u8>]) -> Result<(), Self::Error> {
            if self.1 {
                return Err(embedded_hal::spi::ErrorKind::Overrun);
            }
            self.0.transaction(ops)
        }
    }

    #[test]
    fn a_failed_read_is_counted_not_a_panic() {
        let mut s = Pmw3901::start(
            Failing(Mock::new(&start_t()), false),
            "SPI0 CE0",
            Pmw3901Config::default(),
            &mut NoopDelay,
        )
        .unwrap();
        s.spi.1 = true;
        assert_eq!(s.sample(0), None);
        assert_eq!(s.sample(10_000), None);
        assert_eq!(s.errors(), 2);
        let err = s.read_motion().unwrap_err().to_string();
        assert!(
            err.contains("PMW3901 on SPI0 CE0: motion burst read failed"),
            "{err}"
        );
        s.release().0.done();
    }

    #[test]
    fn burst_layout() {
        let m = parse_burst(&[0x80, 0, 0x34, 0x12, 0xFE, 0xFF, 77, 0, 0, 0, 0x1F, 0xF0]);
        assert_eq!(m.delta_x, 0x1234);
        assert_eq!(m.delta_y, -2);
        assert_eq!(m.squal, 77);
        assert_eq!(m.shutter, 0x1FF0);
        assert_eq!(
            read_quality(&m),
            77,
            "SQUAL above the floor is good at any shutter"
        );
    }
}
