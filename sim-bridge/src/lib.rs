//! Quadrotor physics and sensor models.
