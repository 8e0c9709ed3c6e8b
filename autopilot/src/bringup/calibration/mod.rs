//! Sensor calibration as pure state machines (PX4's commander calibrations): gyro offsets,
//! board level, six-orientation accelerometer, and the report's magnetometer ellipsoid fit
//! over a rotation with its sphere coverage. [`Calibration::feed`] takes each raw IMU
//! sample from `FlightCore::step` and allocates nothing (the mag buffer is reserved when
//! the calibration starts); [`Calibration::finish`] runs outside the tick, fits, checks and
//! returns the CAL_* values to write. The `[cal]` texts are `link_protocol::calibration`'s.

pub mod accel;
pub mod gyro;
pub mod level;
pub mod mag;
mod still;

pub use link_protocol::calibration::{CalFailure, CalKind, Side};

use crate::types::ImuSample;
use params::{Param, ParamSet};

/// The most CAL_* values one calibration writes.
pub const MAX_VALUES: usize = 10;

/// The values a successful calibration writes, fixed-size so the tick never allocates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalValues {
    buf: [(Param, f64); MAX_VALUES],
    len: usize,
}

impl CalValues {
    pub fn new() -> Self {
        CalValues {
            buf: [(Param::CAL_TIMEOUT, 0.0); MAX_VALUES],
            len: 0,
        }
    }

    pub fn push(&mut self, p: Param, v: f64) {
        assert!(self.len < MAX_VALUES, "more than MAX_VALUES results");
        self.buf[self.len] = (p, v);
        self.len += 1;
    }

    pub fn as_slice(&self) -> &[(Param, f64)] {
        &self.buf[..self.len]
    }
}

impl Default for CalValues {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> From<[(Param, f64); N]> for CalValues {
    fn from(a: [(Param, f64); N]) -> Self {
        let mut v = CalValues::new();
        a.into_iter().for_each(|(p, x)| v.push(p, x));
        v
    }
}

/// Progress the tick reports; the link turns them into `[cal]` STATUSTEXT.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalEvent {
    Progress(u8),
    OrientationDetected(Side),
    SideDone(Side),
}

const OUTBOX_LEN: usize = 16;

/// A small fixed queue of events between the tick and the link; a full queue drops the
/// oldest progress (the next one supersedes it anyway).
#[derive(Clone, Copy, Debug)]
struct Outbox {
    buf: [CalEvent; OUTBOX_LEN],
    len: usize,
}

impl Outbox {
    fn push(&mut self, e: CalEvent) {
        if self.len == OUTBOX_LEN {
            self.buf.copy_within(1.., 0);
            self.len -= 1;
        }
        self.buf[self.len] = e;
        self.len += 1;
    }

    fn pop(&mut self) -> Option<CalEvent> {
        (self.len > 0).then(|| {
            let e = self.buf[0];
            self.buf.copy_within(1..self.len, 0);
            self.len -= 1;
            e
        })
    }
}

/// What a machine says after a sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Step {
    Running,
    /// Enough data: [`Calibration::finish`] computes the result.
    Collected,
    Failed(CalFailure),
}

/// The parameters a calibration starts from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalConfig {
    pub timeout_s: f64,
    /// CAL_ACC_*OFF now (level measures the tilt after them).
    pub accel_offset_m_s2: nalgebra::Vector3<f64>,
}

impl CalConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        CalConfig {
            timeout_s: p.get(Param::CAL_TIMEOUT),
            accel_offset_m_s2: nalgebra::Vector3::new(
                p.get(Param::CAL_ACC_XOFF),
                p.get(Param::CAL_ACC_YOFF),
                p.get(Param::CAL_ACC_ZOFF),
            ),
        }
    }
}

#[derive(Clone, Debug)]
enum Machine {
    Gyro(gyro::GyroCal),
    Level(level::LevelCal),
    Accel(accel::AccelCal),
    Mag(mag::MagCal),
}

/// One running calibration.
#[derive(Clone, Debug)]
pub struct Calibration {
    kind: CalKind,
    cfg: CalConfig,
    machine: Machine,
    started_us: Option<u64>,
    status: Step,
    outbox: Outbox,
    last_progress: Option<u8>,
}

/// The device id written to CAL_*_ID: the IMU this vehicle has (MPU-9250's WHO_AM_I,
/// 0x71), so a nonzero id says "calibrated".
pub const DEVICE_ID: f64 = 0x71 as f64;

impl Calibration {
    /// Allocates what the kind needs (the mag sample buffer) here, outside the tick.
    pub fn new(kind: CalKind, cfg: CalConfig) -> Self {
        let machine = match kind {
            CalKind::Gyro => Machine::Gyro(gyro::GyroCal::new()),
            CalKind::Level => Machine::Level(level::LevelCal::new(cfg.accel_offset_m_s2)),
            CalKind::Accel => Machine::Accel(accel::AccelCal::new()),
            CalKind::Mag => Machine::Mag(mag::MagCal::new()),
        };
        Calibration {
            kind,
            cfg,
            machine,
            started_us: None,
            status: Step::Running,
            outbox: Outbox {
                buf: [CalEvent::Progress(0); OUTBOX_LEN],
                len: 0,
            },
            last_progress: None,
        }
    }

    pub fn kind(&self) -> CalKind {
        self.kind
    }

    /// Still collecting samples.
    pub fn running(&self) -> bool {
        self.status == Step::Running
    }

    /// One tick: the raw IMU sample (sensor frame, before any CAL_* correction) if one
    /// came, and the time. Allocation-free.
    pub fn feed(&mut self, imu: Option<&ImuSample>, now_us: u64) {
        if self.status != Step::Running {
            return;
        }
        let t0 = *self.started_us.get_or_insert(now_us);
        let elapsed_s = now_us.saturating_sub(t0) as f64 * 1e-6;
        let mut events = [None; 2];
        if let Some(imu) = imu {
            self.status = match &mut self.machine {
                Machine::Gyro(m) => m.feed(imu),
                Machine::Level(m) => m.feed(imu),
                Machine::Accel(m) => m.feed(imu, &mut events),
                Machine::Mag(m) => m.feed(imu),
            };
        }
        for e in events.into_iter().flatten() {
            self.outbox.push(e);
        }
        let progress = match &self.machine {
            Machine::Gyro(m) => m.progress(),
            Machine::Level(m) => m.progress(),
            Machine::Accel(m) => m.progress(),
            Machine::Mag(m) => m.progress(),
        };
        // PX4 steps its progress; every 5 % is enough for a bar and keeps the link quiet.
        let stepped = progress / 5 * 5;
        if self.last_progress != Some(stepped) {
            self.last_progress = Some(stepped);
            self.outbox.push(CalEvent::Progress(stepped));
        }
        if self.status == Step::Running && elapsed_s > self.cfg.timeout_s {
            self.status = Step::Failed(match &self.machine {
                // Enough of the sphere by the deadline: fit what there is.
                Machine::Mag(m) if m.enough() => {
                    self.status = Step::Collected;
                    return;
                }
                Machine::Mag(m) => m.timeout_failure(),
                Machine::Gyro(m) if m.moved() => CalFailure::Motion(CalKind::Gyro),
                Machine::Level(m) if m.moved() => CalFailure::Motion(CalKind::Level),
                _ if imu.is_none() && progress == 0 => CalFailure::NoSamples(self.kind),
                _ => CalFailure::Timeout {
                    kind: self.kind,
                    after_s: self.cfg.timeout_s,
                },
            });
        }
    }

    /// The next event for the link.
    pub fn pop_event(&mut self) -> Option<CalEvent> {
        self.outbox.pop()
    }

    /// Once collection has ended: the values to write, or why not. `None` while running.
    /// The mag fit runs here, outside the tick.
    pub fn finish(&self) -> Option<Result<CalValues, CalFailure>> {
        match self.status {
            Step::Running => None,
            Step::Failed(f) => Some(Err(f)),
            Step::Collected => Some(match &self.machine {
                Machine::Gyro(m) => m.result(),
                Machine::Level(m) => m.result(),
                Machine::Accel(m) => m.result(),
                Machine::Mag(m) => m.result(),
            }),
        }
    }
}

/// Whether each sensor has a calibration (CAL_*_ID nonzero); names for the pre-arm text.
pub fn uncalibrated(p: &ParamSet) -> impl Iterator<Item = &'static str> + '_ {
    [
        (Param::CAL_GYRO_ID, "Preflight Fail: Gyro not calibrated"),
        (
            Param::CAL_ACC_ID,
            "Preflight Fail: Accelerometer not calibrated",
        ),
        (
            Param::CAL_MAG_ID,
            "Preflight Fail: Magnetometer not calibrated",
        ),
    ]
    .into_iter()
    .filter(|(id, _)| p.get(*id) == 0.0)
    .map(|(_, text)| text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn still(accel: Vector3<f64>) -> ImuSample {
        ImuSample {
            gyro_rad_s: Vector3::new(0.01, -0.02, 0.005),
            accel_m_s2: accel,
            mag: None,
        }
    }

    #[test]
    fn a_gyro_calibration_reports_progress_and_finishes_with_the_mean() {
        let mut c = Calibration::new(CalKind::Gyro, CalConfig::from_params(&ParamSet::default()));
        let mut progress = vec![];
        let mut t = 0;
        while c.running() {
            c.feed(Some(&still(Vector3::new(0.0, 0.0, -9.8))), t);
            t += 1000;
            while let Some(e) = c.pop_event() {
                if let CalEvent::Progress(n) = e {
                    progress.push(n)
                }
            }
            assert!(t < 10_000_000);
        }
        assert_eq!(progress.first(), Some(&0));
        assert_eq!(progress.last(), Some(&100));
        assert!(progress.windows(2).all(|w| w[0] < w[1]), "{progress:?}");
        let v = c.finish().unwrap().unwrap();
        let get = |p| v.as_slice().iter().find(|(q, _)| *q == p).unwrap().1;
        assert!((get(Param::CAL_GYRO_XOFF) - 0.01).abs() < 1e-12);
        assert!((get(Param::CAL_GYRO_YOFF) + 0.02).abs() < 1e-12);
        assert_eq!(get(Param::CAL_GYRO_ID), DEVICE_ID);
    }

    #[test]
    fn a_calibration_without_samples_times_out_naming_itself() {
        let mut p = ParamSet::default();
        p.set(Param::CAL_TIMEOUT, 10.0).unwrap();
        let mut c = Calibration::new(CalKind::Accel, CalConfig::from_params(&p));
        for ms in 0..=10_001u64 {
            c.feed(None, ms * 1000);
        }
        assert_eq!(c.finish(), Some(Err(CalFailure::NoSamples(CalKind::Accel))));
        // Held level the whole time: one side of six, then the timeout.
        let mut c = Calibration::new(CalKind::Accel, CalConfig::from_params(&p));
        for ms in 0..=10_001u64 {
            c.feed(Some(&still(Vector3::new(0.0, 0.0, -9.8))), ms * 1000);
        }
        assert_eq!(
            c.finish(),
            Some(Err(CalFailure::Timeout {
                kind: CalKind::Accel,
                after_s: 10.0
            }))
        );
    }

    #[test]
    fn uncalibrated_sensors_are_named() {
        let mut p = ParamSet::default();
        assert_eq!(uncalibrated(&p).count(), 3);
        p.set(Param::CAL_GYRO_ID, DEVICE_ID).unwrap();
        p.set(Param::CAL_ACC_ID, DEVICE_ID).unwrap();
        assert_eq!(
            uncalibrated(&p).collect::<Vec<_>>(),
            ["Preflight Fail: Magnetometer not calibrated"]
        );
    }

    #[test]
    fn the_outbox_keeps_the_newest_when_full() {
        let mut c = Calibration::new(CalKind::Gyro, CalConfig::from_params(&ParamSet::default()));
        for i in 0..40u8 {
            c.outbox.push(CalEvent::Progress(i));
        }
        let got: Vec<_> = std::iter::from_fn(|| c.pop_event()).collect();
        assert_eq!(got.len(), OUTBOX_LEN);
        assert_eq!(got.last(), Some(&CalEvent::Progress(39)));
    }
}
