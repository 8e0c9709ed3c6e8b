"""Starts and stops the SITL (sim-bridge, which starts the autopilot) for the tests."""

import os
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(os.environ.get("SITL_BIN_DIR", ROOT / "target" / "release"))


class Sitl:
    """One SITL run with its own parameter file; faults go to its standard input."""

    def __init__(self, speedup="5", extra=(), params_text=None, dir=None, instance=0):
        # `dir`: a stopped run's directory, to start again with the files it left.
        self.instance = instance
        self.dir = Path(dir) if dir is not None else Path(tempfile.mkdtemp(prefix="sitl-"))
        self.params = self.dir / "params.toml"
        if params_text is not None:
            self.params.write_text(params_text)
        self.log_path = self.dir / "sim-bridge.log"
        self.log = open(self.log_path, "a")
        self.proc = subprocess.Popen(
            [str(BIN / "sim-bridge"), "--instance", str(instance), "--speedup", str(speedup),
             "--params", str(self.params), *extra],
            stdin=subprocess.PIPE,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=self.dir,
            # Its own process group, so that stop() can wait for the autopilot it starts.
            start_new_session=True,
        )

    def ports(self):
        """This instance's layout (PX4's `-i N`): system id and the UDP ports to listen on."""
        return ports(self.instance)

    def fault(self, line):
        """Types a fault command on sim-bridge's standard input."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def log_text(self):
        self.log.flush()
        return self.log_path.read_text()

    def fault_time(self, name, timeout=10.0):
        """Simulated time, s, at which sim-bridge applied a fault (from its log)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            m = re.search(r"t=([0-9.]+) s: " + re.escape(name), self.log_text())
            if m:
                return float(m.group(1))
            time.sleep(0.05)
        raise AssertionError(f"sim-bridge never applied {name}; log:\n{self.log_text()}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        # The autopilot ends its log and exits when sim-bridge's socket closes. Until it has,
        # it still sends to 14550, and the next test's commands would answer to it.
        stop_group(self.proc.pid)
        self.log.close()


def ports(instance=0):
    """PX4's multi-vehicle layout: system id N + 1; the vehicle's ports 18570 + N (ground,
    pushing to 14550, shared by all) and 14580 + N (API, pushing to 14540 + N)."""
    return {"sysid": instance + 1, "gcs": 14550, "api": 14540 + instance,
            "vehicle_gcs": 18570 + instance, "vehicle_api": 14580 + instance}


def group_alive(pgid):
    """Whether a process other than a zombie is left in process group `pgid`."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            return True
    return False


def stop_group(pgid, timeout=5.0):
    """Waits for the group to exit by itself, then kills what is left."""
    deadline = time.time() + timeout
    while group_alive(pgid) and time.time() < deadline:
        time.sleep(0.05)
    if group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
