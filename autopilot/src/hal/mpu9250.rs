//! MPU-9250 driver (accelerometer, gyro, and the AK8963 magnetometer inside the package),
//! generic over [`ImuBus`] so it runs on I²C or SPI and is tested with embedded-hal-mock.
//!
//! Start-up follows the report (section 6.1.5), with the reset done through the reset bit:
//! WHO_AM_I check; reset through PWR_MGMT_1 (0x6B); clock, ranges and DLPF; AK8963 made
//! reachable (I²C: bypass, INT_PIN_CFG 0x37 |= 0x02; INT_ENABLE 0x38 = 0x01); sleep 0.1 s;
//! AK8963 WIA check, factory sensitivity (ASA, read in fuse-ROM mode), continuous 100 Hz
//! 16-bit mode; offsets measured at rest. Each tick is one 14-byte burst (accel, temp,
//! gyro) plus, when asked, an 8-byte magnetometer read checked for overflow (ST2 HOFL).
//!
//! # Frames
//! Outputs are SI in the *sensor* frame, FRD-style, so that a chip lying flat, face up,
//! reads (0, 0, −9.81) m/s² at rest:
//! - MPU-9250 chip axes (x, y, z up out of the package) → sensor (x, −y, −z): a 180°
//!   rotation about chip x, so right-handedness is kept.
//! - AK8963 axes are the accelerometer's with x and y swapped and z reversed
//!   (x_ak = y_chip, y_ak = x_chip, z_ak = −z_chip), so AK8963 (x, y, z) → sensor
//!   (y_ak, −x_ak, z_ak).
//!
//! The sensor-to-body rotation (q_static) is applied afterwards by [`super::Mounting`].

use super::bus::ImuBus;
use super::{ConfigError, Error, HalError, ImuSource};
use crate::types::ImuSample;
use embedded_hal::delay::DelayNs;
use nalgebra::Vector3;
use params::{ParamSet, GRAVITY_M_S2};

// The register maps live in their own module: the bus transports need them too, and a
// driver ↔ bus import circle would tie the two together.
pub use super::mpu9250_regs::{ak, reg};

/// Accelerometer ±2 g, as in the report: 16384 LSB/g.
pub const ACCEL_LSB_PER_G: f64 = 16384.0;

/// Start-up settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mpu9250Config {
    /// Gyro full scale, deg/s: 250, 500, 1000 or 2000 (IMU_GYRO_RANGE).
    pub gyro_range_deg_s: u16,
    /// DLPF_CFG for the gyro and A_DLPFCFG for the accelerometer, 0..=6 (IMU_DLPF_CFG).
    pub dlpf_cfg: u8,
    /// Bursts averaged at rest, 1 ms apart, for the offsets (SENS_REST_N); 0 skips them.
    pub rest_samples: u32,
    /// Specific force the accelerometer should read at rest, m/s², sensor frame. `Some`
    /// also removes the accelerometer offset (SENS_REST_ACC, the report's routine).
    pub rest_accel_reference: Option<Vector3<f64>>,
}

impl Default for Mpu9250Config {
    fn default() -> Self {
        Mpu9250Config {
            gyro_range_deg_s: 1000,
            dlpf_cfg: 1,
            rest_samples: 500,
            rest_accel_reference: None,
        }
    }
}

impl Mpu9250Config {
    /// From IMU_GYRO_RANGE, IMU_DLPF_CFG, SENS_REST_N and SENS_REST_ACC; the reference at
    /// rest is gravity seen through the mounting, for a vehicle standing level.
    pub fn from_params(p: &ParamSet, mounting: &super::Mounting) -> Self {
        let level = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
        Mpu9250Config {
            gyro_range_deg_s: p.get(params::Param::IMU_GYRO_RANGE) as u16,
            dlpf_cfg: p.get(params::Param::IMU_DLPF_CFG) as u8,
            rest_samples: p.get(params::Param::SENS_REST_N) as u32,
            rest_accel_reference: (p.get(params::Param::SENS_REST_ACC) != 0.0)
                .then(|| mounting.body_to_sensor(&level)),
        }
    }

    /// GYRO_CONFIG FS_SEL bits and the scale, rad/s per LSB.
    pub fn gyro_setting(&self) -> Result<(u8, f64), ConfigError> {
        let fs_sel = match self.gyro_range_deg_s {
            250 => 0,
            500 => 1,
            1000 => 2,
            2000 => 3,
            other => {
                return Err(Error::Config(format!(
                    "IMU_GYRO_RANGE = {other}: the MPU-9250 has 250, 500, 1000 or 2000 deg/s"
                )))
            }
        };
        Ok((
            fs_sel << 3,
            f64::from(self.gyro_range_deg_s).to_radians() / 32768.0,
        ))
    }
}

/// Accel (m/s²), gyro (rad/s), both in the sensor frame, and die temperature (°C) from
/// the 14-byte burst at ACCEL_XOUT_H.
pub fn convert_burst(raw: &[u8; 14], gyro_rad_s_per_lsb: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
    let word = |i: usize| f64::from(i16::from_be_bytes([raw[2 * i], raw[2 * i + 1]]));
    let accel_scale = GRAVITY_M_S2 / ACCEL_LSB_PER_G;
    let accel = mpu_chip_to_sensor(Vector3::new(word(0), word(1), word(2)) * accel_scale);
    let temp_c = word(3) / 333.87 + 21.0;
    let gyro = mpu_chip_to_sensor(Vector3::new(word(4), word(5), word(6)) * gyro_rad_s_per_lsb);
    (accel, gyro, temp_c)
}

/// MPU-9250 chip axes → sensor frame (x, −y, −z).
pub fn mpu_chip_to_sensor(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// AK8963 axes → sensor frame (y, −x, z).
pub fn ak8963_to_sensor(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, -v.x, v.z)
}

/// The factory sensitivity adjustment: H_adj = H · ((ASA − 128) / 256 + 1).
pub fn asa_gain(asa: u8) -> f64 {
    (f64::from(asa) - 128.0) / 256.0 + 1.0
}

/// The magnetic field, µT, sensor frame, from HXL..HZH (little-endian) and the per-axis
/// scale (µT/LSB, ASA included).
pub fn convert_mag(data: &[u8; 6], ut_per_lsb: &[f64; 3]) -> Vector3<f64> {
    let word = |i: usize| f64::from(i16::from_le_bytes([data[2 * i], data[2 * i + 1]]));
    ak8963_to_sensor(Vector3::new(
        word(0) * ut_per_lsb[0],
        word(1) * ut_per_lsb[1],
        word(2) * ut_per_lsb[2],
    ))
}

/// Largest gyro deviation from its mean during the rest measurement, rad/s (~6 °/s):
/// more means the vehicle was moved.
const REST_GYRO_SPREAD_RAD_S: f64 = 0.1;
/// Largest accelerometer offset at rest accepted, m/s²: more means the vehicle is not
/// level or q_static is wrong, and an offset would hide it.
const REST_ACCEL_MAX_OFFSET_M_S2: f64 = 2.0;

pub struct Mpu9250<B> {
    bus: B,
    gyro_rad_s_per_lsb: f64,
    /// µT per LSB per AK8963 axis, factory adjustment included.
    mag_ut_per_lsb: [f64; 3],
    gyro_offset_rad_s: Vector3<f64>,
    accel_offset_m_s2: Vector3<f64>,
    last_mag_data: Option<[u8; 6]>,
    mag_errors: u32,
    temp_c: f64,
}

/// Accel (m/s²), gyro (rad/s), temperature (°C).
type Burst = (Vector3<f64>, Vector3<f64>, f64);

impl<B: ImuBus> Mpu9250<B> {
    /// Runs the start-up sequence and the rest measurement. Errors name the bus and the
    /// address of the chip that failed.
    pub fn start(
        mut bus: B,
        cfg: &Mpu9250Config,
        delay: &mut impl DelayNs,
    ) -> Result<Self, Error<B::Error>> {
        let (gyro_fs_bits, gyro_scale) = cfg.gyro_setting().map_err(Error::widen)?;
        if cfg.dlpf_cfg > 6 {
            return Err(Error::Config(format!(
                "IMU_DLPF_CFG = {}: 0..6",
                cfg.dlpf_cfg
            )));
        }
        // Identify before writing anything, so a wrong device is never reconfigured.
        let mut who = [0u8];
        bus.read(reg::WHO_AM_I, &mut who)?;
        if who[0] != reg::WHO_AM_I_MPU9250 && who[0] != reg::WHO_AM_I_MPU9255 {
            return Err(Error::WrongChip {
                device: "MPU-9250",
                bus: bus.mpu_location(),
                register: "WHO_AM_I (0x75)",
                found: who[0],
                expected: "0x71",
                hint: match who[0] {
                    0x70 => " (an MPU-6500: no magnetometer)",
                    0x68 => " (an MPU-6050/9150 or the AD0 address of another chip)",
                    0x00 | 0xFF => " (nothing answering: check wiring and power)",
                    _ => "",
                },
            });
        }
        // The report wrote 0x02 here, which selects the clock but does not reset; the
        // reset is bit 7.
        bus.write(reg::PWR_MGMT_1, reg::H_RESET)?;
        delay.delay_ms(100);
        bus.after_reset()?;
        bus.write(reg::PWR_MGMT_1, reg::CLK_AUTO)?;
        bus.write(reg::PWR_MGMT_2, 0x00)?;
        bus.write(reg::CONFIG, cfg.dlpf_cfg)?;
        // 1 kHz output rate whenever the DLPF is on (DLPF_CFG 1..6).
        bus.write(reg::SMPLRT_DIV, 0)?;
        bus.write(reg::GYRO_CONFIG, gyro_fs_bits)?;
        bus.write(reg::ACCEL_CONFIG, 0x00)?;
        bus.write(reg::ACCEL_CONFIG2, cfg.dlpf_cfg)?;

        bus.mag_enable(delay)?;
        bus.write(reg::INT_ENABLE, reg::RAW_RDY_EN)?;
        delay.delay_ms(100);

        let mut wia = [0u8];
        bus.mag_read(ak::WIA, &mut wia, delay)?;
        if wia[0] != ak::WIA_VALUE {
            return Err(Error::WrongChip {
                device: "AK8963",
                bus: bus.mag_location(),
                register: "WIA (0x00)",
                found: wia[0],
                expected: "0x48",
                hint: " (is the bypass open, and is this an MPU-9250 rather than an MPU-6500?)",
            });
        }
        // Mode changes must pass through power-down (AK8963 datasheet 6.3).
        bus.mag_write(ak::CNTL1, ak::POWER_DOWN, delay)?;
        delay.delay_ms(10);
        bus.mag_write(ak::CNTL1, ak::FUSE_ROM, delay)?;
        delay.delay_ms(10);
        let mut asa = [0u8; 3];
        bus.mag_read(ak::ASAX, &mut asa, delay)?;
        bus.mag_write(ak::CNTL1, ak::POWER_DOWN, delay)?;
        delay.delay_ms(10);
        bus.mag_write(ak::CNTL1, ak::CONTINUOUS_100HZ_16BIT, delay)?;
        delay.delay_ms(10);
        bus.mag_stream_start()?;

        let mut imu = Mpu9250 {
            bus,
            gyro_rad_s_per_lsb: gyro_scale,
            mag_ut_per_lsb: asa.map(|a| ak::UT_PER_LSB * asa_gain(a)),
            gyro_offset_rad_s: Vector3::zeros(),
            accel_offset_m_s2: Vector3::zeros(),
            last_mag_data: None,
            mag_errors: 0,
            temp_c: f64::NAN,
        };
        imu.measure_offsets(cfg, delay)?;
        Ok(imu)
    }

    /// Averages `rest_samples` bursts; refuses if the gyro moved or the accelerometer is
    /// far from the reference.
    fn measure_offsets(
        &mut self,
        cfg: &Mpu9250Config,
        delay: &mut impl DelayNs,
    ) -> Result<(), Error<B::Error>> {
        let n = cfg.rest_samples;
        if n == 0 {
            return Ok(());
        }
        let (mut sum_g, mut sum_a) = (Vector3::zeros(), Vector3::zeros());
        let (mut min_g, mut max_g) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for _ in 0..n {
            delay.delay_ms(1);
            let (accel, gyro, _) = self.read_burst()?;
            sum_g += gyro;
            sum_a += accel;
            min_g = min_g.inf(&gyro);
            max_g = max_g.sup(&gyro);
        }
        let mean_g = sum_g / f64::from(n);
        let mean_a = sum_a / f64::from(n);
        let spread = (max_g - min_g).amax();
        if spread > REST_GYRO_SPREAD_RAD_S {
            return Err(Error::Data(format!(
                "MPU-9250 on {}: moved during the start-up offset measurement (gyro spread {spread:.3} rad/s over {n} samples); keep the vehicle still",
                self.bus.mpu_location()
            )));
        }
        if (mean_a.norm() - GRAVITY_M_S2).abs() > 0.1 * GRAVITY_M_S2 {
            return Err(Error::Data(format!(
                "MPU-9250 on {}: accelerometer at rest reads {:.2} m/s², expected about {GRAVITY_M_S2:.2}",
                self.bus.mpu_location(),
                mean_a.norm()
            )));
        }
        self.gyro_offset_rad_s = mean_g;
        if let Some(reference) = cfg.rest_accel_reference {
            let offset = mean_a - reference;
            if offset.norm() > REST_ACCEL_MAX_OFFSET_M_S2 {
                return Err(Error::Data(format!(
                    "MPU-9250 on {}: accelerometer at rest reads ({:.2}, {:.2}, {:.2}) m/s², expected ({:.2}, {:.2}, {:.2}) from SENS_QS_*: the vehicle is not level or q_static is wrong",
                    self.bus.mpu_location(),
                    mean_a.x, mean_a.y, mean_a.z, reference.x, reference.y, reference.z
                )));
            }
            self.accel_offset_m_s2 = offset;
        }
        Ok(())
    }

    fn read_burst(&mut self) -> Result<Burst, Error<B::Error>> {
        let mut raw = [0u8; 14];
        self.bus.read_data(reg::ACCEL_XOUT_H, &mut raw)?;
        Ok(convert_burst(&raw, self.gyro_rad_s_per_lsb))
    }

    /// The field, µT, sensor frame; `None` when nothing new arrived since the last read.
    /// An overflow (ST2 HOFL) is an error: the sample is invalid.
    pub fn read_mag(&mut self) -> Result<Option<Vector3<f64>>, Error<B::Error>> {
        let mut block = [0u8; 8];
        self.bus.mag_stream_read(&mut block)?;
        let (st1, st2) = (block[0], block[7]);
        let data: [u8; 6] = block[1..7].try_into().expect("six bytes");
        if st2 & ak::HOFL != 0 {
            return Err(Error::Data(format!(
                "AK8963 on {}: magnetic sensor overflow (ST2 HOFL)",
                self.bus.mag_location()
            )));
        }
        // Over SPI the block is a copy the I²C master refreshes every sample, and DRDY is
        // already cleared in most copies: new data shows as changed bytes instead.
        let fresh = st1 & ak::DRDY != 0 || self.last_mag_data != Some(data);
        self.last_mag_data = Some(data);
        Ok(fresh.then(|| convert_mag(&data, &self.mag_ut_per_lsb)))
    }

    /// Gyro offset measured at rest, rad/s, sensor frame.
    pub fn gyro_offset_rad_s(&self) -> Vector3<f64> {
        self.gyro_offset_rad_s
    }

    /// Accelerometer offset measured at rest, m/s², sensor frame (zero unless asked for).
    pub fn accel_offset_m_s2(&self) -> Vector3<f64> {
        self.accel_offset_m_s2
    }

    /// µT per LSB per AK8963 axis, factory adjustment included.
    pub fn mag_scale_ut_per_lsb(&self) -> [f64; 3] {
        self.mag_ut_per_lsb
    }

    /// Die temperature of the last burst, °C.
    pub fn temperature_c(&self) -> f64 {
        self.temp_c
    }

    pub fn release(self) -> B {
        self.bus
    }
}

impl<B: ImuBus> ImuSource for Mpu9250<B> {
    fn sample(&mut self, with_mag: bool) -> Result<ImuSample, HalError> {
        let (accel, gyro, temp_c) = self.read_burst().map_err(Error::erase)?;
        self.temp_c = temp_c;
        let mag = if with_mag {
            self.read_mag().unwrap_or_else(|_| {
                self.mag_errors += 1;
                None
            })
        } else {
            None
        };
        Ok(ImuSample {
            gyro_rad_s: gyro - self.gyro_offset_rad_s,
            accel_m_s2: accel - self.accel_offset_m_s2,
            mag,
        })
    }

    fn mag_errors(&self) -> u32 {
        self.mag_errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::bus::{I2cImuBus, SpiImuBus};
    use embedded_hal::i2c::ErrorKind;
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::i2c::{Mock as I2cMock, Transaction as I2cT};
    use embedded_hal_mock::eh1::spi::{Mock as SpiMock, Transaction as SpiT};

    /// The driver started on the mocked I²C bus 1, the MPU at 0x68.
    fn started(i2c: &I2cMock, c: &Mpu9250Config) -> Mpu9250<I2cImuBus<I2cMock>> {
        Mpu9250::start(
            I2cImuBus::new(i2c.clone(), "I2C bus 1", MPU),
            c,
            &mut NoopDelay::new(),
        )
        .unwrap()
    }

    /// Why the driver refused to start on the mocked I²C bus 1, the MPU at `address`.
    fn refusal(i2c: &I2cMock, address: u8, c: &Mpu9250Config) -> String {
        Mpu9250::start(
            I2cImuBus::new(i2c.clone(), "I2C bus 1", address),
            c,
            &mut NoopDelay::new(),
        )
        .err()
        .unwrap()
        .to_string()
    }

    const MPU: u8 = 0x68;

    fn w(reg: u8, v: u8) -> I2cT {
        I2cT::write(MPU, vec![reg, v])
    }
    fn r(reg: u8, resp: Vec<u8>) -> I2cT {
        I2cT::write_read(MPU, vec![reg], resp)
    }
    fn mw(reg: u8, v: u8) -> I2cT {
        I2cT::write(0x0C, vec![reg, v])
    }
    fn mr(reg: u8, resp: Vec<u8>) -> I2cT {
        I2cT::write_read(0x0C, vec![reg], resp)
    }

    /// A flat chip at rest: +1 g on chip z, gyro reading a small bias.
    fn level_burst(gyro_raw: [i16; 3]) -> Vec<u8> {
        let words = [0i16, 0, 16384, 0, gyro_raw[0], gyro_raw[1], gyro_raw[2]];
        words.iter().flat_map(|w| w.to_be_bytes()).collect()
    }

    /// The report's start-up sequence over I²C, byte for byte (section 6.1.5 plus the
    /// AK8963 datasheet's fuse-ROM and mode steps).
    fn i2c_startup(asa: [u8; 3]) -> Vec<I2cT> {
        vec![
            r(0x75, vec![0x71]),
            w(0x6B, 0x80),
            w(0x6B, 0x01),
            w(0x6C, 0x00),
            w(0x1A, 1),
            w(0x19, 0),
            w(0x1B, 2 << 3),
            w(0x1C, 0x00),
            w(0x1D, 1),
            r(0x37, vec![0x10]),
            w(0x37, 0x12),
            w(0x38, 0x01),
            mr(0x00, vec![0x48]),
            mw(0x0A, 0x00),
            mw(0x0A, 0x0F),
            mr(0x10, asa.to_vec()),
            mw(0x0A, 0x00),
            mw(0x0A, 0x16),
        ]
    }

    fn cfg(rest: u32) -> Mpu9250Config {
        Mpu9250Config {
            rest_samples: rest,
            ..Mpu9250Config::default()
        }
    }

    #[test]
    fn i2c_startup_sequence_and_rest_offsets() {
        let mut ex = i2c_startup([128, 128, 128]);
        // Gyro bias of 10 LSB on chip x (sensor x) at ±1000 deg/s.
        ex.extend((0..4).map(|_| r(0x3B, level_burst([10, 0, 0]))));
        let mut i2c = I2cMock::new(&ex);
        let imu = started(&i2c, &cfg(4));
        let expect = 10.0 * 1000f64.to_radians() / 32768.0;
        assert!((imu.gyro_offset_rad_s() - Vector3::new(expect, 0.0, 0.0)).norm() < 1e-12);
        assert_eq!(imu.accel_offset_m_s2(), Vector3::zeros());
        assert_eq!(imu.mag_scale_ut_per_lsb(), [0.15; 3]);
        i2c.done();
    }

    #[test]
    fn scaling_known_bytes_to_si_in_the_sensor_frame() {
        // Chip: ax = +0.5 g, ay = −0.25 g, az = +1 g; temp raw 0 → 21 °C;
        // gyro 32.8 LSB/(deg/s) at ±1000: +100 deg/s on chip y, −50 on chip z.
        let words: [i16; 7] = [8192, -4096, 16384, 0, 0, 3277, -1638];
        let raw: Vec<u8> = words.iter().flat_map(|w| w.to_be_bytes()).collect();
        let (a, g, t) = convert_burst(&raw.try_into().unwrap(), 1000f64.to_radians() / 32768.0);
        let gm = GRAVITY_M_S2;
        assert!(
            (a - Vector3::new(0.5 * gm, 0.25 * gm, -gm)).norm() < 1e-9,
            "{a}"
        );
        assert!((t - 21.0).abs() < 1e-12);
        let dps = |lsb: f64| (lsb * 1000.0 / 32768.0).to_radians();
        assert!(
            (g - Vector3::new(0.0, -dps(3277.0), dps(1638.0))).norm() < 1e-12,
            "{g}"
        );
        assert!((g.y + 100f64.to_radians()).abs() < 0.002);

        // AK8963: x = 100, y = −200, z = 300 LSB with ASA (128, 154, 102).
        let data = [100i16, -200, 300]
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .collect::<Vec<_>>();
        let scale = [128u8, 154, 102].map(|a| 0.15 * asa_gain(a));
        assert!((asa_gain(154) - 1.1015625).abs() < 1e-12);
        let m = convert_mag(&data.try_into().unwrap(), &scale);
        let expect = Vector3::new(
            -200.0 * 0.15 * 1.1015625,
            -100.0 * 0.15,
            300.0 * 0.15 * (1.0 - 26.0 / 256.0),
        );
        assert!((m - expect).norm() < 1e-9, "{m} vs {expect}");
    }

    #[test]
    fn sample_applies_offsets_and_checks_the_magnetometer() {
        let mut ex = i2c_startup([128, 128, 128]);
        ex.push(r(0x3B, level_burst([10, 0, 0])));
        let mag = |st1: u8, x: i16, st2: u8| {
            let mut b = vec![st1];
            b.extend([x, 0, 0].iter().flat_map(|w| w.to_le_bytes()));
            b.push(st2);
            mr(0x02, b)
        };
        ex.extend([r(0x3B, level_burst([10, 0, 0])), mag(0x01, 200, 0x10)]);
        ex.extend([r(0x3B, level_burst([10, 0, 0])), mag(0x00, 200, 0x10)]); // nothing new
        ex.extend([r(0x3B, level_burst([10, 0, 0])), mag(0x01, 201, 0x18)]); // overflow
        ex.push(r(0x3B, level_burst([10, 0, 0])));
        let mut i2c = I2cMock::new(&ex);
        let mut imu = started(&i2c, &cfg(1));
        let s = imu.sample(true).unwrap();
        assert!(s.gyro_rad_s.norm() < 1e-12);
        assert!((s.accel_m_s2 - Vector3::new(0.0, 0.0, -GRAVITY_M_S2)).norm() < 1e-9);
        // AK8963 x → sensor −y.
        assert!((s.mag.unwrap() - Vector3::new(0.0, -30.0, 0.0)).norm() < 1e-9);
        assert_eq!(imu.sample(true).unwrap().mag, None);
        assert_eq!(imu.sample(true).unwrap().mag, None);
        assert_eq!(imu.mag_errors(), 1);
        assert_eq!(imu.sample(false).unwrap().mag, None);
        i2c.done();
    }

    #[test]
    fn wrong_who_am_i_names_bus_and_address() {
        let mut i2c = I2cMock::new(&[I2cT::write_read(0x69, vec![0x75], vec![0x70])]);
        let text = refusal(&i2c, 0x69, &cfg(0));
        assert!(text.contains("I2C bus 1 address 0x69"), "{text}");
        assert!(
            text.contains("0x70") && text.contains("0x71") && text.contains("MPU-6500"),
            "{text}"
        );
        i2c.done();
    }

    #[test]
    fn wrong_ak8963_wia_names_its_address() {
        let mut ex = i2c_startup([128; 3]);
        ex.truncate(12);
        ex.push(mr(0x00, vec![0xFF]));
        let mut i2c = I2cMock::new(&ex);
        let text = refusal(&i2c, MPU, &cfg(0));
        assert!(
            text.contains("AK8963")
                && text.contains("I2C bus 1 address 0x0c")
                && text.contains("0x48"),
            "{text}"
        );
        i2c.done();
    }

    #[test]
    fn bus_error_at_start_up_and_in_flight() {
        let mut i2c = I2cMock::new(&[I2cT::write_read(MPU, vec![0x75], vec![0]).with_error(
            ErrorKind::NoAcknowledge(embedded_hal::i2c::NoAcknowledgeSource::Address),
        )]);
        let text = refusal(&i2c, MPU, &cfg(0));
        assert!(
            text.contains("I2C bus 1 address 0x68") && text.contains("NoAcknowledge"),
            "{text}"
        );
        i2c.done();

        let mut ex = i2c_startup([128; 3]);
        ex.push(r(0x3B, level_burst([0; 3])).with_error(ErrorKind::Bus));
        ex.push(r(0x3B, level_burst([0; 3])));
        let mut i2c = I2cMock::new(&ex);
        let mut imu = started(&i2c, &cfg(0));
        assert!(matches!(imu.sample(false), Err(HalError::Bus { .. })));
        assert!(
            imu.sample(false).is_ok(),
            "a transient error does not end the driver"
        );
        i2c.done();
    }

    #[test]
    fn moving_vehicle_refuses_rest_offsets() {
        let mut ex = i2c_startup([128; 3]);
        ex.push(r(0x3B, level_burst([0, 0, 0])));
        ex.push(r(0x3B, level_burst([0, 500, 0]))); // 15 deg/s
        let mut i2c = I2cMock::new(&ex);
        let err = refusal(&i2c, MPU, &cfg(2));
        assert!(err.contains("moved during the start-up"), "{err}");
        i2c.done();
    }

    #[test]
    fn accel_offset_against_the_mounting_reference() {
        let mut ex = i2c_startup([128; 3]);
        ex.extend((0..2).map(|_| r(0x3B, level_burst([0; 3]))));
        let mut i2c = I2cMock::new(&ex);
        // The reference says the chip should feel gravity 0.1 m/s² off its z axis.
        let reference = Vector3::new(0.1, 0.0, -GRAVITY_M_S2);
        let c = Mpu9250Config {
            rest_accel_reference: Some(reference),
            ..cfg(2)
        };
        let imu = started(&i2c, &c);
        assert!((imu.accel_offset_m_s2() - Vector3::new(-0.1, 0.0, 0.0)).norm() < 1e-9);
        i2c.done();

        // A reference 90° away (wrong q_static) is refused.
        let mut i2c = I2cMock::new(&ex);
        let c = Mpu9250Config {
            rest_accel_reference: Some(Vector3::new(GRAVITY_M_S2, 0.0, 0.0)),
            ..cfg(2)
        };
        let err = refusal(&i2c, MPU, &c);
        assert!(err.contains("q_static is wrong"), "{err}");
        i2c.done();
    }

    #[test]
    fn bad_gyro_range_is_refused() {
        let c = Mpu9250Config {
            gyro_range_deg_s: 300,
            ..cfg(0)
        };
        let mut i2c = I2cMock::new(&[]);
        let err = refusal(&i2c, MPU, &c);
        assert!(err.contains("IMU_GYRO_RANGE = 300"));
        i2c.done();
    }

    // SPI: every register access is one transaction: address byte (0x80 set to read), data.
    fn sw(reg: u8, v: u8) -> Vec<SpiT<u8>> {
        vec![
            SpiT::transaction_start(),
            SpiT::write_vec(vec![reg, v]),
            SpiT::transaction_end(),
        ]
    }
    fn sr(reg: u8, resp: Vec<u8>) -> Vec<SpiT<u8>> {
        vec![
            SpiT::transaction_start(),
            SpiT::write_vec(vec![reg | 0x80]),
            SpiT::read_vec(resp),
            SpiT::transaction_end(),
        ]
    }
    /// One AK8963 byte through slave 4: address, register, (data), enable, status, DI.
    fn slv4(addr: u8, reg: u8, out: Option<u8>, di: u8) -> Vec<SpiT<u8>> {
        let mut v = [sw(0x31, addr), sw(0x32, reg)].concat();
        if let Some(o) = out {
            v.extend(sw(0x33, o));
        }
        v.extend([sw(0x34, 0x80), sr(0x36, vec![0x40]), sr(0x35, vec![di])].concat());
        v
    }

    #[test]
    fn spi_startup_reaches_the_ak8963_through_the_i2c_master() {
        let mut regs = vec![
            sr(0x75, vec![0x71]),
            sw(0x6B, 0x80),
            sw(0x6A, 0x10),
            sw(0x6B, 0x01),
            sw(0x6C, 0x00),
            sw(0x1A, 1),
            sw(0x19, 0),
            sw(0x1B, 2 << 3),
            sw(0x1C, 0x00),
            sw(0x1D, 1),
            sw(0x6A, 0x30),
            sw(0x24, 0x0D),
            sw(0x38, 0x01),
            slv4(0x8C, 0x00, None, 0x48),
            slv4(0x0C, 0x0A, Some(0x00), 0),
            slv4(0x0C, 0x0A, Some(0x0F), 0),
            slv4(0x8C, 0x10, None, 128),
            slv4(0x8C, 0x11, None, 128),
            slv4(0x8C, 0x12, None, 128),
            slv4(0x0C, 0x0A, Some(0x00), 0),
            slv4(0x0C, 0x0A, Some(0x16), 0),
            sw(0x25, 0x8C),
            sw(0x26, 0x02),
            sw(0x27, 0x88),
        ]
        .concat();
        // A wrong chip behind the master is refused too (second run below).
        let mut spi = SpiMock::new(&regs);
        // Sensor bursts go through the fast handle.
        let mut data_ex = sr(0x3B, level_burst([0; 3]));
        data_ex.extend(sr(0x3B, level_burst([0; 3])));
        let mut mag = vec![0x01];
        mag.extend([0i16, 100, 0].iter().flat_map(|w| w.to_le_bytes()));
        mag.push(0x10);
        data_ex.extend(sr(0x49, mag));
        let mut fast = SpiMock::new(&data_ex);
        let bus = SpiImuBus::new(spi.clone(), "SPI0 CE0").with_data_device(fast.clone());
        let mut imu = Mpu9250::start(bus, &cfg(1), &mut NoopDelay::new()).unwrap();
        let s = imu.sample(true).unwrap();
        // AK8963 y → sensor x.
        assert!((s.mag.unwrap() - Vector3::new(15.0, 0.0, 0.0)).norm() < 1e-9);
        spi.done();
        fast.done();

        regs.truncate(0);
        regs.extend(sr(0x75, vec![0xFF]));
        let mut spi = SpiMock::new(&regs);
        let err = Mpu9250::start(
            SpiImuBus::new(spi.clone(), "SPI0 CE0"),
            &cfg(0),
            &mut NoopDelay::new(),
        )
        .err()
        .unwrap();
        assert!(
            err.to_string().contains("SPI0 CE0") && err.to_string().contains("nothing answering"),
            "{err}"
        );
        spi.done();
    }
}
