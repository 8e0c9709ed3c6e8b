"""The battery in SITL: sim-bridge's 3S pack (charge curve, 25 mOhm sag, thrust falling
with voltage) reaches the autopilot as power-monitor readings; the autopilot estimates the
charge itself. Checked from pymavlink: BATTERY_STATUS, SYS_STATUS and STATUSTEXT.

Sim charge -> the autopilot's estimate at rest (BAT_V_EMPTY 3.5, BAT_V_CHARGED 4.05 V/cell,
linear): 20 % (3.70 V/cell) -> 36 %; 12 % (3.62 V) -> 22 %; 6.8 % (3.536 V) -> 6.5 %, Critical."""

import time

from mav import arm, command, connect, mavlink, recv, wait_armable

LOW = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
CRITICAL = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL


def battery_texts(seen):
    return [t for t in seen if "attery" in t]


def collect(m, seconds, until=None):
    """Messages for `seconds` (or until `until(msg)`): (statustexts, battery statuses)."""
    texts, status = [], []
    deadline = time.time() + seconds
    while time.time() < deadline:
        msg = recv(m, ["STATUSTEXT", "BATTERY_STATUS", "LOCAL_POSITION_NED"], 5)
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg.get_type() == "BATTERY_STATUS":
            status.append(msg)
        if until is not None and until(msg):
            break
    return texts, status


def wait_remaining(m, lo, hi, timeout=20):
    return recv(m, "BATTERY_STATUS", timeout, cond=lambda b: lo <= b.battery_remaining <= hi)


def test_a_battery_drained_in_flight_warns_then_returns_and_lands_without_a_false_trigger_at_take_off(sitl):
    s = sitl(speedup="10")
    m = connect()
    try:
        s.fault("battery 20")
        b = wait_remaining(m, 30, 42)
        print(f"on the ground at sim 20 %: {b.voltages[0] / 1000:.3f} V, {b.battery_remaining} %")
        m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
        recv(m, "PARAM_VALUE", 5, cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
        arm(m)
        result, texts = command(m, mavlink.MAV_CMD_NAV_TAKEOFF)
        assert result == mavlink.MAV_RESULT_ACCEPTED, texts

        # The climb: the current jumps, the pack sags, the estimate must not fall with it.
        texts, status = collect(m, 40, until=lambda p: p.get_type() == "LOCAL_POSITION_NED" and -p.z > 2.8)
        # Half a second of wall time (5 s simulated) for a late warning to show.
        texts2, status2 = collect(m, 0.5)
        texts += texts2
        status += status2
        peak = max(status, key=lambda b: b.current_battery)
        lowest_v = min(b.voltages[0] for b in status) / 1000
        lowest_pct = min(b.battery_remaining for b in status)
        print(f"take-off: peak {peak.current_battery / 100:.1f} A at {peak.voltages[0] / 1000:.3f} V; "
              f"lowest {lowest_v:.3f} V; lowest estimate {lowest_pct} %")
        assert battery_texts(texts) == [], texts
        # A real punch: the sag alone, read uncompensated (3.5..4.05 V/cell), would be
        # below the 7 % critical threshold.
        assert (lowest_v / 3 - 3.5) / 0.55 < 0.07, lowest_v
        assert lowest_pct >= 30, lowest_pct

        # Drain it: sim 12 % (est. ~20 %), then the hover current (~21 A at this charge)
        # empties it for real, through Low to Critical.
        s.fault("battery 12")
        seen, alts = [], []
        t_low = t_crit = None
        deadline = time.time() + 60
        while t_crit is None and time.time() < deadline:
            msg = recv(m, ["STATUSTEXT", "LOCAL_POSITION_NED"], 5)
            if msg.get_type() == "LOCAL_POSITION_NED":
                t_ms = msg.time_boot_ms
                if t_low is not None:
                    alts.append(-msg.z)
                continue
            seen.append(msg.text)
            if "Battery low" in msg.text:
                t_low = t_ms
                print(msg.text)
            if "battery critical" in msg.text:
                t_crit = t_ms
                crit = msg
                print(msg.text)
        assert t_low is not None and t_crit is not None, seen
        # Low came first and only warned: no failsafe, and the vehicle kept its height.
        first = [t for t in seen if "attery" in t]
        assert first[0].startswith("Battery low"), first
        assert not [t for t in seen[: seen.index(crit.text)] if "Failsafe" in t], seen
        print(f"Low to Critical: {(t_crit - t_low) / 1000:.1f} s of flight, "
              f"height {min(alts):.2f}..{max(alts):.2f} m")
        assert t_crit - t_low > 2000
        assert min(alts) > 2.5, min(alts)
        assert crit.severity == mavlink.MAV_SEVERITY_CRITICAL
        # COM_LOW_BAT_ACT 3 (default) with a position fix: return to launch, seen in the
        # vehicle's heartbeat as PX4's AUTO.RTL (main 4, sub 5).
        assert crit.text == f"Failsafe: battery critical {crit.text.split()[3]} %, returning", crit.text
        recv(m, "HEARTBEAT", 10, cond=lambda h: h.get_srcComponent() == 1
             and (h.custom_mode >> 16) & 0xFF == 4 and h.custom_mode >> 24 == 5)
        recv(m, "STATUSTEXT", 60, cond=lambda t: "Landing detected" in t.text)
        pos = recv(m, "LOCAL_POSITION_NED", 5)
        assert -pos.z < 0.3, pos
    finally:
        m.close()


def test_a_critical_battery_refuses_arming_and_sys_status_carries_it(sitl):
    s = sitl(speedup="10")
    m = connect()
    try:
        wait_armable(m)
        s.fault("battery 6.8")
        b = recv(m, "BATTERY_STATUS", 20, cond=lambda b: b.charge_state == CRITICAL)
        sys = recv(m, "SYS_STATUS", 5)
        assert abs(sys.voltage_battery - b.voltages[0]) < 50, (sys.voltage_battery, b.voltages[0])
        assert abs(sys.battery_remaining - b.battery_remaining) <= 1
        assert 5 <= b.battery_remaining <= 7, b.battery_remaining
        result, texts = command(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
        assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED, (result, texts)
        assert any("battery critical" in t for t in texts), texts
    finally:
        m.close()
