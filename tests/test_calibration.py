"""Sensor calibration end to end: the vehicle's MAV_CMD_PREFLIGHT_CALIBRATION with PX4's
[cal] texts, sim-bridge turning the simulated vehicle through the motions, the gcs binary's
`calibrate`, and pymavlink checking the outcome (parameters read back, ATTITUDE against the
simulator's truth)."""

import json
import math
import re
import subprocess
import time

from mav import SEED_MISSION, arm, command, connect, drain, mavlink, param_value, recv, upload_mission, wait_armable
from sitl import BIN, ROOT

GCS = str(BIN / "gcs")
# pymavlink on the second port (14580 -> 14540); the gcs binary on the first (14550).
PYMAVLINK = "udpin:0.0.0.0:14540"
# common.xml 6; the v10 dialect pymavlink loads by default predates it.
MAV_RESULT_CANCELLED = getattr(mavlink, "MAV_RESULT_CANCELLED", 6)

# 30 % hard iron and 10 % soft iron on a unit field (the vehicle file's field is 1.0).
HARD_IRON = [0.2, -0.2, 0.1]
SOFT_IRON = [[1.1, 0.05, 0.0], [0.05, 0.92, 0.02], [0.0, 0.02, 1.0]]


def vehicle_file(tmp_path, hard=None, soft=None, tilt=None):
    text = (ROOT / "params" / "vehicle.toml").read_text()
    if hard is not None:
        text = re.sub(r"(?m)^mag_hard_iron = .*$", f"mag_hard_iron = {hard}", text)
    if soft is not None:
        text = re.sub(r"(?m)^mag_soft_iron = .*$", f"mag_soft_iron = {soft}", text)
    if tilt is not None:
        text = re.sub(r"(?m)^(lidar_max_tilt_deg = .*)$", rf"\1\nimu_tilt_deg = {tilt}", text)
    p = tmp_path / "vehicle.toml"
    p.write_text(text)
    return str(p)


def gcs(*args, timeout=240):
    return subprocess.run([GCS, "--wait", "30", *args], capture_output=True, text=True, timeout=timeout)


def calibrate(what, expect=0):
    out = gcs("calibrate", what, "--json")
    assert out.returncode == expect, (what, out.returncode, out.stdout, out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


def truth_yaw(path):
    """t_us -> yaw (deg) from sim-bridge's --truth CSV."""
    rows = {}
    for line in path.read_text().splitlines()[1:]:
        fields = line.split(",")
        if len(fields) < 8:
            continue  # the last row, cut short when the SITL stopped
        t, qw, qx, qy, qz = (float(v) for v in fields[:5])
        rows[int(t) // 10_000] = math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
    return rows


def attitudes(m, seconds):
    """ATTITUDE for `seconds`, from now: what queued up on the socket before is dropped."""
    drain(m)
    out = []
    deadline = time.time() + seconds
    while time.time() < deadline:
        out.append(recv(m, "ATTITUDE", 5))
    return out


def test_mag_calibration_of_30_percent_hard_and_10_percent_soft_iron_then_the_seed_mission_holds_heading(sitl, tmp_path):
    truth = tmp_path / "truth.csv"
    vf = vehicle_file(tmp_path, hard=HARD_IRON, soft=SOFT_IRON)
    s = sitl(speedup="10", params_text="COM_DISARM_PRFLT = 0.0\n",
             extra=["--uncalibrated", "--vehicle", vf, "--truth", str(truth)])
    m = connect(PYMAVLINK)
    try:
        # Uncalibrated, the iron turns the heading at rest (truth: 0°).
        before = max(abs(wrap_deg(math.degrees(a.yaw))) for a in attitudes(m, 1.0))
        print(f"heading error at rest before calibration: {before:.1f} deg")
        assert before > 5.0, before

        for what in ("gyro", "accel"):
            r = calibrate(what)
            assert r["ok"] and r["result"] == "ACCEPTED", r
            print(what, r["values"])
        r = calibrate("mag")
        print("mag", r["values"], "messages", len(r["messages"]))
        assert r["messages"][0] == "[cal] calibration started: 2 mag", r["messages"][:3]
        assert r["messages"][-1] == "[cal] calibration done: mag", r["messages"][-3:]
        assert any(t.startswith("[cal] progress <") for t in r["messages"])
        for axis, want in zip("XYZ", HARD_IRON):
            got = r["values"][f"CAL_MAG_{axis}OFF"]
            assert abs(got - want) < 0.02, (axis, got, want)
        # Read back by a second client, from the vehicle.
        assert abs(param_value(m, "CAL_MAG_XOFF").param_value - r["values"]["CAL_MAG_XOFF"]) < 1e-6

        # Refused while armed.
        arm(m)
        result, texts = command(m, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1, 0, 0, 0, 0, 0, 0)
        assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED, (result, texts)
        assert "Calibration denied: armed" in texts, texts
        result, _ = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
        assert result == mavlink.MAV_RESULT_ACCEPTED

        # The seed mission, heading compared with the simulator's truth.
        assert upload_mission(m, SEED_MISSION) == mavlink.MAV_MISSION_ACCEPTED
        arm(m)
        result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 2)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts
        flown = []
        deadline = time.time() + 60
        airborne = False
        while time.time() < deadline:
            msg = recv(m, ["ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT"], 5)
            if msg.get_type() == "LOCAL_POSITION_NED" and -msg.z > 0.1:
                airborne = True
            elif msg.get_type() == "ATTITUDE" and airborne:
                flown.append((msg.time_boot_ms, math.degrees(msg.yaw)))
            elif msg.get_type() == "STATUSTEXT" and "Landing detected" in msg.text:
                break
        assert airborne and len(flown) > 100, len(flown)
    finally:
        m.close()
        s.stop()
    rows = truth_yaw(truth)
    errs = [abs(wrap_deg(yaw - rows[t_ms // 10])) for t_ms, yaw in flown if t_ms // 10 in rows]
    print(f"seed mission: {len(errs)} ATTITUDE samples, heading error max {max(errs):.2f} deg, "
          f"mean {sum(errs) / len(errs):.2f} deg")
    assert len(errs) > 100
    # README: 0.16° (the issue: 2°); asserted with a 0.34° margin.
    assert max(errs) < 0.5, max(errs)


def test_a_cancelled_and_a_low_coverage_mag_calibration_keep_the_old_values(sitl):
    old = "CAL_MAG_XOFF = 0.33\nCAL_MAG_YY = 1.05\nCAL_TIMEOUT = 30.0\n"
    s = sitl(speedup="10", params_text=old, extra=["--uncalibrated"])
    m = connect(PYMAVLINK)
    try:
        wait_armable_or_uncalibrated(m)
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1, 0, 0, 0, 0, 0)
        ack = recv(m, "COMMAND_ACK", 5, cond=lambda a: a.command == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION)
        assert ack.result == mavlink.MAV_RESULT_IN_PROGRESS
        recv(m, "STATUSTEXT", 10, cond=lambda t: t.text.startswith("[cal] progress <") and t.text != "[cal] progress <0>")
        # Cancel: every parameter 0 (PX4).
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, 0)
        recv(m, "STATUSTEXT", 5, cond=lambda t: t.text == "[cal] calibration cancelled")
        final = recv(m, "COMMAND_ACK", 5, cond=lambda a: a.command == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION
                     and a.result != mavlink.MAV_RESULT_ACCEPTED)
        assert final.result == MAV_RESULT_CANCELLED
        s.fault("cal dance stop")
        assert abs(param_value(m, "CAL_MAG_XOFF").param_value - 0.33) < 1e-6
        assert abs(param_value(m, "CAL_MAG_YY").param_value - 1.05) < 1e-6
        assert param_value(m, "CAL_MAG_ID").param_value == 0

        # Low coverage: the simulator does not turn the vehicle.
        s.fault("cal dance off")
        s.fault_time("CalDanceAuto(false)")
        r = calibrate("mag", expect=4)
        print("low coverage:", r["reason"])
        assert r["result"] == "FAILED" and "poor coverage" in r["reason"], r
        assert abs(param_value(m, "CAL_MAG_XOFF").param_value - 0.33) < 1e-6
        assert abs(param_value(m, "CAL_MAG_YY").param_value - 1.05) < 1e-6
        assert "CAL_MAG_XOFF = 0.33" in s.params.read_text()
    finally:
        m.close()


def wait_armable_or_uncalibrated(m, timeout=30):
    """Until the estimator has converged (pre-arm then only names the calibrations)."""
    recv(m, "ATTITUDE", timeout)
    time.sleep(1.0)


def test_level_calibration_removes_a_3_degree_mounting_tilt(sitl, tmp_path):
    # 2.1213° roll and pitch: 3.0° in all.
    vf = vehicle_file(tmp_path, tilt=[2.1213, 2.1213])
    s = sitl(speedup="10", extra=["--uncalibrated", "--vehicle", vf])
    m = connect(PYMAVLINK)
    try:
        time.sleep(2.0)
        tilt = lambda a: math.degrees(math.hypot(a.roll, a.pitch))
        att = attitudes(m, 0.5)
        before = sum(tilt(a) for a in att) / len(att)
        print(f"tilt at rest before level calibration: {before:.2f} deg (truth: level)")
        # The mounting plus the accelerometer bias (0.05, -0.04 m/s²: ~0.3°), which level also takes out.
        assert 2.5 < before < 5.5, before
        # PX4's bring-up order: gyro, then level.
        assert calibrate("gyro")["ok"]
        r = calibrate("level")
        print("level", r["values"])
        assert r["messages"][-1] == "[cal] calibration done: level"
        # The estimator takes the new board rotation in within seconds of simulated time.
        time.sleep(3.0)
        att = attitudes(m, 1.0)
        after = max(tilt(a) for a in att)
        mean = sum(tilt(a) for a in att) / len(att)
        print(f"tilt at rest after: max {after:.3f} deg, mean {mean:.3f} deg over {len(att)} ATTITUDE")
        # README: 0.085° (the issue: 0.2°); asserted with a 0.065° margin.
        assert after < 0.15, after
        assert abs(param_value(m, "SENS_BOARD_X_OFF").param_value - r["values"]["SENS_BOARD_X_OFF"]) < 1e-6
    finally:
        m.close()


def test_pre_arm_names_the_uncalibrated_sensors(sitl):
    sitl(speedup="10", extra=["--uncalibrated"])
    m = connect(PYMAVLINK)
    try:
        names = [f"Preflight Fail: {s} not calibrated" for s in ("Gyro", "Accelerometer", "Magnetometer")]
        deadline = time.time() + 30
        while True:
            result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
            assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED, (result, texts)
            # One STATUSTEXT in 50-character chunks of one id (other texts may come between,
            # and a loaded link may drop one: ask again).
            text = "".join(t for t in texts if not t.startswith("loop "))
            if all(n in text for n in names) or time.time() > deadline:
                break
            time.sleep(0.5)
        print(text)
        for n in names:
            assert n in text, texts
    finally:
        m.close()
