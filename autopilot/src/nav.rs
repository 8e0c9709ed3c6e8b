//! The navigation state the controllers use: attitude from the quaternion EKF, altitude
//! from the tilt-compensated LIDAR fused with the accelerometer, and north/east from a
//! position fix fused the same way.
//!
//! North/east come from one [`HorizontalEstimator`] fed by every horizontal source
//! (vision / motion capture, GPS, optical flow; estimator/sources.rs), each at its delay.
//! The first absolute source (vision or GPS) defines the local frame; a second absolute
//! source is anchored to the estimate when it first arrives, so it does not jump. Flow
//! alone starts a relative frame at (0, 0), which the first absolute source then moves.

use crate::estimator::altitude::{AltitudeConfig, AltitudeEstimate, AltitudeEstimator};
use crate::estimator::horizontal::{
    Fusion, HorizontalConfig, HorizontalEstimator, Measurement, Observed,
};
use crate::estimator::magcal::MagCalibration;
use crate::estimator::motion::MotionAccel;
use crate::estimator::sources::{
    self, FlowSample, SampleProblem, SourceConfig, SourceStatus, VisionSample,
};
use crate::estimator::{AttitudeEstimator, AttitudeEstimatorConfig};
use crate::types::{ImuSample, PositionFix};
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use params::{ParamSet, GRAVITY_M_S2};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavigatorConfig {
    pub attitude: AttitudeEstimatorConfig,
    pub altitude: AltitudeConfig,
    /// The horizontal filter's process noise (EKF2_ACC_NOISE, EKF2_ACC_B_NOISE).
    pub horizontal: HorizontalConfig,
    /// The horizontal sources' selection, delays, noise and gates (EKF2_*).
    pub sources: SourceConfig,
    /// Hard- and soft-iron correction applied to every magnetometer sample (CAL_MAG_*).
    pub mag_calibration: MagCalibration,
    /// Subtracted from every accelerometer sample, m/s² (CAL_ACC_*OFF).
    pub accel_offset_m_s2: Vector3<f64>,
    /// Subtracted from every gyro sample, rad/s (CAL_GYRO_*OFF).
    pub gyro_offset_rad_s: Vector3<f64>,
    /// The IMU board's tilt on the airframe (SENS_BOARD_X_OFF/_Y_OFF): body = R · sensor.
    pub board_rotation: nalgebra::Rotation3<f64>,
}

/// Accelerometer offsets from samples taken at rest on a level surface: the mean minus
/// the specific force a level, still body feels, (0, 0, −g). Returns CAL_ACC_* values.
pub fn level_calibration(samples: &[Vector3<f64>]) -> Option<[(params::Param, f64); 3]> {
    if samples.is_empty() {
        return None;
    }
    let mean = samples.iter().sum::<Vector3<f64>>() / samples.len() as f64;
    let off = mean - Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
    Some([
        (params::Param::CAL_ACC_XOFF, off.x),
        (params::Param::CAL_ACC_YOFF, off.y),
        (params::Param::CAL_ACC_ZOFF, off.z),
    ])
}

/// The CAL_MAG_* parameters as a calibration.
pub fn mag_calibration(p: &ParamSet) -> MagCalibration {
    let (xy, xz, yz) = (
        p.get(params::Param::CAL_MAG_XY),
        p.get(params::Param::CAL_MAG_XZ),
        p.get(params::Param::CAL_MAG_YZ),
    );
    MagCalibration {
        hard_iron: Vector3::new(
            p.get(params::Param::CAL_MAG_XOFF),
            p.get(params::Param::CAL_MAG_YOFF),
            p.get(params::Param::CAL_MAG_ZOFF),
        ),
        soft_iron: Matrix3::new(
            p.get(params::Param::CAL_MAG_XX),
            xy,
            xz, //
            xy,
            p.get(params::Param::CAL_MAG_YY),
            yz, //
            xz,
            yz,
            p.get(params::Param::CAL_MAG_ZZ),
        ),
        ..MagCalibration::identity()
    }
}

/// The parameter values that store `cal`.
pub fn mag_calibration_params(cal: &MagCalibration) -> [(params::Param, f64); 9] {
    let (o, s) = (cal.hard_iron, cal.soft_iron);
    [
        (params::Param::CAL_MAG_XOFF, o.x),
        (params::Param::CAL_MAG_YOFF, o.y),
        (params::Param::CAL_MAG_ZOFF, o.z),
        (params::Param::CAL_MAG_XX, s[(0, 0)]),
        (params::Param::CAL_MAG_YY, s[(1, 1)]),
        (params::Param::CAL_MAG_ZZ, s[(2, 2)]),
        (params::Param::CAL_MAG_XY, 0.5 * (s[(0, 1)] + s[(1, 0)])),
        (params::Param::CAL_MAG_XZ, 0.5 * (s[(0, 2)] + s[(2, 0)])),
        (params::Param::CAL_MAG_YZ, 0.5 * (s[(1, 2)] + s[(2, 1)])),
    ]
}

impl NavigatorConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        NavigatorConfig {
            attitude: AttitudeEstimatorConfig::from_params(p),
            altitude: AltitudeConfig::from_params(p),
            horizontal: HorizontalConfig {
                accel_noise: p.get(params::Param::EKF2_ACC_NOISE),
                bias_noise: p.get(params::Param::EKF2_ACC_B_NOISE),
                ..HorizontalConfig::default()
            },
            sources: SourceConfig::from_params(p),
            mag_calibration: mag_calibration(p),
            accel_offset_m_s2: Vector3::new(
                p.get(params::Param::CAL_ACC_XOFF),
                p.get(params::Param::CAL_ACC_YOFF),
                p.get(params::Param::CAL_ACC_ZOFF),
            ),
            gyro_offset_rad_s: Vector3::new(
                p.get(params::Param::CAL_GYRO_XOFF),
                p.get(params::Param::CAL_GYRO_YOFF),
                p.get(params::Param::CAL_GYRO_ZOFF),
            ),
            board_rotation: crate::bringup::calibration::level::board_rotation(
                p.get(params::Param::SENS_BOARD_X_OFF),
                p.get(params::Param::SENS_BOARD_Y_OFF),
            ),
        }
    }
}

/// Which source defined the local frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameOrigin {
    Vision,
    Gps,
    /// Flow only: a relative frame starting at (0, 0).
    Flow,
}

/// The horizontal sources as the navigator sees them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SourcesStatus {
    pub vision: SourceStatus,
    pub gps: SourceStatus,
    pub flow: SourceStatus,
}

/// One innovation test ratio, ν²/(gate²·S) (above 1 the gate rejects), and its time.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TestRatio {
    value: f64,
    time_us: u64,
}

/// The last test ratio of each kind of measurement (PX4's innovation test ratios).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct TestRatios {
    /// Horizontal velocity: GPS, vision or flow.
    horiz_vel: Option<TestRatio>,
    /// Horizontal position: GPS or vision.
    horiz_pos: Option<TestRatio>,
    /// The LIDAR's height above ground, which is also the height source.
    range: Option<TestRatio>,
}

/// The estimator's state as ESTIMATOR_STATUS reports it; the link maps it to the flags.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorHealth {
    pub attitude: bool,
    /// A horizontal source fused within the timeout: velocity and relative position good.
    pub horiz: bool,
    /// And it is the GPS: position good in absolute terms.
    pub horiz_abs: bool,
    /// A range fused within the timeout: height, climb rate and height above ground good.
    pub vert: bool,
    /// Attitude but no horizontal source: the position is held constant, not measured.
    pub const_pos: bool,
    /// The GPS's last position, within the timeout, failed its innovation gate.
    pub gps_glitch: bool,
    /// Test ratios of measurements within the timeout (0 without one).
    pub vel_ratio: f64,
    pub pos_horiz_ratio: f64,
    pub hagl_ratio: f64,
    /// One-sigma uncertainties, m (NaN before the filter has started).
    pub pos_horiz_sigma_m: f64,
    pub pos_vert_sigma_m: f64,
}

pub struct Navigator {
    cfg: NavigatorConfig,
    attitude: AttitudeEstimator,
    altitude: AltitudeEstimator,
    alt: AltitudeEstimate,
    horizontal: HorizontalEstimator,
    frame: Option<FrameOrigin>,
    status: SourcesStatus,
    /// The vision frame's heading onto the vehicle's, rad (`None` until a yaw arrives).
    vision_yaw: sources::VisionYawAlign,
    /// Added to a source's (rotated) position so it agrees with the frame, m.
    vision_anchor_ne_m: Option<Vector2<f64>>,
    gps_anchor_ne_m: Option<Vector2<f64>>,
    /// The last GPS fix as received (GPS_RAW_INT).
    last_gps: Option<PositionFix>,
    /// The last LIDAR range, m, for the flow's height.
    last_range_m: Option<f64>,
    /// The horizontal acceleration the tilt update takes off: the plan's and the fixes'.
    motion: MotionAccel,
    /// A measured horizontal velocity this tick (GPS, vision, flow), NE, and when it was
    /// measured, µs.
    tick_fix_vel: Option<(Vector2<f64>, u64)>,
    /// The last calibrated accelerometer reading (specific force), body FRD, m/s².
    specific_force_body_m_s2: Vector3<f64>,
    ratios: TestRatios,
    /// The GPS position's own last test ratio: above 1 is a glitch.
    gps_pos_ratio: Option<TestRatio>,
    /// When a range last passed its gate, µs.
    last_range_fused_us: Option<u64>,
}

/// Vision yaw keeps the magnetometer out for this long after the last vision heading, µs.
const VISION_YAW_HOLD_US: u64 = 1_000_000;

impl Navigator {
    pub fn new(cfg: NavigatorConfig) -> Self {
        Navigator {
            attitude: AttitudeEstimator::new(cfg.attitude),
            altitude: AltitudeEstimator::new(cfg.altitude),
            alt: AltitudeEstimate::default(),
            horizontal: HorizontalEstimator::new(cfg.horizontal),
            frame: None,
            status: SourcesStatus::default(),
            vision_yaw: sources::VisionYawAlign::default(),
            vision_anchor_ne_m: None,
            gps_anchor_ne_m: None,
            last_gps: None,
            last_range_m: None,
            motion: MotionAccel::new(),
            tick_fix_vel: None,
            specific_force_body_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
            ratios: TestRatios::default(),
            gps_pos_ratio: None,
            last_range_fused_us: None,
            cfg,
        }
    }

    pub fn set_config(&mut self, cfg: NavigatorConfig) {
        self.attitude.set_config(cfg.attitude);
        self.altitude.set_config(cfg.altitude);
        self.horizontal.set_config(cfg.horizontal);
        self.cfg = cfg;
    }

    /// One tick of estimation from whatever arrived at `now_us`; without an IMU sample the
    /// filters coast on their velocities. `fix` is the GPS (HIL_GPS in SITL) with its
    /// receiver's quality when known.
    pub fn update(
        &mut self,
        imu: Option<&ImuSample>,
        lidar_range_m: Option<f64>,
        fix: Option<&PositionFix>,
        dt_s: f64,
        now_us: u64,
    ) {
        let vision_heading = self.cfg.sources.vision_yaw()
            && self
                .status
                .vision
                .last_fused_us
                .is_some_and(|t| now_us.saturating_sub(t) < VISION_YAW_HOLD_US);
        let accel_body = match imu {
            Some(imu) => {
                let mut imu = *imu;
                // Offsets and iron are the sensor's own (sensor frame); then the board's tilt.
                let board = &self.cfg.board_rotation;
                imu.accel_m_s2 = board * (imu.accel_m_s2 - self.cfg.accel_offset_m_s2);
                imu.gyro_rad_s = board * (imu.gyro_rad_s - self.cfg.gyro_offset_rad_s);
                imu.mag = imu.mag.map(|m| board * self.cfg.mag_calibration.apply(&m));
                if vision_heading {
                    // Vision heading replaces the magnetometer (EKF2_EV_CTRL bit 3).
                    imu.mag = None;
                }
                let corrected = imu.accel_m_s2;
                self.attitude.set_motion_planned(self.motion.planned());
                // A multirotor's accelerometer sees thrust, not gravity, while it accelerates:
                // remove its acceleration (the plan's and the fixes', see `motion`) first.
                // Not at rest, where there is none and the fixes' differenced noise (0.2° of
                // tilt from a 2 cm/s GPS velocity) would reach the now exact tilt.
                if !self.attitude.at_rest() {
                    let a = self.motion.accel_ne_m_s2();
                    imu.accel_m_s2 -=
                        self.attitude.attitude().inverse() * Vector3::new(a.x, a.y, 0.0);
                }
                self.attitude.update(&imu, dt_s);
                corrected
            }
            // Coasting: the specific force that cancels gravity means no acceleration.
            None => self.attitude.attitude().inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
        };
        self.specific_force_body_m_s2 = accel_body;
        let q = self.attitude.attitude();
        self.alt = self.altitude.update(&accel_body, &q, lidar_range_m, dt_s);
        if lidar_range_m.is_some() {
            self.last_range_m = lidar_range_m;
        }
        if let Some(value) = self.altitude.range_test_ratio() {
            self.ratios.range = Some(TestRatio {
                value,
                time_us: now_us,
            });
            if value <= 1.0 {
                self.last_range_fused_us = Some(now_us);
            }
        }
        let acc_ned = q * accel_body + Vector3::new(0.0, 0.0, GRAVITY_M_S2);
        // The body's turn about NED down, from the gyro: the filter's bias turns with it.
        let yaw_step_rad = (q * self.attitude.rate_rad_s()).z * dt_s;
        self.horizontal
            .predict(acc_ned.xy(), yaw_step_rad, dt_s, now_us);
        if let Some(fix) = fix {
            self.gps(fix, now_us);
        }
        let v = self.tick_fix_vel.take();
        self.motion.tick(v, dt_s, now_us);
    }

    /// Starts or anchors an absolute source's frame; returns the anchor to add to it.
    fn absolute_anchor(
        &mut self,
        origin: FrameOrigin,
        first: Vector2<f64>,
        now_us: u64,
    ) -> Vector2<f64> {
        let anchor = match origin {
            FrameOrigin::Vision => self.vision_anchor_ne_m,
            _ => self.gps_anchor_ne_m,
        };
        if let Some(a) = anchor {
            return a;
        }
        let a = match self.frame {
            None => {
                let sigma = match origin {
                    FrameOrigin::Vision => self.cfg.sources.evp_noise_m,
                    _ => self.cfg.sources.gps_p_noise_m,
                };
                self.horizontal.start(first, sigma, now_us);
                self.frame = Some(origin);
                Vector2::zeros()
            }
            // A relative (flow) frame moves onto the first absolute source.
            Some(FrameOrigin::Flow) => {
                self.horizontal
                    .shift_position(first - self.horizontal.pos_ne_m());
                self.frame = Some(origin);
                Vector2::zeros()
            }
            Some(_) => self.horizontal.pos_ne_m() - first,
        };
        match origin {
            FrameOrigin::Vision => self.vision_anchor_ne_m = Some(a),
            _ => self.gps_anchor_ne_m = Some(a),
        }
        a
    }

    fn fuse_into(
        &mut self,
        which: FrameOrigin,
        ms: &[Option<Measurement>],
        now_us: u64,
    ) -> Option<SampleProblem> {
        let mut any = false;
        let mut rejected = None;
        for m in ms.iter().flatten() {
            let sigmas = match self.horizontal.fuse(m) {
                Fusion::Fused(s) => {
                    any = true;
                    s
                }
                Fusion::Rejected(s) => {
                    rejected = Some(s);
                    s
                }
                _ => continue,
            };
            let r = Some(TestRatio {
                value: (sigmas / m.gate_sigmas).powi(2),
                time_us: now_us,
            });
            match m.observed {
                Observed::Position => self.ratios.horiz_pos = r,
                Observed::Velocity => self.ratios.horiz_vel = r,
            }
            if matches!(which, FrameOrigin::Gps) && m.observed == Observed::Position {
                self.gps_pos_ratio = r;
            }
        }
        let st = match which {
            FrameOrigin::Vision => &mut self.status.vision,
            FrameOrigin::Gps => &mut self.status.gps,
            FrameOrigin::Flow => &mut self.status.flow,
        };
        if any {
            st.fused += 1;
            st.last_fused_us = Some(now_us);
            st.last_problem = None;
            None
        } else {
            st.rejected += 1;
            let p = rejected.map(SampleProblem::Innovation);
            st.last_problem = p;
            p
        }
    }

    fn gps(&mut self, fix: &PositionFix, now_us: u64) {
        self.status.gps.last_sample_us = Some(now_us);
        self.last_gps = Some(*fix);
        let cfg = self.cfg.sources;
        let res = sources::gps_measurements(
            &cfg,
            &fix.pos_ned_m,
            &fix.vel_ned_m_s,
            fix.quality.as_ref(),
            now_us,
        );
        let mut ms = match res {
            Ok(ms) => ms,
            Err(p) => {
                self.status.gps.last_problem = Some(p);
                return;
            }
        };
        let anchor = self.absolute_anchor(FrameOrigin::Gps, fix.pos_ned_m.xy(), now_us);
        if let Some(m) = ms[0].as_mut() {
            m.value += anchor;
        }
        if self.fuse_into(FrameOrigin::Gps, &ms, now_us).is_none() {
            if let Some(v) = ms[1] {
                self.tick_fix_vel = Some((v.value, v.time_us));
            }
        }
    }

    /// A vision / motion-capture sample that arrived at `arrival_us` (vehicle clock).
    pub fn vision(&mut self, s: &VisionSample, arrival_us: u64) {
        self.status.vision.last_sample_us = Some(arrival_us);
        let cfg = self.cfg.sources;
        let use_yaw = cfg.vision_yaw();
        if let (Some(yaw), true) = (s.yaw_rad, use_yaw) {
            let sigma = s
                .yaw_var_rad2
                .filter(|v| v.is_finite() && *v >= 0.0)
                .map_or(0.0, f64::sqrt)
                .max(cfg.eva_noise_rad);
            self.attitude.heading_update(yaw, sigma);
        }
        let offset = if use_yaw {
            0.0
        } else {
            match s.yaw_rad {
                Some(yaw) if !self.vision_yaw.fixed() && self.attitude.converged() => {
                    self.vision_yaw.add(yaw_of(&self.attitude.attitude()), yaw)
                }
                // No heading yet to align with: the frames are taken as aligned meanwhile.
                _ => self.vision_yaw.offset().unwrap_or(0.0),
            }
        };
        let first = sources::rotate_yaw(s.pos_m.xy(), offset);
        let res = sources::vision_measurements(&cfg, s, offset, Vector2::zeros(), arrival_us);
        let mut ms = match res {
            Ok(ms) => ms,
            Err(p) => {
                self.status.vision.last_problem = Some(p);
                self.status.vision.rejected += 1;
                return;
            }
        };
        if ms[0].is_some() || self.frame.is_some() {
            let anchor = self.absolute_anchor(FrameOrigin::Vision, first, arrival_us);
            if let Some(m) = ms[0].as_mut() {
                m.value += anchor;
            }
        }
        if self
            .fuse_into(FrameOrigin::Vision, &ms, arrival_us)
            .is_none()
        {
            if let Some(v) = ms[1] {
                self.tick_fix_vel = Some((v.value, v.time_us));
            }
        }
    }

    /// An optical-flow sample that arrived at `arrival_us` (vehicle clock).
    pub fn flow(&mut self, s: &FlowSample, arrival_us: u64) {
        self.status.flow.last_sample_us = Some(arrival_us);
        let cfg = self.cfg.sources;
        let dt = s.integration_time_us as f64 * 1e-6;
        let gyro = self.attitude.rate_rad_s().xy() * dt;
        let q = self.attitude.attitude();
        let m = match sources::flow_measurement(&cfg, s, gyro, self.last_range_m, &q, arrival_us) {
            Ok(m) => m,
            Err(p) => {
                self.status.flow.last_problem = Some(p);
                self.status.flow.rejected += 1;
                return;
            }
        };
        if self.frame.is_none() {
            self.horizontal.start(Vector2::zeros(), 0.01, arrival_us);
            self.frame = Some(FrameOrigin::Flow);
        }
        if self
            .fuse_into(FrameOrigin::Flow, &[Some(m)], arrival_us)
            .is_none()
        {
            self.tick_fix_vel = Some((m.value, m.time_us));
        }
    }

    /// The last GPS fix as received, local NED of the home origin.
    pub fn last_gps(&self) -> Option<&PositionFix> {
        self.last_gps.as_ref()
    }

    /// The sources' state.
    pub fn sources(&self) -> &SourcesStatus {
        &self.status
    }

    pub fn source_config(&self) -> &SourceConfig {
        &self.cfg.sources
    }

    /// Which source defined the local frame.
    pub fn frame_origin(&self) -> Option<FrameOrigin> {
        self.frame
    }

    /// Whether a horizontal source was fused within `timeout_s` of `now_us`.
    pub fn position_ok(&self, now_us: u64, timeout_s: f64) -> bool {
        let s = &self.status;
        self.horizontal.started()
            && (s.vision.healthy(now_us, timeout_s)
                || s.gps.healthy(now_us, timeout_s)
                || s.flow.healthy(now_us, timeout_s))
    }

    /// What is missing for a horizontal position, named for a STATUSTEXT: "vision lost",
    /// "no vision, GPS or flow", ...; `None` when the position is good.
    pub fn position_problem(&self, now_us: u64, timeout_s: f64) -> Option<&'static str> {
        if self.position_ok(now_us, timeout_s) {
            return None;
        }
        let c = &self.cfg.sources;
        let s = &self.status;
        let lost = |st: &SourceStatus| st.last_fused_us.is_some() || st.last_sample_us.is_some();
        Some(if c.vision_enabled() && lost(&s.vision) {
            if s.vision.present(now_us, timeout_s) {
                "vision rejected"
            } else {
                "vision lost"
            }
        } else if c.gps_enabled() && lost(&s.gps) {
            if s.gps.present(now_us, timeout_s) {
                "GPS fix not good enough"
            } else {
                "GPS lost"
            }
        } else if c.of_enabled && lost(&s.flow) {
            if s.flow.present(now_us, timeout_s) {
                "flow rejected (quality or height)"
            } else {
                "flow lost"
            }
        } else if !(c.vision_enabled() || c.gps_enabled() || c.of_enabled) {
            "every source disabled (EKF2_EV_CTRL, EKF2_GPS_CTRL, EKF2_OF_CTRL)"
        } else {
            "no vision, GPS or flow"
        })
    }

    /// The estimator's health at `now_us`, counting a source as lost after `timeout_s`
    /// (COM_POS_FS_DELAY), as ESTIMATOR_STATUS reports it.
    pub fn health(&self, now_us: u64, timeout_s: f64) -> EstimatorHealth {
        let fresh = |t: u64| now_us.saturating_sub(t) as f64 * 1e-6 <= timeout_s;
        let ratio = |r: Option<TestRatio>| r.filter(|r| fresh(r.time_us)).map_or(0.0, |r| r.value);
        let attitude = self.converged();
        let horiz = self.position_ok(now_us, timeout_s);
        let gps = &self.status.gps;
        EstimatorHealth {
            attitude,
            horiz,
            horiz_abs: horiz && gps.healthy(now_us, timeout_s),
            vert: self.alt.valid && self.last_range_fused_us.is_some_and(fresh),
            const_pos: attitude && !horiz,
            gps_glitch: ratio(self.gps_pos_ratio) > 1.0,
            vel_ratio: ratio(self.ratios.horiz_vel),
            pos_horiz_ratio: ratio(self.ratios.horiz_pos),
            hagl_ratio: ratio(self.ratios.range),
            pos_horiz_sigma_m: if self.horizontal.started() {
                self.horizontal.pos_sigma_m()
            } else {
                f64::NAN
            },
            pos_vert_sigma_m: self.altitude.pos_sigma_m().unwrap_or(f64::NAN),
        }
    }

    /// The acceleration the position controller plans next (its trajectory's feed-forward,
    /// NED m/s²), or `None` outside a position setpoint. A source without velocity
    /// (VISION_POSITION_ESTIMATE) gives no acceleration of its own, and its positions
    /// differenced twice are too noisy to take gravity from.
    pub fn expect_accel(&mut self, accel_ned_m_s2: Option<Vector3<f64>>) {
        self.motion.set_plan(accel_ned_m_s2.map(|a| a.xy()));
    }

    /// The horizontal filter's accelerometer bias, NED, m/s²: what the attitude-rotated
    /// accelerometer reads beyond the acceleration the fixes show (mostly the estimate's
    /// tilt error times g).
    pub fn accel_bias_ne_m_s2(&self) -> Vector2<f64> {
        self.horizontal.accel_bias_ne_m_s2()
    }

    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.attitude.attitude()
    }

    pub fn rate_rad_s(&self) -> Vector3<f64> {
        self.attitude.rate_rad_s()
    }

    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.attitude.gyro_bias()
    }

    pub fn converged(&self) -> bool {
        self.attitude.converged()
    }

    /// Whether the gyro bias is known well enough to fly on (see `bias_settled`).
    pub fn gyro_bias_settled(&self) -> bool {
        self.attitude.bias_settled()
    }

    /// The last calibrated accelerometer reading: the rotors' specific force, body FRD, m/s².
    pub fn specific_force_body_m_s2(&self) -> Vector3<f64> {
        self.specific_force_body_m_s2
    }

    /// Whether a LIDAR reading has started the altitude filter.
    pub fn altitude_valid(&self) -> bool {
        self.alt.valid
    }

    /// Whether a source has started the horizontal filter.
    pub fn position_valid(&self) -> bool {
        self.horizontal.started()
    }

    /// Height above the ground, m.
    pub fn alt_m(&self) -> f64 {
        self.alt.alt_m
    }

    pub fn pos_ned_m(&self) -> Vector3<f64> {
        let p = self.horizontal.pos_ne_m();
        Vector3::new(p.x, p.y, -self.alt.alt_m)
    }

    pub fn vel_ned_m_s(&self) -> Vector3<f64> {
        let v = self.horizontal.vel_ne_m_s();
        Vector3::new(v.x, v.y, -self.alt.climb_m_s)
    }

    /// One-sigma horizontal position uncertainty, m.
    pub fn pos_sigma_m(&self) -> f64 {
        self.horizontal.pos_sigma_m()
    }

    /// Test-only fault injection: moves the horizontal state by `d_ne_m` unchecked, as a
    /// corrupted or diverged filter would be, past every input check.
    #[cfg(test)]
    pub(crate) fn inject_position_fault(&mut self, d_ne_m: Vector2<f64>) {
        self.horizontal.shift(Observed::Position, d_ne_m);
    }

    /// As [`Self::inject_position_fault`], on the velocity, m/s.
    #[cfg(test)]
    pub(crate) fn inject_velocity_fault(&mut self, d_ne_m_s: Vector2<f64>) {
        self.horizontal.shift(Observed::Velocity, d_ne_m_s);
    }
}

/// Heading of a body→NED attitude, rad.
fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    q.euler_angles().2
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::sources::{FlowSample, VisionSample};

    const IMU: ImuSample = ImuSample {
        gyro_rad_s: Vector3::new(0.0, 0.0, 0.0),
        accel_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
        mag: None,
    };

    fn nav() -> Navigator {
        Navigator::new(NavigatorConfig::from_params(&ParamSet::default()))
    }

    fn vision_at(n: f64, e: f64) -> VisionSample {
        VisionSample {
            pos_m: Vector3::new(n, e, -1.0),
            vel_m_s: None,
            yaw_rad: None,
            pos_var_m2: None,
            vel_var_m2_s2: None,
            yaw_var_rad2: None,
            quality: None,
        }
    }

    /// Pitch error, deg, after a level rest and then 3 s of a 1 m/s² push north, flown as
    /// a multirotor flies it: pitched down 5.8°, its accelerometer reading only thrust.
    fn pitch_error_after_a_move(planned: Option<Vector3<f64>>) -> f64 {
        let mut n = nav();
        let a = 1.0;
        let f = (GRAVITY_M_S2 * GRAVITY_M_S2 + a * a).sqrt();
        let pitch = -(a / GRAVITY_M_S2).atan();
        let mut t = 0;
        for k in 0..3000u64 {
            t = k * 1000;
            n.update(Some(&IMU), Some(1.0), None, 0.001, t);
        }
        for k in 0..3000u64 {
            t += 1000;
            // Tilting over the first 0.1 s, then holding the tilt.
            let rate = if k < 100 { pitch / 0.1 } else { 0.0 };
            let imu = ImuSample {
                gyro_rad_s: Vector3::new(0.0, rate, 0.0),
                accel_m_s2: Vector3::new(0.0, 0.0, -f),
                mag: None,
            };
            n.expect_accel(planned);
            n.update(Some(&imu), Some(1.0), None, 0.001, t);
        }
        (n.attitude().euler_angles().1 - pitch).to_degrees()
    }

    #[test]
    fn a_planned_acceleration_keeps_the_tilt_while_the_vehicle_accelerates() {
        let without = pitch_error_after_a_move(None);
        let with = pitch_error_after_a_move(Some(Vector3::new(1.0, 0.0, 0.0)));
        assert!(
            with.abs() < 0.1,
            "with the planned acceleration: {with:.3}°"
        );
        assert!(
            without.abs() > 10.0 * with.abs(),
            "without it: {without:.3}° against {with:.3}°"
        );
        println!("3 s at 1 m/s²: pitch error {without:.3}° without, {with:.4}° with");
    }

    #[test]
    fn the_tilt_trusts_the_plan_under_a_setpoint() {
        let mut n = nav();
        let mut t = 0;
        let mut tick =
            |n: &mut Navigator, plan: Option<Vector3<f64>>, fix: Option<&PositionFix>| {
                for _ in 0..100 {
                    t += 1000;
                    n.expect_accel(plan);
                    n.update(Some(&IMU), Some(1.0), fix, 0.001, t);
                }
                n.attitude.motion_planned()
            };
        // Vision (no velocity) under a position setpoint: the plan is the motion.
        assert!(tick(&mut n, Some(Vector3::zeros()), None));
        // No setpoint (manual flight): the motion is unknown.
        assert!(!tick(&mut n, None, None));
        // Fixes with velocity under a setpoint: the plan, corrected by what the fixes saw
        // it miss, is on time.
        let fix = PositionFix::default();
        assert!(tick(&mut n, Some(Vector3::zeros()), Some(&fix)));
        // Fixes without a setpoint: their late, differenced acceleration alone.
        assert!(!tick(&mut n, None, Some(&fix)));
    }

    #[test]
    fn vision_starts_the_frame_and_a_later_gps_is_anchored_to_it() {
        let mut n = nav();
        assert_eq!(n.position_problem(0, 1.0), Some("no vision, GPS or flow"));
        let mut t = 0;
        for k in 0..2000u64 {
            t = k * 1000;
            n.update(Some(&IMU), Some(1.0), None, 0.001, t);
            if k % 20 == 0 {
                n.vision(&vision_at(2.0, 1.0), t);
            }
        }
        assert_eq!(n.frame_origin(), Some(FrameOrigin::Vision));
        assert!((n.pos_ned_m().xy() - Vector2::new(2.0, 1.0)).norm() < 0.01);
        // A GPS whose frame is 100 m away is anchored: no jump.
        let fix = PositionFix {
            pos_ned_m: Vector3::new(102.0, -50.0, 0.0),
            ..PositionFix::default()
        };
        for k in 0..500u64 {
            t += 1000;
            n.update(
                Some(&IMU),
                Some(1.0),
                (k % 100 == 0).then_some(&fix),
                0.001,
                t,
            );
        }
        assert!((n.pos_ned_m().xy() - Vector2::new(2.0, 1.0)).norm() < 0.01);
        assert!(n.position_ok(t, 1.0));
        // Vision stops: after COM_POS_FS_DELAY with GPS gone too, it is named.
        t += 2_000_000;
        n.update(Some(&IMU), Some(1.0), None, 0.001, t);
        assert_eq!(n.position_problem(t, 1.0), Some("vision lost"));
    }

    #[test]
    fn flow_alone_starts_a_relative_frame_and_tracks_velocity() {
        let mut n = nav();
        // Moving forward (north) at 0.5 m/s at 1 m: 5 mrad of +y flow per 10 ms.
        let s = FlowSample {
            integration_time_us: 10_000,
            integrated_x_rad: 0.0,
            integrated_y_rad: 0.005,
            integrated_xgyro_rad: f64::NAN,
            integrated_ygyro_rad: f64::NAN,
            quality: 255,
            distance_m: -1.0,
        };
        for k in 0..3000u64 {
            let t = k * 1000;
            n.update(Some(&IMU), Some(1.0), None, 0.001, t);
            if k % 10 == 0 {
                n.flow(&s, t);
            }
        }
        assert_eq!(n.frame_origin(), Some(FrameOrigin::Flow));
        assert!(
            (n.vel_ned_m_s().x - 0.5).abs() < 0.05,
            "{}",
            n.vel_ned_m_s()
        );
        assert!(n.vel_ned_m_s().y.abs() < 0.05);
    }

    #[test]
    fn vision_heading_is_aligned_to_the_vehicle() {
        let mut n = nav();
        // Settle the attitude (no magnetometer: heading 0, relative).
        for k in 0..3000u64 {
            n.update(Some(&IMU), Some(1.0), None, 0.001, k * 1000);
        }
        let yaw0 = n.attitude().euler_angles().2;
        // The vision frame is turned 90°: its x is the vehicle's east, its yaw reads −90°.
        let mut s = vision_at(0.0, 0.0);
        s.yaw_rad = Some(yaw0 - std::f64::consts::FRAC_PI_2);
        let mut t = 3_000_000;
        n.vision(&s, t);
        // Then it walks 1 m along vision y in 2 s, which is 1 m south: (x_v, y_v) turned
        // by +90° is (−y_v, x_v).
        for k in 1..=3000u64 {
            t += 1000;
            n.update(Some(&IMU), Some(1.0), None, 0.001, t);
            if k % 20 == 0 {
                s.pos_m = Vector3::new(0.0, (k as f64 / 2000.0).min(1.0), -1.0);
                n.vision(&s, t);
            }
        }
        let p = n.pos_ned_m().xy();
        assert!((p - Vector2::new(-1.0, 0.0)).norm() < 0.05, "{p}");
    }

    #[test]
    fn health_follows_the_sources_gates_and_timeouts() {
        let mut n = nav();
        let h = n.health(0, 1.0);
        assert!(!(h.attitude || h.horiz || h.vert || h.const_pos || h.gps_glitch));
        assert!(h.pos_horiz_sigma_m.is_nan() && h.pos_vert_sigma_m.is_nan());
        let mut t = 0;
        for k in 0..3000u64 {
            t = k * 1000;
            n.update(Some(&IMU), Some(1.0), None, 0.001, t);
            if k % 20 == 0 {
                n.vision(&vision_at(2.0, 1.0), t);
            }
        }
        let h = n.health(t, 1.0);
        assert!(h.attitude && h.horiz && h.vert, "{h:?}");
        assert!(!(h.horiz_abs || h.const_pos || h.gps_glitch), "{h:?}");
        // Consistent measurements sit well inside their gates; vision gave no velocity.
        assert!((0.0..0.1).contains(&h.pos_horiz_ratio), "{h:?}");
        assert!((0.0..0.1).contains(&h.hagl_ratio), "{h:?}");
        assert_eq!(h.vel_ratio, 0.0);
        assert!(
            h.pos_horiz_sigma_m < 0.1 && h.pos_vert_sigma_m < 0.1,
            "{h:?}"
        );
        // GPS fused beside vision: absolute.
        let fix = |n_m: f64| PositionFix {
            pos_ned_m: Vector3::new(n_m, -50.0, 0.0),
            ..PositionFix::default()
        };
        for k in 0..300u64 {
            t += 1000;
            n.update(
                Some(&IMU),
                Some(1.0),
                (k % 100 == 0).then_some(&fix(102.0)),
                0.001,
                t,
            );
        }
        let h = n.health(t, 1.0);
        assert!(h.horiz_abs && !h.gps_glitch, "{h:?}");
        // A GPS jump of 40 m fails its gate: a glitch, with a ratio above 1.
        t += 1000;
        n.update(Some(&IMU), Some(1.0), Some(&fix(142.0)), 0.001, t);
        let h = n.health(t, 1.0);
        assert!(h.gps_glitch && h.pos_horiz_ratio > 1.0, "{h:?}");
        // A range 2 m off fails the height gate; the last good one is still recent.
        t += 1000;
        n.update(Some(&IMU), Some(3.0), None, 0.001, t);
        let h = n.health(t, 1.0);
        assert!(h.hagl_ratio > 1.0 && h.vert, "{h:?}");
        // Everything stops: after the timeout nothing is current and the position is held.
        for _ in 0..1500 {
            t += 1000;
            n.update(Some(&IMU), None, None, 0.001, t);
        }
        let h = n.health(t, 1.0);
        assert!(h.attitude && h.const_pos, "{h:?}");
        assert!(!(h.horiz || h.horiz_abs || h.vert || h.gps_glitch), "{h:?}");
        assert_eq!(
            (h.vel_ratio, h.pos_horiz_ratio, h.hagl_ratio),
            (0.0, 0.0, 0.0)
        );
    }
}
