"""MAVSDK's Telemetry plugin topic by topic on the ground: each delivers a plausible value
within a few seconds (odometry and altitude once their rates are set); the vehicle names
a message it cannot send."""

import asyncio
import math

from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode, LandedState

from mav import command, connect, mavlink
from mavsdk_client import until, vehicle

WITHIN_S = 5


async def topics():
    async with vehicle() as system:
        t = TelemetryAsync(system)
        got = {}

        async def first(name, sub, cond, timeout=WITHIN_S):
            got[name] = await until(sub, cond, timeout)
            print(f"{name}: {got[name]}")

        # Health waits for the estimate and home; everything after it within WITHIN_S.
        await first("health", t.subscribe_health(), lambda h: h.is_home_position_ok, 60)
        home = None
        await first("home", t.subscribe_home(), lambda h: abs(h.latitude_deg) > 0)
        home = got["home"]
        await first("position", t.subscribe_position(),
                    lambda p: abs(p.latitude_deg - home.latitude_deg) < 1e-5
                    and abs(p.longitude_deg - home.longitude_deg) < 1e-5 and abs(p.relative_altitude_m) < 0.5)
        await first("attitude_quaternion", t.subscribe_attitude_quaternion(),
                    lambda q: abs(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z - 1) < 1e-3)
        await first("attitude_euler", t.subscribe_attitude_euler(),
                    lambda e: abs(e.roll_deg) < 5 and abs(e.pitch_deg) < 5)
        await first("velocity_ned", t.subscribe_velocity_ned(),
                    lambda v: math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.3)
        await first("battery", t.subscribe_battery(), lambda b: True)
        await first("flight_mode", t.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        await first("landed_state", t.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND)
        await first("gps_info", t.subscribe_gps_info(), lambda g: g.num_satellites > 0)
        await first("rc_status", t.subscribe_rc_status(), lambda r: r.is_available)
        await first("distance_sensor", t.subscribe_distance_sensor(),
                    lambda d: 0 <= d.current_distance_m < 0.5)
        await t.set_rate_odometry(10.0)
        await first("odometry", t.subscribe_odometry(),
                    lambda o: abs(o.position_body.z_m) < 0.5 and math.isnan(o.pose_covariance.covariance_matrix[0]))
        await t.set_rate_altitude(5.0)
        await first("altitude", t.subscribe_altitude(),
                    lambda a: abs(a.altitude_amsl_m - home.absolute_altitude_m) < 0.5 and abs(a.altitude_relative_m) < 0.5)
        # A message it cannot send is refused by name; MAVSDK shows that as status_text.
        texts = asyncio.ensure_future(until(t.subscribe_status_text(), lambda s: "9999" in s.text, WITHIN_S))
        m = await asyncio.to_thread(connect, "udpin:0.0.0.0:14550")
        try:
            result, said = await asyncio.to_thread(command, m, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999)
        finally:
            m.close()
        assert result == mavlink.MAV_RESULT_UNSUPPORTED, (result, said)
        got["status_text"] = await texts
        print(f"status_text: {got['status_text']}")
        assert "UNSUPPORTED" in got["status_text"].text
        return got


def test_every_telemetry_topic_delivers_a_plausible_value_on_the_ground(sitl):
    sitl(speedup="2")
    got = asyncio.run(asyncio.wait_for(topics(), 120))
    print("received:", sorted(got))
