//! The link services under issue 14: gain-age telemetry, unknown command ids and mission
//! enum values, answered as the MAVLink protocols require.

use autopilot::flight::FlightCore;
use autopilot::link::services::Services;
use mavlink::dialects::common::*;

fn core() -> FlightCore {
    FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap()
}

#[test]
fn attitude_gain_age_and_solve_failures_are_streamed_at_1_hz() {
    let mut c = core();
    let mut s = Services::new();
    let mut out = vec![];
    for k in 0..=2000u64 {
        let t = k * 1000;
        c.step(&Default::default(), t);
        s.poll(&mut c, t, t, &mut out);
    }
    let age: Vec<f32> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::NAMED_VALUE_FLOAT(v) if v.name.to_str().ok() == Some("LQR_AGE") => {
                Some(v.value)
            }
            _ => None,
        })
        .collect();
    let fails: Vec<i32> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::NAMED_VALUE_INT(v) if v.name.to_str().ok() == Some("LQR_FAIL") => {
                Some(v.value)
            }
            _ => None,
        })
        .collect();
    // t = 0, 1, 2 s.
    assert_eq!(age.len(), 3, "{age:?}");
    assert_eq!(fails, vec![0, 0, 0]);
    assert!(age.iter().all(|a| a.is_finite() && *a >= 0.0));
}
