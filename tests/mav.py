"""pymavlink helpers shared by the tests: connect, wait for messages, run commands."""

import socket
import time

from pymavlink import mavutil

mavlink = mavutil.mavlink
# Linux's value; Python's socket module does not name it.
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


RCVBUF = 16 << 20


def big_receive_buffer(m):
    """A test that sleeps without reading lets the telemetry queue up: at --speedup 5 it
    fills Linux's default 208 kB receive buffer in under a second, and the kernel then drops
    what comes next, such as the COMMAND_ACK the test is about to wait for. 16 MB holds
    about 15 s of it (SO_RCVBUFFORCE when root, else up to net.core.rmem_max)."""
    sock = getattr(m, "port", None)
    if not isinstance(sock, socket.socket):
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RCVBUF)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)


def drain(m):
    """Drops what queued before now, so that what follows a command answers it."""
    while m.recv_match(blocking=False) is not None:
        pass


def connect(address="udpin:0.0.0.0:14550", timeout=20.0, sysid=1):
    """A pymavlink client whose commands go to vehicle `sysid` (instance sysid - 1)."""
    m = mavutil.mavlink_connection(address, source_system=255, source_component=190)
    big_receive_buffer(m)
    hb = m.wait_heartbeat(timeout=timeout)
    assert hb is not None, f"no heartbeat on {address}"
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (sysid, 1)
    m.target_system, m.target_component = sysid, 1
    return m


def gcs_heartbeat(m):
    m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def recv(m, types, timeout=10.0, cond=lambda msg: True, heartbeat=True):
    """The next message of `types` satisfying `cond`, sending our heartbeat meanwhile."""
    deadline = time.time() + timeout
    last_hb = 0.0
    while time.time() < deadline:
        if heartbeat and time.time() - last_hb > 0.5:
            gcs_heartbeat(m)
            last_hb = time.time()
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {types} within {timeout} s")


def armed(m, timeout=10.0):
    hb = recv(m, "HEARTBEAT", timeout, cond=lambda h: h.get_srcComponent() == 1)
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def command(m, cmd, *params, timeout=3.0, seen=None):
    """COMMAND_LONG with NaN in unused params (as MAVSDK sends); returns (result, texts).
    Other messages that arrive meanwhile are appended to `seen` when given."""
    p = list(params) + [float("nan")] * (7 - len(params))
    texts = []
    drain(m)
    for attempt in range(3):
        m.mav.command_long_send(m.target_system, m.target_component, cmd, attempt, *p)
        deadline = time.time() + timeout
        while time.time() < deadline:
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() not in ("COMMAND_ACK", "STATUSTEXT"):
                if seen is not None:
                    seen.append(msg)
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg.command == cmd:
                return msg.result, texts
    raise AssertionError(f"no COMMAND_ACK for {cmd}")


def wait_armable(m, timeout=30.0):
    """Until SYS_STATUS says the pre-arm checks pass (the estimator has converged)."""
    bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    recv(m, "SYS_STATUS", timeout, cond=lambda s: s.onboard_control_sensors_health & bit)


def arm(m):
    wait_armable(m)
    result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, (result, texts)


def take_off_to(m, alt):
    """Arms and takes off to `alt` m (MIS_TAKEOFF_ALT); the first LOCAL_POSITION_NED within
    0.1 m of it."""
    set_param(m, "MIS_TAKEOFF_ALT", alt)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    return recv(m, "LOCAL_POSITION_NED", 60, cond=lambda p: -p.z > alt - 0.1)


def upload_mission(m, items):
    """Mission upload protocol: items are (command, frame, p1, p2, p3, p4, x, y, z)."""
    m.mav.mission_count_send(m.target_system, m.target_component, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        cmd, frame, p1, p2, p3, p4, x, y, z = items[msg.seq]
        m.mav.mission_item_int_send(m.target_system, m.target_component, msg.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, mavlink.MAV_MISSION_TYPE_MISSION)


SEED_MISSION = [
    (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 0, 0, -0.4),
    (mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_FRAME_MISSION, 2.0, 0, 0, 0, 0, 0, 0),
    (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, 0, 0, 0, float("nan"), 0, 0, 0),
]


def param_value(m, name, timeout=5.0):
    for _ in range(3):
        m.mav.param_request_read_send(m.target_system, m.target_component, name.encode(), -1)
        try:
            return recv(m, "PARAM_VALUE", timeout / 3, cond=lambda p: p.param_id == name)
        except AssertionError:
            continue
    raise AssertionError(f"no PARAM_VALUE for {name}")


def set_param(m, name, value, timeout=5.0):
    """PARAM_SET; returns (the PARAM_VALUE answer, STATUSTEXTs that came with it)."""
    m.mav.param_set_send(m.target_system, m.target_component, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    texts = []
    while True:
        msg = recv(m, ["PARAM_VALUE", "STATUSTEXT"], timeout)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.param_id == name:
            return msg, texts
