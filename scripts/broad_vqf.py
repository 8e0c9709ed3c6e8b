#!/usr/bin/env python3
"""Causal VQF (Laidig & Seel 2023, PyPI `vqf`, default parameters) on the BROAD trials.

Runs the online `VQF` filter sample by sample (the offline variant looks ahead and is not
causal), maps its ENU-referenced attitude to NED and scores it with the metric of
autopilot/tests/broad.rs and ../shared/data/broad/README.md.

Writes
- docs/broad_vqf.csv: trial,total_deg,heading_deg,inclination_deg (read by the broad test);
- target/broad_vqf/NAME.csv: t,total_deg,heading_deg,inclination_deg per row (for the plots).

Usage: PYTHON scripts/broad_vqf.py [DATA_DIR ...]
(default ../shared/data/broad and ../shared/data/broad-extra, the twelve the test reads;
PYTHON has numpy and vqf, e.g. a venv with `pip install numpy vqf==2.1.2`)
"""
import os
import sys

import numpy as np
from vqf import VQF

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def quat_mul(a, b):
    """Hamilton product of (..., 4) arrays in w, x, y, z order."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


# VQF's reference frame is ENU; NED is ENU turned 180° about (1, 1, 0)/√2.
Q_NED_FROM_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])


def errors_deg(q_est, q_truth):
    """Per-row total, heading and inclination errors (deg) as the BROAD README defines them."""
    conj = q_truth * np.array([1.0, -1.0, -1.0, -1.0])
    e = quat_mul(q_est, conj)
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    w, z = np.abs(e[:, 0]), np.abs(e[:, 3])
    total = 2.0 * np.arccos(np.minimum(w, 1.0))
    heading = 2.0 * np.arctan2(z, w)
    incl = 2.0 * np.arccos(np.minimum(np.sqrt(w * w + z * z), 1.0))
    return np.degrees(np.stack([total, heading, incl], axis=1))


def run_trial(imu_path, truth_path):
    imu = np.loadtxt(imu_path, delimiter=",", skiprows=1)
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1)
    if len(imu) != len(truth):
        raise SystemExit(f"{imu_path}: {len(imu)} rows, truth has {len(truth)}")
    t = imu[:, 0]
    ts = float(np.median(np.diff(t)))
    gyr = np.ascontiguousarray(imu[:, 1:4])
    acc = np.ascontiguousarray(imu[:, 4:7])
    mag = np.ascontiguousarray(imu[:, 7:10])
    vqf = VQF(ts)
    q_enu = np.empty((len(t), 4))
    for k in range(len(t)):
        vqf.update(gyr[k], acc[k], mag[k])
        q_enu[k] = vqf.getQuat9D()
    q_ned = quat_mul(np.broadcast_to(Q_NED_FROM_ENU, q_enu.shape), q_enu)
    q_truth = truth[:, 1:5]
    scored = (truth[:, 5] == 1) & np.all(np.isfinite(q_truth), axis=1)
    err = np.full((len(t), 3), np.nan)
    err[scored] = errors_deg(q_ned[scored], q_truth[scored])
    rmse = np.sqrt(np.mean(err[scored] ** 2, axis=0))
    return t, err, rmse


def main():
    shared = os.path.join(ROOT, "..", "shared", "data")
    dirs = sys.argv[1:] or [os.path.join(shared, "broad"), os.path.join(shared, "broad-extra")]
    names = sorted((f[: -len(".imu.csv")], d) for d in dirs for f in os.listdir(d)
                   if f.endswith(".imu.csv"))
    if not names:
        raise SystemExit(f"no NAME.imu.csv in {dirs}")
    series_dir = os.path.join(ROOT, "target", "broad_vqf")
    os.makedirs(series_dir, exist_ok=True)
    rows = []
    print(f"{'trial (causal VQF RMSE, deg)':<40} {'total':>8} {'heading':>8} {'incl.':>8}")
    for name, data in names:
        t, err, rmse = run_trial(os.path.join(data, name + ".imu.csv"),
                                 os.path.join(data, name + ".truth.csv"))
        rows.append((name, *rmse))
        print(f"{name:<40} {rmse[0]:>8.2f} {rmse[1]:>8.2f} {rmse[2]:>8.2f}", flush=True)
        path = os.path.join(series_dir, name + ".csv")
        with open(path + ".tmp", "w") as f:
            f.write("t,total_deg,heading_deg,inclination_deg\n")
            for k in range(len(t)):
                f.write(f"{t[k]:.4f},{err[k, 0]:.4f},{err[k, 1]:.4f},{err[k, 2]:.4f}\n")
        os.replace(path + ".tmp", path)
    m = np.mean([r[1:] for r in rows], axis=0)
    print(f"{'mean':<40} {m[0]:>8.2f} {m[1]:>8.2f} {m[2]:>8.2f}")
    out = os.path.join(ROOT, "docs", "broad_vqf.csv")
    with open(out + ".tmp", "w") as f:
        f.write("trial,total_deg,heading_deg,inclination_deg\n")
        for r in rows:
            f.write(f"{r[0]},{r[1]:.3f},{r[2]:.3f},{r[3]:.3f}\n")
    os.replace(out + ".tmp", out)


if __name__ == "__main__":
    main()
