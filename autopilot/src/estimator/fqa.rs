//! The Factored Quaternion Algorithm (Yun, Bachmann and McGhee 2008; report eqs. 19–23),
//! in our frames: body FRD, world NED, quaternions body→NED (`v_ned = q ⊗ v_body ⊗ q*`).
//!
//! With `q = q_a ⊗ q_e ⊗ q_r` (yaw ψ about D, pitch θ about E, roll φ about N), a body at
//! rest reads the specific force `f = −g·R(q)ᵀ e_D = g·(sin θ, −sin φ cos θ, −cos φ cos θ)`,
//! so the report's `sin θ = a_x`, `sin φ = −a_y/cos θ`, `cos φ = −a_z/cos θ` hold for the
//! normalised specific force. We take θ and φ with `atan2`, which needs no division by
//! `cos θ` and works upside down; at θ = ±90° roll is arbitrary and the azimuth step absorbs
//! it, so the product is still exact. North is magnetic north.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Smallest accelerometer norm (m/s², or any unit) treated as a direction.
const MIN_NORM: f64 = 1e-9;
/// Smallest horizontal share of the magnetic field for which heading is defined
/// (sin 1°: the field within a degree of vertical gives no heading).
const MIN_HORIZONTAL_SHARE: f64 = 0.017;

/// Elevation-and-roll factor `q_e ⊗ q_r` (eqs. 19–20) from a specific-force reading in the
/// body frame (any unit). Heading is zero. `None` for a zero or non-finite reading.
pub fn tilt(accel: &Vector3<f64>) -> Option<UnitQuaternion<f64>> {
    let n = accel.norm();
    if !(n > MIN_NORM && n.is_finite()) {
        return None;
    }
    let f = accel / n;
    let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
    let roll = (-f.y).atan2(-f.z);
    let (se, ce) = (0.5 * pitch).sin_cos();
    let (sr, cr) = (0.5 * roll).sin_cos();
    // q_e ⊗ q_r with q_e = (ce, 0, se, 0), q_r = (cr, sr, 0, 0), multiplied out.
    Some(UnitQuaternion::new_unchecked(Quaternion::new(
        ce * cr,
        ce * sr,
        se * cr,
        -se * sr,
    )))
}

/// Azimuth ψ (rad, about NED down, from magnetic north) of a body whose tilt is `tilt`,
/// from the magnetometer `mag` (body frame, any unit): eq. 21 solved with `atan2`.
/// `None` when the field is (nearly) vertical or not finite.
pub fn azimuth(tilt: &UnitQuaternion<f64>, mag: &Vector3<f64>) -> Option<f64> {
    let m_level = tilt * mag;
    let horizontal = m_level.x.hypot(m_level.y);
    let n = mag.norm();
    if !(horizontal > MIN_HORIZONTAL_SHARE * n && horizontal.is_finite()) {
        return None;
    }
    // Rotating by ψ about down must bring the horizontal field onto north.
    Some(-m_level.y.atan2(m_level.x))
}

/// Azimuth factor `q_a` of eq. 22.
pub fn azimuth_quaternion(psi_rad: f64) -> UnitQuaternion<f64> {
    let (s, c) = (0.5 * psi_rad).sin_cos();
    UnitQuaternion::new_unchecked(Quaternion::new(c, 0.0, 0.0, s))
}

/// Full FQA solution `q_a ⊗ q_e ⊗ q_r` (eq. 23), body→NED, from the specific force and the
/// magnetometer in the body frame. `None` when either reading cannot give a direction.
pub fn fqa(accel: &Vector3<f64>, mag: &Vector3<f64>) -> Option<UnitQuaternion<f64>> {
    let q_tilt = tilt(accel)?;
    let psi = azimuth(&q_tilt, mag)?;
    Some(azimuth_quaternion(psi) * q_tilt)
}

/// `q` or `−q`, whichever lies in the hemisphere of `reference` (non-negative dot product).
/// Both are the same attitude; the FQA's sign jumps (e.g. upside down, where `w ≈ 0`), and a
/// quaternion difference such as the report's `z − q` (eq. 30) is only meaningful after this.
pub fn same_hemisphere(
    q: &UnitQuaternion<f64>,
    reference: &UnitQuaternion<f64>,
) -> UnitQuaternion<f64> {
    if q.coords.dot(&reference.coords) < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        *q
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::{FRAC_PI_2, PI};

    const G: f64 = 9.80665;

    /// A small deterministic generator so the test needs no dependency.
    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Berlin-like field, µT in NED: 68° dip.
    fn field_ned() -> Vector3<f64> {
        Vector3::new(18.0, 0.0, 45.0)
    }

    fn readings(q: &UnitQuaternion<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let accel = q.inverse() * Vector3::new(0.0, 0.0, -G);
        let mag = q.inverse() * field_ned();
        (accel, mag)
    }

    fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        a.angle_to(b)
    }

    #[test]
    fn level_north_is_identity_and_reads_minus_g() {
        let (a, m) = readings(&UnitQuaternion::identity());
        assert!((a - Vector3::new(0.0, 0.0, -G)).norm() < 1e-12);
        let q = fqa(&a, &m).unwrap();
        assert!(angle_between(&q, &UnitQuaternion::identity()) < 1e-12);
    }

    #[test]
    fn signs_match_the_frames() {
        // Nose up 10°: gravity leans onto +x, so a_x = +g·sin θ.
        let q = UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0);
        let (a, _) = readings(&q);
        assert!(a.x > 0.0);
        // Right wing down 10°: a_y = −g·sin φ.
        let q = UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, 0.0);
        let (a, _) = readings(&q);
        assert!(a.y < 0.0);
        // Nose 30° east of north: ψ = +30°.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 30f64.to_radians());
        let (a, m) = readings(&q);
        let psi = azimuth(&tilt(&a).unwrap(), &m).unwrap();
        assert!((psi - 30f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn random_attitudes_are_recovered() {
        let mut rng = Lcg(7);
        let mut worst: f64 = 0.0;
        for _ in 0..20_000 {
            // Uniform on SO(3) (Shoemake).
            let (u1, u2, u3) = (rng.unit(), rng.unit(), rng.unit());
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                (1.0 - u1).sqrt() * (2.0 * PI * u2).sin(),
                (1.0 - u1).sqrt() * (2.0 * PI * u2).cos(),
                u1.sqrt() * (2.0 * PI * u3).sin(),
                u1.sqrt() * (2.0 * PI * u3).cos(),
            ));
            let (a, m) = readings(&q);
            let est = fqa(&a, &m).unwrap();
            worst = worst.max(angle_between(&est, &q));
        }
        assert!(worst < 1e-9, "worst error {worst} rad");
    }

    #[test]
    fn upside_down_and_pitch_at_90_degrees() {
        let cases = [
            UnitQuaternion::from_euler_angles(PI, 0.0, 0.3),
            UnitQuaternion::from_euler_angles(PI, 0.2, -2.0),
            UnitQuaternion::from_euler_angles(0.4, FRAC_PI_2, 1.0),
            UnitQuaternion::from_euler_angles(-0.4, -FRAC_PI_2, -2.5),
            UnitQuaternion::from_euler_angles(1.0, FRAC_PI_2 - 1e-7, 0.5),
            UnitQuaternion::from_euler_angles(2.0, -FRAC_PI_2 + 1e-12, 3.0),
        ];
        for q in cases {
            let (a, m) = readings(&q);
            let est = fqa(&a, &m).unwrap();
            assert!(
                angle_between(&est, &q) < 1e-9,
                "{q:?}: error {}",
                angle_between(&est, &q)
            );
        }
    }

    #[test]
    fn degenerate_inputs_give_none() {
        assert!(tilt(&Vector3::zeros()).is_none());
        assert!(tilt(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
        // The field straight down gives no heading.
        let a = Vector3::new(0.0, 0.0, -G);
        assert!(fqa(&a, &Vector3::new(0.0, 0.0, 40.0)).is_none());
        assert!(fqa(&a, &Vector3::zeros()).is_none());
    }

    #[test]
    fn hemisphere_is_aligned() {
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        let aligned = same_hemisphere(&neg, &q);
        assert!((aligned.coords - q.coords).norm() < 1e-15);
        assert_eq!(same_hemisphere(&q, &q), q);
    }
}
