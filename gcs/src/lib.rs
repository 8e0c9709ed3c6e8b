//! The ground station: a ratatui TUI (`app`) and scriptable subcommands (`cli`) over the
//! same pure pieces: `vehicle` (what we know of the vehicle), `services` (command, mission
//! and parameter protocols as state machines), `tlog` (logs), `fly` (flight figures) and
//! `mission_files` (TOML, .plan, WPL 110). `link` (with `udp_peers`), `session`, `sitl`, `signals` and
//! `app::runtime` are the only parts that touch sockets,
//! processes and clocks.

pub mod app;
pub mod cli;
pub mod fly;
pub mod json;
pub mod link;
pub mod log_services;
pub mod log_ulog;
pub mod mission_files;
pub mod plot;
/// The client microservices, shared with sim-bridge's headless mission runner.
pub use link_protocol::client as services;
pub mod session;
pub mod signals;
pub mod sitl;
pub mod tlog;
pub mod udp_peers;
pub mod vehicle;

/// `v` with a magnitude that rounds to zero at `decimals` places made exactly 0, so that
/// `{:+.2}` prints `+0.00` and not `-0.00`.
pub fn tidy(v: f64, decimals: i32) -> f64 {
    if v.abs() < 0.5 * 10f64.powi(-decimals) {
        0.0
    } else {
        v
    }
}
