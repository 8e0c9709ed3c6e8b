//! The autopilot started beside the simulator (unless `--no-autopilot`) and the lockstep
//! stream to it: shared memory, or TCP as an autopilot started by hand always uses.

use super::options::{Board, Cli, Instance, Lockstep};
use anyhow::{bail, Context, Result};
use autopilot::link::shm::ShmLink;
use mavlink::MavlinkReader;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::Child;
use std::time::{Duration, Instant};

/// Real ESCs stop when their signal stops; these do after this much wall time without an
/// actuator answer, so a stalled autopilot's motors are off within 0.1 s.
pub const ESC_TIMEOUT: Duration = Duration::from_millis(80);

/// How long the autopilot may take to finish its log after the simulator socket closes.
const CHILD_EXIT_WAIT: Duration = Duration::from_secs(3);

/// Poll before blocking: the answer to a step is due in microseconds, and a core that
/// sleeps here takes up to a timer tick (1 ms) to wake. Spinning past that keeps one
/// late step from making both sides sleep step after step (measured: 43x -> 150x).
const SPIN_FOR: Duration = Duration::from_millis(5);

/// Stops the autopilot when the simulator exits, however it exits.
struct ChildGuard(Option<Child>);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            // The socket is closed by now: the autopilot ends its log and exits by itself.
            let t0 = Instant::now();
            while t0.elapsed() < CHILD_EXIT_WAIT {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Removes the lockstep file if we leave before the autopilot has it open.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Marks the shared-memory stream closed however we leave: the autopilot's read then ends
/// and it finishes its log, as when a socket closes.
struct CloseOnDrop(ShmLink);

impl Drop for CloseOnDrop {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// The running autopilot and the lockstep stream to it. Fields drop in declaration order:
/// the stream closes first, so the autopilot sees the end and finishes its log while the
/// child guard waits for it.
pub struct AutopilotLink {
    pub reader: MavlinkReader<Box<dyn BufRead>>,
    pub writer: Box<dyn Write>,
    _close_shm: Option<CloseOnDrop>,
    _child: ChildGuard,
    _listener: Option<TcpListener>,
    _shm: Option<(ShmLink, RemoveOnDrop)>,
}

/// Opens the lockstep stream, starts the autopilot on it and waits until it is connected.
pub fn start(cli: &Cli, inst: &Instance) -> Result<AutopilotLink> {
    let shm = if cli.no_autopilot || cli.lockstep == Lockstep::Tcp {
        None
    } else {
        let path = lockstep_path(inst.layout.instance);
        let link = ShmLink::create(&path)
            .with_context(|| format!("cannot create the lockstep file {}", path.display()))?;
        Some((link, RemoveOnDrop(path)))
    };
    let listener = match shm {
        Some(_) => None,
        None => Some(
            TcpListener::bind(("0.0.0.0", inst.port))
                .with_context(|| format!("cannot listen on TCP {}", inst.port))?,
        ),
    };
    let mut child = if cli.no_autopilot {
        autopilot::say!("sim-bridge: waiting for an autopilot on TCP {}", inst.port);
        ChildGuard(None)
    } else {
        ChildGuard(Some(spawn_autopilot(
            cli,
            inst,
            shm.as_ref().map(|(_, f)| &f.0),
        )?))
    };
    let (reader, writer) = match (&shm, &listener) {
        (Some((link, file)), _) => attach_shm(link, &file.0, &mut child)?,
        (None, Some(listener)) => accept_tcp(listener)?,
        (None, None) => unreachable!("TCP lockstep has a listener"),
    };
    let close_shm = shm.as_ref().map(|(link, _)| CloseOnDrop(link.clone()));
    let l = &inst.layout;
    autopilot::say!(
        "sim-bridge: instance {} (system id {}, UDP {} -> {}, {} -> {}): autopilot connected ({}); speed-up {}",
        l.instance,
        l.system_id,
        l.gcs_local,
        l.gcs_remote,
        l.api_local,
        l.api_remote,
        if shm.is_some() {
            "shared memory"
        } else {
            "TCP"
        },
        cli.speedup
    );
    Ok(AutopilotLink {
        reader: MavlinkReader::new(reader),
        writer,
        _close_shm: close_shm,
        _child: child,
        _listener: listener,
        _shm: shm,
    })
}

/// Where the shared-memory lockstep file goes: RAM (/dev/shm) where there is one.
fn lockstep_path(instance: u16) -> PathBuf {
    let dir = PathBuf::from("/dev/shm");
    let dir = if dir.is_dir() {
        dir
    } else {
        std::env::temp_dir()
    };
    dir.join(format!(
        "quadpilot-lockstep-{instance}-{}",
        std::process::id()
    ))
}

/// Starts `autopilot --hal sim` on the shared-memory file `shm`, else on TCP `--port`, with
/// the instance's id and ports unless `--autopilot-arg` sets them.
fn spawn_autopilot(cli: &Cli, inst: &Instance, shm: Option<&PathBuf>) -> Result<Child> {
    let exe = match &cli.autopilot {
        Some(p) => p.clone(),
        None => std::env::current_exe()?.with_file_name("autopilot"),
    };
    let sim_arg = match shm {
        Some(path) => format!("--sim=shm:{}", path.display()),
        None => format!("--sim=tcpout:127.0.0.1:{}", inst.port),
    };
    std::process::Command::new(&exe)
        .arg("--hal")
        .arg("sim")
        .arg(sim_arg)
        .arg(format!("--params={}", inst.params.display()))
        .arg(format!("--log-dir={}", inst.log_dir.display()))
        .args(
            cli.vehicle
                .iter()
                .map(|v| format!("--vehicle={}", v.display())),
        )
        .args(board_args(cli))
        .args(inst.layout.autopilot_args_beside(&cli.autopilot_args))
        .args(&cli.autopilot_args)
        .spawn()
        .with_context(|| {
            format!(
                "cannot start {} (build it with cargo build -p autopilot)",
                exe.display()
            )
        })
}

/// The SITL pin map of the `pi` board, beside this crate.
pub const PI_SITL_PINS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../params/pi-pins-sitl.toml");

/// `--board pi`: the autopilot's board and its pin map (unless `--autopilot-arg` gives one).
fn board_args(cli: &Cli) -> Vec<String> {
    match cli.board {
        Board::Sim => Vec::new(),
        Board::Pi => {
            let mut v = vec!["--board=pi".to_string()];
            if !cli.autopilot_args.iter().any(|a| a.starts_with("--pins")) {
                v.push(format!("--pins={PI_SITL_PINS}"));
            }
            v
        }
    }
}

/// The stream's two ends.
type Streams = (Box<dyn BufRead>, Box<dyn Write>);

/// Waits (20 s at most) until the autopilot has the shared-memory file open, then removes
/// the file.
fn attach_shm(link: &ShmLink, path: &std::path::Path, child: &mut ChildGuard) -> Result<Streams> {
    let t0 = Instant::now();
    while !link.peer_attached() {
        if let Some(status) = child.0.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
            bail!(
                "the autopilot exited before it opened {} ({status})",
                path.display()
            );
        }
        if t0.elapsed() > Duration::from_secs(20) {
            bail!("the autopilot did not open {} within 20 s", path.display());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // Both sides have it mapped: nothing is left behind, however we exit.
    let _ = std::fs::remove_file(path);
    Ok((
        Box::new(BufReader::new(link.reader(SPIN_FOR, Some(ESC_TIMEOUT)))),
        Box::new(link.writer()),
    ))
}

/// Accepts the autopilot's TCP connection; reads time out after [`ESC_TIMEOUT`].
fn accept_tcp(listener: &TcpListener) -> Result<Streams> {
    let (stream, _) = listener.accept().context("accepting the autopilot")?;
    stream.set_nodelay(true)?;
    let writer = stream.try_clone()?;
    stream.set_read_timeout(Some(ESC_TIMEOUT))?;
    let spin = autopilot::link::spin::SpinReader::new(stream, SPIN_FOR)?;
    Ok((Box::new(BufReader::new(spin)), Box::new(writer)))
}
