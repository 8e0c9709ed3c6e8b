"""The SITL driven by MAVProxy: parameter download and arming."""

import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

from mav import connect, mavlink, recv, wait_armable

VENV_BIN = Path(__file__).resolve().parent.parent / ".venv" / "bin"


def test_mavproxy_downloads_params_and_arms(sitl):
    sitl(speedup="1")
    # Our own observer on the API port; MAVProxy takes the ground-station port.
    api = connect("udpin:0.0.0.0:14540")
    wait_armable(api)
    state = tempfile.mkdtemp(prefix="mavproxy-")
    out = open(Path(state) / "out.txt", "w")
    proc = subprocess.Popen(
        [str(VENV_BIN / "mavproxy.py"), "--master=udpin:0.0.0.0:14550", "--state-basedir", state,
         "--target-system=1", "--target-component=1", "--source-system=255", "--default-modules=cmdlong,param,mode,arm,misc"],
        stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, cwd=state,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        def send(line):
            proc.stdin.write(line + "\n")
            proc.stdin.flush()

        def output():
            out.flush()
            return (Path(state) / "out.txt").read_text()

        deadline = time.time() + 30
        while "Received" not in output() or "parameters" not in output():
            assert time.time() < deadline, output()[-3000:]
            time.sleep(0.5)
        send("param show ATT_LQR_R")
        deadline = time.time() + 10
        while "ATT_LQR_R" not in output().split("param show ATT_LQR_R")[-1]:
            assert time.time() < deadline, output()[-3000:]
            time.sleep(0.2)
        shown = re.findall(r"ATT_LQR_R\s+([0-9.]+)", output())
        assert shown and abs(float(shown[-1]) - 0.1) < 1e-6, output()[-2000:]
        count = re.search(r"Received (\d+) parameters", output())
        assert count and int(count.group(1)) == len(re.findall(r"^\S+\s", (Path(state) / "mav.parm").read_text(), re.M))
        send("arm throttle")
        hb = recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
        send("disarm")
        recv(api, "HEARTBEAT", 15, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        out.close()
