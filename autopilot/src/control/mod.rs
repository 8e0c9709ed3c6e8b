//! Riccati solver, LQR attitude and position control, and motor mixing.

pub mod care;
