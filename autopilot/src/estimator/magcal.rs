//! Magnetometer calibration by ellipsoid fitting (report section 4.3.1, eqs. 31–32).
//!
//! Readings of a constant field taken in many orientations lie on an ellipsoid: hard iron
//! moves its centre, soft iron (and unequal axis gains) stretch and turn it. The fit finds
//! the centre `c` and shape `A` of `(m − c)ᵀ A (m − c) = 1` by linear least squares on the
//! general quadric, and the calibration is `apply(m) = W·(m − c)` with `W = A^½` scaled to
//! unit determinant: the volume-preserving map of eq. 32, which keeps the unit of the
//! readings (the field strength becomes the geometric mean of the ellipsoid's semi-axes).
//! [`fit_axis_aligned`] is the report's eq. 31 (no rotation of the ellipsoid).

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

/// Fewest readings accepted; the full fit has 9 unknowns and needs some redundancy.
pub const MIN_SAMPLES: usize = 20;
/// The thinnest spread of readings accepted, as the ratio of the smallest to the largest
/// standard deviation along the principal axes: readings near a plane fix no ellipsoid.
const MIN_SPREAD_RATIO: f64 = 0.05;

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MagCalError {
    #[error("magnetometer calibration needs at least {need} readings, got {got}")]
    TooFewSamples { got: usize, need: usize },
    #[error("magnetometer reading {index} is not finite")]
    NotFinite { index: usize },
    #[error(
        "magnetometer readings lie (nearly) in a plane (spread ratio {ratio:.3} < {min}): rotate \
         the vehicle about more than one axis"
    )]
    Planar { ratio: f64, min: f64 },
    #[error("the readings do not fit an ellipsoid (the fitted quadric is not positive definite)")]
    NotEllipsoid,
}

/// Hard- and soft-iron calibration: `apply(m) = soft_iron · (m − hard_iron)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MagCalibration {
    /// Centre of the ellipsoid, in the unit of the readings, body frame.
    pub hard_iron: Vector3<f64>,
    /// Symmetric, unit-determinant map of the centred ellipsoid onto a sphere (eq. 32).
    pub soft_iron: Matrix3<f64>,
    /// Radius of that sphere: the field strength in the unit of the readings.
    pub field_strength: f64,
    /// RMS of `|apply(m)| − field_strength` over the fitted readings, same unit.
    pub residual_rms: f64,
}

impl MagCalibration {
    /// The identity calibration.
    pub fn identity() -> Self {
        MagCalibration {
            hard_iron: Vector3::zeros(),
            soft_iron: Matrix3::identity(),
            field_strength: 1.0,
            residual_rms: 0.0,
        }
    }

    /// Calibrated field, body frame, in the unit of the raw reading.
    pub fn apply(&self, raw: &Vector3<f64>) -> Vector3<f64> {
        self.soft_iron * (raw - self.hard_iron)
    }
}

/// Full symmetric ellipsoid fit (centre, three axes and their rotation).
pub fn fit_ellipsoid(samples: &[Vector3<f64>]) -> Result<MagCalibration, MagCalError> {
    fit::<9>(samples)
}

/// Axis-aligned ellipsoid fit, eq. 31: `x²/a² + y²/b² + z²/c² = 1` about a fitted centre.
pub fn fit_axis_aligned(samples: &[Vector3<f64>]) -> Result<MagCalibration, MagCalError> {
    fit::<6>(samples)
}

/// Least squares on `ψ(m)·θ = 1`, with ψ the quadric terms (N = 9: x², y², z², 2xy, 2xz,
/// 2yz, 2x, 2y, 2z; N = 6 drops the cross terms), in coordinates centred and scaled by the
/// readings' mean and spread for conditioning.
fn fit<const N: usize>(samples: &[Vector3<f64>]) -> Result<MagCalibration, MagCalError> {
    if samples.len() < MIN_SAMPLES {
        return Err(MagCalError::TooFewSamples {
            got: samples.len(),
            need: MIN_SAMPLES,
        });
    }
    if let Some(index) = samples
        .iter()
        .position(|m| !m.iter().all(|v| v.is_finite()))
    {
        return Err(MagCalError::NotFinite { index });
    }
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<Vector3<f64>>() / n;
    let cov = samples
        .iter()
        .map(|m| (m - mean) * (m - mean).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let eig = SymmetricEigen::new(cov);
    let (lo, hi) = (eig.eigenvalues.min().max(0.0), eig.eigenvalues.max());
    let ratio = if hi > 0.0 { (lo / hi).sqrt() } else { 0.0 };
    if ratio < MIN_SPREAD_RATIO {
        return Err(MagCalError::Planar {
            ratio,
            min: MIN_SPREAD_RATIO,
        });
    }
    let scale = cov.trace().sqrt();

    let mut normal = SMatrix::<f64, N, N>::zeros();
    let mut rhs = SVector::<f64, N>::zeros();
    for m in samples {
        let p = (m - mean) / scale;
        let psi = quadric_terms::<N>(&p);
        normal += psi * psi.transpose();
        rhs += psi;
    }
    let theta = normal
        .cholesky()
        .ok_or(MagCalError::NotEllipsoid)?
        .solve(&rhs);
    let (quad, lin) = if N == 9 {
        (
            Matrix3::new(
                theta[0], theta[3], theta[4], //
                theta[3], theta[1], theta[5], //
                theta[4], theta[5], theta[2],
            ),
            Vector3::new(theta[6], theta[7], theta[8]),
        )
    } else {
        (
            Matrix3::from_diagonal(&Vector3::new(theta[0], theta[1], theta[2])),
            Vector3::new(theta[3], theta[4], theta[5]),
        )
    };
    // pᵀQp + 2lᵀp = 1  ⇔  (p − c)ᵀ Q (p − c) = 1 + cᵀQc with c = −Q⁻¹l.
    let centre_n = -quad.try_inverse().ok_or(MagCalError::NotEllipsoid)? * lin;
    let k = 1.0 + centre_n.dot(&(quad * centre_n));
    if k.is_nan() || k <= 0.0 {
        return Err(MagCalError::NotEllipsoid);
    }
    // Back to raw units: m = mean + scale·p.
    let shape = quad / (k * scale * scale);
    let shape_eig = SymmetricEigen::new(shape);
    let positive_definite = shape_eig.eigenvalues.min() > 0.0;
    if !positive_definite {
        return Err(MagCalError::NotEllipsoid);
    }
    let sqrt_shape = shape_eig.eigenvectors
        * Matrix3::from_diagonal(&shape_eig.eigenvalues.map(f64::sqrt))
        * shape_eig.eigenvectors.transpose();
    // det(A^½)^(1/3) is 1/(abc)^(1/3); dividing by it keeps volume (eq. 32).
    let volume_scale = sqrt_shape.determinant().cbrt();
    let soft_iron = sqrt_shape / volume_scale;
    let hard_iron = mean + centre_n * scale;
    let field_strength = 1.0 / volume_scale;
    let sq = samples
        .iter()
        .map(|m| {
            let r = (soft_iron * (m - hard_iron)).norm() - field_strength;
            r * r
        })
        .sum::<f64>();
    Ok(MagCalibration {
        hard_iron,
        soft_iron,
        field_strength,
        residual_rms: (sq / n).sqrt(),
    })
}

fn quadric_terms<const N: usize>(p: &Vector3<f64>) -> SVector<f64, N> {
    let mut psi = SVector::<f64, N>::zeros();
    let (x, y, z) = (p.x, p.y, p.z);
    if N == 9 {
        let terms = [
            x * x,
            y * y,
            z * z,
            2.0 * x * y,
            2.0 * x * z,
            2.0 * y * z,
            2.0 * x,
            2.0 * y,
            2.0 * z,
        ];
        psi.copy_from_slice(&terms[..N]);
    } else {
        let terms = [x * x, y * y, z * z, 2.0 * x, 2.0 * y, 2.0 * z];
        psi.copy_from_slice(&terms[..N]);
    }
    psi
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};

    /// Deterministic points spread over the unit sphere (a Fibonacci lattice).
    fn sphere(n: usize) -> Vec<Vector3<f64>> {
        let golden = core::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = golden * i as f64;
                Vector3::new(r * phi.cos(), r * phi.sin(), z)
            })
            .collect()
    }

    fn noise(i: usize) -> f64 {
        // A cheap, reproducible ±1 sequence.
        (((i as f64) * 12.9898).sin() * 43758.5453).fract()
    }

    #[test]
    fn recovers_a_distorted_sphere() {
        let field = 48.0;
        let hard_iron = Vector3::new(12.0, -7.5, 30.0);
        // Soft iron: unequal gains along turned axes.
        let rot = Rotation3::from_euler_angles(0.3, -0.5, 1.1);
        let distortion =
            rot * Matrix3::from_diagonal(&Vector3::new(1.25, 0.9, 0.8)) * rot.transpose();
        let raw: Vec<Vector3<f64>> = sphere(500)
            .iter()
            .enumerate()
            .map(|(i, u)| distortion * (u * field) + hard_iron + Vector3::repeat(0.05 * noise(i)))
            .collect();
        let cal = fit_ellipsoid(&raw).unwrap();
        assert!(
            (cal.hard_iron - hard_iron).norm() < 0.05,
            "{:?}",
            cal.hard_iron
        );
        // The calibrated readings lie on a sphere whose radius is field·det(D)^(1/3).
        let expected_radius = field * distortion.determinant().cbrt();
        assert!(
            (cal.field_strength - expected_radius).abs() < 0.05,
            "{}",
            cal.field_strength
        );
        assert!(cal.residual_rms < 0.05, "{}", cal.residual_rms);
        assert!((cal.soft_iron.determinant() - 1.0).abs() < 1e-9);
        // Up to the scale of eq. 32, W undoes D.
        let undone = cal.soft_iron * distortion / distortion.determinant().cbrt();
        assert!((undone - Matrix3::identity()).norm() < 2e-3, "{undone}");
    }

    #[test]
    fn axis_aligned_fit_is_the_reports_equation_32() {
        let (a, b, c) = (50.0, 40.0, 35.0);
        let centre = Vector3::new(-3.0, 4.0, 1.0);
        let raw: Vec<Vector3<f64>> = sphere(300)
            .iter()
            .map(|u| Vector3::new(a * u.x, b * u.y, c * u.z) + centre)
            .collect();
        let cal = fit_axis_aligned(&raw).unwrap();
        assert!((cal.hard_iron - centre).norm() < 1e-9);
        // (u, v, w) = (bc·x, ac·y, ab·z) / (abc)^(2/3).
        let k = (a * b * c).powf(2.0 / 3.0);
        let expected = Matrix3::from_diagonal(&Vector3::new(b * c / k, a * c / k, a * b / k));
        assert!(
            (cal.soft_iron - expected).norm() < 1e-9,
            "{}",
            cal.soft_iron
        );
        assert!((cal.field_strength - (a * b * c).cbrt()).abs() < 1e-9);
        // The full fit agrees on an axis-aligned ellipsoid.
        let full = fit_ellipsoid(&raw).unwrap();
        assert!((full.soft_iron - expected).norm() < 1e-9);
    }

    #[test]
    fn calibrated_field_gives_the_right_heading() {
        // Readings of a tilted body through a hard-iron offset: after calibration the field
        // keeps its direction in the body frame.
        let hard_iron = Vector3::new(20.0, 5.0, -10.0);
        let field_ned = Vector3::new(18.0, 0.0, 45.0);
        let raw: Vec<Vector3<f64>> = sphere(200)
            .iter()
            .map(|u| {
                let q = UnitQuaternion::rotation_between(&Vector3::z(), u)
                    .unwrap_or_else(UnitQuaternion::identity);
                q.inverse() * field_ned + hard_iron
            })
            .collect();
        let cal = fit_ellipsoid(&raw).unwrap();
        let m = cal.apply(&(field_ned + hard_iron));
        assert!((m - field_ned).norm() < 1e-6, "{m}");
    }

    #[test]
    fn refuses_too_few_planar_and_bad_samples() {
        let few: Vec<_> = sphere(10);
        assert_eq!(
            fit_ellipsoid(&few),
            Err(MagCalError::TooFewSamples {
                got: 10,
                need: MIN_SAMPLES
            })
        );
        // Turning about one axis only: the readings are a circle.
        let circle: Vec<_> = (0..100)
            .map(|i| {
                let a = i as f64 * 0.0628;
                Vector3::new(30.0 * a.cos(), 30.0 * a.sin(), 12.0)
            })
            .collect();
        let err = fit_ellipsoid(&circle).unwrap_err();
        assert!(matches!(err, MagCalError::Planar { .. }), "{err}");
        assert!(err.to_string().contains("plane"));
        let mut bad = sphere(50);
        bad[7].y = f64::NAN;
        assert_eq!(
            fit_axis_aligned(&bad),
            Err(MagCalError::NotFinite { index: 7 })
        );
    }
}
