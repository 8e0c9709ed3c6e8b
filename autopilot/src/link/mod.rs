//! MAVLink endpoints and microservices (heartbeat, command, parameter, mission).

pub mod protocol;
pub mod services;
pub mod udp;
pub mod port;
