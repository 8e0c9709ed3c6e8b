"""Bring-up from the TUI's set-up screen at a person's pace: a vehicle that has never been
calibrated (sim-bridge --uncalibrated), the plain `gcs` in a terminal, keys 1.5-3 s apart.
The person calibrates gyro, level, accelerometer and magnetometer (the simulator turns the
vehicle as the [cal] texts ask), answers the ESC prompt no, then yes with the battery in
(refused), then unplugs it and plugs it in when asked (done), and cancels an RC calibration.
Every outcome is checked from a second client (pymavlink on 14540): the [cal] texts, the
CAL_*_ID parameters, and the pre-arm bit that the calibrations unlock."""

import random
import re
import shutil
import time

import pytest

from test_tui_human import GCS, Observer, Person

class SetupObserver(Observer):
    """The observer, asked for parameters too."""

    def said(self, text):
        with self.lock:
            return any(text in t for t in self.texts)

    def param(self, name, timeout=10.0):
        """PARAM_REQUEST_READ from this client; the PARAM_VALUE its thread reads."""
        with self.lock:
            self.params.pop(name, None)
        deadline = time.time() + timeout
        while time.time() < deadline:
            self.m.mav.param_request_read_send(1, 1, name.encode(), -1)
            t = time.time() + 1.0
            while time.time() < t:
                with self.lock:
                    if name in self.params:
                        return self.params[name]
                time.sleep(0.05)
        raise AssertionError(f"no PARAM_VALUE for {name}")


def row_line(screen, row):
    return next((ln for ln in screen.splitlines() if row in ln), "")


def wait_row(person, row, seconds):
    """The set-up row once its gauge says done or failed, as a person watches it."""
    deadline = time.time() + seconds
    while time.time() < deadline:
        line = row_line(person.screen(), row)
        if "100 % done" in line or "failed" in line:
            return line
        time.sleep(0.5)
    return line


@pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is installed by .ci/run")
def test_a_person_calibrates_a_new_vehicle_from_the_setup_screen(sitl, tmp_path):
    # 3x: the magnetometer's 90 s turn takes 30 s; the person's pauses stay wall time.
    sim = sitl(speedup="3", extra=["--uncalibrated"])
    obs = SetupObserver()
    person = Person("gcs-setup", tmp_path, random.Random(11), command=f"{GCS} --logs {tmp_path}/logs")
    try:
        person.start_seen()
        person.wait_for("DISARMED", 60)
        obs.wait("the pre-arm refusal", lambda o: o.prearm_ok is False, 30)
        for name in ("CAL_GYRO_ID", "CAL_ACC_ID", "CAL_MAG_ID"):
            assert obs.param(name) == 0, name

        person.press("S")
        person.wait_for("Set-up: calibrations", 10)
        # One after the other, in PX4's order, each waited for on the screen as a person
        # watches the gauge, and confirmed from the second client.
        for key, name, row, seconds in [("1", "gyro", "1 Gyro", 30), ("3", "level", "3 Level", 30),
                                        ("2", "accel", "2 Accelerometer", 90),
                                        ("4", "mag", "4 Magnetometer", 120)]:
            person.press(key)
            obs.wait(f"[cal] calibration started: 2 {name}",
                     lambda o: any(t == f"[cal] calibration started: 2 {name}" for t in o.texts), 15)
            line = wait_row(person, row, seconds)
            assert "100 % done" in line, (name, line, person.screen(), obs.texts[-10:])
            assert obs.said(f"[cal] calibration done: {name}"), (name, obs.texts[-10:])
            print(f"{name}: {line.strip()}")
        # The accelerometer's six sides were asked for and seen, as QGC's screen shows them.
        assert sum("orientation detected" in t for t in obs.texts) >= 6, obs.texts
        for name in ("CAL_GYRO_ID", "CAL_ACC_ID", "CAL_MAG_ID"):
            assert obs.param(name) != 0, name
        # The calibrations were what pre-arm lacked.
        obs.wait("the pre-arm pass", lambda o: o.prearm_ok is True, 30)

        # ESC calibration asks first: "n" starts nothing.
        person.press("6")
        person.wait_for("propellers OFF and battery UNPLUGGED? y/n", 10)
        person.press("n")
        time.sleep(3)
        assert not obs.said("[cal] calibration started: 2 esc"), obs.texts[-10:]
        # "y" with the battery still plugged in: refused, and the row says why.
        person.press("6")
        person.wait_for("propellers OFF and battery UNPLUGGED? y/n", 10)
        person.press("y")
        obs.wait("the refusal", lambda o: o.said("[cal] calibration failed: Disconnect battery"), 15)
        line = row_line(person.wait_for("failed", 10), "6 ESC")
        assert "failed" in line, line
        # The transmitter's switch to kill (the ESC sequence drives the motor outputs, which
        # the switch at ARM refuses), the battery unplugged, then plugged in when the screen
        # asks: maximum, then minimum, stored.
        sim.fault("rc kill")
        sim.fault("battery disconnect")
        time.sleep(2)
        person.press("6")
        person.wait_for("propellers OFF and battery UNPLUGGED? y/n", 10)
        person.press("y")
        person.wait_for("[cal] Connect battery now", 15)
        time.sleep(2)
        sim.fault("battery connect")
        line = wait_row(person, "6 ESC", 30)
        assert "100 % done" in line, (line, obs.texts[-10:])
        assert obs.said("[cal] calibration done: esc")
        assert re.findall(r"s: (ESCs: .*)", sim.log_text())[-2:] == [
            "ESCs: powered up at 2000 us: calibration mode, maximum stored (beep)",
            "ESCs: minimum 1000 us stored: range 1000-2000 us (beep beep)",
        ], sim.log_text()[-2000:]
        # The RC calibration waits for the sticks; "x" cancels it.
        person.press("5")
        obs.wait("the RC calibration's start", lambda o: o.said("[cal] calibration started: 2 rc"), 15)
        person.press("x")
        obs.wait("the cancel", lambda o: o.said("[cal] calibration cancelled"), 15)
        line = row_line(person.wait_for("cancelled", 10), "5 RC")
        assert "cancelled" in line, line
        # The cancel touched nothing the sensor calibrations wrote.
        assert obs.param("CAL_GYRO_ID") != 0
        person.press("Escape")
        person.wait_for("DISARMED", 10)
    finally:
        person.close()
        obs.close()
