//! A sweep split over a batch cluster: `--shard K/N` flies the K-th of N contiguous
//! slices of the points and writes its runs with the sweep's definition (`shard.json`);
//! `tune merge` checks that the shards are one sweep, complete, and makes the outcome
//! one run would have. Every number in `shard.json` is Rust's shortest round-trip text,
//! so the merged tables are byte for byte those of one run.

use super::choice::{Limits, Run};
use super::flight::{ExperimentSet, Figures};
use super::sample::{Axis, Draw};
use super::sweep::{outcome, Outcome, Sweep};
use serde_json::{json, Value};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The file a shard writes beside its runs.csv.
pub const SHARD_FILE: &str = "shard.json";
const FORMAT: &str = "sim-bridge tune shard v1";

/// Shard `k` of `n`, 1-based.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl Shard {
    /// `K/N`, or `N` with K from the batch engine: Slurm's array index (counted from
    /// SLURM_ARRAY_TASK_MIN) or Kubernetes' 0-based JOB_COMPLETION_INDEX.
    pub fn parse(spec: &str, env: impl Fn(&str) -> Option<String>) -> Result<Shard, String> {
        let bad = || {
            format!("--shard {spec:?}: write K/N (1 <= K <= N), or N with K from SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX")
        };
        let (k, n) = match spec.split_once('/') {
            Some((k, n)) => (
                Some(k.trim().parse::<usize>().map_err(|_| bad())?),
                n.trim().parse::<usize>().map_err(|_| bad())?,
            ),
            None => (None, spec.trim().parse::<usize>().map_err(|_| bad())?),
        };
        let k = match k {
            Some(k) => k,
            None => from_env(&env)?.ok_or_else(|| {
                format!("--shard {spec}: no K given and neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX is set; write --shard K/{n}")
            })?,
        };
        if n == 0 || k == 0 || k > n {
            return Err(format!(
                "--shard {k}/{n}: K must be within 1..=N and N at least 1"
            ));
        }
        Ok(Shard { k, n })
    }

    /// This shard's points of `total`: the K-th of N contiguous slices, sizes within one.
    pub fn share(&self, total: usize) -> Range<usize> {
        (self.k - 1) * total / self.n..self.k * total / self.n
    }
}

/// K from the batch engine's environment, 1-based.
fn from_env(env: &impl Fn(&str) -> Option<String>) -> Result<Option<usize>, String> {
    let int = |name: &str| -> Result<Option<usize>, String> {
        env(name)
            .map(|v| {
                v.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("{name}={v:?} is not a whole number"))
            })
            .transpose()
    };
    if let Some(id) = int("SLURM_ARRAY_TASK_ID")? {
        let min = int("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
        if id < min {
            return Err(format!(
                "SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}"
            ));
        }
        return Ok(Some(id - min + 1));
    }
    Ok(int("JOB_COMPLETION_INDEX")?.map(|i| i + 1))
}

/// A number as its shortest round-trip text (NaN and ±inf included, which JSON lacks).
fn exact(v: f64) -> Value {
    Value::String(format!("{v}"))
}

fn read_exact(v: &Value, what: &str) -> Result<f64, String> {
    v.as_str()
        .and_then(|s| s.parse::<f64>().ok())
        .ok_or_else(|| format!("{what}: not a number ({v})"))
}

/// Everything about the sweep that the outcome depends on; equal in every shard.
fn sweep_json(sweep: &Sweep, x: usize, y: usize) -> Value {
    let e = &sweep.experiments;
    json!({
        "axes": sweep.axes.iter().map(|a| json!({
            "name": a.name, "min": exact(a.min), "max": exact(a.max), "log": a.log,
        })).collect::<Vec<_>>(),
        "points": sweep.points.iter().map(|p| p.iter().map(|v| exact(*v)).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "draws": sweep.draws.iter().map(|d| json!({
            "seed": d.seed,
            "mass_scale": exact(d.mass_scale),
            "inertia_scale": d.inertia_scale.iter().map(|v| exact(*v)).collect::<Vec<_>>(),
            "motor_lag_s": exact(d.motor_lag_s),
        })).collect::<Vec<_>>(),
        "experiments": {
            "pitch": e.pitch, "position": e.position, "yaw90": e.yaw90, "yaw170": e.yaw170,
            "gust": e.gust, "hover_s": e.hover_s.map(exact),
        },
        "limits": {
            "max_overshoot_pct": exact(sweep.limits.max_overshoot_pct),
            "max_hover_tilt_rms_deg": exact(sweep.limits.max_hover_tilt_rms_deg),
            "max_peak_pw_us": exact(sweep.limits.max_peak_pw_us),
        },
        "x": x,
        "y": y,
    })
}

/// A shard's file: the sweep, which shard, and its runs.
pub fn shard_json(sweep: &Sweep, shard: Shard, x: usize, y: usize, runs: &[Run]) -> Value {
    let draw_index = |d: &Draw| sweep.draws.iter().position(|e| e == d);
    json!({
        "format": FORMAT,
        "shard": [shard.k, shard.n],
        "sweep": sweep_json(sweep, x, y),
        "runs": runs.iter().map(|r| json!({
            "point": r.point,
            "draw": draw_index(&r.draw),
            "figures": r.result.as_ref().ok().map(|f| f.values().iter().map(|v| exact(*v)).collect::<Vec<_>>()),
            "failure": r.result.as_ref().err(),
        })).collect::<Vec<_>>(),
    })
}

/// The sweep back from its JSON; the parameters and vehicle the points flew from are not
/// needed to merge, so they are the defaults.
fn sweep_from_json(v: &Value) -> Result<(Sweep, usize, usize), String> {
    let arr = |v: &Value, what: &str| -> Result<Vec<Value>, String> {
        v.as_array()
            .cloned()
            .ok_or_else(|| format!("{what}: not a list"))
    };
    let axes = arr(&v["axes"], "axes")?
        .iter()
        .map(|a| {
            Ok(Axis {
                name: a["name"].as_str().ok_or("axis without a name")?.to_string(),
                min: read_exact(&a["min"], "axis min")?,
                max: read_exact(&a["max"], "axis max")?,
                log: a["log"].as_bool().ok_or("axis without log")?,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let points = arr(&v["points"], "points")?
        .iter()
        .map(|p| {
            arr(p, "point")?
                .iter()
                .map(|x| read_exact(x, "point value"))
                .collect()
        })
        .collect::<Result<Vec<Vec<f64>>, String>>()?;
    let draws = arr(&v["draws"], "draws")?
        .iter()
        .map(|d| {
            let inertia = arr(&d["inertia_scale"], "inertia_scale")?;
            if inertia.len() != 3 {
                return Err("inertia_scale: not three factors".to_string());
            }
            Ok(Draw {
                seed: d["seed"].as_u64().ok_or("draw without a seed")?,
                mass_scale: read_exact(&d["mass_scale"], "mass_scale")?,
                inertia_scale: [
                    read_exact(&inertia[0], "inertia_scale")?,
                    read_exact(&inertia[1], "inertia_scale")?,
                    read_exact(&inertia[2], "inertia_scale")?,
                ],
                motor_lag_s: read_exact(&d["motor_lag_s"], "motor_lag_s")?,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let e = &v["experiments"];
    let flag = |name: &str| e[name].as_bool().ok_or(format!("experiments: no {name}"));
    let experiments = ExperimentSet {
        pitch: flag("pitch")?,
        position: flag("position")?,
        yaw90: flag("yaw90")?,
        yaw170: flag("yaw170")?,
        gust: flag("gust")?,
        hover_s: match &e["hover_s"] {
            Value::Null => None,
            h => Some(read_exact(h, "hover_s")?),
        },
    };
    let l = &v["limits"];
    let limits = Limits {
        max_overshoot_pct: read_exact(&l["max_overshoot_pct"], "max_overshoot_pct")?,
        max_hover_tilt_rms_deg: read_exact(&l["max_hover_tilt_rms_deg"], "max_hover_tilt_rms_deg")?,
        max_peak_pw_us: read_exact(&l["max_peak_pw_us"], "max_peak_pw_us")?,
    };
    let index = |name: &str| {
        v[name]
            .as_u64()
            .map(|i| i as usize)
            .ok_or(format!("no {name}"))
    };
    let sweep = Sweep {
        axes,
        points,
        draws,
        experiments,
        base: params::ParamSet::default(),
        vehicle: params::Vehicle::default(),
        limits,
    };
    Ok((sweep, index("x")?, index("y")?))
}

/// One shard's runs, read back against the merged sweep.
fn runs_from_json(v: &Value, sweep: &Sweep) -> Result<Vec<(usize, usize, Run)>, String> {
    v.as_array()
        .ok_or("runs: not a list")?
        .iter()
        .map(|r| {
            let point = r["point"].as_u64().ok_or("run without a point")? as usize;
            let draw = r["draw"].as_u64().ok_or("run without a draw")? as usize;
            if point >= sweep.points.len() || draw >= sweep.draws.len() {
                return Err(format!(
                    "run of point {point}, draw {draw}: not in the sweep"
                ));
            }
            let result = match (&r["figures"], &r["failure"]) {
                (Value::Array(f), _) if f.len() == 12 => {
                    let mut vals = [0.0; 12];
                    for (slot, x) in vals.iter_mut().zip(f) {
                        *slot = read_exact(x, "figure")?;
                    }
                    Ok(Figures::from_values(vals))
                }
                (_, Value::String(why)) => Err(why.clone()),
                _ => {
                    return Err(format!(
                        "run of point {point}: neither figures nor a failure"
                    ))
                }
            };
            Ok((
                point,
                draw,
                Run {
                    point,
                    draw: sweep.draws[draw],
                    result,
                },
            ))
        })
        .collect()
}

/// The merged sweep, its outcome (as one run makes it) and the heat maps' axes, from the
/// shard folders `dirs`; refuses shards of different sweeps, missing or repeated shards,
/// and runs missing or flown twice.
pub fn merge(dirs: &[PathBuf]) -> Result<(Sweep, Outcome, usize, usize), String> {
    let mut first: Option<(Value, &Path)> = None;
    let mut seen: Vec<Option<&Path>> = Vec::new();
    let mut docs = Vec::new();
    for dir in dirs {
        let path = dir.join(SHARD_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            format!(
                "cannot read {}: {e} (is it a `tune --shard` output?)",
                path.display()
            )
        })?;
        let doc: Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        if doc["format"] != FORMAT {
            return Err(format!("{}: not a {FORMAT} file", path.display()));
        }
        let (k, n) = match doc["shard"]
            .as_array()
            .map(|a| (a[0].as_u64(), a[1].as_u64()))
        {
            Some((Some(k), Some(n))) if k >= 1 && k <= n => (k as usize, n as usize),
            _ => return Err(format!("{}: no shard K/N", path.display())),
        };
        match &first {
            None => {
                first = Some((doc["sweep"].clone(), dir.as_path()));
                seen = vec![None; n];
            }
            Some((sweep, dir0)) => {
                if *sweep != doc["sweep"] {
                    return Err(format!(
                        "{} is a different sweep from {} (axes, points, draws, experiments or limits differ)",
                        dir.display(),
                        dir0.display()
                    ));
                }
                if seen.len() != n {
                    return Err(format!(
                        "{} is shard {k}/{n}, {} one of {}",
                        dir.display(),
                        dir0.display(),
                        seen.len()
                    ));
                }
            }
        }
        if let Some(other) = seen[k - 1] {
            return Err(format!(
                "shard {k}/{n} is given twice: {} and {}",
                other.display(),
                dir.display()
            ));
        }
        seen[k - 1] = Some(dir.as_path());
        docs.push(doc);
    }
    let Some((sweep_value, _)) = first else {
        return Err("tune merge: name the shard folders".into());
    };
    if let Some(k) = seen.iter().position(Option::is_none) {
        return Err(format!("shard {}/{} is missing", k + 1, seen.len()));
    }
    let (sweep, x, y) = sweep_from_json(&sweep_value)?;
    let mut runs = Vec::new();
    for doc in &docs {
        runs.extend(runs_from_json(&doc["runs"], &sweep)?);
    }
    // One run's order: point by point, draw by draw.
    runs.sort_by_key(|(p, d, _)| (*p, *d));
    if let Some(w) = runs
        .windows(2)
        .find(|w| (w[0].0, w[0].1) == (w[1].0, w[1].1))
    {
        return Err(format!(
            "point {}, draw {} is in two shards",
            w[0].0, w[0].1
        ));
    }
    let total = sweep.points.len() * sweep.draws.len();
    if runs.len() != total {
        return Err(format!(
            "the shards hold {} of the sweep's {total} runs",
            runs.len()
        ));
    }
    let out = outcome(&sweep, runs.into_iter().map(|(_, _, r)| r).collect());
    Ok((sweep, out, x, y))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| {
            vars.iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn shards_parse_from_the_flag_or_the_batch_engine() {
        let none = env(&[]);
        assert_eq!(Shard::parse("2/3", &none), Ok(Shard { k: 2, n: 3 }));
        // Slurm: --array=1-4 or 0-3 both give K 1..=4.
        let slurm = env(&[("SLURM_ARRAY_TASK_ID", "0"), ("SLURM_ARRAY_TASK_MIN", "0")]);
        assert_eq!(Shard::parse("4", &slurm), Ok(Shard { k: 1, n: 4 }));
        let slurm = env(&[("SLURM_ARRAY_TASK_ID", "4"), ("SLURM_ARRAY_TASK_MIN", "1")]);
        assert_eq!(Shard::parse("4", &slurm), Ok(Shard { k: 4, n: 4 }));
        // Kubernetes' indexed Job counts from 0.
        let k8s = env(&[("JOB_COMPLETION_INDEX", "2")]);
        assert_eq!(Shard::parse("4", &k8s), Ok(Shard { k: 3, n: 4 }));
        // An explicit K wins over the environment.
        assert_eq!(Shard::parse("1/4", &k8s), Ok(Shard { k: 1, n: 4 }));
    }

    #[test]
    fn bad_shards_are_refused_by_name() {
        let none = env(&[]);
        assert!(Shard::parse("4", &none)
            .unwrap_err()
            .contains("neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX"));
        assert!(Shard::parse("0/2", &none).unwrap_err().contains("1..=N"));
        assert!(Shard::parse("3/2", &none).is_err());
        assert!(Shard::parse("a/2", &none).unwrap_err().contains("K/N"));
        let k8s = env(&[("JOB_COMPLETION_INDEX", "4")]);
        assert!(Shard::parse("4", &k8s).unwrap_err().contains("5/4"));
        let bad = env(&[("SLURM_ARRAY_TASK_ID", "x")]);
        assert!(Shard::parse("4", &bad)
            .unwrap_err()
            .contains("SLURM_ARRAY_TASK_ID"));
    }

    #[test]
    fn shares_cover_every_point_once_in_near_equal_slices() {
        for total in [0, 1, 5, 9, 1000] {
            for n in 1..=7 {
                let shares: Vec<_> = (1..=n).map(|k| Shard { k, n }.share(total)).collect();
                assert_eq!(shares[0].start, 0);
                assert_eq!(shares[n - 1].end, total);
                for w in shares.windows(2) {
                    assert_eq!(w[0].end, w[1].start);
                }
                let (lo, hi) = (total / n, total.div_ceil(n));
                assert!(shares.iter().all(|s| (lo..=hi).contains(&s.len())));
            }
        }
    }

    #[test]
    fn numbers_survive_the_file_exactly() {
        for v in [
            0.1 + 0.2,
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            1e-300,
            44.721359549995796,
        ] {
            let back = read_exact(&exact(v), "v").unwrap();
            assert!(
                back.to_bits() == v.to_bits() || (v.is_nan() && back.is_nan()),
                "{v}"
            );
        }
    }
}
