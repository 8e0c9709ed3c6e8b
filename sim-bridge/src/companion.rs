//! The horizontal position sources as the real ones arrive (`--position`):
//! - vision / motion capture: VISION_POSITION_ESTIMATE at 30-120 Hz, 20-50 ms late, with
//!   millimetre noise, sent over the vehicle's MAVLink port as a companion computer would;
//! - optical flow: OPTICAL_FLOW_RAD at 100 Hz (10 ms integrals, no gyro: a PMW3901),
//!   with quality from the floor's texture and the height, over the same port;
//! - GPS: the HIL_GPS fix, 100-200 ms late, with a slow Gauss-Markov drift.
//!
//! Each model takes the truth at the measurement instant and returns messages stamped for
//! the instant they are due to leave; [`Outbox`] holds them until then.

use crate::rigid_body::RigidBodyState;
use autopilot::estimator::sources::GpsQuality;
use autopilot::PositionFix;
use mavlink::dialects::common::*;
use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use std::collections::VecDeque;

/// `--position` and the sources' models.
#[derive(clap::Args, Debug, Clone)]
pub struct SourceArgs {
    /// Horizontal position sources, comma separated: gps, vision, flow, none.
    #[arg(long, default_value = "gps", value_name = "LIST")]
    pub position: String,
    /// Vision rate, Hz.
    #[arg(long, default_value_t = 50.0, value_name = "HZ")]
    pub vision_rate_hz: f64,
    /// Vision latency from the measurement to its arrival, ms.
    #[arg(long, default_value_t = 30.0, value_name = "MS")]
    pub vision_latency_ms: f64,
    /// Vision position noise, one sigma, m.
    #[arg(long, default_value_t = 0.003, value_name = "M")]
    pub vision_noise_m: f64,
    /// Floor texture for the flow sensor, 0 (blank) to 255 (rich).
    #[arg(long, default_value_t = 200.0, value_name = "Q")]
    pub flow_texture: f64,
    /// GPS latency, ms.
    #[arg(long, default_value_t = 110.0, value_name = "MS")]
    pub gps_latency_ms: f64,
    /// GPS slow drift (first-order Gauss-Markov), one sigma, m; e.g. 0.5 for a real
    /// receiver's wander. Off by default so the other SITL tests keep their cm-level hold.
    #[arg(long, default_value_t = 0.0, value_name = "M")]
    pub gps_drift_m: f64,
    /// Correlation time of the GPS drift, s.
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    pub gps_drift_tau_s: f64,
    /// Where the companion's vision and flow go: the autopilot's MAVLink port.
    #[arg(long, default_value = "127.0.0.1:14580", value_name = "HOST:PORT")]
    pub companion_to: String,
}

/// Which sources fly.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Selection {
    pub gps: bool,
    pub vision: bool,
    pub flow: bool,
}

impl Selection {
    pub fn parse(s: &str) -> Result<Self, String> {
        let mut sel = Selection::default();
        for w in s.split(',').map(str::trim) {
            match w {
                "gps" => sel.gps = true,
                "vision" => sel.vision = true,
                "flow" => sel.flow = true,
                "none" => {}
                _ => {
                    return Err(format!(
                        "--position takes gps, vision, flow or none (comma separated), not {w:?}"
                    ))
                }
            }
        }
        Ok(sel)
    }
}

/// Messages waiting for their departure time, µs of simulated time.
#[derive(Default)]
pub struct Outbox {
    queue: VecDeque<(u64, MavMessage)>,
}

impl Outbox {
    pub fn push(&mut self, due_us: u64, m: MavMessage) {
        // Latencies are fixed per source, so each source's messages stay in order; sort
        // in by time so sources with different latencies interleave correctly.
        let i = self.queue.partition_point(|(t, _)| *t <= due_us);
        self.queue.insert(i, (due_us, m));
    }

    /// Takes the messages due by `now_us`.
    pub fn due(&mut self, now_us: u64, out: &mut Vec<MavMessage>) {
        while self.queue.front().is_some_and(|(t, _)| *t <= now_us) {
            out.push(self.queue.pop_front().expect("front exists").1);
        }
    }
}

fn ms_us(ms: f64) -> u64 {
    (ms * 1e3).round().max(0.0) as u64
}

/// When a periodic companion sensor samples, and when its samples arrive.
struct Cadence {
    period_us: u64,
    latency_us: u64,
    next_us: u64,
}

impl Cadence {
    fn new(period_us: u64, latency_us: u64) -> Self {
        Cadence {
            period_us,
            latency_us,
            next_us: 0,
        }
    }

    /// When a sample taken at `now_us` arrives, if one is due; schedules the next.
    fn due(&mut self, now_us: u64) -> Option<u64> {
        if now_us < self.next_us {
            return None;
        }
        self.next_us = now_us + self.period_us;
        Some(now_us + self.latency_us)
    }
}

/// Vision / motion capture: the true position and heading with white noise.
pub struct VisionModel {
    cadence: Cadence,
    noise_m: f64,
    rng: StdRng,
}

impl VisionModel {
    pub fn new(rate_hz: f64, latency_ms: f64, noise_m: f64, seed: u64) -> Self {
        VisionModel {
            cadence: Cadence::new((1e6 / rate_hz.clamp(1.0, 1000.0)) as u64, ms_us(latency_ms)),
            noise_m,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// A sample due at `now_us`, if one is, and when it arrives.
    pub fn sample(&mut self, now_us: u64, truth: &RigidBodyState) -> Option<(u64, MavMessage)> {
        let arrives_us = self.cadence.due(now_us)?;
        let mut n = || -> f64 { self.rng.sample(StandardNormal) };
        let p = truth.pos_ned_m;
        let (roll, pitch, yaw) = truth.attitude.euler_angles();
        let var = (self.noise_m * self.noise_m) as f32;
        let mut covariance = [0.0f32; 21];
        covariance[0] = var;
        covariance[6] = var;
        covariance[11] = var;
        covariance[15] = 1e-4;
        covariance[18] = 1e-4;
        covariance[20] = 1e-4;
        let msg = MavMessage::VISION_POSITION_ESTIMATE(VISION_POSITION_ESTIMATE_DATA {
            usec: now_us,
            x: (p.x + self.noise_m * n()) as f32,
            y: (p.y + self.noise_m * n()) as f32,
            z: (p.z + self.noise_m * n()) as f32,
            roll: roll as f32,
            pitch: pitch as f32,
            yaw: (yaw + 0.01 * n()) as f32,
            covariance,
            reset_counter: 0,
        });
        Some((arrives_us, msg))
    }
}

/// Flow quality over a floor of `texture` (0-255) at `height_m`: the PMW3901 sees less
/// detail as it climbs, and none beyond ~4 m.
pub fn flow_quality(texture: f64, height_m: f64) -> u8 {
    let fade = (1.0 - (height_m - 2.0).max(0.0) / 2.5).clamp(0.0, 1.0);
    (texture * fade).round().clamp(0.0, 255.0) as u8
}

/// Optical flow: the true body velocity over the range, plus the body rotation, with
/// noise that grows as the quality falls.
pub struct FlowModel {
    cadence: Cadence,
    texture: f64,
    rng: StdRng,
}

/// Flow noise at full quality, rad/s.
const FLOW_NOISE_RAD_S: f64 = 0.02;

impl FlowModel {
    pub fn new(texture: f64, seed: u64) -> Self {
        FlowModel {
            cadence: Cadence::new(10_000, 15_000),
            texture,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn sample(&mut self, now_us: u64, truth: &RigidBodyState) -> Option<(u64, MavMessage)> {
        let arrives_us = self.cadence.due(now_us)?;
        let dt = self.cadence.period_us as f64 * 1e-6;
        let v_body = truth.attitude.inverse() * truth.vel_ned_m_s;
        let cos_tilt = (truth.attitude * Vector3::z()).z;
        let height = (-truth.pos_ned_m.z).max(0.0);
        let range = if cos_tilt > 0.3 {
            height / cos_tilt
        } else {
            f64::INFINITY
        };
        let quality = flow_quality(self.texture, height);
        let w = truth.rate_rad_s;
        // Sensor conventions (OPTICAL_FLOW_RAD): rotation about an axis is positive flow
        // about it; motion along +x is +y flow, along +y is −x flow.
        let noise = FLOW_NOISE_RAD_S * (1.0 + (255.0 - quality as f64) / 255.0);
        let mut n = || -> f64 { self.rng.sample::<f64, _>(StandardNormal) * noise };
        let r = range.max(0.05);
        let flow = Vector2::new(w.x - v_body.y / r + n(), w.y + v_body.x / r + n()) * dt;
        let msg = MavMessage::OPTICAL_FLOW_RAD(OPTICAL_FLOW_RAD_DATA {
            time_usec: now_us,
            integration_time_us: self.cadence.period_us as u32,
            integrated_x: flow.x as f32,
            integrated_y: flow.y as f32,
            // A PMW3901 has no gyro: the autopilot uses its own.
            integrated_xgyro: f32::NAN,
            integrated_ygyro: f32::NAN,
            integrated_zgyro: f32::NAN,
            time_delta_distance_us: 0,
            distance: -1.0,
            temperature: 2500,
            sensor_id: 0,
            quality,
        });
        Some((arrives_us, msg))
    }
}

/// GPS: the sensor model's fix plus a first-order Gauss-Markov drift, held back by the
/// receiver's latency. Each fix reports its accuracy (eph/epv) as a receiver does: the
/// white noise and the drift together, one sigma per axis.
pub struct GpsModel {
    latency_us: u64,
    /// One-sigma accuracy reported with each fix, m.
    accuracy_m: f64,
    drift_sigma_m: f64,
    tau_s: f64,
    drift_m: Vector2<f64>,
    last_us: Option<u64>,
    queue: VecDeque<(u64, PositionFix)>,
    rng: StdRng,
}

impl GpsModel {
    /// `white_sigma_m`: the position sensor's own noise (the vehicle file's).
    pub fn new(
        latency_ms: f64,
        white_sigma_m: f64,
        drift_sigma_m: f64,
        tau_s: f64,
        seed: u64,
    ) -> Self {
        GpsModel {
            latency_us: ms_us(latency_ms),
            accuracy_m: white_sigma_m.hypot(drift_sigma_m),
            drift_sigma_m,
            tau_s: tau_s.max(1e-3),
            drift_m: Vector2::zeros(),
            last_us: None,
            queue: VecDeque::new(),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// The drift now, m.
    pub fn drift_m(&self) -> Vector2<f64> {
        self.drift_m
    }

    /// Takes this step's fix (if any) and returns the one leaving the receiver now.
    pub fn step(&mut self, now_us: u64, fix: Option<PositionFix>) -> Option<PositionFix> {
        if let Some(mut f) = fix {
            let dt = self
                .last_us
                .map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
            self.last_us = Some(now_us);
            // Exact discretisation: x' = a x + σ √(1 − a²) w.
            let a = (-dt / self.tau_s).exp();
            let k = self.drift_sigma_m * (1.0 - a * a).sqrt();
            let w = Vector2::new(
                self.rng.sample::<f64, _>(StandardNormal),
                self.rng.sample::<f64, _>(StandardNormal),
            );
            self.drift_m = self.drift_m * a + w * k;
            f.pos_ned_m.x += self.drift_m.x;
            f.pos_ned_m.y += self.drift_m.y;
            f.quality = Some(GpsQuality {
                fix_type: 3,
                satellites: 12,
                eph_m: self.accuracy_m,
                epv_m: self.accuracy_m,
            });
            self.queue.push_back((now_us + self.latency_us, f));
        }
        let mut out = None;
        while self.queue.front().is_some_and(|(t, _)| *t <= now_us) {
            out = self.queue.pop_front().map(|x| x.1);
        }
        out
    }
}

/// Every source together: the GPS fix for HIL_GPS comes back, vision and flow leave over
/// UDP to the autopilot's MAVLink port as from a companion (system 1, component 197).
pub struct Companion {
    sel: Selection,
    vision: VisionModel,
    flow: FlowModel,
    gps: GpsModel,
    outbox: Outbox,
    socket: Option<std::net::UdpSocket>,
    seq: u8,
    buf: Vec<u8>,
    out: Vec<MavMessage>,
}

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
const COMPANION_COMPONENT: u8 = 197;

impl Companion {
    /// `gps_noise_m`: the vehicle file's position-sensor noise, which the GPS carries.
    pub fn new(args: &SourceArgs, seed: u64, gps_noise_m: f64) -> Result<Self, String> {
        let sel = Selection::parse(&args.position)?;
        if !(30.0..=120.0).contains(&args.vision_rate_hz) {
            return Err(format!(
                "--vision-rate-hz must be within 30..=120, not {}",
                args.vision_rate_hz
            ));
        }
        let socket = if sel.vision || sel.flow {
            let s = std::net::UdpSocket::bind("127.0.0.1:0")
                .map_err(|e| format!("companion socket: {e}"))?;
            s.connect(&args.companion_to)
                .map_err(|e| format!("--companion-to {}: {e}", args.companion_to))?;
            s.set_nonblocking(true)
                .map_err(|e| format!("companion socket: {e}"))?;
            Some(s)
        } else {
            None
        };
        let sub = |k: u64| seed ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03);
        Ok(Companion {
            sel,
            vision: VisionModel::new(
                args.vision_rate_hz,
                args.vision_latency_ms,
                args.vision_noise_m,
                sub(11),
            ),
            flow: FlowModel::new(args.flow_texture, sub(12)),
            gps: GpsModel::new(
                args.gps_latency_ms,
                gps_noise_m,
                args.gps_drift_m,
                args.gps_drift_tau_s,
                sub(13),
            ),
            outbox: Outbox::default(),
            socket,
            seq: 0,
            buf: Vec::with_capacity(300),
            out: Vec::new(),
        })
    }

    pub fn selection(&self) -> Selection {
        self.sel
    }

    /// One simulator step at `now_us`: samples what is due, sends what has arrived, and
    /// returns the GPS fix leaving the receiver now (the caller sends it as HIL_GPS).
    pub fn step(
        &mut self,
        now_us: u64,
        truth: &RigidBodyState,
        faults: &crate::sensors::Faults,
        fix: Option<PositionFix>,
    ) -> Option<PositionFix> {
        if self.sel.vision && !faults.vision_lost {
            if let Some((at, m)) = self.vision.sample(now_us, truth) {
                self.outbox.push(at, m);
            }
        }
        if self.sel.flow && !faults.flow_lost {
            if let Some((at, m)) = self.flow.sample(now_us, truth) {
                self.outbox.push(at, m);
            }
        }
        self.out.clear();
        self.outbox.due(now_us, &mut self.out);
        if let Some(sock) = &self.socket {
            for m in &self.out {
                self.buf.clear();
                let header = mavlink::MavHeader {
                    system_id: 1,
                    component_id: COMPANION_COMPONENT,
                    sequence: self.seq,
                };
                self.seq = self.seq.wrapping_add(1);
                if mavlink::write_v2_msg(&mut self.buf, header, m).is_ok() {
                    // Nobody listening yet (the autopilot is starting) loses the sample, as
                    // a real link would.
                    let _ = sock.send(&self.buf);
                }
            }
        }
        if self.sel.gps {
            self.gps.step(now_us, fix)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn selection_parses_and_names_bad_words() {
        assert_eq!(
            Selection::parse("gps,vision").unwrap(),
            Selection {
                gps: true,
                vision: true,
                flow: false
            }
        );
        assert_eq!(Selection::parse("none").unwrap(), Selection::default());
        assert!(Selection::parse("lidar").unwrap_err().contains("lidar"));
    }

    #[test]
    fn outbox_releases_in_time_order() {
        let mut o = Outbox::default();
        let hb = |n: u32| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: n,
                ..HEARTBEAT_DATA::DEFAULT
            })
        };
        o.push(50, hb(2));
        o.push(20, hb(1));
        let mut out = Vec::new();
        o.due(10, &mut out);
        assert!(out.is_empty());
        o.due(60, &mut out);
        let modes: Vec<u32> = out
            .iter()
            .map(|m| match m {
                MavMessage::HEARTBEAT(h) => h.custom_mode,
                _ => 0,
            })
            .collect();
        assert_eq!(modes, vec![1, 2]);
    }

    #[test]
    fn vision_arrives_late_at_its_rate() {
        let mut v = VisionModel::new(50.0, 30.0, 0.0, 1);
        let truth = RigidBodyState {
            pos_ned_m: Vector3::new(1.0, 2.0, -1.0),
            ..RigidBodyState::default()
        };
        let (at, m) = v.sample(0, &truth).unwrap();
        assert_eq!(at, 30_000);
        assert!(v.sample(10_000, &truth).is_none());
        assert!(v.sample(20_000, &truth).is_some());
        match m {
            MavMessage::VISION_POSITION_ESTIMATE(p) => {
                assert_eq!((p.x, p.y, p.usec), (1.0, 2.0, 0));
            }
            _ => panic!(),
        }
    }

    #[test]
    fn flow_sees_forward_motion_and_rotation() {
        let mut f = FlowModel::new(255.0, 1);
        let truth = RigidBodyState {
            pos_ned_m: Vector3::new(0.0, 0.0, -2.0),
            vel_ned_m_s: Vector3::new(0.0, 1.0, 0.0),
            // Facing east: east is forward.
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            rate_rad_s: Vector3::zeros(),
        };
        let (_, m) = f.sample(0, &truth).unwrap();
        match m {
            MavMessage::OPTICAL_FLOW_RAD(o) => {
                // 1 m/s forward at 2 m: 0.5 rad/s about y, 5 mrad in 10 ms (noise 0.2 mrad).
                assert!((o.integrated_y - 0.005).abs() < 0.001, "{}", o.integrated_y);
                assert!(o.integrated_x.abs() < 0.001);
                assert_eq!(o.quality, 255);
            }
            _ => panic!(),
        }
        assert_eq!(flow_quality(200.0, 1.0), 200);
        assert_eq!(flow_quality(200.0, 5.0), 0);
    }

    #[test]
    fn gps_is_late_and_drifts_slowly() {
        let mut g = GpsModel::new(110.0, 0.02, 0.3, 60.0, 3);
        let fix = PositionFix::default();
        let mut got = Vec::new();
        for k in 0..6000u64 {
            let t = k * 10_000; // 100 Hz steps, a fix every 100 ms
            let f = (k % 10 == 0).then_some(fix);
            if let Some(out) = g.step(t, f) {
                got.push((t, out));
            }
        }
        // The first fix (taken at 0) leaves at 110 ms, at the next step at or after it.
        assert_eq!(got[0].0, 110_000);
        // Drift: bounded, and slow (consecutive fixes within centimetres: 1.7 cm σ a step).
        let max = got
            .iter()
            .map(|(_, f)| f.pos_ned_m.xy().norm())
            .fold(0.0, f64::max);
        assert!(max > 0.02 && max < 1.5, "{max}");
        let step = got
            .windows(2)
            .map(|w| (w[1].1.pos_ned_m - w[0].1.pos_ned_m).norm())
            .fold(0.0, f64::max);
        assert!(step < 0.1, "{step}");
        // Each fix says how good it is: the white noise and the drift, one sigma.
        let q = got[0].1.quality.expect("a fix reports its accuracy");
        assert!((q.eph_m - 0.02f64.hypot(0.3)).abs() < 1e-12, "{q:?}");
        assert_eq!((q.fix_type, q.epv_m), (3, q.eph_m));
    }
}
