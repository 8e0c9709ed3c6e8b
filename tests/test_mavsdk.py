"""The SITL flown with MAVSDK-Python 4 (the native binding): action arm/takeoff/land,
telemetry health, param get/set."""

import asyncio
import math

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mav import command, connect, mavlink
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


async def speed_and_heading():
    async with vehicle() as system:
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 60)
        home = await until(telemetry.subscribe_home(), lambda h: abs(h.latitude_deg) > 0, 10)
        await action.set_takeoff_altitude(2.0)
        await action.arm()
        await action.takeoff()
        await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 1.9, 60)
        # DO_CHANGE_SPEED, then a goto 6 m north: the leg flies at the speed set.
        await action.set_current_speed(1.0)
        north = home.latitude_deg + 6.0 / 111_132.9
        await action.goto_location(north, home.longitude_deg, home.absolute_altitude_m + 2.0, float("nan"))
        top = 0.0
        async for pv in telemetry.subscribe_position_velocity_ned():
            top = max(top, math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s))
            if pv.position.north_m > 5.9 and abs(pv.velocity.north_m_s) < 0.05:
                break
        # CONDITION_YAW, absolute: turn to 90° in place.
        await asyncio.to_thread(_condition_yaw, 90.0)
        att = await until(telemetry.subscribe_attitude_euler(), lambda a: abs(a.yaw_deg - 90.0) < 3.0, 30)
        await action.land()
        await until(telemetry.subscribe_armed(), lambda a: not a, 60)
        return top, att.yaw_deg


def _condition_yaw(deg):
    m = connect("udpin:0.0.0.0:14550")
    try:
        result, texts = command(m, mavlink.MAV_CMD_CONDITION_YAW, deg, 0, 1, 0)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    finally:
        m.close()


def test_mavsdk_set_current_speed_sets_the_goto_speed_and_condition_yaw_turns(sitl):
    sitl(speedup="2")
    top, yaw = asyncio.run(asyncio.wait_for(speed_and_heading(), 180))
    print(f"goto after set_current_speed(1.0): top speed {top:.2f} m/s; CONDITION_YAW 90: heading {yaw:.1f} deg")
    # The default reposition (no speed set) flies 2.5 m/s: 1.0 shows the command took.
    assert abs(top - 1.0) < 0.2, top
