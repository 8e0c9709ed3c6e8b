"""The two lockstep streams between sim-bridge and the autopilot it starts: shared memory
(the default) and TCP (`--lockstep tcp`, what an autopilot started by hand or under qemu
uses). Both fly the seed mission to the same figures, shared memory leaves no file behind,
and either side's crash ends the other instead of leaving it waiting."""

import glob
import os
import re
import signal
import subprocess
import time

import pytest

from sitl import BIN, ROOT, group_alive

SEED = str(ROOT / "missions" / "seed-hover.toml")


def fly_seed(tmp_path, lockstep):
    out = subprocess.run([str(BIN / "sim-bridge"), "--lockstep", lockstep, "--mission", SEED, "--speedup", "max",
                          "--params", str(tmp_path / f"{lockstep}.toml")],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    m = re.search(r"mission complete: sim ([0-9.]+) s, wall ([0-9.]+) s, ([0-9.]+)x real time, "
                  r"hold max error ([0-9.]+) m", out.stdout)
    assert m, out.stdout
    return out, float(m.group(3)), float(m.group(4))


@pytest.mark.parametrize("lockstep", ["shm", "tcp"])
def test_both_lockstep_streams_fly_the_seed_mission(tmp_path, lockstep):
    before = set(glob.glob("/dev/shm/quadpilot-lockstep-*"))
    out, speed, hold = fly_seed(tmp_path, lockstep)
    said = "shared memory" if lockstep == "shm" else "TCP"
    assert f"autopilot connected ({said})" in out.stderr, out.stderr
    # The seed mission's bound: its hold error is a draw from the sensor noise at take-off,
    # 0.0042-0.0099 m over 20 draws in process (sim-bridge/tests/closed_loop.rs); issue 25's
    # 1.5 cm is the bound.
    assert hold <= 0.015, hold
    print(f"{lockstep}: {speed:.1f}x real time, hold {hold:.4f} m")
    assert set(glob.glob("/dev/shm/quadpilot-lockstep-*")) == before


def start(tmp_path):
    proc = subprocess.Popen([str(BIN / "sim-bridge"), "--speedup", "1", "--params", str(tmp_path / "p.toml")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
                            start_new_session=True)
    deadline = time.time() + 20
    while time.time() < deadline:
        kids = subprocess.run(["pgrep", "-P", str(proc.pid), "autopilot"], capture_output=True, text=True).stdout.split()
        if kids:
            return proc, int(kids[0])
        time.sleep(0.1)
    raise AssertionError("sim-bridge started no autopilot")


def test_a_killed_autopilot_ends_sim_bridge(tmp_path):
    proc, ap = start(tmp_path)
    try:
        time.sleep(2)
        os.kill(ap, signal.SIGKILL)
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode != 0, out
        assert "autopilot link closed" in out, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_killed_sim_bridge_ends_the_autopilot(tmp_path):
    proc, ap = start(tmp_path)
    try:
        time.sleep(2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        # The autopilot notices its simulator gone (within its 20 ms peer check) and exits.
        deadline = time.time() + 5
        while group_alive(proc.pid) and time.time() < deadline:
            time.sleep(0.05)
        assert not group_alive(proc.pid), "the autopilot outlived its simulator"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
