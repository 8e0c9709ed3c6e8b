//! GPS solutions in the local NED frame, so a GPS on the Pi feeds today's Navigator as a
//! [`PositionSource`]: home (the frame's geodetic origin) is the mean of the first solutions
//! that pass the quality gate, and every later good solution becomes a [`PositionFix`]
//! relative to it. Pure: samples in, fixes out.

use super::gps::{GpsSample, GpsSource};
use super::PositionSource;
use crate::types::PositionFix;
use link_protocol::GeoOrigin;

/// The quality a solution needs to be used, after PX4's EKF2_REQ_* checks (their
/// defaults here). A bound on an accuracy the receiver does not send (NMEA) is skipped;
/// the DOP bound then still applies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsGate {
    /// EKF2_REQ_NSATS.
    pub min_satellites: u8,
    /// EKF2_REQ_EPH, m.
    pub max_h_acc_m: f64,
    /// EKF2_REQ_EPV, m.
    pub max_v_acc_m: f64,
    /// EKF2_REQ_SACC, m/s.
    pub max_s_acc_m_s: f64,
    /// EKF2_REQ_PDOP (HDOP for NMEA).
    pub max_dop: f64,
}

impl Default for GpsGate {
    fn default() -> Self {
        GpsGate {
            min_satellites: 6,
            max_h_acc_m: 3.0,
            max_v_acc_m: 5.0,
            max_s_acc_m_s: 0.5,
            max_dop: 2.5,
        }
    }
}

/// Why a solution was not used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GpsReject {
    /// Less than a 3D fix.
    NoFix,
    Satellites(u8),
    HorizontalAccuracy(f64),
    VerticalAccuracy(f64),
    SpeedAccuracy(f64),
    Dop(f64),
    /// No horizontal velocity (an NMEA receiver sending GGA without RMC or VTG).
    NoVelocity,
}

impl std::fmt::Display for GpsReject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GpsReject::NoFix => write!(f, "no 3D fix"),
            GpsReject::Satellites(n) => write!(f, "{n} satellites"),
            GpsReject::HorizontalAccuracy(m) => write!(f, "horizontal accuracy {m:.1} m"),
            GpsReject::VerticalAccuracy(m) => write!(f, "vertical accuracy {m:.1} m"),
            GpsReject::SpeedAccuracy(v) => write!(f, "speed accuracy {v:.2} m/s"),
            GpsReject::Dop(d) => write!(f, "DOP {d:.1}"),
            GpsReject::NoVelocity => write!(f, "no velocity"),
        }
    }
}

impl GpsGate {
    /// `Ok` if the solution is good enough to use, else the first reason it is not.
    pub fn check(&self, s: &GpsSample) -> Result<(), GpsReject> {
        if !s.fix.is_3d() {
            return Err(GpsReject::NoFix);
        }
        if s.satellites < self.min_satellites {
            return Err(GpsReject::Satellites(s.satellites));
        }
        if let Some(h) = s.h_acc_m.filter(|h| *h > self.max_h_acc_m) {
            return Err(GpsReject::HorizontalAccuracy(h));
        }
        if let Some(v) = s.v_acc_m.filter(|v| *v > self.max_v_acc_m) {
            return Err(GpsReject::VerticalAccuracy(v));
        }
        if let Some(a) = s.s_acc_m_s.filter(|a| *a > self.max_s_acc_m_s) {
            return Err(GpsReject::SpeedAccuracy(a));
        }
        if let Some(d) = s.dop.filter(|d| *d > self.max_dop) {
            return Err(GpsReject::Dop(d));
        }
        if !s.vel_valid {
            return Err(GpsReject::NoVelocity);
        }
        Ok(())
    }
}

/// Good solutions averaged into home: one solution's noise (2 cm in SITL, more on a real
/// receiver) would otherwise offset every local target for the whole flight, and PX4 too
/// waits for 10 s of passing checks before it sets its origin.
pub const HOME_SURVEY_FIXES: u32 = 20;

/// Home as the mean of the first [`HOME_SURVEY_FIXES`] good solutions. Pure.
#[derive(Clone, Debug, Default)]
pub struct HomeSurvey {
    sum: [f64; 3],
    n: u32,
    home: Option<GeoOrigin>,
}

impl HomeSurvey {
    /// Takes one good solution (degrees, m above sea level); home once surveyed.
    pub fn add(&mut self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> Option<GeoOrigin> {
        if self.home.is_none() {
            self.sum[0] += lat_deg;
            self.sum[1] += lon_deg;
            self.sum[2] += alt_m;
            self.n += 1;
            if self.n >= HOME_SURVEY_FIXES {
                let k = 1.0 / self.n as f64;
                self.home = Some(GeoOrigin {
                    lat_deg: self.sum[0] * k,
                    lon_deg: self.sum[1] * k,
                    alt_m: self.sum[2] * k,
                });
            }
        }
        self.home
    }

    pub fn home(&self) -> Option<GeoOrigin> {
        self.home
    }

    /// Good solutions have arrived but home is not set yet.
    pub fn surveying(&self) -> bool {
        self.n > 0 && self.home.is_none()
    }
}

/// Home and the conversion into the local frame.
#[derive(Clone, Debug)]
pub struct GpsLocalFrame {
    gate: GpsGate,
    home: HomeSurvey,
    rejected: u32,
    last_reject: Option<GpsReject>,
}

impl GpsLocalFrame {
    pub fn new(gate: GpsGate) -> Self {
        GpsLocalFrame {
            gate,
            home: HomeSurvey::default(),
            rejected: 0,
            last_reject: None,
        }
    }

    /// Home, once a good solution has arrived.
    pub fn home(&self) -> Option<GeoOrigin> {
        self.home.home()
    }

    /// Solutions refused by the gate so far, and the latest reason.
    pub fn rejected(&self) -> (u32, Option<GpsReject>) {
        (self.rejected, self.last_reject)
    }

    /// The solution in the local frame (home at the origin, down positive, metres), or
    /// `None` if it fails the gate or home is still being surveyed ([`HomeSurvey`]).
    /// NMEA's missing vertical speed is 0.
    pub fn to_local(&mut self, s: &GpsSample) -> Option<PositionFix> {
        if let Err(r) = self.gate.check(s) {
            self.rejected += 1;
            self.last_reject = Some(r);
            return None;
        }
        let home = self.home.add(s.lat_deg(), s.lon_deg(), s.alt_msl_m())?;
        let pos_ned_m = home.to_ned(s.lat_deg(), s.lon_deg(), s.alt_msl_m() - home.alt_m);
        let mut vel_ned_m_s = s.vel_ned_m_s;
        if !s.vel_down_valid {
            vel_ned_m_s.z = 0.0;
        }
        Some(PositionFix {
            pos_ned_m,
            vel_ned_m_s,
            // The receiver's own figures, for the estimator's EKF2_REQ_* gate and GPS_RAW_INT.
            // NMEA gives no accuracy, only a DOP: times a 5 m range error it stands in.
            quality: Some(crate::estimator::sources::GpsQuality {
                fix_type: s.fix.mavlink(),
                satellites: s.satellites,
                eph_m: s
                    .h_acc_m
                    .or(s.dop.map(|d| d * 5.0))
                    .unwrap_or(f64::INFINITY),
                epv_m: s
                    .v_acc_m
                    .or(s.dop.map(|d| d * 5.0))
                    .unwrap_or(f64::INFINITY),
            }),
        })
    }
}

/// A GPS as the flight loop's [`PositionSource`] (the Pi's, until the horizontal estimator
/// takes GPS samples directly).
pub struct GpsPosition<G> {
    gps: G,
    frame: GpsLocalFrame,
}

impl<G: GpsSource> GpsPosition<G> {
    pub fn new(gps: G, gate: GpsGate) -> Self {
        GpsPosition {
            gps,
            frame: GpsLocalFrame::new(gate),
        }
    }

    pub fn frame(&self) -> &GpsLocalFrame {
        &self.frame
    }
}

impl<G: GpsSource> PositionSource for GpsPosition<G> {
    fn fix(&mut self, now_us: u64) -> Option<PositionFix> {
        let s = self.gps.sample(now_us)?;
        self.frame.to_local(&s)
    }

    fn origin(&self) -> Option<GeoOrigin> {
        self.frame.home()
    }

    fn surveying(&self) -> bool {
        self.frame.home.surveying()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::gps::{GpsFix, GpsProtocol};
    use nalgebra::Vector3;

    fn sample(lat_e7: i32, lon_e7: i32, alt_msl_mm: i32) -> GpsSample {
        GpsSample {
            timestamp_us: 0,
            fix: GpsFix::Fix3D,
            lat_e7,
            lon_e7,
            alt_msl_mm,
            vel_ned_m_s: Vector3::new(1.0, -2.0, 0.5),
            vel_valid: true,
            vel_down_valid: true,
            h_acc_m: Some(1.0),
            v_acc_m: Some(1.5),
            s_acc_m_s: Some(0.2),
            dop: Some(1.2),
            satellites: 12,
            time_of_week_ms: None,
            utc_us: None,
            protocol: GpsProtocol::Ubx,
        }
    }

    /// Metres per 1e-7 degree of latitude on the 6371 km sphere GeoOrigin uses.
    const M_PER_E7_LAT: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0 * 1e-7;

    #[test]
    fn home_is_the_mean_of_the_first_good_fixes_and_later_fixes_are_metres_from_it() {
        let mut f = GpsLocalFrame::new(GpsGate::default());
        // Not good enough to be home: 2D, then 4 satellites, then 5 m accuracy.
        let mut s = sample(473_977_418, 85_455_938, 488_000);
        s.fix = GpsFix::Fix2D;
        assert_eq!(f.to_local(&s), None);
        s.fix = GpsFix::Fix3D;
        s.satellites = 4;
        assert_eq!(f.to_local(&s), None);
        s.satellites = 12;
        s.h_acc_m = Some(5.0);
        assert_eq!(f.to_local(&s), None);
        assert_eq!(f.rejected(), (3, Some(GpsReject::HorizontalAccuracy(5.0))));
        assert_eq!(f.home(), None);

        // Good fixes scattered ±40 (1e-7 °, 4.4 cm) about home are averaged, none passed on
        // until home is set: a single one would have put home 4.4 cm off.
        for k in 0..HOME_SURVEY_FIXES {
            let d = if k % 2 == 0 { 40 } else { -40 };
            let p = f.to_local(&sample(473_977_418 + d, 85_455_938 - d, 488_000 + d));
            assert_eq!(p.is_some(), k + 1 == HOME_SURVEY_FIXES, "fix {k}");
        }
        let h = f.home().unwrap();
        assert!((h.lat_deg - 47.397_741_8).abs() < 1e-12, "{h:?}");
        assert!((h.lon_deg - 8.545_593_8).abs() < 1e-12, "{h:?}");
        assert!((h.alt_m - 488.0).abs() < 1e-12, "{h:?}");
        let p = f
            .to_local(&sample(473_977_418, 85_455_938, 488_000))
            .unwrap();
        assert!(p.pos_ned_m.norm() < 1e-6, "{}", p.pos_ned_m);
        assert_eq!(p.vel_ned_m_s, Vector3::new(1.0, -2.0, 0.5));

        // 0.01° north (≈ 1.11 km), 100 000 east (× cos 47.4°), 10 m up.
        let p = f
            .to_local(&sample(474_077_418, 85_555_938, 498_000))
            .unwrap();
        let north = 100_000.0 * M_PER_E7_LAT;
        let east = north * 47.397_741_8f64.to_radians().cos();
        assert!((p.pos_ned_m.x - north).abs() < 1e-6, "{}", p.pos_ned_m);
        assert!((p.pos_ned_m.y - east).abs() < 1e-6, "{}", p.pos_ned_m);
        assert!((p.pos_ned_m.z + 10.0).abs() < 1e-9, "{}", p.pos_ned_m);
        assert!((north - 1_111.949).abs() < 1e-3, "{north}");
        // Home stays where it was.
        assert_eq!(f.home(), Some(h));
    }

    #[test]
    fn nmea_solutions_pass_on_dop_and_have_no_vertical_speed() {
        let mut f = GpsLocalFrame::new(GpsGate::default());
        let mut s = sample(0, 0, 0);
        s.protocol = GpsProtocol::Nmea;
        s.h_acc_m = None;
        s.v_acc_m = None;
        s.s_acc_m_s = None;
        s.vel_down_valid = false;
        s.dop = Some(3.1);
        assert_eq!(f.to_local(&s), None);
        assert_eq!(f.rejected().1, Some(GpsReject::Dop(3.1)));
        s.dop = Some(0.9);
        s.vel_valid = false;
        assert_eq!(f.to_local(&s), None);
        assert_eq!(f.rejected().1.unwrap().to_string(), "no velocity");
        s.vel_valid = true;
        for _ in 1..HOME_SURVEY_FIXES {
            assert_eq!(f.to_local(&s), None);
        }
        let p = f.to_local(&s).unwrap();
        assert_eq!(p.vel_ned_m_s, Vector3::new(1.0, -2.0, 0.0));
    }

    struct Replay(Vec<GpsSample>);

    impl GpsSource for Replay {
        fn sample(&mut self, _now_us: u64) -> Option<GpsSample> {
            (!self.0.is_empty()).then(|| self.0.remove(0))
        }
    }

    #[test]
    fn as_a_position_source_it_gives_fixes_and_the_origin() {
        let mut fixes = vec![sample(10_000_000, 20_000_000, 100_000); HOME_SURVEY_FIXES as usize];
        fixes.push(sample(10_000_100, 20_000_000, 100_000));
        let mut src = GpsPosition::new(Replay(fixes), GpsGate::default());
        for _ in 1..HOME_SURVEY_FIXES {
            assert_eq!(src.fix(0), None);
            assert_eq!(src.origin(), None);
        }
        assert!(src.fix(0).unwrap().pos_ned_m.norm() < 1e-9);
        let o = src.origin().unwrap();
        assert!((o.lat_deg - 1.0).abs() < 1e-12 && (o.lon_deg - 2.0).abs() < 1e-12);
        let p = src.fix(1).unwrap();
        assert!((p.pos_ned_m.x - 100.0 * M_PER_E7_LAT).abs() < 1e-9);
        assert_eq!(src.fix(2), None);
        assert_eq!(src.frame().rejected().0, 0);
    }
}
