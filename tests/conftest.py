import ctypes
import gc
import os
import subprocess
import tempfile

import pytest
from pymavlink import mavutil

from sitl import Sitl

CLONE_NEWNET = 0x40000000


def own_network_namespace():
    """Under pytest-xdist (`-n 2`) each worker gets a network namespace of its own, loopback
    only, as the whole run gets from `unshare -n`: every test keeps PX4's fixed ports
    (14550, 14540, 18570, 4560) and the instances it starts never meet another worker's.
    tmux's server socket is a file, so each worker gets its own tmux folder too."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        raise RuntimeError(f"pytest -n: cannot make worker {worker} its own network namespace "
                           f"({os.strerror(ctypes.get_errno())}): run as root, or without -n")
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    os.environ["TMUX_TMPDIR"] = tempfile.mkdtemp(prefix=f"tmux-{worker}-")


own_network_namespace()


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "serial: asserts a speed-up, so scripts/test runs it after the parallel "
        "workers, alone on the cores")


@pytest.fixture
def sitl():
    runs = []

    def start(**kw):
        s = Sitl(**kw)
        runs.append(s)
        return s

    yield start
    for s in runs:
        s.stop()


@pytest.fixture(autouse=True)
def close_mavlink_connections(monkeypatch):
    """Closes every pymavlink connection the test opened. They sit in reference cycles, and a
    failed test's traceback keeps its locals alive: its socket stays bound to 14550 (with
    SO_REUSEADDR, so other pymavlink sockets still bind, but the gcs does not: "cannot open
    udpin:0.0.0.0:14550: Address already in use")."""
    opened = []
    real = mavutil.mavlink_connection

    def tracked(*args, **kw):
        conn = real(*args, **kw)
        opened.append(conn)
        return conn

    monkeypatch.setattr(mavutil, "mavlink_connection", tracked)
    yield
    for conn in opened:
        try:
            conn.close()
        except OSError:
            pass
    opened.clear()
    gc.collect()
