//! The weight points (a grid or a Latin hypercube over the swept axes) and the
//! Monte-Carlo draws of vehicle uncertainty each point is flown by.

use params::Vehicle;
use rand::{RngExt, SeedableRng};

/// Parameters a sweep may vary.
pub const TUNABLE_PREFIXES: [&str; 2] = ["ATT_LQR_", "POS_LQR_"];

/// Parameters that are not weights even though they share the prefix.
const NOT_WEIGHTS: [&str; 3] = ["ATT_LQR_SOLVE", "ATT_LQR_REUSE_Q", "ATT_LQR_REUSE_W"];

/// One swept parameter and its range.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub name: String,
    pub min: f64,
    pub max: f64,
    /// Sample evenly in log10 (weights span decades) rather than linearly.
    pub log: bool,
}

impl Axis {
    /// Parses `NAME`, `NAME=MIN:MAX` or `NAME=MIN:MAX:log|lin`. Without a range the
    /// parameter table's range is used. Log spacing is the default when MIN > 0 and
    /// MAX/MIN ≥ 10. The name must be an LQR weight, the range inside the table's.
    pub fn parse(spec: &str) -> Result<Axis, String> {
        let (name, range) = match spec.split_once('=') {
            Some((n, r)) => (n.trim(), Some(r.trim())),
            None => (spec.trim(), None),
        };
        let def = params::TABLE
            .iter()
            .find(|p| p.name == name)
            .ok_or_else(|| format!("--axis {spec}: no parameter named {name}"))?;
        if !TUNABLE_PREFIXES.iter().any(|p| name.starts_with(p)) || NOT_WEIGHTS.contains(&name) {
            return Err(format!(
                "--axis {spec}: {name} is not an LQR weight (ATT_LQR_Q_*, ATT_LQR_R, POS_LQR_*)"
            ));
        }
        let (min, max, scale) = match range {
            None => (def.min, def.max, None),
            Some(r) => {
                let parts: Vec<&str> = r.split(':').collect();
                if !(2..=3).contains(&parts.len()) {
                    return Err(format!(
                        "--axis {spec}: the range must be MIN:MAX or MIN:MAX:log|lin"
                    ));
                }
                let num = |s: &str| {
                    s.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| format!("--axis {spec}: {s:?} is not a number"))
                };
                (
                    num(parts[0])?,
                    num(parts[1])?,
                    parts.get(2).map(|s| s.trim()),
                )
            }
        };
        if min > max {
            return Err(format!("--axis {spec}: MIN {min} is above MAX {max}"));
        }
        if min < def.min || max > def.max {
            return Err(format!(
                "--axis {spec}: {min}..{max} leaves {name}'s range [{}, {}]",
                def.min, def.max
            ));
        }
        let log = match scale {
            Some("log") => {
                if min <= 0.0 {
                    return Err(format!("--axis {spec}: a log axis needs MIN > 0"));
                }
                true
            }
            Some("lin") => false,
            Some(other) => return Err(format!("--axis {spec}: scale {other:?} is not log or lin")),
            None => min > 0.0 && max >= 10.0 * min,
        };
        Ok(Axis {
            name: name.to_string(),
            min,
            max,
            log,
        })
    }

    /// The value at fraction `u` ∈ [0, 1] of the axis.
    pub fn at(&self, u: f64) -> f64 {
        if self.log {
            10f64.powf(self.min.log10() + u * (self.max.log10() - self.min.log10()))
        } else {
            self.min + u * (self.max - self.min)
        }
    }
}

/// How the weight points are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampling {
    /// `per_axis` values on every axis (ends included), every combination.
    Grid { per_axis: usize },
    /// `points` points by Latin-hypercube sampling: each axis cut into `points` equal
    /// strata, one point in each, strata paired at random.
    LatinHypercube { points: usize, seed: u64 },
}

/// The weight points: one vector of values per point, in `axes` order.
pub fn sample_points(axes: &[Axis], sampling: Sampling) -> Vec<Vec<f64>> {
    match sampling {
        Sampling::Grid { per_axis } => {
            let n = per_axis.max(1);
            let frac = |i: usize| {
                if n == 1 {
                    0.5
                } else {
                    i as f64 / (n - 1) as f64
                }
            };
            let total = n.pow(axes.len() as u32);
            (0..total)
                .map(|mut k| {
                    // The first axis varies slowest, so rows read as nested loops.
                    let mut idx = vec![0; axes.len()];
                    for slot in idx.iter_mut().rev() {
                        *slot = k % n;
                        k /= n;
                    }
                    axes.iter().zip(idx).map(|(a, i)| a.at(frac(i))).collect()
                })
                .collect()
        }
        Sampling::LatinHypercube { points, seed } => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let columns: Vec<Vec<f64>> = axes
                .iter()
                .map(|a| {
                    let mut strata: Vec<usize> = (0..points).collect();
                    // Fisher–Yates, so each axis pairs its strata at random.
                    for i in (1..points).rev() {
                        let j = rng.random_range(0..=i);
                        strata.swap(i, j);
                    }
                    strata
                        .into_iter()
                        .map(|s| a.at((s as f64 + rng.random::<f64>()) / points as f64))
                        .collect()
                })
                .collect();
            (0..points)
                .map(|p| columns.iter().map(|c| c[p]).collect())
                .collect()
        }
    }
}

/// The vehicle uncertainty of one Monte-Carlo draw, as factors on the vehicle file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Draw {
    /// Seed of the sensor noise and turbulence (and of the draw itself).
    pub seed: u64,
    pub mass_scale: f64,
    /// Per body axis x, y, z.
    pub inertia_scale: [f64; 3],
    /// Rotor spin-up lag of the plant, s.
    pub motor_lag_s: f64,
}

/// Mass ±10 %, inertia ±20 % per axis, motor lag 20–50 ms (issue 16's ranges).
pub const MASS_SPREAD: f64 = 0.10;
pub const INERTIA_SPREAD: f64 = 0.20;
pub const MOTOR_LAG_RANGE_S: (f64, f64) = (0.020, 0.050);

/// `n` draws with seeds 1..=n. With `uncertainty` off every draw flies the vehicle file
/// itself (only the sensor noise differs).
pub fn draws(n: usize, uncertainty: bool, vehicle: &Vehicle) -> Vec<Draw> {
    (1..=n as u64)
        .map(|seed| {
            if !uncertainty {
                return Draw {
                    seed,
                    mass_scale: 1.0,
                    inertia_scale: [1.0; 3],
                    motor_lag_s: vehicle.motor.time_constant_s,
                };
            }
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x7475_6e65);
            let mut spread = |s: f64| 1.0 + s * (2.0 * rng.random::<f64>() - 1.0);
            let mass_scale = spread(MASS_SPREAD);
            let inertia_scale = [
                spread(INERTIA_SPREAD),
                spread(INERTIA_SPREAD),
                spread(INERTIA_SPREAD),
            ];
            let (lo, hi) = MOTOR_LAG_RANGE_S;
            Draw {
                seed,
                mass_scale,
                inertia_scale,
                motor_lag_s: lo + (hi - lo) * rng.random::<f64>(),
            }
        })
        .collect()
}

impl Draw {
    /// The physics' vehicle for this draw.
    pub fn plant(&self, vehicle: &Vehicle) -> Vehicle {
        let mut v = vehicle.clone();
        v.mass_kg *= self.mass_scale;
        for (j, s) in v.inertia_kg_m2.iter_mut().zip(self.inertia_scale) {
            *j *= s;
        }
        v.motor.time_constant_s = self.motor_lag_s;
        v
    }
}
