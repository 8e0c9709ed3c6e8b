//! The horizontal position sources as measurements: external vision / motion capture,
//! GPS and optical flow. Pure: samples and parameters in, [`Measurement`]s (or the reason
//! a sample is not used) out. The MAVLink and driver glue fills the sample structs.

use super::horizontal::{Measurement, Observed};
use nalgebra::{UnitQuaternion, Vector2, Vector3};
use params::{Param, ParamSet};

/// EKF2_EV_CTRL / EKF2_GPS_CTRL bits.
pub const CTRL_HPOS: u32 = 1;
pub const CTRL_VEL: u32 = 4;
pub const CTRL_YAW: u32 = 8;

/// One external vision or motion-capture sample (VISION_POSITION_ESTIMATE, ODOMETRY,
/// ATT_POS_MOCAP), in the vision frame (NED-like: x, y horizontal, z down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisionSample {
    pub pos_m: Vector3<f64>,
    /// Velocity in the vision frame, m/s (ODOMETRY only).
    pub vel_m_s: Option<Vector3<f64>>,
    /// Heading in the vision frame, rad.
    pub yaw_rad: Option<f64>,
    /// Reported horizontal position variance (the larger of x and y), m².
    pub pos_var_m2: Option<f64>,
    pub vel_var_m2_s2: Option<f64>,
    pub yaw_var_rad2: Option<f64>,
    /// ODOMETRY quality, 0..100 (-1 unknown).
    pub quality: Option<i8>,
}

/// One optical-flow sample, the fields of OPTICAL_FLOW_RAD (the PMW3901 driver fills the
/// same): integrated over `integration_time_us`, sensor axes = body FRD, looking down.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowSample {
    pub integration_time_us: u32,
    /// Flow about x and y, rad (a right-hand rotation about an axis is positive flow;
    /// moving along +x gives +y flow, along +y gives −x flow).
    pub integrated_x_rad: f64,
    pub integrated_y_rad: f64,
    /// The sensor's own gyro over the same interval, rad; NaN when it has none (PMW3901),
    /// then the vehicle's gyro is used.
    pub integrated_xgyro_rad: f64,
    pub integrated_ygyro_rad: f64,
    /// 0 (no texture) .. 255.
    pub quality: u8,
    /// The sensor's own range, m; negative when unknown (then the LIDAR's).
    pub distance_m: f64,
}

/// A GPS receiver's own quality figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsQuality {
    /// GPS_FIX_TYPE: 3 is a 3D fix.
    pub fix_type: u8,
    pub satellites: u8,
    /// Horizontal and vertical accuracy, m.
    pub eph_m: f64,
    pub epv_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceConfig {
    pub ev_ctrl: u32,
    pub ev_delay_us: u64,
    pub evp_noise_m: f64,
    pub evv_noise_m_s: f64,
    pub eva_noise_rad: f64,
    pub ev_gate: f64,
    pub ev_qmin: i8,
    pub ev_max_var_m2: f64,
    pub gps_ctrl: u32,
    pub gps_delay_us: u64,
    pub gps_p_noise_m: f64,
    pub gps_v_noise_m_s: f64,
    pub gps_p_gate: f64,
    pub gps_v_gate: f64,
    pub gps_check: u32,
    pub req_nsats: u8,
    pub req_eph_m: f64,
    pub req_epv_m: f64,
    pub of_enabled: bool,
    pub of_delay_us: u64,
    pub of_qmin: u8,
    pub of_noise_rad_s: f64,
    pub of_gate: f64,
    pub of_min_rng_m: f64,
    pub of_max_hgt_m: f64,
    pub of_max_rate_rad_s: f64,
}

fn ms_to_us(ms: f64) -> u64 {
    (ms * 1e3).round().max(0.0) as u64
}

impl SourceConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        SourceConfig {
            ev_ctrl: p.get(Param::EKF2_EV_CTRL) as u32,
            ev_delay_us: ms_to_us(p.get(Param::EKF2_EV_DELAY)),
            evp_noise_m: p.get(Param::EKF2_EVP_NOISE),
            evv_noise_m_s: p.get(Param::EKF2_EVV_NOISE),
            eva_noise_rad: p.get(Param::EKF2_EVA_NOISE),
            ev_gate: p.get(Param::EKF2_EV_GATE),
            ev_qmin: p.get(Param::EKF2_EV_QMIN) as i8,
            ev_max_var_m2: p.get(Param::EKF2_EV_MAX_VAR),
            gps_ctrl: p.get(Param::EKF2_GPS_CTRL) as u32,
            gps_delay_us: ms_to_us(p.get(Param::EKF2_GPS_DELAY)),
            gps_p_noise_m: p.get(Param::EKF2_GPS_P_NOISE),
            gps_v_noise_m_s: p.get(Param::EKF2_GPS_V_NOISE),
            gps_p_gate: p.get(Param::EKF2_GPS_P_GATE),
            gps_v_gate: p.get(Param::EKF2_GPS_V_GATE),
            gps_check: p.get(Param::EKF2_GPS_CHECK) as u32,
            req_nsats: p.get(Param::EKF2_REQ_NSATS) as u8,
            req_eph_m: p.get(Param::EKF2_REQ_EPH),
            req_epv_m: p.get(Param::EKF2_REQ_EPV),
            of_enabled: p.get(Param::EKF2_OF_CTRL) != 0.0,
            of_delay_us: ms_to_us(p.get(Param::EKF2_OF_DELAY)),
            of_qmin: p.get(Param::EKF2_OF_QMIN) as u8,
            of_noise_rad_s: p.get(Param::EKF2_OF_N_MIN),
            of_gate: p.get(Param::EKF2_OF_GATE),
            of_min_rng_m: p.get(Param::EKF2_MIN_RNG),
            of_max_hgt_m: p.get(Param::SENS_FLOW_MAXHGT),
            of_max_rate_rad_s: p.get(Param::SENS_FLOW_MAXR),
        }
    }

    pub fn vision_enabled(&self) -> bool {
        self.ev_ctrl & (CTRL_HPOS | CTRL_VEL) != 0
    }

    pub fn vision_yaw(&self) -> bool {
        self.ev_ctrl & CTRL_YAW != 0
    }

    pub fn gps_enabled(&self) -> bool {
        self.gps_ctrl & (CTRL_HPOS | CTRL_VEL) != 0
    }
}

/// Why a sample was not turned into measurements.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SampleProblem {
    Disabled,
    NotFinite,
    /// Reported variance above EKF2_EV_MAX_VAR, m².
    VarianceTooLarge(f64),
    QualityTooLow(i32),
    NoFix(u8),
    TooFewSatellites(u8),
    EphTooLarge(f64),
    EpvTooLarge(f64),
    HeightOutOfRange(f64),
    RateTooHigh(f64),
    NoIntegrationTime,
    /// Beyond the innovation gate, sigmas.
    Innovation(f64),
}

/// Heading offset that maps the vision frame onto the vehicle's: `yaw_vehicle − yaw_vision`.
pub fn vision_yaw_offset(vehicle_yaw_rad: f64, vision_yaw_rad: f64) -> f64 {
    wrap_pi(vehicle_yaw_rad - vision_yaw_rad)
}

/// Samples the vision frame's heading offset is averaged over before it is fixed.
pub const VISION_ALIGN_SAMPLES: u32 = 50;

/// The vision frame's heading offset (without EKF2_EV_CTRL bit 3) as the circular mean of
/// its first [`VISION_ALIGN_SAMPLES`] samples: one sample's yaw noise (0.6° for a typical
/// tracker) rotates every position by it, 1 cm per metre from the origin, for the flight.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VisionYawAlign {
    sum: Vector2<f64>,
    n: u32,
}

impl VisionYawAlign {
    /// Adds a sample's offset and returns the offset to use now (the mean so far).
    pub fn add(&mut self, vehicle_yaw_rad: f64, vision_yaw_rad: f64) -> f64 {
        let o = vision_yaw_offset(vehicle_yaw_rad, vision_yaw_rad);
        if self.n < VISION_ALIGN_SAMPLES && o.is_finite() {
            self.sum += Vector2::new(o.cos(), o.sin());
            self.n += 1;
        }
        self.offset().unwrap_or(0.0)
    }

    /// The mean offset, once any sample has been taken.
    pub fn offset(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum.y.atan2(self.sum.x))
    }

    /// Whether the offset is fixed (enough samples).
    pub fn fixed(&self) -> bool {
        self.n >= VISION_ALIGN_SAMPLES
    }
}

pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    w - std::f64::consts::PI
}

/// Rotates a horizontal vector by `yaw_rad` about down.
pub fn rotate_yaw(v: Vector2<f64>, yaw_rad: f64) -> Vector2<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// The vision sample's measurements after the heading offset and frame anchor: position
/// and (with bit 2) velocity, at `arrival_us − EKF2_EV_DELAY`.
pub fn vision_measurements(
    cfg: &SourceConfig,
    s: &VisionSample,
    yaw_offset_rad: f64,
    anchor_ne_m: Vector2<f64>,
    arrival_us: u64,
) -> Result<[Option<Measurement>; 2], SampleProblem> {
    if !cfg.vision_enabled() {
        return Err(SampleProblem::Disabled);
    }
    if !s.pos_m.iter().all(|v| v.is_finite()) {
        return Err(SampleProblem::NotFinite);
    }
    if let Some(q) = s.quality {
        if q >= 0 && q < cfg.ev_qmin {
            return Err(SampleProblem::QualityTooLow(q.into()));
        }
    }
    let reported = s.pos_var_m2.filter(|v| v.is_finite() && *v >= 0.0);
    if let Some(v) = reported {
        if v > cfg.ev_max_var_m2 {
            return Err(SampleProblem::VarianceTooLarge(v));
        }
    }
    let time_us = arrival_us.saturating_sub(cfg.ev_delay_us);
    let pos_var = reported
        .unwrap_or(0.0)
        .max(cfg.evp_noise_m * cfg.evp_noise_m);
    let pos = (cfg.ev_ctrl & CTRL_HPOS != 0).then(|| Measurement {
        time_us,
        observed: Observed::Position,
        value: rotate_yaw(s.pos_m.xy(), yaw_offset_rad) + anchor_ne_m,
        var: Vector2::repeat(pos_var),
        gate_sigmas: cfg.ev_gate,
    });
    let vel = s
        .vel_m_s
        .filter(|v| cfg.ev_ctrl & CTRL_VEL != 0 && v.iter().all(|x| x.is_finite()))
        .map(|v| {
            let var = s
                .vel_var_m2_s2
                .filter(|v| v.is_finite() && *v >= 0.0)
                .unwrap_or(0.0)
                .max(cfg.evv_noise_m_s * cfg.evv_noise_m_s);
            Measurement {
                time_us,
                observed: Observed::Velocity,
                value: rotate_yaw(v.xy(), yaw_offset_rad),
                var: Vector2::repeat(var),
                gate_sigmas: cfg.ev_gate,
            }
        });
    Ok([pos, vel])
}

/// The GPS fix's measurements (local NED from the home origin) after the quality checks.
pub fn gps_measurements(
    cfg: &SourceConfig,
    pos_ned_m: &Vector3<f64>,
    vel_ned_m_s: &Vector3<f64>,
    quality: Option<&GpsQuality>,
    arrival_us: u64,
) -> Result<[Option<Measurement>; 2], SampleProblem> {
    if !cfg.gps_enabled() {
        return Err(SampleProblem::Disabled);
    }
    if !(pos_ned_m.iter().all(|v| v.is_finite()) && vel_ned_m_s.iter().all(|v| v.is_finite())) {
        return Err(SampleProblem::NotFinite);
    }
    let mut p_var = cfg.gps_p_noise_m * cfg.gps_p_noise_m;
    if let Some(q) = quality {
        gps_check(cfg, q)?;
        p_var = p_var.max(q.eph_m * q.eph_m);
    }
    let time_us = arrival_us.saturating_sub(cfg.gps_delay_us);
    let v_var = cfg.gps_v_noise_m_s * cfg.gps_v_noise_m_s;
    Ok([
        (cfg.gps_ctrl & CTRL_HPOS != 0).then(|| Measurement {
            time_us,
            observed: Observed::Position,
            value: pos_ned_m.xy(),
            var: Vector2::repeat(p_var),
            gate_sigmas: cfg.gps_p_gate,
        }),
        (cfg.gps_ctrl & CTRL_VEL != 0).then(|| Measurement {
            time_us,
            observed: Observed::Velocity,
            value: vel_ned_m_s.xy(),
            var: Vector2::repeat(v_var),
            gate_sigmas: cfg.gps_v_gate,
        }),
    ])
}

/// EKF2_GPS_CHECK: a 3D fix always, then the enabled checks.
pub fn gps_check(cfg: &SourceConfig, q: &GpsQuality) -> Result<(), SampleProblem> {
    if q.fix_type < 3 {
        return Err(SampleProblem::NoFix(q.fix_type));
    }
    if cfg.gps_check & 1 != 0 && q.satellites < cfg.req_nsats {
        return Err(SampleProblem::TooFewSatellites(q.satellites));
    }
    if cfg.gps_check & 4 != 0 && (q.eph_m.is_nan() || q.eph_m > cfg.req_eph_m) {
        return Err(SampleProblem::EphTooLarge(q.eph_m));
    }
    if cfg.gps_check & 8 != 0 && (q.epv_m.is_nan() || q.epv_m > cfg.req_epv_m) {
        return Err(SampleProblem::EpvTooLarge(q.epv_m));
    }
    Ok(())
}

/// Body-frame horizontal velocity from flow, m/s: the rotation the gyro saw over the
/// interval is taken out of the flow, and what is left is velocity / range.
/// `vehicle_gyro_rad` is the vehicle's integrated body rate (x, y) over the interval,
/// used when the sensor has no gyro.
pub fn flow_velocity_body(
    s: &FlowSample,
    vehicle_gyro_rad: Vector2<f64>,
    range_m: f64,
) -> Result<Vector2<f64>, SampleProblem> {
    let dt = s.integration_time_us as f64 * 1e-6;
    if !(dt > 0.0 && dt <= 0.5) {
        return Err(SampleProblem::NoIntegrationTime);
    }
    let has_gyro = s.integrated_xgyro_rad.is_finite() && s.integrated_ygyro_rad.is_finite();
    let gyro = if has_gyro {
        Vector2::new(s.integrated_xgyro_rad, s.integrated_ygyro_rad)
    } else {
        vehicle_gyro_rad
    };
    let flow = Vector2::new(s.integrated_x_rad, s.integrated_y_rad);
    if !(flow.iter().all(|v| v.is_finite()) && gyro.iter().all(|v| v.is_finite())) {
        return Err(SampleProblem::NotFinite);
    }
    let comp_rate = (flow - gyro) / dt;
    Ok(Vector2::new(comp_rate.y * range_m, -comp_rate.x * range_m))
}

/// The flow sample as a NED velocity measurement: quality, height and rate checks, then
/// [`flow_velocity_body`] rotated by the vehicle's attitude.
pub fn flow_measurement(
    cfg: &SourceConfig,
    s: &FlowSample,
    vehicle_gyro_rad: Vector2<f64>,
    lidar_range_m: Option<f64>,
    attitude: &UnitQuaternion<f64>,
    arrival_us: u64,
) -> Result<Measurement, SampleProblem> {
    if !cfg.of_enabled {
        return Err(SampleProblem::Disabled);
    }
    if s.quality < cfg.of_qmin {
        return Err(SampleProblem::QualityTooLow(s.quality.into()));
    }
    let range = if s.distance_m >= 0.0 {
        s.distance_m
    } else {
        lidar_range_m.unwrap_or(f64::NAN)
    };
    if !(range >= cfg.of_min_rng_m && range <= cfg.of_max_hgt_m) {
        return Err(SampleProblem::HeightOutOfRange(range));
    }
    let dt = s.integration_time_us as f64 * 1e-6;
    let rate = Vector2::new(s.integrated_x_rad, s.integrated_y_rad).norm() / dt.max(1e-6);
    if rate > cfg.of_max_rate_rad_s {
        return Err(SampleProblem::RateTooHigh(rate));
    }
    let v_body = flow_velocity_body(s, vehicle_gyro_rad, range)?;
    // The body's horizontal axes onto NED, tilt included (the body z velocity is unseen).
    let v_ned = attitude * Vector3::new(v_body.x, v_body.y, 0.0);
    // Noise doubles from the best quality down to the least accepted.
    let span = (255.0 - cfg.of_qmin as f64).max(1.0);
    let scale = 2.0 - (s.quality as f64 - cfg.of_qmin as f64) / span;
    let sigma = cfg.of_noise_rad_s * scale * range;
    // The flow is centred on the middle of its interval.
    let time_us = arrival_us
        .saturating_sub(cfg.of_delay_us)
        .saturating_sub(u64::from(s.integration_time_us) / 2);
    Ok(Measurement {
        time_us,
        observed: Observed::Velocity,
        value: v_ned.xy(),
        var: Vector2::repeat(sigma * sigma + 1e-4),
        gate_sigmas: cfg.of_gate,
    })
}

/// How a source stands: seen, used, and when.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SourceStatus {
    /// Vehicle time of the last sample, µs.
    pub last_sample_us: Option<u64>,
    /// Vehicle time of the last fused measurement, µs.
    pub last_fused_us: Option<u64>,
    pub fused: u64,
    pub rejected: u64,
    /// The last sample's problem, if it had one.
    pub last_problem: Option<SampleProblem>,
}

impl SourceStatus {
    /// Fused within `timeout_s` of `now_us`.
    pub fn healthy(&self, now_us: u64, timeout_s: f64) -> bool {
        self.last_fused_us
            .is_some_and(|t| now_us.saturating_sub(t) as f64 * 1e-6 <= timeout_s)
    }

    /// A sample (good or not) within `timeout_s`.
    pub fn present(&self, now_us: u64, timeout_s: f64) -> bool {
        self.last_sample_us
            .is_some_and(|t| now_us.saturating_sub(t) as f64 * 1e-6 <= timeout_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SourceConfig {
        SourceConfig::from_params(&ParamSet::default())
    }

    fn flow(x: f64, y: f64, gx: f64, gy: f64) -> FlowSample {
        FlowSample {
            integration_time_us: 10_000,
            integrated_x_rad: x,
            integrated_y_rad: y,
            integrated_xgyro_rad: gx,
            integrated_ygyro_rad: gy,
            quality: 200,
            distance_m: -1.0,
        }
    }

    #[test]
    fn flow_velocity_signs_and_rotation_compensation() {
        // Moving forward 1 m/s at 2 m: +y flow of 0.5 rad/s, 5 mrad in 10 ms.
        let v = flow_velocity_body(&flow(0.0, 0.005, 0.0, 0.0), Vector2::zeros(), 2.0).unwrap();
        assert!((v - Vector2::new(1.0, 0.0)).norm() < 1e-12, "{v}");
        // Moving right 0.5 m/s at 1 m: −x flow.
        let v = flow_velocity_body(&flow(-0.005, 0.0, 0.0, 0.0), Vector2::zeros(), 1.0).unwrap();
        assert!((v - Vector2::new(0.0, 0.5)).norm() < 1e-12, "{v}");
        // Pure rotation seen equally by flow and gyro is no velocity.
        let v =
            flow_velocity_body(&flow(0.003, -0.002, 0.003, -0.002), Vector2::zeros(), 1.5).unwrap();
        assert!(v.norm() < 1e-12);
        // Without the sensor's gyro the vehicle's is used.
        let v = flow_velocity_body(
            &flow(0.003, 0.002, f64::NAN, f64::NAN),
            Vector2::new(0.003, 0.002),
            1.5,
        )
        .unwrap();
        assert!(v.norm() < 1e-12);
    }

    #[test]
    fn flow_gates_quality_height_and_rate() {
        let c = cfg();
        let q = UnitQuaternion::identity();
        let mut s = flow(0.0, 0.001, 0.0, 0.0);
        assert!(flow_measurement(&c, &s, Vector2::zeros(), Some(1.0), &q, 100_000).is_ok());
        s.quality = 0;
        assert_eq!(
            flow_measurement(&c, &s, Vector2::zeros(), Some(1.0), &q, 100_000),
            Err(SampleProblem::QualityTooLow(0))
        );
        s.quality = 200;
        assert!(matches!(
            flow_measurement(&c, &s, Vector2::zeros(), Some(0.05), &q, 100_000),
            Err(SampleProblem::HeightOutOfRange(_))
        ));
        assert!(matches!(
            flow_measurement(&c, &s, Vector2::zeros(), Some(9.0), &q, 100_000),
            Err(SampleProblem::HeightOutOfRange(_))
        ));
        assert!(matches!(
            flow_measurement(&c, &s, Vector2::zeros(), None, &q, 100_000),
            Err(SampleProblem::HeightOutOfRange(_))
        ));
        let fast = flow(0.05, 0.0, 0.0, 0.0); // 5 rad/s
        assert!(matches!(
            flow_measurement(&c, &fast, Vector2::zeros(), Some(1.0), &q, 100_000),
            Err(SampleProblem::RateTooHigh(_))
        ));
        // Heading east: body forward is east. Fused 20 ms + half the 10 ms interval ago.
        let east = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let m = flow_measurement(
            &c,
            &flow(0.0, 0.005, 0.0, 0.0),
            Vector2::zeros(),
            Some(2.0),
            &east,
            100_000,
        )
        .unwrap();
        assert!(
            (m.value - Vector2::new(0.0, 1.0)).norm() < 1e-9,
            "{}",
            m.value
        );
        assert_eq!(m.time_us, 100_000 - 20_000 - 5_000);
    }

    #[test]
    fn the_vision_heading_offset_is_the_mean_of_its_first_samples_across_the_wrap() {
        // The true offset is 179.5°; each sample's vision yaw carries 0.6° of noise (a
        // deterministic spread standing in for it) and some samples wrap past ±180°.
        let truth = 179.5f64.to_radians();
        let mut align = VisionYawAlign::default();
        let mut first = None;
        for k in 0..VISION_ALIGN_SAMPLES {
            let noise = 0.0105 * (k as f64 * 2.399 + 1.0).sin() * 2f64.sqrt();
            let o = align.add(wrap_pi(truth + 0.3), wrap_pi(0.3 - noise));
            first.get_or_insert(o);
            assert_eq!(align.fixed(), k + 1 == VISION_ALIGN_SAMPLES);
        }
        let err = |o: f64| wrap_pi(o - truth).abs();
        let mean = align.offset().unwrap();
        assert!(
            err(mean) < 0.0015,
            "mean {:.4}° off",
            err(mean).to_degrees()
        );
        assert!(
            err(first.unwrap()) > 3.0 * err(mean),
            "one sample is as good as the mean"
        );
        // Fixed: a later sample, however far off, changes nothing.
        assert_eq!(align.add(0.0, 1.0), mean);
    }

    #[test]
    fn vision_yaw_alignment_rotates_position_and_velocity() {
        let c = SourceConfig {
            ev_ctrl: CTRL_HPOS | CTRL_VEL,
            ..cfg()
        };
        // The vision frame's x points east: a vehicle heading 90° sees yaw 0 in vision.
        let off = vision_yaw_offset(std::f64::consts::FRAC_PI_2, 0.0);
        let s = VisionSample {
            pos_m: Vector3::new(1.0, 0.0, -1.0),
            vel_m_s: Some(Vector3::new(0.0, 2.0, 0.0)),
            yaw_rad: Some(0.0),
            pos_var_m2: None,
            vel_var_m2_s2: None,
            yaw_var_rad2: None,
            quality: None,
        };
        let [p, v] = vision_measurements(&c, &s, off, Vector2::new(10.0, 0.0), 50_000).unwrap();
        let (p, v) = (p.unwrap(), v.unwrap());
        assert!(
            (p.value - Vector2::new(10.0, 1.0)).norm() < 1e-12,
            "{}",
            p.value
        );
        assert!(
            (v.value - Vector2::new(-2.0, 0.0)).norm() < 1e-12,
            "{}",
            v.value
        );
        assert_eq!(p.time_us, 50_000 - 30_000);
        assert!((p.var.x - 0.02f64.powi(2)).abs() < 1e-15);
    }

    #[test]
    fn vision_quality_and_variance_gates() {
        let c = SourceConfig {
            ev_qmin: 50,
            ..cfg()
        };
        let mut s = VisionSample {
            pos_m: Vector3::zeros(),
            vel_m_s: None,
            yaw_rad: None,
            pos_var_m2: Some(4.0),
            vel_var_m2_s2: None,
            yaw_var_rad2: None,
            quality: Some(80),
        };
        assert_eq!(
            vision_measurements(&c, &s, 0.0, Vector2::zeros(), 0),
            Err(SampleProblem::VarianceTooLarge(4.0))
        );
        s.pos_var_m2 = Some(0.01);
        s.quality = Some(10);
        assert_eq!(
            vision_measurements(&c, &s, 0.0, Vector2::zeros(), 0),
            Err(SampleProblem::QualityTooLow(10))
        );
        s.quality = Some(-1);
        let [p, _] = vision_measurements(&c, &s, 0.0, Vector2::zeros(), 0).unwrap();
        assert!((p.unwrap().var.x - 0.01).abs() < 1e-15);
    }

    #[test]
    fn gps_checks() {
        let c = cfg();
        let good = GpsQuality {
            fix_type: 3,
            satellites: 10,
            eph_m: 0.4,
            epv_m: 1.2,
        };
        assert_eq!(gps_check(&c, &good), Ok(()));
        let bad = |f: fn(&mut GpsQuality)| {
            let mut q = good;
            f(&mut q);
            gps_check(&c, &q)
        };
        assert_eq!(bad(|q| q.fix_type = 2), Err(SampleProblem::NoFix(2)));
        assert_eq!(
            bad(|q| q.satellites = 4),
            Err(SampleProblem::TooFewSatellites(4))
        );
        assert_eq!(bad(|q| q.eph_m = 5.0), Err(SampleProblem::EphTooLarge(5.0)));
        assert_eq!(bad(|q| q.epv_m = 9.0), Err(SampleProblem::EpvTooLarge(9.0)));
        let [p, v] = gps_measurements(
            &c,
            &Vector3::new(1.0, 2.0, 0.0),
            &Vector3::zeros(),
            Some(&good),
            200_000,
        )
        .unwrap();
        // The noise floor (0.5 m) wins over a better eph.
        assert!((p.unwrap().var.x - 0.25).abs() < 1e-12);
        assert_eq!(v.unwrap().time_us, 200_000 - 110_000);
    }
}
