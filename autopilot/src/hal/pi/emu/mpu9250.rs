//! The MPU-9250 and its AK8963 as register models, on I²C as the pin map wires them
//! (MPU at 0x68/0x69, the AK8963 at 0x0C once the bypass is open). Fed with the simulated
//! specific force, rate and field in the sensor frame; the data registers follow the
//! configured full scale, big-endian (AK8963: little-endian), saturating at full scale.

use crate::hal::mpu9250::{ak, reg};
use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource};
use nalgebra::Vector3;
use params::GRAVITY_M_S2;

/// Register access is refused for this long after a reset (datasheet: start-up time for
/// register read/write, 100 ms).
pub const RESET_BUSY_NS: u64 = 100_000_000;
/// PWR_MGMT_1 after a reset: CLKSEL = 1 (register map, reset values).
const PWR_MGMT_1_RESET: u8 = 0x01;
/// PWR_MGMT_1 SLEEP bit.
const SLEEP: u8 = 0x40;
/// The die temperature the model reports, °C.
const DIE_C: f64 = 25.0;
/// AK8963 ST2 BITM: the output is 16-bit.
const BITM: u8 = 0x10;
/// The AK8963's measurement range, µT (datasheet: ±4912 µT).
const MAG_RANGE_UT: f64 = 4912.0;
/// Factory sensitivity adjustments the emulated AK8963 has burnt in its fuse ROM.
pub const ASA: [u8; 3] = [0xB0, 0xB3, 0xA8];

fn nack() -> ErrorKind {
    ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)
}

/// A 16-bit two's-complement reading, clamped at full scale.
fn saturate(v: f64) -> i16 {
    v.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// The MPU-9250: accelerometer, gyro, temperature and the AK8963 in the same package.
#[derive(Clone, Debug)]
pub struct Mpu9250Model {
    regs: [u8; 128],
    ptr: u8,
    busy_until_ns: u64,
    /// Chip-frame specific force, m/s², and rate, rad/s.
    accel_chip: Vector3<f64>,
    gyro_chip: Vector3<f64>,
    /// `bus imu stuck`: the data registers keep this burst.
    frozen: Option<[u8; 14]>,
    /// `bus imu nack`: no transfer is acknowledged.
    pub nack: bool,
    pub ak: Ak8963Model,
}

impl Default for Mpu9250Model {
    fn default() -> Self {
        let mut m = Mpu9250Model {
            regs: [0; 128],
            ptr: 0,
            busy_until_ns: 0,
            accel_chip: Vector3::new(0.0, 0.0, GRAVITY_M_S2),
            gyro_chip: Vector3::zeros(),
            frozen: None,
            nack: false,
            ak: Ak8963Model::default(),
        };
        m.reset_registers();
        m
    }
}

impl Mpu9250Model {
    fn reset_registers(&mut self) {
        self.regs = [0; 128];
        self.regs[usize::from(reg::PWR_MGMT_1)] = PWR_MGMT_1_RESET;
        self.regs[usize::from(reg::WHO_AM_I)] = reg::WHO_AM_I_MPU9250;
    }

    /// The physics in the sensor frame (the driver's: x, −y, −z of the chip).
    pub fn set_motion(&mut self, accel_sensor_m_s2: Vector3<f64>, gyro_sensor_rad_s: Vector3<f64>) {
        let chip = |v: Vector3<f64>| Vector3::new(v.x, -v.y, -v.z);
        self.accel_chip = chip(accel_sensor_m_s2);
        self.gyro_chip = chip(gyro_sensor_rad_s);
    }

    /// `bus imu stuck`: the data registers keep what they hold now.
    pub fn freeze(&mut self) {
        self.frozen = Some(self.burst());
    }

    /// The register value the driver asked for.
    pub fn register(&self, r: u8) -> u8 {
        self.regs[usize::from(r & 0x7f)]
    }

    /// Whether the AK8963 answers at 0x0C (the bypass is open and the chip is awake).
    pub fn bypass_open(&self) -> bool {
        self.register(reg::INT_PIN_CFG) & reg::BYPASS_EN != 0
    }

    /// LSB per g at ACCEL_CONFIG's AFS_SEL (±2, 4, 8, 16 g).
    fn accel_lsb_per_m_s2(&self) -> f64 {
        let afs = (self.register(reg::ACCEL_CONFIG) >> 3) & 3;
        16384.0 / f64::from(1u16 << afs) / GRAVITY_M_S2
    }

    /// LSB per rad/s at GYRO_CONFIG's FS_SEL (±250, 500, 1000, 2000 °/s).
    fn gyro_lsb_per_rad_s(&self) -> f64 {
        let fs = (self.register(reg::GYRO_CONFIG) >> 3) & 3;
        32768.0 / (250.0 * f64::from(1u16 << fs)).to_radians()
    }

    /// ACCEL_XOUT_H..GYRO_ZOUT_L as the chip would put them out now.
    fn burst(&self) -> [u8; 14] {
        if let Some(f) = self.frozen {
            return f;
        }
        let mut out = [0u8; 14];
        if self.register(reg::PWR_MGMT_1) & SLEEP != 0 {
            return out;
        }
        let a = self.accel_chip * self.accel_lsb_per_m_s2();
        let g = self.gyro_chip * self.gyro_lsb_per_rad_s();
        let words = [
            saturate(a.x),
            saturate(a.y),
            saturate(a.z),
            saturate((DIE_C - 21.0) * 333.87),
            saturate(g.x),
            saturate(g.y),
            saturate(g.z),
        ];
        for (i, w) in words.iter().enumerate() {
            out[2 * i..2 * i + 2].copy_from_slice(&w.to_be_bytes());
        }
        out
    }

    fn read_register(&self, r: u8) -> u8 {
        let data = reg::ACCEL_XOUT_H..reg::ACCEL_XOUT_H + 14;
        if data.contains(&r) {
            self.burst()[usize::from(r - reg::ACCEL_XOUT_H)]
        } else {
            self.register(r)
        }
    }

    fn check(&self, now_ns: u64) -> Result<(), ErrorKind> {
        if self.nack || now_ns < self.busy_until_ns {
            return Err(nack());
        }
        Ok(())
    }

    /// An I²C write: the register pointer, then data with auto-increment.
    pub fn write(&mut self, bytes: &[u8], now_ns: u64) -> Result<(), ErrorKind> {
        self.check(now_ns)?;
        let Some((&first, data)) = bytes.split_first() else {
            return Ok(());
        };
        self.ptr = first & 0x7f;
        for &v in data {
            let r = self.ptr;
            if r == reg::PWR_MGMT_1 && v & reg::H_RESET != 0 {
                self.reset_registers();
                self.busy_until_ns = now_ns + RESET_BUSY_NS;
                return Ok(());
            }
            // WHO_AM_I is read-only.
            if r != reg::WHO_AM_I {
                self.regs[usize::from(r)] = v;
            }
            self.ptr = (r + 1) & 0x7f;
        }
        Ok(())
    }

    /// An I²C read from the register pointer, with auto-increment.
    pub fn read(&mut self, buf: &mut [u8], now_ns: u64) -> Result<(), ErrorKind> {
        self.check(now_ns)?;
        // One burst: every byte from the same sample, as the chip's shadow registers give.
        for b in buf.iter_mut() {
            *b = self.read_register(self.ptr);
            self.ptr = (self.ptr + 1) & 0x7f;
        }
        Ok(())
    }
}

/// The AK8963 magnetometer as the driver uses it: WIA, CNTL1 modes through power-down,
/// the fuse ROM's ASA, continuous 100 Hz 16-bit data with DRDY, HOFL and the ST2 read
/// that ends a sample.
#[derive(Clone, Debug, Default)]
pub struct Ak8963Model {
    ptr: u8,
    mode: u8,
    /// The latest field in AK8963 axes, µT.
    field_ak_ut: Vector3<f64>,
    drdy: bool,
    /// Mode changes that skipped power-down (datasheet 6.3), ignored as the chip would.
    pub refused_mode_changes: u32,
}

impl Ak8963Model {
    /// A new sample of the field in the sensor frame, µT (the driver's: y_ak, −x_ak, z_ak).
    pub fn set_field(&mut self, sensor_ut: Vector3<f64>) {
        self.field_ak_ut = Vector3::new(-sensor_ut.y, sensor_ut.x, sensor_ut.z);
        if self.mode == ak::CONTINUOUS_100HZ_16BIT & 0x0f {
            self.drdy = true;
        }
    }

    fn data(&self) -> [u8; 6] {
        let mut out = [0u8; 6];
        for (i, (h, asa)) in self.field_ak_ut.iter().zip(ASA).enumerate() {
            let gain = crate::hal::mpu9250::asa_gain(asa);
            let w = saturate(h / (ak::UT_PER_LSB * gain));
            out[2 * i..2 * i + 2].copy_from_slice(&w.to_le_bytes());
        }
        out
    }

    fn overflow(&self) -> bool {
        self.field_ak_ut.amax() > MAG_RANGE_UT
    }

    fn read_register(&mut self, r: u8) -> u8 {
        match r {
            ak::WIA => ak::WIA_VALUE,
            ak::ST1 => u8::from(self.drdy),
            0x03..=0x08 => self.data()[usize::from(r - 0x03)],
            // ST2: reading it ends the sample.
            0x09 => {
                self.drdy = false;
                BITM | if self.overflow() { ak::HOFL } else { 0 }
            }
            ak::CNTL1 => self.mode | BITM,
            // ASA reads as zero outside fuse-ROM mode.
            0x10..=0x12 if self.mode == ak::FUSE_ROM => ASA[usize::from(r - 0x10)],
            _ => 0,
        }
    }

    pub fn write(&mut self, bytes: &[u8]) -> Result<(), ErrorKind> {
        let Some((&first, data)) = bytes.split_first() else {
            return Ok(());
        };
        self.ptr = first;
        for &v in data {
            if self.ptr == ak::CNTL1 {
                let mode = v & 0x0f;
                if self.mode != ak::POWER_DOWN && mode != ak::POWER_DOWN {
                    self.refused_mode_changes += 1;
                } else {
                    self.mode = mode;
                }
            }
            self.ptr += 1;
        }
        Ok(())
    }

    pub fn read(&mut self, buf: &mut [u8]) -> Result<(), ErrorKind> {
        for b in buf.iter_mut() {
            *b = self.read_register(self.ptr);
            self.ptr += 1;
        }
        Ok(())
    }
}
