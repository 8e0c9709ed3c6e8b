"""The gcs binary against the SITL: every subcommand, a .tlog read back by pymavlink,
and the terminal UI driven in a real terminal through tmux."""

import json
import os
import shutil
import subprocess
import time

import pytest
from pymavlink import mavutil

from sitl import BIN, ROOT

# A tmux server of our own: another tmux on this machine (another test run, in another
# network namespace) must not host our sessions.
TMUX = ["tmux", "-L", f"quadpilot-gcs-{os.getpid()}"]

GCS = str(BIN / "gcs")


def gcs(*args, timeout=60, check=None):
    out = subprocess.run([GCS, *args], capture_output=True, text=True, timeout=timeout)
    if check is not None:
        assert (out.returncode == 0) == check, (args, out.returncode, out.stdout, out.stderr)
    return out


def until_ok(*args, timeout=60):
    deadline = time.time() + timeout
    while True:
        out = gcs(*args)
        if out.returncode == 0 or time.time() > deadline:
            return out
        time.sleep(0.5)


def test_no_vehicle_is_reported_quickly():
    start = time.time()
    out = gcs("status", "--wait", "2", "--connect", "udpin:127.0.0.1:14999")
    assert out.returncode != 0 and time.time() - start < 6
    assert "no vehicle" in (out.stdout + out.stderr).lower(), out


# A landed, armed vehicle disarms after COM_DISARM_LAND, and one that never took off after
# COM_DISARM_PRFLT (10 s: two seconds of a loaded machine at speed-up 5 between `arm` and
# `status`); keep it armed long enough to look.
LINGER = "COM_DISARM_LAND = 20.0\nCOM_DISARM_PRFLT = 60.0\n"


def test_every_subcommand(sitl, tmp_path):
    sitl(speedup="5", params_text=LINGER)
    out = gcs("status", check=True)
    assert "DISARMED" in out.stdout
    status = json.loads(gcs("status", "--json", check=True).stdout.strip().splitlines()[-1])
    assert status["armed"] is False

    listing = gcs("param", "list", check=True).stdout
    assert "ATT_LQR_R" in listing and "MIS_TAKEOFF_ALT" in listing
    assert "0.1" in gcs("param", "get", "ATT_LQR_R", check=True).stdout
    refused = gcs("param", "set", "ATT_LQR_R", "-5", check=False)
    assert "range" in (refused.stdout + refused.stderr), refused
    forced = gcs("param", "set", "ATT_LQR_R", "-5", "--force", check=False)
    assert "refused" in (forced.stdout + forced.stderr).lower(), forced
    gcs("param", "set", "ATT_LQR_R", "0.2", check=True)
    saved = tmp_path / "p.toml"
    gcs("param", "save", str(saved), check=True)
    assert "ATT_LQR_R = 0.2" in saved.read_text()
    gcs("param", "diff", str(saved), check=True)
    saved.write_text(saved.read_text().replace("MIS_TAKEOFF_ALT = 0.4", "MIS_TAKEOFF_ALT = 0.5"))
    assert gcs("param", "diff", str(saved)).returncode == 1
    gcs("param", "load", str(saved), check=True)
    assert "0.5" in gcs("param", "get", "MIS_TAKEOFF_ALT", check=True).stdout

    gcs("mission", "upload", str(ROOT / "missions" / "seed-hover.toml"), check=True)
    down = tmp_path / "down.toml"
    gcs("mission", "download", str(down), check=True)
    assert down.read_text().count("[[items]]") == 3 and "takeoff" in down.read_text()
    gcs("mission", "clear", check=True)
    assert gcs("mission", "start").returncode != 0  # nothing to start

    assert until_ok("arm").returncode == 0
    assert "ARMED" in gcs("status", check=True).stdout.replace("DISARMED", "")
    gcs("disarm", check=True)
    assert until_ok("arm").returncode == 0
    gcs("takeoff", "1.0", check=True)
    time.sleep(2)
    gcs("land", check=True)
    assert gcs("kill").returncode != 0  # needs --yes
    gcs("kill", "--yes", check=True)
    assert "DISARMED" in gcs("status", check=True).stdout


def test_fly_seed_mission_and_read_its_tlog(sitl, tmp_path):
    sitl(speedup="5")
    tlog = tmp_path / "flight.tlog"
    out = gcs("fly", str(ROOT / "missions" / "seed-hover.toml"), "--tlog", str(tlog), timeout=180, check=True)
    text = out.stdout + out.stderr
    assert "touchdown" in text.lower(), text
    log = mavutil.mavlink_connection(str(tlog))
    types, count = set(), 0
    while (msg := log.recv_match()) is not None:
        types.add(msg.get_type())
        count += 1
    assert count > 50 and {"HEARTBEAT", "LOCAL_POSITION_NED", "MISSION_ITEM_REACHED"} <= types, types


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is installed by .ci/run")
def test_tui_arms_and_opens_the_parameter_screen(sitl, tmp_path):
    sitl(speedup="2", params_text=LINGER)
    session = "gcs-test"
    subprocess.run([*TMUX, "kill-session", "-t", session], capture_output=True)
    subprocess.run([*TMUX, "new-session", "-d", "-s", session, "-x", "80", "-y", "24",
                    f"{GCS} --logs {tmp_path}"], check=True)

    def screen():
        return subprocess.run([*TMUX, "capture-pane", "-p", "-t", session], capture_output=True, text=True).stdout

    def wait_for(text, timeout=30):
        deadline = time.time() + timeout
        while time.time() < deadline:
            s = screen()
            if text in s:
                return s
            time.sleep(0.3)
        raise AssertionError(f"{text!r} never shown:\n{screen()}")

    def keys(*k):
        subprocess.run([*TMUX, "send-keys", "-t", session, *k], check=True)

    try:
        wait_for("DISARMED")
        deadline = time.time() + 40
        while "DISARMED" in screen() and time.time() < deadline:
            keys("a")
            time.sleep(0.3)
            keys("y")
            time.sleep(1.0)
        assert "ARMED" in screen().replace("DISARMED", ""), screen()
        keys("p")
        wait_for("ATT_LQR_R")
        keys("q")
        time.sleep(1)
    finally:
        subprocess.run([*TMUX, "kill-session", "-t", session], capture_output=True)


def test_ctrl_c_during_fly_commands_hold_and_a_second_exits_leaving_it(sitl):
    import signal
    import threading

    import mav

    sitl(speedup="1")
    obs = mav.connect("udpin:0.0.0.0:14540", timeout=30)
    proc = subprocess.Popen([GCS, "fly", str(ROOT / "missions" / "seed-hover.toml")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err = []
    threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True).start()

    def mode(hb):
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF

    try:
        mav.recv(obs, "LOCAL_POSITION_NED", 60, cond=lambda p: -p.z > 0.25, heartbeat=False)
        proc.send_signal(signal.SIGINT)
        deadline = time.time() + 10
        while not any("commanded Hold" in line for line in err) and time.time() < deadline:
            time.sleep(0.1)
        assert any("commanded Hold (set mode: ACCEPTED)" in line for line in err), err
        hb = mav.recv(obs, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1 and mode(h) == (4, 3),
                      heartbeat=False)
        assert hb.base_mode & mav.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # The seed mission alone would have landed by now (2 s hold); Hold keeps it up.
        time.sleep(5)
        p = mav.recv(obs, "LOCAL_POSITION_NED", 5, heartbeat=False)
        assert -p.z > 0.25, f"came down to {-p.z:.2f} m in Hold"
        assert proc.poll() is None, "the first Ctrl-C must not exit"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 130
        time.sleep(0.5)
        assert any("second Ctrl-C: exiting; the vehicle is left as it is: ARMED, Hold" in line
                   for line in err), err
        hb = mav.recv(obs, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1, heartbeat=False)
        assert hb.base_mode & mav.mavlink.MAV_MODE_FLAG_SAFETY_ARMED and mode(hb) == (4, 3)
    finally:
        if proc.poll() is None:
            proc.kill()
