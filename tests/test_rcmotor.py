"""Bring-up on the bench, checked from pymavlink and from the simulator's truth (the
rotor and ESC lines sim-bridge logs, rotor_log.rs): the motor test spins exactly the
named motor in the vehicle file's direction, is refused armed or with the switch at ARM,
and stops by itself; the RC range calibration records the swept ranges (and writes them
to the parameter file); pre-arm names an implausible channel; RC_CHANNELS shows mapped
values; the ESC calibration's maximum-then-minimum sequence reaches the simulated ESCs
in order with PX4's [cal] messages."""

import gc
import json
import re
import time
import tomllib
from pathlib import Path

from mav import command, connect, drain, mavlink, param_value, recv, set_param, wait_armable

ROOT = Path(__file__).resolve().parent.parent
SPIN = tomllib.loads((ROOT / "params" / "vehicle.toml").read_text())["motor"]["spin"]


def ack(m, cmd, *params, timeout=5.0):
    """COMMAND_LONG (unused params 0); the first COMMAND_ACK: (result, result_param2, texts)."""
    p = list(params) + [0.0] * (7 - len(params))
    drain(m)
    m.mav.command_long_send(1, 1, cmd, 0, *p)
    texts = []
    deadline = time.time() + timeout
    while time.time() < deadline:
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.command == cmd:
            return msg.result, msg.result_param2, texts
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def rotor_lines(s, start=0):
    """(sim time s, text) of each `rotors spinning:` line after the first `start`."""
    found = re.findall(r"t=([0-9.]+) s: rotors spinning: (.*)", s.log_text())
    return [(float(t), what) for t, what in found][start:]


def wait_rotor_line(s, start, timeout=30.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        lines = rotor_lines(s, start)
        if lines:
            return lines[0]
        time.sleep(0.05)
    raise AssertionError(f"no new rotor line; log:\n{s.log_text()[-3000:]}")


def test_motor_test_spins_exactly_the_named_motor_in_its_direction_then_stops(sitl):
    s = sitl(speedup="5")
    m = connect()
    wait_armable(m)
    # The switch at ARM refuses it, naming why in result_param2 (RcSwitchAtArm = 12).
    result, why, texts = ack(m, mavlink.MAV_CMD_DO_MOTOR_TEST, 1, 0, 20, 1.0)
    assert (result, why) == (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 12), texts
    assert any("RC switch at ARM" in t for t in texts), texts
    s.fault("rc kill")
    s.fault_time("RcKill")
    time.sleep(0.5)
    for motor in (1, 2, 3, 4):
        start = len(rotor_lines(s))
        result, why, texts = ack(m, mavlink.MAV_CMD_DO_MOTOR_TEST, motor, mavlink.MOTOR_TEST_THROTTLE_PERCENT, 20, 1.0)
        assert result == mavlink.MAV_RESULT_ACCEPTED, (motor, result, why, texts)
        t_on, on = wait_rotor_line(s, start)
        t_off, off = wait_rotor_line(s, start + 1)
        direction = "cw" if SPIN[motor - 1] > 0 else "ccw"
        # Exactly one rotor, the named one, in the vehicle file's direction.
        assert re.fullmatch(rf"{motor} {direction} \d+ rad/s", on), on
        assert off == "none", off
        # 1 s asked; spin-up and spin-down lags (30 ms) on either side.
        assert 0.9 < t_off - t_on < 1.15, (t_on, t_off)
        print(f"motor {motor}: {on}, for {t_off - t_on:.3f} s")


def armed_on_the_ground(sitl):
    """A 5x SITL armed on the ground once its pre-arm checks pass."""
    s = sitl(speedup="5")
    m = connect()
    wait_armable(m)
    result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    return s, m


def test_motor_test_refused_armed_and_capped_by_com_mot_test_t(sitl):
    s, m = armed_on_the_ground(sitl)
    result, why, texts = ack(m, mavlink.MAV_CMD_DO_MOTOR_TEST, 2, 0, 20, 1.0)
    assert (result, why) == (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 11), texts
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
    s.fault("rc kill")
    s.fault_time("RcKill")
    # A throttle type other than percent is refused by name.
    result, why, texts = ack(m, mavlink.MAV_CMD_DO_MOTOR_TEST, 2, mavlink.MOTOR_TEST_THROTTLE_PWM, 1200, 1.0)
    assert (result, why) == (mavlink.MAV_RESULT_DENIED, 2)
    assert "MOTOR_TEST_THROTTLE_PWM" in "".join(texts), texts
    # 30 s asked, COM_MOT_TEST_T = 2 s given.
    set_param(m, "COM_MOT_TEST_T", 2.0)
    time.sleep(0.5)
    start = len(rotor_lines(s))
    result, why, texts = ack(m, mavlink.MAV_CMD_DO_MOTOR_TEST, 3, 0, 15, 30.0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    t_on, on = wait_rotor_line(s, start)
    t_off, off = wait_rotor_line(s, start + 1)
    assert on.startswith("3 ") and off == "none", (on, off)
    assert 1.9 < t_off - t_on < 2.15, (t_on, t_off)


def sticks(s, m, r, p, t, y, hold_s=0.4):
    """Holds the sticks there, reading the vehicle meanwhile as a ground station does: what
    it says (and the calibration's final ACK) while we hold is returned, not left to queue."""
    s.fault(f"rc sticks {r} {p} {t} {y}")
    said = []
    deadline = time.time() + hold_s
    while time.time() < deadline:
        msg = m.recv_match(type=["STATUSTEXT", "COMMAND_ACK"], blocking=True, timeout=0.05)
        if msg is not None:
            said.append(msg)
    return said


def test_rc_calibration_records_the_swept_ranges_and_saves_them(sitl):
    s = sitl(speedup="5")
    m = connect()
    wait_armable(m)
    result, why, texts = ack(m, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 1)
    assert result == mavlink.MAV_RESULT_IN_PROGRESS, (result, texts)
    assert "[cal] calibration started: 2 rc" in texts, texts
    # The pilot's sweep: each stick to 0.8 of its travel either way (1100..1900 us), the
    # throttle from low to 0.9 (1000..1950 us), then all centred, throttle low.
    said = []
    for r, p, t, y in [(-0.8, 0, -1, 0), (0.8, 0, -1, 0), (0, -0.8, -1, 0), (0, 0.8, -1, 0),
                       (0, 0, -1, -0.8), (0, 0, -1, 0.8), (0, 0, 0.9, 0), (0, 0, -1, 0)]:
        said += sticks(s, m, r, p, t, y)
    texts, final = [], None
    deadline = time.time() + 20
    while final is None and time.time() < deadline:
        msg = said.pop(0) if said else recv(m, ["STATUSTEXT", "COMMAND_ACK"], 20)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.command == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            final = msg.result
    assert final == mavlink.MAV_RESULT_ACCEPTED, texts
    assert "[cal] calibration done: rc" in texts, texts
    assert any(t.startswith("[cal] progress <") for t in texts), texts
    got = {n: param_value(m, n).param_value for n in
           ["RC1_MIN", "RC1_TRIM", "RC1_MAX", "RC2_MIN", "RC2_MAX", "RC3_MIN", "RC3_MAX",
            "RC4_MIN", "RC4_TRIM", "RC4_MAX"]}
    assert got == {"RC1_MIN": 1100, "RC1_TRIM": 1500, "RC1_MAX": 1900, "RC2_MIN": 1100,
                   "RC2_MAX": 1900, "RC3_MIN": 1100, "RC3_MAX": 1900, "RC4_MIN": 1000,
                   "RC4_TRIM": 1000, "RC4_MAX": 1950}, got
    # Written to the parameter file.
    deadline = time.time() + 5
    while "RC1_MIN = 1100.0" not in s.params.read_text() and time.time() < deadline:
        time.sleep(0.1)
    text = s.params.read_text()
    assert "RC1_MIN = 1100.0" in text and "RC4_MAX = 1950.0" in text, text
    # The calibrated range maps onto the nominal one: 0.8 of the stick is now full roll.
    s.fault("rc sticks 0.8 0 -1 0")
    rc = recv(m, "RC_CHANNELS", 10, cond=lambda c: c.chan1_raw > 1600)
    assert rc.chan1_raw == 2000, rc


def test_rc_calibration_refused_armed_and_cancelled(sitl):
    s, m = armed_on_the_ground(sitl)
    result, why, texts = ack(m, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 1)
    assert (result, why) == (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 11), texts
    command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0)
    result, why, texts = ack(m, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 1)
    assert result == mavlink.MAV_RESULT_IN_PROGRESS
    m.mav.command_long_send(1, 1, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, 0)
    results, texts = [], []
    deadline = time.time() + 5
    while len(results) < 2 and time.time() < deadline:
        msg = recv(m, ["STATUSTEXT", "COMMAND_ACK"], 5)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        else:
            results.append(msg.result)
    # MAV_RESULT_CANCELLED (6) is newer than pymavlink's v1.0 dialect.
    assert sorted(results) == sorted([6, mavlink.MAV_RESULT_ACCEPTED]), results
    assert "[cal] calibration cancelled" in texts, texts
    assert param_value(m, "RC1_MIN").param_value == 1000


def test_prearm_names_an_implausible_channel_and_rc_channels_are_mapped(sitl):
    s = sitl(speedup="5")
    m = connect()
    wait_armable(m)
    # Yaw reversed: the stick right (1900 us on channel 3) reads as yaw left.
    set_param(m, "RC3_REV", -1)
    s.fault("rc sticks 0 0 -1 0.8")
    rc = recv(m, "RC_CHANNELS", 10, cond=lambda c: c.chan3_raw < 1400)
    assert rc.chan3_raw == 1100, rc
    s.fault("rc sticks 0 0 -1 0")
    set_param(m, "RC2_MIN", 1400)
    set_param(m, "RC2_MAX", 1600)
    result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED, texts
    assert "RC2 calibration implausible: range under 300 us" in "".join(texts), texts


def test_esc_calibration_sends_maximum_then_minimum_to_the_escs(sitl):
    s = sitl(speedup="5")
    m = connect()
    wait_armable(m)
    s.fault("rc kill")
    s.fault("battery disconnect")
    s.fault_time("BatteryConnected(false)")
    # A second of wall time (5 s simulated) for the 0 V readings to arrive.
    time.sleep(1.0)
    result, why, texts = ack(m, mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 1)
    assert result == mavlink.MAV_RESULT_IN_PROGRESS, (result, why, texts)
    assert texts[:2] == ["[cal] calibration started: 2 esc", "[cal] Connect battery now"], texts
    time.sleep(0.5)
    s.fault("battery connect")
    texts, final = [], None
    deadline = time.time() + 30
    while final is None and time.time() < deadline:
        msg = recv(m, ["STATUSTEXT", "COMMAND_ACK"], 30)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.command == mavlink.MAV_CMD_PREFLIGHT_CALIBRATION:
            final = msg.result
    assert final == mavlink.MAV_RESULT_ACCEPTED, texts
    cal = [t for t in texts if t.startswith("[cal]")]
    assert cal[0] == "[cal] Battery connected" and cal[-1] == "[cal] calibration done: esc", cal
    escs = re.findall(r"s: (ESCs: .*)", s.log_text())
    assert escs == [
        "ESCs: unpowered",
        "ESCs: powered up at 2000 us: calibration mode, maximum stored (beep)",
        "ESCs: minimum 1000 us stored: range 1000-2000 us (beep beep)",
    ], escs
    # The ESCs calibrating never spun a rotor.
    assert rotor_lines(s) == [], rotor_lines(s)


GCS = str(Path(__import__("sitl").BIN) / "gcs")


def gcs(*args, timeout=120):
    import subprocess
    return subprocess.run([GCS, *args], capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def test_gcs_motor_test_json_confirmation_and_refusal_codes(sitl):
    s = sitl(speedup="5")
    # pymavlink on the API port: the gcs binds 14550 itself. pymavlink keeps its last
    # connection in mavutil.mavfile_global; now that it is this one, the collector can
    # free an earlier test's socket on 14550.
    m = connect("udpin:0.0.0.0:14540")
    gc.collect()
    wait_armable(m)
    # No terminal to ask on and no --yes: refused before anything is sent.
    out = gcs("motor-test", "2", "20")
    assert out.returncode == 1 and "--yes" in out.stderr, out
    out = gcs("motor-test", "5", "20", "--yes")
    assert out.returncode == 64 and "motor 5 is not 1..4" in out.stderr, out
    # The switch at ARM: refused, with its code.
    out = gcs("motor-test", "2", "20", "--yes", "--json")
    j = json.loads(out.stdout.strip().splitlines()[-1])
    assert out.returncode == 1 and j["ok"] is False and j["refusal_code"] == 12, (out, j)
    s.fault("rc kill")
    s.fault_time("RcKill")
    time.sleep(0.5)
    start = len(rotor_lines(s))
    out = gcs("motor-test", "2", "20", "--seconds", "1", "--yes", "--json")
    j = json.loads(out.stdout.strip().splitlines()[-1])
    assert out.returncode == 0, out
    assert j == {"ok": True, "command": "motor-test", "motor": 2, "percent": 20, "seconds": 1,
                 "result": "ACCEPTED", "reason": None, "refusal_code": None}, j
    t_on, on = wait_rotor_line(s, start)
    t_off, off = wait_rotor_line(s, start + 1)
    assert on.startswith("2 ccw ") and off == "none" and 0.9 < t_off - t_on < 1.15, (on, off, t_on, t_off)


def test_gcs_calibrate_esc_json(sitl):
    s = sitl(speedup="5")
    # pymavlink on the API port: the gcs binds 14550 itself. pymavlink keeps its last
    # connection in mavutil.mavfile_global; now that it is this one, the collector can
    # free an earlier test's socket on 14550.
    m = connect("udpin:0.0.0.0:14540")
    gc.collect()
    wait_armable(m)
    s.fault("rc kill")
    s.fault("battery disconnect")
    s.fault_time("BatteryConnected(false)")
    time.sleep(1.0)
    import subprocess
    p = subprocess.Popen([GCS, "calibrate", "esc", "--yes", "--json"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    time.sleep(3.0)
    s.fault("battery connect")
    stdout, stderr = p.communicate(timeout=60)
    j = json.loads(stdout.strip().splitlines()[-1])
    assert p.returncode == 0 and j["ok"] is True and j["calibration"] == "esc", (stdout, stderr)
    assert j["messages"][0] == "[cal] calibration started: 2 esc", j
    assert j["messages"][-1] == "[cal] calibration done: esc", j
