//! MAVLink endpoints and microservices (heartbeat, command, parameter, mission).

pub mod identity;
pub mod log_transfer;
pub mod manual_control;
pub mod port;
pub mod px4_mode;
pub mod raw;
pub mod services;
pub mod shm;
pub mod spin;
pub mod transport;
pub mod udp;
