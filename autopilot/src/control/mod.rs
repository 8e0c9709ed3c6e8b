//! Riccati solver, LQR attitude and position control, and motor mixing.

pub mod attitude;
pub mod care;
pub mod mixer;
pub mod position;
#[cfg(test)]
pub(crate) mod reuse_error;
pub mod schur;
#[cfg(test)]
mod test_support;
pub mod thrust_scale;
