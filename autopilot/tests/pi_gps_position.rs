//! A u-blox receiver's bytes reach the Navigator on the Pi's path: UBX NAV-PVT frames
//! (built here with their checksums) come out of a scripted serial port, through
//! GpsReceiver, the poller's mailbox and GpsPosition (home = first good fix), into the
//! FlightLoop and a real FlightCore, whose position estimate follows the receiver's
//! geodetic position in metres. No Pi needed.

use autopilot::flight::FlightCore;
use autopilot::hal::control_loop::{FlightLoop, LoopConfig};
use autopilot::hal::gps::{GpsConfig, GpsPort, GpsReceiver, GpsSample};
use autopilot::hal::gps_local::{GpsGate, GpsPosition};
use autopilot::hal::mailbox::Mailbox;
use autopilot::hal::{HalError, ImuSource, Motors, Mounting, RcSource};
use autopilot::{ImuSample, RcInput};
use embedded_hal_mock::eh1::delay::NoopDelay;
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

mod common;
use common::{GroundLidar, PERIOD_US};

const RATE_HZ: f64 = 400.0;
const HOME_LAT_E7: i32 = 473_977_418;
const HOME_LON_E7: i32 = 85_455_938;

fn ubx(class: u8, id: u8, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0xB5, 0x62, class, id];
    f.extend((payload.len() as u16).to_le_bytes());
    f.extend(payload);
    let (mut a, mut b) = (0u8, 0u8);
    for byte in &f[2..] {
        a = a.wrapping_add(*byte);
        b = b.wrapping_add(a);
    }
    f.extend([a, b]);
    f
}

/// NAV-PVT: 3D fix, gnssFixOK, 12 satellites, 0.8 m / 1.2 m / 0.1 m/s accuracy.
fn nav_pvt(itow_ms: u32, lat_e7: i32, lon_e7: i32, h_msl_mm: i32, vel_mm_s: [i32; 3]) -> Vec<u8> {
    let mut b = vec![0u8; 92];
    b[0..4].copy_from_slice(&itow_ms.to_le_bytes());
    b[20] = 3;
    b[21] = 0x01;
    b[23] = 12;
    b[24..28].copy_from_slice(&lon_e7.to_le_bytes());
    b[28..32].copy_from_slice(&lat_e7.to_le_bytes());
    b[36..40].copy_from_slice(&h_msl_mm.to_le_bytes());
    b[40..44].copy_from_slice(&800u32.to_le_bytes());
    b[44..48].copy_from_slice(&1200u32.to_le_bytes());
    for (i, v) in vel_mm_s.iter().enumerate() {
        b[48 + 4 * i..52 + 4 * i].copy_from_slice(&v.to_le_bytes());
    }
    b[68..72].copy_from_slice(&100u32.to_le_bytes());
    b[76..78].copy_from_slice(&110u16.to_le_bytes());
    ubx(0x01, 0x07, &b)
}

/// The receiver's side of the UART: what it will send, one chunk per read.
#[derive(Clone, Default)]
struct Uart(Arc<Mutex<VecDeque<Vec<u8>>>>);

impl GpsPort for Uart {
    fn set_baud(&mut self, _baud: u32) -> Result<(), HalError> {
        Ok(())
    }
    fn write_all(&mut self, _bytes: &[u8]) -> Result<(), HalError> {
        Ok(())
    }
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, HalError> {
        let Some(chunk) = self.0.lock().unwrap().pop_front() else {
            return Ok(0);
        };
        buf[..chunk.len()].copy_from_slice(&chunk);
        Ok(chunk.len())
    }
}

/// A level IMU at rest.
struct LevelImu;
impl ImuSource for LevelImu {
    fn sample(&mut self, _with_mag: bool) -> Result<ImuSample, HalError> {
        Ok(ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(0.0, 0.0, -9.81),
            mag: Some(Vector3::new(20.0, 0.0, 34.6)),
        })
    }
}

struct NoRc;
impl RcSource for NoRc {
    fn sample(&mut self, _: u64) -> Option<RcInput> {
        None
    }
    fn lost_mask(&self, _: u64) -> u8 {
        0
    }
}

struct NoMotors;
impl Motors for NoMotors {
    fn write_us(&mut self, _: [f64; 4]) -> Result<(), HalError> {
        Ok(())
    }
    fn off(&mut self) {}
}

#[test]
fn nav_pvt_bytes_become_the_navigators_local_position() {
    let uart = Uart::default();
    let mut rx = GpsReceiver::start(uart.clone(), GpsConfig::default(), &mut NoopDelay).unwrap();
    let mailbox: Mailbox<GpsSample> = Mailbox::new();
    let core = FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
    let mut fl = FlightLoop::new(
        core,
        LevelImu,
        NoRc,
        GroundLidar,
        NoMotors,
        Mounting::default(),
        LoopConfig {
            rate_hz: RATE_HZ,
            ..LoopConfig::default()
        },
    );
    fl.set_position_source(Box::new(GpsPosition::new(
        mailbox.clone(),
        GpsGate::default(),
    )));
    // 0.0001° of latitude north of home: 11.12 m on GeoOrigin's 6371 km sphere.
    let north_m = 6_371_000.0 * 1e-4_f64.to_radians();
    let mut t = 0u64;
    // 5 Hz solutions: 10 s at home, a 16 s walk 0.0001° north (0.69 m/s; the estimator's
    // innovation gate rightly refuses an 11 m jump from a vehicle the IMU says is still),
    // then 14 s there, 2 m higher.
    let walk_mm_s = (north_m / 16.0 * 1000.0).round() as i32;
    for epoch in 0..200u32 {
        let (lat, h_msl, v_n) = match epoch {
            0..50 => (HOME_LAT_E7, 488_000, 0),
            50..130 => (
                HOME_LAT_E7 + ((epoch - 50) as f64 * 1000.0 / 80.0).round() as i32,
                488_000,
                walk_mm_s,
            ),
            _ => (HOME_LAT_E7 + 1000, 490_000, 0),
        };
        // Split mid-frame, as a UART read would.
        let frame = nav_pvt(epoch * 200, lat, HOME_LON_E7, h_msl, [v_n, 0, 0]);
        let (a, b) = frame.split_at(37);
        uart.0.lock().unwrap().extend([a.to_vec(), b.to_vec()]);
        for _ in 0..80 {
            // The poller's step, then the control thread's tick.
            if let Some(s) = rx.poll(t * PERIOD_US) {
                mailbox.put(s);
            }
            fl.tick(t * PERIOD_US).unwrap();
            t += 1;
        }
        if epoch == 49 {
            let p = fl.core().telemetry().pos_ned_m;
            assert!(p.xy().norm() < 0.3, "at home: {p}");
        }
    }
    let tel = fl.core().telemetry();
    assert!(
        (tel.pos_ned_m.x - north_m).abs() < 0.5,
        "north {} m, GPS says {north_m:.2} m",
        tel.pos_ned_m.x
    );
    assert!(tel.pos_ned_m.y.abs() < 0.5, "east {}", tel.pos_ned_m.y);
    assert_eq!(rx.stats().ubx_pvt, 200);
    assert_eq!(rx.stats().rejected, 0);
}
