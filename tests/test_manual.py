"""The pilot in the loop, end to end: the manual modes flown from the simulated
transmitter (sim-bridge's `rc sticks` / `rc mode`, carried in HIL_RC_INPUTS_RAW) and from
MANUAL_CONTROL (pymavlink, MAVSDK's ManualControl), mode changes, stick override, return
to launch and the failsafes. Figures are on simulated time (the messages' timestamps and
the times sim-bridge logs for the stick moves)."""

import asyncio
import math
import re
import threading
import time

from mav import arm, command, connect, mavlink, recv, set_param, upload_mission, wait_armable
from mavsdk_client import vehicle

# PX4 main modes and AUTO sub-modes (custom_mode = main << 16 | sub << 24).
ALTCTL, POSCTL, AUTO, STABILIZED = 2, 3, 4, 7
AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 3, 4, 5, 6


def mode_of(hb):
    return (hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24


def vehicle_hb(m, timeout=10, cond=lambda hb: True, **kw):
    return recv(m, "HEARTBEAT", timeout, cond=lambda h: h.get_srcComponent() == 1 and cond(h), **kw)


def wait_mode(m, main, sub=None, timeout=10, **kw):
    return vehicle_hb(m, timeout, cond=lambda h: mode_of(h)[0] == main and (sub is None or mode_of(h)[1] == sub), **kw)


def is_armed(hb):
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def set_mode(m, main, sub=0):
    return command(m, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)


def stick_time(s, line, count_before):
    """Simulated time at which sim-bridge applied its `count_before`-th stick move (0-based)."""
    deadline = time.time() + 10
    while time.time() < deadline:
        found = re.findall(r"t=([0-9.]+) s: (RcSticks|RcMode)", s.log_text())
        if len(found) > count_before:
            return float(found[count_before][0])
        time.sleep(0.02)
    raise AssertionError(f"sim-bridge never applied {line}; log:\n{s.log_text()[-2000:]}")


class Sticks:
    """Types `rc sticks` lines and remembers how many, to find their simulated times."""

    def __init__(self, s):
        self.s, self.n = s, 0

    def set(self, roll=0.0, pitch=0.0, throttle=0.0, yaw=0.0):
        line = f"rc sticks {roll} {pitch} {throttle} {yaw}"
        self.s.fault(line)
        self.n += 1
        return stick_time(self.s, line, self.n - 1)


def params(**kv):
    return "".join(f"{k} = {v}\n" for k, v in kv.items())


def at_sim_time(m, t_s, timeout=30):
    """The first LOCAL_POSITION_NED at or after simulated time `t_s` (older ones queued in
    the socket are read past, so a wall-clock sleep never stands in for simulated time)."""
    return recv(m, "LOCAL_POSITION_NED", timeout, cond=lambda p: p.time_boot_ms * 1e-3 >= t_s)


def roll_after(m, t0, span_s=1.0):
    """(t since `t0`, roll in degrees) from ATTITUDE over `span_s` of simulated time."""
    out = []
    while True:
        a = recv(m, "ATTITUDE", 5)
        t = a.time_boot_ms * 1e-3 - t0
        if t >= 0:
            out.append((t, math.degrees(a.roll)))
        if t > span_s:
            return out


def climb_to(m, sticks, alt, settle_s=3.0):
    """Full throttle until `alt`, then centred; returns `settle_s` (simulated) later."""
    sticks.set(throttle=1.0)
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > alt)
    t = sticks.set(throttle=0.0)
    return at_sim_time(m, t + settle_s)


def in_altitude_mode(sitl):
    """A 5x SITL in Altitude mode once its pre-arm checks pass, and its sticks."""
    s = sitl(speedup="5")
    m = connect()
    sticks = Sticks(s)
    wait_armable(m)
    result, texts = set_mode(m, ALTCTL)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    return s, m, sticks


def test_arming_altitude_hold_climb_and_a_stabilized_roll_step(sitl):
    s, m, sticks = in_altitude_mode(sitl)
    wait_mode(m, ALTCTL)
    # Throttle up: arming is refused and the reason named.
    sticks.set(throttle=0.4)
    time.sleep(0.3)
    result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    assert result != mavlink.MAV_RESULT_ACCEPTED and any("throttle not low" in t for t in texts), (result, texts)
    sticks.set(throttle=-1.0)
    time.sleep(0.3)
    arm(m)
    hb = vehicle_hb(m, cond=is_armed)
    assert mode_of(hb)[0] == ALTCTL
    # Stopping a 1 m/s climb leaves it 1.5-2.5 cm high, taken out over about 6 s (the
    # position integrator wound up on the climb): the hold is timed from 8 s after centring.
    t0 = climb_to(m, sticks, 0.9, settle_s=8.0).time_boot_ms * 1e-3

    # Altitude, centred throttle: holds within 2 cm for 20 s.
    z0, zs = None, []
    while True:
        p = recv(m, "LOCAL_POSITION_NED", 5)
        if z0 is None:
            z0 = p.z
        zs.append(p.z)
        if p.time_boot_ms * 1e-3 - t0 >= 20.0:
            break
    hold = max(abs(z - z0) for z in zs)
    # Full throttle: the configured climb rate, timed on the simulated clock.
    rate_max = 1.0  # MPC_Z_VEL_MAX_UP's default
    t_up = sticks.set(throttle=1.0)
    samples = []
    while True:
        p = recv(m, "LOCAL_POSITION_NED", 5)
        t = p.time_boot_ms * 1e-3 - t_up
        if 1.0 <= t <= 2.0:
            samples.append((t, -p.z))
        if t > 2.0:
            break
    t_centre = sticks.set(throttle=0.0)
    rate = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
    print(f"altitude: centred 20 s within {hold * 100:.2f} cm ({len(zs)} samples); full throttle {rate:.3f} m/s")
    assert len(zs) >= 150
    assert hold <= 0.02, hold
    assert abs(rate - rate_max) <= 0.1, rate
    at_sim_time(m, t_centre + 3.0)

    # Stabilized: a 0.5 roll stick gives 0.5 × MPC_MAN_TILT_MAX (20°) in 0.3 s, no overshoot.
    m.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 5000, 0, 0, 0, 0, 0)
    result, texts = set_mode(m, STABILIZED)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    wait_mode(m, STABILIZED)
    want = 10.0
    resp = roll_after(m, sticks.set(roll=0.5))
    back = roll_after(m, sticks.set(roll=0.0))
    result, texts = set_mode(m, ALTCTL)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    t90 = next(t for t, r in resp if r >= 0.9 * want)
    peak = max(r for _, r in resp)
    levelled = next(t for t, r in back if abs(r) <= 0.1 * want)
    final = max(abs(r) for t, r in back if t > 0.6)
    print(f"stabilized (estimate, 200 Hz ATTITUDE): 90 % at {t90:.3f} s, peak {peak:.2f} deg, "
          f"centred: within 1 deg in {levelled:.3f} s, |roll| after 0.6 s <= {final:.2f} deg")
    assert t90 <= 0.3, t90
    assert peak < want * 1.05, peak
    # Final: 0.04-0.05 deg measured; bound 0.2 deg, the in-process seed spread's top
    # (0.002-0.18 deg over seeds 21-28) plus 0.02 deg.
    assert levelled <= 0.3 and final < 0.2, (levelled, final)

    # Low throttle lands it; it disarms on the ground (COM_DISARM_LAND).
    sticks.set(throttle=-1.0)
    recv(m, "STATUSTEXT", 30, cond=lambda t: "Landing detected" in t.text)
    vehicle_hb(m, 20, cond=lambda h: not is_armed(h))


def test_stick_override_during_a_mission_hands_control_to_position(sitl):
    s = sitl(speedup="5")
    m = connect()
    sticks = Sticks(s)
    mission = [
        (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 0, 0, -1.0),
        (mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_FRAME_MISSION, 30.0, 0, 0, 0, 0, 0, 0),
        (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, 0, 0, 0, float("nan"), 0, 0, 0),
    ]
    assert upload_mission(m, mission) == mavlink.MAV_MISSION_ACCEPTED
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "MISSION_ITEM_REACHED", 30, cond=lambda r: r.seq == 0)
    wait_mode(m, AUTO, AUTO_MISSION)
    # The pilot centres the throttle and rolls right: a stick movement takes over.
    sticks.set(roll=0.5, throttle=0.0)
    text = recv(m, "STATUSTEXT", 10, cond=lambda t: "took over" in t.text)
    assert text.text == "Pilot took over: Position", text.text
    wait_mode(m, POSCTL)
    # Released, it brakes and holds in Position.
    t = sticks.set(throttle=0.0)
    a = at_sim_time(m, t + 4.0)
    b = at_sim_time(m, t + 7.0)
    moved = math.hypot(b.x - a.x, b.y - a.y)
    print(f"override: Position holds, moved {moved:.3f} m in {(b.time_boot_ms - a.time_boot_ms) / 1e3:.1f} s")
    assert a.y > 0.05 and moved < 0.05, (a, b)
    assert mode_of(vehicle_hb(m))[0] == POSCTL


def test_rtl_from_3_m_away_comes_home_and_lands_within_10_cm(sitl):
    s = sitl(speedup="5")
    m = connect()
    sticks = Sticks(s)
    wait_armable(m)
    home = recv(m, "LOCAL_POSITION_NED", 5)
    home = at_sim_time(m, home.time_boot_ms * 1e-3 + 0.5)
    set_param(m, "MIS_TAKEOFF_ALT", 1.0)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.95)
    wait_mode(m, AUTO, AUTO_LOITER)
    # Take over (throttle to centre) and fly north with the stick until 2.8 m out.
    sticks.set(throttle=0.0)
    wait_mode(m, POSCTL)
    sticks.set(pitch=0.8, throttle=0.0)
    recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: p.x - home.x > 2.6)
    t = sticks.set(throttle=0.0)
    away = at_sim_time(m, t + 4.0)
    result, texts = command(m, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    wait_mode(m, AUTO, AUTO_RTL)
    top = 0.0
    while True:
        msg = recv(m, ["LOCAL_POSITION_NED", "STATUSTEXT"], 60)
        if msg.get_type() == "LOCAL_POSITION_NED":
            top, last = max(top, -msg.z), msg
        elif "Landing detected" in msg.text:
            break
    last = recv(m, "LOCAL_POSITION_NED", 5)
    miss = math.hypot(last.x - home.x, last.y - home.y)
    dist = math.hypot(away.x - home.x, away.y - home.y)
    print(f"rtl: from {dist:.2f} m, climbed to {top:.2f} m, landed {miss:.3f} m from home")
    assert dist >= 2.9, dist
    assert abs(top - 2.0) < 0.1, top  # RTL_RETURN_ALT's default
    assert miss <= 0.10, miss
    vehicle_hb(m, 20, cond=lambda h: not is_armed(h))


def test_rc_loss_in_a_manual_mode_lands_and_the_kill_switch_still_wins(sitl):
    s, m, sticks = in_altitude_mode(sitl)
    arm(m)
    climb_to(m, sticks, 0.8)
    s.fault("rc lost")
    text = recv(m, "STATUSTEXT", 10, cond=lambda t: "manual control lost" in t.text or "Motors cut" in t.text)
    assert text.text == "Failsafe: manual control lost, landing", text.text
    wait_mode(m, AUTO, AUTO_LAND)
    assert is_armed(vehicle_hb(m)), "NAV_RCL_ACT 3 lands; it does not cut"
    # The receiver comes back with the switch at KILL: the switch wins over the failsafe.
    s.fault("rc kill")
    s.fault("rc restored")
    text = recv(m, "STATUSTEXT", 10, cond=lambda t: "Motors cut" in t.text)
    assert "RC switch at KILL" in text.text, text.text
    vehicle_hb(m, 5, cond=lambda h: not is_armed(h))


def test_manual_control_from_pymavlink_and_its_loss_lands(sitl):
    s = sitl(speedup="5", params_text=params(COM_RC_REQ=0))
    s.fault("rc lost")  # no transmitter: MANUAL_CONTROL is the only stick source
    m = connect()
    stick = {"z": 0, "y": 0, "send": True}

    def sender():
        while stick["send"] is not None:
            if stick["send"]:
                m.mav.manual_control_send(1, 0, stick["y"], stick["z"], 0, 0)
            time.sleep(0.05)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    try:
        text = recv(m, "STATUSTEXT", 10, cond=lambda t: t.text.startswith("Manual control:") and "ground station" in t.text)
        wait_armable(m)
        result, texts = set_mode(m, ALTCTL)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts
        arm(m)
        stick["z"] = 1000
        recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.8)
        stick["z"] = 500
        time.sleep(0.5)
        stick["send"] = False  # the ground station's sticks go quiet (its heartbeat does not)
        text = recv(m, "STATUSTEXT", 10, cond=lambda t: "manual control lost" in t.text or "Motors cut" in t.text)
        assert text.text == "Failsafe: manual control lost, landing", text.text
        wait_mode(m, AUTO, AUTO_LAND)
        msg = recv(m, "STATUSTEXT", 40, cond=lambda t: "Landing detected" in t.text or "Motors cut" in t.text)
        assert msg.text == "Landing detected", msg.text
    finally:
        stick["send"] = None
        th.join()


async def mavsdk_square_and_stop(s):
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    async with vehicle() as system:
        print("mavsdk: connected", flush=True)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        manual, param = ManualControlAsync(system), ParamAsync(system)
        stick = {"x": 0.0, "y": 0.0, "z": 0.5}
        pos = {}

        async def send():
            while True:
                await manual.set_manual_control_input(stick["x"], stick["y"], stick["z"], 0.0)
                await asyncio.sleep(0.05)

        async def watch():
            async for pv in telemetry.subscribe_position_velocity_ned():
                pos["n"], pos["e"], pos["d"] = pv.position.north_m, pv.position.east_m, pv.position.down_m
                pos["v"] = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)

        async def heading():
            async for a in telemetry.subscribe_attitude_euler():
                pos["yaw"] = math.radians(a.yaw_deg)

        texts = []

        async def statustext():
            async for t in telemetry.subscribe_status_text():
                texts.append(t.text)

        tasks = [asyncio.ensure_future(f()) for f in (send, watch, heading, statustext)]
        try:
            async for h in telemetry.subscribe_health():
                if h.is_armable and h.is_local_position_ok:
                    break
            print("mavsdk: armable", flush=True)
            await action.set_takeoff_altitude(1.0)
            await action.arm()
            await action.takeoff()
            async for p in telemetry.subscribe_position():
                if p.relative_altitude_m > 0.95:
                    break
            print("mavsdk: took off", flush=True)
            await asyncio.sleep(2.0)
            await manual.start_position_control()
            async for fm in telemetry.subscribe_flight_mode():
                if fm == FlightMode.POSCTL:
                    break
            print("mavsdk: in Position", flush=True)
            await asyncio.sleep(1.0)
            start = (pos["n"], pos["e"])
            # A pilot flying a 1 m square by eye, gently (full stick 0.5 m/s): stick toward
            # each corner, less as it nears.
            await param.set_param_float("MPC_VEL_MANUAL", 0.5)
            corners = [(1, 0), (1, 1), (0, 1), (0, 0)]
            for cn, ce in corners:
                goal = (start[0] + cn, start[1] + ce)
                t_leg = time.time()
                while True:
                    dn, de = goal[0] - pos["n"], goal[1] - pos["e"]
                    d = math.hypot(dn, de)
                    if d < 0.04 and pos["v"] < 0.05:
                        break
                    assert time.time() - t_leg < 60, f"corner {cn} {ce} not reached: {d:.3f} m off"
                    # Stick in the heading frame (forward, right), at least 0.35 so the deadzone
                    # and expo leave it a speed, less as it nears the corner.
                    k = min(1.0, 0.35 + d) / max(d, 1e-6) if d > 0.03 else 0.0
                    c, sn = math.cos(pos["yaw"]), math.sin(pos["yaw"])
                    stick["x"], stick["y"] = (dn * c + de * sn) * k, (-dn * sn + de * c) * k
                    await asyncio.sleep(0.05)
                stick["x"] = stick["y"] = 0.0
                print(f"mavsdk: corner {cn} {ce}: at {pos['n'] - start[0]:.3f} {pos['e'] - start[1]:.3f}", flush=True)
                await asyncio.sleep(0.5)
            await asyncio.sleep(1.0)
            back = math.hypot(pos["n"] - start[0], pos["e"] - start[1])
            # At 1 m/s (full stick with MPC_VEL_MANUAL 1), release: it stops within 0.5 m.
            await param.set_param_float("MPC_VEL_MANUAL", 1.0)
            stick["x"] = 1.0
            while pos["v"] < 0.98:
                await asyncio.sleep(0.02)
            await asyncio.sleep(1.5)  # 3 s simulated at full stick: steady at 1 m/s
            v_release = pos["v"]
            # Released now, not at the sender's next 50 ms tick: the figure is the vehicle's.
            stick["x"] = 0.0
            await manual.set_manual_control_input(0.0, 0.0, 0.5, 0.0)
            released = (pos["n"], pos["e"])
            far = 0.0
            for _ in range(60):
                far = max(far, math.hypot(pos["n"] - released[0], pos["e"] - released[1]))
                await asyncio.sleep(0.05)
            # Altitude mode from the same sticks: z 0.8 climbs, centred holds.
            await manual.start_altitude_control()
            async for fm in telemetry.subscribe_flight_mode():
                if fm == FlightMode.ALTCTL:
                    break
            d0 = pos["d"]
            stick["z"] = 0.8
            await asyncio.sleep(2.0)
            stick["z"] = 0.5
            await asyncio.sleep(1.0)
            climbed = d0 - pos["d"]
            print(f"mavsdk: Altitude, z 0.8 for 2 s climbed {climbed:.2f} m", flush=True)
            # The simulated transmitter's kill switch still cuts, whoever has the sticks.
            s.fault("rc kill")
            async for armed in telemetry.subscribe_armed():
                if not armed:
                    break
            resting = [t for t in texts if t.startswith("Manual control: RC transmitter ignored")]
            return back, far, v_release, climbed, resting
        finally:
            for t in tasks:
                t.cancel()


def test_mavsdk_manual_control_flies_the_default_sitl_and_the_transmitter_still_kills(sitl):
    # No parameter changed and the simulated transmitter on, resting: MANUAL_CONTROL flies.
    s = sitl(speedup="2")
    back, far, v, climbed, resting = asyncio.run(asyncio.wait_for(mavsdk_square_and_stop(s), 240))
    print(f"mavsdk square: back within {back:.3f} m of the start; released at {v:.2f} m/s, stopped in {far:.3f} m")
    assert abs(v - 1.0) < 0.1, v
    assert back <= 0.10, back
    assert far <= 0.5, far
    # MPC_Z_VEL_MAX_UP 1 m/s at z 0.8 (60 % of full climb, less the expo): 0.3 m in 2 s at least.
    assert climbed >= 0.3, climbed
    assert resting and "its sticks rest" in resting[0], resting
