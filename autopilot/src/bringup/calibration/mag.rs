//! Magnetometer hard and soft iron (the report's ellipsoid fit, `estimator::magcal`) from a
//! rotation of the vehicle. Coverage is the share of [`SECTORS`] equal-area sectors of the
//! sphere that hold at least [`SECTOR_MIN`] readings, seen from the centre of the readings'
//! bounding box with each axis scaled by its half-range (a first guess of hard and soft
//! iron that does not depend on how long each direction was held). Collection ends when
//! every sector is filled; at the timeout a coverage under [`COVERAGE_NEED`] fails naming
//! it, and a fit whose residual is over [`MAX_RESIDUAL_PCT`] of the field fails naming it.

use super::{CalFailure, CalValues, Step, DEVICE_ID};
use crate::estimator::magcal::{fit_ellipsoid, MagCalError, MagCalibration};
use crate::types::ImuSample;
use nalgebra::Vector3;
use params::Param;

/// Readings kept at most (the buffer is reserved when the calibration starts).
pub const MAX_SAMPLES: usize = 4000;
/// Azimuth bins × bands of equal height in z: equal areas on a sphere (Archimedes).
pub const AZIMUTH_BINS: usize = 8;
pub const Z_BANDS: usize = 4;
pub const SECTORS: usize = AZIMUTH_BINS * Z_BANDS;
/// Readings a sector needs to count as filled.
pub const SECTOR_MIN: u32 = 3;
/// Least coverage a fit is accepted from, fraction of the sectors.
pub const COVERAGE_NEED: f64 = 0.85;
/// Largest RMS residual of the fit, % of the field strength (the MPU-9250's noise is ~1 %).
pub const MAX_RESIDUAL_PCT: f64 = 5.0;
/// A reading is kept only if it differs from the last kept one by this fraction of the
/// bounding box (or of the field): a vehicle held still adds nothing.
const MIN_STEP: f64 = 0.02;

#[derive(Clone, Debug)]
pub struct MagCal {
    samples: Vec<Vector3<f64>>,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    coverage: f64,
    /// The best coverage so far, for a progress bar that never goes back.
    best: f64,
}

/// The sector of a direction (any length; zero goes to sector 0).
pub fn sector(d: &Vector3<f64>) -> usize {
    let n = d.norm();
    if n == 0.0 || !n.is_finite() {
        return 0;
    }
    let u = d / n;
    let az = u.y.atan2(u.x).rem_euclid(std::f64::consts::TAU);
    let a = ((az / std::f64::consts::TAU * AZIMUTH_BINS as f64) as usize).min(AZIMUTH_BINS - 1);
    let z = (((u.z + 1.0) * 0.5 * Z_BANDS as f64) as usize).min(Z_BANDS - 1);
    z * AZIMUTH_BINS + a
}

/// Fraction of the sectors holding at least SECTOR_MIN of `samples` seen from the centre
/// of `lo..hi`, each axis scaled by its half-range.
pub fn coverage(samples: &[Vector3<f64>], lo: &Vector3<f64>, hi: &Vector3<f64>) -> f64 {
    let centre = (lo + hi) * 0.5;
    // A flat axis (a turn about one axis only) must not be blown up to fill the sphere:
    // no axis is scaled by less than half the widest one's range.
    let half = (hi - lo) * 0.5;
    let widest = half.max();
    let half = half.map(|h| h.max(0.5 * widest).max(f64::MIN_POSITIVE));
    let mut counts = [0u32; SECTORS];
    for m in samples {
        counts[sector(&(m - centre).component_div(&half))] += 1;
    }
    counts.iter().filter(|c| **c >= SECTOR_MIN).count() as f64 / SECTORS as f64
}

impl MagCal {
    pub fn new() -> Self {
        MagCal {
            samples: Vec::with_capacity(MAX_SAMPLES),
            lo: Vector3::repeat(f64::INFINITY),
            hi: Vector3::repeat(f64::NEG_INFINITY),
            coverage: 0.0,
            best: 0.0,
        }
    }

    pub fn feed(&mut self, imu: &ImuSample) -> Step {
        let Some(m) = imu.mag else {
            return Step::Running;
        };
        if !m.iter().all(|v| v.is_finite()) || self.samples.len() >= MAX_SAMPLES {
            return Step::Running;
        }
        let span = (self.hi - self.lo).norm();
        if let Some(last) = self.samples.last() {
            // Relative to the field too, so the noise of a still vehicle is no step.
            let scale = if span.is_finite() {
                span.max(m.norm())
            } else {
                m.norm()
            };
            if (m - last).norm() < MIN_STEP * scale {
                return Step::Running;
            }
        }
        self.samples.push(m);
        self.lo = self.lo.inf(&m);
        self.hi = self.hi.sup(&m);
        // Recounting every 20 readings is enough for a progress bar (≤ 4000 bins each).
        if self.samples.len().is_multiple_of(20) {
            self.coverage = coverage(&self.samples, &self.lo, &self.hi);
            self.best = self.best.max(self.coverage);
        }
        if self.coverage >= 1.0 {
            Step::Collected
        } else {
            Step::Running
        }
    }

    /// Coverage, 0..1.
    pub fn coverage(&self) -> f64 {
        self.coverage
    }

    pub fn progress(&self) -> u8 {
        (self.best * 100.0).round().min(100.0) as u8
    }

    /// What the timeout means: a fit from what there is if coverage suffices (then
    /// [`MagCal::result`] decides), else poor coverage.
    pub fn timeout_failure(&self) -> CalFailure {
        CalFailure::PoorCoverage {
            coverage_pct: self.coverage * 100.0,
            need_pct: COVERAGE_NEED * 100.0,
        }
    }

    /// Enough coverage to fit at the timeout.
    pub fn enough(&self) -> bool {
        self.coverage >= COVERAGE_NEED
    }

    pub fn result(&self) -> Result<CalValues, CalFailure> {
        let cal = fit_checked(&self.samples, self.coverage)?;
        let mut v = CalValues::new();
        for (p, x) in crate::nav::mag_calibration_params(&cal) {
            v.push(p, x);
        }
        v.push(Param::CAL_MAG_ID, DEVICE_ID);
        Ok(v)
    }
}

impl Default for MagCal {
    fn default() -> Self {
        Self::new()
    }
}

/// The ellipsoid fit with the coverage, residual and plausibility checks.
pub fn fit_checked(samples: &[Vector3<f64>], coverage: f64) -> Result<MagCalibration, CalFailure> {
    let poor = CalFailure::PoorCoverage {
        coverage_pct: coverage * 100.0,
        need_pct: COVERAGE_NEED * 100.0,
    };
    if coverage < COVERAGE_NEED {
        return Err(poor);
    }
    let cal = fit_ellipsoid(samples).map_err(|e| match e {
        MagCalError::TooFewSamples { .. } | MagCalError::Planar { .. } => poor,
        MagCalError::NotFinite { .. } | MagCalError::NotEllipsoid => CalFailure::BadFit,
    })?;
    let residual_pct = 100.0 * cal.residual_rms / cal.field_strength;
    // NaN fails too.
    if residual_pct.is_nan() || residual_pct > MAX_RESIDUAL_PCT {
        return Err(CalFailure::BadResidual {
            residual_pct,
            max_pct: MAX_RESIDUAL_PCT,
        });
    }
    let eig = nalgebra::SymmetricEigen::new(cal.soft_iron).eigenvalues;
    let in_params = crate::nav::mag_calibration_params(&cal)
        .iter()
        .all(|(p, x)| p.def().check(*x).is_ok());
    if eig.min() < 0.5 || eig.max() > 2.0 || !in_params {
        return Err(CalFailure::BadFit);
    }
    Ok(cal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, UnitQuaternion};

    fn noise(i: usize) -> f64 {
        (((i as f64) * 12.9898).sin() * 43758.5453).fract() - 0.5
    }

    /// The readings of a vehicle turned by `q(t)` in a 1.0 field with 30 % hard iron and
    /// 10 % soft iron, 100 Hz.
    fn readings(q: impl Fn(f64) -> UnitQuaternion<f64>, seconds: f64) -> Vec<ImuSample> {
        let field = Vector3::new(0.5, 0.0, 0.866);
        let hard = Vector3::new(0.2, -0.2, 0.1);
        let soft = Matrix3::new(1.1, 0.05, 0.0, 0.05, 0.92, 0.02, 0.0, 0.02, 1.0);
        (0..(seconds * 100.0) as usize)
            .map(|i| {
                let t = i as f64 * 0.01;
                let m = soft * (q(t).inverse() * field) + hard + Vector3::repeat(0.005 * noise(i));
                ImuSample {
                    gyro_rad_s: Vector3::zeros(),
                    accel_m_s2: Vector3::zeros(),
                    mag: Some(m),
                }
            })
            .collect()
    }

    fn tumble(t: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(0.9 * t, 0.61 * t, 1.3 * t)
    }

    #[test]
    fn a_tumble_fills_every_sector_and_the_fit_undoes_the_iron() {
        let mut m = MagCal::new();
        let mut step = Step::Running;
        let mut progress = vec![];
        for s in readings(tumble, 60.0) {
            step = m.feed(&s);
            progress.push(m.progress());
            if step != Step::Running {
                break;
            }
        }
        assert_eq!(step, Step::Collected, "coverage {}", m.coverage());
        assert!(progress.windows(2).all(|w| w[0] <= w[1]));
        let v = m.result().unwrap();
        assert_eq!(v.as_slice().last(), Some(&(Param::CAL_MAG_ID, DEVICE_ID)));
        let cal = fit_checked(&m.samples, m.coverage).unwrap();
        // Heading from the calibrated field, level, at many headings: within 0.5°.
        let field = Vector3::new(0.5, 0.0, 0.866);
        let hard = Vector3::new(0.2, -0.2, 0.1);
        let soft = Matrix3::new(1.1, 0.05, 0.0, 0.05, 0.92, 0.02, 0.0, 0.02, 1.0);
        for k in 0..36 {
            let yaw = (k as f64 * 10.0).to_radians();
            let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
            let b = cal.apply(&(soft * (q.inverse() * field) + hard));
            let heading = (-b.y).atan2(b.x);
            let err = (heading - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(
                err.abs().to_degrees() < 0.5,
                "yaw {k}0°: {}°",
                err.to_degrees()
            );
        }
    }

    #[test]
    fn a_vehicle_turned_only_about_yaw_is_refused_for_coverage() {
        let mut m = MagCal::new();
        for s in readings(
            |t| UnitQuaternion::from_euler_angles(0.0, 0.0, 0.8 * t),
            60.0,
        ) {
            assert_eq!(m.feed(&s), Step::Running);
        }
        assert!(!m.enough());
        match m.result() {
            Err(CalFailure::PoorCoverage {
                coverage_pct,
                need_pct,
            }) => {
                assert!(coverage_pct <= 50.0 && need_pct == 85.0, "{coverage_pct}")
            }
            other => panic!("{other:?}"),
        }
        // Held still: one reading kept, nothing covered.
        let mut m = MagCal::new();
        for s in readings(|_| UnitQuaternion::identity(), 10.0) {
            m.feed(&s);
        }
        assert!(m.samples.len() <= 2, "{}", m.samples.len());
        assert!(m.coverage() < 0.1);
    }

    #[test]
    fn a_field_that_is_no_ellipsoid_is_refused_for_its_residual() {
        // A magnet that moves with the rotation: every reading at a random-ish distance.
        let mut samples: Vec<Vector3<f64>> = readings(tumble, 40.0)
            .iter()
            .map(|s| s.mag.unwrap())
            .collect();
        for (i, s) in samples.iter_mut().enumerate() {
            *s *= 1.0 + 0.3 * noise(i * 7 + 3);
        }
        match fit_checked(&samples, 1.0) {
            Err(CalFailure::BadResidual {
                residual_pct,
                max_pct,
            }) => {
                assert!(residual_pct > max_pct, "{residual_pct}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn sectors_have_equal_area() {
        // A Fibonacci lattice is uniform on the sphere: each sector gets 1/32 of it.
        let n = 32_000;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let mut counts = [0usize; SECTORS];
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            counts[sector(&Vector3::new(r * phi.cos(), r * phi.sin(), z))] += 1;
        }
        assert!(
            counts.iter().all(|c| (*c as f64 - 1000.0).abs() < 20.0),
            "{counts:?}"
        );
    }
}
