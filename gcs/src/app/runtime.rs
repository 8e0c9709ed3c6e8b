//! The TUI's runtime: owns the terminal, the link and the input thread, turns events into
//! `Message`s, runs `update`, executes its effects and draws. The loop never waits on the
//! network: the link's tasks feed a channel, and a 20 Hz tick redraws.

use super::message::{Effect, Message};
use super::model::Model;
use super::terminal;
use super::update::update;
use super::view::view;
use crate::link::{Link, LinkEvent};
use crossterm::event::{self, Event, KeyEventKind};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

pub struct Config {
    pub address: String,
    /// The vehicle to follow first (`--sysid`); `None`: the first heard.
    pub sysid: Option<u8>,
    pub tlog: PathBuf,
    pub sitl_log: Option<PathBuf>,
}

/// Redraw period.
const FRAME: Duration = Duration::from_millis(50);

pub async fn run(cfg: Config) -> anyhow::Result<()> {
    let mut link = Link::open(&cfg.address, Some(&cfg.tlog)).await?;
    let mut guard = terminal::enter()?;
    let (key_tx, mut key_rx) = mpsc::unbounded_channel();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_input = stop.clone();
    // crossterm's reads block, so they get a thread of their own.
    let input = std::thread::spawn(move || {
        while !stop_input.load(Ordering::Relaxed) {
            if let Ok(true) = event::poll(Duration::from_millis(100)) {
                match event::read() {
                    Ok(Event::Key(k)) if k.kind != KeyEventKind::Release => {
                        if key_tx.send(k).is_err() {
                            break;
                        }
                    }
                    Ok(_) => {}
                    Err(_) => break,
                }
            }
        }
    });
    let clock = Instant::now();
    let now_us = || clock.elapsed().as_micros() as u64;
    let mut model = Model::new(
        &cfg.address,
        Some(cfg.tlog.display().to_string()),
        cfg.sitl_log.map(|p| p.display().to_string()),
    );
    model.vehicle = crate::vehicle::VehicleState::following(cfg.sysid);
    model.log(
        super::model::Level::Info,
        format!("Recording to {}", cfg.tlog.display()),
    );
    if let Some(s) = &model.sitl_log {
        let line = format!("SITL started; its output is in {s}");
        model.log(super::model::Level::Info, line);
    }
    let (plot_tx, mut plot_rx) = mpsc::unbounded_channel();
    let mut frame = tokio::time::interval(FRAME);
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let shutdown = crate::signals::shutdown_signal();
    tokio::pin!(shutdown);
    let mut link_open = true;
    loop {
        let (msg, redraw) = tokio::select! {
            Some(k) = key_rx.recv() => (Message::Key(k), true),
            ev = link.rx.recv(), if link_open => match ev {
                Some(LinkEvent::Message(header, msg)) => (Message::Mavlink { header, msg, now_us: now_us() }, false),
                Some(LinkEvent::Closed(why)) => { link_open = false; (Message::LinkClosed(why), true) }
                None => { link_open = false; (Message::LinkClosed("link tasks stopped".into()), true) }
            },
            Some(status) = link.status.recv() => (Message::LinkStatus(status), true),
            _ = frame.tick() => (Message::Tick { now_us: now_us() }, true),
            Some(done) = plot_rx.recv() => (done, true),
            _ = &mut shutdown => (Message::Quit, false),
        };
        let mut queue = VecDeque::from([msg]);
        while let Some(msg) = queue.pop_front() {
            for fx in update(&mut model, msg) {
                match fx {
                    Effect::Send(m) => link.send(m),
                    Effect::ReadFile { path, purpose } => {
                        let result = std::fs::read_to_string(&path).map_err(|e| e.to_string());
                        queue.push_back(Message::FileRead {
                            purpose,
                            path,
                            result,
                        });
                    }
                    Effect::WriteFile { path, contents } => {
                        let result =
                            params::write_atomic(std::path::Path::new(&path), contents.as_bytes())
                                .map_err(|e| e.to_string());
                        queue.push_back(Message::FileWritten { path, result });
                    }
                    Effect::WriteBytes { path, bytes } => {
                        let result = params::write_atomic(std::path::Path::new(&path), &bytes)
                            .map_err(|e| e.to_string());
                        queue.push_back(Message::FileWritten { path, result });
                    }
                    Effect::Plot { log } => {
                        // A long log takes seconds to plot: off the loop, answered by channel.
                        let tx = plot_tx.clone();
                        tokio::task::spawn_blocking(move || {
                            let result = plot_file(&log);
                            let _ = tx.send(Message::Plotted { log, result });
                        });
                    }
                    Effect::Quit => {}
                }
            }
        }
        if model.quit {
            break;
        }
        if redraw {
            guard.terminal.draw(|f| view(&model, f))?;
        }
    }
    stop.store(true, Ordering::Relaxed);
    drop(guard);
    let _ = input.join();
    Ok(())
}

/// `gcs plot LOG` into its default folder: the SVG files written.
fn plot_file(log: &str) -> Result<Vec<String>, String> {
    let path = std::path::Path::new(log);
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read it: {e}"))?;
    let ulog = crate::log_ulog::parse(&bytes)?;
    let files = crate::plot::plot(&ulog, &crate::plot::default_dir(path))?;
    if files.is_empty() {
        return Err("no topic to plot".into());
    }
    Ok(files.iter().map(|f| f.display().to_string()).collect())
}
