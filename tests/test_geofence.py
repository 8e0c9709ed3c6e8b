"""The geofence end to end (issue 29): a 5 m circular inclusion fence uploaded with
pymavlink (MISSION_ITEM_INT, mission_type FENCE) downloads identical, also after a
restart; a DO_REPOSITION 10 m beyond it stops at the fence in Hold with the fence named;
a Position-mode pilot pushing toward it (MANUAL_CONTROL) stops inside; a `.plan` with a
fence and rally points survives `gcs mission upload` and `download`. Distances are from
LOCAL_POSITION_NED, times from its simulated timestamps."""

import json
import math
import subprocess
import threading
import time

import pytest

from mav import arm, command, connect, mavlink, recv, set_param, wait_armable
from sitl import BIN, ROOT

GCS = str(BIN / "gcs")
RADIUS_M = 5.0
# 1e-7 degrees of latitude, m (the vehicle's flat-earth projection).
LAT_UNIT_M = 6_371_000.0 * math.radians(1e-7)
POSCTL, AUTO, AUTO_LOITER = 3, 4, 3
FENCE, RALLY = mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY


def mode_of(hb):
    return (hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24


def home(m):
    return recv(m, "HOME_POSITION", 30)


def circle_item(h):
    """The 5 m inclusion circle around home, as QGroundControl sends one (MAV_FRAME_GLOBAL)."""
    return dict(frame=mavlink.MAV_FRAME_GLOBAL, command=mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                param1=RADIUS_M, param2=0.0, param3=0.0, param4=0.0, x=h.latitude, y=h.longitude, z=0.0)


def upload(m, items, mission_type):
    m.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            assert msg.mission_type == mission_type, msg
            return msg.type
        it = items[msg.seq]
        m.mav.mission_item_int_send(1, 1, msg.seq, it["frame"], it["command"], 0, 1, it["param1"], it["param2"],
                                    it["param3"], it["param4"], it["x"], it["y"], it["z"], mission_type)


def download(m, mission_type):
    m.mav.mission_request_list_send(1, 1, mission_type)
    count = recv(m, "MISSION_COUNT", 5, cond=lambda c: c.mission_type == mission_type).count
    items = []
    for seq in range(count):
        m.mav.mission_request_int_send(1, 1, seq, mission_type)
        items.append(recv(m, "MISSION_ITEM_INT", 5, cond=lambda i: i.seq == seq and i.mission_type == mission_type))
    m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
    return items


def assert_same(sent, got):
    assert len(sent) == len(got), (sent, got)
    for s, g in zip(sent, got):
        for k in ("frame", "command", "x", "y", "param1", "param2", "param3", "param4", "z"):
            assert s[k] == getattr(g, k), (k, s, g)


class Texts:
    """STATUSTEXTs joined from their 50-character chunks (MAVLink 2's id and chunk_seq)."""

    def __init__(self):
        self.parts, self.done = {}, []

    def add(self, msg):
        if msg.id == 0:
            self.done.append(msg.text)
            return
        self.parts.setdefault(msg.id, []).append(msg.text)
        if len(msg.text) < 50:
            self.done.append("".join(self.parts.pop(msg.id)))

    def starting(self, prefix):
        return [t for t in self.done if t.startswith(prefix)]


def distance_m(p, h):
    return math.hypot(p.x - h.x, p.y - h.y)


def test_a_fence_downloads_identical_after_a_restart_and_a_reposition_beyond_it_holds_at_it(sitl):
    s = sitl(speedup="5")
    m = connect()
    h = home(m)
    sent = [circle_item(h)]
    assert upload(m, sent, FENCE) == mavlink.MAV_MISSION_ACCEPTED
    assert_same(sent, download(m, FENCE))
    # Kept across a restart, beside the parameter file.
    s.stop()
    m.close()
    s = sitl(speedup="5", dir=s.dir)
    m = connect()
    h = home(m)
    assert_same(sent, download(m, FENCE))
    assert download(m, RALLY) == []

    set_param(m, "MIS_TAKEOFF_ALT", 1.0)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "HEARTBEAT", 60, cond=lambda b: b.get_srcComponent() == 1 and mode_of(b) == (AUTO, AUTO_LOITER))
    # 10 m beyond the fence, due north.
    north = round((RADIUS_M + 10.0) / LAT_UNIT_M)
    m.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                           -1, 0, 0, float("nan"), h.latitude + north, h.longitude, 1.0)
    ack = recv(m, "COMMAND_ACK", 5, cond=lambda a: a.command == mavlink.MAV_CMD_DO_REPOSITION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
    farthest, texts, text, still_since, t0 = 0.0, Texts(), None, None, None
    while True:
        msg = recv(m, ["LOCAL_POSITION_NED", "STATUSTEXT"], 10)
        if msg.get_type() == "STATUSTEXT":
            texts.add(msg)
            text = (texts.starting("Geofence") or [None])[0]
            continue
        t = msg.time_boot_ms * 1e-3
        t0 = t0 or t
        farthest = max(farthest, distance_m(msg, h))
        # Until it has stopped (under 0.1 m/s for 2 s) after the fence acted.
        moving = math.hypot(msg.vx, msg.vy) > 0.1
        still_since = None if moving or text is None else (still_since or t)
        if still_since is not None and t - still_since >= 2.0:
            break
        assert t - t0 < 30, f"never stopped; {farthest:.2f} m out, text {text}"
    hb = recv(m, "HEARTBEAT", 5, cond=lambda b: b.get_srcComponent() == 1)
    print(f"reposition 10 m beyond a 5 m fence: farthest {farthest:.2f} m from home "
          f"({farthest - RADIUS_M:+.2f} m past it), stopped at {distance_m(msg, h):.2f} m; {text!r}")
    assert text == "Geofence: predicted breach of inclusion circle 1, holding", text
    assert mode_of(hb) == (AUTO, AUTO_LOITER), mode_of(hb)
    assert farthest <= RADIUS_M + 0.5, farthest


def test_a_position_mode_pilot_pushing_toward_the_fence_stops_inside_it(sitl):
    s = sitl(speedup="5", params_text="COM_RC_REQ = 0\n")
    s.fault("rc lost")  # no transmitter: MANUAL_CONTROL is the only stick source
    m = connect()
    h = home(m)
    assert upload(m, [circle_item(h)], FENCE) == mavlink.MAV_MISSION_ACCEPTED
    stick = {"x": 0, "z": 0, "send": True}

    def sender():
        while stick["send"]:
            m.mav.manual_control_send(1, stick["x"], 0, stick["z"], 0, 0)
            time.sleep(0.05)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    try:
        wait_armable(m)
        result, texts = command(m, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL, 0)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts
        arm(m)
        stick["z"] = 1000
        recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.8)
        stick["z"] = 500
        # Full forward stick for 15 s of simulated time.
        stick["x"] = 1000
        farthest, texts, t0 = 0.0, Texts(), None
        while True:
            msg = recv(m, ["LOCAL_POSITION_NED", "STATUSTEXT"], 10)
            if msg.get_type() == "STATUSTEXT":
                texts.add(msg)
                continue
            t0 = t0 or msg.time_boot_ms * 1e-3
            farthest = max(farthest, distance_m(msg, h))
            if msg.time_boot_ms * 1e-3 - t0 >= 15.0:
                break
        hb = recv(m, "HEARTBEAT", 5, cond=lambda b: b.get_srcComponent() == 1)
        print(f"Position mode, full stick toward a 5 m fence for 15 s: farthest {farthest:.2f} m, "
              f"held at {distance_m(msg, h):.2f} m")
        assert farthest < RADIUS_M, farthest
        assert distance_m(msg, h) > RADIUS_M - 1.5, "it never flew toward the fence"
        assert mode_of(hb)[0] == POSCTL, mode_of(hb)
        assert not texts.starting("Geofence"), texts.done
    finally:
        stick["send"] = False
        th.join()


def test_a_plan_with_a_fence_and_rally_points_survives_gcs_upload_and_download(sitl, tmp_path):
    sitl(speedup="5")
    # pymavlink on the second port: gcs takes the first.
    m = connect("udpin:0.0.0.0:14540")
    home(m)
    plan = ROOT / "missions" / "fenced-hover.plan"
    up = subprocess.run([GCS, "mission", "upload", str(plan)], capture_output=True, text=True, timeout=60)
    assert up.returncode == 0, up.stderr
    assert "6 geofence items and 2 rally points" in up.stdout, up.stdout
    assert len(download(m, FENCE)) == 6 and len(download(m, RALLY)) == 2
    out = tmp_path / "back.plan"
    down = subprocess.run([GCS, "mission", "download", str(out)], capture_output=True, text=True, timeout=60)
    assert down.returncode == 0, down.stderr
    want, got = json.loads(plan.read_text()), json.loads(out.read_text())
    print(f"gcs: {up.stdout.strip()}; {down.stdout.strip()}")
    assert got["geoFence"] == want["geoFence"], (got["geoFence"], want["geoFence"])
    assert got["rallyPoints"] == want["rallyPoints"]
    assert len(got["mission"]["items"]) == 3
