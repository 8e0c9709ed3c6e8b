"""A hard landing and a ground strike, then a second flight: the estimate follows the truth
(sim-bridge --truth) again, GPS is used, and no failsafe fires. The strike is a
DO_REPOSITION to 3 m AMSL in MAV_FRAME_GLOBAL_INT, 485 m below home, as the frame mix-up of
issue 30 made a relative 3 m: it descends into the ground at its full descent rate, is
detected landed there and disarms. The hard landing is a kill at 2 m (a free fall)."""

import math

from mav import arm, command, connect, gcs_heartbeat, mavlink, recv
from test_position import wait_truth

HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0
NAN = float("nan")


def take_off_2m(m):
    arm(m)
    result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, HOME_ALT + 2.0)
    assert result == mavlink.MAV_RESULT_ACCEPTED, texts
    recv(m, "LOCAL_POSITION_NED", 60, cond=lambda p: -p.z > 1.9)


def watch(m, seconds, texts):
    """LOCAL_POSITION_NED over `seconds` of vehicle time; STATUSTEXTs go to `texts`."""
    out, t_end = [], None
    while True:
        gcs_heartbeat(m)
        msg = recv(m, ["LOCAL_POSITION_NED", "STATUSTEXT"], 10)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
            continue
        t = msg.time_boot_ms * 1e-3
        t_end = t_end or t + seconds
        out.append((t, msg.x, msg.y, msg.z, msg.vz))
        if t >= t_end:
            return out


def second_flight_error(m, truth, texts):
    """Takes off again and hovers 10 s: the largest horizontal |estimate - truth|, m."""
    take_off_2m(m)
    est = watch(m, 10.0, texts)
    rows = wait_truth(truth, est[-1][0])
    worst = 0.0
    for t, x, y, _, _ in est:
        r = min(rows, key=lambda r: abs(r[0] - t))
        worst = max(worst, math.hypot(x - r[1], y - r[2]))
    return worst


def test_after_a_ground_strike_and_a_hard_landing_the_next_flight_is_estimated_and_flies(sitl, tmp_path):
    truth = tmp_path / "truth.csv"
    sitl(speedup="5", extra=["--truth", str(truth)])
    m = connect()
    texts = []
    take_off_2m(m)
    # Into the ground: 3 m below home, AMSL.
    m.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                           -1, 1, 0, NAN, int(HOME_LAT * 1e7), int(HOME_LON * 1e7), 3.0)
    strike = watch(m, 30.0, texts)
    v_strike = max(p[4] for p in strike)
    rows = wait_truth(truth, strike[-1][0])
    print(f"ground strike at {v_strike:.2f} m/s (estimated descent rate)")
    assert v_strike > 2.0, v_strike
    assert rows[-1][3] > -0.2, f"the truth has it {-rows[-1][3]:.2f} m up, not on the ground"
    # Held into the ground, it is landed as a landing is, and COM_DISARM_LAND disarms it.
    assert "Landing detected" in texts, texts
    recv(m, "HEARTBEAT", 20, cond=lambda h: h.get_srcComponent() == 1 and not h.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    after_strike = second_flight_error(m, truth, texts)
    # The hard landing: motors cut at 2 m.
    result, said = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert result == mavlink.MAV_RESULT_ACCEPTED, said
    drop = watch(m, 6.0, texts)
    v_drop = max(p[4] for p in drop)
    print(f"hard landing at {v_drop:.2f} m/s")
    assert v_drop > 4.0, v_drop
    after_drop = second_flight_error(m, truth, texts)
    print(f"next flight's largest horizontal estimate error: after the strike {after_strike:.3f} m, "
          f"after the hard landing {after_drop:.3f} m")
    assert after_strike < 0.3, after_strike
    assert after_drop < 0.3, after_drop
    bad = [t for t in texts if "not good enough" in t or "Failsafe" in t]
    assert not bad, bad
    st = recv(m, "SYS_STATUS", 5)
    assert st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
