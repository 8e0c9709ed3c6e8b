//! Attitude, altitude and position estimation.
