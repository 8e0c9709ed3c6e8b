//! The services in flight: starting a command, stepping every job on a message or a tick,
//! and their outcomes. Below the screens, which start them and take their outcomes.

use crate::app::message::Effect;
use crate::app::model::*;
use crate::log_services::{Downloaded, LogEntry};
use crate::services::*;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;

pub(super) fn sends(out: Vec<MavMessage>, fx: &mut Vec<Effect>) {
    fx.extend(out.into_iter().map(Effect::Send));
}

pub(super) fn target_or_log(m: &mut Model) -> Option<Target> {
    let t = m.vehicle.target();
    if t.is_none() {
        m.log(Level::Warn, "No vehicle yet: waiting for its heartbeat");
    }
    t
}

/// Sends a command; false when an earlier one of the same kind is still unanswered.
pub(super) fn start_command(m: &mut Model, mut svc: CommandService, fx: &mut Vec<Effect>) -> bool {
    if let Some(i) = m.commands.iter().position(|c| c.command() == svc.command()) {
        // One ACK cannot be told from another: a kill replaces a pending (dis)arm, a
        // cancel a calibration waiting for its final ACK; anything else waits its turn.
        if matches!(svc.label(), "kill" | "cancel calibration") {
            m.commands.remove(i);
        } else {
            let busy = m.commands[i].label();
            m.log(
                Level::Warn,
                format!(
                    "{}: still waiting for the vehicle to answer {busy}",
                    svc.label()
                ),
            );
            return false;
        }
    }
    let mut out = Vec::new();
    svc.start(m.now_us, &mut out);
    m.log(Level::Info, format!("{} sent", svc.label()));
    sends(out, fx);
    m.commands.push(svc);
    true
}

/// One step of every service in flight on `input` (a message or a poll); finished
/// services leave, and their outcomes come back (with the job's "then take off") for
/// `update` to hand to their screens.
pub(super) fn step_services(
    m: &mut Model,
    fx: &mut Vec<Effect>,
    input: Input,
) -> Vec<(Outcome, bool)> {
    let now = m.now_us;
    let mut out = Vec::new();
    let mut done = Vec::new();
    m.commands
        .retain_mut(|c| match c.step(&input, now, &mut out) {
            Some(o) => {
                done.push(o);
                false
            }
            None => true,
        });
    if let Some(job) = &mut m.mission.job {
        let o = match job {
            MissionJob::Upload(s) => s.step(&input, now, &mut out),
            MissionJob::Download(s) => s.step(&input, now, &mut out),
            MissionJob::Clear(s) => s.step(&input, now, &mut out),
        };
        if let Some(o) = o {
            m.mission.job = None;
            done.push(o);
        }
    }
    if let Some(job) = &mut m.logs.job {
        let o = match job {
            LogJob::List(s) => s.step(&input, now, &mut out),
            LogJob::Download { svc, .. } => svc.step(&input, now, &mut out),
        };
        if let Some(o) = o {
            if let Some(LogJob::Download { path, .. }) = m.logs.job.take() {
                m.logs.downloaded = Some(path);
            }
            done.push(o);
        }
    }
    if let Some(dl) = &mut m.params.download {
        if let Some(o) = dl.step(&input, now, &mut out) {
            m.params.download = None;
            done.push(o);
        }
    }
    let mut finished_sets = Vec::new();
    m.params
        .sets
        .retain_mut(|j| match j.svc.step(&input, now, &mut out) {
            Some(o) => {
                finished_sets.push((j.then_takeoff, o));
                false
            }
            None => true,
        });
    sends(out, fx);
    let mut finished: Vec<_> = done.into_iter().map(|o| (o, false)).collect();
    finished.extend(
        finished_sets
            .into_iter()
            .map(|(then_takeoff, o)| (o, then_takeoff)),
    );
    finished
}

/// What steps the services: a message from the vehicle or a tick of the clock.
pub(super) enum Input<'a> {
    Message(&'a MavHeader, &'a MavMessage),
    Tick,
}

/// Any service, seen by the one loop that steps them all: its output comes back as an
/// [`Outcome`].
pub(super) trait Step {
    fn step(&mut self, input: &Input, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Outcome>;
}

impl<S: Service> Step for S
where
    S::Output: Into<Outcome>,
{
    fn step(&mut self, input: &Input, now_us: u64, out: &mut Vec<MavMessage>) -> Option<Outcome> {
        match *input {
            Input::Message(header, msg) => self.handle(
                Incoming {
                    header,
                    msg,
                    now_us,
                },
                out,
            ),
            Input::Tick => self.poll(now_us, out),
        }
        .map(Into::into)
    }
}

/// Outcomes of the different services, so that one loop can step them all: each service's
/// output is its own variant, and converts into it.
macro_rules! outcomes {
    ($($variant:ident($t:ty)),* $(,)?) => {
        pub(super) enum Outcome {
            $($variant($t),)*
        }
        $(impl From<$t> for Outcome {
            fn from(r: $t) -> Self {
                Outcome::$variant(r)
            }
        })*
    };
}
outcomes!(
    Command(Result<CommandReply, ServiceError>),
    Upload(Result<u16, ServiceError>),
    Download(Result<Vec<mavlink::dialects::common::MISSION_ITEM_INT_DATA>, ServiceError>),
    Clear(Result<(), ServiceError>),
    Params(Result<Vec<ParamValue>, ServiceError>),
    Set(Result<ParamSetReply, ServiceError>),
    LogList(Result<Vec<LogEntry>, ServiceError>),
    LogData(Result<Downloaded, ServiceError>),
);
