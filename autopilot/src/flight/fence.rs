//! The geofence in the tick: Position mode's setpoint kept inside it, and a breach (or
//! one predicted at the current velocity and braking) running GF_ACTION once per episode
//! through the failsafe path. The geometry is `safety::geofence`, pure.

use super::types::{Event, FailsafeAction, Mode, Setpoint};
use super::FlightCore;
use crate::mission::NavState;
use crate::safety::geofence::{nearest_rally, Boundary, FenceAction, Geofence};
use crate::safety::KillReason;
use link_protocol::mission::fence::RallyPoint;
use nalgebra::{Vector2, Vector3};

/// A breach episode ends after this long clear of every boundary, µs: a vehicle holding
/// at the fence does not announce and act again at each wobble.
const CLEAR_US: u64 = 1_000_000;

/// The fence, the rally points and the breach episode.
#[derive(Clone, Debug, Default)]
pub struct FenceState {
    pub fence: Geofence,
    pub rally: Vec<RallyPoint>,
    /// GF_ACTION ran for the breach under way.
    breached: bool,
    /// Since when no boundary has been breached, µs.
    clear_since_us: Option<u64>,
    /// Said that the horizontal fence is unchecked for want of a position estimate.
    unchecked_said: bool,
}

impl FenceState {
    /// A new fence; the breach episode starts over.
    pub fn set_fence(&mut self, fence: Geofence) {
        self.fence = fence;
        self.breached = false;
        self.clear_since_us = None;
    }
}

fn failsafe_of(a: FenceAction) -> FailsafeAction {
    match a {
        FenceAction::None | FenceAction::Warn => FailsafeAction::None,
        FenceAction::Hold => FailsafeAction::Hold,
        FenceAction::Return => FailsafeAction::Return,
        FenceAction::Terminate => FailsafeAction::Kill,
        FenceAction::Land => FailsafeAction::Land,
    }
}

impl FlightCore {
    /// The geofence on this tick's setpoint: Position mode's is limited to stop inside;
    /// in flight a breach runs GF_ACTION (without a position estimate only the height
    /// limit is checked, as PX4 checks the fence only with position data, and that is said).
    pub(super) fn fence_setpoint(
        &mut self,
        sp: Option<Setpoint>,
        nav: &NavState,
        now_us: u64,
    ) -> Option<Setpoint> {
        let cfg = self.tick.fence;
        if !self.armed || self.land.landed || cfg.action == FenceAction::None {
            self.fences.clear_since_us = Some(now_us);
            return sp;
        }
        let positioned = self.position_source_ok(now_us);
        let horizontal_fence = !self.fences.fence.plan().areas.is_empty() || cfg.max_hor_m > 0.0;
        if !positioned && horizontal_fence && !self.fences.unchecked_said {
            self.fences.unchecked_said = true;
            self.push(Event::FenceUnchecked);
        }
        self.fences.unchecked_said &= !positioned;
        let mut sp = sp;
        if let (Mode::Position, Some(Setpoint::Position(t))) = (self.mode, sp.as_mut()) {
            if positioned {
                self.fences
                    .fence
                    .limit(t, &nav.pos_ned_m, &self.home_ned_m, &cfg);
                self.pilot.fence_limited(t);
            }
        }
        // Position mode's limit stops the vehicle short; a prediction there would fight it.
        let predict = self.mode != Mode::Position;
        let breach = self.fences.fence.check(
            &nav.pos_ned_m,
            &nav.vel_ned_m_s,
            &self.home_ned_m,
            &cfg,
            predict,
            positioned,
        );
        let Some(breach) = breach else {
            let since = *self.fences.clear_since_us.get_or_insert(now_us);
            if now_us.saturating_sub(since) >= CLEAR_US {
                self.fences.breached = false;
            }
            return sp;
        };
        self.fences.clear_since_us = None;
        if self.fences.breached {
            return sp;
        }
        self.fences.breached = true;
        let did = self.failsafe(failsafe_of(cfg.action), KillReason::Geofence, now_us);
        self.push(Event::FenceBreach {
            breach,
            action: cfg.action,
            did,
        });
        match did {
            FailsafeAction::Hold => Some(Setpoint::Position(self.hold_target)),
            _ => sp,
        }
    }

    /// The boundary the vehicle is outside of now, for the pre-arm check; none without a
    /// position estimate (the fence is not checked then).
    pub(super) fn fence_arm_breach(&self, now_us: u64) -> Option<Boundary> {
        if !self.position_source_ok(now_us) {
            return None;
        }
        let pos = self.sense.nav.pos_ned_m();
        // Home becomes the arming point: the limits around it hold there.
        self.fences
            .fence
            .check(&pos, &Vector3::zeros(), &pos, &self.tick.fence, false, true)
            .map(|b| b.boundary)
    }

    /// Where a return lands: north, east of the nearest rally point when nearer than home
    /// (said), else `None` for home.
    pub(super) fn return_rally(&mut self) -> Option<Vector2<f64>> {
        let pos = self.sense.nav.pos_ned_m();
        let r = nearest_rally(&self.fences.rally, &pos, &self.home_ned_m)?;
        let index = self.fences.rally.iter().position(|p| *p == r).unwrap_or(0);
        self.push(Event::ReturnToRally(index));
        Some(r.ne_m)
    }

    /// The fence and its rally points, as uploaded.
    pub fn fence(&self) -> &Geofence {
        &self.fences.fence
    }

    pub fn rally(&self) -> &[RallyPoint] {
        &self.fences.rally
    }
}
