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
