"""Offboard position setpoints in each local frame go where their frame says (issue 30):
a companion streams SET_POSITION_TARGET_LOCAL_NED at 20 Hz in LOCAL_NED, LOCAL_OFFSET_NED
(north, east, down from the vehicle), BODY_FRD (forward, right, down from the vehicle,
turned by its heading: here it faces east) and BODY_NED (positions as LOCAL_NED), and
SET_POSITION_TARGET_GLOBAL_INT in GLOBAL_RELATIVE_ALT_INT and GLOBAL_INT (AMSL); the
vehicle's reported position reaches each goal. The vehicle-relative frames are measured
from where the vehicle is when each setpoint arrives, so the companion sends the goal
less the position it last heard, as a companion tracking a goal does."""

import math
import threading
import time

from pymavlink import mavutil

from mav import command, connect, mavlink, recv, take_off_to

OFFBOARD = 6
# Position and yaw (MAVSDK's set_position_ned mask).
POSITION_AND_YAW = 0x09F8
REACHED_M = 0.15
# sim-bridge's default home (--home), and metres per degree of latitude there.
HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0
M_PER_DEG_LAT = 111_132.9
GLOBAL = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class Companion:
    """Streams the goal in `frame`, from its own socket to the API port."""

    def __init__(self, state):
        self.link = mavutil.mavlink_connection("udpout:127.0.0.1:14580", source_system=245, source_component=191)
        self.state, self.running = state, True
        self.frame, self.goal, self.yaw = mavlink.MAV_FRAME_LOCAL_NED, state["pos"], 0.0
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def setpoint(self):
        (n, e, d), (pn, pe, pd) = self.goal, self.state["pos"]
        if self.frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            return n - pn, e - pe, d - pd
        if self.frame == mavlink.MAV_FRAME_BODY_FRD:
            c, s = math.cos(self.state["yaw"]), math.sin(self.state["yaw"])
            dn, de = n - pn, e - pe
            return c * dn + s * de, -s * dn + c * de, d - pd
        return n, e, d

    def run(self):
        while self.running:
            if self.frame in GLOBAL:
                # The goal is (lat, lon, alt): AMSL or above home, as the frame says.
                lat, lon, alt = self.goal
                self.link.mav.set_position_target_global_int_send(
                    0, 1, 1, self.frame, POSITION_AND_YAW, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    alt, 0, 0, 0, 0, 0, 0, self.yaw, 0)
            else:
                x, y, z = self.setpoint()
                self.link.mav.set_position_target_local_ned_send(
                    0, 1, 1, self.frame, POSITION_AND_YAW, x, y, z, 0, 0, 0, 0, 0, 0, self.yaw, 0)
            time.sleep(0.05)

    def stop(self):
        self.running = False
        self.thread.join()


def fly_to(m, state, goal, timeout=40.0):
    """Reads the vehicle's position and heading into `state` until it is within REACHED_M of
    `goal` and nearly still; returns the distance then."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        msg = recv(m, ["LOCAL_POSITION_NED", "ATTITUDE"], 5)
        if msg.get_type() == "ATTITUDE":
            state["yaw"] = msg.yaw
            continue
        state["pos"] = (msg.x, msg.y, msg.z)
        err = math.dist(state["pos"], goal)
        if err < REACHED_M and math.hypot(msg.vx, msg.vy) < 0.1:
            return err
    raise AssertionError(f"never within {REACHED_M} m of {goal}: at {state['pos']}")


def test_offboard_position_setpoints_go_where_their_frame_says(sitl):
    sitl(speedup="2")
    m = connect()
    p = take_off_to(m, 2.0)
    state = {"pos": (p.x, p.y, -2.0), "yaw": 0.0}
    companion = Companion(state)
    try:
        time.sleep(0.5)
        result, texts = command(m, mavlink.MAV_CMD_DO_SET_MODE,
                                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts
        # Facing east from here on: BODY_FRD's forward is east.
        companion.goal, companion.yaw = (2.0, 0.0, -2.0), math.pi / 2
        reached = {"LOCAL_NED": fly_to(m, state, (2.0, 0.0, -2.0))}
        recv(m, "ATTITUDE", 20, cond=lambda a: abs(a.yaw - math.pi / 2) < math.radians(3))
        legs = [("LOCAL_OFFSET_NED", mavlink.MAV_FRAME_LOCAL_OFFSET_NED, (2.0, 1.5, -2.0)),
                ("BODY_FRD", mavlink.MAV_FRAME_BODY_FRD, (0.5, 3.0, -2.5)),
                ("BODY_NED", mavlink.MAV_FRAME_BODY_NED, (0.0, 0.0, -2.0))]
        for name, frame, goal in legs:
            # Relative yaw in BODY_FRD: 0 keeps the heading; elsewhere east, from north.
            companion.frame, companion.goal = frame, goal
            companion.yaw = 0.0 if frame == mavlink.MAV_FRAME_BODY_FRD else math.pi / 2
            reached[name] = fly_to(m, state, goal)
        # SET_POSITION_TARGET_GLOBAL_INT: 1 m north of home 2.5 m above it, then home at
        # 490 m AMSL (2 m above home).
        companion.yaw = math.pi / 2
        for name, frame, geo, local in [
                ("GLOBAL_RELATIVE_ALT_INT", mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 (HOME_LAT + 1.0 / M_PER_DEG_LAT, HOME_LON, 2.5), (1.0, 0.0, -2.5)),
                ("GLOBAL_INT", mavlink.MAV_FRAME_GLOBAL_INT, (HOME_LAT, HOME_LON, HOME_ALT + 2.0), (0.0, 0.0, -2.0))]:
            companion.goal, companion.frame = geo, frame
            reached[name] = fly_to(m, state, local)
        a = recv(m, "ATTITUDE", 5)
        print("offboard frames, distance from each goal when reached:",
              {k: round(v, 3) for k, v in reached.items()}, f"heading {math.degrees(a.yaw):.1f} deg")
        assert abs(a.yaw - math.pi / 2) < math.radians(3), math.degrees(a.yaw)
        target = recv(m, "POSITION_TARGET_LOCAL_NED", 5)
        assert math.dist((target.x, target.y, target.z), (0.0, 0.0, -2.0)) < 0.05, target
    finally:
        companion.stop()
