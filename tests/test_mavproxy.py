"""The SITL driven by MAVProxy: parameter download, arming, PX4 mode names and `wp load`."""

import contextlib
import math
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

from mav import connect, mavlink, recv, wait_armable

VENV_BIN = Path(__file__).resolve().parent.parent / ".venv" / "bin"
# sim-bridge's default home (--home).
HOME_LAT, HOME_LON = 47.397742, 8.545594
# PX4 main modes and AUTO sub-modes (custom_mode = main << 16 | sub << 24).
ALTCTL, POSCTL, AUTO, STABILIZED = 2, 3, 4, 7
AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 2, 3, 4, 5, 6


class MavProxy:
    """MAVProxy on the ground-station port, typed at as a user types."""

    def __init__(self, modules):
        self.state = tempfile.mkdtemp(prefix="mavproxy-")
        self.out_path = Path(self.state) / "out.txt"
        self.out = open(self.out_path, "w")
        self.proc = subprocess.Popen(
            [str(VENV_BIN / "mavproxy.py"), "--master=udpin:0.0.0.0:14550", "--state-basedir", self.state,
             "--target-system=1", "--target-component=1", "--source-system=255", f"--default-modules={modules}"],
            stdin=subprocess.PIPE, stdout=self.out, stderr=subprocess.STDOUT, text=True, cwd=self.state,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def send(self, line):
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def output(self):
        self.out.flush()
        return self.out_path.read_text()

    def wait_for(self, pattern, timeout, after=""):
        """The output after the last `after` matches `pattern` within `timeout` s."""
        deadline = time.time() + timeout
        while not re.search(pattern, self.output().split(after)[-1] if after else self.output()):
            assert time.time() < deadline, f"no {pattern!r}:\n{self.output()[-3000:]}"
            time.sleep(0.2)

    def wait_params(self):
        self.wait_for(r"Received \d+ parameters", 40)

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.out.close()


@contextlib.contextmanager
def mavproxy(modules="cmdlong,param,mode,arm,misc"):
    mp = MavProxy(modules)
    try:
        yield mp
    finally:
        mp.close()


def mode_of(hb):
    return (hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24


def wait_mode(api, main, sub=0, timeout=15):
    hb = recv(api, "HEARTBEAT", timeout,
              cond=lambda h: h.get_srcComponent() == 1 and mode_of(h) == (main, sub))
    assert hb is not None, f"never in mode {main}.{sub}"
    return hb


def test_mavproxy_downloads_params_and_arms(sitl):
    sitl(speedup="1")
    # Our own observer on the API port; MAVProxy takes the ground-station port.
    api = connect("udpin:0.0.0.0:14540")
    wait_armable(api)
    with mavproxy() as mp:
        mp.wait_params()
        mp.send("param show ATT_LQR_R")
        mp.wait_for(r"ATT_LQR_R", 10, after="param show ATT_LQR_R")
        shown = re.findall(r"ATT_LQR_R\s+([0-9.]+)", mp.output())
        assert shown and abs(float(shown[-1]) - 0.1) < 1e-6, mp.output()[-2000:]
        count = re.search(r"Received (\d+) parameters", mp.output())
        assert count and int(count.group(1)) == len(re.findall(r"^\S+\s", (Path(mp.state) / "mav.parm").read_text(), re.M))
        mp.send("arm throttle")
        hb = recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
        mp.send("disarm")
        recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_mavproxy_switches_modes_and_wp_load_then_mode_4_flies_the_mission(sitl, tmp_path):
    """MAVProxy 1.8.75 with pymavlink 2.4.50 cannot send PX4 mode names (`mode POSCTL` hands
    pymavlink's (base, main, sub) tuple to a float field and fails in the client); a number
    is sent as DO_SET_MODE's base mode, which the vehicle reads as PX4 does (4 AUTO is
    Mission, 72 MANUAL_INPUT|GUIDED is Position, 80 MANUAL_INPUT|STABILIZE is Stabilized),
    and `long DO_SET_MODE 1 MAIN SUB` reaches every PX4 mode."""
    sitl(speedup="2")
    api = connect("udpin:0.0.0.0:14540")
    wait_armable(api)
    # PX4's way: every row flown, heights above home (frame 3); no ArduPilot home row.
    east = 2.0 / (111_319.5 * 0.6767)  # 2 m east, deg at 47.4° N
    plan = tmp_path / "square.txt"
    plan.write_text("QGC WPL 110\n"
                    f"0\t0\t3\t22\t0\t0\t0\t0\t{HOME_LAT}\t{HOME_LON}\t1.5\t1\n"
                    f"1\t0\t3\t16\t0\t0\t0\t0\t{HOME_LAT}\t{HOME_LON + east:.7f}\t1.5\t1\n"
                    f"2\t0\t3\t16\t2\t0\t0\t0\t{HOME_LAT}\t{HOME_LON:.7f}\t1.5\t1\n")
    with mavproxy("cmdlong,param,mode,arm,misc,wp") as mp:
        mp.wait_params()
        mp.send(f"wp load {plan}")
        mp.wait_for(r"Sent all 3 waypoints", 20)
        # On the ground: the base-mode numbers, then PX4's (main, sub) pairs.
        for line, want in [("mode 72", (POSCTL, 0)), ("mode 80", (STABILIZED, 0)),
                           (f"long DO_SET_MODE 1 {ALTCTL} 0", (ALTCTL, 0)),
                           (f"long DO_SET_MODE 1 {AUTO} {AUTO_LOITER}", (AUTO, AUTO_LOITER))]:
            mp.send(line)
            wait_mode(api, *want)
        # A mode the vehicle does not fly is refused with the reason, and nothing changes.
        mp.send("long DO_SET_MODE 1 5 0")
        text = recv(api, "STATUSTEXT", 10, cond=lambda t: "not supported" in t.text)
        assert text.text == "Mode Acro is not supported", text.text
        wait_mode(api, AUTO, AUTO_LOITER)
        mp.send("arm throttle")
        recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        mp.send("mode 4")
        wait_mode(api, AUTO, AUTO_MISSION)
        # The mission flies: take-off to 1.5 m, 2 m east, then back over home.
        p = recv(api, "LOCAL_POSITION_NED", 60, cond=lambda p: p.y > 1.9 and -p.z > 1.3)
        assert p is not None, "never reached the east waypoint"
        reached = recv(api, "MISSION_ITEM_REACHED", 60, cond=lambda r: r.seq == 2)
        assert reached is not None
        p = recv(api, "LOCAL_POSITION_NED", 5)
        assert math.hypot(p.x, p.y) < 0.2 and abs(-p.z - 1.5) < 0.2, p
        mp.send("mode 72")
        wait_mode(api, POSCTL)
        mp.send("long NAV_RETURN_TO_LAUNCH")
        wait_mode(api, AUTO, AUTO_RTL)
        landed = recv(api, "STATUSTEXT", 60, cond=lambda t: "Landing detected" in t.text)
        assert landed is not None
        recv(api, "HEARTBEAT", 20, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
