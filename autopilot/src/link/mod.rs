//! MAVLink endpoints and microservices (heartbeat, command, parameter, mission).

pub mod manual_control;
pub mod port;
pub mod protocol;
pub mod raw;
pub mod services;
pub mod spin;
pub mod udp;
