//! The vehicle file: airframe, motors and sensor noise, read by the simulator and by the
//! autopilot's mixer. Frames: body FRD, world NED. Units are SI unless a name says so.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The vehicle file shipped with the repository: the report's Phantom 1.
pub const DEFAULT_VEHICLE_TOML: &str = include_str!("../vehicle.toml");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub mass_kg: f64,
    /// Principal moments of inertia about body x, y, z, kg·m².
    pub inertia_kg_m2: [f64; 3],
    /// Distance from each rotor to the body x and y axes, m.
    pub arm_m: f64,
    pub motor: Motor,
    pub drag: Drag,
    pub sensors: Sensors,
    /// The flight battery, for the simulator's power model.
    #[serde(default)]
    pub battery: Battery,
}

/// A LiPo pack: open-circuit voltage from the state of charge, sag through an internal
/// resistance, and the current the motors draw.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Battery {
    /// Cells in series.
    pub cells: u32,
    pub capacity_mah: f64,
    /// Internal resistance of the whole pack, Ω.
    pub internal_r_ohm: f64,
    /// Open-circuit cell voltage, V, at the states of charge in `ocv_soc` (ascending).
    pub ocv_cell_v: Vec<f64>,
    pub ocv_soc: Vec<f64>,
    /// Current of one motor at full throttle, A; it scales with throttle^1.5 (shaft power
    /// ∝ ω³ with ω² ∝ throttle).
    pub motor_full_a: f64,
    /// Current of the avionics, A.
    pub avionics_a: f64,
    /// Pack voltage under load at which `motor.thrust_slope_n_per_ms` holds, V; rotor speed
    /// scales with the pack voltage, so thrust with its square.
    pub thrust_ref_v: f64,
}

impl Default for Battery {
    /// A 3S 2200 mAh LiPo (the Phantom 1's pack): 25 mΩ, 10 A per motor at full throttle.
    fn default() -> Self {
        Battery {
            cells: 3,
            capacity_mah: 2200.0,
            internal_r_ohm: 0.025,
            ocv_soc: vec![0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 1.0],
            ocv_cell_v: vec![3.30, 3.50, 3.60, 3.70, 3.82, 3.98, 4.20],
            motor_full_a: 10.0,
            avionics_a: 0.5,
            thrust_ref_v: 12.35,
        }
    }
}

impl Battery {
    /// Open-circuit pack voltage at a state of charge (0..1), V.
    pub fn ocv_v(&self, soc: f64) -> f64 {
        let (x, y) = (&self.ocv_soc, &self.ocv_cell_v);
        let s = soc.clamp(x[0], x[x.len() - 1]);
        let i = x.windows(2).position(|w| s <= w[1]).unwrap_or(x.len() - 2);
        let t = (s - x[i]) / (x[i + 1] - x[i]);
        (y[i] + t * (y[i + 1] - y[i])) * f64::from(self.cells)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    /// Thrust per rotor per millisecond of pulse above `pw_min_ms`, N/ms.
    pub thrust_slope_n_per_ms: f64,
    /// Pulse width at which the ESC stops the motor, ms.
    pub pw_min_ms: f64,
    /// Pulse width for full throttle, ms.
    pub pw_max_ms: f64,
    /// ESC update rate, Hz.
    pub esc_rate_hz: f64,
    /// Rotor speed at full throttle, rad/s.
    pub omega_max_rad_s: f64,
    /// First-order spin-up lag of the rotor speed, s.
    pub time_constant_s: f64,
    /// Drag torque per newton of thrust, m (b/k).
    pub torque_per_thrust_m: f64,
    /// Spin direction seen from above, +1 clockwise, per motor 1..4.
    pub spin: [i8; 4],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drag {
    /// Linear drag force per m/s of airspeed, N·s/m.
    pub linear_n_per_m_s: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensors {
    pub imu_rate_hz: f64,
    /// Gyro white noise, standard deviation per sample, rad/s.
    pub gyro_noise_rad_s: f64,
    /// Initial gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Gyro bias random walk, rad/s per sqrt(s).
    pub gyro_bias_walk_rad_s2: f64,
    /// Accelerometer white noise per sample, m/s².
    pub accel_noise_m_s2: f64,
    pub accel_bias_m_s2: [f64; 3],
    /// Accelerometer bias random walk, m/s² per sqrt(s).
    pub accel_bias_walk_m_s3: f64,
    /// Magnetometer white noise per sample, in field units.
    pub mag_noise: f64,
    /// Earth's field in NED, in field units.
    pub mag_field_ned: [f64; 3],
    /// Hard-iron offset added in the sensor frame.
    pub mag_hard_iron: [f64; 3],
    /// Soft-iron matrix applied to the body-frame field (rows).
    pub mag_soft_iron: [[f64; 3]; 3],
    /// Rotor vibration amplitude at full rotor speed, m/s²; it scales with speed².
    pub vibration_m_s2: f64,
    pub lidar_rate_hz: f64,
    pub lidar_noise_m: f64,
    pub lidar_max_m: f64,
    pub position_rate_hz: f64,
    pub position_noise_m: f64,
    pub velocity_noise_m_s: f64,
    /// Magnetometer sample rate, Hz (the MPU-9250's AK8963 runs at 100 Hz); IMU samples
    /// in between carry no magnetometer reading.
    #[serde(default = "default_mag_rate_hz")]
    pub mag_rate_hz: f64,
    /// Rotor vibration on the gyro at full rotor speed, rad/s; it scales with speed².
    #[serde(default = "default_gyro_vibration_rad_s")]
    pub gyro_vibration_rad_s: f64,
    /// The LIDAR gives no reading when its axis (body z) is tilted further than this
    /// from the vertical, degrees.
    #[serde(default = "default_lidar_max_tilt_deg")]
    pub lidar_max_tilt_deg: f64,
    /// The IMU board's mounting tilt on the airframe, roll and pitch, degrees (the level
    /// calibration finds it): sensor = R(roll, pitch, 0)ᵀ · body for gyro, accelerometer
    /// and magnetometer.
    #[serde(default)]
    pub imu_tilt_deg: [f64; 2],
}

// Defaults for fields added after the first vehicle files, so those still load.
fn default_mag_rate_hz() -> f64 {
    100.0
}

fn default_gyro_vibration_rad_s() -> f64 {
    0.02
}

fn default_lidar_max_tilt_deg() -> f64 {
    60.0
}

#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("cannot read vehicle file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("vehicle file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("vehicle file {path}: {field} = {value} is not physical ({why})")]
    Invalid {
        path: String,
        field: &'static str,
        value: f64,
        why: &'static str,
    },
}

impl Default for Vehicle {
    fn default() -> Self {
        Vehicle::from_toml_str(DEFAULT_VEHICLE_TOML, "params/vehicle.toml")
            .expect("the shipped vehicle file is valid")
    }
}

impl Vehicle {
    pub fn load(path: &Path) -> Result<Self, VehicleError> {
        let text = std::fs::read_to_string(path).map_err(|source| VehicleError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and checks a vehicle file; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, VehicleError> {
        let v: Vehicle = toml::from_str(text).map_err(|e| VehicleError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        v.validate(origin)?;
        Ok(v)
    }

    fn validate(&self, origin: &str) -> Result<(), VehicleError> {
        let b = &self.battery;
        let positive: [(&'static str, f64); 12] = [
            ("mass_kg", self.mass_kg),
            ("inertia_kg_m2[0]", self.inertia_kg_m2[0]),
            ("inertia_kg_m2[1]", self.inertia_kg_m2[1]),
            ("inertia_kg_m2[2]", self.inertia_kg_m2[2]),
            ("arm_m", self.arm_m),
            (
                "motor.thrust_slope_n_per_ms",
                self.motor.thrust_slope_n_per_ms,
            ),
            ("motor.omega_max_rad_s", self.motor.omega_max_rad_s),
            ("motor.time_constant_s", self.motor.time_constant_s),
            ("sensors.imu_rate_hz", self.sensors.imu_rate_hz),
            ("battery.capacity_mah", b.capacity_mah),
            ("battery.thrust_ref_v", b.thrust_ref_v),
            ("battery.cells", f64::from(b.cells)),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(VehicleError::Invalid {
                    path: origin.to_string(),
                    field,
                    value,
                    why: "must be a positive number",
                });
            }
        }
        let curve_ok = b.ocv_soc.len() >= 2
            && b.ocv_soc.len() == b.ocv_cell_v.len()
            && b.ocv_soc.windows(2).all(|w| w[1] > w[0])
            && b.ocv_cell_v.iter().all(|v| v.is_finite() && *v > 0.0);
        if !curve_ok {
            return Err(VehicleError::Invalid {
                path: origin.to_string(),
                field: "battery.ocv_soc",
                value: b.ocv_soc.len() as f64,
                why: "needs two or more ascending states of charge, one positive voltage each",
            });
        }
        if self.motor.pw_max_ms.partial_cmp(&self.motor.pw_min_ms)
            != Some(std::cmp::Ordering::Greater)
        {
            return Err(VehicleError::Invalid {
                path: origin.to_string(),
                field: "motor.pw_max_ms",
                value: self.motor.pw_max_ms,
                why: "must exceed motor.pw_min_ms",
            });
        }
        if self.max_total_thrust_n() <= self.mass_kg * crate::GRAVITY_M_S2 {
            return Err(VehicleError::Invalid {
                path: origin.to_string(),
                field: "motor.thrust_slope_n_per_ms",
                value: self.motor.thrust_slope_n_per_ms,
                why: "four rotors at full throttle cannot lift the mass",
            });
        }
        if self.motor.spin.iter().any(|s| s.abs() != 1) || self.motor.spin.iter().sum::<i8>() != 0 {
            return Err(VehicleError::Invalid {
                path: origin.to_string(),
                field: "motor.spin",
                value: f64::NAN,
                why: "each entry is +1 or -1, two of each",
            });
        }
        Ok(())
    }

    /// Thrust of one rotor at full throttle, N.
    pub fn max_rotor_thrust_n(&self) -> f64 {
        self.motor.thrust_slope_n_per_ms * (self.motor.pw_max_ms - self.motor.pw_min_ms)
    }

    pub fn max_total_thrust_n(&self) -> f64 {
        4.0 * self.max_rotor_thrust_n()
    }

    /// Thrust coefficient k in T = k·ω², N/(rad/s)².
    pub fn thrust_coeff(&self) -> f64 {
        self.max_rotor_thrust_n() / (self.motor.omega_max_rad_s * self.motor.omega_max_rad_s)
    }

    /// Pulse width that holds hover, ms.
    pub fn hover_pw_ms(&self) -> f64 {
        self.motor.pw_min_ms
            + self.mass_kg * crate::GRAVITY_M_S2 / 4.0 / self.motor.thrust_slope_n_per_ms
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Why the vehicle file `text` is refused.
    fn refusal(text: &str) -> String {
        Vehicle::from_toml_str(text, "test.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn shipped_vehicle_hovers_near_report_pulse() {
        let v = Vehicle::default();
        let hover = v.hover_pw_ms();
        assert!((hover - 1.428).abs() < 0.002, "hover at {hover} ms");
        assert!((v.max_total_thrust_n() / (v.mass_kg * crate::GRAVITY_M_S2) - 2.336).abs() < 0.01);
    }

    #[test]
    fn battery_curve_interpolates_and_a_bad_curve_is_refused() {
        let b = Vehicle::default().battery;
        assert!((b.ocv_v(1.0) - 12.6).abs() < 1e-9);
        assert!((b.ocv_v(0.35) - 3.0 * 3.76).abs() < 1e-9);
        assert!((b.ocv_v(-1.0) - 9.9).abs() < 1e-9);
        let text = DEFAULT_VEHICLE_TOML.replace(
            "ocv_soc = [0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 1.0]",
            "ocv_soc = [0.0, 0.05, 0.10, 0.20, 0.50, 0.50, 1.0]",
        );
        let err = refusal(&text);
        assert!(err.contains("battery.ocv_soc"), "{err}");
    }

    #[test]
    fn vehicle_too_heavy_to_lift_is_refused() {
        let text = DEFAULT_VEHICLE_TOML.replace("mass_kg = 1.0", "mass_kg = 3.0");
        let err = refusal(&text);
        assert!(err.contains("cannot lift"), "{err}");
    }

    #[test]
    fn vehicle_file_without_the_later_sensor_fields_still_loads() {
        let text: String = DEFAULT_VEHICLE_TOML
            .lines()
            .filter(|l| {
                !l.starts_with("mag_rate_hz")
                    && !l.starts_with("gyro_vibration_rad_s")
                    && !l.starts_with("lidar_max_tilt_deg")
            })
            .collect::<Vec<_>>()
            .join("\n");
        let v = Vehicle::from_toml_str(&text, "old.toml").unwrap();
        assert_eq!(v.sensors.mag_rate_hz, 100.0);
        assert_eq!(v.sensors.gyro_vibration_rad_s, 0.02);
        assert_eq!(v.sensors.lidar_max_tilt_deg, 60.0);
    }

    #[test]
    fn unknown_field_is_named() {
        let text = format!("{DEFAULT_VEHICLE_TOML}\nmass_lb = 2.2\n");
        let err = refusal(&text);
        assert!(err.contains("mass_lb"), "{err}");
    }
}
