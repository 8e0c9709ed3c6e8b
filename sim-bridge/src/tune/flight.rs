//! One run's flight: the experiments it flies by a [`Setup`] and the figures it returns.

use super::sample::{Axis, Draw};
use crate::experiments::{gust_in, hover_in, pitch_step_in, position_step_in, yaw_step_in, Setup};
use params::{ParamSet, Vehicle};

/// Which experiments each run flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExperimentSet {
    /// 10° pitch step at heading 0.
    pub pitch: bool,
    /// 1 m north + 1 m up position step at heading 0.
    pub position: bool,
    pub yaw90: bool,
    pub yaw170: bool,
    /// 2 m/s 1−cos gust.
    pub gust: bool,
    /// Hover this long, s; `None` skips it.
    pub hover_s: Option<f64>,
}

impl ExperimentSet {
    pub const ALL_NAMES: [&'static str; 6] =
        ["pitch", "position", "yaw90", "yaw170", "gust", "hover"];

    /// All six, the hover 60 s (the report's experiments).
    pub fn all() -> Self {
        ExperimentSet {
            pitch: true,
            position: true,
            yaw90: true,
            yaw170: true,
            gust: true,
            hover_s: Some(60.0),
        }
    }

    /// Parses a comma-separated list of [`Self::ALL_NAMES`]; the hover lasts `hover_s`.
    pub fn parse(list: &str, hover_s: f64) -> Result<Self, String> {
        let mut set = Self::parse_empty();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match name {
                "pitch" => set.pitch = true,
                "position" => set.position = true,
                "yaw90" => set.yaw90 = true,
                "yaw170" => set.yaw170 = true,
                "gust" => set.gust = true,
                "hover" => set.hover_s = Some(hover_s),
                other => {
                    return Err(format!(
                        "--experiments: unknown experiment {other:?} (one of {})",
                        Self::ALL_NAMES.join(", ")
                    ))
                }
            }
        }
        if set == Self::parse_empty() {
            return Err("--experiments: name at least one experiment".into());
        }
        if !(hover_s.is_finite() && hover_s > 0.0) {
            return Err(format!("--hover-s must be positive, not {hover_s}"));
        }
        Ok(set)
    }

    fn parse_empty() -> Self {
        ExperimentSet {
            pitch: false,
            position: false,
            yaw90: false,
            yaw170: false,
            gust: false,
            hover_s: None,
        }
    }
}

/// The figures of one run; NaN where the experiment was not flown or failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Figures {
    pub pitch_overshoot_pct: f64,
    pub pitch_rise_s: f64,
    /// Largest motor pulse during the pitch step, µs.
    pub pitch_peak_pw_us: f64,
    pub pos_north_overshoot_pct: f64,
    pub pos_north_rise_s: f64,
    pub pos_up_overshoot_pct: f64,
    pub yaw90_settle_s: f64,
    pub yaw170_settle_s: f64,
    /// Largest tilt in either yaw step, deg.
    pub yaw_max_tilt_deg: f64,
    pub gust_max_dev_m: f64,
    pub hover_tilt_rms_deg: f64,
    pub hover_alt_rms_m: f64,
}

/// Column names of [`Figures`], in [`Figures::values`] order.
pub const FIGURE_NAMES: [&str; 12] = [
    "pitch_overshoot_pct",
    "pitch_rise_s",
    "pitch_peak_pw_us",
    "pos_north_overshoot_pct",
    "pos_north_rise_s",
    "pos_up_overshoot_pct",
    "yaw90_settle_s",
    "yaw170_settle_s",
    "yaw_max_tilt_deg",
    "gust_max_dev_m",
    "hover_tilt_rms_deg",
    "hover_alt_rms_m",
];

impl Figures {
    pub(super) const NONE: Figures = Figures {
        pitch_overshoot_pct: f64::NAN,
        pitch_rise_s: f64::NAN,
        pitch_peak_pw_us: f64::NAN,
        pos_north_overshoot_pct: f64::NAN,
        pos_north_rise_s: f64::NAN,
        pos_up_overshoot_pct: f64::NAN,
        yaw90_settle_s: f64::NAN,
        yaw170_settle_s: f64::NAN,
        yaw_max_tilt_deg: f64::NAN,
        gust_max_dev_m: f64::NAN,
        hover_tilt_rms_deg: f64::NAN,
        hover_alt_rms_m: f64::NAN,
    };

    /// The inverse of [`Self::values`].
    pub fn from_values(v: [f64; 12]) -> Figures {
        Figures {
            pitch_overshoot_pct: v[0],
            pitch_rise_s: v[1],
            pitch_peak_pw_us: v[2],
            pos_north_overshoot_pct: v[3],
            pos_north_rise_s: v[4],
            pos_up_overshoot_pct: v[5],
            yaw90_settle_s: v[6],
            yaw170_settle_s: v[7],
            yaw_max_tilt_deg: v[8],
            gust_max_dev_m: v[9],
            hover_tilt_rms_deg: v[10],
            hover_alt_rms_m: v[11],
        }
    }

    pub fn values(&self) -> [f64; 12] {
        [
            self.pitch_overshoot_pct,
            self.pitch_rise_s,
            self.pitch_peak_pw_us,
            self.pos_north_overshoot_pct,
            self.pos_north_rise_s,
            self.pos_up_overshoot_pct,
            self.yaw90_settle_s,
            self.yaw170_settle_s,
            self.yaw_max_tilt_deg,
            self.gust_max_dev_m,
            self.hover_tilt_rms_deg,
            self.hover_alt_rms_m,
        ]
    }
}

/// The setup a run flies: `base` with the point's weights, the draw's plant, the vehicle
/// file as the flight core's model.
pub fn setup_for(
    base: &ParamSet,
    vehicle: &Vehicle,
    axes: &[Axis],
    point: &[f64],
    draw: &Draw,
) -> Result<Setup, String> {
    let mut params = base.clone();
    for (a, v) in axes.iter().zip(point) {
        params
            .set_by_name(&a.name, *v)
            .map_err(|e| format!("{} = {v}: {e}", a.name))?;
    }
    Ok(Setup {
        plant: draw.plant(vehicle),
        model: vehicle.clone(),
        params,
        seed: draw.seed,
        noise: true,
    })
}

/// Flies the selected experiments by `setup`. A refused weight set or a flight that could
/// not finish (a take-off that never completes) is an `Err` naming why.
pub fn fly(setup: &Setup, set: &ExperimentSet) -> Result<Figures, String> {
    // Weights the Riccati solver refuses never fly: say so instead of panicking below.
    autopilot::flight::FlightCore::new(setup.model.clone(), setup.params.clone())
        .map_err(|e| format!("weights refused: {e}"))?;
    let setup = setup.clone();
    let set = *set;
    // An unflyable point panics inside the experiment (its take-off assertion); that is a
    // result of the sweep, not a bug of the tool.
    std::panic::catch_unwind(move || {
        let mut f = Figures::NONE;
        if set.pitch {
            let s = pitch_step_in(&setup, 0.0, 10.0);
            f.pitch_overshoot_pct = s.overshoot_pct;
            f.pitch_rise_s = s.rise_s;
            f.pitch_peak_pw_us = s.peak_pw_us;
        }
        if set.position {
            let p = position_step_in(&setup, 0.0);
            f.pos_north_overshoot_pct = p.north.overshoot_pct;
            f.pos_north_rise_s = p.north.rise_s;
            f.pos_up_overshoot_pct = p.up.overshoot_pct;
        }
        let mut yaw_tilt = f64::NAN;
        if set.yaw90 {
            let y = yaw_step_in(&setup, 90.0);
            f.yaw90_settle_s = y.settle_s;
            yaw_tilt = y.max_tilt_deg;
        }
        if set.yaw170 {
            let y = yaw_step_in(&setup, 170.0);
            f.yaw170_settle_s = y.settle_s;
            yaw_tilt = yaw_tilt.max(y.max_tilt_deg);
        }
        f.yaw_max_tilt_deg = yaw_tilt;
        if set.gust {
            f.gust_max_dev_m = gust_in(&setup, 2.0).max_deviation_m;
        }
        if let Some(s) = set.hover_s {
            let h = hover_in(&setup, s);
            f.hover_tilt_rms_deg = h.attitude_rms_deg;
            f.hover_alt_rms_m = h.altitude_rms_m;
        }
        f
    })
    .map_err(|payload| {
        let msg = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "panicked".into());
        format!("flight failed: {msg}")
    })
}
