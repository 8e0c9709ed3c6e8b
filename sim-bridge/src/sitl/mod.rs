//! The SITL binary's stages, in the order `run()` calls them: the options checked
//! (`options`, with `instance`'s port layout), the factory calibration (`factory_cal`), the autopilot started and the
//! lockstep stream opened (`launch`), the faults and the mission client beside the
//! flight (`inputs`, `mission_client`), the step loop (`step_loop`, with the HIL messages
//! in `hil` and the truth file in `truth`) and the summary (`summary`).

pub mod factory_cal;
pub mod hil;
pub mod inputs;
pub mod instance;
pub mod launch;
pub mod mission_client;
pub mod options;
pub mod step_loop;
pub mod summary;
pub mod truth;
