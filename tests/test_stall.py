"""A stalled autopilot in SITL: SIGSTOP it in flight. sim-bridge's ESCs time out within
0.1 s of wall time and it says so; after SIGCONT the autopilot reports the stall, and the
vehicle stays disarmed. Checked from pymavlink and sim-bridge's own log."""

import os
import re
import signal
import subprocess
import time

from mav import arm, command, connect, mavlink, recv


def autopilot_pid(sim_pid):
    out = subprocess.run(["pgrep", "-P", str(sim_pid), "autopilot"], capture_output=True, text=True)
    pids = out.stdout.split()
    assert len(pids) == 1, f"autopilot child of sim-bridge {sim_pid}: {pids}"
    return int(pids[0])


def test_a_stalled_autopilot_loses_its_motors_and_comes_back_disarmed(sitl):
    s = sitl(speedup="1")
    m = connect()
    try:
        stall_and_resume(s, m)
    finally:
        m.close()


def stall_and_resume(s, m):
    m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    recv(m, "PARAM_VALUE", 5, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.9)

    ap = autopilot_pid(s.proc.pid)
    os.kill(ap, signal.SIGSTOP)
    try:
        deadline = time.time() + 5
        cut = None
        while time.time() < deadline and cut is None:
            cut = re.search(r"no actuator answer for ([0-9.]+) s of wall time: ESCs timed out, motors off",
                            s.log_text())
            time.sleep(0.05)
        assert cut, s.log_text()[-2000:]
        print(f"motors off after {cut.group(1)} s of wall time")
        assert float(cut.group(1)) <= 0.1
        time.sleep(1.5)
    finally:
        os.kill(ap, signal.SIGCONT)

    stalled = recv(m, "STATUSTEXT", 10, cond=lambda t: "Control loop stalled for" in t.text)
    stalled_s = float(re.search(r"stalled for ([0-9.]+) s", stalled.text).group(1))
    assert 1.5 <= stalled_s < 5, stalled.text
    killed = recv(m, "STATUSTEXT", 5, cond=lambda t: "Motors cut" in t.text)
    assert "watchdog" in killed.text, killed.text
    # It stays disarmed, with the motors at the off pulse.
    deadline = time.time() + 3
    while time.time() < deadline:
        hb = recv(m, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    out = recv(m, "SERVO_OUTPUT_RAW", 5)
    assert max(out.servo1_raw, out.servo2_raw, out.servo3_raw, out.servo4_raw) <= 1000
    assert "the autopilot answered again after" in s.log_text()
