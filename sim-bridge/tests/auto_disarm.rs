//! The two ground auto-disarm timers on the simulated vehicle: a landing disarms after
//! COM_DISARM_LAND (2 s), not after the pre-flight COM_DISARM_PRFLT (10 s).

use autopilot::flight::{Command, Event};
use sim_bridge::experiments::ClosedLoop;

#[test]
fn a_landing_disarms_after_com_disarm_land() {
    let mut cl = ClosedLoop::on_ground(0.0, 21);
    cl.take_off_and_settle(0.5, 1.0);
    cl.core.drain_events().for_each(drop);
    cl.command(Command::Land);
    let (mut landed_us, mut disarmed_us, mut auto) = (None, None, None);
    for _ in 0..30_000 {
        cl.tick();
        let now_us = cl.now_us();
        for e in cl.core.drain_events() {
            match e {
                Event::Landed => landed_us = Some(now_us),
                Event::AutoDisarmed(why) => auto = Some(why),
                Event::Disarmed => disarmed_us = Some(now_us),
                _ => {}
            }
        }
        if disarmed_us.is_some() {
            break;
        }
    }
    let landed_us = landed_us.expect("never detected the landing");
    let disarmed_us = disarmed_us.expect("never disarmed");
    let after_s = (disarmed_us - landed_us) as f64 * 1e-6;
    println!("disarmed {after_s:.3} s after the landing was detected");
    // COM_DISARM_LAND = 2 s, within two ticks.
    assert!(
        (after_s - 2.0).abs() <= 0.002,
        "disarmed {after_s} s after landing"
    );
    assert_eq!(auto, Some(autopilot::flight::AutoDisarm::Landed));
}
