//! The factory calibration a new SITL vehicle gets, so it arms at once.

use anyhow::{Context, Result};
use sim_bridge::experiments::{calibrate_magnetometer, level_calibrate};

/// The factory calibration of the sensors the file has never calibrated (CAL_*_ID = 0).
/// A file that does not parse is left for the autopilot to set aside.
pub fn ensure_calibrated_params(
    path: &std::path::Path,
    vehicle: &params::Vehicle,
    seed: u64,
    pi_board: bool,
) -> Result<()> {
    use params::Param;
    let mut set = match std::fs::read_to_string(path) {
        Ok(text) => match params::ParamSet::from_toml(&text) {
            Ok(set) => set,
            Err(_) => return Ok(()),
        },
        Err(_) => params::ParamSet::default(),
    };
    let id = autopilot::bringup::calibration::DEVICE_ID;
    let mut values = Vec::new();
    if set.get(Param::CAL_MAG_ID) == 0.0 {
        let cal = calibrate_magnetometer(vehicle, seed)
            .map_err(|e| anyhow::anyhow!("magnetometer calibration: {e}"))?;
        values.extend(autopilot::nav::mag_calibration_params(&cal));
        values.push((Param::CAL_MAG_ID, id));
    }
    if set.get(Param::CAL_ACC_ID) == 0.0 {
        values.extend(level_calibrate(vehicle, seed));
        values.push((Param::CAL_ACC_ID, id));
    }
    // The EKF estimates the simulated gyro's bias in flight; the factory leaves it zero.
    if set.get(Param::CAL_GYRO_ID) == 0.0 {
        values.push((Param::CAL_GYRO_ID, id));
    }
    // The `pi` board's LIDAR-Lite sits above the skids; its ground reading is taken off.
    if pi_board && set.get(Param::SENS_LIDAR_OFF) == 0.0 {
        values.push((
            Param::SENS_LIDAR_OFF,
            autopilot::hal::pi::sitl::LIDAR_MOUNT_M,
        ));
    }
    if values.is_empty() {
        return Ok(());
    }
    for (name, value) in values {
        set.set(name, value)
            .map_err(|e| anyhow::anyhow!("calibration: {e}"))?;
    }
    params::write_atomic(path, set.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}
