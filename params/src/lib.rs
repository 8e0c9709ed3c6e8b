//! The single source of truth for parameter names, types, ranges, units and docs, and
//! the vehicle file. The autopilot serves this table over MAVLink, the ground station
//! shows and validates it, and the simulator reads the vehicle from `vehicle.toml`.

mod table;
pub mod vehicle;

pub use table::TABLE;
pub use vehicle::Vehicle;

use std::collections::BTreeMap;

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;

/// How a parameter travels in PARAM_VALUE (MAV_PARAM_TYPE).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    Real32,
    Int32,
}

/// One row of the parameter table.
#[derive(Clone, Copy, Debug)]
pub struct ParamDef {
    /// At most 16 characters (MAVLink's param_id).
    pub name: &'static str,
    pub kind: ParamKind,
    pub default: f64,
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
    pub doc: &'static str,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("no parameter named {0}")]
    Unknown(String),
    #[error("{name} = {value} is not a finite number")]
    NotFinite { name: &'static str, value: f64 },
    #[error("{name} = {value} is out of range [{min}, {max}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{name} = {value} is not a whole number")]
    NotInteger { name: &'static str, value: f64 },
    #[error("parameter file line {line}: {message}")]
    File { line: usize, message: String },
}

/// A typed handle on one row of [`TABLE`], such as `Param::ATT_LQR_R`. Only the table
/// makes them, so a handle always names a parameter that exists:
///
/// ```
/// assert_eq!(params::Param::ATT_LQR_R.name(), "ATT_LQR_R");
/// ```
///
/// and a misspelt name does not compile:
///
/// ```compile_fail
/// let _ = params::Param::ATT_LQR_RR;
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Param(usize);

impl Param {
    /// The handle for a name that arrives at run time (MAVLink, parameter files).
    pub fn by_name(name: &str) -> Option<Param> {
        index_of(name).map(Param)
    }

    pub fn index(self) -> usize {
        self.0
    }

    pub fn def(self) -> &'static ParamDef {
        &TABLE[self.0]
    }

    pub fn name(self) -> &'static str {
        TABLE[self.0].name
    }
}

/// Index of a parameter in [`TABLE`] by name.
pub fn index_of(name: &str) -> Option<usize> {
    TABLE.iter().position(|p| p.name == name)
}

pub fn def(name: &str) -> Option<&'static ParamDef> {
    TABLE.iter().find(|p| p.name == name)
}

impl ParamDef {
    /// Checks a candidate value against type and range without changing anything.
    pub fn check(&self, value: f64) -> Result<f64, ParamError> {
        if !value.is_finite() {
            return Err(ParamError::NotFinite {
                name: self.name,
                value,
            });
        }
        if self.kind == ParamKind::Int32 && value.fract() != 0.0 {
            return Err(ParamError::NotInteger {
                name: self.name,
                value,
            });
        }
        // Bounds hold at the wire's REAL32 precision: a client that sends a documented bound
        // sends its nearest f32 (0.1 arrives as 0.10000000149), which is that bound.
        let v32 = value as f32;
        if v32 < self.min as f32 || v32 > self.max as f32 {
            return Err(ParamError::OutOfRange {
                name: self.name,
                value,
                min: self.min,
                max: self.max,
            });
        }
        Ok(value.clamp(self.min, self.max))
    }
}

/// Current values, index-aligned with [`TABLE`]; the count never changes (QGC relies on it).
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSet {
    values: Vec<f64>,
}

impl Default for ParamSet {
    fn default() -> Self {
        ParamSet {
            values: TABLE.iter().map(|p| p.default).collect(),
        }
    }
}

impl ParamSet {
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The value of a parameter.
    pub fn get(&self, p: Param) -> f64 {
        self.values[p.0]
    }

    pub fn get_index(&self, index: usize) -> Option<(&'static ParamDef, f64)> {
        Some((TABLE.get(index)?, self.values[index]))
    }

    pub fn try_get(&self, name: &str) -> Result<f64, ParamError> {
        index_of(name)
            .map(|i| self.values[i])
            .ok_or_else(|| ParamError::Unknown(name.to_string()))
    }

    /// Sets a value after checking it; returns the old value. A refused value changes nothing.
    pub fn set(&mut self, p: Param, value: f64) -> Result<f64, ParamError> {
        let checked = p.def().check(value)?;
        Ok(std::mem::replace(&mut self.values[p.0], checked))
    }

    /// [`ParamSet::set`] for a name that arrives at run time.
    pub fn set_by_name(&mut self, name: &str, value: f64) -> Result<f64, ParamError> {
        let p = Param::by_name(name).ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        self.set(p, value)
    }

    /// Values that differ from the defaults, by name, as they are saved.
    pub fn changed(&self) -> BTreeMap<&'static str, f64> {
        TABLE
            .iter()
            .zip(&self.values)
            .filter(|(p, v)| **v != p.default)
            .map(|(p, v)| (p.name, *v))
            .collect()
    }

    /// Every value as a TOML table `NAME = value`, sorted by name.
    pub fn to_toml(&self) -> String {
        let mut out = String::from("# Parameters (see params/src/table.rs for ranges and docs)\n");
        let mut rows: Vec<_> = TABLE.iter().zip(&self.values).collect();
        rows.sort_by_key(|(p, _)| p.name);
        for (p, v) in rows {
            match p.kind {
                ParamKind::Int32 => out.push_str(&format!("{} = {}\n", p.name, *v as i64)),
                ParamKind::Real32 => out.push_str(&format!("{} = {:?}\n", p.name, v)),
            }
        }
        out
    }

    /// Reads `NAME = value` lines over the defaults. Every name and value is checked; the
    /// first bad one is reported with its line and nothing is applied.
    pub fn from_toml(text: &str) -> Result<ParamSet, ParamError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ParamError::File {
                line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
                message: e.message().to_string(),
            })?;
        let mut set = ParamSet::default();
        for (name, value) in &table {
            let line = text
                .lines()
                .position(|l| l.trim_start().starts_with(name.as_str()))
                .map(|i| i + 1)
                .unwrap_or(0);
            let number = match value {
                toml::Value::Float(f) => *f,
                toml::Value::Integer(i) => *i as f64,
                other => {
                    return Err(ParamError::File {
                        line,
                        message: format!("{name} must be a number, not {}", other.type_str()),
                    })
                }
            };
            set.set_by_name(name, number)
                .map_err(|e| ParamError::File {
                    line,
                    message: e.to_string(),
                })?;
        }
        Ok(set)
    }
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_handle_names_its_own_row() {
        for (i, def) in TABLE.iter().enumerate() {
            let p = Param::by_name(def.name).unwrap();
            assert_eq!((p.index(), p.name()), (i, def.name));
        }
        assert_eq!(Param::by_name("NO_SUCH"), None);
    }

    #[test]
    fn names_fit_mavlink_and_are_unique() {
        for (i, p) in TABLE.iter().enumerate() {
            assert!(p.name.len() <= 16, "{} is longer than 16", p.name);
            assert!(
                p.min <= p.default && p.default <= p.max,
                "{} default out of range",
                p.name
            );
            assert!(
                !p.doc.is_empty() && !p.unit.is_empty(),
                "{} lacks doc/unit",
                p.name
            );
            assert_eq!(index_of(p.name), Some(i), "{} appears twice", p.name);
        }
    }

    #[test]
    fn refused_values_keep_the_old_one() {
        let mut set = ParamSet::default();
        let old = set.get(Param::ATT_LQR_R);
        assert!(matches!(
            set.set(Param::ATT_LQR_R, -5.0),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            set.set(Param::ATT_LQR_R, f64::NAN),
            Err(ParamError::NotFinite { .. })
        ));
        assert!(matches!(
            set.set(Param::ATT_LQR_R, f64::INFINITY),
            Err(ParamError::NotFinite { .. })
        ));
        assert!(matches!(
            set.set_by_name("NO_SUCH", 1.0),
            Err(ParamError::Unknown(_))
        ));
        assert_eq!(set.get(Param::ATT_LQR_R), old);
        assert_eq!(set.set(Param::ATT_LQR_R, 0.5), Ok(old));
        assert_eq!(set.get(Param::ATT_LQR_R), 0.5);
    }

    #[test]
    fn a_bound_sent_as_real32_is_that_bound() {
        let mut set = ParamSet::default();
        // EKF2_ACC_B_NOISE's maximum 0.1 and EKF_GYRO_NOISE's minimum 1e-5 as MAVLink carries them.
        let max = 0.1f32 as f64;
        assert!(max > 0.1);
        assert_eq!(set.set(Param::EKF2_ACC_B_NOISE, max).map(|_| ()), Ok(()));
        assert_eq!(set.get(Param::EKF2_ACC_B_NOISE), 0.1);
        let min = 1e-5f32 as f64;
        assert!(min < 1e-5);
        assert_eq!(set.set(Param::EKF_GYRO_NOISE, min).map(|_| ()), Ok(()));
        assert_eq!(set.get(Param::EKF_GYRO_NOISE), 1e-5);
        // One f32 step past the bound is still refused.
        let past = f32::from_bits(0.1f32.to_bits() + 1) as f64;
        assert!(matches!(
            set.set(Param::EKF2_ACC_B_NOISE, past),
            Err(ParamError::OutOfRange { .. })
        ));
        assert_eq!(set.get(Param::EKF2_ACC_B_NOISE), 0.1);
    }

    #[test]
    fn toml_round_trip_and_bad_line_named() {
        let mut set = ParamSet::default();
        set.set(Param::MIS_TAKEOFF_ALT, 1.5).unwrap();
        let back = ParamSet::from_toml(&set.to_toml()).unwrap();
        assert_eq!(back, set);
        let err = ParamSet::from_toml("MIS_TAKEOFF_ALT = 1.0\nATT_LQR_R = -1\n").unwrap_err();
        assert_eq!(
            err.to_string().split(':').next().unwrap(),
            "parameter file line 2"
        );
        let err = ParamSet::from_toml("MIS_TAKEOFF_ALT = [1\n").unwrap_err();
        assert!(matches!(err, ParamError::File { line: 1, .. }), "{err}");
    }
}

/// Writes `contents` so that a crash leaves either the old file or the new one, never a
/// half-written one: a temporary file beside it, fsync, rename over, fsync the folder.
pub fn write_atomic(path: &std::path::Path, contents: &[u8]) -> std::io::Result<()> {
    write_atomic_with_mode(path, contents, None)
}

/// [`write_atomic`] for secrets: the file is created mode 0600 (a signing key).
pub fn write_atomic_private(path: &std::path::Path, contents: &[u8]) -> std::io::Result<()> {
    write_atomic_with_mode(path, contents, Some(0o600))
}

fn write_atomic_with_mode(
    path: &std::path::Path,
    contents: &[u8],
    mode: Option<u32>,
) -> std::io::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut open = std::fs::OpenOptions::new();
        open.write(true).create(true).truncate(true);
        if let Some(mode) = mode {
            open.mode(mode);
        }
        let mut f = open.open(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        // Nothing half-written is left behind; the old file is untouched.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    // The rename itself is durable only once the folder is synced.
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Loads a parameter file. A missing file gives the defaults; a corrupt one is moved
/// aside to `FILE.corrupt` and the defaults are used, with the reason returned.
pub fn load_or_default(path: &std::path::Path) -> (ParamSet, Option<String>) {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return (ParamSet::default(), None),
        Err(e) => {
            return (
                ParamSet::default(),
                Some(format!(
                    "cannot read {}: {e}; using defaults",
                    path.display()
                )),
            )
        }
    };
    match ParamSet::from_toml(&text) {
        Ok(set) => (set, None),
        Err(e) => {
            let aside = path.with_extension("toml.corrupt");
            let moved = std::fs::rename(path, &aside).is_ok();
            let kept = if moved {
                format!("kept as {}", aside.display())
            } else {
                "could not move it aside".into()
            };
            (
                ParamSet::default(),
                Some(format!(
                    "{} is corrupt ({e}); {kept}; using defaults",
                    path.display()
                )),
            )
        }
    }
}

#[cfg(test)]
mod file_tests {
    use super::*;

    fn temp_dir(tag: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("params-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let d = temp_dir("atomic");
        let p = d.join("p.toml");
        write_atomic(&p, b"A = 1\n").unwrap();
        write_atomic(&p, b"MIS_TAKEOFF_ALT = 2.0\n").unwrap();
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "MIS_TAKEOFF_ALT = 2.0\n"
        );
        let leftovers: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name() != "p.toml")
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn corrupt_file_is_kept_aside_and_defaults_used() {
        let d = temp_dir("corrupt");
        let p = d.join("p.toml");
        std::fs::write(&p, "MIS_TAKEOFF_ALT = [oops\n").unwrap();
        let (set, warning) = load_or_default(&p);
        assert_eq!(set, ParamSet::default());
        assert!(warning.unwrap().contains("corrupt"));
        assert!(d.join("p.toml.corrupt").exists() && !p.exists());
        let (_, none) = load_or_default(&p);
        assert!(none.is_none(), "a missing file is not an error");
        std::fs::remove_dir_all(d).unwrap();
    }
}
