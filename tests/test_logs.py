"""Flight logs (ULog) end to end: written by the autopilot in SITL, read by pyulog and
checked against the simulator's truth, listed and downloaded byte-identical by MAVProxy,
downloaded by `gcs log download` through a link that drops 20 % of datagrams, and a long
flight at 1 kHz logged without a dropout."""

import math
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from lossy_proxy import LossyProxy
from mav import arm, connect, mavlink, recv, wait_armable
from sitl import BIN, ROOT

VENV_BIN = ROOT / ".venv" / "bin"
TOPICS = ["sensor_combined", "vehicle_attitude", "vehicle_angular_velocity", "vehicle_attitude_setpoint",
          "vehicle_rates_setpoint", "actuator_outputs", "vehicle_local_position",
          "vehicle_local_position_setpoint", "estimator_innovations", "estimator_sensor_bias",
          "input_rc", "vehicle_status", "control_wrench", "lqr_status", "loop_timing", "logger_status",
          "battery_status"]


def fly_mission(tmp, mission, timeout=600, extra=(), speedup="max"):
    """sim-bridge --mission in `tmp` (lockstep, as fast as it goes unless `speedup` says);
    returns (log path, truth rows, stdout, wall s)."""
    t0 = time.time()
    out = subprocess.run([str(BIN / "sim-bridge"), "--mission", str(mission), "--speedup", speedup,
                          "--params", str(tmp / "params.toml"), "--truth", str(tmp / "truth.csv"), *extra],
                         cwd=tmp, capture_output=True, text=True, timeout=timeout)
    wall = time.time() - t0
    assert out.returncode == 0, out.stdout + out.stderr
    logs = re.findall(r"^flight log: (.+)$", out.stdout, re.M)
    assert len(logs) == 1, out.stdout + out.stderr
    rows = [list(map(float, line.split(","))) for line in (tmp / "truth.csv").read_text().splitlines()[1:]]
    return tmp / logs[0], rows, out.stdout, wall


def angle_deg(q1, q2):
    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    return math.degrees(2 * math.acos(min(1.0, dot)))


def test_pyulog_reads_a_sitl_flight_and_its_attitude_matches_the_truth(tmp_path):
    from pyulog import ULog

    log_path, truth, _, _ = fly_mission(tmp_path, ROOT / "missions" / "seed-hover.toml")
    info = subprocess.run([str(VENV_BIN / "ulog_info"), str(log_path)], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    for topic in TOPICS:
        assert re.search(rf"^ {topic} \(0, \d+\)\s+\d+", info.stdout, re.M), (topic, info.stdout)
    assert "No Dropouts" in info.stdout
    assert "sys_name: quadpilot" in info.stdout

    ulog = ULog(str(log_path))
    assert ulog.dropouts == []
    assert ulog.initial_parameters["SDLOG_MODE"] == 0
    assert abs(ulog.initial_parameters["ATT_LQR_R"] - 0.1) < 1e-6
    texts = [m.message for m in ulog.logged_messages]
    assert any("Takeoff detected" in t for t in texts), texts
    # The simulated 3S pack, under PX4's battery_status field names.
    bat = ulog.get_dataset("battery_status").data
    assert all(9.0 < v < 12.7 for v in bat["voltage_v"]), bat["voltage_v"]
    assert max(bat["current_a"]) > 1.0, max(bat["current_a"])
    assert all(0.0 < r <= 1.0 for r in bat["remaining"]), bat["remaining"]
    mah = bat["discharged_mah"]
    assert all(b >= a for a, b in zip(mah, mah[1:])) and mah[-1] > mah[0], (mah[0], mah[-1])
    assert set(bat["cell_count"]) == {3} and set(bat["connected"]) == {1}
    att = ulog.get_dataset("vehicle_attitude").data
    t_log = att["timestamp"]
    q_log = [att[f"q[{i}]"] for i in range(4)]
    # Logged from arming to disarming, at the default 100 Hz.
    duration_s = (t_log[-1] - t_log[0]) * 1e-6
    assert 6.0 < duration_s < 15.0, duration_s
    assert 95 < len(t_log) / duration_s < 105

    # The truth every 10 ms against the logged estimate at the nearest time (≤ 5 ms off).
    errors = []
    j = 0
    for row in truth:
        t_us = row[0]
        if t_us < t_log[0] or t_us > t_log[-1]:
            continue
        while j + 1 < len(t_log) and abs(t_log[j + 1] - t_us) <= abs(t_log[j] - t_us):
            j += 1
        assert abs(t_log[j] - t_us) <= 5_000
        errors.append(angle_deg(row[1:5], [q_log[i][j] for i in range(4)]))
    assert len(errors) > 500
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    print(f"attitude error over {len(errors)} truth rows: rms {rms:.2f} deg, max {max(errors):.2f} deg")
    # The estimator's SITL error (README, SITL section) is well under a degree in tilt and
    # a few degrees in heading; the log must carry that estimate, not something else.
    assert rms < 3.0 and max(errors) < 6.0, (rms, max(errors))


def arm_and_disarm(api, log_dir, min_bytes):
    """One logging session (SDLOG_MODE 0: from arming to disarming) of at least
    `min_bytes` (a loaded machine runs the SITL slower than real time)."""
    wait_armable(api)
    arm(api)
    arm_and_disarm_armed(api, log_dir, min_bytes)


GCS_PORT = 14671


def test_a_log_rate_set_just_before_arming_applies_to_that_flight(sitl):
    """SDLOG_RATE 0 sent and the vehicle armed at once, in one burst: that flight is logged
    every tick (1 kHz), not at the 100 Hz the logger had before. (Through the link the two
    land more than one parameter sweep apart, so the old race shows only in the unit test
    `a_rate_set_just_before_arming_applies_to_the_flight_it_precedes`.)"""
    from pyulog import ULog

    s = sitl(speedup="1", params_text="COM_DISARM_PRFLT = 0.0\n")
    api = connect("udpin:0.0.0.0:14540")
    wait_armable(api)
    api.mav.param_set_send(1, 1, b"SDLOG_RATE", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
    api.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1
                and h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    arm_and_disarm_armed(api, s.dir / "logs", 400_000)
    logs = sorted((s.dir / "logs").glob("*.ulg"))
    assert len(logs) == 1, s.log_text()
    ulog = ULog(str(logs[0]), ["vehicle_attitude"])
    t = ulog.get_dataset("vehicle_attitude").data["timestamp"]
    duration_s = (t[-1] - t[0]) * 1e-6
    rate_hz = len(t) / duration_s
    print(f"SDLOG_RATE 0 set with the arming: {len(t)} attitude records over {duration_s:.2f} s, {rate_hz:.0f} Hz")
    assert ulog.initial_parameters["SDLOG_RATE"] == 0
    assert abs(rate_hz - 1000) < 5, rate_hz


def arm_and_disarm_armed(api, log_dir, min_bytes):
    """Waits (armed) for `min_bytes` of log, then disarms and waits for the disarmed heartbeat."""
    deadline = time.time() + 60
    while sum(p.stat().st_size for p in log_dir.glob("*.ulg")) < min_bytes:
        assert time.time() < deadline, list(log_dir.glob("*"))
        time.sleep(0.2)
    api.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    assert recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1
                and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    # The writer closes the file after the disarming tick: wait for its size to settle.
    last, deadline = -1, time.time() + 10
    while (size := sum(p.stat().st_size for p in log_dir.glob("*.ulg"))) != last:
        assert time.time() < deadline
        last = size
        time.sleep(0.3)


def test_mavproxy_and_gcs_download_the_log_byte_identical(sitl, tmp_path):
    # Armed on the ground until the log is big enough: no preflight auto-disarm.
    s = sitl(speedup="1", params_text="COM_DISARM_PRFLT = 0.0\n")
    api = connect("udpin:0.0.0.0:14540")
    arm_and_disarm(api, s.dir / "logs", 60_000)
    logs = sorted((s.dir / "logs").glob("*.ulg"))
    assert len(logs) == 1, s.log_text()
    original = logs[0].read_bytes()
    assert len(original) > 50_000

    state = tempfile.mkdtemp(prefix="mavproxy-")
    out = open(Path(state) / "out.txt", "w")
    proc = subprocess.Popen(
        [str(VENV_BIN / "mavproxy.py"), "--master=udpin:0.0.0.0:14550", "--state-basedir", state,
         "--target-system=1", "--target-component=1", "--source-system=255", "--default-modules=log"],
        stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, cwd=state,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def output():
        out.flush()
        return (Path(state) / "out.txt").read_text()

    def send(line):
        proc.stdin.write(line + "\n")
        proc.stdin.flush()

    try:
        deadline = time.time() + 20
        while "log list" not in output() or not re.search(r"Log 1 ", output()):
            assert time.time() < deadline, output()[-3000:]
            if "log list" not in output():
                time.sleep(2)
                send("log list")
            time.sleep(0.3)
        m = re.search(r"Log 1\s+numLogs 1\s+lastLog 1\s+size (\d+)", output())
        assert m and int(m.group(1)) == len(original), output()[-2000:]
        send("log download 1 mavproxy.ulg")
        deadline = time.time() + 60
        while "Finished downloading" not in output():
            assert time.time() < deadline, output()[-3000:]
            time.sleep(0.3)
        got = (Path(state) / "mavproxy.ulg").read_bytes()
        assert got == original, (len(got), len(original))
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        out.close()

    # The gcs through a proxy that drops a fifth of the datagrams each way.
    proxy = None
    deadline = time.time() + 10
    while proxy is None:
        try:
            proxy = LossyProxy(GCS_PORT, drop=0.20, dup=0.0, reorder=0.0, seed=5)
        except OSError:
            # MAVProxy's socket on 14550 may outlive its process by a moment.
            assert time.time() < deadline, "port 14550 stays taken after MAVProxy exited"
            time.sleep(0.2)
    try:
        dest = tmp_path / "gcs.ulg"
        r = subprocess.run([str(BIN / "gcs"), "--connect", f"udpin:127.0.0.1:{GCS_PORT}", "--json",
                            "log", "download", "latest", "-o", str(dest)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (r.stdout, r.stderr)
        assert dest.read_bytes() == original
        assert '"gap_requests"' in r.stdout
        down = proxy.loss_fraction("down")
        assert 0.17 < down < 0.23, proxy.stats
        print("gcs through 20 % loss:", r.stdout.strip(), proxy.stats)
    finally:
        proxy.close()

    # Erase: the vehicle's only log goes; the list is then empty.
    r = subprocess.run([str(BIN / "gcs"), "--json", "log", "erase"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert list((s.dir / "logs").glob("*.ulg")) == []
    r = subprocess.run([str(BIN / "gcs"), "log", "list"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("0 log(s)"), r.stdout


LONG_FLIGHT = """# Ten minutes of hold at 1 kHz: the logger must keep up on two cores.
[[items]]
kind = "takeoff"
alt_m = 1.0

[[items]]
kind = "hold"
duration_s = 600.0

[[items]]
kind = "land"
"""


def test_a_ten_minute_flight_at_1khz_logs_without_dropouts(tmp_path):
    """Ten minutes of flight at 1 kHz, logged every tick, at up to 10x real time (ten times
    the data rate of a real flight, 4.6 MB/s to disk): no dropout."""
    from pyulog import ULog

    mission = tmp_path / "long.toml"
    mission.write_text(LONG_FLIGHT)
    # One 2200 mAh pack hovers about 6 minutes (the battery failsafe lands it at ~490 s):
    # the scenario refills it every 150 s, before it reaches Low. The vehicle cannot know
    # of a swap in flight, so its charge count is turned off (BAT_CAPACITY -1: voltage only).
    (tmp_path / "params.toml").write_text("SDLOG_RATE = 0\nBAT_CAPACITY = -1.0\n")
    swaps = tmp_path / "swaps.toml"
    swaps.write_text("".join(f'[[events]]\nat_s = {t}.0\ndo = "battery 100"\n\n' for t in (150, 300, 450)))
    log_path, _, stdout, wall = fly_mission(tmp_path, mission, timeout=3600, extra=("--scenario", str(swaps)),
                                            speedup="10")
    ulog = ULog(str(log_path), ["vehicle_attitude", "logger_status"])
    assert ulog.dropouts == []
    att = ulog.get_dataset("vehicle_attitude").data["timestamp"]
    duration_s = (att[-1] - att[0]) * 1e-6
    assert duration_s > 600
    # Every tick logged: 1000 records per second of flight.
    assert abs(len(att) / duration_s - 1000) < 1, len(att) / duration_s
    size = log_path.stat().st_size
    print(f"10-minute flight: wall {wall:.1f} s, log {size / 1e6:.1f} MB, "
          f"{size / duration_s / 1e3:.0f} kB/s of flight; {stdout.strip()}")
