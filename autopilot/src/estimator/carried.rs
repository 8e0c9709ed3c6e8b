//! A magnet carried along with the body (a battery, a motor, a phone strapped on): its field
//! is fixed in the body frame and adds to the Earth's, so the sum's norm and dip change as
//! the body turns and the magnetic-disturbance check rejects it for as long as it stays.
//!
//! While the field is rejected and the body turns, the body-frame offset is learned as the
//! low-passed difference between the reading and the reference Earth field (the learned
//! norm and dip, pointing north) seen through the current attitude. Turning spreads the
//! attitude's own heading error over every body direction, so it averages out of the
//! offset. The reading minus the offset is used for heading only after [`LEARN_S`] of
//! turning, once it agrees with the reference norm and dip for [`CONSISTENT_S`]: a magnet fixed in the room (its field turns
//! in the body frame as the body turns) never gives a steady offset, so it stays rejected.
//! Pure: no I/O, no allocation.

use super::lowpass::alpha;
use nalgebra::{UnitQuaternion, Vector3};

/// Time constant of the offset estimate, s: long against one turn of the body (a few s), so
/// the attitude's heading error averages out of it, short against a magnet's stay (minutes).
const OFFSET_TAU_S: f64 = 10.0;
/// Turning time before the offset is trusted, s: one of its time constants, so the first
/// reading's attitude error is down to 37 % and a turn's worth of readings is averaged.
pub const LEARN_S: f64 = 10.0;
/// Time the corrected field must agree with the reference before it is used, s (as long as
/// a returning Earth field must agree: MAG_CLEAR_S).
pub const CONSISTENT_S: f64 = 2.0;

/// The reference Earth field the corrected reading must match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FieldReference {
    /// Norm, the magnetometer's units.
    pub norm: f64,
    /// Dip (inclination below the horizontal, NED down positive), rad.
    pub dip_rad: f64,
    /// Largest norm departure, as a fraction of `norm` (EKF_MAG_NORM_TOL).
    pub norm_tol: f64,
    /// Largest dip departure, rad (EKF_MAG_DIP_TOL).
    pub dip_tol_rad: f64,
}

impl FieldReference {
    /// The reference field in NED: north and down.
    fn ned(&self) -> Vector3<f64> {
        Vector3::new(
            self.norm * self.dip_rad.cos(),
            0.0,
            self.norm * self.dip_rad.sin(),
        )
    }

    /// Whether a field in NED has the reference's norm and dip.
    pub fn matches(&self, m_ned: &Vector3<f64>) -> bool {
        let n = m_ned.norm();
        if n.is_nan() || n <= 0.0 {
            return false;
        }
        let dip = (m_ned.z / n).clamp(-1.0, 1.0).asin();
        (n - self.norm).abs() <= self.norm_tol * self.norm
            && (dip - self.dip_rad).abs() <= self.dip_tol_rad
    }
}

/// Learns the field of a magnet carried along and takes it out of the reading.
#[derive(Clone, Copy, Debug)]
pub struct CarriedMagnet {
    /// Body-frame offset, the magnetometer's units.
    offset: Vector3<f64>,
    /// Time the corrected field has matched the reference, s.
    consistent_s: f64,
    /// Turning time spent learning the offset, s.
    learned_s: f64,
    /// Whether the offset has been set from a first rejected reading.
    started: bool,
}

impl Default for CarriedMagnet {
    fn default() -> Self {
        Self::new()
    }
}

impl CarriedMagnet {
    pub fn new() -> Self {
        CarriedMagnet {
            offset: Vector3::zeros(),
            consistent_s: 0.0,
            learned_s: 0.0,
            started: false,
        }
    }

    /// The learned body-frame offset.
    pub fn offset(&self) -> Vector3<f64> {
        self.offset
    }

    /// Forgets the offset: the raw field agrees with the reference again.
    pub fn clear(&mut self) {
        *self = CarriedMagnet::new();
    }

    /// Feeds a rejected reading `m_body` (filtered, body frame) with the attitude `q`
    /// (body→NED); `turning` says whether the body turns fast enough to learn from. Returns
    /// the corrected field in NED once the offset has been learned for [`LEARN_S`] of turning
    /// and the corrected field has matched `reference` for [`CONSISTENT_S`].
    pub fn update(
        &mut self,
        m_body: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
        reference: &FieldReference,
        turning: bool,
        dt_s: f64,
    ) -> Option<Vector3<f64>> {
        let expected = q.inverse() * reference.ned();
        if !self.started {
            // The magnet's field at the moment it appears, seen through a still-good attitude.
            self.offset = m_body - expected;
            self.started = true;
        }
        if turning && dt_s > 0.0 {
            let a = alpha(1.0 / (2.0 * core::f64::consts::PI * OFFSET_TAU_S), dt_s);
            self.offset += (m_body - expected - self.offset) * a;
            self.learned_s += dt_s;
        }
        let corrected = q * (m_body - self.offset);
        self.consistent_s = if reference.matches(&corrected) {
            self.consistent_s + dt_s
        } else {
            0.0
        };
        (self.learned_s >= LEARN_S && self.consistent_s >= CONSISTENT_S).then_some(corrected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const REFERENCE: FieldReference = FieldReference {
        norm: 50.0,
        dip_rad: 1.1,
        norm_tol: 0.1,
        dip_tol_rad: 0.17,
    };

    /// The body turning about a tilted axis at 1 rad/s, sampled at 100 Hz.
    fn attitude(t: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.5, 1.0).normalize() * t)
    }

    #[test]
    fn learns_a_body_fixed_offset_while_turning_and_takes_it_out() {
        let magnet = Vector3::new(8.0, -4.0, 12.0);
        let mut c = CarriedMagnet::new();
        let mut last = None;
        for k in 0..6000 {
            let q = attitude(k as f64 * 0.01);
            let m = q.inverse() * REFERENCE.ned() + magnet;
            last = c.update(&m, &q, &REFERENCE, true, 0.01);
        }
        assert!((c.offset() - magnet).norm() < 0.05, "{:?}", c.offset());
        let corrected = last.expect("the corrected field is used");
        assert!((corrected - REFERENCE.ned()).norm() < 0.05, "{corrected:?}");
    }

    #[test]
    fn a_magnet_fixed_in_the_room_is_never_taken_out() {
        // Fixed in NED: in the body frame it turns with the body, so no offset explains it.
        let magnet_ned = Vector3::new(10.0, 6.0, -8.0);
        let mut c = CarriedMagnet::new();
        for k in 0..6000 {
            let q = attitude(k as f64 * 0.01);
            let m = q.inverse() * (REFERENCE.ned() + magnet_ned);
            assert!(c.update(&m, &q, &REFERENCE, true, 0.01).is_none(), "at {k}");
        }
    }

    #[test]
    fn without_turning_the_offset_is_not_trusted() {
        // At rest a carried magnet and a new place look alike: only turning tells them apart.
        let magnet = Vector3::new(8.0, -4.0, 12.0);
        let mut c = CarriedMagnet::new();
        let q = attitude(0.3);
        let m = q.inverse() * REFERENCE.ned() + magnet;
        for _ in 0..6000 {
            assert!(c.update(&m, &q, &REFERENCE, false, 0.01).is_none());
        }
        // The first reading's estimate is kept, unrefined.
        assert!((c.offset() - magnet).norm() < 1e-9, "{:?}", c.offset());
    }
}
