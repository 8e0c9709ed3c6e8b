"""The `pi` board (`sim-bridge --board pi`): the Pi backend's drivers, PCA9685 board, pulse
decoders, watchdog and loop on emulated chips. The seed mission flies to the `sim` board's
figures, and each fault of the emulated board reaches the driver, is named by the vehicle
in a STATUSTEXT and ends in the Pi's failsafe, as a pymavlink client sees it."""

import re
import subprocess
import time

import pytest
from pymavlink import mavutil

from mav import arm, armed, command, connect, recv, set_param
from sitl import BIN, ROOT

mavlink = mavutil.mavlink
PI = ("--board", "pi")


def test_the_seed_mission_flies_on_the_pi_board(tmp_path):
    out = subprocess.run([str(BIN / "sim-bridge"), *PI, "--mission", str(ROOT / "missions" / "seed-hover.toml"),
                          "--speedup", "max", "--params", str(tmp_path / "p.toml")],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "pi board (emulated): MPU-9250 at 0x68, PCA9685 at 0x40, INA219 at 0x41" in out.stderr, out.stderr
    m = re.search(r"mission complete: .*hold max error ([0-9.]+) m, touchdown ([0-9.]+) m/s", out.stdout)
    assert m, out.stdout + out.stderr
    hold, touchdown = float(m.group(1)), float(m.group(2))
    print(f"pi board: hold {hold:.4f} m, touchdown {touchdown:.3f} m/s")
    # Seeds 1-10 measured 0.54-1.06 cm over two runs (1.29-2.23 cm before the climb's drag
    # feed-forward and the ground readings at and below zero); the sim board's 1.5 cm bounds it.
    assert hold <= 0.015, hold
    assert touchdown < 0.3, touchdown
    # The LIDAR-Lite's ground reading is taken off (its pulses under 2 cm would be noise).
    assert "SENS_LIDAR_OFF = 0.05" in (tmp_path / "p.toml").read_text()


def hovering_on_the_pi_board(sitl):
    s = sitl(speedup="2", extra=PI)
    m = connect()
    set_param(m, "MIS_TAKEOFF_ALT", 1.0)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.95)
    return s, m


def texts_until(m, done, timeout=10.0):
    """Every STATUSTEXT until `done(texts)` holds."""
    texts = []
    deadline = time.time() + timeout
    while time.time() < deadline and not done(texts):
        t = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if t is not None:
            texts.append(t.text)
    assert done(texts), texts
    return texts


@pytest.mark.parametrize("fault, named, reason", [
    ("bus imu nack", "IMU MPU-9250 at 0x68: I2C NACK", "IMU stopped answering"),
    ("bus imu stuck", "IMU MPU-9250 at 0x68: data stuck", "IMU stopped answering"),
    ("lidar silent", "LIDAR-Lite on GPIO 7: no PWM edges", "LIDAR stopped answering"),
])
def test_a_sensor_fault_is_named_and_cuts_the_motors(sitl, fault, named, reason):
    s, m = hovering_on_the_pi_board(sitl)
    s.fault(fault)
    texts = texts_until(m, lambda ts: any(named in t for t in ts) and any("Motors cut" in t for t in ts))
    cut = next(t for t in texts if "Motors cut" in t)
    assert reason in cut, texts
    # The off pulse on every output, and disarmed.
    recv(m, "SERVO_OUTPUT_RAW", 5,
         cond=lambda o: max(o.servo1_raw, o.servo2_raw, o.servo3_raw, o.servo4_raw) <= 1000)
    assert not armed(m)
    assert "emulated board: " in s.log_text()


def test_a_pca9685_that_stops_acknowledging_is_switched_off_through_oe(sitl):
    s, m = hovering_on_the_pi_board(sitl)
    s.fault("bus pwm nack")
    texts_until(m, lambda ts: any("PCA9685 at 0x40: I2C NACK" in t for t in ts)
                and any("PCA9685: no ACK, outputs off through OE" in t for t in ts))
    # As on the Pi, motor writes failing for LOOP_WDOG_T end the flight process.
    deadline = time.time() + 10
    while time.time() < deadline and s.proc.poll() is None:
        time.sleep(0.1)
    log = s.log_text()
    assert s.proc.poll() is not None, log
    assert "PCA9685 on I2C bus 1 address 0x40: write LEDn pulse widths failed" in log, log


def test_an_ina219_that_stops_acknowledging_is_named_and_the_monitor_goes_stale(sitl):
    s, m = hovering_on_the_pi_board(sitl)
    # The INA219's reading of the 3S pack reached the vehicle before the fault.
    assert recv(m, "SYS_STATUS", 5).voltage_battery > 10000
    s.fault("bus power nack")
    texts = texts_until(m, lambda ts: any("INA219 at 0x41: I2C NACK, battery unmeasured" in t for t in ts)
                        and any("Power monitor stale" in t for t in ts))
    # Still flying: the report's rules cut the motors for the IMU, LIDAR and receiver only.
    assert armed(m), texts
