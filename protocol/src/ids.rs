//! Who is who on the link, and what a message addressed to someone means.

pub const VEHICLE_SYSTEM_ID: u8 = 1;
pub const VEHICLE_COMPONENT_ID: u8 = 1;
/// The ground station's own ids (QGC uses 255/190).
pub const GCS_SYSTEM_ID: u8 = 255;
pub const GCS_COMPONENT_ID: u8 = 190;
/// Force value of COMPONENT_ARM_DISARM param2: an emergency kill in flight.
pub const FORCE_ARM_DISARM: f32 = 21196.0;

/// Whether a message addressed to `target_system` is for the vehicle (0 is broadcast).
pub fn for_vehicle(target_system: u8) -> bool {
    target_system == 0 || target_system == VEHICLE_SYSTEM_ID
}

/// Whether a message addressed to `target_system` is for the ground station (0 is broadcast).
pub fn for_gcs(target_system: u8) -> bool {
    target_system == 0 || target_system == GCS_SYSTEM_ID
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_are_ours_or_broadcast() {
        assert!(for_vehicle(0) && for_vehicle(VEHICLE_SYSTEM_ID) && !for_vehicle(2));
        assert!(for_gcs(0) && for_gcs(GCS_SYSTEM_ID) && !for_gcs(VEHICLE_SYSTEM_ID));
    }
}
