//! Sense and estimate: the sanitized sensors into the navigation filter, the receiver
//! frame through its calibration, and each source's last arrival for the safety checks.

use crate::bringup::rc::RcConfig;
use crate::estimator::sources::{FlowSample, VisionSample};
use crate::nav::{Navigator, NavigatorConfig};
use crate::safety::finite::{self, Stage};
use crate::safety::SourceAges;
use crate::types::{RcInput, Sensors};
use params::ParamSet;

/// Vision and flow samples held between two ticks (each source sends at most one or two).
const PENDING_SLOTS: usize = 4;

/// Puts `v` in the first free slot, or over the oldest arrival.
fn push_slot<T: Copy>(slots: &mut [Option<(T, u64)>], v: (T, u64)) {
    let i = slots.iter().position(|s| s.is_none()).unwrap_or_else(|| {
        (0..slots.len())
            .min_by_key(|&i| slots[i].map_or(0, |s| s.1))
            .unwrap_or(0)
    });
    slots[i] = Some(v);
}

pub struct Sensing {
    pub nav: Navigator,
    pub last_imu_us: Option<u64>,
    pub last_lidar_us: Option<u64>,
    pub last_rc_us: Option<u64>,
    pub rc_switch_armed: bool,
    /// The receiver's last frame after calibration and mapping.
    pub last_rc: Option<RcInput>,
    /// The receiver's last frame as it came.
    pub last_rc_raw: Option<RcInput>,
    /// RC set-up (rcmotor): calibration and mapping, the receiver's frame before it.
    pub rc_cfg: RcConfig,
    /// The GPS is averaging its first fixes into home (the position source says so).
    pub home_survey: bool,
    /// Vision and flow samples from the link (arrival µs), fused at the next step; fixed
    /// slots so nothing allocates.
    pending_vision: [Option<(VisionSample, u64)>; PENDING_SLOTS],
    pending_flow: [Option<(FlowSample, u64)>; PENDING_SLOTS],
}

impl Sensing {
    pub fn new(params: &ParamSet) -> Self {
        Sensing {
            nav: Navigator::new(NavigatorConfig::from_params(params)),
            last_imu_us: None,
            last_lidar_us: None,
            last_rc_us: None,
            rc_switch_armed: false,
            last_rc: None,
            last_rc_raw: None,
            rc_cfg: RcConfig::from_params(params),
            home_survey: false,
            pending_vision: [None; PENDING_SLOTS],
            pending_flow: [None; PENDING_SLOTS],
        }
    }

    pub fn vision_sample(&mut self, s: VisionSample, now_us: u64) {
        push_slot(&mut self.pending_vision, (s, now_us));
    }

    pub fn flow_sample(&mut self, s: FlowSample, now_us: u64) {
        push_slot(&mut self.pending_flow, (s, now_us));
    }

    /// Starts the navigation filter again from the sensors.
    pub fn reset_nav(&mut self, params: &ParamSet) {
        self.nav = Navigator::new(NavigatorConfig::from_params(params));
    }

    /// Fuses this tick's sensors; `Some(Stage::Estimator)` when the filter went non-finite
    /// and was started again.
    pub fn update(
        &mut self,
        sensors: &Sensors,
        dt_s: f64,
        now_us: u64,
        params: &ParamSet,
    ) -> Option<Stage> {
        self.nav.update(
            sensors.imu.as_ref(),
            sensors.lidar_range_m,
            sensors.position.as_ref(),
            dt_s,
            now_us,
        );
        for slot in self.pending_vision.iter_mut() {
            if let Some((v, at)) = slot.take() {
                self.nav.vision(&v, at);
            }
        }
        for slot in self.pending_flow.iter_mut() {
            if let Some((f, at)) = slot.take() {
                self.nav.flow(&f, at);
            }
        }
        if sensors.imu.is_some() {
            self.last_imu_us = Some(now_us);
        }
        if sensors.lidar_range_m.is_some() {
            self.last_lidar_us = Some(now_us);
        }
        if let Some(raw) = &sensors.rc {
            // Calibration and mapping first: everything after reads the normalised frame.
            self.last_rc_raw = Some(*raw);
            let rc = &self.rc_cfg.normalise(raw);
            self.last_rc_us = Some(now_us);
            self.rc_switch_armed = rc.switch_armed();
            self.last_rc = Some(*rc);
        }
        if self.nav_finite() {
            return None;
        }
        // A poisoned filter never recovers by itself: start it again from the sensors.
        self.reset_nav(params);
        Some(Stage::Estimator)
    }

    fn nav_finite(&self) -> bool {
        let q = self.nav.attitude();
        q.coords.iter().all(|v| v.is_finite())
            && finite::finite3(&self.nav.rate_rad_s())
            && finite::finite3(&self.nav.pos_ned_m())
            && finite::finite3(&self.nav.vel_ned_m_s())
            && finite::finite3(&self.nav.gyro_bias())
    }

    /// Ages of the sensor sources, for health reporting.
    pub fn ages(&self, now_us: u64) -> SourceAges {
        let age = |t: Option<u64>| t.map(|t| now_us.saturating_sub(t) as f64 * 1e-6);
        SourceAges {
            imu_s: age(self.last_imu_us),
            lidar_s: age(self.last_lidar_us),
            rc_s: age(self.last_rc_us),
            rc_switch_armed: self.rc_switch_armed,
        }
    }
}
