"""Positions in every MAV_FRAME a user script sends (issue 30): DO_REPOSITION as COMMAND_INT
in the global frames climbs to the altitude the frame means, a terrain frame is refused by
name and the vehicle stays, a mission item in a refused frame is refused by item and frame,
and a PARAM_SET of the wrong type changes nothing (pymavlink, and MAVSDK's WRONG_TYPE).
Checked from what the vehicle reports."""

import asyncio
import math
import struct
import time

import pytest
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

from mav import arm, command, connect, mavlink, recv, set_param, wait_armable
from mavsdk_client import vehicle

# A setpoint this close is reached; below this height the vehicle is going for the ground.
TOLERANCE_M = 0.15
FLOOR_M = 1.5


def joined_texts(msgs):
    return "".join(t.text for t in msgs)


def home_position(m):
    for _ in range(3):
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        try:
            return recv(m, "HOME_POSITION", 2)
        except AssertionError:
            continue
    raise AssertionError("no HOME_POSITION")


class Flight:
    """Height above home from LOCAL_POSITION_NED (checked against the floor on every sample,
    also while a command is answered) and the last GLOBAL_POSITION_INT."""

    def __init__(self, m, home):
        self.m, self.home = m, home
        self.lowest = math.inf
        self.last_global = None

    def above_home(self, p):
        return self.home.z - p.z

    def track(self, msg):
        """A position sample: returns the height above home, or None for GLOBAL_POSITION_INT."""
        if msg.get_type() == "GLOBAL_POSITION_INT":
            self.last_global = msg
            return None
        h = self.above_home(msg)
        self.lowest = min(self.lowest, h)
        assert h > FLOOR_M, f"down to {h:.2f} m above home"
        return h

    def command_int(self, cmd, frame, x, y, z, p1=-1.0, p4=float("nan"), timeout=3.0):
        """One COMMAND_INT; returns (result, the STATUSTEXTs that came with the ACK, joined)."""
        kinds = ["COMMAND_ACK", "STATUSTEXT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"]
        self.m.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, 0, 0, p4, x, y, z)
        texts, result, deadline = [], None, time.time() + timeout
        while time.time() < deadline:
            msg = self.m.recv_match(type=kinds, blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            if t == "STATUSTEXT":
                texts.append(msg)
            elif t == "COMMAND_ACK" and msg.command == cmd:
                result = msg.result
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    break
                # A refusal's text may follow in a second chunk.
                deadline = min(deadline, time.time() + 0.5)
            elif t != "COMMAND_ACK":
                self.track(msg)
        assert result is not None, f"no COMMAND_ACK for {cmd}"
        return result, joined_texts(texts)

    def follow(self, target, seconds_settled=3.0, timeout=40.0):
        """Until the height has stayed within TOLERANCE_M of `target` for `seconds_settled`
        of vehicle time; returns (lowest on the way, highest on the way, settled height)."""
        lo, hi, since, h, deadline = math.inf, -math.inf, None, None, time.time() + timeout
        while time.time() < deadline:
            msg = recv(self.m, ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"], 5)
            h = self.track(msg)
            if h is None:
                continue
            t = msg.time_boot_ms * 1e-3
            lo, hi = min(lo, h), max(hi, h)
            if abs(h - target) > TOLERANCE_M:
                since = None
            elif since is None:
                since = t
            elif t - since >= seconds_settled:
                return lo, hi, h
        raise AssertionError(f"never settled at {target} m (last {h} m)")

    def global_now(self):
        msg = recv(self.m, "GLOBAL_POSITION_INT", 5)
        self.last_global = msg
        return msg


def upload_collecting_texts(m, items):
    """Mission upload; returns (MISSION_ACK type, the STATUSTEXTs meanwhile, joined)."""
    m.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
    texts = []
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"], 5.0)
        t = msg.get_type()
        if t == "STATUSTEXT":
            texts.append(msg)
        elif t == "MISSION_ACK":
            end = time.time() + 0.5
            while time.time() < end:
                s = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
                if s is not None:
                    texts.append(s)
            return msg.type, joined_texts(texts)
        else:
            cmd, frame, p1, p2, p3, p4, x, y, z = items[msg.seq]
            m.mav.mission_item_int_send(1, 1, msg.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z,
                                        mavlink.MAV_MISSION_TYPE_MISSION)


def test_reposition_altitudes_follow_their_frame_and_terrain_is_refused(sitl):
    sitl(speedup="5")
    m = connect()
    wait_armable(m)

    # A mission item in the terrain frame is refused at upload, by item and frame.
    terrain_item = [
        (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 0, 0, -1.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 0, 0, 0, float("nan"),
         473977420, 85455940, 3.0),
    ]
    result, texts = upload_collecting_texts(m, terrain_item)
    assert result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME, (result, texts)
    assert "item 1" in texts and "MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: no terrain source" in texts, texts

    set_param(m, "MIS_TAKEOFF_ALT", 2.0)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    home = home_position(m)
    home_amsl = home.altitude * 1e-3
    f = Flight(m, home)
    recv(m, "LOCAL_POSITION_NED", 60, cond=lambda p: f.above_home(p) > 1.9)
    f.follow(2.0)

    g = f.global_now()
    lat, lon = g.lat, g.lon
    steps = [
        # (frame, x, y, z, expected height above home)
        ("GLOBAL_RELATIVE_ALT_INT", mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 0, 3.0, 3.0),
        ("GLOBAL_INT", mavlink.MAV_FRAME_GLOBAL_INT, lat, lon, home_amsl + 2.5, 2.5),
        ("GLOBAL_RELATIVE_ALT", mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 2.2, 2.2),
        ("GLOBAL", mavlink.MAV_FRAME_GLOBAL, lat, lon, home_amsl + 3.2, 3.2),
    ]
    for name, frame, x, y, z, want in steps:
        result, texts = f.command_int(mavlink.MAV_CMD_DO_REPOSITION, frame, x, y, z)
        assert result == mavlink.MAV_RESULT_ACCEPTED, (name, result, texts)
        lo, hi, h = f.follow(want)
        g = f.global_now()
        amsl_above_home = g.alt * 1e-3 - home_amsl
        print(f"{name} z={z:.3f}: settled {h:.3f} m above home (GLOBAL_POSITION_INT "
              f"{amsl_above_home:.3f} m), {lo:.3f}..{hi:.3f} m on the way")
        assert abs(amsl_above_home - want) <= TOLERANCE_M, (name, amsl_above_home)
        if x:
            # The position given was where it already was: it stays there.
            north = (g.lat - lat) * 1e-7 * math.pi / 180 * 6371000
            assert abs(north) < 0.3, (name, north)

    # The terrain frame: refused by name, and the vehicle holds where it is.
    before = f.global_now().alt * 1e-3 - home_amsl
    result, texts = f.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, 0, 0, 1.0)
    assert result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED), (result, texts)
    assert "MAV_FRAME_GLOBAL_TERRAIN_ALT_INT" in texts and "no terrain source" in texts, texts
    lo, hi, h = f.follow(3.2, seconds_settled=3.0)
    print(f"after the refused terrain reposition: {before:.3f} -> {h:.3f} m, {lo:.3f}..{hi:.3f} m")
    assert lo >= 3.2 - TOLERANCE_M and hi <= 3.2 + TOLERANCE_M
    print(f"lowest since the climb-out: {f.lowest:.3f} m above home")

    result, texts = command(m, mavlink.MAV_CMD_NAV_LAND)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts


def test_param_set_of_the_wrong_type_is_refused_and_the_old_value_answered(sitl):
    sitl(speedup="5")
    m = connect()
    before, _ = set_param(m, "MIS_TAKEOFF_ALT", 1.25)
    assert before.param_value == 1.25
    # MAVSDK's set_param_int on a float parameter: INT32, bytewise (the bits of 5).
    as_int = struct.unpack("<f", struct.pack("<i", 5))[0]
    m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", as_int, mavlink.MAV_PARAM_TYPE_INT32)
    texts = []
    while True:
        msg = recv(m, ["PARAM_VALUE", "STATUSTEXT"], 5)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.param_id == "MIS_TAKEOFF_ALT":
            break
    assert msg.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and msg.param_value == 1.25, msg
    assert "Param set refused: MIS_TAKEOFF_ALT is REAL32, not INT32" in "".join(texts), texts
    # Nothing changed.
    m.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    now = recv(m, "PARAM_VALUE", 5, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert now.param_value == 1.25


def test_mavsdk_set_param_int_on_a_float_parameter_gets_wrong_type_and_changes_nothing(sitl):
    async def run():
        async with vehicle() as system:
            param = ParamAsync(system)
            with pytest.raises(ParamError) as refused:
                await param.set_param_int("MIS_TAKEOFF_ALT", 5)
            assert refused.value.result.name == "WRONG_TYPE", refused.value
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(0.4)

    sitl(speedup="1")
    asyncio.run(asyncio.wait_for(run(), 60))
