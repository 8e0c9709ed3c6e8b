//! The worst error of the fast path's kept gain (ATT_LQR_SOLVE = 1) over the whole region
//! the code accepts: any solved point (error 0–180° about any axis, any body rate up to the
//! gyro's range) and any tick within both reuse bounds at once, in every direction.
//!
//! Per solved point p the gain is secant-differenced along the three tangent directions of
//! the quaternion sphere (at the full chord `dq`) and the three rate axes (at `dw`). The
//! direction pair (u, v), ‖u‖ = ‖v‖ = 1, that maximises the linearised ‖ΔK‖ is found by
//! the monotone fixed point x ← blockwise-normalise(Hx) (convex maximisation on a product
//! of spheres), from several starts; the exact error is then solved at ±(u, v). The worst
//! points are refined by a coordinate search over the solved point itself.

use super::attitude::{error_quaternion, linearize, weight_matrices, AttitudeWeights, Gain};
use super::care::lqr;
use nalgebra::{SMatrix, UnitQuaternion, Vector3, Vector4};

/// The report's inertia (params/vehicle.toml), kg·m².
pub const INERTIA: [f64; 3] = [0.081, 0.081, 0.142];

/// ATT_LQR's gyro: IMU_GYRO_RANGE's largest setting, 2000 °/s, rad/s.
pub const GYRO_RANGE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;

/// A solved point: error quaternion (w ≥ 0) and body rate.
#[derive(Clone, Copy, Debug)]
pub struct Point {
    pub q_e: Vector4<f64>,
    pub rate: Vector3<f64>,
}

/// The worst relative error ‖K_kept − K_exact‖_F / ‖K_exact‖_F found and where.
#[derive(Clone, Copy, Debug)]
pub struct Worst {
    pub error: f64,
    pub solved: Point,
    pub tick: Point,
}

fn gain(w: &AttitudeWeights, p: &Point) -> Option<Gain> {
    let (q_mat, r_mat) = weight_matrices(w);
    let (a, b) = linearize(&p.q_e, &p.rate, &Vector3::from(INERTIA));
    lqr::<7, 4, 14>(&a, &b, &q_mat, &r_mat).ok().map(|(k, _)| k)
}

fn rel(kept: &Gain, exact: &Gain) -> f64 {
    (kept - exact).norm() / exact.norm()
}

/// Three orthonormal tangents of the unit sphere at q.
fn tangents(q: &Vector4<f64>) -> [Vector4<f64>; 3] {
    let mut out = [Vector4::zeros(); 3];
    let mut basis: Vec<Vector4<f64>> = vec![*q];
    let mut n = 0;
    for k in 0..4 {
        let mut v = Vector4::zeros();
        v[k] = 1.0;
        for b in &basis {
            v -= b * b.dot(&v);
        }
        if v.norm() > 0.3 && n < 3 {
            let v = v.normalize();
            basis.push(v);
            out[n] = v;
            n += 1;
        }
    }
    out
}

/// The point at chord distance `dq` from q along the tangent direction `t` (unit).
fn along(q: &Vector4<f64>, t: &Vector4<f64>, dq: f64) -> Vector4<f64> {
    let phi = 2.0 * (dq / 2.0).asin();
    q * phi.cos() + t * phi.sin()
}

/// The tick point (q moved by dq along Σuᵢtᵢ, rate moved by dw along v); None if it leaves
/// the hemisphere w ≥ 0 (error_quaternion would flip it, far outside the bound).
fn tick(
    p: &Point,
    t: &[Vector4<f64>; 3],
    u: &Vector3<f64>,
    v: &Vector3<f64>,
    dq: f64,
    dw: f64,
) -> Option<Point> {
    let dir = t[0] * u[0] + t[1] * u[1] + t[2] * u[2];
    let q_e = if dq > 0.0 {
        along(&p.q_e, &dir, dq)
    } else {
        p.q_e
    };
    (q_e[0] >= 0.0).then_some(Point {
        q_e,
        rate: p.rate + v * dw,
    })
}

/// Worst exact error for kept gain at `p` over moves within (dq, dw); None if p fails to solve.
pub fn worst_at(w: &AttitudeWeights, p: &Point, dq: f64, dw: f64) -> Option<Worst> {
    let k0 = gain(w, p)?;
    let t = tangents(&p.q_e);
    let z = Vector3::zeros();
    // Secant columns of ΔK per unit direction: 3 quaternion, 3 rate (central, at full size).
    let mut cols = SMatrix::<f64, 28, 6>::zeros();
    for i in 0..6 {
        let mut u = z;
        let mut v = z;
        if i < 3 {
            u[i] = 1.0
        } else {
            v[i - 3] = 1.0
        }
        let mut diff = Gain::zeros();
        for sgn in [1.0, -1.0] {
            let kp = tick(p, &t, &(u * sgn), &(v * sgn), dq, dw)
                .and_then(|pt| gain(w, &pt))
                .unwrap_or(k0);
            diff += (kp - k0) * sgn * 0.5;
        }
        cols.set_column(
            i,
            &SMatrix::<f64, 28, 1>::from_column_slice(diff.as_slice()),
        );
    }
    let h = cols.transpose() * cols;
    let mut best: Option<Worst> = None;
    let starts = [
        [1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        [1.0, 1.0, 1.0, 1.0, -1.0, 1.0],
        [1.0, -1.0, 0.0, 0.0, 1.0, -1.0],
        [0.3, 0.5, -0.8, -0.6, 0.2, 0.7],
    ];
    for s in starts {
        let mut x = SMatrix::<f64, 6, 1>::from_column_slice(&s);
        for _ in 0..60 {
            let g = h * x;
            let (gu, gv) = (
                g.fixed_rows::<3>(0).into_owned(),
                g.fixed_rows::<3>(3).into_owned(),
            );
            let u = if gu.norm() > 0.0 {
                gu.normalize()
            } else {
                x.fixed_rows::<3>(0).into_owned()
            };
            let v = if gv.norm() > 0.0 {
                gv.normalize()
            } else {
                x.fixed_rows::<3>(3).into_owned()
            };
            x.fixed_rows_mut::<3>(0).copy_from(&u);
            x.fixed_rows_mut::<3>(3).copy_from(&v);
        }
        let u: Vector3<f64> = x.fixed_rows::<3>(0).into_owned();
        let v: Vector3<f64> = x.fixed_rows::<3>(3).into_owned();
        // The linear model is odd; the exact error is not quite: try both signs.
        for sgn in [1.0, -1.0] {
            let Some(pt) = tick(p, &t, &(u * sgn), &(v * sgn), dq, dw) else {
                continue;
            };
            let Some(k1) = gain(w, &pt) else { continue };
            let e = rel(&k0, &k1);
            if best.is_none_or(|b| e > b.error) {
                best = Some(Worst {
                    error: e,
                    solved: *p,
                    tick: pt,
                });
            }
        }
    }
    best
}

/// A point from an error angle (deg) about an axis and a rate vector.
pub fn point(angle_deg: f64, axis: &Vector3<f64>, rate: Vector3<f64>) -> Point {
    let axis = nalgebra::Unit::new_normalize(*axis);
    let q = UnitQuaternion::from_axis_angle(&axis, angle_deg.to_radians());
    Point {
        q_e: error_quaternion(&q, &UnitQuaternion::identity()),
        rate,
    }
}

/// Fibonacci-sphere unit vectors.
pub fn sphere(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let th = golden * i as f64;
            Vector3::new(r * th.cos(), r * th.sin(), z)
        })
        .collect()
}

/// The dense sampling of solved points: angles 0–180°, `n_axes` axes, rates 0, ½ and all of
/// `rate_max` along `n_rates` directions (plus the body axes).
pub fn samples(n_axes: usize, n_rates: usize, rate_max: f64) -> Vec<Point> {
    let angles = [
        0.0, 20.0, 45.0, 70.0, 90.0, 110.0, 135.0, 160.0, 175.0, 179.0, 180.0,
    ];
    let axes = sphere(n_axes);
    let mut dirs = sphere(n_rates);
    dirs.extend([Vector3::x(), Vector3::y(), Vector3::z(), -Vector3::z()]);
    let mut out = Vec::new();
    for &a in &angles {
        let axes_here = if a == 0.0 { &axes[..1] } else { &axes[..] };
        for axis in axes_here {
            out.push(point(a, axis, Vector3::zeros()));
            for d in &dirs {
                for m in [0.5, 1.0] {
                    out.push(point(a, axis, d * (m * rate_max)));
                }
            }
        }
    }
    out
}

/// Coordinate search on the solved point (angle-axis and rate) from `start`, keeping the
/// rate within `rate_max` − dw and w ≥ 0.
pub fn refine(w: &AttitudeWeights, start: Worst, dq: f64, dw: f64, rate_max: f64) -> Worst {
    let mut best = start;
    let mut step_q = 0.1;
    let mut step_w = 0.1 * rate_max;
    for _ in 0..6 {
        let mut improved = true;
        while improved {
            improved = false;
            let p = best.solved;
            let t = tangents(&p.q_e);
            let mut cands = Vec::new();
            for dir in t.iter().flat_map(|d| [*d, -d]) {
                let q = (p.q_e + dir * step_q).normalize();
                let q = if q[0] < 0.0 { -q } else { q };
                cands.push(Point {
                    q_e: q,
                    rate: p.rate,
                });
            }
            for k in 0..3 {
                for sgn in [1.0, -1.0] {
                    let mut r = p.rate;
                    r[k] += sgn * step_w;
                    if r.norm() <= rate_max - dw {
                        cands.push(Point {
                            q_e: p.q_e,
                            rate: r,
                        });
                    }
                }
            }
            for c in cands {
                if let Some(wst) = worst_at(w, &c, dq, dw) {
                    if wst.error > best.error {
                        best = wst;
                        improved = true;
                    }
                }
            }
        }
        step_q /= 3.0;
        step_w /= 3.0;
    }
    best
}

/// The worst case: dense samples, then the `keep` worst refined.
pub fn worst_case(
    w: &AttitudeWeights,
    dq: f64,
    dw: f64,
    rate_max: f64,
    n_axes: usize,
    n_rates: usize,
    keep: usize,
) -> Worst {
    let mut found: Vec<Worst> = samples(n_axes, n_rates, rate_max - dw)
        .iter()
        .filter_map(|p| worst_at(w, p, dq, dw))
        .collect();
    found.sort_by(|a, b| b.error.total_cmp(&a.error));
    found
        .into_iter()
        .take(keep)
        .map(|s| refine(w, s, dq, dw, rate_max))
        .max_by(|a, b| a.error.total_cmp(&b.error))
        .expect("some point solves")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::attitude::{DEFAULT_REUSE_Q, DEFAULT_REUSE_RATE_RAD_S};

    /// ATT_LQR_REUSE_Q / ATT_LQR_REUSE_W range maxima (params/src/table.rs).
    fn range_max() -> (f64, f64) {
        let row = |p: params::Param| p.def().max;
        (
            row(params::Param::ATT_LQR_REUSE_Q),
            row(params::Param::ATT_LQR_REUSE_W),
        )
    }

    fn weights(q_ang: f64, q_rate: f64) -> AttitudeWeights {
        AttitudeWeights {
            q_ang,
            q_rate,
            q_yaw_scale: 0.25,
            r: 0.1,
        }
    }

    fn measure(w: &AttitudeWeights, dq: f64, dw: f64) -> f64 {
        let wst = worst_case(w, dq, dw, GYRO_RANGE_RAD_S, 10, 8, 3);
        let angle = 2.0 * wst.solved.q_e[0].clamp(-1.0, 1.0).acos().to_degrees();
        crate::say!(
            "{w:?} dq {dq} dw {dw}: {:.3} % solved at {angle:.1}°, rate {:.3?}, tick q_e {:.4?}",
            100.0 * wst.error,
            wst.solved.rate.as_slice(),
            wst.tick.q_e.as_slice()
        );
        wst.error
    }

    #[test]
    fn default_bounds_keep_the_gain_within_one_percent_over_the_whole_region() {
        // Claim 1 % (ATT_LQR_REUSE_Q doc); measured 0.92 % near 180° about z, at rest.
        let e = measure(
            &weights(40.0, 0.1),
            DEFAULT_REUSE_Q,
            DEFAULT_REUSE_RATE_RAD_S,
        );
        assert!(e <= 0.01, "{e:.4e}");
        // The old defaults (0.005, 0.1) give 1.34 %: the search finds what the grid missed.
        assert!(measure(&weights(40.0, 0.1), 0.005, 0.1) > 0.013);
    }

    #[test]
    fn the_range_maxima_keep_the_gain_within_three_percent_at_the_default_weights() {
        // Claim 3 % (no accepted pair beyond it); measured 2.7 %.
        let (dq, dw) = range_max();
        let e = measure(&weights(40.0, 0.1), dq, dw);
        assert!(e <= 0.03, "({dq}, {dw}): {e:.4e}");
    }

    #[test]
    fn default_bounds_at_the_tuning_corners_stay_within_three_percent() {
        // Measured worst 2.76 % at Q_ANG 5 / Q_RATE 2 (the others ≤ 1.02 %); the bound is the
        // claim plus 0.24 points for the search's sampling, which a denser run left unchanged.
        for (q_ang, q_rate) in [(5.0, 0.01), (5.0, 2.0), (400.0, 0.01), (400.0, 2.0)] {
            let e = measure(
                &weights(q_ang, q_rate),
                DEFAULT_REUSE_Q,
                DEFAULT_REUSE_RATE_RAD_S,
            );
            assert!(e < 0.03, "{q_ang} {q_rate}: {e:.4e}");
        }
    }
}
