"""The SITL flown through a lossy link: 30 % of the datagrams dropped both ways, 5 %
duplicated, 5 % reordered (tests/lossy_proxy.py). A ground station that retries as the
MAVLink protocols intend (pymavlink here) must still download and set parameters, upload
and download a mission, arm, take off and land."""

import asyncio
import math
import time

import pytest

from lossy_proxy import LossyProxy
from mav import mavlink, recv
from pymavlink import mavutil
from mavsdk_client import until, vehicle

CLIENT_PORT = 14650

# At 30 % loss, five of MAVSDK's 1 Hz heartbeats in a row (the default 5 s GCS_LOSS_T) go
# missing with probability 0.3^5 = 0.24 % each second: once, the ground-station-loss
# failsafe landed the vehicle mid-flight in the MAVSDK test, as it should. 15 s makes that
# 1e-8, as a pilot would set it on a link known to be this bad.
LOSSY_LINK_PARAMS = "GCS_LOSS_T = 15.0\n"


@pytest.fixture
def lossy(sitl):
    sitl(speedup="1")
    proxy = LossyProxy(CLIENT_PORT)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{CLIENT_PORT}", source_system=255, source_component=190)
    assert m.wait_heartbeat(timeout=30) is not None, "no heartbeat through the proxy"
    m.target_system, m.target_component = 1, 1
    yield m, proxy
    print("proxy:", proxy.stats)
    m.close()
    proxy.close()


def assert_really_lossy(proxy):
    """The proxy did drop about 30 % each way. The uplink carries only tens of datagrams,
    so its fraction is checked within four binomial sigmas of 30 % (19 of 35, 0.54, was
    seen once: 3.1 sigmas)."""
    down, up = proxy.stats["down"], proxy.stats["up"]
    assert down["in"] > 500 and 0.25 < proxy.loss_fraction("down") < 0.35, proxy.stats
    four_sigmas = 4 * math.sqrt(0.3 * 0.7 / max(up["in"], 1))
    assert up["dropped"] > 0 and abs(proxy.loss_fraction("up") - 0.3) < four_sigmas, proxy.stats
    assert down["duplicated"] > 0 and down["reordered"] > 0, proxy.stats


def command_retrying(m, cmd, *params, attempts=12, timeout=1.0):
    """COMMAND_LONG resent with rising confirmation until its COMMAND_ACK arrives."""
    p = list(params) + [float("nan")] * (7 - len(params))
    for attempt in range(attempts):
        m.mav.command_long_send(1, 1, cmd, attempt % 256, *p)
        try:
            ack = recv(m, "COMMAND_ACK", timeout, cond=lambda a: a.command == cmd)
            return ack.result, attempt
        except AssertionError:
            continue
    raise AssertionError(f"no COMMAND_ACK for {cmd} in {attempts} attempts")


def download_params(m, deadline_s=90):
    """PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for every gap (as QGC does)."""
    m.mav.param_request_list_send(1, 1)
    seen, count = {}, None
    deadline = time.time() + deadline_s
    quiet_since = time.time()
    while time.time() < deadline:
        try:
            p = recv(m, "PARAM_VALUE", 0.5)
            count = p.param_count
            seen[p.param_index] = p.param_value
            quiet_since = time.time()
        except AssertionError:
            pass
        if count is not None and len(seen) == count:
            return seen, count
        if time.time() - quiet_since > 0.5 and count is not None:
            for i in sorted(set(range(count)) - set(seen))[:10]:
                m.mav.param_request_read_send(1, 1, b"", i)
            quiet_since = time.time()
        elif count is None and time.time() - quiet_since > 2:
            m.mav.param_request_list_send(1, 1)
            quiet_since = time.time()
    raise AssertionError(f"parameter download incomplete: {len(seen)} of {count}")


def set_param_retrying(m, name, value, attempts=12):
    for _ in range(attempts):
        m.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        try:
            p = recv(m, "PARAM_VALUE", 1.0, cond=lambda p: p.param_id == name)
        except AssertionError:
            continue
        if abs(p.param_value - value) < 1e-6:
            return p
    raise AssertionError(f"{name} never echoed as {value}")


def upload_mission_retrying(m, items, attempts=8):
    """Mission upload as MAVSDK does it on a bad link: a lost request is answered by
    resending the last item, a lost final MISSION_ACK by reading the mission back."""
    for _ in range(attempts):
        m.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        last, quiet = None, 0
        while quiet < 3:
            try:
                msg = recv(m, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 1.0)
            except AssertionError:
                quiet += 1
                if last == len(items) - 1 and quiet >= 2:
                    # Every item went out; the ACK may be what was lost.
                    if [it.command for it in download_mission_retrying(m)] == [c[0] for c in items]:
                        return
                    break
                if last is not None:
                    send_item(m, items, last)
                continue
            quiet = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_ACCEPTED:
                    return
                break
            if msg.seq < len(items):
                last = msg.seq
                send_item(m, items, msg.seq)
    raise AssertionError("mission upload did not complete")


def send_item(m, items, seq):
    cmd, frame, p1, p2, p3, p4, x, y, z = items[seq]
    m.mav.mission_item_int_send(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z,
                                mavlink.MAV_MISSION_TYPE_MISSION)


def download_mission_retrying(m, attempts=12):
    count = None
    for _ in range(attempts):
        m.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        try:
            count = recv(m, "MISSION_COUNT", 1.0).count
            break
        except AssertionError:
            continue
    assert count is not None, "no MISSION_COUNT"
    items = {}
    for seq in range(count):
        for _ in range(attempts):
            m.mav.mission_request_int_send(1, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)
            try:
                items[seq] = recv(m, "MISSION_ITEM_INT", 1.0, cond=lambda it: it.seq == seq)
                break
            except AssertionError:
                continue
        assert seq in items, f"item {seq} never arrived"
    m.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION)
    return [items[i] for i in range(count)]


MISSION = [
    (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 0, 0, -0.6),
    (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_NED, 1.0, 0, 0, float("nan"), 5000, 0, -0.6),
    (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, 0, 0, 0, float("nan"), 0, 0, 0),
]


def test_parameters_and_missions_survive_a_lossy_link(lossy):
    m, proxy = lossy
    values, count = download_params(m)
    assert count > 50 and len(values) == count
    assert set_param_retrying(m, "MIS_TAKEOFF_ALT", 0.8).param_value == pytest.approx(0.8)
    upload_mission_retrying(m, MISSION)
    got = download_mission_retrying(m)
    assert [it.command for it in got] == [c[0] for c in MISSION]
    assert got[1].x == 5000 and got[1].z == pytest.approx(-0.6)
    assert_really_lossy(proxy)


def test_arm_take_off_and_land_through_a_lossy_link(lossy):
    m, proxy = lossy
    set_param_retrying(m, "MIS_TAKEOFF_ALT", 1.0)
    # Arming waits for the estimator; keep asking until the vehicle accepts.
    deadline = time.time() + 60
    while True:
        result, _ = command_retrying(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            break
        assert time.time() < deadline, f"arming refused: {result}"
        time.sleep(0.5)
    result, attempt = command_retrying(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    # A retry whose first copy got through is told "already flying": the take-off happened.
    assert result == mavlink.MAV_RESULT_ACCEPTED or (attempt > 0 and result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    pos = recv(m, "LOCAL_POSITION_NED", 30, cond=lambda p: -p.z > 0.95)
    assert not math.isnan(pos.z)
    result, attempt = command_retrying(m, mavlink.MAV_CMD_NAV_LAND)
    assert result == mavlink.MAV_RESULT_ACCEPTED or attempt > 0
    hb = recv(m, "HEARTBEAT", 60, cond=lambda h: h.get_srcComponent() == 1
              and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    assert_really_lossy(proxy)


async def retrying(what, call, attempts=10):
    """A MAVSDK call retried as a user (or QGC) would on a bad link."""
    last = None
    for _ in range(attempts):
        try:
            return await call()
        except Exception as e:  # MAVSDK raises a plugin-specific error per call
            last = e
            await asyncio.sleep(0.3)
    raise AssertionError(f"{what} failed {attempts} times: {last}")


async def mavsdk_through_proxy():
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with vehicle(MAVSDK_PORT) as system:
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        param, mission = ParamAsync(system), MissionRawAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable, 60)

        await retrying("set ATT_LQR_Q_RATE", lambda: param.set_param_float("ATT_LQR_Q_RATE", 0.06))
        got = await retrying("get ATT_LQR_Q_RATE", lambda: param.get_param_float("ATT_LQR_Q_RATE"))
        assert got == pytest.approx(0.06)
        everything = await retrying("get all params", param.get_all_params)
        assert len(everything.float_params) + len(everything.int_params) > 50

        items = [MissionItem(seq=i, frame=frame, command=cmd, current=int(i == 0), autocontinue=1,
                             param1=p1, param2=p2, param3=p3, param4=p4, x=x, y=y, z=z,
                             mission_type=0)
                 for i, (cmd, frame, p1, p2, p3, p4, x, y, z) in enumerate(MISSION)]
        await retrying("mission upload", lambda: mission.upload_mission(items))
        down = await retrying("mission download", mission.download_mission)
        assert [it.command for it in down] == [c[0] for c in MISSION]

        await retrying("set take-off altitude", lambda: action.set_takeoff_altitude(1.0))
        await retrying("arm", action.arm)
        await until(telemetry.subscribe_armed(), lambda a: a, 20)

        async def state(aiter):
            return await until(aiter, lambda v: True, 5)

        # A retry after a lost ACK is refused ("already flying", "landing"): then the state,
        # not the ACK, says whether the command was carried out.
        async def take_off():
            try:
                await action.takeoff()
            except Exception:
                if not await state(telemetry.subscribe_in_air()):
                    raise

        async def land():
            try:
                await action.land()
            except Exception:
                if str(await state(telemetry.subscribe_flight_mode())) != "LAND":
                    raise

        await retrying("take off", take_off)
        await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 0.95, 60)
        await retrying("land", land)
        await until(telemetry.subscribe_armed(), lambda a: not a, 90)


MAVSDK_PORT = 14640


def test_mavsdk_through_a_lossy_link(sitl):
    sitl(speedup="1", params_text=LOSSY_LINK_PARAMS)
    # The vehicle's offboard endpoint: 14580, pushing to 14540.
    proxy = LossyProxy(MAVSDK_PORT, vehicle_port=14580, listen_port=14540, proxy_port=14641, seed=2)
    try:
        asyncio.run(asyncio.wait_for(mavsdk_through_proxy(), 300))
        assert_really_lossy(proxy)
    finally:
        print("proxy:", proxy.stats)
        proxy.close()


# Each test its own client port, so a socket a finished test still holds cannot collide.
GCS_PORT = 14670
TUI_PORT = 14660


def test_gcs_through_a_lossy_link(sitl, tmp_path):
    import subprocess

    from sitl import BIN, ROOT

    sitl(speedup="1")
    proxy = LossyProxy(GCS_PORT, seed=3)
    conn = ["--connect", f"udpin:127.0.0.1:{GCS_PORT}"]

    gave_up = []

    def gcs(*args, timeout=120):
        # Each command gives up after 7-9 attempts, about 1 % of the time through 30 % loss
        # each way (protocol/src/timing.rs); nine commands made the test fail about one run
        # in ten. A user who reads "no answer from the vehicle" types the command again: so
        # does the test, once, and counts it. A take-off whose ACK was lost is refused when
        # typed again ("already flying"): then the vehicle's state says it flew. The 1 Hz
        # heartbeat is lost five times running 0.3 % of the time, and the fresh process
        # then says "no vehicle heartbeat ... within 5 s" (seen once in ten runs): the user
        # types that command again too.
        out = subprocess.run([str(BIN / "gcs"), *args, *conn], capture_output=True, text=True, timeout=timeout)
        lost = (out.returncode == 3 and "no answer from the vehicle" in out.stderr) or (
            out.returncode == 2 and "no vehicle heartbeat" in out.stderr)
        if lost:
            gave_up.append((args, out.stderr.strip()))
            out = subprocess.run([str(BIN / "gcs"), *args, *conn], capture_output=True, text=True, timeout=timeout)
            if args[0] == "takeoff" and "already flying" in out.stderr:
                return out.stdout
        assert out.returncode == 0, (args, out.stdout, out.stderr)
        return out.stdout

    try:
        listing = gcs("param", "list")
        assert "ATT_LQR_R" in listing and "MIS_TAKEOFF_ALT" in listing
        gcs("param", "set", "MIS_TAKEOFF_ALT", "0.8")
        assert "0.8" in gcs("param", "get", "MIS_TAKEOFF_ALT")
        # Through 30 % loss each way, a fresh gcs process's heartbeat wait and resends took
        # more than the 10 s default between `arm` and `takeoff` once in CI, and the vehicle
        # disarmed as PX4 would ("Takeoff denied: disarmed"). That is tested elsewhere;
        # here the link is under test.
        gcs("param", "set", "COM_DISARM_PRFLT", "60")
        gcs("mission", "upload", str(ROOT / "missions" / "seed-hover.toml"))
        down = tmp_path / "down.toml"
        gcs("mission", "download", str(down))
        assert "takeoff" in down.read_text()
        gcs("arm")
        gcs("takeoff", "1.0")
        gcs("land")
        print("commands typed again:", gave_up)
        # About 0.1 retypes a run (one run in ten needed one): two in a run came once in
        # ~200 (Poisson), seen in a local run; three would be one in ~6,000.
        assert len(gave_up) <= 2, gave_up
        assert_really_lossy(proxy)
    finally:
        print("proxy:", proxy.stats)
        proxy.close()


@pytest.mark.skipif(__import__("shutil").which("tmux") is None, reason="tmux is installed by .ci/run")
def test_tui_shows_the_link_loss(sitl, tmp_path):
    import re
    import subprocess

    from sitl import BIN

    sitl(speedup="1")
    proxy = LossyProxy(TUI_PORT, seed=4)
    tmux = ["tmux", "-L", "lossy-test"]
    session = "gcs-lossy"
    subprocess.run([*tmux, "new-session", "-d", "-s", session, "-x", "100", "-y", "24",
                    f"{BIN / 'gcs'} --logs {tmp_path} --connect udpin:127.0.0.1:{TUI_PORT}"], check=True)
    try:
        losses = []
        deadline = time.time() + 40
        while time.time() < deadline and len(losses) < 10:
            pane = subprocess.run([*tmux, "capture-pane", "-p", "-t", session],
                                  capture_output=True, text=True).stdout
            m = re.search(r"LINK OK .* loss ([0-9.]+)%", pane)
            if m:
                losses.append(float(m.group(1)))
            time.sleep(1.0)
        assert len(losses) >= 5, pane
        # The header's loss is the downlink's, from MAVLink sequence gaps: about 30 %.
        late = losses[-1]
        print("TUI loss readings:", losses, "proxy:", proxy.stats["down"])
        assert 20.0 < late < 40.0, losses
    finally:
        subprocess.run([*tmux, "kill-server"], capture_output=True)
        proxy.close()
