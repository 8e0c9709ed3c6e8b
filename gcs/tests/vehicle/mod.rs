//! The real vehicle for the subcommand tests: the autopilot's own MAVLink services
//! (`autopilot::link::services::Services`) and flight core (`FlightCore`) flying sim-bridge's
//! physics in-process, behind a UDP socket on a free local port. Nothing here answers like
//! the autopilot: it is the autopilot, paced at `SPEEDUP` times real time.
//!
//! The link can lose chosen messages (`Link`), to exercise the ground station's retries.

use autopilot::flight::FlightCore;
use autopilot::link::services::Services;
use link_protocol::{wire, GeoOrigin};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use sim_bridge::experiments::{ClosedLoop, GROUND_SETTLE_S, TICK_S};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Vehicle time per wall time: fast enough for short tests, slow enough that the
/// wall-clock protocol timers of both ends behave as on a real link.
const SPEEDUP: f64 = 2.0;
/// The SITL home (PX4's Zürich field), for global-frame items and NAV_TAKEOFF's AMSL.
const HOME: GeoOrigin = GeoOrigin::PX4_SITL_HOME;

#[derive(Clone, Default)]
pub struct Setup {
    /// RC throttle stick up: the pre-arm checks fail ("RC throttle not low").
    pub throttle_up: bool,
    /// COMMAND_LONGs lost on the way to the vehicle before one gets through.
    pub lose_commands: u32,
    /// PARAM_VALUE indices lost on the way back, the first time each is sent.
    pub lose_param_values: Vec<u16>,
}

struct Shared {
    core: FlightCore,
    /// Everything the ground station sent, in order (lost messages included).
    received: Vec<(MavHeader, MavMessage)>,
}

pub struct RealVehicle {
    pub port: u16,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for RealVehicle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl RealVehicle {
    /// The vehicle on the ground, its estimator settled (GROUND_SETTLE_S of vehicle time
    /// run unpaced before the socket opens).
    pub fn start(setup: Setup) -> RealVehicle {
        let mut cl = ClosedLoop::on_ground(0.0, 7);
        if setup.throttle_up {
            let mut rc = sim_bridge::sensors::RC_DEFAULT_CHANNELS_US;
            rc[autopilot::RcInput::THROTTLE] = 1600;
            cl.sim.set_rc_channels_us(rc);
        }
        cl.run(GROUND_SETTLE_S, |_| {});
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind a local port");
        sock.set_nonblocking(true).unwrap();
        let port = sock.local_addr().unwrap().port();
        let ClosedLoop { sim, core } = cl;
        let shared = Arc::new(Mutex::new(Shared {
            core,
            received: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop) = (shared.clone(), stop.clone());
            std::thread::spawn(move || serve(sock, sim, shared, stop, setup))
        };
        RealVehicle {
            port,
            shared,
            stop,
            thread: Some(thread),
        }
    }

    pub fn address(&self) -> String {
        format!("udpout:127.0.0.1:{}", self.port)
    }

    /// The flight core, to check what the vehicle really holds.
    pub fn core<T>(&self, f: impl FnOnce(&FlightCore) -> T) -> T {
        f(&self.shared.lock().unwrap().core)
    }

    pub fn received(&self) -> Vec<(MavHeader, MavMessage)> {
        self.shared.lock().unwrap().received.clone()
    }

    /// What the ground station sent of one message type.
    pub fn count_received(&self, pred: impl Fn(&MavMessage) -> bool) -> usize {
        self.received().iter().filter(|(_, m)| pred(m)).count()
    }
}

fn serve(
    sock: UdpSocket,
    mut sim: sim_bridge::Sim,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    mut setup: Setup,
) {
    let mut services = Services::new();
    services.set_home(HOME);
    let mut peer: Option<SocketAddr> = None;
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    let mut seq = 0u8;
    let wall0 = Instant::now();
    let sim0_s = sim.time_s();
    while !stop.load(Ordering::Relaxed) {
        // Pace: vehicle time runs SPEEDUP times the wall clock.
        let ahead_s = (sim.time_s() - sim0_s) / SPEEDUP - wall0.elapsed().as_secs_f64();
        if ahead_s > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(ahead_s.min(0.01)));
            continue;
        }
        let wall_us = wall0.elapsed().as_micros() as u64;
        let mut guard = shared.lock().unwrap();
        let sh = &mut *guard;
        let now_us = sim.time_us();
        while let Ok((n, from)) = sock.recv_from(&mut buf) {
            peer = Some(from);
            for (h, m) in wire::parse_datagram(&buf[..n]) {
                sh.received.push((h, m.clone()));
                if matches!(m, MavMessage::COMMAND_LONG(_)) && setup.lose_commands > 0 {
                    setup.lose_commands -= 1;
                    continue;
                }
                services.handle(&mut sh.core, &h, &m, now_us, wall_us, &mut out);
            }
        }
        let sensors = sim.sensors();
        let act = sh.core.step(&sensors, now_us);
        sim.set_motor_pw_us(act.motor_pw_us);
        sim.advance(TICK_S);
        services.motor_pw_us = act.motor_pw_us;
        services.poll(&mut sh.core, now_us, wall_us, &mut out);
        drop(guard);
        for m in out.drain(..) {
            if let MavMessage::PARAM_VALUE(p) = &m {
                if let Some(i) = setup
                    .lose_param_values
                    .iter()
                    .position(|i| *i == p.param_index)
                {
                    setup.lose_param_values.remove(i);
                    continue;
                }
            }
            let Some(to) = peer else { continue };
            let h = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: seq,
            };
            seq = seq.wrapping_add(1);
            let mut frame = Vec::with_capacity(300);
            if mavlink::write_v2_msg(&mut frame, h, &m).is_ok() {
                let _ = sock.send_to(&frame, to);
            }
        }
    }
}
