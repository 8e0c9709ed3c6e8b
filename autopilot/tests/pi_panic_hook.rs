//! The panic hook writes the off pulse even for a panic on a thread with no guard. A
//! binary of its own: the hook is process-wide.

use autopilot::hal::failsafe::install_panic_hook;
use autopilot::hal::{HalError, Motors, SharedMotors};
use std::sync::{Arc, Mutex};

#[derive(Clone, Default)]
struct Recorder(Arc<Mutex<Vec<&'static str>>>);
impl Motors for Recorder {
    fn write_us(&mut self, _: [f64; 4]) -> Result<(), HalError> {
        self.0.lock().unwrap().push("pulse");
        Ok(())
    }
    fn off(&mut self) {
        self.0.lock().unwrap().push("off");
    }
}

#[test]
fn a_panic_anywhere_writes_the_off_pulse_first() {
    let rec = Recorder::default();
    let motors = SharedMotors::new(rec.clone());
    motors.clone().write_us([1500.0; 4]).unwrap();
    install_panic_hook(motors);
    let r = std::thread::spawn(|| panic!("a link thread bug")).join();
    assert!(r.is_err());
    assert_eq!(*rec.0.lock().unwrap(), vec!["pulse", "off"]);
    let _ = std::panic::take_hook();
}
