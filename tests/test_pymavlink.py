"""The SITL flown with pymavlink: missions, commands, parameters, failsafes, garbage."""

import math
import os
import random
import re
import socket
import subprocess
import time

import pytest

from mav import (SEED_MISSION, arm, armed, command, connect, mavlink, param_value, recv, set_param,
                 upload_mission, wait_armable)
from sitl import BIN, ROOT


def test_seed_mission_holds_within_2_cm(sitl):
    sitl(speedup="5")
    m = connect()
    assert upload_mission(m, SEED_MISSION) == mavlink.MAV_MISSION_ACCEPTED
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    current, hold_alts, reached = 0, [], set()
    deadline = time.time() + 60
    while time.time() < deadline:
        msg = recv(m, ["MISSION_CURRENT", "LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "HEARTBEAT"], 10)
        t = msg.get_type()
        if t == "MISSION_CURRENT":
            current = msg.seq
        elif t == "MISSION_ITEM_REACHED":
            reached.add(msg.seq)
        elif t == "LOCAL_POSITION_NED" and current == 1 and 0 in reached and 1 not in reached:
            hold_alts.append(-msg.z)
        elif t == "HEARTBEAT" and msg.get_srcComponent() == 1 and 2 in reached:
            if not msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                break
    else:
        raise AssertionError("mission did not finish")
    assert reached == {0, 1, 2}
    assert len(hold_alts) >= 10, hold_alts
    err = max(abs(a - 0.4) for a in hold_alts)
    print(f"hold: {len(hold_alts)} samples, max |alt - 0.4| = {err:.4f} m")
    assert err <= 0.02


@pytest.mark.serial
def test_headless_mission_summary():
    out = subprocess.run(
        [str(BIN / "sim-bridge"), "--mission", str(ROOT / "missions" / "seed-hover.toml"), "--speedup", "max",
         "--params", "/tmp/sitl-headless-params.toml", "--port", "4561",
         "--autopilot-arg=--gcs-bind=udpin:0.0.0.0:18570"],
        capture_output=True, text=True, timeout=120)
    print(out.stdout, out.stderr[-2000:])
    assert out.returncode == 0
    m = re.search(r"mission complete: sim ([0-9.]+) s, wall ([0-9.]+) s, ([0-9.]+)x real time, "
                  r"hold max error ([0-9.]+) m, touchdown ([0-9.]+) m/s", out.stdout)
    assert m, out.stdout
    speed, hold, touchdown = float(m.group(3)), float(m.group(4)), float(m.group(5))
    # The hold error is a draw from the sensor noise at take-off: 0.0114-0.0184 m over 20
    # draws in process (sim-bridge/tests/closed_loop.rs), so 0.025 m with margin.
    assert hold <= 0.025 and touchdown < 0.3
    assert speed > 5


def test_bad_mission_file_refused_before_flying(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[items]]\nkind = "takeoff"\nalt_m = 0.4\n\n[[items]]\nkind = "hover"\n')
    out = subprocess.run([str(BIN / "sim-bridge"), "--mission", str(bad), "--speedup", "max"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode != 0
    assert "bad.toml:6" in out.stderr and "hover" in out.stderr, out.stderr
    bad.write_text('[[events]]\nat_s = 1\ndo = "rc melt"\n')
    out = subprocess.run([str(BIN / "sim-bridge"), "--scenario", str(bad)], capture_output=True, text=True, timeout=30)
    assert out.returncode != 0 and "bad.toml:1" in out.stderr and "rc melt" in out.stderr, out.stderr


def download_count(m):
    m.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    return recv(m, "MISSION_COUNT", 5).count


def test_refused_missions_keep_the_old_one(sitl):
    sitl(speedup="2")
    m = connect()
    assert upload_mission(m, SEED_MISSION) == mavlink.MAV_MISSION_ACCEPTED
    servo = [(mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_FRAME_MISSION, 1, 1500, 0, 0, 0, 0, 0)]
    assert upload_mission(m, SEED_MISSION[:1] + servo) == mavlink.MAV_MISSION_UNSUPPORTED
    body = [(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 0, 0, 10000, 0, -1)]
    assert upload_mission(m, body) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    m.mav.mission_count_send(1, 1, 5000, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_ACK", 5).type == mavlink.MAV_MISSION_NO_SPACE
    assert download_count(m) == 3
    # Items come back as uploaded.
    m.mav.mission_request_int_send(1, 1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    item = recv(m, "MISSION_ITEM_INT", 5)
    assert item.command == mavlink.MAV_CMD_NAV_LOITER_TIME and item.param1 == 2.0
    # Geofence and rally: empty lists, not silence (QGC asks for both).
    m.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    assert recv(m, "MISSION_COUNT", 5, cond=lambda c: c.mission_type == mavlink.MAV_MISSION_TYPE_FENCE).count == 0
    m.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    assert recv(m, "MISSION_ACK", 5).type == mavlink.MAV_MISSION_ACCEPTED
    assert download_count(m) == 0


def test_out_of_order_item_is_requested_again(sitl):
    sitl(speedup="2")
    m = connect()
    m.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION)
    req = recv(m, "MISSION_REQUEST_INT", 5)
    assert req.seq == 0
    cmd, frame, p1, p2, p3, p4, x, y, z = SEED_MISSION[1]
    m.mav.mission_item_int_send(1, 1, 1, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mavlink.MAV_MISSION_TYPE_MISSION)
    again = recv(m, "MISSION_REQUEST_INT", 5)
    assert again.seq == 0


def test_commands_identity_and_refusals(sitl):
    sitl(speedup="2")
    m = connect()
    hb = recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    seen = []
    result, _ = command(m, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, seen=seen)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    v = next(x for x in seen if x.get_type() == "AUTOPILOT_VERSION")
    caps = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | \
        mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert v.capabilities & caps == caps
    assert not v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("disarmed" in t for t in texts), texts
    result, _ = command(m, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1)
    assert result == mavlink.MAV_RESULT_UNSUPPORTED
    result, _ = command(m, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 200000)
    assert result == mavlink.MAV_RESULT_ACCEPTED


def test_timesync_is_answered_on_the_vehicle_clock(sitl):
    """A client's TIMESYNC request comes back with its own stamp and the vehicle's clock in
    ns, between the time_boot_ms of the ATTITUDE messages around it."""
    sitl(speedup="2")
    m = connect()
    recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    before = recv(m, "ATTITUDE", 5).time_boot_ms
    stamp = time.time_ns()
    m.mav.timesync_send(0, stamp)
    reply = recv(m, "TIMESYNC", 5, cond=lambda t: t.ts1 == stamp)
    after = recv(m, "ATTITUDE", 5).time_boot_ms
    assert reply.tc1 > 0
    # ATTITUDE is stamped in whole ms of the same clock: allow that rounding.
    assert before - 1 <= reply.tc1 / 1e6 <= after + 1, (before, reply.tc1, after)
    # A reply from someone else (tc1 set) is not answered.
    m.mav.timesync_send(5, stamp + 1)
    with pytest.raises(AssertionError):
        recv(m, "TIMESYNC", 1.5, cond=lambda t: t.ts1 == stamp + 1)


def test_parameters_refused_kept_and_saved(sitl):
    s = sitl(speedup="2")
    m = connect()
    m.mav.param_request_list_send(1, 1)
    seen, count = set(), None
    deadline = time.time() + 15
    while time.time() < deadline and (count is None or len(seen) < count):
        p = recv(m, "PARAM_VALUE", 5)
        count = p.param_count
        seen.add(p.param_index)
    assert count and seen == set(range(count))
    for bad in (-5.0, float("nan"), float("inf")):
        echo, texts = set_param(m, "ATT_LQR_R", bad)
        assert echo.param_value == 0.10000000149011612, echo
        assert any("refused" in t and "ATT_LQR_R" in t for t in texts), texts
    # In range, but it leaves yaw out of the cost: the Riccati equation has no stabilizing
    # solution, so the vehicle refuses it and keeps its gains.
    echo, texts = set_param(m, "ATT_LQR_Q_YAW", 0.0)
    assert echo.param_value == 0.25 and any("imaginary axis" in t or "refused" in t for t in texts), (echo, texts)
    # A documented bound, as a REAL32 carries it (0.1 arrives as 0.10000000149), is taken;
    # the next float past it is not.
    echo, texts = set_param(m, "EKF2_ACC_B_NOISE", 0.1)
    assert echo.param_value == 0.10000000149011612 and not texts, (echo, texts)
    echo, texts = set_param(m, "EKF2_ACC_B_NOISE", 0.10000001)
    assert echo.param_value == 0.10000000149011612, echo
    assert any("refused" in t and "EKF2_ACC_B_NOISE" in t for t in texts), texts
    echo, texts = set_param(m, "ATT_LQR_R", 0.2)
    assert abs(echo.param_value - 0.2) < 1e-6 and not texts
    deadline = time.time() + 5
    while time.time() < deadline and "ATT_LQR_R = 0.2" not in (s.params.read_text() if s.params.exists() else ""):
        time.sleep(0.1)
    assert "ATT_LQR_R = 0.2" in s.params.read_text()
    assert param_value(m, "ATT_LQR_R").param_value == echo.param_value


def test_corrupt_parameter_file_is_kept_aside(sitl):
    s = sitl(speedup="2", params_text="ATT_LQR_R = [oops\n")
    m = connect()
    assert abs(param_value(m, "ATT_LQR_R").param_value - 0.1) < 1e-6
    assert (s.dir / "params.toml.corrupt").exists()
    assert "corrupt" in s.log_text()


def take_off(m, alt=1.0):
    m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", alt, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, "PARAM_VALUE", 5, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > alt - 0.05)


def motors_cut_after(s, m, fault, limit_s, reason):
    fault_t = s.fault_time(fault)
    text = recv(m, "STATUSTEXT", 10, cond=lambda t: "Motors cut" in t.text)
    assert reason in text.text, text.text
    off = recv(m, "SERVO_OUTPUT_RAW", 5, cond=lambda o: max(o.servo1_raw, o.servo2_raw, o.servo3_raw, o.servo4_raw) <= 1000)
    assert not armed(m)
    delay = off.time_usec * 1e-6 - fault_t
    print(f"{fault}: motors off {delay:.3f} s after the fault")
    assert 0 <= delay <= limit_s + 0.1 + 0.11, delay  # + one SERVO_OUTPUT_RAW period


def fault_in_flight(sitl, fault):
    """A 2x SITL flying after a take-off, then `fault` typed on its console."""
    s = sitl(speedup="2")
    m = connect()
    take_off(m)
    s.fault(fault)
    return s, m


@pytest.mark.parametrize("fault, name, limit_s, reason", [
    ("rc lost", "RcLost", 0.5, "RC receiver lost"),
    ("imu lost", "ImuLost", 0.05, "IMU stopped answering"),
    ("lidar lost", "LidarLost", 0.1, "LIDAR stopped answering"),
])
def test_failsafe_sensor_lost_kills(sitl, fault, name, limit_s, reason):
    s, m = fault_in_flight(sitl, fault)
    motors_cut_after(s, m, name, limit_s, reason)


def test_failsafe_rc_switch_kills(sitl):
    s, m = fault_in_flight(sitl, "rc kill")
    motors_cut_after(s, m, "RcKill", 0.0, "RC switch at KILL")
    result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert result != mavlink.MAV_RESULT_ACCEPTED and any("KILL" in t for t in texts), texts


def test_failsafe_gcs_lost_lands_instead_of_cutting(sitl):
    sitl(speedup="1")
    m = connect()
    m.mav.param_set_send(1, 1, b"GCS_LOSS_T", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, "PARAM_VALUE", 5, cond=lambda p: p.param_id == "GCS_LOSS_T")
    take_off(m)
    # Go quiet: no more ground-station heartbeats.
    text = recv(m, "STATUSTEXT", 15, cond=lambda t: "ground station lost" in t.text, heartbeat=False)
    assert "landing" in text.text
    recv(m, "HEARTBEAT", 30, heartbeat=False,
         cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    m.mav.request_data_stream_send(1, 1, 0, 0, 0)
    # It landed: the last position is on the ground, and nothing was cut.
    pos = recv(m, "LOCAL_POSITION_NED", 5, heartbeat=False)
    assert -pos.z < 0.1


def test_garbage_flood_does_not_stop_the_vehicle(sitl):
    sitl(speedup="2")
    m = connect()
    assert param_value(m, "MIS_TAKEOFF_ALT")
    rng = random.Random(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    m.mav.srcSystem = 255
    good = m.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m.mav)
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
        elif kind == 1:
            data = good[: rng.randint(1, len(good) - 1)]
        else:
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 0xFF
            data = bytes(b)
        sock.sendto(data, ("127.0.0.1", 18570))
    assert param_value(m, "MIS_TAKEOFF_ALT").param_value == 0.4000000059604645
    hb = recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
