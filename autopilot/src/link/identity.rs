//! The vehicle's MAVLink system id: 1 unless `--sysid` says otherwise (PX4's MAV_SYS_ID,
//! which its SITL sets to instance + 1). Set once at start, before any link opens.

use std::sync::atomic::{AtomicU8, Ordering};

static SYSTEM_ID: AtomicU8 = AtomicU8::new(link_protocol::VEHICLE_SYSTEM_ID);

/// The ids a vehicle may take: 0 is broadcast, 255 the ground station's.
pub const SYSTEM_IDS: std::ops::RangeInclusive<u8> = 1..=254;

/// This vehicle's system id.
pub fn system_id() -> u8 {
    SYSTEM_ID.load(Ordering::Relaxed)
}

/// Sets the system id; refuses 0 and 255, naming them.
pub fn set_system_id(id: u8) -> Result<(), String> {
    if !SYSTEM_IDS.contains(&id) {
        return Err(format!(
            "system id {id}: must be within 1..=254 (0 is broadcast, 255 the ground station)"
        ));
    }
    SYSTEM_ID.store(id, Ordering::Relaxed);
    Ok(())
}

/// Whether a message addressed to `target_system` is for this vehicle (0 is broadcast).
pub fn for_us(target_system: u8) -> bool {
    target_system == 0 || target_system == system_id()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_broadcast_and_the_ground_stations_id() {
        assert!(set_system_id(0).unwrap_err().contains("broadcast"));
        assert!(set_system_id(255).is_err());
        // The default stays: other tests in this process fly as system 1.
        assert_eq!(system_id(), 1);
        assert!(for_us(0) && for_us(1) && !for_us(2));
    }
}
