"""Two SITLs side by side (`sim-bridge --instance N`, PX4's `-i N`): each vehicle on its own
API port with its own system id, both heard by one ground station on 14550, and each
commanded on its own without moving the other."""

import asyncio
import json
import subprocess
import time

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink import mavutil

from mav import big_receive_buffer, connect, gcs_heartbeat, mavlink, recv, take_off_to, wait_armable
from mavsdk_client import until, vehicle
from sitl import BIN, ports


def ground_station():
    """An independent pymavlink client on 14550, where every instance pushes."""
    m = mavutil.mavlink_connection("udpin:0.0.0.0:14550", source_system=255, source_component=190)
    big_receive_buffer(m)
    return m


def watch(m, seconds, until_cond=None):
    """{sysid: {"armed": last armed bit, "up_m": last altitude}} heard within `seconds` (or
    until `until_cond(state)` holds), with our ground-station heartbeat going meanwhile."""
    state = {}
    deadline = time.time() + seconds
    last_hb = 0.0
    while time.time() < deadline:
        if time.time() - last_hb > 0.5:
            gcs_heartbeat(m)
            last_hb = time.time()
        msg = m.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.2)
        if msg is None or msg.get_srcComponent() != 1:
            continue
        s = state.setdefault(msg.get_srcSystem(), {"armed": None, "up_m": 0.0})
        if msg.get_type() == "HEARTBEAT":
            s["armed"] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        else:
            s["up_m"] = -msg.z
        if until_cond is not None and until_cond(state):
            break
    return state


def sources(m, seconds):
    """The system ids heard on connection `m` within `seconds`."""
    seen = set()
    deadline = time.time() + seconds
    while time.time() < deadline:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is not None and msg.get_type() != "BAD_DATA":
            seen.add(msg.get_srcSystem())
    return seen


def test_layout_is_px4s():
    assert ports(0) == {"sysid": 1, "gcs": 14550, "api": 14540, "vehicle_gcs": 18570, "vehicle_api": 14580}
    assert ports(1) == {"sysid": 2, "gcs": 14550, "api": 14541, "vehicle_gcs": 18571, "vehicle_api": 14581}


def test_two_instances_fly_side_by_side(sitl):
    first, second = sitl(instance=0), sitl(instance=1)
    gs = ground_station()
    heard = watch(gs, 30, until_cond=lambda s: {1, 2} <= set(s))
    assert {1, 2} <= set(heard), f"14550 heard only {sorted(heard)}"

    # Each API port carries its own vehicle only.
    api1 = connect(f"udpin:0.0.0.0:{first.ports()['api']}", sysid=1)
    api2 = connect(f"udpin:0.0.0.0:{second.ports()['api']}", sysid=2)
    assert sources(api1, 1.0) == {1}
    assert sources(api2, 1.0) == {2}

    # A command addressed to system 2 that reaches vehicle 1's port is not for vehicle 1.
    wait_armable(api1)
    for _ in range(3):
        api1.mav.command_long_send(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    seen = watch(gs, 1.5)
    assert seen[1]["armed"] is False and seen[2]["armed"] is False, seen

    take_off_to(api2, 1.0)
    seen = watch(gs, 60, until_cond=lambda s: s.get(2, {}).get("up_m", 0) > 0.9)
    assert seen[2]["up_m"] > 0.9 and seen[2]["armed"], seen
    # Meanwhile vehicle 1, heard on the same port, stays disarmed on the ground.
    seen = watch(gs, 3)
    assert seen[1]["armed"] is False and seen[1]["up_m"] < 0.1, seen
    assert seen[2]["armed"] and seen[2]["up_m"] > 0.9, seen


async def take_off_with_mavsdk(port, armed_before):
    """MAVSDK on UDP `port`: the vehicle's armed state as first heard, then a take-off to 1 m."""
    async with vehicle(port=port) as system:
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        assert await until(telemetry.subscribe_armed(), lambda a: True, 10) is armed_before
        await until(telemetry.subscribe_health(), lambda h: h.is_armable, 60)
        await action.set_takeoff_altitude(1.0)
        await action.arm()
        await action.takeoff()
        await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 0.9, 60)


def test_mavsdk_connects_to_each_instance_on_its_own_port(sitl):
    sitl(instance=0), sitl(instance=1)
    gs = ground_station()
    assert {1, 2} <= set(watch(gs, 30, until_cond=lambda s: {1, 2} <= set(s)))
    asyncio.run(take_off_with_mavsdk(14541, armed_before=False))
    seen = watch(gs, 3)
    assert seen[2]["armed"] and seen[2]["up_m"] > 0.9, seen
    assert seen[1]["armed"] is False and seen[1]["up_m"] < 0.1, seen
    asyncio.run(take_off_with_mavsdk(14540, armed_before=False))
    seen = watch(gs, 3)
    assert seen[1]["armed"] and seen[1]["up_m"] > 0.9, seen
    assert seen[2]["armed"] and seen[2]["up_m"] > 0.9, seen


def gcs(*args, wait="20"):
    return subprocess.run([str(BIN / "gcs"), "--wait", wait, *args], capture_output=True, text=True, timeout=60)


def test_gcs_on_14550_lists_both_and_commands_the_one_picked(sitl):
    # The gcs binds 14550 itself; pymavlink watches each vehicle on its API port.
    sitl(instance=0, speedup="2"), sitl(instance=1, speedup="2")
    api1 = connect("udpin:0.0.0.0:14540", sysid=1)
    api2 = connect("udpin:0.0.0.0:14541", sysid=2)
    status = gcs("--json", "status")
    assert status.returncode == 0, status
    heard = json.loads(status.stdout.splitlines()[-1])
    # Without --sysid: the first vehicle heard, among those heard so far.
    assert heard["system_id"] in heard["systems_heard"] and set(heard["systems_heard"]) <= {1, 2}, heard
    for sysid in (2, 1):
        picked = json.loads(gcs("--json", "--sysid", str(sysid), "status").stdout.splitlines()[-1])
        assert picked["system_id"] == sysid and sysid in picked["systems_heard"], picked
    # Waiting out --wait for a system that is not there, it names those it heard.
    absent = gcs("--sysid", "7", "status", wait="2")
    assert absent.returncode != 0 and "no system 7 heartbeat" in absent.stderr + absent.stdout, absent
    assert "heard systems 1, 2" in absent.stderr + absent.stdout, absent

    wait_armable(api2)
    armed = gcs("--sysid", "2", "arm")
    assert armed.returncode == 0, armed
    took_off = gcs("--sysid", "2", "takeoff", "1.0")
    assert took_off.returncode == 0, took_off
    recv(api2, "LOCAL_POSITION_NED", 60, cond=lambda p: -p.z > 0.9)
    hb = recv(api1, "HEARTBEAT", 5, cond=lambda h: h.get_srcComponent() == 1)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert abs(recv(api1, "LOCAL_POSITION_NED", 5).z) < 0.1
