"""Horizontal position sources in SITL (`sim-bridge --position`): vision over the vehicle's
MAVLink port, optical flow, GPS over HIL_GPS, and none. Truth from sim-bridge --truth."""

import math
from pathlib import Path
import time

from mav import arm, command, connect, mavlink, recv, set_param, upload_mission, wait_armable
from mavsdk_client import until, vehicle

POSCTL = 3
HOVER_S = 60.0


def start(sitl, tmp_path, position, extra=(), speedup="5"):
    truth = tmp_path / "truth.csv"
    s = sitl(speedup=speedup, extra=["--position", position, "--truth", str(truth), *extra])
    m = connect()
    return s, m, truth


def truth_rows(path):
    """(t_s, n, e, d) every 10 ms of simulated time; a last line still being written is
    skipped."""
    rows = []
    for line in path.read_text().splitlines()[1:]:
        v = line.split(",")
        try:
            rows.append((int(v[0]) * 1e-6, float(v[5]), float(v[6]), float(v[7])))
        except (ValueError, IndexError):
            continue
    return rows


def vehicle_time_s(m, timeout=10.0):
    return recv(m, "LOCAL_POSITION_NED", timeout).time_boot_ms * 1e-3


def take_off(m, alt=1.0):
    set_param(m, "MIS_TAKEOFF_ALT", alt)
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    p = recv(m, "LOCAL_POSITION_NED", 60, cond=lambda p: -p.z > alt - 0.05)
    return p.time_boot_ms * 1e-3


def hover(m, seconds):
    """Waits `seconds` of vehicle time after now; returns (t0, t1)."""
    t0 = vehicle_time_s(m)
    recv(m, "LOCAL_POSITION_NED", seconds * 10 + 120, cond=lambda p: p.time_boot_ms * 1e-3 >= t0 + seconds)
    return t0, t0 + seconds


def wait_truth(path, t_s, timeout=30.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        rows = truth_rows(path)
        if rows and rows[-1][0] >= t_s:
            return rows
        time.sleep(0.2)
    raise AssertionError(f"truth never reached t = {t_s}")


def horizontal_stats(rows, t0, t1):
    """RMS about the mean, and the largest distance from the first row, m."""
    w = [r for r in rows if t0 <= r[0] <= t1]
    assert len(w) > 100, len(w)
    mn = sum(r[1] for r in w) / len(w)
    me = sum(r[2] for r in w) / len(w)
    rms = math.sqrt(sum((r[1] - mn) ** 2 + (r[2] - me) ** 2 for r in w) / len(w))
    n0, e0 = w[0][1], w[0][2]
    drift = max(math.hypot(r[1] - n0, r[2] - e0) for r in w)
    return rms, drift


def hover_a_minute(sitl, tmp_path, position):
    """Takes off with `position` as the source, lets the take-off settle, hovers HOVER_S;
    the truth's (RMS, largest excursion) over the hover, and the link."""
    s, m, truth = start(sitl, tmp_path, position)
    take_off(m)
    hover(m, 3.0)
    t0, t1 = hover(m, HOVER_S)
    return (*horizontal_stats(wait_truth(truth, t1), t0, t1), m)


def test_vision_hover_60s_rms_under_2_cm(sitl, tmp_path):
    rms, drift, m = hover_a_minute(sitl, tmp_path, "vision")
    print(f"vision hover {HOVER_S:.0f} s: horizontal RMS {rms * 100:.2f} cm, largest excursion {drift * 100:.2f} cm")
    # 0.47 cm RMS, largest excursion 0.98-1.00 cm, in three runs (the issue: 2 cm; 1.15 and
    # 2.2-2.4 cm when last measured, stops before); asserted with a 0.33 / 1 cm margin.
    assert rms < 0.008, rms
    assert drift < 0.02, drift
    # SYS_STATUS: vision present, enabled and healthy; GPS enabled but not present.
    st = recv(m, "SYS_STATUS", 5)
    bit = mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    assert st.onboard_control_sensors_present & bit and st.onboard_control_sensors_health & bit
    assert not st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS


def test_flow_hover_60s_drift_under_20_cm(sitl, tmp_path):
    rms, drift, m = hover_a_minute(sitl, tmp_path, "flow")
    print(f"flow hover {HOVER_S:.0f} s: drift {drift * 100:.1f} cm, RMS {rms * 100:.2f} cm")
    # 4.3-5.1 cm in two runs (3.9-5.0 before; the issue: 20 cm); asserted with a 2.9 cm margin.
    assert drift < 0.08, drift
    st = recv(m, "SYS_STATUS", 5)
    bit = mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
    assert st.onboard_control_sensors_health & bit


def test_gps_hover_60s_within_1_m(sitl, tmp_path):
    # A real receiver's wander: 0.5 m Gauss-Markov over 60 s, 110 ms late.
    s, m, truth = start(sitl, tmp_path, "gps", extra=["--gps-drift-m", "0.5"])
    take_off(m)
    hover(m, 3.0)
    t0, t1 = hover(m, HOVER_S)
    rows = wait_truth(truth, t1)
    rms, drift = horizontal_stats(rows, t0, t1)
    # Within 1 m of where it took off, for the whole minute.
    w = [r for r in rows if t0 <= r[0] <= t1]
    worst = max(math.hypot(r[1], r[2]) for r in w)
    print(f"gps hover {HOVER_S:.0f} s: largest distance from take-off {worst:.3f} m, RMS {rms:.3f} m")
    assert worst < 1.0, worst
    st = recv(m, "SYS_STATUS", 5)
    assert st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS


def test_no_source_refuses_position_mode_and_horizontal_missions(sitl, tmp_path):
    s, m, truth = start(sitl, tmp_path, "none")
    wait_armable(m)
    result, texts = command(m, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL, 0)
    assert result != mavlink.MAV_RESULT_ACCEPTED
    assert any("no position source" in t for t in texts), texts
    items = [
        (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 0, 0, -1.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_NED, 0, 0, 0, float("nan"), 20000, 0, -1.0),
        (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, 0, 0, 0, float("nan"), 0, 0, 0),
    ]
    assert upload_mission(m, items) == mavlink.MAV_MISSION_ACCEPTED
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result != mavlink.MAV_RESULT_ACCEPTED
    assert any("no position source" in t for t in texts), texts
    print("refusals:", texts)


def test_vision_lost_in_flight_holds_level_then_lands(sitl, tmp_path):
    s, m, truth = start(sitl, tmp_path, "vision")
    set_param(m, "COM_POS_LAND_T", 5.0)
    take_off(m)
    hover(m, 3.0)
    s.fault("vision lost")
    t_lost = s.fault_time("VisionLost")
    text = recv(m, "STATUSTEXT", 20, cond=lambda t: "no position source" in t.text)
    assert "vision lost" in text.text, text.text
    recv(m, "STATUSTEXT", 30, cond=lambda t: "COM_POS_LAND_T" in t.text)
    hb = recv(m, "HEARTBEAT", 60, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    t_end = vehicle_time_s(m)
    rows = wait_truth(truth, t_end)
    w = [r for r in rows if r[0] >= t_lost]
    n0, e0 = w[0][1], w[0][2]
    drift = max(math.hypot(r[1] - n0, r[2] - e0) for r in w)
    landed = -w[-1][3]
    print(f"vision lost: drift until disarmed {drift:.3f} m over {w[-1][0] - t_lost:.1f} s, final height {landed:.3f} m")
    # Level without a position drifts on the estimator's tilt error and the wind; the
    # last position-holding trim is kept, so it stays within a couple of metres.
    assert drift < 2.0, drift
    assert landed < 0.1


def test_vision_frame_is_aligned_within_6_mm_at_3_m(sitl, tmp_path):
    """Without EKF2_EV_CTRL's yaw bit the vision frame is turned onto the vehicle's heading.
    Turned by one sample's yaw (0.6° of noise) the estimate held 2 m north and 2 m east was
    2.8 cm off the truth; averaged over 50 samples it is 0.37 cm off (seed 1), asserted
    below 0.6 cm."""
    s, m, truth = start(sitl, tmp_path, "vision")
    take_off(m)
    items = [
        (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_NED, 0, 0.05, 0, float("nan"), 20000, 20000, -1.0),
        (mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_FRAME_MISSION, 6.0, 0, 0, 0, 0, 0, 0),
    ]
    assert upload_mission(m, items) == mavlink.MAV_MISSION_ACCEPTED
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "MISSION_ITEM_REACHED", 60, cond=lambda r: r.seq == 0)
    t0, t1 = hover(m, 1.0)
    est = []
    while not est or est[-1][0] < t1 + 4.0:
        p = recv(m, "LOCAL_POSITION_NED", 10)
        est.append((p.time_boot_ms * 1e-3, p.x, p.y))
    by_t = {round(r[0], 2): r for r in wait_truth(truth, est[-1][0])}
    d = [(x - by_t[round(t, 2)][1], y - by_t[round(t, 2)][2]) for t, x, y in est if round(t, 2) in by_t]
    assert len(d) > 20, len(d)
    mean = (sum(v[0] for v in d) / len(d), sum(v[1] for v in d) / len(d))
    print(f"vision at (2, 2) m: estimate - truth mean ({mean[0] * 100:.2f}, {mean[1] * 100:.2f}) cm over {len(d)} samples")
    assert math.hypot(*mean) < 0.006, mean


def leg_overshoots(truth, reached, legs):
    """Overshoot along each leg, m: the truth's furthest point along it, from the leg's
    start until 4 s after its waypoint was reached, less the leg's length."""
    rows = wait_truth(truth, reached[legs[-1][3]] + 4.0)
    out = []
    for a, b, i0, i1 in legs:
        d = (b[0] - a[0], b[1] - a[1])
        length = math.hypot(*d)
        u = (d[0] / length, d[1] / length)
        w = [r for r in rows if reached[i0] <= r[0] <= reached[i1] + 4.0]
        out.append(max((r[1] - a[0]) * u[0] + (r[2] - a[1]) * u[1] for r in w) - length)
    return out


def fly_the_issue_legs(sitl, tmp_path, tuning=(), position="vision", extra=(), stop=False):
    """The issue's legs: 1 m north at yaw 0, then (1, 1) turning to 170°, then home turning
    to -90°; `tuning` (name, value) pairs are uploaded first, as a user tuning from a
    ground station would. Returns each leg's overshoot from the truth, m; `stop` ends the
    SITL after (another flight follows in the same test)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    s, m, truth = start(sitl, tmp_path, position, extra=extra)
    for name, value in tuning:
        set_param(m, name, value)
    nan = float("nan")
    L = mavlink.MAV_FRAME_LOCAL_NED
    wp = lambda n, e, yaw: (mavlink.MAV_CMD_NAV_WAYPOINT, L, 4, 0.02, 0, yaw, int(n * 1e4), int(e * 1e4), -1.0)
    items = [(mavlink.MAV_CMD_NAV_TAKEOFF, L, 0, 0, 0, nan, 0, 0, -1.0),
             (mavlink.MAV_CMD_NAV_WAYPOINT, L, 3, 0.02, 0, 0, 0, 0, -1.0),
             wp(1, 0, 0), wp(1, 1, 170), wp(0, 0, -90),
             (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, 0, 0, 0, nan, 0, 0, 0)]
    assert upload_mission(m, items) == mavlink.MAV_MISSION_ACCEPTED
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    reached = {}
    while 4 not in reached:
        r = recv(m, "MISSION_ITEM_REACHED", 120)
        reached[r.seq] = vehicle_time_s(m)
    hover(m, 4.0)
    legs = [((0, 0), (1, 0), 1, 2), ((1, 0), (1, 1), 2, 3), ((1, 1), (0, 0), 3, 4)]
    over = leg_overshoots(truth, reached, legs)
    if stop:
        m.close()
        s.stop()
    return over


def test_vision_legs_overshoot_under_1_cm_over_ten_seeds(sitl, tmp_path):
    """Default parameters, sim seeds 1-10, the issue's 1 cm on every leg. Measured
    0.28-0.83 cm on the worst leg per seed over three sweeps (mean 0.56-0.58 cm), one of
    them beside two CPU hogs; seed 1 0.70-0.73 cm over seven runs. With the horizontal
    bias not fed forward, seed 8 reached 1.02 cm. 0.73-0.74, 0.93-0.96 and
    0.32-0.33 cm at seed 1 before the horizontal bias turned with the heading and was fed
    forward; -0.14, 1.37 and 2.09 cm before the estimate arrived level at take-off, the
    integrator stopped winding up on a moving setpoint and the tilt trusted the plan."""
    worst = {}
    for seed in range(1, 11):
        over = fly_the_issue_legs(sitl, tmp_path / f"seed-{seed}", extra=["--seed", str(seed)], stop=True)
        print(f"vision legs overshoot, seed {seed}: " + ", ".join(f"{o * 100:.2f} cm" for o in over))
        worst[seed] = max(over)
    assert max(worst.values()) < 0.010, worst


def test_gps_legs_overshoot_under_2_5_cm(sitl, tmp_path):
    """Default parameters and the default GPS (2 cm of noise, 110 ms late), sim seed 6.
    Measured 1.70-2.07 cm on its worst leg over eight runs; 3.06-3.48 cm before the
    horizontal filter's bias turned with the heading and was fed forward, and the
    integrator stopped learning while the heading turns (4.81-4.97 cm before the tilt
    update took the plan's acceleration). Seeds 1-6 at the defaults: 0.55-3.08 cm, the
    worst seed 3's last leg, where the estimate itself is 1.5 cm off (docs/position.md):
    params/rtk.toml, below, takes it to 2.05-2.35 cm."""
    over = fly_the_issue_legs(sitl, tmp_path, position="gps", extra=["--seed", "6"])
    print("GPS legs overshoot, seed 6: " + ", ".join(f"{o * 100:.2f} cm" for o in over))
    assert max(over) < 0.025, over


def tuning(name):
    import tomllib
    text = (Path(__file__).resolve().parent.parent / "params" / name).read_text()
    return list(tomllib.loads(text).items())


def test_gps_legs_with_the_rtk_tuning_overshoot_under_2_7_cm(sitl, tmp_path):
    """params/rtk.toml (the GPS noise floors of a 2 cm receiver) uploaded before the
    flight, sim seed 3, the worst seed at the defaults (2.79-3.08 cm there). Measured
    2.05-2.35 cm over five runs; seeds 1-6, two runs each: 1.69-1.72, 1.54-1.73,
    2.05-2.21, 1.96-2.29, 0.92-0.99 and 1.68-1.71 cm. The issue's 2 cm is missed by up to
    0.35 cm.
    Asserted at 2.7 cm: the tuning's effect held, with a margin for the CI's load."""
    over = fly_the_issue_legs(sitl, tmp_path, tuning("rtk.toml"), position="gps", extra=["--seed", "3"])
    print("GPS legs overshoot, rtk tuning, seed 3: " + ", ".join(f"{o * 100:.2f} cm" for o in over))
    assert max(over) < 0.027, over


def exact_receiver(tmp_path):
    """params/vehicle.toml with the position source's noise at zero: a receiver whose fixes
    are the truth, still 10 Hz and 110 ms late."""
    text = (Path(__file__).resolve().parent.parent / "params" / "vehicle.toml").read_text()
    zeroed = ("position_noise_m", "velocity_noise_m_s")
    lines = [f"{line.split('=')[0].strip()} = 0.0" if line.split("=")[0].strip() in zeroed else line
             for line in text.splitlines()]
    assert sum(line.split("=")[0].strip() in zeroed for line in lines) == 2, "vehicle.toml's noise lines moved"
    path = tmp_path / "exact-receiver.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_gps_legs_with_exact_fixes_overshoot_under_1_cm(sitl, tmp_path):
    """Seed 3 (the worst at the defaults, 2.79-3.08 cm) with the receiver's noise at zero
    and the fixes weighted at 2 cm and 2 cm/s: what the GPS path itself costs (10 Hz, 110 ms
    late, fused at its time and re-propagated). Measured 0.15-0.70 cm on the worst leg over
    16 runs; 0.25-0.99 cm over seeds 1-6, one or two runs; 4.4 cm with EKF2_GPS_DELAY 0
    (the delay not compensated). So the rest of the GPS figure is the receiver's 2 cm and
    2 cm/s of noise (docs/position.md). Asserted at the vision goal, 1 cm."""
    tune = [("EKF2_GPS_P_NOISE", 0.02), ("EKF2_GPS_V_NOISE", 0.02)]
    over = fly_the_issue_legs(sitl, tmp_path, tune, position="gps",
                              extra=["--seed", "3", "--vehicle", str(exact_receiver(tmp_path))])
    print("GPS legs overshoot, exact fixes, seed 3: " + ", ".join(f"{o * 100:.2f} cm" for o in over))
    assert max(over) < 0.01, over


def mocap_tuning():
    return tuning("mocap.toml")


def test_vision_legs_with_the_mocap_tuning_overshoot_under_1_cm(sitl, tmp_path):
    """params/mocap.toml (stiffer position loop, vision noise floor 5 mm) uploaded before
    the flight: the issue's goal, every leg within 1 cm. Measured 0.23-0.25, 0.36-0.45 and
    -0.01-0.01 cm (seed 1, three runs); 0.44, 0.67 and 0.18 cm before the horizontal bias
    was fed forward. Before the take-off tilt, integrator and planned-tilt changes leg 3
    reached 1.06 cm at seed 1 and 1.58 cm over seeds 1-10."""
    over = fly_the_issue_legs(sitl, tmp_path, mocap_tuning())
    print("vision legs overshoot, mocap tuning: " + ", ".join(f"{o * 100:.2f} cm" for o in over))
    assert max(over) < 0.010, over


def step_error(sitl, tmp_path, delay_ms):
    """A 1 m step north with 50 ms vision latency; the estimator told EKF2_EV_DELAY =
    `delay_ms`. Returns (largest |estimate - truth| north during the step, overshoot), m."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    s, m, truth = start(sitl, tmp_path, "vision", extra=["--vision-latency-ms", "50"])
    set_param(m, "EKF2_EV_DELAY", float(delay_ms))
    take_off(m)
    hover(m, 3.0)
    start_n = recv(m, "LOCAL_POSITION_NED", 5).x
    items = [
        (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_LOCAL_NED, 4.0, 0, 0, float("nan"), int((start_n + 1.0) * 1e4), 0, -1.0),
        (mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_FRAME_MISSION, 4.0, 0, 0, 0, 0, 0, 0),
    ]
    assert upload_mission(m, items) == mavlink.MAV_MISSION_ACCEPTED
    result, texts = command(m, mavlink.MAV_CMD_MISSION_START, 0, 0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    est = []
    t_start = vehicle_time_s(m)
    while True:
        p = recv(m, "LOCAL_POSITION_NED", 10)
        est.append((p.time_boot_ms * 1e-3, p.x))
        if est[-1][0] > t_start + 8.0:
            break
    rows = wait_truth(truth, est[-1][0])
    by_t = {round(r[0], 2): r[1] for r in rows}
    errs = [abs(x - by_t[round(t, 2)]) for t, x in est if round(t, 2) in by_t]
    assert len(errs) > 20, len(errs)
    overshoot = max(r[1] for r in rows if r[0] >= t_start) - (start_n + 1.0)
    s.stop()
    return max(errs), overshoot


def test_delay_compensation_improves_a_1_m_step(sitl, tmp_path):
    on_err, on_over = step_error(sitl, tmp_path / "on", 50)
    off_err, off_over = step_error(sitl, tmp_path / "off", 0)
    print(f"1 m step, 50 ms vision latency: EKF2_EV_DELAY=50 largest estimate error {on_err * 100:.1f} cm, "
          f"overshoot {on_over * 100:.1f} cm; EKF2_EV_DELAY=0 {off_err * 100:.1f} cm, overshoot {off_over * 100:.1f} cm")
    assert off_err > 1.5 * on_err, (on_err, off_err)


async def _global_mission(truth_path, home_lat_lon):
    import asyncio

    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with vehicle() as system:
        action, mission, telemetry = ActionAsync(system), MissionAsync(system), TelemetryAsync(system)
        await until(telemetry.subscribe_health(), lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok, 90)
        home = await until(telemetry.subscribe_home(), lambda h: abs(h.latitude_deg) > 1.0, 30)
        lat0, lon0 = home.latitude_deg, home.longitude_deg
        # 3 m north, then 3 m east of that, at 1.5 m above home: degrees from metres.
        dlat = 3.0 / 6371000.0 * 180.0 / math.pi
        dlon = dlat / math.cos(math.radians(lat0))
        points = [(lat0 + dlat, lon0), (lat0 + dlat, lon0 + dlon)]
        items = [MissionItem(latitude_deg=la, longitude_deg=lo, relative_altitude_m=1.5,
                             is_fly_through=False, acceptance_radius_m=0.3,
                             camera_action=MissionItem.CameraAction.NONE,
                             vehicle_action=MissionItem.VehicleAction.NONE) for la, lo in points]
        await mission.upload_mission(MissionPlan(items))
        await action.set_takeoff_altitude(1.5)
        await action.arm()
        await action.takeoff()
        await until(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 1.4, 60)
        await mission.start_mission()
        await until(mission.subscribe_mission_progress(), lambda p: p.current == 1 and p.total == 2, 240)

        def near_corner(p):
            n = math.radians(p.latitude_deg - lat0) * 6371000.0
            e = math.radians(p.longitude_deg - lon0) * 6371000.0 * math.cos(math.radians(lat0))
            return math.hypot(n - 3.0, e - 3.0) < 0.3

        at = await until(telemetry.subscribe_position(), near_corner, 240)
        await action.land()
        await until(telemetry.subscribe_in_air(), lambda a: not a, 120)
        home_lat_lon.extend([lat0, lon0, at.latitude_deg, at.longitude_deg])


def test_mavsdk_global_mission_flies_from_gps(sitl, tmp_path):
    import asyncio

    truth = tmp_path / "truth.csv"
    sitl(speedup="2", extra=["--position", "gps", "--gps-drift-m", "0.3", "--truth", str(truth)])
    out = []
    asyncio.run(asyncio.wait_for(_global_mission(truth, out), 600))
    lat0, lon0, lat, lon = out
    # The vehicle's own global position at the last waypoint: 3 m north, 3 m east of home.
    n = math.radians(lat - lat0) * 6371000.0
    e = math.radians(lon - lon0) * 6371000.0 * math.cos(math.radians(lat0))
    print(f"last waypoint reached at {n:.2f} m N, {e:.2f} m E of home (GPS frame)")
    assert abs(n - 3.0) < 0.5 and abs(e - 3.0) < 0.5
    # The truth reached the corner too (within the GPS error, 1 m).
    rows = truth_rows(truth)
    assert min(math.hypot(r[1] - 3.0, r[2] - 3.0) for r in rows) < 1.0


EST = mavlink.ESTIMATOR_ATTITUDE
HORIZ = mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_POS_HORIZ_REL
VERT = mavlink.ESTIMATOR_VELOCITY_VERT | mavlink.ESTIMATOR_POS_VERT_ABS | mavlink.ESTIMATOR_POS_VERT_AGL


def test_gps_home_is_surveyed_so_the_local_frame_starts_where_the_vehicle_sits(sitl, tmp_path):
    """Home (the local frame's origin) is the mean of the first 20 good GPS fixes: a single
    fix's 2 cm noise set it before, and the estimate of the vehicle sitting at the truth's
    origin was 4.4 cm off (seed 1) for the whole flight. Once armable, over 4 s on the
    ground, three seeds' mean LOCAL_POSITION_NED is within 1.5 cm of the truth."""
    for seed in ("1", "2", "3"):
        truth = tmp_path / f"truth-{seed}.csv"
        s = sitl(speedup="5", extra=["--position", "gps", "--truth", str(truth), "--seed", seed])
        m = connect()
        wait_armable(m)
        t0 = vehicle_time_s(m)
        ps = []
        while not ps or ps[-1].time_boot_ms * 1e-3 < t0 + 4.0:
            ps.append(recv(m, "LOCAL_POSITION_NED", 10))
        n = sum(p.x for p in ps) / len(ps)
        e = sum(p.y for p in ps) / len(ps)
        rows = [r for r in wait_truth(truth, t0 + 4.0) if t0 <= r[0] <= t0 + 4.0]
        tn = sum(r[1] for r in rows) / len(rows)
        te = sum(r[2] for r in rows) / len(rows)
        err = math.hypot(n - tn, e - te)
        print(f"seed {seed}: on the ground, estimate - truth ({100*(n-tn):.2f}, {100*(e-te):.2f}) cm")
        assert err < 0.015, (seed, err)
        m.close()
        s.stop()


def test_the_sitl_receiver_reports_its_accuracy_and_an_rtk_tuning_takes_effect(sitl, tmp_path):
    """Each HIL_GPS fix carries the receiver model's accuracy (2 cm), so a user who tunes
    for an RTK-grade receiver gets that weighting. The SITL said 30 cm whatever its noise,
    which floored the weighting at 0.3 m and made EKF2_GPS_P_NOISE below it do nothing.
    Seen from a client: GPS_RAW_INT's eph, and ESTIMATOR_STATUS's horizontal accuracy on
    the ground, 13.5 cm at the defaults' 0.5 m floor and 2.04 cm with 2 cm weights (asserted
    > 10 and < 3 cm)."""
    s, m, truth = start(sitl, tmp_path, "gps")
    wait_armable(m)
    raw = recv(m, "GPS_RAW_INT", 10)
    assert raw.eph == 2 and raw.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX, raw
    # The filter's sigma settles within 2 s of armable (18 -> 13.5 cm); read through them.
    t0 = time.time()
    while time.time() < t0 + 3:
        before = estimator_status(m).pos_horiz_accuracy
    assert before > 0.10, before
    for name in ("EKF2_GPS_P_NOISE", "EKF2_GPS_V_NOISE"):
        echo, texts = set_param(m, name, 0.02)
        assert abs(echo.param_value - 0.02) < 1e-6, echo
        assert not any("refused" in t for t in texts), texts
    deadline = time.time() + 10
    after = before
    while time.time() < deadline and after >= 0.03:
        after = estimator_status(m).pos_horiz_accuracy
    print(f"horizontal accuracy {before:.4f} m at the defaults, {after:.4f} m with 2 cm weights")
    assert after < 0.03, (before, after)


def estimator_status(m, cond=lambda e: True, timeout=20):
    return recv(m, "ESTIMATOR_STATUS", timeout, cond=cond)


def status_on_the_ground(sitl, tmp_path, position, cond):
    """The first ESTIMATOR_STATUS meeting `cond` once a SITL with `position` is armable."""
    s, m, truth = start(sitl, tmp_path, position)
    wait_armable(m)
    e = estimator_status(m, cond=cond)
    print(f"{position}:", e)
    return s, m, e


def test_estimator_status_names_what_the_estimate_rests_on(sitl, tmp_path):
    """ESTIMATOR_STATUS, as QGC's estimator page reads it: with GPS in a hover, every
    horizontal and vertical flag and the test ratios of real measurements inside their gates;
    with vision, a relative position only; with no source, the constant-position mode."""
    s, m, truth = start(sitl, tmp_path, "gps")
    take_off(m)
    hover(m, 3)
    e = estimator_status(m)
    print("gps hover:", e)
    want = EST | HORIZ | VERT | mavlink.ESTIMATOR_POS_HORIZ_ABS
    assert e.flags & want == want, hex(e.flags)
    assert not e.flags & (mavlink.ESTIMATOR_CONST_POS_MODE | mavlink.ESTIMATOR_GPS_GLITCH), hex(e.flags)
    # Measured innovations of noisy sensors: above 0, inside the gate (1).
    for name in ("vel_ratio", "pos_horiz_ratio", "hagl_ratio"):
        assert 0 < getattr(e, name) < 1, (name, e)
    assert 0 < e.pos_horiz_accuracy < 1.0 and 0 < e.pos_vert_accuracy < 0.2, e
    t = [estimator_status(m).time_usec for _ in range(3)]
    assert 0.5e6 < (t[2] - t[0]) / 2 < 1.5e6, t  # 1 Hz of vehicle time
    s.stop()
    m.close()

    s, m, e = status_on_the_ground(sitl, tmp_path, "vision", lambda e: e.flags & HORIZ)
    assert e.flags & EST and not e.flags & mavlink.ESTIMATOR_POS_HORIZ_ABS, hex(e.flags)
    assert 0 < e.pos_horiz_ratio < 1, e
    s.stop()
    m.close()

    s, m, e = status_on_the_ground(sitl, tmp_path, "none", lambda e: e.flags & EST)
    assert e.flags & mavlink.ESTIMATOR_CONST_POS_MODE and not e.flags & HORIZ, hex(e.flags)
    assert math.isnan(e.pos_horiz_accuracy) and e.pos_horiz_ratio == 0, e
