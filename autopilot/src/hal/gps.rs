//! A GPS receiver on a serial port: u-blox UBX NAV-PVT (through the `ublox` crate), with
//! NMEA (GGA or GNS, with RMC/VTG velocity and GSA fix mode, through the `nmea` crate) as
//! the fallback when no NAV-PVT arrives: a non-u-blox receiver, or a u-blox one that
//! ignored its configuration.
//!
//! [`GpsDecoder`] is pure: bytes and the time they arrived in, [`GpsSample`]s out.
//! Garbage, partial frames and bad checksums are dropped and counted in [`GpsStats`],
//! never a panic. [`GpsReceiver`] adds the port: it configures the receiver
//! ([`baud_messages`], [`rate_messages`]) and polls it; the Pi glue runs it on its own
//! thread, as reads block.

use super::mailbox::Mailbox;
use super::HalError;
use chrono::{NaiveDate, NaiveTime};
use embedded_hal::delay::DelayNs;
use nalgebra::Vector3;

/// MAVLink GPS_FIX_TYPE's values from "no fix" up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum GpsFix {
    NoFix,
    Fix2D,
    Fix3D,
    Dgps,
    RtkFloat,
    RtkFixed,
}

impl GpsFix {
    /// GPS_RAW_INT.fix_type (GPS_FIX_TYPE): 1 no fix .. 6 RTK fixed.
    pub fn mavlink(self) -> u8 {
        match self {
            GpsFix::NoFix => 1,
            GpsFix::Fix2D => 2,
            GpsFix::Fix3D => 3,
            GpsFix::Dgps => 4,
            GpsFix::RtkFloat => 5,
            GpsFix::RtkFixed => 6,
        }
    }

    /// A 3D fix or better.
    pub fn is_3d(self) -> bool {
        self >= GpsFix::Fix3D
    }
}

/// Which protocol a sample came in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GpsProtocol {
    Ubx,
    Nmea,
}

/// One navigation solution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsSample {
    /// When its last byte arrived, monotonic µs.
    pub timestamp_us: u64,
    pub fix: GpsFix,
    /// Latitude and longitude, 1e-7 degrees.
    pub lat_e7: i32,
    pub lon_e7: i32,
    /// Altitude above mean sea level, mm.
    pub alt_msl_mm: i32,
    /// Velocity, NED, m/s. NMEA has no vertical speed: `vel_down_valid` is then false and
    /// the down component 0.
    pub vel_ned_m_s: Vector3<f64>,
    /// North and east velocity are measured.
    pub vel_valid: bool,
    pub vel_down_valid: bool,
    /// Horizontal / vertical position accuracy, m, and speed accuracy, m/s (UBX hAcc,
    /// vAcc, sAcc). NMEA's GGA/RMC carry none: `None` there, see `hdop`.
    pub h_acc_m: Option<f64>,
    pub v_acc_m: Option<f64>,
    pub s_acc_m_s: Option<f64>,
    /// Horizontal dilution of precision (NMEA) or position DOP (UBX), when sent.
    pub dop: Option<f64>,
    /// Satellites used in the solution.
    pub satellites: u8,
    /// GPS time of week, ms (UBX iTOW).
    pub time_of_week_ms: Option<u32>,
    /// UTC, µs since the Unix epoch, when the receiver says date and time are valid.
    pub utc_us: Option<i64>,
    pub protocol: GpsProtocol,
}

impl GpsSample {
    pub fn lat_deg(&self) -> f64 {
        f64::from(self.lat_e7) * 1e-7
    }

    pub fn lon_deg(&self) -> f64 {
        f64::from(self.lon_e7) * 1e-7
    }

    pub fn alt_msl_m(&self) -> f64 {
        f64::from(self.alt_msl_mm) * 1e-3
    }
}

/// A GPS: `Some` when a new solution arrived.
pub trait GpsSource {
    fn sample(&mut self, now_us: u64) -> Option<GpsSample>;
}

impl<S: GpsSource + ?Sized> GpsSource for Box<S> {
    fn sample(&mut self, now_us: u64) -> Option<GpsSample> {
        (**self).sample(now_us)
    }
}

/// No GPS.
pub struct NoGps;

impl GpsSource for NoGps {
    fn sample(&mut self, _now_us: u64) -> Option<GpsSample> {
        None
    }
}

/// The GPS poller's output as the control thread reads it: each solution once.
impl GpsSource for Mailbox<GpsSample> {
    fn sample(&mut self, _now_us: u64) -> Option<GpsSample> {
        self.take()
    }
}

/// What the decoder has seen since start-up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpsStats {
    /// NAV-PVT frames decoded.
    pub ubx_pvt: u32,
    /// Other well-formed UBX frames (ACK/NAK, messages we do not use).
    pub ubx_other: u32,
    /// UBX-ACK-NAK: the receiver refused a configuration message.
    pub ubx_nak: u32,
    /// NMEA sentences that gave a solution (GGA, GNS).
    pub nmea_fix: u32,
    /// Other valid NMEA sentences (RMC, VTG, GSA, ones we do not use).
    pub nmea_other: u32,
    /// NMEA ignored because NAV-PVT is arriving.
    pub nmea_shadowed: u32,
    /// Frames or sentences refused: bad checksum, malformed, too long.
    pub rejected: u32,
}

/// NMEA is used only when no NAV-PVT arrived for this long, µs.
pub const UBX_PREFERRED_US: u64 = 2_000_000;

const KNOTS_TO_M_S: f64 = 1852.0 / 3600.0;

/// What the NMEA sentences before a GGA/GNS said about the same epoch.
#[derive(Clone, Copy, Debug, Default)]
struct NmeaEpoch {
    /// RMC: its time of fix, date, and (speed m/s, course deg) when its status is valid.
    rmc_time: Option<NaiveTime>,
    rmc_date: Option<NaiveDate>,
    rmc_velocity: Option<(f64, f64)>,
    /// VTG since the last solution: (speed m/s, course deg).
    vtg_velocity: Option<(f64, f64)>,
    /// GSA's fix mode, the latest.
    gsa_3d: Option<bool>,
}

/// Bytes in, solutions out.
pub struct GpsDecoder {
    ubx: ublox::Parser<Vec<u8>, ublox::proto23::Proto23>,
    epoch: NmeaEpoch,
    last_ubx_us: Option<u64>,
    stats: GpsStats,
}

impl Default for GpsDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl GpsDecoder {
    pub fn new() -> Self {
        GpsDecoder {
            ubx: ublox::ParserBuilder::new()
                .with_protocol::<ublox::proto23::Proto23>()
                .with_vec_buffer(),
            epoch: NmeaEpoch::default(),
            last_ubx_us: None,
            stats: GpsStats::default(),
        }
    }

    pub fn stats(&self) -> GpsStats {
        self.stats
    }

    /// Feeds bytes that arrived at `now_us` and returns the newest solution they completed.
    pub fn feed(&mut self, bytes: &[u8], now_us: u64) -> Option<GpsSample> {
        let mut newest = None;
        let mut it = self.ubx.consume_ubx_rtcm_nmea(bytes);
        while let Some(packet) = it.next() {
            match packet {
                Ok(ublox::AnyPacketRef::Ubx(ublox::UbxPacket::Proto23(p))) => {
                    use ublox::proto23::PacketRef;
                    match p {
                        PacketRef::NavPvt(pvt) => {
                            self.stats.ubx_pvt += 1;
                            self.last_ubx_us = Some(now_us);
                            newest = Some(from_nav_pvt(&pvt, now_us));
                        }
                        PacketRef::AckNak(_) => {
                            self.stats.ubx_nak += 1;
                            self.stats.ubx_other += 1;
                        }
                        _ => self.stats.ubx_other += 1,
                    }
                }
                Ok(ublox::AnyPacketRef::Nmea(n)) => {
                    let ubx_recent = self
                        .last_ubx_us
                        .is_some_and(|t| now_us.saturating_sub(t) < UBX_PREFERRED_US);
                    match nmea_sentence(&mut self.epoch, n.data, now_us) {
                        Err(()) => self.stats.rejected += 1,
                        Ok(None) => self.stats.nmea_other += 1,
                        Ok(Some(_)) if ubx_recent => self.stats.nmea_shadowed += 1,
                        Ok(Some(s)) => {
                            self.stats.nmea_fix += 1;
                            newest = Some(s);
                        }
                    }
                }
                // RTCM corrections are not ours to use.
                Ok(_) => {}
                Err(_) => self.stats.rejected += 1,
            }
        }
        newest
    }
}

fn from_nav_pvt(p: &ublox::packets::nav_pvt::proto23::NavPvtRef<'_>, now_us: u64) -> GpsSample {
    use ublox::packets::nav_pvt::common::{NavPvtFlags, NavPvtValidFlags};
    use ublox::GnssFixType;
    let flags = p.flags();
    let fix_ok = flags.contains(NavPvtFlags::GPS_FIX_OK);
    // PX4's ubx driver: gnssFixOK gates the fix; diffSoln and carrSoln raise it.
    let fix = if !fix_ok {
        GpsFix::NoFix
    } else if flags.contains(NavPvtFlags::CARR_SOLN_FIXED) {
        GpsFix::RtkFixed
    } else if flags.contains(NavPvtFlags::CARR_SOLN_FLOAT) {
        GpsFix::RtkFloat
    } else {
        match p.fix_type() {
            GnssFixType::Fix3D | GnssFixType::GPSPlusDeadReckoning => {
                if flags.contains(NavPvtFlags::DIFF_SOLN) {
                    GpsFix::Dgps
                } else {
                    GpsFix::Fix3D
                }
            }
            GnssFixType::Fix2D => GpsFix::Fix2D,
            _ => GpsFix::NoFix,
        }
    };
    let valid = p.valid();
    let utc_us = if valid.contains(NavPvtValidFlags::VALID_DATE | NavPvtValidFlags::VALID_TIME)
        && valid.contains(NavPvtValidFlags::FULLY_RESOLVED)
    {
        NaiveDate::from_ymd_opt(
            i32::from(p.year()),
            u32::from(p.month()),
            u32::from(p.day()),
        )
        .and_then(|d| d.and_hms_opt(u32::from(p.hour()), u32::from(p.min()), u32::from(p.sec())))
        .map(|t| t.and_utc().timestamp_micros() + i64::from(p.nanosec()) / 1000)
    } else {
        None
    };
    GpsSample {
        timestamp_us: now_us,
        fix,
        lat_e7: (p.latitude() * 1e7).round() as i32,
        lon_e7: (p.longitude() * 1e7).round() as i32,
        alt_msl_mm: (p.height_msl() * 1e3).round() as i32,
        vel_ned_m_s: Vector3::new(p.vel_north(), p.vel_east(), p.vel_down()),
        vel_valid: fix_ok,
        vel_down_valid: fix_ok,
        h_acc_m: Some(p.horizontal_accuracy()),
        v_acc_m: Some(p.vertical_accuracy()),
        s_acc_m_s: Some(p.speed_accuracy()),
        dop: Some(p.pdop()),
        satellites: p.num_satellites(),
        time_of_week_ms: Some(p.itow()),
        utc_us,
        protocol: GpsProtocol::Ubx,
    }
}

/// One NMEA sentence: `Err` if refused, `Ok(Some)` if it completed a solution.
fn nmea_sentence(epoch: &mut NmeaEpoch, data: &[u8], now_us: u64) -> Result<Option<GpsSample>, ()> {
    use nmea::sentences::FixType;
    use nmea::ParseResult;
    let text = core::str::from_utf8(data).map_err(|_| ())?.trim_end();
    let parsed = match nmea::parse_str(text) {
        Ok(p) => p,
        // Well-formed sentences of kinds we do not decode (GSV, TXT...) are no error.
        Err(nmea::Error::DisabledSentence | nmea::Error::Unsupported(_)) => return Ok(None),
        Err(_) => return Err(()),
    };
    let velocity = |speed_knots: Option<f32>, course_deg: Option<f32>| {
        speed_knots.map(|s| {
            (
                f64::from(s) * KNOTS_TO_M_S,
                f64::from(course_deg.unwrap_or(0.0)),
            )
        })
    };
    // (time, fix, lat, lon, sats, hdop, alt)
    let (time, fix, lat, lon, sats, hdop, alt) = match parsed {
        ParseResult::RMC(r) => {
            epoch.rmc_time = r.fix_time;
            epoch.rmc_date = r.fix_date;
            epoch.rmc_velocity = if r.status_of_fix == nmea::sentences::rmc::RmcStatusOfFix::Invalid
            {
                None
            } else {
                velocity(r.speed_over_ground, r.true_course)
            };
            return Ok(None);
        }
        ParseResult::VTG(v) => {
            epoch.vtg_velocity = velocity(v.speed_over_ground, v.true_course);
            return Ok(None);
        }
        ParseResult::GSA(g) => {
            epoch.gsa_3d = match g.mode2 {
                nmea::sentences::gsa::GsaMode2::Fix3D => Some(true),
                _ => Some(false),
            };
            return Ok(None);
        }
        ParseResult::GGA(g) => {
            let fix = nmea_fix(g.fix_type, g.altitude.is_some(), epoch.gsa_3d);
            (
                g.fix_time,
                fix,
                g.latitude,
                g.longitude,
                g.fix_satellites.unwrap_or(0),
                g.hdop,
                g.altitude,
            )
        }
        ParseResult::GNS(g) => {
            // GNS gives one mode letter per constellation; the crate takes the best.
            let fix = nmea_fix(
                Some(FixType::from(g.faa_modes)),
                g.alt.is_some(),
                epoch.gsa_3d,
            );
            (
                g.fix_time,
                fix,
                g.lat,
                g.lon,
                u32::from(g.nsattelites),
                g.hdop,
                g.alt,
            )
        }
        _ => return Ok(None),
    };
    // RMC of the same epoch, else a VTG since the last solution.
    let same_epoch = time.is_some() && epoch.rmc_time == time;
    let vel = if same_epoch { epoch.rmc_velocity } else { None }.or(epoch.vtg_velocity.take());
    let utc_us = match (same_epoch.then_some(epoch.rmc_date).flatten(), time) {
        (Some(d), Some(t)) => Some(d.and_time(t).and_utc().timestamp_micros()),
        _ => None,
    };
    let (Some(lat), Some(lon)) = (lat, lon) else {
        // No position yet: still a solution, saying there is no fix.
        return Ok(Some(no_fix_nmea(now_us, sats, hdop)));
    };
    let (vel_ned, vel_valid) = match vel {
        Some((speed, course_deg)) if fix != GpsFix::NoFix => {
            let c = course_deg.to_radians();
            (Vector3::new(speed * c.cos(), speed * c.sin(), 0.0), true)
        }
        _ => (Vector3::zeros(), false),
    };
    Ok(Some(GpsSample {
        fix,
        lat_e7: (lat * 1e7).round() as i32,
        lon_e7: (lon * 1e7).round() as i32,
        alt_msl_mm: alt.map_or(0, |a| (f64::from(a) * 1e3).round() as i32),
        vel_ned_m_s: vel_ned,
        vel_valid,
        utc_us,
        // What NMEA does not carry is as in a solution without a fix.
        ..no_fix_nmea(now_us, sats, hdop)
    }))
}

/// GGA/GNS fix quality as a fix; GGA does not tell 2D from 3D, GSA (or a missing
/// altitude) does.
fn nmea_fix(fix: Option<nmea::sentences::FixType>, has_alt: bool, gsa_3d: Option<bool>) -> GpsFix {
    use nmea::sentences::FixType;
    match fix {
        Some(FixType::Gps | FixType::Pps) => {
            if gsa_3d == Some(false) || !has_alt {
                GpsFix::Fix2D
            } else {
                GpsFix::Fix3D
            }
        }
        Some(FixType::DGps) => GpsFix::Dgps,
        Some(FixType::Rtk) => GpsFix::RtkFixed,
        Some(FixType::FloatRtk) => GpsFix::RtkFloat,
        _ => GpsFix::NoFix,
    }
}

fn no_fix_nmea(now_us: u64, sats: u32, hdop: Option<f32>) -> GpsSample {
    GpsSample {
        timestamp_us: now_us,
        fix: GpsFix::NoFix,
        lat_e7: 0,
        lon_e7: 0,
        alt_msl_mm: 0,
        vel_ned_m_s: Vector3::zeros(),
        vel_valid: false,
        vel_down_valid: false,
        h_acc_m: None,
        v_acc_m: None,
        s_acc_m_s: None,
        dop: hdop.map(f64::from),
        satellites: sats.min(255) as u8,
        time_of_week_ms: None,
        utc_us: None,
        protocol: GpsProtocol::Nmea,
    }
}

/// The receiver's serial port.
pub trait GpsPort {
    /// Changes the port's own baud rate.
    fn set_baud(&mut self, baud: u32) -> Result<(), HalError>;
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), HalError>;
    /// Reads what has arrived, waiting at most the port's timeout; 0 is nothing.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, HalError>;
}

/// How the receiver is set up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsConfig {
    /// The baud rate the receiver is switched to and the port then runs at.
    pub baud: u32,
    /// Navigation solutions per second (u-blox M8: up to 10 with one constellation).
    pub rate_hz: f64,
}

impl Default for GpsConfig {
    fn default() -> Self {
        GpsConfig {
            baud: 115_200,
            rate_hz: 5.0,
        }
    }
}

/// Baud rates a u-blox receiver may be at before configuration: 9600 (M8 and older
/// factory default) and 38400 (M9/M10 default).
pub const PROBE_BAUDS: [u32; 2] = [9600, 38400];

/// Messages that move UART1 to `baud` with UBX and NMEA in and out: legacy UBX-CFG-PRT
/// (M8 and older) and UBX-CFG-VALSET in RAM (M9/M10, which refuse CFG-PRT). A receiver
/// NAKs the one it does not know.
pub fn baud_messages(baud: u32) -> Vec<Vec<u8>> {
    use ublox::cfg_val::CfgVal;
    use ublox::packets::cfg_prt::{
        CfgPrtUartBuilder, DataBits, InProtoMask, OutProtoMask, Parity, StopBits, UartMode,
        UartPortId,
    };
    let prt = CfgPrtUartBuilder {
        portid: UartPortId::Uart1,
        reserved0: 0,
        tx_ready: 0,
        mode: UartMode::new(DataBits::Eight, Parity::None, StopBits::One),
        baud_rate: baud,
        in_proto_mask: InProtoMask::UBLOX | InProtoMask::NMEA,
        out_proto_mask: OutProtoMask::UBLOX | OutProtoMask::NMEA,
        flags: 0,
        reserved5: 0,
    }
    .into_packet_bytes();
    let valset = ram_valset(&[
        CfgVal::Uart1Baudrate(baud),
        CfgVal::Uart1InProtUbx(true),
        CfgVal::Uart1OutProtUbx(true),
        CfgVal::Uart1OutProtNmea(true),
    ]);
    vec![prt.to_vec(), valset]
}

/// UBX-CFG-VALSET of `cfg_data` in RAM (the receiver's running configuration).
fn ram_valset(cfg_data: &[ublox::cfg_val::CfgVal]) -> Vec<u8> {
    use ublox::packets::cfg_val::{CfgLayerSet, CfgValSetBuilder};
    let mut valset = Vec::new();
    CfgValSetBuilder {
        version: 0,
        layers: CfgLayerSet::RAM,
        reserved1: 0,
        cfg_data,
    }
    .extend_to(&mut valset);
    valset
}

/// Messages that set the solution rate and turn NAV-PVT on, once per solution, on the
/// port they arrive on: UBX-CFG-RATE + UBX-CFG-MSG (legacy) and UBX-CFG-VALSET.
pub fn rate_messages(rate_hz: f64) -> Vec<Vec<u8>> {
    use ublox::cfg_val::CfgVal;
    use ublox::packets::cfg_msg::CfgMsgSinglePortBuilder;
    use ublox::packets::cfg_rate::{AlignmentToReferenceTime, CfgRateBuilder};
    let period_ms = (1000.0 / rate_hz).round().clamp(25.0, 1000.0) as u16;
    let rate = CfgRateBuilder {
        measure_rate_ms: period_ms,
        nav_rate: 1,
        time_ref: AlignmentToReferenceTime::Gps,
    }
    .into_packet_bytes();
    let msg = CfgMsgSinglePortBuilder::set_rate_for::<ublox::packets::nav_pvt::proto23::NavPvt>(1)
        .into_packet_bytes();
    let valset = ram_valset(&[CfgVal::RateMeas(period_ms), CfgVal::MsgOutUbxNavPvtUart1(1)]);
    vec![rate.to_vec(), msg.to_vec(), valset]
}

/// A receiver on a port: configured once, then polled.
pub struct GpsReceiver<P> {
    port: P,
    decoder: GpsDecoder,
    buf: [u8; 512],
    errors: u32,
}

impl<P: GpsPort> GpsReceiver<P> {
    /// Configures the receiver: at each probe baud (and then at the target) the baud
    /// messages, so it ends at `cfg.baud` whatever it started at; then the rate messages.
    /// A receiver that speaks only NMEA ignores all of it and is decoded as NMEA, which
    /// then needs `cfg.baud` to be its own rate.
    pub fn start(mut port: P, cfg: GpsConfig, delay: &mut impl DelayNs) -> Result<Self, HalError> {
        if !(cfg.rate_hz.is_finite() && (1.0..=20.0).contains(&cfg.rate_hz)) {
            return Err(HalError::Config(format!(
                "GPS rate of {} Hz: use 1 to 20 Hz",
                cfg.rate_hz
            )));
        }
        for probe in PROBE_BAUDS.into_iter().filter(|b| *b != cfg.baud) {
            port.set_baud(probe)?;
            for m in baud_messages(cfg.baud) {
                port.write_all(&m)?;
            }
            // The receiver finishes sending what it had and switches (u-blox: ~100 ms).
            delay.delay_ms(100);
        }
        port.set_baud(cfg.baud)?;
        for m in baud_messages(cfg.baud)
            .into_iter()
            .chain(rate_messages(cfg.rate_hz))
        {
            port.write_all(&m)?;
        }
        Ok(GpsReceiver {
            port,
            decoder: GpsDecoder::new(),
            buf: [0; 512],
            errors: 0,
        })
    }

    /// One read (waiting at most the port's timeout) and the newest solution it completed.
    pub fn poll(&mut self, now_us: u64) -> Option<GpsSample> {
        match self.port.read(&mut self.buf) {
            Ok(0) => None,
            Ok(n) => self.decoder.feed(&self.buf[..n], now_us),
            Err(_) => {
                self.errors += 1;
                None
            }
        }
    }

    pub fn stats(&self) -> GpsStats {
        self.decoder.stats()
    }

    /// Failed port reads.
    pub fn errors(&self) -> u32 {
        self.errors
    }

    pub fn release(self) -> P {
        self.port
    }
}

#[cfg(test)]
mod tests;
