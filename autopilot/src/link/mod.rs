//! MAVLink endpoints and microservices (heartbeat, command, parameter, mission).

pub mod log_transfer;
pub mod manual_control;
pub mod port;
pub mod protocol;
pub mod raw;
pub mod services;
pub use link_protocol::signing;
pub mod shm;
pub mod spin;
pub mod transport;
pub mod udp;
