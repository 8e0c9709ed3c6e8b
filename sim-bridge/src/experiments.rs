//! The report's experiments flown in one process: the physics drives `FlightCore::step`
//! every 1 ms with noise and delays on (sensor noise and vibration, the estimator's
//! filters, the 1 ms zero-order hold, 400 Hz ESC latching and the motors' spin-up lag).
//! Tests assert the figures; the `experiments` example prints them and draws the plots.

use crate::{RigidBodyState, Sim, SimConfig};
use autopilot::estimator::magcal::{fit_ellipsoid, MagCalError, MagCalibration};
use autopilot::flight::{Command, FlightCore, Mode, Setpoint};
use autopilot::mission::{Mission, MissionItem, PositionTarget};
use autopilot::nav::{level_calibration, mag_calibration_params};
use nalgebra::{UnitQuaternion, Vector3};
use params::{ParamSet, Vehicle};

/// Control period of the experiments, s (the default 1 kHz loop).
pub const TICK_S: f64 = 0.001;

/// Time on the ground before arming, for the estimator to converge, s.
pub const GROUND_SETTLE_S: f64 = 4.0;

/// The physics and the flight core in lockstep.
pub struct ClosedLoop {
    pub sim: Sim,
    pub core: FlightCore,
}

/// One logged tick: truth and what the controller believed and wanted.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    pub t_s: f64,
    pub truth: RigidBodyState,
    pub est_attitude: UnitQuaternion<f64>,
    pub est_alt_m: f64,
    pub q_ref: UnitQuaternion<f64>,
    pub target: PositionTarget,
    pub motor_pw_us: [f64; 4],
}

impl ClosedLoop {
    /// On the ground at the origin facing `yaw_deg`, with the shipped vehicle and defaults.
    pub fn on_ground(yaw_deg: f64, seed: u64) -> Self {
        Self::with(Vehicle::default(), ParamSet::default(), yaw_deg, seed)
    }

    /// As a user would after installing the vehicle: the magnetometer is calibrated first
    /// (see [`calibrate_magnetometer`]) and its CAL_MAG_* parameters set.
    pub fn with(vehicle: Vehicle, params: ParamSet, yaw_deg: f64, seed: u64) -> Self {
        Self::with_config(
            vehicle,
            params,
            yaw_deg,
            SimConfig {
                seed,
                ..SimConfig::default()
            },
        )
    }

    pub fn with_config(vehicle: Vehicle, params: ParamSet, yaw_deg: f64, cfg: SimConfig) -> Self {
        Self::with_plant(vehicle.clone(), vehicle, params, yaw_deg, cfg)
    }

    /// The flight core believes `model` (its vehicle file) while the physics flies
    /// `plant`: for robustness runs over the vehicle's uncertainty.
    pub fn with_plant(
        plant: Vehicle,
        model: Vehicle,
        mut params: ParamSet,
        yaw_deg: f64,
        cfg: SimConfig,
    ) -> Self {
        let vehicle = plant;
        let cal = calibrate_magnetometer(&vehicle, cfg.seed)
            .expect("calibration samples fit an ellipsoid");
        for (name, value) in mag_calibration_params(&cal)
            .into_iter()
            .chain(level_calibrate(&vehicle, cfg.seed))
        {
            params
                .set(name, value)
                .expect("calibration within the parameter ranges");
        }
        // The in-process position sensor is the vehicle file's: motion-capture grade and
        // on time (SITL's GPS is late and noisier, and the EKF2_GPS_* defaults say so).
        for (name, value) in [
            (params::Param::EKF2_GPS_DELAY, 0.0),
            (
                params::Param::EKF2_GPS_P_NOISE,
                vehicle.sensors.position_noise_m,
            ),
            (
                params::Param::EKF2_GPS_V_NOISE,
                vehicle.sensors.velocity_noise_m_s,
            ),
        ] {
            params
                .set(name, value)
                .expect("the vehicle file's sensor noise within the parameter ranges");
        }
        let mut sim = Sim::new(&vehicle, cfg);
        let state = RigidBodyState {
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
            ..RigidBodyState::default()
        };
        sim.set_state(state);
        let core = FlightCore::new(model, params).expect("default weights solve");
        ClosedLoop { sim, core }
    }

    pub fn now_us(&self) -> u64 {
        self.sim.time_us()
    }

    pub fn tick(&mut self) -> Sample {
        let sensors = self.sim.sensors();
        let now = self.sim.time_us();
        let act = self.core.step(&sensors, now);
        self.sim.set_motor_pw_us(act.motor_pw_us);
        self.sim.advance(TICK_S);
        let tel = self.core.telemetry();
        Sample {
            t_s: self.sim.time_s(),
            truth: *self.sim.truth(),
            est_attitude: tel.attitude,
            est_alt_m: tel.alt_m,
            q_ref: tel.q_ref,
            target: tel.target,
            motor_pw_us: act.motor_pw_us,
        }
    }

    /// Runs `seconds` of ticks, handing each sample to `f`.
    pub fn run(&mut self, seconds: f64, mut f: impl FnMut(&Sample)) {
        let n = (seconds / TICK_S).round() as u64;
        for _ in 0..n {
            let s = self.tick();
            f(&s);
        }
    }

    pub fn command(&mut self, cmd: Command) {
        let now = self.now_us();
        if let Err(e) = self.core.command(cmd.clone(), now) {
            panic!("{cmd:?} refused: {e}");
        }
    }

    /// Lets the estimator settle on the ground, arms, and takes off to `alt_m`, then
    /// holds `settle_s` so the experiment starts from a steady hover.
    pub fn take_off_and_settle(&mut self, alt_m: f64, settle_s: f64) {
        self.run(GROUND_SETTLE_S, |_| {});
        self.command(Command::Arm);
        self.command(Command::Takeoff { alt_m: Some(alt_m) });
        let mut waited = 0.0;
        while self.core.telemetry().mode != Mode::Hold {
            self.run(0.1, |_| {});
            waited += 0.1;
            assert!(waited < 20.0, "take-off did not finish");
        }
        self.run(settle_s, |_| {});
    }
}

/// Who flies an experiment: the physics' vehicle (`plant`), the flight core's vehicle file
/// (`model`) and parameters, and the seed of the sensor noise and turbulence. The
/// experiments' plain functions fly [`Setup::nominal`]; `sim-bridge tune` flies perturbed
/// plants and other weights through the `*_in` variants.
#[derive(Clone, Debug)]
pub struct Setup {
    pub plant: Vehicle,
    pub model: Vehicle,
    pub params: ParamSet,
    pub seed: u64,
    /// Sensor noise and vibration on (the experiments' default).
    pub noise: bool,
}

impl Setup {
    /// The shipped vehicle as both plant and model, default parameters, noise on.
    pub fn nominal(seed: u64) -> Self {
        Setup {
            plant: Vehicle::default(),
            model: Vehicle::default(),
            params: ParamSet::default(),
            seed,
            noise: true,
        }
    }

    /// On the ground at the origin facing `yaw_deg`, calibrated as [`ClosedLoop::with`].
    pub fn closed_loop(&self, yaw_deg: f64) -> ClosedLoop {
        ClosedLoop::with_plant(
            self.plant.clone(),
            self.model.clone(),
            self.params.clone(),
            yaw_deg,
            SimConfig {
                seed: self.seed,
                noise: self.noise,
                ..SimConfig::default()
            },
        )
    }
}

/// Largest pulse over the four motors, µs.
fn peak_pulse_us(pw: &[f64; 4]) -> f64 {
    pw.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// The calibration dance: the vehicle turned through 300 attitudes spread over the sphere,
/// one magnetometer sample at each, fitted with the report's ellipsoid method.
pub fn calibrate_magnetometer(vehicle: &Vehicle, seed: u64) -> Result<MagCalibration, MagCalError> {
    let mut sim = Sim::new(
        vehicle,
        SimConfig {
            seed: seed ^ 0xCA1,
            ..SimConfig::default()
        },
    );
    let mut samples = Vec::new();
    let n = 300;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    for i in 0..n {
        // A Fibonacci lattice of body-z directions, with the heading turning as well.
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let lon = golden * i as f64;
        let axis = Vector3::new(
            (1.0 - z * z).sqrt() * lon.cos(),
            (1.0 - z * z).sqrt() * lon.sin(),
            z,
        );
        let attitude = UnitQuaternion::rotation_between(&Vector3::z(), &axis)
            .unwrap_or_else(UnitQuaternion::identity)
            * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.37 * i as f64);
        sim.set_state(RigidBodyState {
            attitude,
            ..RigidBodyState::hovering_at(100.0)
        });
        // Long enough for one 100 Hz magnetometer sample.
        for _ in 0..10 {
            sim.advance(TICK_S);
            if let Some(m) = sim.sensors().imu.and_then(|imu| imu.mag) {
                samples.push(m);
            }
        }
    }
    fit_ellipsoid(&samples)
}

/// Accelerometer level calibration: 2 s at rest on level ground.
pub fn level_calibrate(vehicle: &Vehicle, seed: u64) -> [(params::Param, f64); 3] {
    let mut sim = Sim::new(
        vehicle,
        SimConfig {
            seed: seed ^ 0x1E7E1,
            ..SimConfig::default()
        },
    );
    let mut samples = Vec::with_capacity(2000);
    for _ in 0..2000 {
        sim.advance(TICK_S);
        if let Some(imu) = sim.sensors().imu {
            samples.push(imu.accel_m_s2);
        }
    }
    level_calibration(&samples).expect("the IMU delivered samples")
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn tilt_rad(q: &UnitQuaternion<f64>) -> f64 {
    (q * Vector3::z()).z.clamp(-1.0, 1.0).acos()
}

#[derive(Clone, Debug)]
pub struct HoverFigures {
    /// RMS of the true tilt from level, deg.
    pub attitude_rms_deg: f64,
    /// RMS of the true altitude about the setpoint, m.
    pub altitude_rms_m: f64,
    /// RMS horizontal distance from the hover point, m.
    pub horizontal_rms_m: f64,
    pub trace: Vec<Sample>,
}

/// Hover at 1 m for `seconds`.
pub fn hover(seconds: f64, seed: u64) -> HoverFigures {
    hover_in(&Setup::nominal(seed), seconds)
}

/// [`hover`] flown by `setup`.
pub fn hover_in(setup: &Setup, seconds: f64) -> HoverFigures {
    let mut cl = setup.closed_loop(0.0);
    cl.take_off_and_settle(1.0, 3.0);
    let hold = cl.core.telemetry().target.pos_ned_m;
    let (mut tilt, mut alt, mut horiz, mut trace) = (vec![], vec![], vec![], vec![]);
    cl.run(seconds, |s| {
        tilt.push(tilt_rad(&s.truth.attitude).to_degrees());
        alt.push(-s.truth.pos_ned_m.z - (-hold.z));
        horiz.push((s.truth.pos_ned_m - hold).xy().norm());
        if trace.len() < 200_000 {
            trace.push(*s);
        }
    });
    HoverFigures {
        attitude_rms_deg: rms(&tilt),
        altitude_rms_m: rms(&alt),
        horizontal_rms_m: rms(&horiz),
        trace,
    }
}

#[derive(Clone, Debug)]
pub struct StepFigures {
    /// 10–90 % rise time, s.
    pub rise_s: f64,
    /// Peak beyond the settled value (mean of the last 0.3 s), % of the step.
    pub overshoot_pct: f64,
    /// The settled value as a fraction of the step.
    pub final_fraction: f64,
    /// Largest motor pulse over the window, µs (1000 off … 2000 full).
    pub peak_pw_us: f64,
    /// (t since step, response) pairs.
    pub response: Vec<(f64, f64)>,
}

fn step_figures(response: Vec<(f64, f64)>, step: f64) -> StepFigures {
    let first = |frac: f64| {
        response
            .iter()
            .find(|(_, y)| *y >= frac * step)
            .map(|p| p.0)
            .unwrap_or(f64::INFINITY)
    };
    let peak = response
        .iter()
        .map(|p| p.1)
        .fold(f64::NEG_INFINITY, f64::max);
    let tail: Vec<f64> = response.iter().rev().take(300).map(|p| p.1).collect();
    let settled = tail.iter().sum::<f64>() / tail.len() as f64;
    StepFigures {
        rise_s: first(0.9) - first(0.1),
        // As MATLAB's stepinfo: peak over the settled value, so a steady offset (reported
        // as `final_fraction`) is not counted as overshoot.
        overshoot_pct: ((peak - settled) / step * 100.0).max(0.0),
        final_fraction: settled / step,
        peak_pw_us: f64::NAN,
        response,
    }
}

/// A 10° pitch-up step from hover at heading `yaw_deg`, attitude held directly with
/// altitude control (the report's fig. 17 experiment).
pub fn pitch_step(yaw_deg: f64, step_deg: f64, seed: u64) -> StepFigures {
    pitch_step_in(&Setup::nominal(seed), yaw_deg, step_deg)
}

/// [`pitch_step`] flown by `setup`.
pub fn pitch_step_in(setup: &Setup, yaw_deg: f64, step_deg: f64) -> StepFigures {
    let mut cl = setup.closed_loop(yaw_deg);
    cl.take_off_and_settle(1.0, 2.0);
    let yaw = yaw_deg.to_radians();
    let heading = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
    let alt_m = -cl.core.telemetry().target.pos_ned_m.z;
    let q_ref = heading * UnitQuaternion::from_euler_angles(0.0, step_deg.to_radians(), 0.0);
    cl.command(Command::Offboard(Setpoint::AttitudeAltitude {
        q_ref,
        alt_m,
    }));
    let mut response = vec![];
    let mut peak = f64::NEG_INFINITY;
    let t0 = cl.sim.time_s();
    cl.run(1.5, |s| {
        // Pitch in the heading frame, so the figure means the same at any yaw.
        let rel = heading.inverse() * s.truth.attitude;
        response.push((s.t_s - t0, rel.euler_angles().1.to_degrees()));
        peak = peak.max(peak_pulse_us(&s.motor_pw_us));
    });
    StepFigures {
        peak_pw_us: peak,
        ..step_figures(response, step_deg)
    }
}

#[derive(Clone, Debug)]
pub struct PositionStepFigures {
    pub north: StepFigures,
    pub up: StepFigures,
    pub max_tilt_deg: f64,
}

/// From hover, a step of the position setpoint to 1 m north and 1 m up (report fig. 15).
/// `noise = false` turns off sensor noise and vibration to show the controller's own shape.
pub fn position_step(yaw_deg: f64, seed: u64, noise: bool) -> PositionStepFigures {
    position_step_in(
        &Setup {
            noise,
            ..Setup::nominal(seed)
        },
        yaw_deg,
    )
}

/// [`position_step`] flown by `setup`.
pub fn position_step_in(setup: &Setup, yaw_deg: f64) -> PositionStepFigures {
    let mut cl = setup.closed_loop(yaw_deg);
    cl.take_off_and_settle(1.0, 2.0);
    let target = cl.core.telemetry().target;
    // Measured from the old setpoint, so a hover offset before the step is not counted.
    let start = target.pos_ned_m;
    let goal = target.pos_ned_m + Vector3::new(1.0, 0.0, -1.0);
    cl.command(Command::Offboard(Setpoint::Position(PositionTarget::hold(
        goal,
        target.yaw_rad,
    ))));
    let t0 = cl.sim.time_s();
    let (mut north, mut up, mut max_tilt) = (vec![], vec![], 0.0f64);
    let mut peak = f64::NEG_INFINITY;
    cl.run(8.0, |s| {
        let d = s.truth.pos_ned_m - start;
        north.push((s.t_s - t0, d.x));
        up.push((s.t_s - t0, -d.z));
        max_tilt = max_tilt.max(tilt_rad(&s.truth.attitude).to_degrees());
        peak = peak.max(peak_pulse_us(&s.motor_pw_us));
    });
    PositionStepFigures {
        north: StepFigures {
            peak_pw_us: peak,
            ..step_figures(north, 1.0)
        },
        up: StepFigures {
            peak_pw_us: peak,
            ..step_figures(up, 1.0)
        },
        max_tilt_deg: max_tilt,
    }
}

#[derive(Clone, Debug)]
pub struct YawFigures {
    /// Heading error after the turn, deg.
    pub final_error_deg: f64,
    /// Largest tilt while turning, deg: the report's controller rang here.
    pub max_tilt_deg: f64,
    /// Time to come within 5° of the target, s.
    pub settle_s: f64,
}

/// From hover facing north, a heading step straight to `yaw_deg` (no setpoint ramp).
pub fn yaw_step(yaw_deg: f64, seed: u64) -> YawFigures {
    yaw_step_in(&Setup::nominal(seed), yaw_deg)
}

/// [`yaw_step`] flown by `setup`.
pub fn yaw_step_in(setup: &Setup, yaw_deg: f64) -> YawFigures {
    let mut cl = setup.closed_loop(0.0);
    cl.take_off_and_settle(1.0, 2.0);
    let target = cl.core.telemetry().target;
    let goal = yaw_deg.to_radians();
    cl.command(Command::Offboard(Setpoint::Position(PositionTarget::hold(
        target.pos_ned_m,
        goal,
    ))));
    let t0 = cl.sim.time_s();
    let (mut max_tilt, mut settle, mut err) = (0.0f64, f64::INFINITY, 0.0);
    let goal_q = UnitQuaternion::from_euler_angles(0.0, 0.0, goal);
    cl.run(8.0, |s| {
        max_tilt = max_tilt.max(tilt_rad(&s.truth.attitude).to_degrees());
        let (_, _, yaw) = s.truth.attitude.euler_angles();
        err = (UnitQuaternion::from_euler_angles(0.0, 0.0, yaw).angle_to(&goal_q)).to_degrees();
        if err < 5.0 && settle.is_infinite() {
            settle = s.t_s - t0;
        } else if err >= 5.0 {
            settle = f64::INFINITY;
        }
    });
    YawFigures {
        final_error_deg: err,
        max_tilt_deg: max_tilt,
        settle_s: settle,
    }
}

#[derive(Clone, Debug)]
pub struct MissionFigures {
    /// Largest |altitude − 0.4 m| during the 2 s hold, m (truth).
    pub hold_max_error_m: f64,
    /// Vertical speed at ground contact, m/s.
    pub touchdown_speed_m_s: f64,
    /// Arm to disarm, s.
    pub duration_s: f64,
    pub disarmed: bool,
    pub trace: Vec<Sample>,
}

/// The report's altitude mission: take off to 0.4 m, hold 2 s, land.
pub fn altitude_mission(seed: u64) -> MissionFigures {
    let mut cl = ClosedLoop::on_ground(0.0, seed);
    cl.run(GROUND_SETTLE_S, |_| {});
    let mission = Mission::new(vec![
        MissionItem::Takeoff { alt_m: 0.4 },
        MissionItem::Hold {
            duration_s: 2.0,
            at: None,
        },
        MissionItem::Land,
    ])
    .expect("valid mission");
    cl.command(Command::SetMission(mission));
    cl.command(Command::Arm);
    cl.command(Command::StartMission);
    let t0 = cl.sim.time_s();
    let (mut hold_err, mut touchdown, mut trace) = (0.0f64, None, vec![]);
    let mut was_airborne = false;
    let mut last_vz = 0.0;
    let mut t_end = None;
    for _ in 0..30_000 {
        let s = cl.tick();
        trace.push(s);
        let tel = cl.core.telemetry();
        if tel.mode == Mode::Mission && tel.mission_current == 1 {
            hold_err = hold_err.max((-s.truth.pos_ned_m.z - 0.4).abs());
        }
        let on_ground = cl.sim.on_ground();
        if was_airborne && on_ground && touchdown.is_none() {
            touchdown = Some(last_vz);
        }
        was_airborne |= !on_ground;
        last_vz = s.truth.vel_ned_m_s.z;
        if !tel.armed {
            t_end = Some(s.t_s);
            break;
        }
    }
    MissionFigures {
        hold_max_error_m: hold_err,
        touchdown_speed_m_s: touchdown.unwrap_or(f64::NAN),
        duration_s: t_end.unwrap_or(f64::NAN) - t0,
        disarmed: t_end.is_some(),
        trace,
    }
}

#[derive(Clone, Debug)]
pub struct GustFigures {
    /// Largest horizontal displacement from the hold point during the gust, m.
    pub max_deviation_m: f64,
    /// Horizontal displacement 5 s after the gust ended, m.
    pub final_deviation_m: f64,
    pub max_tilt_deg: f64,
}

/// A 1−cos gust of `peak_m_s` from the north-east lasting 2 s, while hovering at 1 m.
pub fn gust(peak_m_s: f64, seed: u64) -> GustFigures {
    gust_in(&Setup::nominal(seed), peak_m_s)
}

/// [`gust`] flown by `setup`.
pub fn gust_in(setup: &Setup, peak_m_s: f64) -> GustFigures {
    let mut cl = setup.closed_loop(0.0);
    cl.take_off_and_settle(1.0, 2.0);
    let hold = cl.core.telemetry().target.pos_ned_m;
    let start = cl.sim.time_s();
    let dir = Vector3::new(1.0, 1.0, 0.0).normalize();
    cl.sim.wind_mut().add_gust(dir * peak_m_s, start + 0.5, 2.0);
    let (mut max_dev, mut max_tilt) = (0.0f64, 0.0f64);
    cl.run(2.5, |s| {
        max_dev = max_dev.max((s.truth.pos_ned_m - hold).xy().norm());
        max_tilt = max_tilt.max(tilt_rad(&s.truth.attitude).to_degrees());
    });
    cl.run(5.0, |_| {});
    let final_dev = (cl.sim.truth().pos_ned_m - hold).xy().norm();
    GustFigures {
        max_deviation_m: max_dev,
        final_deviation_m: final_dev,
        max_tilt_deg: max_tilt,
    }
}
