"""MAVSDK-Python as the tests drive it: one ground-station connection to the vehicle, and
the first value of a telemetry stream that satisfies a condition."""

import asyncio
import contextlib


@contextlib.asynccontextmanager
async def vehicle(port=14540):
    """The autopilot MAVSDK finds on UDP `port` (the SITL's API port by default)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await mavsdk.first_autopilot(timeout_s=30.0)
        assert system is not None, f"MAVSDK found no autopilot on {port}"
        yield system


async def until(aiter, cond, timeout):
    """The first item of `aiter` for which `cond` holds, within `timeout` s."""
    async def first():
        async for v in aiter:
            if cond(v):
                return v
    return await asyncio.wait_for(first(), timeout)
