//! The flight battery: a LiPo pack whose open-circuit voltage follows its state of charge
//! (the vehicle file's curve), sagging through its internal resistance under the motors'
//! current. The motors feel the sag: rotor speed scales with the pack voltage, so thrust
//! with its square (see `thrust_ref_v` in the vehicle file).
//!
//! Current model: each motor draws `motor_full_a · throttle^1.5` (shaft power ∝ ω³ and
//! ω² ∝ throttle), plus the avionics.

use autopilot::bringup::battery::BatterySample;

/// The power monitor's sample rate, Hz (an INA219 averaging 16 samples makes ~58 Hz).
pub const READING_HZ: f64 = 50.0;

#[derive(Clone, Debug)]
pub struct Battery {
    model: params::vehicle::Battery,
    /// State of charge, 0..1.
    soc: f64,
    current_a: f64,
    voltage_v: f64,
    /// Plugged in (the `battery disconnect` / `battery connect` lines; ESC calibration).
    connected: bool,
}

impl Battery {
    /// A full pack at rest.
    pub fn new(model: &params::vehicle::Battery) -> Self {
        let mut b = Battery {
            model: model.clone(),
            soc: 1.0,
            current_a: 0.0,
            voltage_v: 0.0,
            connected: true,
        };
        b.voltage_v = b.model.ocv_v(b.soc);
        b
    }

    /// The current the motors draw at these throttles (0..1 each), A.
    pub fn load_a(&self, throttle: [f64; 4]) -> f64 {
        let motors: f64 = throttle
            .iter()
            .map(|t| {
                let t = t.clamp(0.0, 1.0);
                // t^1.5 as t·√t: powf was a tenth of the simulator's time.
                self.model.motor_full_a * t * t.sqrt()
            })
            .sum();
        motors + self.model.avionics_a
    }

    /// Draws the current for `throttle` over `h_s` seconds.
    pub fn step(&mut self, throttle: [f64; 4], h_s: f64) {
        if !self.connected {
            // Unplugged: the monitor reads 0 V, and the ESCs (and so the rotors) have no power.
            (self.current_a, self.voltage_v) = (0.0, 0.0);
            return;
        }
        self.current_a = self.load_a(throttle);
        self.soc =
            (self.soc - self.current_a * h_s / 3600.0 / (self.model.capacity_mah * 1e-3)).max(0.0);
        self.voltage_v =
            (self.model.ocv_v(self.soc) - self.current_a * self.model.internal_r_ohm).max(0.0);
    }

    /// Sets the state of charge, 0..1 (the `battery PCT` fault).
    pub fn set_soc(&mut self, soc: f64) {
        self.soc = soc.clamp(0.0, 1.0);
        self.voltage_v =
            (self.model.ocv_v(self.soc) - self.current_a * self.model.internal_r_ohm).max(0.0);
    }

    /// Plugs the pack in or out.
    pub fn set_connected(&mut self, connected: bool) {
        self.connected = connected;
        if connected {
            self.set_soc(self.soc);
        } else {
            (self.current_a, self.voltage_v) = (0.0, 0.0);
        }
    }

    pub fn connected(&self) -> bool {
        self.connected
    }

    pub fn soc(&self) -> f64 {
        self.soc
    }

    /// Terminal voltage now, V.
    pub fn voltage_v(&self) -> f64 {
        self.voltage_v
    }

    pub fn current_a(&self) -> f64 {
        self.current_a
    }

    /// What the motors get relative to the voltage their thrust slope was measured at: the
    /// rotor speed factor.
    pub fn omega_scale(&self) -> f64 {
        self.voltage_v / self.model.thrust_ref_v
    }

    /// The power monitor's reading (exact; the INA219 resolves 4 mV and 20 mA).
    pub fn reading(&self) -> BatterySample {
        BatterySample {
            voltage_v: self.voltage_v,
            current_a: self.current_a,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use params::Vehicle;

    #[test]
    fn hover_current_drains_the_pack_at_its_capacity_and_sags_by_r_i() {
        let v = Vehicle::default();
        let mut b = Battery::new(&v.battery);
        let hover = (v.hover_pw_ms() - 1.0).clamp(0.0, 1.0);
        let i_hover = b.load_a([hover; 4]);
        // 4 × 10 A × 0.428^1.5 + 0.5 A.
        assert!((i_hover - 11.70).abs() < 0.05, "{i_hover}");
        for _ in 0..60_000 {
            b.step([hover; 4], 0.001);
        }
        // One minute at 11.7 A of 2200 mAh: 8.9 % used.
        let used = 1.0 - b.soc();
        assert!((used - i_hover / 60.0 / 2.2).abs() < 1e-6, "{used}");
        let sag = v.battery.ocv_v(b.soc()) - b.voltage_v();
        assert!((sag - i_hover * 0.025).abs() < 1e-9, "{sag}");
        // A fresh pack at hover gives the thrust the vehicle file was fitted at, ±1 %.
        let mut fresh = Battery::new(&v.battery);
        fresh.step([hover; 4], 0.001);
        assert!((fresh.omega_scale().powi(2) - 1.0).abs() < 0.01);
    }

    #[test]
    fn a_full_throttle_punch_sags_a_volt_and_a_low_pack_loses_thrust() {
        let v = Vehicle::default();
        let mut b = Battery::new(&v.battery);
        b.step([1.0; 4], 0.001);
        assert!((b.current_a() - 40.5).abs() < 1e-9);
        assert!((v.battery.ocv_v(b.soc()) - b.voltage_v() - 1.0125).abs() < 1e-3);
        b.set_soc(0.10);
        b.step([0.43; 4], 0.001);
        // (3 × 3.60 V − 0.29 V hover sag) / 12.35 V = 0.851 of the rotor speed, so 0.72
        // of the fitted thrust (the vehicle file: 12.6 → 11.1 V is ×0.78).
        let thrust = b.omega_scale().powi(2);
        assert!((thrust - 0.724).abs() < 0.005, "{thrust}");
    }
}
