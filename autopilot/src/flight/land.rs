//! The land detector and the ground auto-disarm timers (COM_DISARM_PRFLT,
//! COM_DISARM_LAND).

use super::types::AutoDisarm;

/// Ground contact for this long, descending, is a landing, µs.
const TOUCHDOWN_US: u64 = 300_000;
/// A position setpoint this far below the vehicle asks it down, m: above the hold's own
/// error, so hovering never reads as a descent.
pub const SETPOINT_BELOW_M: f64 = 0.2;

/// What the land detector reads this tick.
#[derive(Clone, Copy, Debug)]
pub struct LandInput {
    pub armed: bool,
    /// Height above ground from the LIDAR filter, m.
    pub alt_m: f64,
    /// Vertical speed, NED (down positive), m/s.
    pub vz_m_s: f64,
    pub thrust_n: f64,
    pub hover_n: f64,
    /// A setpoint is being flown (not armed idle).
    pub flying_setpoint: bool,
    /// The mode is on its way down (Land, a mission or RTL running, a pilot descending).
    pub descending: bool,
    pub disarm_prflt_us: Option<u64>,
    pub disarm_land_us: Option<u64>,
}

/// What the land detector decided this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LandEvent {
    TookOff,
    Landed,
    /// A ground timer ran out: disarm.
    AutoDisarm(AutoDisarm),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LandDetector {
    pub landed: bool,
    /// Since when the detector has seen ground contact, µs.
    touchdown_since_us: Option<u64>,
    landed_since_us: Option<u64>,
    /// Lifted off since the last arming: picks COM_DISARM_LAND over COM_DISARM_PRFLT.
    flown_since_arm: bool,
}

impl Default for LandDetector {
    fn default() -> Self {
        LandDetector {
            landed: true,
            touchdown_since_us: None,
            landed_since_us: None,
            flown_since_arm: false,
        }
    }
}

impl LandDetector {
    /// Arming starts on the ground, with the preflight timer running.
    pub fn armed(&mut self, now_us: u64) {
        self.landed = true;
        self.landed_since_us = Some(now_us);
        self.flown_since_arm = false;
    }

    /// Landed when the LIDAR reads the ground and the vehicle is still, or when the
    /// controller has throttled down far below hover without moving, for 0.3 s.
    pub fn update(&mut self, i: &LandInput, now_us: u64) -> Option<LandEvent> {
        if !i.armed {
            self.landed = true;
            self.touchdown_since_us = None;
            return None;
        }
        if self.landed {
            // Lift-off once the vehicle has climbed clear of the ground.
            if i.flying_setpoint && i.alt_m > 0.05 && i.vz_m_s < -0.05 {
                self.landed = false;
                self.landed_since_us = None;
                self.flown_since_arm = true;
                return Some(LandEvent::TookOff);
            }
            if !i.flying_setpoint {
                let (delay_us, why) = if self.flown_since_arm {
                    (i.disarm_land_us, AutoDisarm::Landed)
                } else {
                    (i.disarm_prflt_us, AutoDisarm::Preflight)
                };
                let since = *self.landed_since_us.get_or_insert(now_us);
                if delay_us.is_some_and(|d| now_us.saturating_sub(since) >= d) {
                    return Some(LandEvent::AutoDisarm(why));
                }
            }
            return None;
        }
        let still = i.vz_m_s.abs() < 0.1;
        let contact = still && (i.alt_m < 0.03 || i.thrust_n < 0.4 * i.hover_n);
        if !(contact && i.descending) {
            self.touchdown_since_us = None;
            return None;
        }
        let since = *self.touchdown_since_us.get_or_insert(now_us);
        if now_us.saturating_sub(since) < TOUCHDOWN_US {
            return None;
        }
        self.landed = true;
        self.landed_since_us = Some(now_us);
        self.touchdown_since_us = None;
        Some(LandEvent::Landed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(armed: bool, alt_m: f64, vz_m_s: f64, flying: bool, descending: bool) -> LandInput {
        LandInput {
            armed,
            alt_m,
            vz_m_s,
            thrust_n: 9.0,
            hover_n: 9.81,
            flying_setpoint: flying,
            descending,
            disarm_prflt_us: Some(10_000_000),
            disarm_land_us: Some(2_000_000),
        }
    }

    #[test]
    fn takes_off_lands_after_300_ms_of_contact_and_disarms_on_the_landed_timer() {
        let mut d = LandDetector::default();
        d.armed(0);
        assert_eq!(d.update(&input(true, 0.0, 0.0, true, false), 1_000), None);
        assert_eq!(
            d.update(&input(true, 0.06, -0.1, true, false), 2_000),
            Some(LandEvent::TookOff)
        );
        // Contact while not descending is no landing.
        assert_eq!(d.update(&input(true, 0.0, 0.0, true, false), 3_000), None);
        assert_eq!(d.update(&input(true, 0.0, 0.0, true, false), 400_000), None);
        assert!(!d.landed);
        assert_eq!(d.update(&input(true, 0.0, 0.0, true, true), 500_000), None);
        assert_eq!(d.update(&input(true, 0.0, 0.0, true, true), 799_999), None);
        assert_eq!(
            d.update(&input(true, 0.0, 0.0, true, true), 800_000),
            Some(LandEvent::Landed)
        );
        assert!(d.landed);
        // Flown since arming: COM_DISARM_LAND (2 s) from the landing, not PRFLT.
        assert_eq!(
            d.update(&input(true, 0.0, 0.0, false, true), 2_799_999),
            None
        );
        assert_eq!(
            d.update(&input(true, 0.0, 0.0, false, true), 2_800_000),
            Some(LandEvent::AutoDisarm(AutoDisarm::Landed))
        );
    }

    #[test]
    fn armed_and_never_flown_disarms_on_the_preflight_timer() {
        let mut d = LandDetector::default();
        d.armed(1_000_000);
        assert_eq!(
            d.update(&input(true, 0.0, 0.0, false, false), 10_999_999),
            None
        );
        assert_eq!(
            d.update(&input(true, 0.0, 0.0, false, false), 11_000_000),
            Some(LandEvent::AutoDisarm(AutoDisarm::Preflight))
        );
    }
}
