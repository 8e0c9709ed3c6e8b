"""Offboard (PX4 OFFBOARD, main mode 6) flown with unmodified MAVSDK-Python 4: a position
square and a velocity square, each corner checked from an independent pymavlink client on
14550; the stream's loss (COM_OF_LOSS_T, COM_OBL_RC_ACT) from a pymavlink companion; and
the refusals with their reasons."""

import asyncio
import math
import threading
import time
import tomllib
from pathlib import Path

import pytest
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    AttitudeRate,
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink import mavutil

from mav import command, connect, drain, mavlink, recv, take_off_to, wait_armable
from mavsdk_client import until, vehicle

OFFBOARD, POSCTL = 6, 3
ALT_M = 2.5
# A corner of the position square counts as reached within this, m, of the setpoint (and
# nearly still, under 0.2 m/s), within 20 s...
POSITION_TOL_M = 0.25
# ...and 3 s later it is within this, m.
SETTLED_TOL_M = 0.15
# A velocity leg of 4 s at 0.5 m/s ends within this of its 2 m corner, m (both the start
# and the stop lag the setpoint by about the same distance, so they nearly cancel).
VELOCITY_TOL_M = 0.5


def main_mode(hb):
    return (hb.custom_mode >> 16) & 0xFF


def heartbeat_mode(m, main, timeout):
    return recv(m, "HEARTBEAT", timeout, cond=lambda h: h.get_srcComponent() == 1 and main_mode(h) == main)


def local_position(m, timeout=5.0):
    """The vehicle's next LOCAL_POSITION_NED after now."""
    drain(m)
    return recv(m, "LOCAL_POSITION_NED", timeout)


def wait_near(m, n, e, d, tol, timeout):
    """Until LOCAL_POSITION_NED is within `tol` of (n, e, d) and nearly still; the position."""
    def near(p):
        err = math.dist((p.x, p.y, p.z), (n, e, d))
        return err < tol and math.hypot(p.vx, p.vy) < 0.2
    drain(m)
    return recv(m, "LOCAL_POSITION_NED", timeout, cond=near)


def statustext(m, start, timeout):
    """The whole STATUSTEXT (MAVLink 2 chunks of 50, joined by id) whose first chunk starts
    with `start`."""
    first = recv(m, "STATUSTEXT", timeout, cond=lambda t: t.text.startswith(start))
    text, chunk = first.text, first
    while len(chunk.text) == 50 and first.id != 0:
        chunk = recv(m, "STATUSTEXT", 2, cond=lambda t: t.id == first.id)
        text += chunk.text
    return text


async def take_off(action, telemetry):
    """MAVSDK's take-off to ALT_M, until the telemetry says it is there."""
    await action.set_takeoff_altitude(ALT_M)
    await action.arm()
    await action.takeoff()
    await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > ALT_M - 0.1, 60)


async def squares(m):
    async with vehicle() as system:
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 60)

        # No setpoint yet: MAVSDK refuses on its own side, as with PX4.
        with pytest.raises(OffboardError) as e:
            await offboard.start()
        assert e.value.result == OffboardResult.NO_SETPOINT_SET

        await take_off(action, telemetry)
        start = await asyncio.to_thread(local_position, m)
        n0, e0 = start.x, start.y

        await offboard.set_position_ned(PositionNedYaw(n0, e0, -ALT_M, 0.0))
        await offboard.start()
        await asyncio.to_thread(heartbeat_mode, m, OFFBOARD, 5)
        assert await offboard.is_active()

        # Position square, 2 m sides at 2.5 m.
        for dn, de in [(2, 0), (2, 2), (0, 2), (0, 0)]:
            target = (n0 + dn, e0 + de, -ALT_M)
            await offboard.set_position_ned(PositionNedYaw(*target, 0.0))
            p = await asyncio.to_thread(wait_near, m, *target, POSITION_TOL_M, 20)
            await asyncio.sleep(3.0)
            q = await asyncio.to_thread(local_position, m)
            settled = math.dist((q.x, q.y, q.z), target)
            print(f"position corner {dn, de}: reached {math.dist((p.x, p.y, p.z), target):.3f} m,"
                  f" 3 s later {settled:.3f} m")
            assert settled < SETTLED_TOL_M, (target, q)

        # Velocity square: 0.5 m/s for 4 s per side, then stop.
        corner = (n0, e0)
        for vn, ve in [(0.5, 0), (0, 0.5), (-0.5, 0), (0, -0.5)]:
            await offboard.set_velocity_ned(VelocityNedYaw(vn, ve, 0.0, 0.0))
            await asyncio.sleep(2.5)
            mid = await asyncio.to_thread(local_position, m)
            speed = (mid.vx * vn + mid.vy * ve) / 0.5
            assert speed == pytest.approx(0.5, abs=0.15), (vn, ve, mid)
            assert mid.z == pytest.approx(-ALT_M, abs=0.3), mid
            await asyncio.sleep(1.5)
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            corner = (corner[0] + 4 * vn, corner[1] + 4 * ve)
            await asyncio.sleep(2.5)
            p = await asyncio.to_thread(local_position, m)
            err = math.hypot(p.x - corner[0], p.y - corner[1])
            print(f"velocity corner {corner}: speed mid-leg {speed:.3f} m/s, error {err:.3f} m")
            assert err < VELOCITY_TOL_M, (corner, p)
            assert math.hypot(p.vx, p.vy) < 0.2, p

        # stop() puts the vehicle in Hold (AUTO.LOITER), as with PX4.
        await offboard.stop()
        hb = await asyncio.to_thread(heartbeat_mode, m, 4, 5)
        assert (hb.custom_mode >> 24) & 0xFF == 3
        await action.land()
        await until(telemetry.subscribe_armed(), lambda a: not a, 90)


def test_mavsdk_offboard_flies_a_position_and_a_velocity_square(sitl):
    sitl(speedup="1")
    m = connect()
    asyncio.run(asyncio.wait_for(squares(m), 300))


async def accelerations(m):
    async with vehicle() as system:
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 60)
        await take_off(action, telemetry)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await asyncio.to_thread(heartbeat_mode, m, OFFBOARD, 5)
        await asyncio.sleep(2.0)
        # 0.5 m/s² north for 2 s, then as long back: the velocity, seen from pymavlink,
        # climbs by the acceleration and comes back to rest; east stays at rest. Measured
        # 0.49-0.51 then -0.51 to -0.53 m/s², back to -0.01 to -0.05 m/s (open-loop, before
        # the acceleration was integrated into a target, 0.38 and a 0.3 m sink).
        samples = []
        for a in (0.5, -0.5):
            await offboard.set_acceleration_ned(AccelerationNed(a, 0.0, 0.0))
            samples.append(await asyncio.to_thread(local_position, m))
            await asyncio.sleep(2.0)
        samples.append(await asyncio.to_thread(local_position, m))
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        s0, s1, s2 = samples
        up = (s1.vx - s0.vx) / ((s1.time_boot_ms - s0.time_boot_ms) * 1e-3)
        down = (s2.vx - s1.vx) / ((s2.time_boot_ms - s1.time_boot_ms) * 1e-3)
        print(f"acceleration north: {up:.3f} then {down:.3f} m/s²; velocity {s0.vx:.3f}, {s1.vx:.3f},"
              f" {s2.vx:.3f} m/s; east {s2.vy:.3f} m/s; height {-s0.z:.3f}, {-s1.z:.3f}, {-s2.z:.3f} m,"
              f" down {s0.vz:.3f}, {s1.vz:.3f}, {s2.vz:.3f} m/s")
        assert up == pytest.approx(0.5, abs=0.1), samples
        assert down == pytest.approx(-0.5, abs=0.1), samples
        assert abs(s2.vx) < 0.15 and abs(s2.vy) < 0.15, s2
        # Down is an acceleration of zero too: the vertical velocity the vehicle had is kept
        # (2.8-6.3 cm/s measured), not a height.
        assert abs(s2.vz) < 0.1 and abs(s2.z - s0.z) < 0.3, (s0, s2)
        await asyncio.sleep(3.0)
        p = await asyncio.to_thread(local_position, m)
        assert math.hypot(p.vx, p.vy) < 0.15, p
        await action.land()
        await until(telemetry.subscribe_armed(), lambda a: not a, 90)


def test_mavsdk_offboard_flies_an_acceleration(sitl):
    """MAVSDK's set_acceleration_ned (every position and velocity ignored): integrated
    into a velocity and a position target from the vehicle's own, so the loop makes it
    good; zero holds the velocity reached."""
    sitl(speedup="1")
    m = connect()
    asyncio.run(asyncio.wait_for(accelerations(m), 200))


def hover_thrust():
    """The hover's share of the rotors' full thrust, from params/vehicle.toml (the SITL's
    airframe): its weight over four rotors at full pulse."""
    v = tomllib.loads((Path(__file__).resolve().parent.parent / "params" / "vehicle.toml").read_text())
    motor = v["motor"]
    full_n = motor["thrust_slope_n_per_ms"] * (motor["pw_max_ms"] - motor["pw_min_ms"])
    return 9.81 * v["mass_kg"] / (4 * full_n)


HOVER_THRUST = hover_thrust()


class Watcher:
    """The pymavlink client's latest ATTITUDE and LOCAL_POSITION_NED, and every
    ATTITUDE_TARGET with the wall time it came, read in a thread while MAVSDK flies."""

    def __init__(self, m):
        self.m, self.latest, self.running, self.targets = m, {}, True, []
        drain(m)
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()
        until_s = time.time() + 5
        while len(self.latest) < 2 and time.time() < until_s:
            time.sleep(0.05)

    def run(self):
        while self.running:
            msg = self.m.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET"],
                                    blocking=True, timeout=0.5)
            if msg is None:
                continue
            if msg.get_type() == "ATTITUDE_TARGET":
                self.targets.append((time.time(), msg))
            else:
                self.latest[msg.get_type()] = msg

    def stop(self):
        self.running = False
        self.thread.join()


async def fly_rates(offboard, w, roll_deg_s, pitch_deg_s, yaw_deg_s, seconds, alt_m):
    """MAVSDK's set_attitude_rate at 20 Hz for `seconds`, the thrust from the script's own
    height loop (as a rate-mode user has one); the ATTITUDE samples seen meanwhile."""
    seen = []
    end = time.time() + seconds
    while time.time() < end:
        a, p = w.latest["ATTITUDE"], w.latest["LOCAL_POSITION_NED"]
        seen.append(a)
        level = max(math.cos(a.roll) * math.cos(a.pitch), 0.7)
        thrust = (HOVER_THRUST + 0.1 * (p.z + alt_m) + 0.1 * p.vz) / level
        await offboard.set_attitude_rate(AttitudeRate(roll_deg_s, pitch_deg_s, yaw_deg_s, thrust))
        await asyncio.sleep(0.05)
    return seen


async def rates(m):
    async with vehicle() as system:
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 60)
        await take_off(action, telemetry)
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER_THRUST))
        await offboard.start()
        await asyncio.to_thread(heartbeat_mode, m, OFFBOARD, 5)
        w = await asyncio.to_thread(Watcher, m)
        try:
            await fly_rates(offboard, w, 0, 0, 0, 1.0, ALT_M)
            # 30°/s of yaw for 3 s: a quarter turn, level. The yaw's torque is the rotors'
            # drag, so the start lags and the stop runs on a few degrees before it settles.
            yaw0 = w.latest["ATTITUDE"].yaw
            turn = await fly_rates(offboard, w, 0, 0, 30, 3.0, ALT_M)
            # ATTITUDE_TARGET says the rates it flies, the rate fields not ignored.
            echoed = [t for at, t in w.targets if time.time() - 1.5 <= at]
            print(f"ATTITUDE_TARGET over the turn's last 1.5 s: {len(echoed)}, yaw rate "
                  f"{sorted({round(math.degrees(t.body_yaw_rate), 2) for t in echoed})}°/s")
            assert len(echoed) >= 5, len(echoed)
            assert all(t.type_mask & 0b111 == 0 for t in echoed), [t.type_mask for t in echoed]
            assert all(math.degrees(t.body_yaw_rate) == pytest.approx(30, abs=0.01) and t.body_roll_rate == 0
                       and t.body_pitch_rate == 0 for t in echoed), echoed[-1]
            after = await fly_rates(offboard, w, 0, 0, 0, 2.0, ALT_M)
            a = w.latest["ATTITUDE"]
            heading = lambda s: math.degrees(math.remainder(s.yaw - yaw0, 2 * math.pi))
            turned, peak = heading(a), max(heading(s) for s in after)
            rate = sum(s.yawspeed for s in turn[30:]) / len(turn[30:])
            tilt = max(math.degrees(max(abs(s.roll), abs(s.pitch))) for s in turn + after)
            print(f"yaw at 30°/s for 3 s: {math.degrees(rate):.2f}°/s over the last 1.5 s, turned {turned:.1f}°"
                  f" (up to {peak:.1f}°), tilt up to {tilt:.2f}°, now {math.degrees(a.yawspeed):.2f}°/s")
            assert math.degrees(rate) == pytest.approx(30, abs=1.0), rate
            assert turned == pytest.approx(90, abs=4), turned
            assert tilt < 3.0 and abs(math.degrees(a.yawspeed)) < 2.0, (tilt, a)
            # 20°/s of roll for 0.5 s, held, then back: the body rolls 10° and levels again.
            await fly_rates(offboard, w, 20, 0, 0, 0.5, ALT_M)
            await fly_rates(offboard, w, 0, 0, 0, 1.0, ALT_M)
            rolled = math.degrees(w.latest["ATTITUDE"].roll)
            await fly_rates(offboard, w, -20, 0, 0, 0.5, ALT_M)
            await fly_rates(offboard, w, 0, 0, 0, 1.0, ALT_M)
            a, p = w.latest["ATTITUDE"], w.latest["LOCAL_POSITION_NED"]
            print(f"roll at 20°/s for 0.5 s: {rolled:.2f}°, back {math.degrees(a.roll):.2f}°; height {-p.z:.2f} m")
            assert rolled == pytest.approx(10, abs=1.0), rolled
            assert abs(math.degrees(a.roll)) < 1.0 and abs(math.degrees(a.pitch)) < 1.0, a
            assert p.z == pytest.approx(-ALT_M, abs=0.4), p
        finally:
            w.stop()
        # A position setpoint takes over from where the vehicle is; stop() holds.
        await offboard.set_position_ned(PositionNedYaw(p.x, p.y, -ALT_M, math.degrees(a.yaw)))
        await asyncio.sleep(3.0)
        await offboard.stop()
        await action.land()
        await until(telemetry.subscribe_armed(), lambda armed: not armed, 90)


def test_mavsdk_offboard_flies_body_rates(sitl):
    """MAVSDK's set_attitude_rate (SET_ATTITUDE_TARGET with the attitude ignored): a yaw
    rate turns the heading at it, a roll rate (in the body, after the turn) tilts the body
    by its integral and holds there, each seen from an independent pymavlink client, which
    also reads ATTITUDE_TARGET echo the 30°/s it flies.
    Measured, three runs: 30.14-30.17°/s, turned 90.4-91.8° (running on to 96.2-97.6°
    before it settles: the stop's deceleration), tilt 0.29-0.32° (0.37° in a fourth); rolled 9.99-10.13°, back
    to -0.06 to -0.16°, the height 2.51 m on the script's own thrust loop."""
    sitl(speedup="1")
    m = connect()
    asyncio.run(asyncio.wait_for(rates(m), 200))


class Companion:
    """A companion computer: SET_POSITION_TARGET_LOCAL_NED at 20 Hz from its own socket to
    the API port, until stopped. `last_sent` is the wall time of the last setpoint."""

    def __init__(self, n, e, d):
        self.link = mavutil.mavlink_connection("udpout:127.0.0.1:14580", source_system=245, source_component=191)
        self.target = (n, e, d)
        self.last_sent = None
        self.running = True
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        # Position and yaw only (MAVSDK's set_position_ned mask).
        mask = 0x09F8
        while self.running:
            self.link.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *self.target, 0, 0, 0, 0, 0, 0, 0, 0)
            self.last_sent = time.time()
            time.sleep(0.05)

    def stop(self):
        self.running = False
        self.thread.join()
        return self.last_sent


def test_a_lost_setpoint_stream_runs_com_obl_rc_act_after_com_of_loss_t(sitl):
    s = sitl(speedup="1")
    m = connect()
    p = take_off_to(m, 2.0)
    companion = Companion(p.x, p.y, -2.0)
    time.sleep(0.5)
    result, texts = command(m, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    heartbeat_mode(m, OFFBOARD, 5)
    # The pilot centres the sticks, ready for Position (they do not override Offboard:
    # COM_RC_OVERRIDE bit 1 is clear).
    s.fault("rc sticks 0 0 0 0")
    time.sleep(2.0)
    assert main_mode(recv(m, "HEARTBEAT", 3, cond=lambda h: h.get_srcComponent() == 1)) == OFFBOARD
    drain(m)
    last = companion.stop()
    # COM_OF_LOSS_T is 1 s (PX4's default) and COM_OBL_RC_ACT 0: Position on the simulated
    # receiver's sticks. The STATUSTEXT goes out the tick it happens.
    text = statustext(m, "Failsafe: offboard setpoints lost", 5)
    after_s = time.time() - last
    print(f"loss failsafe {after_s:.2f} s after the last setpoint: {text}")
    assert 0.95 <= after_s <= 1.5, after_s
    assert text == "Failsafe: offboard setpoints lost for 1.0 s (COM_OF_LOSS_T), Position"
    heartbeat_mode(m, POSCTL, 3)
    # Position mode with centred sticks holds where it was.
    p = local_position(m)
    assert p.z == pytest.approx(-2.0, abs=0.3), p


async def refused_without_an_estimate(m):
    async with vehicle() as system:
        offboard = OffboardAsync(system)
        with pytest.raises(OffboardError) as e:
            await offboard.start()
        assert e.value.result == OffboardResult.NO_SETPOINT_SET
        # MAVSDK streams the setpoint at 20 Hz; the vehicle has no horizontal source.
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -1.0, 0.0))
        await asyncio.sleep(0.5)
        with pytest.raises(OffboardError) as e:
            await offboard.start()
        assert e.value.result == OffboardResult.COMMAND_DENIED, e.value
        text = await asyncio.to_thread(statustext, m, "Offboard denied", 5)
        assert text.startswith("Offboard denied: no position estimate: "), text


def test_offboard_is_refused_without_a_stream_and_without_a_position_estimate(sitl):
    sitl(speedup="1", extra=["--position", "none"])
    m = connect()
    wait_armable(m)
    # No setpoint stream: refused, the reason in result_param2 (NoSetpointStream = 13) and
    # in words.
    drain(m)
    p = [mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0, 0, 0, 0, 0]
    m.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, *p)
    seen = []

    def ack_for_set_mode(msg):
        seen.append(msg)
        return msg.get_type() == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_DO_SET_MODE
    ack = recv(m, ["COMMAND_ACK", "STATUSTEXT"], 5, cond=ack_for_set_mode)
    assert (ack.result, ack.result_param2) == (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, 13)
    text = "".join(t.text for t in seen if t.get_type() == "STATUSTEXT")
    assert text == "Offboard denied: no setpoint stream (send setpoints faster than 2 Hz first)", text
    # MAVSDK's offboard.start(): with no setpoint, and with a stream but no estimate.
    drain(m)
    asyncio.run(asyncio.wait_for(refused_without_an_estimate(m), 120))
    hb = recv(m, "HEARTBEAT", 3, cond=lambda h: h.get_srcComponent() == 1)
    assert main_mode(hb) != OFFBOARD
