//! The lockstep loop: each step sends the sensors (with the faults due applied), waits for
//! the actuator answer or the ESC timeout, advances the physics and records the flight.

use super::hil::{encode_msg, hil_messages};
use super::inputs::MissionRun;
use super::launch::AutopilotLink;
use super::options::Speed;
use super::truth::TruthCsv;
use anyhow::{Context, Result};
use mavlink::dialects::common::*;
use sim_bridge::companion::Companion;
use sim_bridge::rotor_log::RotorLog;
use sim_bridge::scenario::{BoardFault, Fault, Scenario};
use sim_bridge::{Sim, SimConfig};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

/// The SITL's physics: the vehicle file's, flying the 3S pack.
pub fn new_sim(vehicle: &params::Vehicle, seed: u64) -> Sim {
    Sim::new(
        vehicle,
        SimConfig {
            seed,
            // SITL flies the 3S pack: thrust falls as it sags and drains.
            battery_sag: true,
            ..SimConfig::default()
        },
    )
}

/// What the loop works with besides the physics and the stream.
pub struct StepInputs<'a> {
    pub scenario: Scenario,
    pub faults: Receiver<Fault>,
    pub companion: Companion,
    pub home: link_protocol::GeoOrigin,
    pub step_s: f64,
    pub speed: Speed,
    /// `--duration`: stop after this much simulated time, s.
    pub duration_s: Option<f64>,
    pub mission: &'a MissionRun,
    pub truth: Option<&'a mut TruthCsv>,
}

/// What the flight leaves for the summary.
pub struct FlightRecord {
    pub sim_s: f64,
    pub wall_s: f64,
    /// (sim time s, altitude error m) while airborne: the hold error is taken over the
    /// client's hold windows once the flight is over.
    pub alt_err: Vec<(f64, f64)>,
    /// Vertical speed at the last touchdown, m/s (down positive).
    pub touchdown_m_s: Option<f64>,
    /// Steps the autopilot did not answer in time.
    pub esc_timeouts: u64,
}

/// Runs the loop until the mission client is done or `--duration` is reached; `None` if the
/// autopilot closed the stream first.
pub fn fly(
    sim: &mut Sim,
    link: &mut AutopilotLink,
    mut inputs: StepInputs<'_>,
) -> Result<Option<FlightRecord>> {
    let mut tx = Sender::default();
    let mut escs = Escs::new();
    let mut landing = Landing::default();
    let mut alt_err = Vec::new();
    // Rotor and ESC truth for the log (rotor_log.rs): motor test and ESC calibration tests.
    let (mut rotor_log, mut rotor_lines) = (RotorLog::default(), Vec::new());
    let wall0 = Instant::now();
    loop {
        apply_faults(
            sim,
            &mut inputs.scenario,
            &inputs.faults,
            &mut tx.board_faults,
        );
        tx.send_sensors(sim, &mut inputs.companion, &inputs.home, &mut link.writer)?;
        let answer = match await_answer(sim, link) {
            Answer::Pulses(pw) => Some(pw),
            Answer::Late => None,
            Answer::Closed => return Ok(None),
        };
        let pw = escs.drive(sim, answer);
        let powered = sim.battery().connected();
        sim.set_motor_pw_us(match pw {
            Some(pw) => rotor_log.escs(pw, powered, &mut rotor_lines),
            None => pw_off(),
        });
        sim.advance(inputs.step_s);
        rotor_log.rotors(sim.motor_omega_rad_s(), sim.motor_spin(), &mut rotor_lines);
        for l in rotor_lines.drain(..) {
            autopilot::say!("sim-bridge: t={:.3} s: {l}", sim.time_s());
        }
        if let Some(w) = inputs.truth.as_deref_mut() {
            w.record(sim)?;
        }
        if let Some(alt) = inputs.mission.hold_alt_m {
            if !sim.on_ground() {
                alt_err.push((sim.time_s(), (-sim.truth().pos_ned_m.z - alt).abs()));
            }
        }
        landing.update(sim);
        pace(sim, inputs.speed, wall0);
        if inputs.mission.done() || inputs.duration_s.is_some_and(|d| sim.time_s() >= d) {
            break;
        }
    }
    Ok(Some(FlightRecord {
        sim_s: sim.time_s(),
        wall_s: wall0.elapsed().as_secs_f64(),
        alt_err,
        touchdown_m_s: landing.touchdown_m_s,
        esc_timeouts: escs.timeouts,
    }))
}

/// The off pulse on every motor, µs.
fn pw_off() -> [f64; 4] {
    [1000.0; 4]
}

/// Applies the scenario's faults due now and those typed on standard input; the emulated
/// board's go to `board` for the autopilot.
fn apply_faults(
    sim: &mut Sim,
    scenario: &mut Scenario,
    typed: &Receiver<Fault>,
    board: &mut Vec<BoardFault>,
) {
    let t_s = sim.time_s();
    for f in scenario.due(t_s).into_iter().chain(typed.try_iter()) {
        autopilot::say!("sim-bridge: t={t_s:.3} s: {f:?}");
        if let Fault::Board(b) = f {
            board.push(b);
        }
        f.apply(sim);
    }
}

/// The outgoing side of the stream: one step's frames, encoded into one write.
#[derive(Default)]
struct Sender {
    seq: u8,
    out: Vec<MavMessage>,
    buf: Vec<u8>,
    /// Emulated-board faults for the next step (the `pi` board runs the chips).
    board_faults: Vec<BoardFault>,
}

impl Sender {
    /// Sends this step's HIL messages and, when due, the power monitor's reading.
    fn send_sensors(
        &mut self,
        sim: &mut Sim,
        companion: &mut Companion,
        home: &link_protocol::GeoOrigin,
        writer: &mut dyn std::io::Write,
    ) -> Result<()> {
        let mut s = sim.sensors();
        let time_usec = sim.time_us();
        s.position = companion.step(time_usec, sim.truth(), sim.faults(), s.position);
        self.out.clear();
        hil_messages(&s, time_usec, home, &mut self.out);
        // The power monitor, as BATTERY_STATUS with voltage and current only (an INA219's
        // reading; the autopilot estimates the charge itself).
        if let Some(b) = sim.battery_reading() {
            self.out
                .push(autopilot::link::services::battery::sim_reading(&b));
        }
        // Each as DEBUG with its code: the `pi` board's chips take them; `sim` ignores them.
        for f in self.board_faults.drain(..) {
            self.out.push(MavMessage::DEBUG(DEBUG_DATA {
                time_boot_ms: (time_usec / 1000) as u32,
                ind: f.code(),
                value: 1.0,
            }));
        }
        self.buf.clear();
        for m in &self.out {
            encode_msg(m, &mut self.seq, &mut self.buf).context("autopilot link")?;
        }
        writer.write_all(&self.buf).context("autopilot link")
    }
}

/// The autopilot's answer to one step's sensors.
enum Answer {
    /// The motor pulses, µs.
    Pulses([f64; 4]),
    /// None within the ESC timeout.
    Late,
    /// The stream closed.
    Closed,
}

/// Lockstep: waits for the answer to this step's sensors, following the calibration texts
/// that come before it.
fn await_answer(sim: &mut Sim, link: &mut AutopilotLink) -> Answer {
    loop {
        match link.reader.read_any_message::<MavMessage>() {
            Ok((_, MavMessage::HIL_ACTUATOR_CONTROLS(a))) => {
                return Answer::Pulses(std::array::from_fn::<f64, 4, _>(|i| {
                    1000.0 + 1000.0 * a.controls[i].clamp(0.0, 1.0) as f64
                }));
            }
            Ok((_, MavMessage::STATUSTEXT(t))) => {
                follow_calibration(sim, &t);
                continue;
            }
            Ok(_) => continue,
            Err(mavlink::error::MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Answer::Late
            }
            Err(mavlink::error::MessageReadError::Io(e)) => {
                autopilot::say!("sim-bridge: autopilot link closed: {e}");
                return Answer::Closed;
            }
            Err(_) => continue,
        }
    }
}

/// The ESCs: they follow the answers and time out, as real ones do, when none comes.
struct Escs {
    /// Wall time of the last actuator answer.
    last_answer: Instant,
    /// Whether the ESCs have timed out since.
    off: bool,
    timeouts: u64,
}

impl Escs {
    fn new() -> Escs {
        Escs {
            last_answer: Instant::now(),
            off: false,
            timeouts: 0,
        }
    }

    /// The pulses the ESCs pass on for this step's answer (`None`: stopped), saying when
    /// they time out and when the autopilot answers again.
    fn drive(&mut self, sim: &Sim, answer: Option<[f64; 4]>) -> Option<[f64; 4]> {
        match answer {
            Some(pw) => {
                if self.off {
                    autopilot::say!(
                        "sim-bridge: t={:.3} s: the autopilot answered again after {:.3} s of wall time",
                        sim.time_s(),
                        self.last_answer.elapsed().as_secs_f64()
                    );
                    self.off = false;
                }
                self.last_answer = Instant::now();
                Some(pw)
            }
            None => {
                self.timeouts += 1;
                if !self.off {
                    autopilot::say!(
                        "sim-bridge: t={:.3} s: no actuator answer for {:.3} s of wall time: ESCs timed out, motors off",
                        sim.time_s(),
                        self.last_answer.elapsed().as_secs_f64()
                    );
                    self.off = true;
                }
                None
            }
        }
    }
}

/// The vertical speed at the touchdown after the last time airborne.
#[derive(Default)]
struct Landing {
    was_airborne: bool,
    touchdown_m_s: Option<f64>,
    last_vz_m_s: f64,
}

impl Landing {
    fn update(&mut self, sim: &Sim) {
        let on_ground = sim.on_ground();
        if self.was_airborne && on_ground && self.touchdown_m_s.is_none() {
            self.touchdown_m_s = Some(self.last_vz_m_s);
        }
        if !on_ground {
            self.was_airborne = true;
            self.touchdown_m_s = None;
        }
        self.last_vz_m_s = sim.truth().vel_ned_m_s.z;
    }
}

/// Sleeps to hold `--speedup` (not at `max`): simulated time runs ahead of the wall clock
/// by the factor, never by less than 0.2 ms of sleep.
fn pace(sim: &Sim, speed: Speed, wall0: Instant) {
    if let Speed::Factor(f) = speed {
        let ahead = Duration::from_secs_f64(sim.time_s() / f).saturating_sub(wall0.elapsed());
        if ahead > Duration::from_micros(200) {
            std::thread::sleep(ahead);
        }
    }
}

/// The autopilot's `[cal]` texts (it mirrors them onto this socket): a mag or accel
/// calibration's start turns the vehicle through its motions, its end puts it down.
fn follow_calibration(sim: &mut Sim, t: &STATUSTEXT_DATA) {
    use link_protocol::calibration::{CalKind, CalMessage};
    use sim_bridge::cal_dance::DanceKind;
    let text = String::from_utf8_lossy(&t.text[..]);
    let Some(m) = CalMessage::parse(&text) else {
        return;
    };
    let t_s = sim.time_s();
    match m {
        CalMessage::Started(kind) if sim.dance_auto() => {
            let dance = match kind {
                CalKind::Mag => Some(DanceKind::Mag),
                CalKind::Accel => Some(DanceKind::Accel),
                CalKind::Gyro | CalKind::Level => None,
            };
            if let Some(d) = dance {
                autopilot::say!("sim-bridge: t={t_s:.3} s: cal dance {d:?}");
                sim.start_dance(d);
            }
        }
        m if m.is_final() && sim.dance().is_some() => {
            autopilot::say!("sim-bridge: t={t_s:.3} s: cal dance ends ({})", m.text());
            sim.stop_dance();
        }
        _ => {}
    }
}
