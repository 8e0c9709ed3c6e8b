//! The battery on the link: BATTERY_STATUS, SYS_STATUS's voltage/current/remaining, and
//! the failsafe STATUSTEXTs. Also the sim socket's encoding of a power-monitor reading
//! (BATTERY_STATUS with only voltage and current), used by sim-bridge and the sim HAL.

use crate::bringup::battery::{BatteryLevel, BatterySample, BatteryState};
use crate::flight::FailsafeAction;
use mavlink::dialects::common::*;

/// MAVLink's charge state for a level.
pub fn charge_state(level: BatteryLevel) -> MavBatteryChargeState {
    match level {
        BatteryLevel::Ok => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
        BatteryLevel::Low => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
        BatteryLevel::Critical => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
        BatteryLevel::Emergency => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
    }
}

fn millivolts(v: f64) -> u16 {
    // u16::MAX means "unknown"; a larger pack saturates one below it, as the spec says.
    (v * 1000.0).round().clamp(0.0, f64::from(u16::MAX - 1)) as u16
}

fn centiamps(a: f64) -> i16 {
    (a * 100.0).round().clamp(-32767.0, 32767.0) as i16
}

fn percent(remaining: f64) -> i8 {
    (remaining * 100.0).round().clamp(0.0, 100.0) as i8
}

/// BATTERY_STATUS for the estimate: the whole pack in `voltages[0]` (the monitor measures
/// no single cells), the rest unknown.
pub fn battery_status(s: &BatteryState) -> MavMessage {
    let mut voltages = [u16::MAX; 10];
    voltages[0] = millivolts(s.voltage_v);
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: s.consumed_mah.round() as i32,
        energy_consumed: -1,
        temperature: i16::MAX,
        voltages,
        current_battery: centiamps(s.current_a),
        id: 0,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining: percent(s.remaining),
        time_remaining: 0,
        charge_state: charge_state(s.level),
        ..BATTERY_STATUS_DATA::DEFAULT
    })
}

/// SYS_STATUS `voltage_battery` (mV), `current_battery` (cA) and `battery_remaining` (%),
/// or their "unknown" values before the first reading.
pub fn sys_status_fields(s: Option<&BatteryState>) -> (u16, i16, i8) {
    match s {
        Some(s) => (
            millivolts(s.voltage_v),
            centiamps(s.current_a),
            percent(s.remaining),
        ),
        None => (u16::MAX, -1, -1),
    }
}

/// The STATUSTEXT for a new battery level and the action taken: severity and text; each
/// fits one 50-character STATUSTEXT.
pub fn level_text(
    level: BatteryLevel,
    action: FailsafeAction,
    s: Option<&BatteryState>,
) -> (MavSeverity, String) {
    let (pct, v) = s.map_or((-1, f64::NAN), |s| (percent(s.remaining), s.compensated_v));
    let acting = action != FailsafeAction::None;
    match level {
        BatteryLevel::Ok => (MavSeverity::MAV_SEVERITY_INFO, "Battery ok".into()),
        BatteryLevel::Low => (
            MavSeverity::MAV_SEVERITY_WARNING,
            format!("Battery low: {pct} % ({v:.2} V rested), land soon"),
        ),
        BatteryLevel::Critical if acting => (
            MavSeverity::MAV_SEVERITY_CRITICAL,
            format!("Failsafe: battery critical {pct} %, {}", action.as_str()),
        ),
        BatteryLevel::Critical => (
            MavSeverity::MAV_SEVERITY_CRITICAL,
            format!("Battery critical: {pct} %, land now"),
        ),
        BatteryLevel::Emergency if acting => (
            MavSeverity::MAV_SEVERITY_EMERGENCY,
            format!("Failsafe: battery emergency {pct} %, landing now"),
        ),
        BatteryLevel::Emergency => (
            MavSeverity::MAV_SEVERITY_EMERGENCY,
            format!("Battery emergency: {pct} %, do not fly"),
        ),
    }
}

/// A power-monitor reading as the simulator sends it over its socket: BATTERY_STATUS with
/// the pack voltage in `voltages[0]` and the current, nothing estimated (the autopilot
/// estimates, as it does from the INA219 on the Pi).
pub fn sim_reading(s: &BatterySample) -> MavMessage {
    let mut voltages = [u16::MAX; 10];
    voltages[0] = millivolts(s.voltage_v);
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: -1,
        energy_consumed: -1,
        temperature: i16::MAX,
        voltages,
        current_battery: centiamps(s.current_a),
        battery_remaining: -1,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        ..BATTERY_STATUS_DATA::DEFAULT
    })
}

/// The reading back out of [`sim_reading`]; `None` for a BATTERY_STATUS without a voltage.
pub fn from_sim_reading(b: &BATTERY_STATUS_DATA) -> Option<BatterySample> {
    (b.voltages[0] != u16::MAX).then(|| BatterySample {
        voltage_v: f64::from(b.voltages[0]) * 1e-3,
        current_a: if b.current_battery == -1 {
            0.0
        } else {
            f64::from(b.current_battery) * 0.01
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_carries_the_estimate_in_mavlink_units() {
        let s = BatteryState {
            voltage_v: 11.423,
            current_a: 12.345,
            compensated_v: 11.7,
            internal_r_ohm: 0.025,
            consumed_mah: 345.6,
            remaining: 0.137,
            level: BatteryLevel::Low,
        };
        let MavMessage::BATTERY_STATUS(b) = battery_status(&s) else {
            panic!()
        };
        assert_eq!(b.voltages[0], 11423);
        assert_eq!(b.voltages[1], u16::MAX);
        assert_eq!(b.current_battery, 1235);
        assert_eq!(b.current_consumed, 346);
        assert_eq!(b.battery_remaining, 14);
        assert_eq!(
            b.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW
        );
        assert_eq!(sys_status_fields(Some(&s)), (11423, 1235, 14));
        assert_eq!(sys_status_fields(None), (u16::MAX, -1, -1));
        let (sev, text) = level_text(BatteryLevel::Critical, FailsafeAction::Land, Some(&s));
        assert_eq!(sev, MavSeverity::MAV_SEVERITY_CRITICAL);
        assert_eq!(text, "Failsafe: battery critical 14 %, landing");
        let (_, text) = level_text(BatteryLevel::Critical, FailsafeAction::Return, Some(&s));
        assert_eq!(text, "Failsafe: battery critical 14 %, returning");
        let (_, text) = level_text(BatteryLevel::Critical, FailsafeAction::None, Some(&s));
        assert_eq!(text, "Battery critical: 14 %, land now");
        let s = BatteryState {
            remaining: 1.0,
            compensated_v: 123.456,
            ..s
        };
        for level in [
            BatteryLevel::Low,
            BatteryLevel::Critical,
            BatteryLevel::Emergency,
        ] {
            for action in [FailsafeAction::None, FailsafeAction::Return] {
                let (_, text) = level_text(level, action, Some(&s));
                assert!(text.len() <= 50, "{text}: {} characters", text.len());
            }
            let (_, text) = level_text(level, FailsafeAction::Land, Some(&s));
            assert!(text.len() <= 50, "{text}: {} characters", text.len());
        }
    }

    #[test]
    fn the_sim_reading_round_trips_to_the_millivolt_and_centiamp() {
        let r = BatterySample {
            voltage_v: 12.3456,
            current_a: 40.126,
        };
        let MavMessage::BATTERY_STATUS(b) = sim_reading(&r) else {
            panic!()
        };
        let back = from_sim_reading(&b).unwrap();
        assert!((back.voltage_v - 12.346).abs() < 1e-9);
        assert!((back.current_a - 40.13).abs() < 1e-9);
        let none = BATTERY_STATUS_DATA {
            voltages: [u16::MAX; 10],
            ..BATTERY_STATUS_DATA::DEFAULT
        };
        assert_eq!(from_sim_reading(&none), None);
    }
}
