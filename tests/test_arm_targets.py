"""The Raspberry Pi builds (aarch64 and armv7, `--features pi`), run under Debian's
qemu-user: the aarch64 binary flies the seed mission as `autopilot --hal sim` against the
x86 sim-bridge, and both refuse `--hal pi` off a Pi with the clear error.

`scripts/test` cross-builds them when the targets and linkers are installed (`.ci/run`
installs them). Without them these tests skip, except under CI, where they must run."""

import os
import re
import shutil
import subprocess
import time

import pytest

from sitl import BIN, ROOT

TARGETS = {
    # target: (qemu, sysroot with the target's libc, ELF e_machine)
    "aarch64-unknown-linux-gnu": ("qemu-aarch64", "/usr/aarch64-linux-gnu", 183),
    "armv7-unknown-linux-gnueabihf": ("qemu-arm", "/usr/arm-linux-gnueabihf", 40),
}


def cross_binary(target):
    qemu, sysroot, machine = TARGETS[target]
    exe = ROOT / "target" / target / "release" / "autopilot"
    missing = [what for what, ok in [(str(exe), exe.is_file()), (qemu, shutil.which(qemu)),
                                     (sysroot, os.path.isdir(sysroot))] if not ok]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must cross-build and install qemu-user; missing: {missing}")
        pytest.skip(f"cross build not available here: {missing} (see .ci/run)")
    return [qemu, "-L", sysroot, str(exe)], exe, machine


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_pi_build_is_for_the_pi_and_refuses_hal_pi_off_a_pi(target, tmp_path):
    cmd, exe, machine = cross_binary(target)
    header = exe.read_bytes()[:20]
    assert header[:4] == b"\x7fELF" and int.from_bytes(header[18:20], "little") == machine
    out = subprocess.run([*cmd, "--hal", "pi", "--params", str(tmp_path / "p.toml")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "cannot open the Raspberry Pi's GPIO" in out.stderr and "is this one?" in out.stderr, out.stderr


def test_aarch64_autopilot_flies_the_seed_mission_under_qemu(tmp_path):
    cmd, _, _ = cross_binary("aarch64-unknown-linux-gnu")
    params = tmp_path / "params.toml"
    sim = subprocess.Popen(
        [str(BIN / "sim-bridge"), "--no-autopilot", "--mission", str(ROOT / "missions" / "seed-hover.toml"),
         "--speedup", "max", "--params", str(params), "--port", "4562"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    # sim-bridge writes the calibrated parameter file, then listens.
    deadline = time.time() + 30
    while not params.exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    # The headless mission client talks to the vehicle on its default port (UDP 18570).
    ap = subprocess.Popen([*cmd, "--hal", "sim", "--sim", "tcpout:127.0.0.1:4562", "--params", str(params)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        out, _ = sim.communicate(timeout=240)
    finally:
        for p in (sim, ap):
            if p.poll() is None:
                p.kill()
                p.wait()
    print(out[-1500:])
    assert sim.returncode == 0, out[-3000:]
    m = re.search(r"mission complete: sim ([0-9.]+) s, wall ([0-9.]+) s, ([0-9.]+)x real time, "
                  r"hold max error ([0-9.]+) m, touchdown ([0-9.]+) m/s", out)
    assert m, out[-3000:]
    hold, touchdown = float(m.group(4)), float(m.group(5))
    # Measured 0.65-0.73 cm, touchdown 0.21 m/s over four runs at 9.5-9.9x real time: the x86
    # flight's figures, the lockstep keeping the physics the same. Issue 25's 1.5 cm, as the
    # x86 lockstep test asserts (test_both_lockstep_streams_fly_the_seed_mission).
    assert hold <= 0.015 and touchdown < 0.3, m.group(0)
