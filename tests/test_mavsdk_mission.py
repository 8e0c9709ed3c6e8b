"""MAVSDK-Python's Mission plugin, unmodified, against the SITL as PX4 flies it: plain
waypoints (no take-off item) with speeds and a loiter time, started on the ground, paused
and resumed mid-way, finished, then a return to launch. A pymavlink client on the ground
station port records what the vehicle says (MISSION_ITEM_REACHED, MISSION_CURRENT,
positions) independently of MAVSDK."""

import asyncio
import math
import threading
import time

from mav import connect, gcs_heartbeat, mavlink
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk_client import until, vehicle

EARTH_R_M = 6371000.0
# North, east (m from home), altitude above home (m), speed after the item (m/s), loiter (s).
WAYPOINTS = [(5.0, 0.0, 2.0, 1.0, 0.0), (5.0, 5.0, 2.0, 1.5, 2.0), (0.0, 5.0, 2.0, 1.0, 0.0)]
# MAVSDK's MISSION_ITEM_INTs for them: WP0 SPEED WP1 SPEED DELAY WP2 SPEED RTL.
WP_SEQ = [0, 2, 5]
SPEED_SEQ = [1, 3, 6]
DELAY_SEQ = 4
RTL_SEQ = 7
ACCEPT_M = 0.3


class Recorder(threading.Thread):
    """Everything the vehicle says that the test checks, from a second client (pymavlink on
    14550), with the vehicle's clock (time_boot_ms) and position at each message."""

    def __init__(self):
        super().__init__(daemon=True)
        self.m = connect()
        self.lock = threading.Lock()
        self.stop = False
        self.t_ms = 0
        self.pos = None  # (lat, lon, relative alt m)
        self.local = None  # (x, y, z)
        self.vel = (0.0, 0.0, 0.0)
        self.reached = []  # (seq, t_ms, pos)
        self.current = None  # (seq, total, mission_state, mission_mode)
        self.currents = []
        self.texts = []
        self.track = []  # (t_ms, pos, vel, current seq)

    def run(self):
        last_hb = 0.0
        while not self.stop:
            if time.time() - last_hb > 0.5:
                gcs_heartbeat(self.m)
                last_hb = time.time()
            msg = self.m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            with self.lock:
                if kind == "GLOBAL_POSITION_INT":
                    self.t_ms = msg.time_boot_ms
                    self.pos = (msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3)
                    self.vel = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
                    seq = self.current[0] if self.current else None
                    self.track.append((self.t_ms, self.pos, self.vel, seq))
                elif kind == "MISSION_ITEM_REACHED":
                    self.reached.append((msg.seq, self.t_ms, self.pos))
                elif kind == "MISSION_CURRENT":
                    self.current = (msg.seq, msg.total, msg.mission_state, msg.mission_mode)
                    if not self.currents or self.currents[-1] != self.current:
                        self.currents.append(self.current)
                elif kind == "STATUSTEXT":
                    self.texts.append(msg.text)

    def snapshot(self, what):
        with self.lock:
            v = getattr(self, what)
            return list(v) if isinstance(v, list) else v


def local_of(home, lat, lon):
    n = math.radians(lat - home[0]) * EARTH_R_M
    e = math.radians(lon - home[1]) * EARTH_R_M * math.cos(math.radians(home[0]))
    return n, e


def global_of(home, n, e):
    lat = home[0] + math.degrees(n / EARTH_R_M)
    lon = home[1] + math.degrees(e / (EARTH_R_M * math.cos(math.radians(home[0]))))
    return lat, lon


async def poll(fn, timeout, every=0.2):
    deadline = time.time() + timeout
    while time.time() < deadline:
        v = await fn()
        if v:
            return v
        await asyncio.sleep(every)
    raise AssertionError(f"not true within {timeout} s: {fn}")


async def fly(rec):
    async with vehicle() as system:
        action, mission, telemetry = ActionAsync(system), MissionAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(),
                    lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok, 90)
        h = await until(telemetry.subscribe_home(), lambda h: abs(h.latitude_deg) > 1.0, 30)
        home = (h.latitude_deg, h.longitude_deg)

        items = []
        for n, e, alt, speed, loiter in WAYPOINTS:
            lat, lon = global_of(home, n, e)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt,
                                     speed_m_s=speed, is_fly_through=False, acceptance_radius_m=ACCEPT_M,
                                     loiter_time_s=loiter if loiter > 0 else float("nan"),
                                     camera_action=MissionItem.CameraAction.NONE,
                                     vehicle_action=MissionItem.VehicleAction.NONE))
        await mission.set_return_to_launch_after_mission(True)
        # Refused before: "item 1: command not supported in missions" (the speed item).
        await mission.upload_mission(MissionPlan(items))

        progress = []

        async def follow():
            async for p in mission.subscribe_mission_progress():
                progress.append((p.current, p.total))
        follower = asyncio.ensure_future(follow())

        await action.arm()
        # Refused before: "on the ground and item 0 is not a take-off".
        await mission.start_mission()

        # Mid-way along the second leg (WP0 -> WP1, item 1), pause.
        async def mid_leg_1():
            p = rec.snapshot("pos")
            if p is None or not any(r[0] == WP_SEQ[0] for r in rec.snapshot("reached")):
                return False
            return local_of(home, p[0], p[1])[1] > 1.5
        await poll(mid_leg_1, 120, 0.05)
        await mission.pause_mission()
        await until(telemetry.subscribe_flight_mode(), lambda m: m.name == "HOLD", 10)
        await asyncio.sleep(1.5)
        held_from = rec.snapshot("pos")
        await asyncio.sleep(2.0)
        held_to = rec.snapshot("pos")
        paused_current = rec.snapshot("current")
        reached_before_resume = len(rec.snapshot("reached"))
        progress_at_pause = list(progress)

        await mission.start_mission()
        await poll(mission.is_mission_finished, 120)
        finished_progress = await mission.mission_progress()
        # The return to launch lands at home and disarms.
        await until(telemetry.subscribe_in_air(), lambda a: not a, 120)
        await until(telemetry.subscribe_armed(), lambda a: not a, 60)
        landed = await until(telemetry.subscribe_position(), lambda p: True, 10)
        await asyncio.sleep(1.5)
        follower.cancel()
        return dict(home=home, held=(held_from, held_to), paused_current=paused_current,
                    reached_before_resume=reached_before_resume, progress_at_pause=progress_at_pause,
                    progress=progress, finished=(finished_progress.current, finished_progress.total),
                    landed=(landed.latitude_deg, landed.longitude_deg, landed.relative_altitude_m))


def test_mavsdk_waypoint_mission_takes_off_pauses_resumes_finishes_and_returns(sitl):
    sitl(speedup="2")
    rec = Recorder()
    rec.start()
    try:
        r = asyncio.run(asyncio.wait_for(fly(rec), 400))
    finally:
        rec.stop = True
        rec.join(2)
    home = r["home"]
    reached = rec.snapshot("reached")
    seqs = [s for s, _, _ in reached]
    texts = rec.snapshot("texts")
    print("reached:", seqs)
    print("MISSION_CURRENT:", rec.snapshot("currents"))
    print("progress:", r["progress"])

    # The take-off: announced, straight up over home to the first waypoint's 2 m.
    assert "Mission: taking off to 2.0 m before item 0" in texts, texts
    up_to_2 = []
    for t_ms, p, _, _ in rec.snapshot("track"):
        if p[2] >= 1.9:
            break
        up_to_2.append(math.hypot(*local_of(home, p[0], p[1])))
    assert len(up_to_2) >= 5 and max(up_to_2) < 0.2, up_to_2

    # Each item reached once (the pause and resume repeat none), the RTL item excepted:
    # MAVSDK counts the mission finished at the item before it.
    assert seqs == [0, 1, 2, 3, 4, 5, 6], seqs
    for (n, e, alt, _, _), seq in zip(WAYPOINTS, WP_SEQ):
        _, _, p = next(x for x in reached if x[0] == seq)
        pn, pe = local_of(home, p[0], p[1])
        d = math.dist((pn, pe, p[2]), (n, e, alt))
        print(f"waypoint seq {seq}: reached {d:.2f} m from ({n}, {e}, {alt})")
        assert d <= ACCEPT_M + 0.15, (seq, d)

    # Speeds: each leg's top ground speed is the speed set by the item before it.
    track = rec.snapshot("track")
    for leg_seq, want in [(WP_SEQ[1], WAYPOINTS[0][3]), (WP_SEQ[2], WAYPOINTS[1][3])]:
        top = max(math.hypot(v[0], v[1]) for _, _, v, s in track if s == leg_seq)
        print(f"leg to seq {leg_seq}: top speed {top:.2f} m/s, set {want}")
        assert abs(top - want) <= 0.2 * want, (leg_seq, top, want)

    # The loiter time: NAV_DELAY reached 2 s (vehicle time) after the waypoint it follows.
    t_wp1 = next(t for s, t, _ in reached if s == WP_SEQ[1])
    t_delay = next(t for s, t, _ in reached if s == DELAY_SEQ)
    assert 1.8 <= (t_delay - t_wp1) / 1000.0 <= 2.8, (t_wp1, t_delay)

    # Paused: held in place (Hold), MISSION_CURRENT PAUSED on item 2 and not in mission mode.
    a, b = r["held"]
    drift = math.dist(local_of(home, a[0], a[1]) + (a[2],), local_of(home, b[0], b[1]) + (b[2],))
    assert drift < 0.3, drift
    assert r["paused_current"] == (2, 8, mavlink.MISSION_STATE_PAUSED, 2), r["paused_current"]
    assert r["reached_before_resume"] == 2  # WP0 and its speed item
    # Resumed at the same item: progress never went back to 0 after the pause.
    after = r["progress"][len(r["progress_at_pause"]):]
    assert after and all(c >= 1 for c, _ in after), after
    assert r["finished"] == (3, 3), r["finished"]
    assert (3, 3) in r["progress"], r["progress"]
    states = [c[2] for c in rec.snapshot("currents")]
    assert mavlink.MISSION_STATE_ACTIVE in states and states[-1] == mavlink.MISSION_STATE_COMPLETE, states

    # Landed at home.
    la, lo, _ = r["landed"]
    d = math.hypot(*local_of(home, la, lo))
    print(f"landed {d:.2f} m from home")
    assert d < 0.3, d
