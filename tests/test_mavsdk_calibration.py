"""MAVSDK's unmodified Calibration plugin on a never-calibrated SITL (sim-bridge
--uncalibrated turns the vehicle through the motions itself): health first says the
sensors are uncalibrated, accelerometer and magnetometer calibrations complete with
progress reaching 1.0, and health then says calibrated."""

import asyncio
import time

from mavsdk.asyncio.plugins.calibration import CalibrationAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk_client import until, vehicle



async def calibrate(name, run):
    """Runs one calibration to its end: (seconds, progress values, instruction texts)."""
    t0 = time.monotonic()
    progress, texts = [], []
    async for result, data in run():
        if data.has_progress:
            progress.append(data.progress)
        if data.has_status_text:
            texts.append(data.status_text)
    took = time.monotonic() - t0
    print(f"{name}: {took:.1f} s, {len(progress)} progress updates, last {progress[-1:]}, "
          f"{len(texts)} instructions {texts[:4]}")
    return took, progress, texts


async def calibrate_with_mavsdk():
    async with vehicle() as system:
        telemetry, cal = TelemetryAsync(system), CalibrationAsync(system)

        health = await until(telemetry.subscribe_health(), lambda h: True, 20)
        print("before:", health)
        assert not health.is_accelerometer_calibration_ok, health
        assert not health.is_magnetometer_calibration_ok, health
        assert not health.is_gyrometer_calibration_ok, health
        assert not health.is_armable, health

        results = {}
        for name, run in (("gyro", cal.calibrate_gyro), ("accel", cal.calibrate_accelerometer),
                          ("mag", cal.calibrate_magnetometer)):
            took, progress, texts = await calibrate(name, run)
            assert progress and progress[-1] == 1.0, (name, progress[-5:])
            # Progress never goes back (a bar that jumps back confuses a person).
            assert all(a <= b for a, b in zip(progress, progress[1:])), f"{name}: {progress}"
            results[name] = (took, progress, texts)
        accel_texts = results["accel"][2]
        assert any("orientation detected" in t for t in accel_texts), accel_texts
        assert any("side done, rotate to a different side" in t for t in accel_texts), accel_texts

        health = await until(telemetry.subscribe_health(),
                             lambda h: h.is_accelerometer_calibration_ok and h.is_magnetometer_calibration_ok, 10)
        print("after:", health)
        assert health.is_gyrometer_calibration_ok
        return results


def test_mavsdk_calibrates_accelerometer_and_magnetometer_of_a_new_vehicle(sitl):
    # Speed-up 2: the accel and mag calibrations take longer than MAVSDK's 10 s in wall time.
    sitl(speedup="2", params_text="COM_DISARM_PRFLT = 0.0\n", extra=["--uncalibrated"])
    asyncio.run(asyncio.wait_for(calibrate_with_mavsdk(), 240))
