"""Mission files and frames end to end: pymavlink and the gcs binary against the SITL.
Global-frame uploads download identical and their loiter is flown where it says; WPL 110
files written by pymavlink's mavwp and QGroundControl .plan files round-trip through gcs;
bad files are refused before anything is sent; the seed mission flies the same from all
three formats."""

import json
import math
import re
import struct
import subprocess

import pytest

from pymavlink import mavwp

from mav import arm, command, connect, mavlink, recv
from sitl import BIN, ROOT

GCS = str(BIN / "gcs")
# sim-bridge's default home (--home).
HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0
NAN = float("nan")
# pymavlink takes the second GCS port (14580 -> 14540); gcs uses the first (14550).
PYMAVLINK = "udpin:0.0.0.0:14540"


@pytest.fixture
def pym():
    """pymavlink on the second GCS port, closed after the test so the port is free again."""
    conns = []

    def open_():
        m = connect(PYMAVLINK)
        conns.append(m)
        return m

    yield open_
    for m in conns:
        m.close()


def gcs(*args, timeout=60):
    return subprocess.run([GCS, *args], capture_output=True, text=True, timeout=timeout)


def f32(v):
    """v as the f32 it travels as."""
    return struct.unpack("f", struct.pack("f", v))[0]


def same(a, b):
    a, b = f32(a), f32(b)
    return (math.isnan(a) and math.isnan(b)) or a == b


def upload_int(m, items):
    """Uploads MISSION_ITEM_INT fields (seq, frame, command, p1..p4, x, y, z, autocontinue)."""
    m.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        it = items[msg.seq]
        m.mav.mission_item_int_send(1, 1, msg.seq, it["frame"], it["command"], 0, it["autocontinue"],
                                    it["param1"], it["param2"], it["param3"], it["param4"],
                                    it["x"], it["y"], it["z"], mavlink.MAV_MISSION_TYPE_MISSION)


def download_int(m):
    """The vehicle's mission as MISSION_ITEM_INT messages, in order."""
    m.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    count = recv(m, "MISSION_COUNT", 5).count
    items = []
    for seq in range(count):
        for _ in range(3):
            m.mav.mission_request_int_send(1, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)
            try:
                items.append(recv(m, "MISSION_ITEM_INT", 2, cond=lambda i: i.seq == seq))
                break
            except AssertionError:
                continue
        else:
            raise AssertionError(f"no item {seq}")
    m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION)
    return items


def assert_items_equal(sent, got):
    assert len(sent) == len(got), (sent, got)
    for s, g in zip(sent, got):
        for k in ("seq", "frame", "command", "x", "y", "autocontinue"):
            assert s[k] == getattr(g, k), (k, s, g)
        for k in ("param1", "param2", "param3", "param4", "z"):
            assert same(s[k], getattr(g, k)), (k, s, g)


def item(seq, frame, command, p=(0, 0, 0, 0), x=0, y=0, z=0.0):
    return dict(seq=seq, frame=frame, command=command, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                x=x, y=y, z=z, autocontinue=1)


# 1e-7 degrees of latitude, m.
LAT_UNIT_M = 6_371_000.0 * math.radians(1e-7)


def test_global_mission_downloads_identical_and_its_loiter_is_flown_there(sitl, pym):
    sitl(speedup="10")
    m = pym()
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon = round(HOME_LAT * 1e7), round(HOME_LON * 1e7)
    north = round(1.1 / LAT_UNIT_M)  # the loiter point, 1.1 m north of home
    east = round(0.8 / (LAT_UNIT_M * math.cos(math.radians(HOME_LAT))))
    sent = [
        item(0, rel, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, NAN), lat, lon, 1.0),
        item(1, rel, mavlink.MAV_CMD_NAV_WAYPOINT, (0, 0.1, 0, NAN), lat, lon + east, 1.5),
        item(2, rel, mavlink.MAV_CMD_NAV_LOITER_TIME, (3.0, 0, 0, 0), lat + north, lon, 1.2),
        item(3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, NAN)),
    ]
    # A global mission needs home, which the vehicle takes from its first good GPS fix:
    # a script waits for HOME_POSITION before it uploads one.
    recv(m, "HOME_POSITION", 30)
    assert upload_int(m, sent) == mavlink.MAV_MISSION_ACCEPTED
    assert_items_equal(sent, download_int(m))

    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    current, reached, samples = 0, {}, []  # samples: (time_boot_ms, kind, values) while on item 2
    t_ms, home = 0, None
    while 3 not in reached:
        msg = recv(m, ["MISSION_CURRENT", "MISSION_ITEM_REACHED", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                       "HOME_POSITION"], 10)
        kind = msg.get_type()
        if kind == "MISSION_CURRENT":
            current = msg.seq
        elif kind == "MISSION_ITEM_REACHED":
            reached.setdefault(msg.seq, t_ms)
        elif kind == "HOME_POSITION" and current >= 1:
            home = msg  # set where the take-off started
        elif kind == "LOCAL_POSITION_NED":
            t_ms = msg.time_boot_ms
            if current == 2:
                samples.append((t_ms, "local", (msg.x, msg.y, msg.z)))
        elif kind == "GLOBAL_POSITION_INT" and current == 2:
            samples.append((msg.time_boot_ms, "global", (msg.lat, msg.lon, msg.alt)))
    assert home is not None
    # The last 2 s of the 3 s loiter: the vehicle is holding at the item's point, whose
    # altitude is above home (the take-off point), as the global relative frame says.
    t_end = reached[2]
    held = [s for s in samples if t_end - 2000 <= s[0] <= t_end]
    local = [v for _, k, v in held if k == "local"]
    glob = [v for _, k, v in held if k == "global"]
    assert len(local) >= 10 and len(glob) >= 5, (len(local), len(glob))
    point = (north * LAT_UNIT_M, 0.0, home.z - 1.2)
    err = max(math.dist(v, point) for v in local)
    print(f"loiter: {len(local)} LOCAL_POSITION_NED samples, max distance from {point} {err:.3f} m;",
          f"home z {home.z:.4f} m; first, last:", local[0], local[-1])
    # Held 1.6-1.9 cm from the point (seven runs at load average 1-4; 4.8-5.0 cm before issue
    # 25's integrator and level take-off): the position loop converging after the 1.4 m leg.
    # Asserted at 4 cm; the defect this guards against held 1.4 m away, where the waypoint
    # left it.
    assert err < 0.04
    for la, lo, alt_mm in glob:
        assert abs((la - (lat + north)) * LAT_UNIT_M) < 0.08 and abs((lo - lon) * LAT_UNIT_M) < 0.08
        assert abs(alt_mm - home.altitude - 1200) < 50, (alt_mm, home.altitude)


def test_wpl_from_mavwp_round_trips_through_gcs(sitl, pym, tmp_path):
    sitl(speedup="10")
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    rows = [
        (rel, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, HOME_LAT, HOME_LON, 1.0),
        (rel, mavlink.MAV_CMD_NAV_WAYPOINT, 1.5, 0.2, 0, 90.0, HOME_LAT + 1e-5, HOME_LON - 1e-5, 1.5),
        (rel, mavlink.MAV_CMD_NAV_LOITER_TIME, 2.0, 0, 0, 0, HOME_LAT + 1e-5, HOME_LON, 1.2),
        (mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, 0, 0, 0),
    ]
    for seq, (frame, cmd, p1, p2, p3, p4, x, y, z) in enumerate(rows):
        loader.add(mavlink.MAVLink_mission_item_message(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z))
    path = tmp_path / "mission.txt"
    loader.save(str(path))
    assert path.read_text().startswith("QGC WPL 110\n")

    out = gcs("mission", "upload", str(path))
    assert out.returncode == 0 and "QGC WPL 110" in out.stdout, out
    m = pym()
    got = download_int(m)
    # The file as mavwp reads it back, item by item.
    back = mavwp.MAVWPLoader()
    back.load(str(path))
    assert back.count() == len(got) == 4
    for w, g in zip(back.wpoints, got):
        assert (w.seq, w.frame, w.command, w.autocontinue) == (g.seq, g.frame, g.command, g.autocontinue)
        if w.frame == rel:
            assert (round(w.x * 1e7), round(w.y * 1e7)) == (g.x, g.y), (w, g)
        for k in ("param1", "param2", "param3", "param4", "z"):
            assert same(getattr(w, k), getattr(g, k)), (k, w, g)

    # And gcs writes one that mavwp reads as the same items.
    down = tmp_path / "down.waypoints"
    assert gcs("mission", "download", str(down)).returncode == 0
    again = mavwp.MAVWPLoader()
    assert again.load(str(down)) == 4
    for w, a in zip(back.wpoints, again.wpoints):
        assert (w.frame, w.command) == (a.frame, a.command)
        assert abs(w.x - a.x) < 1e-9 and abs(w.y - a.y) < 1e-9
        for k in ("param1", "param2", "param3", "param4", "z"):
            assert same(getattr(w, k), getattr(a, k)), (k, w, a)


QGC_PLAN_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}
QGC_MISSION_KEYS = {"version", "firmwareType", "items", "plannedHomePosition"}
QGC_ITEM_KEYS = {"type", "command", "frame", "params", "autoContinue", "doJumpId"}


def test_plan_round_trips_and_download_writes_what_qgc_reads(sitl, pym, tmp_path):
    sitl(speedup="10")
    plan = json.loads((ROOT / "missions" / "seed-hover.plan").read_text())
    items = plan["mission"]["items"]
    # A waypoint 2 m east at 1 m, yaw 45 deg, before the loiter.
    wp = dict(items[0], command=16, params=[1.0, 0.3, 0, 45.0, HOME_LAT, HOME_LON + 2.6e-5, 1.0])
    items.insert(1, wp)
    for i, it in enumerate(items):
        it["doJumpId"] = i + 1
    path = tmp_path / "in.plan"
    path.write_text(json.dumps(plan, indent=2))
    out = gcs("mission", "upload", str(path))
    assert out.returncode == 0 and "QGC plan" in out.stdout, out

    m = pym()
    got = download_int(m)
    assert len(got) == len(items)
    for it, g in zip(items, got):
        p = [NAN if v is None else v for v in it["params"]]
        assert (it["frame"], it["command"], int(it["autoContinue"])) == (g.frame, g.command, g.autocontinue)
        assert (round(p[4] * 1e7), round(p[5] * 1e7)) == (g.x, g.y)
        for k, v in zip(("param1", "param2", "param3", "param4", "z"), p[:4] + [p[6]]):
            assert same(v, getattr(g, k)), (k, it, g)
    home = recv(m, "HOME_POSITION", 10)

    down = tmp_path / "x.plan"
    out = gcs("mission", "download", str(down))
    assert out.returncode == 0, out
    saved = json.loads(down.read_text())
    assert QGC_PLAN_KEYS <= saved.keys() and saved["fileType"] == "Plan" and saved["version"] == 1
    mission = saved["mission"]
    assert QGC_MISSION_KEYS <= mission.keys() and mission["version"] == 2
    lat, lon, alt = mission["plannedHomePosition"]
    assert (round(lat * 1e7), round(lon * 1e7)) == (home.latitude, home.longitude)
    assert abs(alt - home.altitude / 1000) < 1e-3
    assert len(mission["items"]) == len(items)
    for a, b in zip(items, mission["items"]):
        assert QGC_ITEM_KEYS <= b.keys() and b["type"] == "SimpleItem"
        assert (a["command"], a["frame"], a["autoContinue"]) == (b["command"], b["frame"], b["autoContinue"])
        for u, v in zip(a["params"], b["params"]):
            assert (u is None and v is None) or same(u, v) or abs(u - v) < 1e-9, (a, b)


def test_bad_files_are_refused_before_sending_and_the_mission_is_kept(sitl, pym, tmp_path):
    sitl(speedup="10")
    seed = ROOT / "missions" / "seed-hover.waypoints"
    assert gcs("mission", "upload", str(seed)).returncode == 0
    cases = {
        "cmd.txt": ("QGC WPL 110\n0\t0\t3\t22\t0\t0\t0\t0\t47.397742\t8.545594\t1\t1\n"
                    "1\t0\t3\t183\t0\t0\t0\t0\t0\t0\t0\t1\n",
                    "cmd.txt:3: item 1: DO_SET_SERVO (183) is not a command this vehicle flies"),
        "frame.plan": ((ROOT / "missions" / "seed-hover.plan").read_text().replace('"frame": 3', '"frame": 10', 1),
                       "frame.plan: mission.items[0]: item 0: NAV_TAKEOFF in MAV_FRAME_GLOBAL_TERRAIN_ALT (10): frame not supported"),
        "missing.plan": ((ROOT / "missions" / "seed-hover.plan").read_text().replace('"command": 19,', '', 1),
                         "missing.plan: mission.items[1].command: missing field"),
        "range.txt": ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t91.0\t8.5\t1\t1\n",
                      "range.txt:2: item 0: coordinate out of range: latitude 91 is outside [-90, 90] degrees"),
        "empty.plan": (re.sub(r'"items": \[.*?\n    \],', '"items": [],',
                              (ROOT / "missions" / "seed-hover.plan").read_text(), flags=re.S),
                       "empty.plan: mission.items: the mission is empty"),
        "survey.plan": ((ROOT / "missions" / "seed-hover.plan").read_text().replace(
            '"type": "SimpleItem"', '"type": "ComplexItem", "complexItemType": "survey"', 1),
            "survey.plan: mission.items[0]: complex item 'survey' is not supported"),
        # 5.6 km from the SITL's home: fine on its own, refused against the vehicle's home.
        "far.txt": ("QGC WPL 110\n0\t0\t2\t22\t0\t0\t0\t0\t0\t0\t1\t1\n"
                    "1\t0\t3\t16\t0\t0\t0\t0\t47.4477\t8.545594\t1\t1\n",
                    "far.txt:3: item 1: waypoint must be finite and within 1000 m of home"),
    }
    for name, (text, message) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        out = gcs("mission", "upload", str(path), "--wait", "5")
        assert out.returncode == 1, (name, out)
        assert message in out.stdout + out.stderr, (name, message, out.stdout, out.stderr)
    m = pym()
    got = download_int(m)
    assert [g.command for g in got] == [22, 19, 21] and got[1].param1 == 2.0


def headless(path, tmp_path, seed=None):
    # One parameter file for all runs: the first run calibrates, the others reuse it.
    out = subprocess.run(
        [str(BIN / "sim-bridge"), "--mission", str(path), "--speedup", "max",
         "--params", str(tmp_path / "params.toml"),
         "--autopilot-arg=--gcs-bind=udpin:0.0.0.0:18570",
         *(["--seed", str(seed)] if seed is not None else [])],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr[-2000:])
    m = re.search(r"hold max error ([0-9.]+) m, touchdown ([0-9.]+) m/s", out.stdout)
    assert m, out.stdout
    return float(m.group(1)), float(m.group(2))


def test_sim_bridge_flies_qgc_files_headless(tmp_path):
    # sim-bridge's hold figure is sampled on a wall-clock flag, so under load it can take in
    # the start of the descent; the figures are compared with gcs fly below.
    for ext in ("plan", "waypoints"):
        hold, touchdown = headless(ROOT / "missions" / f"seed-hover.{ext}", tmp_path)
        print(f"sim-bridge --mission seed-hover.{ext}: hold max error {hold} m, touchdown {touchdown} m/s")
        assert touchdown < 0.3


def test_the_seed_mission_holds_within_1_5_cm_over_ten_seeds(tmp_path):
    """Issue 25's figure: the seed mission (take-off to 0.4 m, hold 2 s, land) in SITL over
    seeds 1-10, its hold error from sim-bridge's truth. Measured 0.46-1.06 cm over three runs; 1.22-1.81 cm
    before the climb's drag feed-forward (the take-off trailed its setpoint by 3 cm and was
    still closing it through the hold) and the LIDAR's readings at and below zero (refused,
    they put the ground, and the target, 1.2 cm up)."""
    holds = [headless(ROOT / "missions" / "seed-hover.toml", tmp_path, seed)[0] for seed in range(1, 11)]
    print("seed mission, seeds 1-10: hold max error m", holds)
    assert max(holds) <= 0.015, holds


def test_seed_mission_flies_the_same_from_all_three_formats(sitl):
    runs, params = {}, None
    for ext in ("toml", "plan", "waypoints"):
        # The first run calibrates; the others start from its parameter file.
        s = sitl(speedup="max", params_text=params)
        out = gcs("--json", "fly", str(ROOT / "missions" / f"seed-hover.{ext}"), timeout=180)
        s.stop()
        params = s.params.read_text()
        assert out.returncode == 0, (ext, out.stdout, out.stderr[-2000:])
        f = json.loads(out.stdout.strip().splitlines()[-1])
        runs[ext] = (f["max_hold_alt_error_m"], f["touchdown_speed_m_s"], f["max_height_m"])
    print("gcs fly: max hold altitude error m, touchdown m/s, max height m:", runs)
    # gcs fly's figures are of the vehicle's estimate (LOCAL_POSITION_NED). On a quiet machine
    # the three runs agree within 1 cm (hold error 0.9-1.3 cm, height 0.40-0.41 m); under
    # load the SITL slows and a run can overshoot to 0.44-0.48 m, so the height and spread
    # bounds are what a wrong conversion would break (a hold elsewhere, a missed landing).
    # Hold error: 0.77-1.37 cm over six runs at load average 1-4 (issue 25's last stop);
    # 1.8-3.9 cm over 12 runs at load 3-12 before the climb's drag feed-forward, the
    # integrator and the level take-off, a load not re-measured since: the 5 cm bound keeps
    # 1.1 cm over that top.
    for hold, touchdown, height in runs.values():
        assert hold <= 0.05 and touchdown < 0.3 and abs(height - 0.4) < 0.08, runs
    for k, spread in enumerate((0.06, 0.05, 0.08)):
        v = [r[k] for r in runs.values()]
        assert max(v) - min(v) < spread, (k, runs)
