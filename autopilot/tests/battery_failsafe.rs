//! The battery through FlightCore: a critical pack refuses arming by name, a low one only
//! warns, and the levels come out as events (synthetic sensors of a vehicle at rest).

use autopilot::bringup::battery::{BatteryLevel, BatterySample};
use autopilot::flight::{Command, Event, FailsafeAction, FlightCore};
use autopilot::{ImuSample, PositionFix, RcInput, Sensors};
use nalgebra::Vector3;

struct Bench {
    core: FlightCore,
    t_us: u64,
    /// Pack voltage at rest, V (3S; BAT_V_EMPTY 3.5, BAT_V_CHARGED 4.05 per cell).
    pack_v: f64,
}

impl Bench {
    fn new(pack_v: f64) -> Self {
        let core =
            FlightCore::new(params::Vehicle::default(), params::ParamSet::default()).unwrap();
        Bench {
            core,
            t_us: 0,
            pack_v,
        }
    }

    fn run(&mut self, s: f64) {
        for _ in 0..(s * 1000.0) as u64 {
            self.t_us += 1000;
            let i = self.t_us / 1000;
            if i.is_multiple_of(20) {
                let b = BatterySample {
                    voltage_v: self.pack_v,
                    current_a: 0.5,
                };
                self.core.battery_sample(&b, self.t_us);
            }
            let s = Sensors {
                imu: Some(ImuSample::level(
                    i.is_multiple_of(10).then(|| Vector3::new(0.5, 0.0, 0.866)),
                )),
                lidar_range_m: i.is_multiple_of(10).then_some(0.0),
                position: i.is_multiple_of(100).then(PositionFix::default),
                rc: i
                    .is_multiple_of(20)
                    .then_some(RcInput::five([1500, 1500, 1500, 1000, 2000])),
            };
            self.core.step(&s, self.t_us);
        }
    }
}

fn pack_at(remaining: f64) -> f64 {
    3.0 * (3.5 + 0.55 * remaining)
}

/// The battery and arming events, without the stick-source notice the receiver gives.
fn battery_and_arming(b: &mut Bench) -> Vec<Event> {
    b.core
        .drain_events()
        .filter(|e| !matches!(e, Event::StickSource(_)))
        .collect()
}

#[test]
fn a_critical_pack_refuses_arming_by_name() {
    let mut b = Bench::new(pack_at(0.06));
    b.run(4.0);
    let err = b
        .core
        .command(Command::Arm, b.t_us)
        .unwrap_err()
        .to_string();
    assert!(err.contains("battery critical"), "{err}");
    let events = battery_and_arming(&mut b);
    assert_eq!(
        events,
        vec![Event::Battery(BatteryLevel::Critical, FailsafeAction::None)]
    );
    let st = b.core.battery().unwrap();
    assert!((st.remaining - 0.06).abs() < 0.01, "{}", st.remaining);
}

#[test]
fn a_low_pack_warns_once_and_still_arms() {
    let mut b = Bench::new(pack_at(0.12));
    b.run(4.0);
    b.core.command(Command::Arm, b.t_us).unwrap();
    let events = battery_and_arming(&mut b);
    assert_eq!(
        events,
        vec![
            Event::Battery(BatteryLevel::Low, FailsafeAction::None),
            Event::Armed
        ]
    );
}

#[test]
fn a_healthy_pack_says_nothing() {
    let mut b = Bench::new(pack_at(0.8));
    b.run(4.0);
    b.core.command(Command::Arm, b.t_us).unwrap();
    assert_eq!(battery_and_arming(&mut b), vec![Event::Armed]);
    assert_eq!(b.core.battery().unwrap().level, BatteryLevel::Ok);
}
