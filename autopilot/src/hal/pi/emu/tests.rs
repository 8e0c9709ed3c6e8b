//! The real drivers on the emulated chips: they must read back the physics' numbers at
//! the right scale.

use super::*;
use crate::hal::bus::I2cImuBus;
use crate::hal::ina219::{Ina219, Ina219Config};
use crate::hal::mpu9250::{reg, Mpu9250, Mpu9250Config};
use crate::hal::pca9685::{Pca9685Config, Pca9685Motors};
use crate::hal::{BatterySource, ImuSource, Motors};
use nalgebra::Vector3;
use params::GRAVITY_M_S2;

const ADDR: Addresses = Addresses {
    mpu: 0x68,
    pca: 0x40,
    ina: Some(0x41),
};

fn board() -> SharedChips {
    Arc::new(Mutex::new(Chips::new(ADDR, 0.0005)))
}

fn level() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -GRAVITY_M_S2)
}

fn imu(chips: &SharedChips) -> Mpu9250<I2cImuBus<EmuI2c>> {
    chips
        .lock()
        .unwrap()
        .mpu
        .set_motion(level(), Vector3::zeros());
    let cfg = Mpu9250Config {
        rest_samples: 20,
        ..Mpu9250Config::default()
    };
    Mpu9250::start(
        I2cImuBus::new(EmuI2c::new(chips.clone()), "I2C bus 1", 0x68),
        &cfg,
        &mut EmuClockDelay(chips.clone()),
    )
    .unwrap()
}

#[test]
fn the_mpu9250_driver_reads_one_g_on_z_at_rest_and_the_rates_and_field_given() {
    let chips = board();
    let mut m = imu(&chips);
    let s = m.sample(true).unwrap();
    // 1 g on sensor z within one LSB (±2 g: 16384 LSB/g).
    let lsb = GRAVITY_M_S2 / 16384.0;
    assert!((s.accel_m_s2 - level()).amax() <= lsb, "{:?}", s.accel_m_s2);
    assert!(s.gyro_rad_s.amax() < 1e-12);
    let rate = Vector3::new(0.5, -1.25, 3.0);
    let field = Vector3::new(21.0, -4.5, 43.0);
    {
        let mut c = chips.lock().unwrap();
        c.mpu.set_motion(Vector3::new(3.0, -2.0, -9.0), rate);
        c.mpu.ak.set_field(field);
    }
    let s = m.sample(true).unwrap();
    // ±1000 °/s: 32.8 LSB per °/s.
    let gyro_lsb = 1000f64.to_radians() / 32768.0;
    assert!(
        (s.gyro_rad_s - rate).amax() <= gyro_lsb,
        "{:?}",
        s.gyro_rad_s
    );
    assert!((s.accel_m_s2 - Vector3::new(3.0, -2.0, -9.0)).amax() <= lsb);
    let mag = s.mag.expect("DRDY was set");
    // 0.15 µT per LSB before the factory adjustment (up to 1.5x).
    assert!((mag - field).amax() <= 0.15 * 1.5 / 2.0 + 1e-9, "{mag:?}");
    // Read again before the next 100 Hz sample: nothing new.
    assert_eq!(m.sample(true).unwrap().mag, None);
}

#[test]
fn the_accelerometer_saturates_at_its_full_scale() {
    let chips = board();
    let mut m = imu(&chips);
    chips.lock().unwrap().mpu.set_motion(
        Vector3::new(0.0, 0.0, -3.0 * GRAVITY_M_S2),
        Vector3::zeros(),
    );
    let z = m.sample(false).unwrap().accel_m_s2.z;
    // −(−32768 LSB) on chip z is +32767 · g/16384 … sensor z = −2 g.
    assert!((z + 2.0 * GRAVITY_M_S2).abs() < 1e-3, "{z}");
}

#[test]
fn the_mpu9250_refuses_the_bus_for_100_ms_after_a_reset() {
    let chips = board();
    let mut i2c = EmuI2c::new(chips.clone());
    i2c.write(0x68, &[reg::PWR_MGMT_1, reg::H_RESET]).unwrap();
    let mut who = [0u8];
    let e = i2c
        .write_read(0x68, &[reg::WHO_AM_I], &mut who)
        .unwrap_err();
    assert_eq!(e.0, ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
    chips.lock().unwrap().now_ns += mpu9250::RESET_BUSY_NS;
    i2c.write_read(0x68, &[reg::WHO_AM_I], &mut who).unwrap();
    assert_eq!(who[0], 0x71);
    // The AK8963 is not on the bus until the bypass opens.
    assert!(i2c.write_read(0x0C, &[0], &mut who).is_err());
}

#[test]
fn a_nacking_or_stuck_mpu9250_reaches_the_driver() {
    let chips = board();
    let mut m = imu(&chips);
    chips.lock().unwrap().apply(BoardFault::ImuStuck);
    let before = m.sample(false).unwrap();
    chips
        .lock()
        .unwrap()
        .mpu
        .set_motion(Vector3::new(1.0, 2.0, -9.0), Vector3::new(0.3, 0.0, 0.0));
    assert_eq!(m.sample(false).unwrap(), before, "frozen data");
    chips.lock().unwrap().apply(BoardFault::ImuNack);
    let e = m.sample(false).unwrap_err().to_string();
    assert!(e.contains("MPU-9250 on I2C bus 1 address 0x68"), "{e}");
    assert!(e.contains("NoAcknowledge"), "{e}");
}

fn pca(chips: &SharedChips, oscillator_hz: f64) -> Pca9685Motors<EmuI2c> {
    let cfg = Pca9685Config {
        oscillator_hz,
        ..Pca9685Config::default()
    };
    Pca9685Motors::start(
        EmuI2c::new(chips.clone()),
        "I2C bus 1",
        cfg,
        &mut EmuClockDelay(chips.clone()),
    )
    .unwrap()
}

#[test]
fn the_pca9685s_pulse_widths_reach_the_escs() {
    let chips = board();
    let oe = EmuPin::default();
    assert_eq!(
        esc_pulses_us(&chips.lock().unwrap(), [0, 1, 2, 3], &oe),
        [None; 4],
        "asleep at power-up: no signal"
    );
    let mut m = pca(&chips, 25.0e6);
    let off = esc_pulses_us(&chips.lock().unwrap(), [0, 1, 2, 3], &oe);
    for p in off {
        assert!((p.unwrap() - 1000.0).abs() <= 0.3, "{off:?}");
    }
    m.write_us([1100.0, 1500.0, 1900.0, 2000.0]).unwrap();
    let c = chips.lock().unwrap();
    assert!((c.pca.period_us() - 2457.6).abs() < 1e-6);
    let pw = esc_pulses_us(&c, [0, 1, 2, 3], &oe);
    for (got, want) in pw.iter().zip([1100.0, 1500.0, 1900.0, 2000.0]) {
        // One count is 0.6 µs: rounding gives at most half of it.
        assert!((got.unwrap() - want).abs() <= 0.3, "{pw:?}");
    }
    assert_eq!(c.pca.refused_prescale, 0, "PRE_SCALE written asleep");
    let mut high = oe.clone();
    embedded_hal::digital::OutputPin::set_high(&mut high).unwrap();
    assert_eq!(esc_pulses_us(&c, [0, 1, 2, 3], &oe), [None; 4], "OE high");
}

#[test]
fn an_uncorrected_oscillator_error_shows_in_the_pulses() {
    // A chip whose oscillator runs at 26 MHz, driven as if it ran at 25 MHz: +4 %.
    let chips = board();
    chips.lock().unwrap().pca.oscillator_hz = 26.0e6;
    let mut m = pca(&chips, 25.0e6);
    m.write_us([1500.0; 4]).unwrap();
    let p = chips.lock().unwrap().pca.pulse_us(0).unwrap();
    assert!((p - 1500.0 * 25.0 / 26.0).abs() < 1.0, "{p}");
    // PI_PCA_OSC_HZ set to the measured 26 MHz corrects it.
    let chips = board();
    chips.lock().unwrap().pca.oscillator_hz = 26.0e6;
    let mut m = pca(&chips, 26.0e6);
    m.write_us([1500.0; 4]).unwrap();
    let p = chips.lock().unwrap().pca.pulse_us(0).unwrap();
    assert!((p - 1500.0).abs() <= 0.6, "{p}");
}

#[test]
fn the_ina219_driver_reads_the_packs_volts_and_amps() {
    let chips = board();
    let cfg = Ina219Config {
        address: 0x41,
        shunt_ohm: 0.0005,
        ..Ina219Config::default()
    };
    let mut ina = Ina219::start(EmuI2c::new(chips.clone()), "I2C bus 1", cfg).unwrap();
    {
        let mut c = chips.lock().unwrap();
        let i = c.ina.as_mut().unwrap();
        i.bus_v = 11.47;
        i.current_a = 23.4;
    }
    let s = ina.reading(0).unwrap();
    // 4 mV and 10 µV / 0.5 mΩ = 20 mA steps.
    assert!((s.voltage_v - 11.47).abs() <= 0.002, "{s:?}");
    assert!((s.current_a - 23.4).abs() <= 0.01, "{s:?}");
    // Beyond ±80 mV (160 A) the driver refuses the reading.
    chips.lock().unwrap().ina.as_mut().unwrap().current_a = 200.0;
    assert!(ina.measure().is_err());
    chips.lock().unwrap().apply(BoardFault::PowerNack);
    let e = ina.measure().unwrap_err().to_string();
    assert!(e.contains("INA219 on I2C bus 1 address 0x41"), "{e}");
}

#[test]
fn fault_codes_round_trip() {
    for f in BoardFault::ALL {
        assert_eq!(BoardFault::from_code(f.code()), Some(f));
    }
    assert_eq!(BoardFault::from_code(0), None);
}
