//! Frames are built here from the u-blox interface description (and NMEA 0183), with
//! their own checksums, not by the crates under test.

use super::*;
use embedded_hal_mock::eh1::delay::NoopDelay;

/// UBX frame: sync, class, id, little-endian length, payload, 8-bit Fletcher checksum over
/// class..payload.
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

struct Pvt {
    itow_ms: u32,
    fix_type: u8,
    flags: u8,
    valid: u8,
    num_sv: u8,
    lat_e7: i32,
    lon_e7: i32,
    h_msl_mm: i32,
    h_acc_mm: u32,
    v_acc_mm: u32,
    vel_mm_s: [i32; 3],
    s_acc_mm_s: u32,
}

fn good_pvt() -> Pvt {
    Pvt {
        itow_ms: 345_600_200,
        fix_type: 3,
        flags: 0x01,
        valid: 0x07,
        num_sv: 14,
        lat_e7: 473_977_418,
        lon_e7: 85_455_938,
        h_msl_mm: 488_123,
        h_acc_mm: 850,
        v_acc_mm: 1_400,
        vel_mm_s: [1_250, -300, 40],
        s_acc_mm_s: 120,
    }
}

/// UBX-NAV-PVT (class 0x01, id 0x07, 92 bytes), UTC 2026-12-21 18:30:15.25.
fn nav_pvt(p: &Pvt) -> Vec<u8> {
    let mut b = vec![0u8; 92];
    b[0..4].copy_from_slice(&p.itow_ms.to_le_bytes());
    b[4..6].copy_from_slice(&2026u16.to_le_bytes());
    b[6] = 12;
    b[7] = 21;
    b[8] = 18;
    b[9] = 30;
    b[10] = 15;
    b[11] = p.valid;
    b[16..20].copy_from_slice(&250_000_000i32.to_le_bytes());
    b[20] = p.fix_type;
    b[21] = p.flags;
    b[23] = p.num_sv;
    b[24..28].copy_from_slice(&p.lon_e7.to_le_bytes());
    b[28..32].copy_from_slice(&p.lat_e7.to_le_bytes());
    b[32..36].copy_from_slice(&(p.h_msl_mm + 47_000).to_le_bytes());
    b[36..40].copy_from_slice(&p.h_msl_mm.to_le_bytes());
    b[40..44].copy_from_slice(&p.h_acc_mm.to_le_bytes());
    b[44..48].copy_from_slice(&p.v_acc_mm.to_le_bytes());
    for (i, v) in p.vel_mm_s.iter().enumerate() {
        b[48 + 4 * i..52 + 4 * i].copy_from_slice(&v.to_le_bytes());
    }
    b[68..72].copy_from_slice(&p.s_acc_mm_s.to_le_bytes());
    b[76..78].copy_from_slice(&123u16.to_le_bytes());
    ubx(0x01, 0x07, &b)
}

/// `$BODY*XX\r\n` with the XOR checksum of BODY.
fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |a, c| a ^ c);
    format!("${body}*{sum:02X}\r\n")
}

const RMC: &str = "GPRMC,123519.00,A,4807.0380,N,01131.0000,E,19.438,090.0,230394,,,A";
const GGA: &str = "GPGGA,123519.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,46.9,M,,";

#[test]
fn nav_pvt_gives_fix_position_velocity_accuracy_and_time() {
    let mut d = GpsDecoder::new();
    let s = d.feed(&nav_pvt(&good_pvt()), 7_000_000).unwrap();
    assert_eq!(s.protocol, GpsProtocol::Ubx);
    assert_eq!(s.timestamp_us, 7_000_000);
    assert_eq!(s.fix, GpsFix::Fix3D);
    assert_eq!(s.fix.mavlink(), 3);
    assert_eq!((s.lat_e7, s.lon_e7), (473_977_418, 85_455_938));
    assert_eq!(s.alt_msl_mm, 488_123, "MSL, not the ellipsoid height");
    assert!((s.vel_ned_m_s - Vector3::new(1.25, -0.3, 0.04)).norm() < 1e-9);
    assert!(s.vel_valid && s.vel_down_valid);
    assert!((s.h_acc_m.unwrap() - 0.85).abs() < 1e-12);
    assert!((s.v_acc_m.unwrap() - 1.4).abs() < 1e-12);
    assert!((s.s_acc_m_s.unwrap() - 0.12).abs() < 1e-12);
    assert_eq!(s.satellites, 14);
    assert_eq!(s.time_of_week_ms, Some(345_600_200));
    // 2026-12-21T18:30:15.25Z.
    assert_eq!(s.utc_us, Some(1_797_877_815_250_000));
    assert!((s.dop.unwrap() - 1.23).abs() < 1e-9);
    assert_eq!(d.stats().ubx_pvt, 1);
    assert_eq!(d.stats().rejected, 0);
}

#[test]
fn fix_ok_flag_differential_and_carrier_solutions_set_the_fix() {
    let mut d = GpsDecoder::new();
    let with = |fix_type: u8, flags: u8, valid: u8| Pvt {
        fix_type,
        flags,
        valid,
        ..good_pvt()
    };
    let fix_of = |d: &mut GpsDecoder, p: Pvt| d.feed(&nav_pvt(&p), 0).unwrap();
    // A 3D solution without gnssFixOK (outside the accuracy masks) is no fix.
    let s = fix_of(&mut d, with(3, 0x00, 0x07));
    assert_eq!(s.fix, GpsFix::NoFix);
    assert!(!s.vel_valid);
    assert_eq!(fix_of(&mut d, with(2, 0x01, 0x07)).fix, GpsFix::Fix2D);
    assert_eq!(fix_of(&mut d, with(3, 0x03, 0x07)).fix, GpsFix::Dgps);
    assert_eq!(fix_of(&mut d, with(3, 0x41, 0x07)).fix, GpsFix::RtkFloat);
    assert_eq!(fix_of(&mut d, with(3, 0x81, 0x07)).fix, GpsFix::RtkFixed);
    assert_eq!(
        fix_of(&mut d, with(5, 0x01, 0x07)).fix,
        GpsFix::NoFix,
        "time only"
    );
    // Time not fully resolved: no UTC.
    assert_eq!(fix_of(&mut d, with(3, 0x01, 0x03)).utc_us, None);
}

#[test]
fn garbage_partial_frames_and_bad_checksums_are_counted_not_a_panic() {
    let mut d = GpsDecoder::new();
    let good = nav_pvt(&good_pvt());
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x55;
    let mut stream: Vec<u8> = b"\x00\xff\x13 noise \xb5 still noise".to_vec();
    stream.extend(&bad);
    stream.extend(&good[..40]);
    assert_eq!(d.feed(&stream, 1), None, "half a frame is not a solution");
    assert_eq!(d.stats().rejected, 1, "{:?}", d.stats());
    let s = d.feed(&good[40..], 2).unwrap();
    assert_eq!(s.lat_e7, 473_977_418);
    assert_eq!(s.timestamp_us, 2, "stamped when its last byte arrived");
    // A long run of pseudo-random bytes: no panic, and a good frame after it still decodes.
    let mut x: u32 = 12345;
    let noise: Vec<u8> = (0..20_000)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (x >> 16) as u8
        })
        .collect();
    for chunk in noise.chunks(97) {
        let _ = d.feed(chunk, 3);
    }
    // An RTCM- or UBX-looking header in the noise may hold bytes back for one frame's length.
    let mut s = None;
    for _ in 0..3 {
        s = s.or(d.feed(&good, 4));
    }
    assert_eq!(s.unwrap().satellites, 14);
    assert!(d.stats().rejected >= 1);
}

#[test]
fn nmea_rmc_and_gga_give_a_solution_with_ground_velocity() {
    let mut d = GpsDecoder::new();
    let gsa = nmea("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1");
    assert_eq!(d.feed(nmea(RMC).as_bytes(), 10), None);
    assert_eq!(d.feed(gsa.as_bytes(), 11), None);
    let s = d.feed(nmea(GGA).as_bytes(), 12).unwrap();
    assert_eq!(s.protocol, GpsProtocol::Nmea);
    assert_eq!(s.fix, GpsFix::Fix3D);
    // 48° 07.038' N, 11° 31.000' E.
    assert_eq!(s.lat_e7, 481_173_000);
    assert_eq!(s.lon_e7, 115_166_667);
    assert_eq!(s.alt_msl_mm, 545_400);
    assert_eq!(s.satellites, 8);
    assert!((s.dop.unwrap() - 0.9).abs() < 1e-6);
    assert_eq!(s.h_acc_m, None, "NMEA carries no accuracy");
    // 19.438 kn due east.
    assert!(s.vel_valid && !s.vel_down_valid);
    assert!(s.vel_ned_m_s.x.abs() < 1e-9, "{:?}", s.vel_ned_m_s);
    assert!((s.vel_ned_m_s.y - 19.438 * 1852.0 / 3600.0).abs() < 1e-4);
    // 1994-03-23T12:35:19Z.
    assert_eq!(s.utc_us, Some(764_426_119_000_000));
    assert_eq!(d.stats().nmea_fix, 1);
    assert_eq!(d.stats().nmea_other, 2);
}

#[test]
fn nmea_without_a_fix_and_with_a_bad_checksum() {
    let mut d = GpsDecoder::new();
    let no_fix = nmea("GPGGA,123520.00,,,,,0,00,99.99,,,,,,");
    let s = d.feed(no_fix.as_bytes(), 1).unwrap();
    assert_eq!(s.fix, GpsFix::NoFix);
    assert_eq!(s.satellites, 0);
    let mut bad = nmea(GGA);
    bad.replace_range(7..8, "3");
    assert_eq!(d.feed(bad.as_bytes(), 2), None);
    assert_eq!(d.stats().rejected, 1);
    // Sentences we do not decode are no error.
    let gsv = nmea("GPGSV,1,1,01,04,40,083,46");
    assert_eq!(d.feed(gsv.as_bytes(), 3), None);
    assert_eq!(d.stats().rejected, 1);
    // GNS: the multi-constellation GGA.
    let gns = nmea("GNGNS,123521.00,4807.0380,N,01131.0000,E,DA,12,0.8,545.4,46.9,,,V");
    let s = d.feed(gns.as_bytes(), 4).unwrap();
    assert_eq!(s.fix, GpsFix::Dgps);
    assert_eq!(s.satellites, 12);
}

#[test]
fn nmea_is_the_fallback_only_while_no_nav_pvt_arrives() {
    let mut d = GpsDecoder::new();
    d.feed(&nav_pvt(&good_pvt()), 1_000_000).unwrap();
    let mut both = nmea(GGA).into_bytes();
    assert_eq!(d.feed(&both, 1_500_000), None, "UBX is preferred");
    assert_eq!(d.stats().nmea_shadowed, 1);
    // Mixed in one read, the NAV-PVT wins.
    both.extend(nav_pvt(&good_pvt()));
    assert_eq!(d.feed(&both, 1_600_000).unwrap().protocol, GpsProtocol::Ubx);
    // Two seconds without NAV-PVT: NMEA is used.
    let s = d.feed(nmea(GGA).as_bytes(), 3_600_001).unwrap();
    assert_eq!(s.protocol, GpsProtocol::Nmea);
}

/// A serial port that records what the driver does.
#[derive(Default)]
struct MockPort {
    baud: u32,
    sent: Vec<(u32, Vec<u8>)>,
    bauds: Vec<u32>,
    rx: Vec<Vec<u8>>,
}

impl GpsPort for MockPort {
    fn set_baud(&mut self, baud: u32) -> Result<(), HalError> {
        self.baud = baud;
        self.bauds.push(baud);
        Ok(())
    }
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), HalError> {
        self.sent.push((self.baud, bytes.to_vec()));
        Ok(())
    }
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, HalError> {
        if self.rx.is_empty() {
            return Ok(0);
        }
        let chunk = self.rx.remove(0);
        buf[..chunk.len()].copy_from_slice(&chunk);
        Ok(chunk.len())
    }
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

/// A frame's payload.
fn payload(m: &[u8]) -> &[u8] {
    &m[6..m.len() - 2]
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}

#[test]
fn configuration_moves_the_receiver_to_the_baud_and_turns_nav_pvt_on() {
    let cfg = GpsConfig {
        baud: 115_200,
        rate_hz: 10.0,
    };
    let rx = MockPort {
        rx: vec![nav_pvt(&good_pvt())],
        ..MockPort::default()
    };
    let mut r = GpsReceiver::start(rx, cfg, &mut NoopDelay).unwrap();
    assert_eq!(r.poll(5).unwrap().satellites, 14);
    assert_eq!(r.poll(6), None);
    let port = r.release();
    assert_eq!(port.bauds, vec![9600, 38400, 115_200]);
    assert_eq!(
        port.baud, 115_200,
        "the port ends at the receiver's new rate"
    );
    // Every message is a whole UBX frame with a good checksum.
    for (_, m) in &port.sent {
        assert_eq!(&m[..2], &[0xB5, 0x62]);
        let len = usize::from(u16_at(m, 4));
        assert_eq!(m.len(), 8 + len);
        assert_eq!(
            ubx(m[2], m[3], &m[6..6 + len]),
            *m,
            "checksum of {:02x?}",
            &m[2..4]
        );
    }
    let at = |baud: u32| -> Vec<&Vec<u8>> {
        port.sent
            .iter()
            .filter(|(b, _)| *b == baud)
            .map(|(_, m)| m)
            .collect()
    };
    for probe in [9600, 38400] {
        let m = at(probe);
        assert_eq!(m.len(), 2, "CFG-PRT and CFG-VALSET at {probe}");
        // UBX-CFG-PRT: port 1 (UART1), 8N1 (mode 0x08C0), 115200, UBX+NMEA in and out.
        let prt = payload(m[0]);
        assert_eq!((m[0][2], m[0][3], prt.len()), (0x06, 0x00, 20));
        assert_eq!(prt[0], 1);
        assert_eq!(u32_at(prt, 4), 0x08C0);
        assert_eq!(u32_at(prt, 8), 115_200);
        assert_eq!((u16_at(prt, 12), u16_at(prt, 14)), (0x0003, 0x0003));
        // UBX-CFG-VALSET, RAM layer, first key CFG-UART1-BAUDRATE (0x40520001) = 115200.
        let vs = payload(m[1]);
        assert_eq!((m[1][2], m[1][3]), (0x06, 0x8A));
        assert_eq!((vs[0], vs[1]), (0, 0x01));
        assert_eq!(u32_at(vs, 4), 0x4052_0001);
        assert_eq!(u32_at(vs, 8), 115_200);
    }
    let m = at(115_200);
    assert_eq!(
        m.len(),
        5,
        "baud messages again, then CFG-RATE, CFG-MSG, CFG-VALSET"
    );
    // UBX-CFG-RATE: 100 ms, one solution per measurement, GPS time.
    assert_eq!((m[2][2], m[2][3]), (0x06, 0x08));
    assert_eq!(&m[2][6..12], &[100, 0, 1, 0, 1, 0]);
    // UBX-CFG-MSG (current port): NAV-PVT (0x01 0x07) every solution.
    assert_eq!((m[3][2], m[3][3]), (0x06, 0x01));
    assert_eq!(&m[3][6..9], &[0x01, 0x07, 1]);
    // CFG-VALSET: CFG-RATE-MEAS (0x30210001) = 100, CFG-MSGOUT-UBX_NAV_PVT_UART1 (0x20910007) = 1.
    let vs = payload(m[4]);
    assert_eq!(u32_at(vs, 4), 0x3021_0001);
    assert_eq!(u16_at(vs, 8), 100);
    assert_eq!(u32_at(vs, 10), 0x2091_0007);
    assert_eq!(vs[14], 1);
}

#[test]
fn a_receiver_already_at_a_probe_baud_is_not_probed_twice_and_bad_rates_are_refused() {
    let r = GpsReceiver::start(
        MockPort::default(),
        GpsConfig {
            baud: 38400,
            rate_hz: 5.0,
        },
        &mut NoopDelay,
    )
    .unwrap();
    assert_eq!(r.release().bauds, vec![9600, 38400]);
    let err = GpsReceiver::start(
        MockPort::default(),
        GpsConfig {
            baud: 115_200,
            rate_hz: 50.0,
        },
        &mut NoopDelay,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("use 1 to 20 Hz"), "{err}");
}

#[test]
fn the_mailbox_hands_each_solution_to_the_loop_once() {
    let mut d = GpsDecoder::new();
    let s = d.feed(&nav_pvt(&good_pvt()), 9).unwrap();
    let mut reader: Mailbox<GpsSample> = Mailbox::new();
    reader.clone().put(s);
    assert_eq!(GpsSource::sample(&mut reader, 10), Some(s));
    assert_eq!(GpsSource::sample(&mut reader, 11), None);
    assert_eq!(NoGps.sample(0), None);
}
