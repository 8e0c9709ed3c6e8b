//! The Pi's optional position sources, started from the pin map: the PMW3901 optical flow
//! sensor and the GPS receiver. Each runs on its own poller thread (their reads wait) and
//! hands samples to the control thread through a mailbox. A device that is missing or
//! does not answer is a warning naming it, and the vehicle runs without that source;
//! never an error that stops the flight process.
//!
//! Generic over the bus and port, so it builds and is tested without the `pi` feature; the
//! backend passes rppal's.

use crate::hal::flow::{FlowSample, FlowSource as _};
use crate::hal::gps::{GpsConfig, GpsPort, GpsReceiver, GpsSample};
use crate::hal::mailbox::Mailbox;
use crate::hal::pinmap::{FlowWiring, GpsWiring};
use crate::hal::pmw3901::{Pmw3901, Pmw3901Config};
use crate::hal::poller::Poller;
use crate::hal::{Error, HalError};
use embedded_hal::delay::DelayNs;
use embedded_hal::spi::SpiDevice;
use std::time::Duration;

/// Flow reads per second: two per 10 ms window, so jitter never skips a window.
pub const FLOW_READ_PERIOD: Duration = Duration::from_millis(5);

/// Without a single UBX frame or NMEA sentence for this long, start-up warns, µs.
pub const GPS_SILENT_US: u64 = 3_000_000;

/// A running source: keep `poller` alive for as long as `samples` is read.
pub struct Running<T> {
    pub poller: Poller,
    pub samples: Mailbox<T>,
}

/// Starts the flow sensor on `spi` (already opened; `Err` if that failed). `Err` is the
/// start-up warning to print.
pub fn start_flow<D: SpiDevice + Send + 'static>(
    spi: Result<D, HalError>,
    wiring: &FlowWiring,
    delay: &mut impl DelayNs,
    clock: fn() -> u64,
) -> Result<Running<FlowSample>, String> {
    let without = "; flying without optical flow";
    let bus = format!("SPI{} CE{}", wiring.spi_bus, wiring.chip_select);
    let cfg = Pmw3901Config {
        rad_per_count: wiring.rad_per_count,
        yaw_deg: wiring.yaw_deg,
        ..Pmw3901Config::default()
    };
    let mut sensor = spi
        .and_then(|spi| Pmw3901::start(spi, bus, cfg, delay).map_err(Error::erase))
        .map_err(|e| format!("{e}{without}"))?;
    let samples = Mailbox::new();
    let out = samples.clone();
    let poller = Poller::spawn("flow", move || {
        if let Some(s) = sensor.sample(clock()) {
            out.put(s);
        }
        std::thread::sleep(FLOW_READ_PERIOD);
    })
    .map_err(|e| format!("PMW3901: cannot start its thread: {e}{without}"))?;
    Ok(Running { poller, samples })
}

/// Starts the GPS on `port` (already opened at any baud; `Err` if that failed): configures
/// it and polls it. `Err` is the start-up warning; `warn` receives the one later warning,
/// if the receiver stays silent for [`GPS_SILENT_US`].
pub fn start_gps<P: GpsPort + Send + 'static>(
    port: Result<P, HalError>,
    wiring: &GpsWiring,
    delay: &mut impl DelayNs,
    clock: fn() -> u64,
    warn: fn(&str),
) -> Result<Running<GpsSample>, String> {
    let without = "; flying without GPS";
    let cfg = GpsConfig {
        baud: wiring.baud,
        rate_hz: wiring.rate_hz,
    };
    let mut rx = port
        .and_then(|p| GpsReceiver::start(p, cfg, delay))
        .map_err(|e| format!("GPS on {}: {e}{without}", wiring.device))?;
    let samples = Mailbox::new();
    let out = samples.clone();
    let started_us = clock();
    let mut warned = false;
    let silent = format!(
        "GPS on {}: no UBX or NMEA data in {} s at {} baud: check its power and wiring (its TX to the Pi's RX) and, for a receiver that only speaks NMEA, that it sends at {} baud; flying without GPS until it does",
        wiring.device,
        GPS_SILENT_US / 1_000_000,
        wiring.baud,
        wiring.baud
    );
    let poller = Poller::spawn("gps", move || {
        let now = clock();
        if let Some(s) = rx.poll(now) {
            out.put(s);
        }
        let st = rx.stats();
        let heard = st.ubx_pvt + st.ubx_other + st.nmea_fix + st.nmea_other + st.nmea_shadowed;
        if !warned && heard == 0 && now.saturating_sub(started_us) >= GPS_SILENT_US {
            warned = true;
            warn(&silent);
        }
    })
    .map_err(|e| format!("GPS: cannot start its thread: {e}{without}"))?;
    Ok(Running { poller, samples })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::pinmap::PinMap;
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::spi::{Mock, Transaction as T};
    use std::sync::atomic::{AtomicU64, Ordering};

    fn example() -> PinMap {
        PinMap::from_toml(
            include_str!("../../../../params/pi-pins.toml"),
            "params/pi-pins.toml",
        )
        .unwrap()
    }

    fn clock() -> u64 {
        crate::hal::rt::monotonic_us()
    }

    #[test]
    fn a_missing_flow_sensor_is_a_warning_naming_it() {
        let w = example().flow.unwrap();
        // Nothing on the chip select: every byte reads 0.
        let read = |reg: u8| {
            vec![
                T::transaction_start(),
                T::write_vec(vec![reg]),
                T::delay(crate::hal::pmw3901::READ_GAP_NS),
                T::read_vec(vec![0]),
                T::transaction_end(),
            ]
        };
        let mut t = vec![
            T::transaction_start(),
            T::write_vec(vec![0xBA, 0x5A]),
            T::delay(crate::hal::pmw3901::WRITE_GAP_NS),
            T::transaction_end(),
        ];
        t.extend(read(0x00));
        t.extend(read(0x5F));
        let mut mock = Mock::new(&t);
        let err = start_flow(Ok(mock.clone()), &w, &mut NoopDelay, clock)
            .err()
            .unwrap();
        assert!(
            err.starts_with(
                "PMW3901 optical flow sensor not found on SPI0 CE0: Product_ID (0x00) read 0x00"
            ),
            "{err}"
        );
        assert!(err.ends_with("; flying without optical flow"), "{err}");
        mock.done();
        // The SPI device itself could not be opened.
        let err = start_flow::<Mock<u8>>(
            Err(HalError::Config(
                "cannot open SPI0 CE0 (/dev/spidev0.0): No such file".into(),
            )),
            &w,
            &mut NoopDelay,
            clock,
        )
        .err()
        .unwrap();
        assert!(
            err.contains("/dev/spidev0.0") && err.contains("without optical flow"),
            "{err}"
        );
    }

    /// A port that replays chunks, one per read, then stays silent.
    struct Replay(Vec<Vec<u8>>);

    impl GpsPort for Replay {
        fn set_baud(&mut self, _baud: u32) -> Result<(), HalError> {
            Ok(())
        }
        fn write_all(&mut self, _bytes: &[u8]) -> Result<(), HalError> {
            Ok(())
        }
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, HalError> {
            std::thread::sleep(Duration::from_millis(1));
            if self.0.is_empty() {
                return Ok(0);
            }
            let c = self.0.remove(0);
            buf[..c.len()].copy_from_slice(&c);
            Ok(c.len())
        }
    }

    fn nmea(body: &str) -> Vec<u8> {
        let sum = body.bytes().fold(0u8, |a, c| a ^ c);
        format!("${body}*{sum:02X}\r\n").into_bytes()
    }

    static WARNINGS: AtomicU64 = AtomicU64::new(0);
    fn count_warning(text: &str) {
        assert!(
            text.contains("no UBX or NMEA data in 3 s at 115200 baud"),
            "{text}"
        );
        WARNINGS.fetch_add(1, Ordering::SeqCst);
    }

    /// A clock that runs 1000× fast, so the silence warning comes within milliseconds.
    fn fast_clock() -> u64 {
        crate::hal::rt::monotonic_us() * 1000
    }

    #[test]
    fn gps_solutions_reach_the_mailbox_and_silence_is_warned_once() {
        let w = example().gps.unwrap();
        let gga = nmea("GPGGA,123519.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,46.9,M,,");
        let vtg = nmea("GPVTG,090.0,T,,M,1.944,N,3.6,K,A");
        let running = start_gps(
            Ok(Replay(vec![vtg, gga])),
            &w,
            &mut NoopDelay,
            clock,
            count_warning,
        )
        .unwrap();
        let mut got = None;
        for _ in 0..5000 {
            got = got.or(running.samples.take());
            if got.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let s = got.expect("a solution within 5 s");
        assert_eq!(s.lat_e7, 481_173_000);
        assert!((s.vel_ned_m_s.y - 1.0).abs() < 1e-3, "{:?}", s.vel_ned_m_s);
        drop(running);

        let silent = start_gps(
            Ok(Replay(vec![])),
            &w,
            &mut NoopDelay,
            fast_clock,
            count_warning,
        )
        .unwrap();
        for _ in 0..5000 {
            if WARNINGS.load(Ordering::SeqCst) > 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(Duration::from_millis(20));
        drop(silent);
        assert_eq!(WARNINGS.load(Ordering::SeqCst), 1, "warned once");

        let err = start_gps::<Replay>(
            Err(HalError::Config(
                "cannot open /dev/serial0: No such file or directory".into(),
            )),
            &w,
            &mut NoopDelay,
            clock,
            count_warning,
        )
        .err()
        .unwrap();
        assert!(
            err.starts_with("GPS on /dev/serial0: cannot open /dev/serial0")
                && err.ends_with("flying without GPS"),
            "{err}"
        );
    }
}
