#!/usr/bin/env python3
"""Builds "with breaks" versions of the BROAD trials (the shared eight have none) and scores
the estimator (`autopilot estimate`) and causal VQF on them.

After every BREAK_EVERY_S of the motion phase, at the next moment the body turns slowly
(< SLOW_RAD_S), a rest of BREAK_S is spliced in where the body is: the gyro replays the
trial's own opening rest (its bias and noise); the accelerometer replays that rest turned
by the truth from the opening rest's attitude to the splice point's (the point is slow, so
truth and IMU agree there). The magnetometer either holds its reading at the splice point (a
50 ms mean) plus the opening rest's noise (BREAK_FIELD=local, the default: a rest where the
body is), or replays the opening rest turned the same way (BREAK_FIELD=table: the body is
put back where it started). The inserted rows are scored (moving = 1)
with the splice point's truth, as the breaks of the real trials are.

Usage: .venv/bin/python scripts/broad_breaks.py [DATA_DIR]
(env AUTOPILOT: the binary, default target/release/autopilot; PARAMS: a parameter file)
Writes target/broad_breaks/NAME.{imu,truth}.csv and prints both methods' RMSEs.
"""
import os
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import broad_vqf as bv  # noqa: E402

BREAK_EVERY_S = 20.0
BREAK_S = 20.0
SLOW_RAD_S = 0.2


def rot(q):
    """Rotation matrices (body→NED) of (N, 4) quaternions w, x, y, z."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def splice(imu, truth):
    t = imu[:, 0]
    dt = float(np.median(np.diff(t)))
    moving = truth[:, 5] == 1
    first = int(np.flatnonzero(moving)[0])
    last = int(np.flatnonzero(moving)[-1])
    n_rest = int(BREAK_S / dt)
    # The opening rest, minus its first seconds (the filters start there).
    rest = imu[int(2.0 / dt):first - int(1.0 / dt)]
    reps = int(np.ceil(n_rest / len(rest)))
    rest = np.concatenate([rest] * reps)[:n_rest]
    rest_truth = truth[int(2.0 / dt):first - int(1.0 / dt), 1:5]
    q0 = rest_truth[np.all(np.isfinite(rest_truth), axis=1)].mean(axis=0)
    r0 = rot(q0[None] / np.linalg.norm(q0))[0]
    noise = rest[:, 4:10] - rest[:, 4:10].mean(axis=0)
    win = int(0.05 / dt)
    slow = np.convolve(np.linalg.norm(imu[:, 1:4], axis=1), np.ones(2 * win + 1) / (2 * win + 1), "same") < SLOW_RAD_S
    pieces_imu, pieces_truth = [], []
    k = 0
    next_break = t[first] + BREAK_EVERY_S
    for i in range(len(t)):
        if first < i < last and t[i] >= next_break and slow[i] and np.all(np.isfinite(truth[i, 1:5])):
            pieces_imu.append(imu[k:i])
            pieces_truth.append(truth[k:i])
            k = i
            next_break = t[i] + BREAK_EVERY_S
            ri = rot(truth[i:i + 1, 1:5])[0]
            acc = rest[:, 4:7] @ (ri.T @ r0).T
            if os.environ.get("BREAK_FIELD", "local") == "table":
                mag = rest[:, 7:10] @ (ri.T @ r0).T
            else:
                mag = imu[i - win:i + win + 1, 7:10].mean(axis=0) + noise[:, 3:]
            block = np.column_stack([np.zeros(n_rest), rest[:, 1:4], acc, mag])
            tb = np.tile(truth[i], (n_rest, 1))
            pieces_imu.append(block)
            pieces_truth.append(tb)
    pieces_imu.append(imu[k:])
    pieces_truth.append(truth[k:])
    out_imu = np.concatenate(pieces_imu)
    out_truth = np.concatenate(pieces_truth)
    out_imu[:, 0] = np.arange(len(out_imu)) * dt
    out_truth[:, 0] = out_imu[:, 0]
    return out_imu, out_truth


def main():
    root = bv.ROOT
    data = sys.argv[1] if len(sys.argv) > 1 else os.path.join(root, "..", "shared", "data", "broad")
    out_dir = os.path.join(root, "target", "broad_breaks")
    os.makedirs(out_dir, exist_ok=True)
    exe = os.environ.get("AUTOPILOT", os.path.join(root, "target", "release", "autopilot"))
    extra = ["--params", os.environ["PARAMS"]] if os.environ.get("PARAMS") else []
    names = sorted(f[: -len(".imu.csv")] for f in os.listdir(data) if f.endswith(".imu.csv"))
    print(f"{'trial with breaks (total RMSE, deg)':<40} {'ours':>8} {'VQF':>8}")
    ours_all, vqf_all = [], []
    for name in names:
        imu = np.loadtxt(os.path.join(data, name + ".imu.csv"), delimiter=",", skiprows=1)
        truth = np.loadtxt(os.path.join(data, name + ".truth.csv"), delimiter=",", skiprows=1)
        b_imu, b_truth = splice(imu, truth)
        ip = os.path.join(out_dir, name + ".imu.csv")
        tp = os.path.join(out_dir, name + ".truth.csv")
        np.savetxt(ip, b_imu, delimiter=",", header="t,gx,gy,gz,ax,ay,az,mx,my,mz", comments="", fmt="%.7g")
        np.savetxt(tp, b_truth, delimiter=",", header="t,qw,qx,qy,qz,moving", comments="", fmt="%.7g")
        _, _, vqf_rmse = bv.run_trial(ip, tp)
        est = os.path.join(out_dir, name + ".est.csv")
        subprocess.run([exe, "estimate", ip, est, *extra], check=True, capture_output=True)
        q = np.loadtxt(est, delimiter=",", skiprows=1)[:, 1:5]
        scored = (b_truth[:, 5] == 1) & np.all(np.isfinite(b_truth[:, 1:5]), axis=1)
        ours = np.sqrt(np.mean(bv.errors_deg(q[scored], b_truth[scored, 1:5]) ** 2, axis=0))
        ours_all.append(ours[0])
        vqf_all.append(vqf_rmse[0])
        print(f"{name:<40} {ours[0]:>8.2f} {vqf_rmse[0]:>8.2f}", flush=True)
    print(f"{'mean':<40} {np.mean(ours_all):>8.2f} {np.mean(vqf_all):>8.2f}")


if __name__ == "__main__":
    main()
