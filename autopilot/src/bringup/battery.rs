//! The battery estimate: load-sag-compensated voltage, remaining charge, charge used, and
//! the warning level (PX4's `Battery` with BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR).
//! Pure: it takes power-monitor readings and their time, and returns numbers.
//!
//! A LiPo's terminal voltage is `V = E − R·I`: the open-circuit voltage `E` (which tells the
//! charge) less the sag through the internal resistance `R`. A take-off punch draws four
//! times the hover current and sags a 3S pack by a volt, which read naively is a third of
//! the charge gone. So the estimate adds `R·I` back. `R` comes from BAT_R_INTERNAL or, at
//! -1, from the readings themselves: the changes of voltage and current from one reading
//! to the next (E moves by microvolts in 20 ms, the load by amperes) are regressed against
//! each other, `R = −Σ ΔI·ΔV / Σ ΔI²` over the last minute. A voltage step at a steady
//! current (a connector, a cell failing) has ΔI ≈ 0 and barely moves it.

use params::{Param, ParamSet};

/// One power-monitor reading: the pack's terminal voltage and the current out of it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BatterySample {
    pub voltage_v: f64,
    /// Current drawn from the pack, A (positive discharging).
    pub current_a: f64,
}

/// Warning levels, in order of severity. A level once reached stays until restart, as in
/// PX4: a sagging pack that recovers at rest is still nearly empty.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub enum BatteryLevel {
    #[default]
    Ok,
    /// Below BAT_LOW_THR: warn.
    Low,
    /// Below BAT_CRIT_THR: arming is refused; a flying vehicle lands.
    Critical,
    /// Below BAT_EMERGEN_THR: land at once.
    Emergency,
}

impl BatteryLevel {
    pub fn as_str(&self) -> &'static str {
        match self {
            BatteryLevel::Ok => "ok",
            BatteryLevel::Low => "low",
            BatteryLevel::Critical => "critical",
            BatteryLevel::Emergency => "emergency",
        }
    }
}

/// The BAT_* parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatteryConfig {
    pub n_cells: u32,
    /// Cell voltages at rest for 0 % and 100 %, V.
    pub v_empty_v: f64,
    pub v_charged_v: f64,
    /// `None`: unknown, the voltage alone tells the charge.
    pub capacity_mah: Option<f64>,
    /// Pack resistance, Ω; `None`: estimated from the readings.
    pub fixed_r_ohm: Option<f64>,
    pub low_thr: f64,
    pub crit_thr: f64,
    pub emergency_thr: f64,
}

impl BatteryConfig {
    pub fn from_params(p: &ParamSet) -> Self {
        let capacity = p.get(Param::BAT_CAPACITY);
        let r = p.get(Param::BAT_R_INTERNAL);
        BatteryConfig {
            n_cells: p.get(Param::BAT_N_CELLS).max(1.0) as u32,
            v_empty_v: p.get(Param::BAT_V_EMPTY),
            v_charged_v: p.get(Param::BAT_V_CHARGED),
            capacity_mah: (capacity > 0.0).then_some(capacity),
            fixed_r_ohm: (r >= 0.0).then_some(r),
            low_thr: p.get(Param::BAT_LOW_THR),
            crit_thr: p.get(Param::BAT_CRIT_THR),
            emergency_thr: p.get(Param::BAT_EMERGEN_THR),
        }
    }
}

/// The estimate after the latest reading.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BatteryState {
    /// As measured, V and A.
    pub voltage_v: f64,
    pub current_a: f64,
    /// Terminal voltage plus the sag `R·I`, low-passed: the pack's voltage at rest, V.
    pub compensated_v: f64,
    /// The resistance in use, Ω.
    pub internal_r_ohm: f64,
    /// Charge drawn since start, mAh.
    pub consumed_mah: f64,
    /// Remaining charge, 0..1.
    pub remaining: f64,
    pub level: BatteryLevel,
}

/// Prior pack resistance before the readings have shown enough load change, Ω per cell
/// (a healthy LiPo: 5–10 mΩ per cell).
const PRIOR_R_PER_CELL_OHM: f64 = 0.008;
/// The memory of the regression sums, s.
const COV_TAU_S: f64 = 60.0;
/// The current changes must reach this mean square before `R` is trusted, A² (a take-off
/// is hundreds of times more).
const MIN_CURRENT_VAR_A2: f64 = 2e-3;
/// Largest plausible pack resistance, Ω; beyond it the regression is noise.
const MAX_R_OHM: f64 = 0.2;
/// Low-pass of the compensated voltage, s: noise and what the compensation misses.
const VOLTAGE_TAU_S: f64 = 1.0;
/// Readings further apart than this restart the filters, s (a monitor that dropped out).
const MAX_GAP_S: f64 = 1.0;

#[derive(Clone, Debug)]
pub struct BatteryEstimator {
    cfg: BatteryConfig,
    last_us: Option<u64>,
    /// The previous reading, for the changes.
    last: BatterySample,
    cov_iv: f64,
    var_i: f64,
    filtered_v: f64,
    /// The voltage-based charge when counting started, 0..1.
    start_remaining: Option<f64>,
    state: Option<BatteryState>,
}

impl BatteryEstimator {
    pub fn new(cfg: BatteryConfig) -> Self {
        BatteryEstimator {
            cfg,
            last_us: None,
            last: BatterySample::default(),
            cov_iv: 0.0,
            var_i: 0.0,
            filtered_v: 0.0,
            start_remaining: None,
            state: None,
        }
    }

    /// New parameters; the estimate so far (charge used, resistance, level) is kept.
    pub fn set_config(&mut self, cfg: BatteryConfig) {
        self.cfg = cfg;
    }

    /// The estimate, once a reading has arrived.
    pub fn state(&self) -> Option<&BatteryState> {
        self.state.as_ref()
    }

    pub fn level(&self) -> BatteryLevel {
        self.state.map(|s| s.level).unwrap_or_default()
    }

    /// The pack resistance in use, Ω.
    pub fn internal_r_ohm(&self) -> f64 {
        if let Some(r) = self.cfg.fixed_r_ohm {
            return r;
        }
        if self.var_i >= MIN_CURRENT_VAR_A2 {
            (-self.cov_iv / self.var_i).clamp(0.0, MAX_R_OHM)
        } else {
            PRIOR_R_PER_CELL_OHM * f64::from(self.cfg.n_cells)
        }
    }

    /// Charge from a rested cell voltage, 0..1 (linear between BAT_V_EMPTY and
    /// BAT_V_CHARGED, as PX4).
    pub fn remaining_from_cell_v(&self, cell_v: f64) -> f64 {
        ((cell_v - self.cfg.v_empty_v) / (self.cfg.v_charged_v - self.cfg.v_empty_v))
            .clamp(0.0, 1.0)
    }

    /// One reading at `now_us`. Returns the new level when it became more severe. A
    /// non-finite or negative voltage is ignored.
    pub fn update(&mut self, s: &BatterySample, now_us: u64) -> Option<BatteryLevel> {
        if !(s.voltage_v.is_finite() && s.voltage_v >= 0.0 && s.current_a.is_finite()) {
            return None;
        }
        let dt_s = self.last_us.map(|t| now_us.saturating_sub(t) as f64 * 1e-6);
        self.last_us = Some(now_us);
        let fresh = match dt_s {
            Some(dt) if dt <= MAX_GAP_S => Some(dt),
            _ => None,
        };
        let last = std::mem::replace(&mut self.last, *s);
        let Some(dt) = fresh else {
            // First reading (or after a drop-out): the changes start from here.
            let comp = s.voltage_v + self.internal_r_ohm() * s.current_a;
            self.filtered_v = comp;
            return self.finish(s, comp, 0.0);
        };
        // Changes since the last reading, regressed into R.
        let a_cov = 1.0 - (-dt / COV_TAU_S).exp();
        let (dv, di) = (s.voltage_v - last.voltage_v, s.current_a - last.current_a);
        self.cov_iv += a_cov * (di * dv - self.cov_iv);
        self.var_i += a_cov * (di * di - self.var_i);

        let comp = s.voltage_v + self.internal_r_ohm() * s.current_a;
        self.filtered_v += (1.0 - (-dt / VOLTAGE_TAU_S).exp()) * (comp - self.filtered_v);
        let used_mah = s.current_a.max(0.0) * dt / 3.6;
        self.finish(s, self.filtered_v, used_mah)
    }

    fn finish(&mut self, s: &BatterySample, comp_v: f64, used_mah: f64) -> Option<BatteryLevel> {
        let consumed_mah = self.state.map_or(0.0, |st| st.consumed_mah) + used_mah;
        let by_voltage = self.remaining_from_cell_v(comp_v / f64::from(self.cfg.n_cells));
        let start = *self.start_remaining.get_or_insert(by_voltage);
        // The lower of the two: the charge count drifts with a wrong capacity, the voltage
        // with a wrong resistance; either one low is reason enough to come down.
        let remaining = match self.cfg.capacity_mah {
            Some(cap) => by_voltage.min((start - consumed_mah / cap).clamp(0.0, 1.0)),
            None => by_voltage,
        };
        let before = self.level();
        let now = level_for(&self.cfg, remaining).max(before);
        self.state = Some(BatteryState {
            voltage_v: s.voltage_v,
            current_a: s.current_a,
            compensated_v: comp_v,
            internal_r_ohm: self.internal_r_ohm(),
            consumed_mah,
            remaining,
            level: now,
        });
        (now > before).then_some(now)
    }
}

/// The level a remaining charge (0..1) falls into.
pub fn level_for(cfg: &BatteryConfig, remaining: f64) -> BatteryLevel {
    if remaining < cfg.emergency_thr {
        BatteryLevel::Emergency
    } else if remaining < cfg.crit_thr {
        BatteryLevel::Critical
    } else if remaining < cfg.low_thr {
        BatteryLevel::Low
    } else {
        BatteryLevel::Ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> BatteryConfig {
        BatteryConfig::from_params(&ParamSet::default())
    }

    /// A 3S pack: E from a linear charge curve 3.5..4.05 V/cell, R = 25 mΩ.
    struct Pack {
        soc: f64,
        r_ohm: f64,
        capacity_mah: f64,
    }

    impl Pack {
        fn read(&mut self, current_a: f64, dt_s: f64) -> BatterySample {
            self.soc -= current_a * dt_s / 3.6 / self.capacity_mah;
            let e = 3.0 * (3.5 + 0.55 * self.soc);
            BatterySample {
                voltage_v: e - self.r_ohm * current_a,
                current_a,
            }
        }
    }

    /// An aged pack (45 mΩ, well above the 24 mΩ prior), hover current with a take-off punch (4 s at 2 A on the ground, 1.5 s at 40 A,
    /// then 12 A), 50 Hz readings; returns the lowest remaining seen and the levels.
    fn fly(est: &mut BatteryEstimator, soc: f64, seconds: f64) -> (f64, Vec<BatteryLevel>) {
        let mut pack = Pack {
            soc,
            r_ohm: 0.045,
            capacity_mah: 2200.0,
        };
        let (mut lowest, mut levels) = (1.0f64, Vec::new());
        let n = (seconds * 50.0) as u64;
        for k in 0..n {
            let t = k as f64 * 0.02;
            let i = if t < 4.0 {
                2.0
            } else if t < 5.5 {
                40.0
            } else {
                12.0
            };
            if let Some(l) = est.update(&pack.read(i, 0.02), k * 20_000) {
                levels.push(l);
            }
            lowest = lowest.min(est.state().unwrap().remaining);
        }
        (lowest, levels)
    }

    #[test]
    fn a_take_off_punch_at_30_percent_does_not_trigger_a_false_warning() {
        let mut est = BatteryEstimator::new(cfg());
        let (lowest, levels) = fly(&mut est, 0.30, 20.0);
        assert!(levels.is_empty(), "{levels:?}");
        // The pack really ends at 30 % − 67 mAh / 2200 mAh = 27.0 %.
        assert!(lowest > 0.24, "lowest remaining {lowest}");
        let r = est.internal_r_ohm();
        assert!((r - 0.045).abs() < 0.003, "estimated R {r} Ω");
        let st = est.state().unwrap();
        // 2 A for 4 s, 40 A for 1.5 s, 12 A for 14.5 s.
        let expected_mah = (2.0 * 4.0 + 40.0 * 1.5 + 12.0 * 14.5) / 3.6;
        assert!(
            (st.consumed_mah - expected_mah).abs() < 1.0,
            "{}",
            st.consumed_mah
        );
    }

    #[test]
    fn without_the_compensation_the_same_punch_reads_critical() {
        // The counter-test: with R forced to 0 the sag alone drops the estimate.
        let mut est = BatteryEstimator::new(BatteryConfig {
            fixed_r_ohm: Some(0.0),
            ..cfg()
        });
        let (lowest, levels) = fly(&mut est, 0.30, 20.0);
        assert!(lowest < 0.1, "lowest remaining {lowest}");
        assert!(
            levels.iter().any(|l| *l >= BatteryLevel::Critical),
            "{levels:?}"
        );
    }

    #[test]
    fn levels_follow_the_thresholds_and_only_rise() {
        let mut est = BatteryEstimator::new(BatteryConfig {
            capacity_mah: None,
            ..cfg()
        });
        let at = |rem: f64| BatterySample {
            voltage_v: 3.0 * (3.5 + 0.55 * rem),
            current_a: 0.0,
        };
        let mut t = 0;
        let mut feed = |est: &mut BatteryEstimator, rem: f64| {
            let mut out = Vec::new();
            for _ in 0..500 {
                t += 20_000;
                out.extend(est.update(&at(rem), t));
            }
            out
        };
        assert_eq!(feed(&mut est, 0.5), vec![]);
        assert!((est.state().unwrap().remaining - 0.5).abs() < 1e-6);
        assert_eq!(feed(&mut est, 0.14), vec![BatteryLevel::Low]);
        assert_eq!(feed(&mut est, 0.06), vec![BatteryLevel::Critical]);
        // Recovering at rest does not clear it.
        assert_eq!(feed(&mut est, 0.5), vec![]);
        assert_eq!(est.level(), BatteryLevel::Critical);
        assert_eq!(feed(&mut est, 0.04), vec![BatteryLevel::Emergency]);
    }

    #[test]
    fn a_jump_straight_to_emergency_reports_emergency_once() {
        let mut est = BatteryEstimator::new(cfg());
        assert_eq!(
            est.update(
                &BatterySample {
                    voltage_v: 10.5,
                    current_a: 0.0
                },
                0
            ),
            Some(BatteryLevel::Emergency)
        );
        assert_eq!(
            est.update(
                &BatterySample {
                    voltage_v: 10.5,
                    current_a: 0.0
                },
                20_000
            ),
            None
        );
    }

    #[test]
    fn the_charge_count_lowers_the_estimate_when_the_voltage_holds_up() {
        // A pack whose voltage stays at 80 % while 2000 of 2200 mAh are drawn: the count
        // says 80 % − 91 % < 0, so it reads empty. (R = 0: the reading is the rest voltage.)
        let mut est = BatteryEstimator::new(BatteryConfig {
            fixed_r_ohm: Some(0.0),
            ..cfg()
        });
        let s = BatterySample {
            voltage_v: 3.0 * (3.5 + 0.55 * 0.8),
            current_a: 20.0,
        };
        let mut t = 0;
        // 2000 mAh at 20 A = 360 s.
        for _ in 0..18_000 {
            t += 20_000;
            est.update(&s, t);
        }
        let st = est.state().unwrap();
        assert!(
            (st.consumed_mah - 2000.0).abs() < 1.0,
            "{}",
            st.consumed_mah
        );
        assert_eq!(st.remaining, 0.0);
        assert_eq!(st.level, BatteryLevel::Emergency);
    }

    #[test]
    fn a_voltage_step_at_a_steady_current_leaves_the_resistance_alone() {
        let mut est = BatteryEstimator::new(cfg());
        fly(&mut est, 0.5, 20.0);
        let before = est.internal_r_ohm();
        // The pack loses 0.6 V at 12 A (a cell going soft): a change of E, not of R.
        let mut t = 20 * 1_000_000;
        for k in 0..500 {
            t += 20_000;
            let v = 3.0 * (3.5 + 0.55 * 0.45) - 0.045 * 12.0 - if k > 10 { 0.6 } else { 0.0 };
            est.update(
                &BatterySample {
                    voltage_v: v,
                    current_a: 12.0,
                },
                t,
            );
        }
        let after = est.internal_r_ohm();
        assert!((after - before).abs() < 1e-3, "R {before} -> {after} Ω");
        let rested = est.state().unwrap().compensated_v;
        assert!(
            (rested - (3.0 * (3.5 + 0.55 * 0.45) - 0.6)).abs() < 0.02,
            "{rested}"
        );
    }

    #[test]
    fn bad_readings_are_ignored() {
        let mut est = BatteryEstimator::new(cfg());
        for v in [f64::NAN, f64::INFINITY, -1.0] {
            assert_eq!(
                est.update(
                    &BatterySample {
                        voltage_v: v,
                        current_a: 1.0
                    },
                    0
                ),
                None
            );
        }
        assert!(est.state().is_none());
    }
}
