//! The BROAD orientation-error metric (Laidig et al. 2021, as `data/broad/README.md`
//! defines it) and the CSV formats of DESIGN.md: IMU replay input
//! `t,gx,gy,gz,ax,ay,az,mx,my,mz`, estimate output `t,qw,qx,qy,qz` and optical truth
//! `t,qw,qx,qy,qz,moving`. Parsing works on text; the caller does the file I/O and names
//! the file, so errors read `FILE:LINE: problem`.

use crate::types::ImuSample;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One replay row: time (s) and the IMU sample (body frame; gyro rad/s, specific force m/s²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuRow {
    pub t_s: f64,
    pub imu: ImuSample,
}

/// One truth row. The quaternion maps body to NED and is NaN where the markers were occluded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthRow {
    pub t_s: f64,
    pub q: Quaternion<f64>,
    /// True during the motion phases, the only rows that are scored.
    pub moving: bool,
}

/// A malformed file: which file, which line (1-based, the header is line 1), what is wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}:{line}: {message}", file.display())]
pub struct CsvError {
    pub file: PathBuf,
    pub line: usize,
    pub message: String,
}

fn err(file: &Path, line: usize, message: impl Into<String>) -> CsvError {
    CsvError {
        file: file.to_path_buf(),
        line,
        message: message.into(),
    }
}

const IMU_HEADER: [&str; 10] = ["t", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz"];
const TRUTH_HEADER: [&str; 6] = ["t", "qw", "qx", "qy", "qz", "moving"];

/// Splits `text` into numbered data lines after checking the header; blank lines are skipped.
fn data_lines<'a>(
    text: &'a str,
    file: &'a Path,
    header: &'static [&'static str],
) -> Result<impl Iterator<Item = (usize, &'a str)> + 'a, CsvError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    let (_, first) = lines
        .next()
        .ok_or_else(|| err(file, 1, "empty file, expected a header"))?;
    let names: Vec<&str> = first.split(',').map(str::trim).collect();
    if names != header {
        return Err(err(
            file,
            1,
            format!("header is `{first}`, expected `{}`", header.join(",")),
        ));
    }
    Ok(lines.filter(|(_, l)| !l.trim().is_empty()))
}

/// Parses the comma-separated fields of one line; an empty field is `None`.
fn fields<const N: usize>(
    line: &str,
    file: &Path,
    n: usize,
    header: &[&str; N],
) -> Result<[Option<f64>; N], CsvError> {
    let mut out = [None; N];
    let mut count = 0;
    for (i, field) in line.split(',').enumerate() {
        count += 1;
        if i >= N {
            continue;
        }
        let field = field.trim();
        if field.is_empty() {
            continue;
        }
        let v: f64 = field.parse().map_err(|_| {
            err(
                file,
                n,
                format!("column `{}`: `{field}` is not a number", header[i]),
            )
        })?;
        out[i] = Some(v);
    }
    if count != N {
        return Err(err(file, n, format!("{count} columns, expected {N}")));
    }
    Ok(out)
}

/// Reads IMU replay rows. Gyro, accelerometer and time must be finite; the magnetometer may
/// be empty or NaN (three at once), which gives `mag: None`. Time must not go backwards.
pub fn parse_imu_csv(text: &str, file: &Path) -> Result<Vec<ImuRow>, CsvError> {
    let mut rows = Vec::new();
    let mut last_t = f64::NEG_INFINITY;
    for (n, line) in data_lines(text, file, &IMU_HEADER)? {
        let f = fields(line, file, n, &IMU_HEADER)?;
        for (i, v) in f.iter().enumerate().take(7) {
            match v {
                Some(v) if v.is_finite() => {}
                Some(v) => return Err(err(file, n, format!("column `{}` is {v}", IMU_HEADER[i]))),
                None => return Err(err(file, n, format!("column `{}` is empty", IMU_HEADER[i]))),
            }
        }
        let g = |i: usize| f[i].unwrap_or(f64::NAN);
        let t_s = g(0);
        if t_s < last_t {
            return Err(err(
                file,
                n,
                format!("time {t_s} s is before the previous row's {last_t} s"),
            ));
        }
        last_t = t_s;
        let mag_fields = [f[7], f[8], f[9]];
        let mag = if mag_fields.iter().all(|v| v.is_some_and(f64::is_finite)) {
            Some(Vector3::new(g(7), g(8), g(9)))
        } else if mag_fields.iter().all(|v| v.is_none_or(f64::is_nan)) {
            None
        } else {
            return Err(err(
                file,
                n,
                "magnetometer needs all three of mx,my,mz or none",
            ));
        };
        rows.push(ImuRow {
            t_s,
            imu: ImuSample {
                gyro_rad_s: Vector3::new(g(1), g(2), g(3)),
                accel_m_s2: Vector3::new(g(4), g(5), g(6)),
                mag,
            },
        });
    }
    if rows.is_empty() {
        return Err(err(file, 2, "no data rows"));
    }
    Ok(rows)
}

/// Reads truth rows; NaN quaternions (occlusions) are kept, `moving` must be 0 or 1.
pub fn parse_truth_csv(text: &str, file: &Path) -> Result<Vec<TruthRow>, CsvError> {
    let mut rows = Vec::new();
    for (n, line) in data_lines(text, file, &TRUTH_HEADER)? {
        let f = fields(line, file, n, &TRUTH_HEADER)?;
        let g = |i: usize| f[i].unwrap_or(f64::NAN);
        if !g(0).is_finite() {
            return Err(err(file, n, "column `t` must be a finite number"));
        }
        let moving = match f[5] {
            Some(1.0) => true,
            Some(0.0) => false,
            _ => return Err(err(file, n, "column `moving` must be 0 or 1")),
        };
        rows.push(TruthRow {
            t_s: g(0),
            q: Quaternion::new(g(1), g(2), g(3), g(4)),
            moving,
        });
    }
    Ok(rows)
}

/// Formats estimates as `t,qw,qx,qy,qz` (body→NED) with a header.
pub fn format_estimate_csv(rows: &[(f64, UnitQuaternion<f64>)]) -> String {
    let mut out = String::with_capacity(64 * (rows.len() + 1));
    out.push_str("t,qw,qx,qy,qz\n");
    for (t, q) in rows {
        let _ = writeln!(out, "{t},{:.9},{:.9},{:.9},{:.9}", q.w, q.i, q.j, q.k);
    }
    out
}

/// Reads `t,qw,qx,qy,qz` estimate files (as written by [`format_estimate_csv`]).
pub fn parse_estimate_csv(
    text: &str,
    file: &Path,
) -> Result<Vec<(f64, UnitQuaternion<f64>)>, CsvError> {
    const HEADER: [&str; 5] = ["t", "qw", "qx", "qy", "qz"];
    let mut rows = Vec::new();
    for (n, line) in data_lines(text, file, &HEADER)? {
        let f = fields(line, file, n, &HEADER)?;
        if !f.iter().all(|v| v.is_some_and(f64::is_finite)) {
            return Err(err(file, n, "every column must be a finite number"));
        }
        let g = |i: usize| f[i].unwrap_or(f64::NAN);
        let q = Quaternion::new(g(1), g(2), g(3), g(4));
        if q.norm().is_nan() || q.norm() <= 1e-6 {
            return Err(err(file, n, "quaternion has zero norm"));
        }
        rows.push((g(0), UnitQuaternion::from_quaternion(q)));
    }
    Ok(rows)
}

/// Attitude errors over the scored rows, RMSE in degrees.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BroadErrors {
    /// `2·acos(|e_w|)`: the whole rotation between estimate and truth.
    pub total_deg: f64,
    /// `2·atan(|e_z / e_w|)`: the part about the vertical.
    pub heading_deg: f64,
    /// `2·acos(√(e_w² + e_z²))`: the part about horizontal axes.
    pub inclination_deg: f64,
    /// Rows scored (moving and finite truth).
    pub rows: usize,
}

/// Errors of one estimate against one truth, `e = q_est ⊗ q_truth*` (both body→NED).
/// Returns `(total, heading, inclination)` in radians.
pub fn attitude_errors_rad(est: &UnitQuaternion<f64>, truth: &Quaternion<f64>) -> (f64, f64, f64) {
    let e = (est.into_inner() * truth.conjugate()).normalize();
    let (w, z) = (e.w.abs(), e.k.abs());
    let total = 2.0 * w.min(1.0).acos();
    // atan2 equals atan(|z/w|) and stays defined at w = 0.
    let heading = 2.0 * z.atan2(w);
    let inclination = 2.0 * (w * w + z * z).sqrt().min(1.0).acos();
    (total, heading, inclination)
}

/// The BROAD RMSEs of `est` against `truth`, row by row (the files must have the same rows).
/// Errors if the counts differ or no row is scored.
pub fn broad_errors(
    est: &[UnitQuaternion<f64>],
    truth: &[TruthRow],
) -> Result<BroadErrors, String> {
    if est.len() != truth.len() {
        return Err(format!(
            "{} estimates for {} truth rows",
            est.len(),
            truth.len()
        ));
    }
    let (mut sum_t, mut sum_h, mut sum_i, mut n) = (0.0, 0.0, 0.0, 0usize);
    for (q, row) in est.iter().zip(truth) {
        let finite = [row.q.w, row.q.i, row.q.j, row.q.k]
            .iter()
            .all(|v| v.is_finite());
        if !row.moving || !finite || row.q.norm() == 0.0 {
            continue;
        }
        let (t, h, i) = attitude_errors_rad(q, &row.q);
        sum_t += t * t;
        sum_h += h * h;
        sum_i += i * i;
        n += 1;
    }
    if n == 0 {
        return Err("no scored rows (moving = 1 with finite truth)".to_string());
    }
    let rms_deg = |s: f64| (s / n as f64).sqrt().to_degrees();
    Ok(BroadErrors {
        total_deg: rms_deg(sum_t),
        heading_deg: rms_deg(sum_h),
        inclination_deg: rms_deg(sum_i),
        rows: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("x.csv")
    }

    #[test]
    fn heading_and_inclination_split_the_error() {
        let truth = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        // 10° about world down only.
        let est = UnitQuaternion::from_euler_angles(0.0, 0.0, 10f64.to_radians()) * truth;
        let (t, h, i) = attitude_errors_rad(&est, truth.quaternion());
        assert!((t.to_degrees() - 10.0).abs() < 1e-9 && (h.to_degrees() - 10.0).abs() < 1e-9);
        assert!(i.abs() < 1e-6);
        // 5° about world north only.
        let est = UnitQuaternion::from_euler_angles(5f64.to_radians(), 0.0, 0.0) * truth;
        let (t, h, i) = attitude_errors_rad(&est, truth.quaternion());
        assert!((t.to_degrees() - 5.0).abs() < 1e-9 && (i.to_degrees() - 5.0).abs() < 1e-6);
        assert!(h.abs() < 1e-9);
        // The sign of either quaternion does not matter.
        let neg = -truth.into_inner();
        let (t2, _, _) = attitude_errors_rad(&est, &neg);
        assert!((t2 - t).abs() < 1e-12);
    }

    #[test]
    fn rmse_skips_still_and_occluded_rows() {
        let id = UnitQuaternion::identity();
        let tilted = UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), 0.0);
        let nan = Quaternion::new(f64::NAN, f64::NAN, f64::NAN, f64::NAN);
        let truth = [
            TruthRow {
                t_s: 0.0,
                q: *id.quaternion(),
                moving: false,
            },
            TruthRow {
                t_s: 1.0,
                q: *id.quaternion(),
                moving: true,
            },
            TruthRow {
                t_s: 2.0,
                q: nan,
                moving: true,
            },
            TruthRow {
                t_s: 3.0,
                q: *id.quaternion(),
                moving: true,
            },
        ];
        let est = [tilted, tilted, tilted, id];
        let e = broad_errors(&est, &truth).unwrap();
        assert_eq!(e.rows, 2);
        // √((2² + 0²)/2) = √2.
        assert!((e.total_deg - 2f64.sqrt()).abs() < 1e-9, "{e:?}");
        assert!(broad_errors(&est[..3], &truth).is_err());
    }

    #[test]
    fn imu_csv_parses_and_names_bad_lines() {
        let text = "t,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,-9.8,1,2,3\n0.01,0,0,0,0,0,-9.8,,,\n";
        let rows = parse_imu_csv(text, p()).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].imu.mag, Some(Vector3::new(1.0, 2.0, 3.0)));
        assert_eq!(rows[1].imu.mag, None);

        let bad =
            "t,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,-9.8,1,2,3\n0.01,0,0,x,0,0,-9.8,1,2,3\n";
        let e = parse_imu_csv(bad, p()).unwrap_err();
        assert_eq!(e.line, 3);
        assert_eq!(e.to_string(), "x.csv:3: column `gz`: `x` is not a number");

        let short = "t,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,-9.8,1,2\n";
        assert_eq!(
            parse_imu_csv(short, p()).unwrap_err().to_string(),
            "x.csv:2: 9 columns, expected 10"
        );
        let header = "t,gx,gy\n";
        assert_eq!(parse_imu_csv(header, p()).unwrap_err().line, 1);
        let back =
            "t,gx,gy,gz,ax,ay,az,mx,my,mz\n1,0,0,0,0,0,-9.8,1,2,3\n0.5,0,0,0,0,0,-9.8,1,2,3\n";
        assert!(parse_imu_csv(back, p())
            .unwrap_err()
            .message
            .contains("before"));
        let half_mag = "t,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,-9.8,1,,3\n";
        assert!(parse_imu_csv(half_mag, p())
            .unwrap_err()
            .message
            .contains("magnetometer"));
    }

    #[test]
    fn truth_and_estimate_round_trip() {
        let truth = parse_truth_csv(
            "t,qw,qx,qy,qz,moving\n0,1,0,0,0,0\n1,nan,nan,nan,nan,1\n",
            p(),
        )
        .unwrap();
        assert!(!truth[0].moving && truth[1].moving && truth[1].q.w.is_nan());
        assert_eq!(
            parse_truth_csv("t,qw,qx,qy,qz,moving\n0,1,0,0,0,2\n", p())
                .unwrap_err()
                .line,
            2
        );
        let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let text = format_estimate_csv(&[(0.5, q)]);
        let back = parse_estimate_csv(&text, p()).unwrap();
        assert_eq!(back[0].0, 0.5);
        assert!(back[0].1.angle_to(&q) < 1e-8);
    }
}
