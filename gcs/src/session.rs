//! A subcommand's conversation with the vehicle: the link, the vehicle state fed from it,
//! and a driver that runs one service state machine to its outcome.

use crate::link::{Link, LinkEvent};
use crate::services::{Service, Target};
use crate::vehicle::{StatusText, VehicleState};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use std::path::Path;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
#[error("no {} heartbeat on {address} within {secs} s{}", wanted.map_or("vehicle".to_string(), |w| format!("system {w}")), others(heard))]
pub struct NoVehicle {
    pub address: String,
    pub secs: f64,
    /// The system id asked for (`--sysid`), if one was.
    pub wanted: Option<u8>,
    /// The vehicles heard instead.
    pub heard: Vec<u8>,
}

fn others(heard: &[u8]) -> String {
    if heard.is_empty() {
        String::new()
    } else {
        let ids: Vec<String> = heard.iter().map(u8::to_string).collect();
        format!(" (heard systems {}: pick one with --sysid)", ids.join(", "))
    }
}

/// One message as the session saw it.
pub struct Inbound {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// A STATUSTEXT completed by this message.
    pub text: Option<StatusText>,
    pub now_us: u64,
}

impl Inbound {
    /// The message as a service takes it.
    pub fn rx(&self) -> crate::services::Incoming<'_> {
        crate::services::Incoming {
            header: &self.header,
            msg: &self.msg,
            now_us: self.now_us,
        }
    }
}

pub struct Session {
    link: Link,
    pub address: String,
    pub vehicle: VehicleState,
    clock: Instant,
    /// Why the transport closed, if it did.
    pub closed: Option<String>,
}

impl Session {
    pub async fn open(address: &str, tlog: Option<&Path>) -> anyhow::Result<Session> {
        let link = Link::open(address, tlog).await?;
        Ok(Session {
            link,
            address: address.to_string(),
            vehicle: VehicleState::new(),
            clock: Instant::now(),
            closed: None,
        })
    }

    /// Monotonic µs since the session opened.
    pub fn now_us(&self) -> u64 {
        self.clock.elapsed().as_micros() as u64
    }

    pub fn send(&self, msgs: impl IntoIterator<Item = MavMessage>) {
        for m in msgs {
            self.link.send(m);
        }
    }

    /// The next message within `wait`, fed to the vehicle state; `None` on timeout.
    pub async fn recv(&mut self, wait: Duration) -> Option<Inbound> {
        if self.closed.is_some() {
            tokio::time::sleep(wait).await;
            return None;
        }
        match tokio::time::timeout(wait, self.link.rx.recv()).await {
            Ok(Some(LinkEvent::Message(header, msg))) => {
                let now_us = self.now_us();
                let text = self.vehicle.handle(&header, &msg, now_us);
                Some(Inbound {
                    header,
                    msg,
                    text,
                    now_us,
                })
            }
            Ok(Some(LinkEvent::Closed(why))) => {
                self.closed = Some(why);
                None
            }
            Ok(None) => {
                self.closed = Some("link tasks stopped".into());
                None
            }
            Err(_) => None,
        }
    }

    /// Waits for the vehicle's first heartbeat.
    pub async fn wait_vehicle(&mut self, wait: Duration) -> Result<Target, NoVehicle> {
        let deadline = Instant::now() + wait;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            self.recv(left.min(Duration::from_millis(100))).await;
            if let Some(t) = self
                .vehicle
                .target()
                .filter(|_| self.vehicle.heartbeat.is_some())
            {
                return Ok(t);
            }
        }
        Err(NoVehicle {
            address: self.address.clone(),
            secs: wait.as_secs_f64(),
            wanted: self.vehicle.wanted,
            heard: self.vehicle.heard.iter().copied().collect(),
        })
    }

    /// Keeps receiving until `done` holds or `wait` has passed.
    pub async fn settle(&mut self, wait: Duration, done: impl Fn(&VehicleState) -> bool) {
        let deadline = Instant::now() + wait;
        while !done(&self.vehicle) {
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            self.recv(left.min(Duration::from_millis(100))).await;
        }
    }

    /// Runs a service to its outcome; services have their own timeouts, so this ends.
    pub async fn run<S: Service>(&mut self, svc: &mut S) -> S::Output {
        let mut out = Vec::new();
        svc.start(self.now_us(), &mut out);
        self.send(out.drain(..));
        loop {
            if let Some(inb) = self.recv(Duration::from_millis(20)).await {
                if let Some(t) = &inb.text {
                    svc.status_text(t.severity, &t.text);
                }
                let done = svc.handle(inb.rx(), &mut out);
                self.send(out.drain(..));
                if let Some(r) = done {
                    return r;
                }
            }
            let done = svc.poll(self.now_us(), &mut out);
            self.send(out.drain(..));
            if let Some(r) = done {
                return r;
            }
        }
    }
}
