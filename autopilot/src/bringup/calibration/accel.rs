//! Accelerometer offsets from six orientations (PX4's accelerometer calibration): held
//! still on each side in turn, the side is detected from gravity ("[cal] down orientation
//! detected"), averaged, and reported done ("... side done, rotate to a different side").
//! Each axis's offset is the mean of its two opposite sides' readings along it.

use super::still::Still;
use super::{CalEvent, CalFailure, CalKind, CalValues, Side, Step, DEVICE_ID};
use crate::types::ImuSample;
use nalgebra::Vector3;
use params::{Param, GRAVITY_M_S2};

/// Samples averaged per side (1 s at 1 kHz).
pub const SIDE_SAMPLES: u32 = 1000;
/// A side is detected when one axis reads within this of ±g and the others within it of 0,
/// m/s² (PX4 uses 5 m/s² before offsets are known).
pub const SIDE_TOLERANCE_M_S2: f64 = 3.0;
/// Largest offset accepted, m/s² (CAL_ACC_*OFF's range).
pub const MAX_OFFSET_M_S2: f64 = 5.0;

#[derive(Clone, Debug, Default)]
pub struct AccelCal {
    still: Still,
    means: [Option<Vector3<f64>>; 6],
    /// The side being measured, its sum and count.
    current: Option<(Side, Vector3<f64>, u32)>,
}

/// The side gravity says the vehicle rests on, if any.
pub fn detect_side(f: &Vector3<f64>) -> Option<Side> {
    Side::ALL.into_iter().find(|s| {
        let (axis, sign) = s.gravity_axis();
        (0..3).all(|i| {
            let want = if i == axis { sign * GRAVITY_M_S2 } else { 0.0 };
            (f[i] - want).abs() < SIDE_TOLERANCE_M_S2
        })
    })
}

impl AccelCal {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn done(&self, side: Side) -> bool {
        self.means[side.index()].is_some()
    }

    pub fn feed(&mut self, imu: &ImuSample, events: &mut [Option<CalEvent>; 2]) -> Step {
        let still = self.still.update(imu);
        let side = detect_side(&self.still.accel_mean());
        match (&mut self.current, still, side) {
            (Some((s, sum, n)), true, Some(now)) if *s == now => {
                *sum += imu.accel_m_s2;
                *n += 1;
                if *n >= SIDE_SAMPLES {
                    self.means[s.index()] = Some(*sum / *n as f64);
                    events[0] = Some(CalEvent::SideDone(*s));
                    self.current = None;
                    if self.means.iter().all(Option::is_some) {
                        return Step::Collected;
                    }
                }
            }
            // Moved or turned before the side was done: start that side again when still.
            (Some(_), _, _) => self.current = None,
            (None, true, Some(now)) if self.means[now.index()].is_none() => {
                events[0] = Some(CalEvent::OrientationDetected(now));
                self.current = Some((now, Vector3::zeros(), 0));
            }
            _ => {}
        }
        Step::Running
    }

    pub fn progress(&self) -> u8 {
        let done = self.means.iter().filter(|m| m.is_some()).count() as u32;
        let part = self.current.map_or(0, |(_, _, n)| n) * 100 / SIDE_SAMPLES;
        ((done * 100 + part) / 6).min(100) as u8
    }

    pub fn result(&self) -> Result<CalValues, CalFailure> {
        let mean = |s: Side| self.means[s.index()].ok_or(CalFailure::NoSamples(CalKind::Accel));
        // Opposite sides along each axis: back/front (x), left/right (y), up/down (z).
        let pairs = [
            (Side::Back, Side::Front),
            (Side::Left, Side::Right),
            (Side::Up, Side::Down),
        ];
        let mut off = Vector3::zeros();
        for (axis, (a, b)) in pairs.into_iter().enumerate() {
            off[axis] = 0.5 * (mean(a)?[axis] + mean(b)?[axis]);
        }
        if off
            .iter()
            .any(|v| !v.is_finite() || v.abs() > MAX_OFFSET_M_S2)
        {
            return Err(CalFailure::OutOfRange(CalKind::Accel));
        }
        Ok(CalValues::from([
            (Param::CAL_ACC_XOFF, off.x),
            (Param::CAL_ACC_YOFF, off.y),
            (Param::CAL_ACC_ZOFF, off.z),
            (Param::CAL_ACC_ID, DEVICE_ID),
        ]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reading on `side` with `offset`, and a little tilt of the hand.
    fn on(side: Side, offset: Vector3<f64>) -> ImuSample {
        let (axis, sign) = side.gravity_axis();
        let mut f = Vector3::zeros();
        f[axis] = sign * GRAVITY_M_S2;
        f[(axis + 1) % 3] += 0.3;
        ImuSample {
            gyro_rad_s: Vector3::new(0.004, 0.018, -0.006),
            accel_m_s2: f + offset,
            mag: None,
        }
    }

    #[test]
    fn six_sides_in_any_order_give_the_offsets_with_px4s_messages() {
        let offset = Vector3::new(0.05, -0.04, 0.08);
        let mut a = AccelCal::new();
        let mut texts = vec![];
        let order = [
            Side::Down,
            Side::Front,
            Side::Down,
            Side::Up,
            Side::Left,
            Side::Back,
            Side::Right,
        ];
        let mut step = Step::Running;
        for side in order {
            // Turning over: 0.3 s of motion between sides.
            for i in 0..300 {
                let mut s = on(side, offset);
                s.gyro_rad_s.x = 1.0 + (i as f64 * 0.1).sin();
                let mut ev = [None; 2];
                a.feed(&s, &mut ev);
            }
            for _ in 0..1500 {
                let mut ev = [None; 2];
                if a.feed(&on(side, offset), &mut ev) == Step::Collected {
                    step = Step::Collected;
                }
                texts.extend(ev.into_iter().flatten());
            }
        }
        assert_eq!(step, Step::Collected);
        use CalEvent::*;
        assert_eq!(
            texts,
            [
                OrientationDetected(Side::Down),
                SideDone(Side::Down),
                OrientationDetected(Side::Front),
                SideDone(Side::Front),
                // Down again: already done, nothing said.
                OrientationDetected(Side::Up),
                SideDone(Side::Up),
                OrientationDetected(Side::Left),
                SideDone(Side::Left),
                OrientationDetected(Side::Back),
                SideDone(Side::Back),
                OrientationDetected(Side::Right),
                SideDone(Side::Right),
            ]
        );
        assert_eq!(a.progress(), 100);
        let v = a.result().unwrap();
        let got = Vector3::new(v.as_slice()[0].1, v.as_slice()[1].1, v.as_slice()[2].1);
        // The hand's tilt (0.3 on the next axis) cancels between opposite sides too.
        assert!((got - offset).norm() < 1e-9, "{got}");
    }

    #[test]
    fn sides_are_detected_from_gravity_as_px4_names_them() {
        let g = GRAVITY_M_S2;
        assert_eq!(detect_side(&Vector3::new(0.0, 0.0, -g)), Some(Side::Down));
        assert_eq!(detect_side(&Vector3::new(0.0, 0.0, g)), Some(Side::Up));
        assert_eq!(detect_side(&Vector3::new(-g, 0.0, 0.0)), Some(Side::Front));
        assert_eq!(detect_side(&Vector3::new(g, 0.0, 0.0)), Some(Side::Back));
        assert_eq!(detect_side(&Vector3::new(0.0, g, 0.0)), Some(Side::Left));
        assert_eq!(detect_side(&Vector3::new(0.0, -g, 0.0)), Some(Side::Right));
        // Halfway between two sides is none.
        assert_eq!(detect_side(&Vector3::new(0.0, 0.7 * g, -0.7 * g)), None);
    }
}
