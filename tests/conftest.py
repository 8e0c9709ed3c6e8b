import gc

import pytest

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
def free_leaked_sockets():
    """pymavlink connections sit in reference cycles: until the collector runs, a finished
    test's socket stays bound (with SO_REUSEADDR, so other pymavlink sockets still bind,
    but the gcs does not: "cannot open udpin:0.0.0.0:14550: Address already in use")."""
    yield
    gc.collect()
