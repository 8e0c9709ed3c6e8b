//! The report's ARM/AUTOARM rule and the loss timeouts, as pure functions of ages and
//! flags. Safety runs last in the tick and can always force the motors off.

pub mod finite;
pub mod geofence;

/// Why the motors were cut.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KillReason {
    /// The transmitter's switch is at KILL.
    RcSwitch,
    /// No valid receiver pulses for RC_LOSS_T.
    RcLost,
    /// The stick source of a manual mode went quiet and NAV_RCL_ACT is 5 (terminate).
    ManualControlLost,
    ImuLost,
    LidarLost,
    /// Force-disarm command (MAVLink param2 = 21196).
    Commanded,
    /// The control thread stalled or panicked.
    Watchdog,
    /// A geofence breach with GF_ACTION 4 (terminate).
    Geofence,
    /// A stage kept producing NaN or infinite values (see [`finite`]) for NONFINITE_KILL_S,
    /// or did so while armed on the ground.
    NonFinite,
}

impl KillReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            KillReason::RcSwitch => "RC switch at KILL",
            KillReason::RcLost => "RC receiver lost",
            KillReason::ManualControlLost => "manual control lost (NAV_RCL_ACT terminate)",
            KillReason::ImuLost => "IMU stopped answering",
            KillReason::LidarLost => "LIDAR stopped answering",
            KillReason::Commanded => "emergency kill commanded",
            KillReason::Watchdog => "control loop watchdog",
            KillReason::NonFinite => "non-finite values in the control loop",
            KillReason::Geofence => "geofence breach (GF_ACTION terminate)",
        }
    }
}

/// Loss timeouts, s (parameters RC_LOSS_T, IMU_LOSS_T, LIDAR_LOSS_T).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyConfig {
    pub rc_loss_s: f64,
    pub imu_loss_s: f64,
    pub lidar_loss_s: f64,
    /// Fly without a receiver (SITL scripts); the switch rule then does not apply.
    pub rc_required: bool,
    /// Receiver loss cuts the motors (the report's rule). The flight core clears it while a
    /// manual mode's NAV_RCL_ACT failsafe (land, return) handles the loss instead.
    pub rc_loss_kills: bool,
}

/// Age of the last good sample of each source, s; `None` if never seen.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SourceAges {
    pub imu_s: Option<f64>,
    pub lidar_s: Option<f64>,
    pub rc_s: Option<f64>,
    /// The receiver's switch position in its last valid frame.
    pub rc_switch_armed: bool,
}

/// AUTOARM: the first failed health rule, or `None` when every rule passes.
pub fn autoarm_failure(cfg: &SafetyConfig, ages: &SourceAges) -> Option<KillReason> {
    let stale = |age: Option<f64>, limit: f64| age.is_none_or(|a| a > limit);
    if stale(ages.imu_s, cfg.imu_loss_s) {
        return Some(KillReason::ImuLost);
    }
    if stale(ages.lidar_s, cfg.lidar_loss_s) {
        return Some(KillReason::LidarLost);
    }
    if cfg.rc_required {
        if stale(ages.rc_s, cfg.rc_loss_s) {
            // A lost receiver's switch cannot be read: its last frame said ARM.
            return cfg.rc_loss_kills.then_some(KillReason::RcLost);
        }
        // The kill switch always wins, in every mode and failsafe.
        if !ages.rc_switch_armed {
            return Some(KillReason::RcSwitch);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    const CFG: SafetyConfig = SafetyConfig {
        rc_loss_s: 0.5,
        imu_loss_s: 0.05,
        lidar_loss_s: 0.1,
        rc_required: true,
        rc_loss_kills: true,
    };

    fn healthy() -> SourceAges {
        SourceAges {
            imu_s: Some(0.001),
            lidar_s: Some(0.01),
            rc_s: Some(0.02),
            rc_switch_armed: true,
        }
    }

    #[test]
    fn each_rule_case_by_case() {
        assert_eq!(autoarm_failure(&CFG, &healthy()), None);
        // Healthy but for one source.
        let but = |f: fn(&mut SourceAges)| {
            let mut a = healthy();
            f(&mut a);
            a
        };
        for (ages, want) in [
            (but(|a| a.imu_s = Some(0.051)), KillReason::ImuLost),
            (but(|a| a.imu_s = None), KillReason::ImuLost),
            (but(|a| a.lidar_s = Some(0.2)), KillReason::LidarLost),
            (but(|a| a.rc_s = Some(0.6)), KillReason::RcLost),
            (but(|a| a.rc_switch_armed = false), KillReason::RcSwitch),
        ] {
            assert_eq!(autoarm_failure(&CFG, &ages), Some(want), "{ages:?}");
        }
        // With a failsafe handling receiver loss it does not cut; the switch still does.
        let handled = SafetyConfig {
            rc_loss_kills: false,
            ..CFG
        };
        let lost = SourceAges {
            rc_s: Some(0.6),
            ..healthy()
        };
        assert_eq!(autoarm_failure(&handled, &lost), None);
        let killed = SourceAges {
            rc_switch_armed: false,
            ..healthy()
        };
        assert_eq!(
            autoarm_failure(&handled, &killed),
            Some(KillReason::RcSwitch)
        );
        let no_rc = SafetyConfig {
            rc_required: false,
            ..CFG
        };
        assert_eq!(
            autoarm_failure(
                &no_rc,
                &SourceAges {
                    rc_s: None,
                    rc_switch_armed: false,
                    ..healthy()
                }
            ),
            None
        );
    }
}
