"""The SITL flown with MAVSDK-Python 4 (the native binding): action arm/takeoff/land,
telemetry health, param get/set."""

import asyncio

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk_client import until, vehicle


async def fly():
    async with vehicle() as system:
        action, telemetry, param = ActionAsync(system), TelemetryAsync(system), ParamAsync(system)

        health = await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 60)
        assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
        assert health.is_magnetometer_calibration_ok and health.is_local_position_ok

        assert await param.get_param_float("ATT_LQR_R") == pytest.approx(0.1)
        await param.set_param_float("ATT_LQR_Q_RATE", 0.06)
        assert await param.get_param_float("ATT_LQR_Q_RATE") == pytest.approx(0.06)
        with pytest.raises(ParamError):
            await param.set_param_float("ATT_LQR_R", -5.0)
        assert await param.get_param_float("ATT_LQR_R") == pytest.approx(0.1)
        assert await param.get_param_int("COM_RC_REQ") == 1

        with pytest.raises(ActionError):
            await action.takeoff()  # disarmed: refused with the vehicle's reason
        await action.set_takeoff_altitude(1.0)
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(1.0)
        await action.arm()
        await until(telemetry.subscribe_armed(), lambda a: a, 10)
        await action.takeoff()
        await until(telemetry.subscribe_in_air(), lambda a: a, 30)
        pos = await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 0.95, 60)
        assert pos.relative_altitude_m < 1.1
        await action.land()
        await until(telemetry.subscribe_in_air(), lambda a: not a, 60)
        await until(telemetry.subscribe_armed(), lambda a: not a, 30)


def test_mavsdk_arm_takeoff_land_and_params(sitl):
    sitl(speedup="1")
    asyncio.run(asyncio.wait_for(fly(), 240))
