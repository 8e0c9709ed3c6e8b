"""The newcomer's whole path through the terminal UI at a person's pace: the README's
`gcs --sitl`, then keys 1.5-3 s apart (a word typed into a prompt goes at typing speed).
Every step is checked on the screen and from a second, independent MAVLink client
(pymavlink on 14540), never from the TUI's own state alone."""

import os
import random
import re
import shutil
import subprocess
import threading
import time

import pytest
from pymavlink import mavutil

from sitl import BIN, ROOT

# A tmux server of our own: another tmux on this machine (another test run, in another
# network namespace) must not host our sessions.
TMUX = ["tmux", "-L", f"quadpilot-human-{os.getpid()}"]

GCS = str(BIN / "gcs")
mavlink = mavutil.mavlink
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
PX4_AUTO, PX4_MISSION, PX4_LOITER = 4, 4, 3


class Observer:
    """pymavlink on 14540 in a thread: what the vehicle itself says, as it happens."""

    def __init__(self):
        self.m = mavutil.mavlink_connection("udpin:0.0.0.0:14540", source_system=254, source_component=191)
        # Re-entrant: a wait condition may call a method that locks too.
        self.lock = threading.RLock()
        self.armed = None
        self.custom_mode = None
        self.alt_m = 0.0
        self.max_alt_m = 0.0
        self.arm_changes = []  # (wall time, armed)
        self.params = {}
        self.mission_count = None
        self.texts = []
        self.prearm_ok = None
        self.stop = False
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stop:
            msg = self.m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            t = msg.get_type()
            with self.lock:
                if t == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != mavlink.MAV_TYPE_GCS:
                    armed = bool(msg.base_mode & ARMED)
                    if armed != self.armed:
                        self.arm_changes.append((time.time(), armed))
                    self.armed = armed
                    self.custom_mode = msg.custom_mode
                elif t == "LOCAL_POSITION_NED":
                    self.alt_m = -msg.z
                    self.max_alt_m = max(self.max_alt_m, self.alt_m)
                elif t == "PARAM_VALUE":
                    self.params[msg.param_id] = msg.param_value
                elif t == "MISSION_COUNT":
                    self.mission_count = msg.count
                elif t == "STATUSTEXT":
                    self.texts.append(msg.text)
                elif t == "SYS_STATUS":
                    self.prearm_ok = bool(msg.onboard_control_sensors_health
                                          & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def wait(self, what, cond, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self.lock:
                if cond(self):
                    return
            time.sleep(0.1)
        raise AssertionError(f"the vehicle never showed {what} (armed={self.armed}, "
                             f"mode={self.custom_mode}, alt={self.alt_m:.2f}; it said {[t for t in self.texts if not t.startswith('loop ')][-8:]})")

    def main_sub(self):
        return ((self.custom_mode or 0) >> 16) & 0xFF, ((self.custom_mode or 0) >> 24) & 0xFF

    def close(self):
        self.stop = True
        self.thread.join(timeout=2)
        self.m.close()


class Person:
    """tmux as a terminal, with a person's pauses between keys."""

    def __init__(self, session, cwd, rng, command=None):
        self.session, self.rng, self.cwd = session, rng, cwd
        # The README's main job unless told otherwise.
        self.command = command or f"{GCS} --sitl --logs {cwd}/logs"
        self.start()

    def start(self):
        subprocess.run([*TMUX, "kill-session", "-t", self.session], capture_output=True)
        subprocess.run([*TMUX, "new-session", "-d", "-s", self.session, "-x", "100", "-y", "30",
                        "-c", str(self.cwd), f"{self.command}; sleep 300"], check=True)

    def start_seen(self):
        """Waits for the TUI's first frame; a pane still blank after 20 s is said, and the
        person starts it once more, as one would in front of a blank terminal."""
        deadline = time.time() + 20
        while time.time() < deadline:
            if self.screen().strip():
                return
            time.sleep(0.3)
        sessions = subprocess.run([*TMUX, "list-sessions"], capture_output=True, text=True)
        print(f"blank terminal after 20 s (sessions: {sessions.stdout!r} {sessions.stderr!r}), "
              "starting gcs --sitl again")
        # A SITL the first gcs may have started runs in its own process group.
        subprocess.run(["pkill", "-f", f"{BIN / 'sim-bridge'} --speedup 1"], capture_output=True)
        time.sleep(1)
        self.start()

    def screen(self):
        return subprocess.run([*TMUX, "capture-pane", "-p", "-t", self.session],
                              capture_output=True, text=True).stdout

    def wait_for(self, text, timeout=30):
        deadline = time.time() + timeout
        while time.time() < deadline:
            s = self.screen()
            if text in s:
                return s
            time.sleep(0.3)
        pane = subprocess.run([*TMUX, "capture-pane", "-p", "-t", self.session], capture_output=True, text=True)
        sessions = subprocess.run([*TMUX, "list-sessions"], capture_output=True, text=True)
        logs = "\n".join(f"{p}:\n{p.read_text()[-1500:]}" for p in sorted((self.cwd / "logs").glob("*.log")))
        raise AssertionError(f"{text!r} never shown:\n{pane.stdout}\ncapture-pane: {pane.stderr}\n"
                             f"sessions: {sessions.stdout} {sessions.stderr}\nlogs:\n{logs}")

    def press(self, *keys):
        """Each key after a pause of 1.5-3 s, as a person reads the screen then acts."""
        for k in keys:
            time.sleep(self.rng.uniform(1.5, 3.0))
            subprocess.run([*TMUX, "send-keys", "-t", self.session, k], check=True)

    def type(self, text):
        """A word typed into a prompt, at typing speed."""
        time.sleep(self.rng.uniform(1.5, 3.0))
        for c in text:
            subprocess.run([*TMUX, "send-keys", "-t", self.session, "-l", c], check=True)
            time.sleep(0.12)

    def close(self):
        subprocess.run([*TMUX, "kill-session", "-t", self.session], capture_output=True)


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is installed by .ci/run")
def test_a_person_flies_the_main_job_from_the_tui(tmp_path):
    # The user's working folder has the project's missions, as in the README.
    shutil.copytree(ROOT / "missions", tmp_path / "missions")
    obs = Observer()
    person = Person("gcs-human", tmp_path, random.Random(8))
    try:
        person.start_seen()
        person.wait_for("DISARMED", 60)
        person.wait_for("Pre-arm OK", 90)
        obs.wait("a heartbeat", lambda o: o.armed is False, 10)

        # Arm by keys; it stays armed at a person's pace and says when it would disarm.
        person.press("a", "y")
        obs.wait("arming", lambda o: o.armed, 10)
        # The battery in the status line can push the reason past 100 columns.
        person.wait_for("DISARMS IN", 5)

        # Take off by keys: `t`, Enter takes MIS_TAKEOFF_ALT (0.4 m).
        person.press("t", "Enter")
        obs.wait("a climb to 0.3 m", lambda o: o.alt_m > 0.3, 20)
        person.wait_for("in air", 10)
        assert all(a for _, a in obs.arm_changes[1:]), f"disarmed on the way: {obs.arm_changes}"

        # Land by keys; the landed vehicle disarms itself after COM_DISARM_LAND.
        person.press("l")
        obs.wait("landing and disarming", lambda o: o.armed is False and o.alt_m < 0.1, 30)
        person.wait_for("DISARMED", 10)

        # The seed mission from the mission screen: load (default path), upload, start.
        person.press("m", "o", "Enter")
        person.wait_for("loaded 3 items", 10)
        person.press("u")
        person.wait_for("uploaded 3 items", 15)
        obs.m.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        obs.wait("the uploaded mission", lambda o: o.mission_count == 3, 5)
        # Disarmed: `s` offers "arm and start the mission" in one confirmation.
        person.press("s")
        person.wait_for("arm and start the mission", 5)
        obs.max_alt_m = 0.0
        person.press("y")
        obs.wait("the mission flying", lambda o: o.armed and o.main_sub() == (PX4_AUTO, PX4_MISSION), 15)
        obs.wait("the mission's 0.4 m hold", lambda o: o.max_alt_m > 0.3, 30)
        obs.wait("the mission landing and disarming", lambda o: o.armed is False and o.alt_m < 0.1, 60)
        person.wait_for("DISARMED", 10)
        assert any("Mission finished" in t for t in obs.texts), obs.texts

        # Change ATT_LQR_R on the parameter screen.
        person.press("p", "/")
        person.type("ATT_LQR_R")
        person.press("Enter")
        person.wait_for("ATT_LQR_R", 5)
        person.press("Enter")
        for _ in range(4):
            subprocess.run([*TMUX, "send-keys", "-t", person.session, "BSpace"], check=True)
        person.type("0.2")
        person.press("Enter")
        person.wait_for("ATT_LQR_R = 0.2 (confirmed", 10)
        obs.m.mav.param_request_read_send(1, 1, b"ATT_LQR_R", -1)
        obs.wait("ATT_LQR_R = 0.2", lambda o: abs(o.params.get("ATT_LQR_R", 0) - 0.2) < 1e-6, 5)

        # The flight logs: L lists the vehicle's ULogs (one per arming, newest selected),
        # Enter downloads it, g plots it; pyulog reads the file the TUI wrote.
        person.press("Escape", "L")
        person.wait_for("Flight logs on the vehicle:", 15)
        screen = person.wait_for(" log(s) on the vehicle", 15)
        person.press("Enter")
        screen = person.wait_for("saved log_", 60)
        name = re.search(r"saved (log_\d+_[\d-]+\.ulg)", screen).group(1)
        person.press("g")
        person.wait_for("plot(s) of", 60)
        from pyulog import ULog
        ulog = ULog(str(tmp_path / name), ["vehicle_attitude"])
        assert len(ulog.get_dataset("vehicle_attitude").data["timestamp"]) > 100
        assert list((tmp_path / name.replace(".ulg", "_plots")).glob("*.svg")), list(tmp_path.iterdir())

        # Quit: the TUI stops the SITL it started.
        person.press("Escape", "q")
        assert_no_more_heartbeats(obs, "after quitting")
    finally:
        person.close()
        obs.close()


def assert_no_more_heartbeats(obs, when):
    """The SITL has stopped: 3 s for it to go, then 4 s without a heartbeat."""
    time.sleep(3)
    with obs.lock:
        obs.armed = None
    time.sleep(4)
    assert obs.armed is None, f"the SITL still sends heartbeats {when}"


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is installed by .ci/run")
def test_closing_the_terminal_stops_the_sitl_it_started(tmp_path):
    """A person closes the terminal (tmux kill-session sends SIGHUP) instead of pressing q:
    the gcs still stops its SITL, which otherwise goes on flying without a ground station."""
    obs = Observer()
    person = Person("gcs-hangup", tmp_path, random.Random(9))
    try:
        person.start_seen()
        person.wait_for("DISARMED", 60)
        obs.wait("the SITL's heartbeat", lambda o: o.armed is not None, 20)
        person.close()
        assert_no_more_heartbeats(obs, "after its terminal closed")
    finally:
        person.close()
        obs.close()
