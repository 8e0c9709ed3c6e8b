import gc

import pytest
from pymavlink import mavutil

from sitl import Sitl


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
