//! Riccati solver, LQR attitude and position control, and motor mixing.

pub mod attitude;
pub mod care;
pub mod mixer;
pub mod position;
pub mod schur;
pub mod thrust_scale;
