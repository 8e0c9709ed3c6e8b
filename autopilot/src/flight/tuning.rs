//! Parameter changes on the running core: range-checked, applied together, and for the
//! LQR weights re-solved (and, for the attitude weights, validated over the flight
//! envelope) before anything is committed, so a refusal changes nothing.

use super::config::{
    attitude_integrator, attitude_weights, mission_config, position_limits, position_weights,
    safety_config, tick_params, ParamCheck, ATTITUDE_WEIGHTS,
};
use super::types::SetParamError;
use super::FlightCore;
use crate::bringup::battery::BatteryConfig;
use crate::bringup::rc::RcConfig;
use crate::control::attitude::{SolveConfig, WeightsError};
use crate::control::mixer::Mixer;
use crate::manual::ManualConfig;
use crate::nav::NavigatorConfig;
use nalgebra::Vector3;
use params::Param;

impl FlightCore {
    /// Sets several parameters at once, applied together; any refusal changes none.
    pub fn set_params(&mut self, values: &[(Param, f64)]) -> Result<(), SetParamError> {
        let old = self.params.clone();
        for (p, v) in values {
            if let Err(e) = self.params.set(*p, *v) {
                self.params = old;
                return Err(e.into());
            }
        }
        if let Err(source) = self.apply_params() {
            let name = values.first().map_or("", |(p, _)| p.name()).to_string();
            self.params = old;
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(SetParamError::Unsolvable {
                name,
                value: values.first().map_or(0.0, |(_, v)| *v),
                source: Box::new(source),
            });
        }
        Ok(())
    }

    /// Sets a parameter and applies it at once: new LQR weights re-solve the gains. A value
    /// out of range, or weights that leave the Riccati equation unsolvable, change nothing.
    pub fn set_param(&mut self, param: Param, value: f64) -> Result<f64, SetParamError> {
        let old = self.params.set(param, value)?;
        if let Err(source) = self.apply_params() {
            self.params
                .set(param, old)
                .expect("the old value was valid");
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(SetParamError::Unsolvable {
                name: param.name().to_string(),
                value,
                source: Box::new(source),
            });
        }
        Ok(old)
    }

    /// The first half of [`FlightCore::set_param`] for a caller on the control thread: the
    /// cheap range check now, and, for an attitude LQR weight, the flight-envelope check (a
    /// few hundred Riccati solves) as a [`ParamCheck`] to run on another thread and hand to
    /// [`FlightCore::finish_set_param`]. `Ok(None)`: nothing costly to check, so call
    /// `set_param`.
    pub fn begin_set_param(
        &self,
        param: Param,
        value: f64,
    ) -> Result<Option<ParamCheck>, SetParamError> {
        param.def().check(value)?;
        if !ATTITUDE_WEIGHTS.contains(&param) {
            return Ok(None);
        }
        let mut candidate = self.params.clone();
        candidate.set(param, value)?;
        Ok(Some(ParamCheck {
            param,
            value,
            inertia_kg_m2: Vector3::from(self.vehicle.inertia_kg_m2),
            weights: attitude_weights(&candidate),
            verdict: None,
        }))
    }

    /// Applies a change whose [`ParamCheck::run`] has run: refused if the check failed, or
    /// if the attitude weights changed since it began (then begin again).
    pub fn finish_set_param(&mut self, check: &ParamCheck) -> Result<f64, SetParamError> {
        let unsolvable = |source: WeightsError| SetParamError::Unsolvable {
            name: check.param.name().to_string(),
            value: check.value,
            source: Box::new(source),
        };
        match check.verdict {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(unsolvable(e)),
            None => panic!("finish_set_param before ParamCheck::run"),
        }
        let mut candidate = self.params.clone();
        candidate.set(check.param, check.value)?;
        if attitude_weights(&candidate) != check.weights {
            return Err(SetParamError::Stale(check.param.name()));
        }
        let old = self.params.set(check.param, check.value)?;
        if let Err(source) = self.apply_params_checked(true) {
            self.params
                .set(check.param, old)
                .expect("the old value was valid");
            self.apply_params()
                .expect("the old parameters solved before");
            return Err(unsolvable(source));
        }
        Ok(old)
    }

    fn apply_params(&mut self) -> Result<(), WeightsError> {
        self.apply_params_checked(false)
    }

    /// `envelope_checked`: the attitude weights already passed `validate_envelope`.
    fn apply_params_checked(&mut self, envelope_checked: bool) -> Result<(), WeightsError> {
        let p = &self.params;
        // Solve both before committing either, so a refusal leaves both loops untouched.
        let att = attitude_weights(p);
        let pos = position_weights(p);
        crate::control::position::axis_gains(self.vehicle.mass_kg, &pos)?;
        if envelope_checked {
            self.ctl.att.set_weights_envelope_checked(att)?;
        } else {
            self.ctl.att.set_weights(att)?;
        }
        self.ctl.pos.set_weights(pos)?;
        self.ctl.att.set_integrator(attitude_integrator(p));
        self.ctl.att.set_solve(SolveConfig::from_params(p));
        self.ctl.pos.set_limits(position_limits(p));
        self.safety = safety_config(p);
        self.tick = tick_params(p);
        self.pilot.cfg = ManualConfig::from_params(p);
        self.sense.nav.set_config(NavigatorConfig::from_params(p));
        self.battery.set_config(BatteryConfig::from_params(p));
        self.sense.rc_cfg = RcConfig::from_params(p);
        self.ctl.mixer = Mixer::new(&self.vehicle, self.tick.idle_pw_us);
        if let Some(r) = self.runner.as_mut() {
            r.set_config(mission_config(p));
        }
        Ok(())
    }
}
