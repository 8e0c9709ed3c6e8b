//! The plain structs that pass between the stages of one tick
//! (sense → estimate → setpoint → control → safety → mix → output).

use nalgebra::Vector3;

/// One IMU sample in the body frame (FRD), after the mounting rotation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImuSample {
    /// Angular rate, rad/s, body frame.
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force, m/s², body frame (level and at rest it reads (0, 0, -9.81)).
    pub accel_m_s2: Vector3<f64>,
    /// Magnetic field in any consistent unit, body frame; `None` when no new sample.
    pub mag: Option<Vector3<f64>>,
}

impl ImuSample {
    /// What a level IMU at rest reads: no rate, 1 g up, and `mag` (tests' and benches' still vehicle).
    pub fn level(mag: Option<Vector3<f64>>) -> Self {
        ImuSample {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: Vector3::new(0.0, 0.0, -params::GRAVITY_M_S2),
            mag,
        }
    }
}

/// A position fix in the local NED frame (a GPS, motion capture or the simulator).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PositionFix {
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    /// The receiver's fix type, satellites and accuracy (a GPS); `None` when the source
    /// gives none, and then it is not checked.
    pub quality: Option<crate::estimator::sources::GpsQuality>,
}

/// Receiver channels as pulse widths, µs: roll, pitch, yaw, throttle, arm/kill switch,
/// then up to three more (a mode switch, RC_MAP_FLTMODE). 0 means the channel carries no
/// pulse (the Pi's receiver wires five).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RcInput {
    pub channels_us: [u16; RcInput::COUNT],
}

impl RcInput {
    pub const ROLL: usize = 0;
    pub const PITCH: usize = 1;
    pub const YAW: usize = 2;
    pub const THROTTLE: usize = 3;
    pub const SWITCH: usize = 4;
    /// Channels carried; HIL_RC_INPUTS_RAW and RC_CHANNELS carry more, the rest are unused.
    pub const COUNT: usize = 8;

    /// The five wired channels, the others without a pulse.
    pub const fn five(c: [u16; 5]) -> Self {
        RcInput {
            channels_us: [c[0], c[1], c[2], c[3], c[4], 0, 0, 0],
        }
    }

    /// The report's rule: the switch reads ARM above 1.4 ms.
    pub fn switch_armed(&self) -> bool {
        self.channels_us[Self::SWITCH] > 1400
    }

    /// Channel `n` (1-based, as RC_MAP_* count them) if it carries a plausible pulse.
    pub fn channel_us(&self, n: usize) -> Option<u16> {
        let w = *self.channels_us.get(n.checked_sub(1)?)?;
        (800..=2200).contains(&w).then_some(w)
    }
}

/// What the hardware delivered this tick. `None` means nothing new arrived: the safety
/// stage decides from the age of the last sample when a source counts as lost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sensors {
    pub imu: Option<ImuSample>,
    /// LIDAR range along the body z axis, m.
    pub lidar_range_m: Option<f64>,
    pub position: Option<PositionFix>,
    pub rc: Option<RcInput>,
}

/// Motor commands as ESC pulse widths, µs (1000 = off, 2000 = full), motors 1..4.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuators {
    pub motor_pw_us: [f64; 4],
    /// Whether the motors may spin; when false every pulse is the off pulse.
    pub armed: bool,
}

impl Actuators {
    pub const OFF_US: f64 = 1000.0;

    pub fn off() -> Self {
        Actuators {
            motor_pw_us: [Self::OFF_US; 4],
            armed: false,
        }
    }
}
