//! `gcs --sitl`: starts `sim-bridge --speedup 1` (which starts the autopilot) in the
//! background with its output in the logs folder, and stops both when the guard drops —
//! on quit, Ctrl-C, or a panic that unwinds.

use anyhow::{bail, Context};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub const SIM_BRIDGE: &str = "sim-bridge";

pub struct Sitl {
    child: Child,
    pub log_path: PathBuf,
    pub exe: PathBuf,
}

/// `sim-bridge` next to our own binary (same target folder), else on PATH.
pub fn find_sim_bridge() -> Option<PathBuf> {
    let name = format!("{SIM_BRIDGE}{}", std::env::consts::EXE_SUFFIX);
    let beside = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join(&name)));
    beside.filter(|p| p.is_file()).or_else(|| {
        std::env::split_paths(&std::env::var_os("PATH")?)
            .map(|d| d.join(&name))
            .find(|p| p.is_file())
    })
}

/// Under `cargo run -p gcs`, builds sim-bridge and the autopilot with our profile first, so
/// the README's one command works from a clean checkout and never flies a stale SITL.
fn build_under_cargo() -> anyhow::Result<()> {
    let (Some(cargo), Some(dir)) = (
        std::env::var_os("CARGO"),
        std::env::var_os("CARGO_MANIFEST_DIR"),
    ) else {
        return Ok(());
    };
    if std::env::var("CARGO_PKG_NAME").as_deref() != Ok("gcs") {
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    let profile = exe
        .parent()
        .and_then(|d| d.file_name())
        .and_then(|n| n.to_str())
        .unwrap_or("debug");
    let mut cmd = Command::new(cargo);
    cmd.current_dir(dir)
        .args(["build", "--bins", "-p", SIM_BRIDGE, "-p", "autopilot"]);
    match profile {
        "debug" => {}
        "release" => {
            cmd.arg("--release");
        }
        other => {
            cmd.args(["--profile", other]);
        }
    }
    eprintln!("gcs: building the SITL (cargo build -p {SIM_BRIDGE} -p autopilot, {profile})");
    let status = cmd.status().context("cannot run cargo")?;
    if !status.success() {
        bail!("building {SIM_BRIDGE} failed ({status})");
    }
    Ok(())
}

impl Sitl {
    pub fn start(logs_dir: &Path) -> anyhow::Result<Sitl> {
        build_under_cargo()?;
        let Some(exe) = find_sim_bridge() else {
            bail!("{SIM_BRIDGE} is neither next to gcs nor on PATH (build it: cargo build --release -p sim-bridge)")
        };
        std::fs::create_dir_all(logs_dir)
            .with_context(|| format!("cannot create {}", logs_dir.display()))?;
        let log_path = crate::tlog::session_path(logs_dir, "sim-bridge.log");
        let log = File::create(&log_path)
            .with_context(|| format!("cannot create {}", log_path.display()))?;
        let mut cmd = Command::new(&exe);
        cmd.args(["--speedup", "1"])
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        #[cfg(unix)]
        {
            use std::os::unix::process::CommandExt;
            // Its own process group: our terminal's Ctrl-C does not reach it, and one
            // signal to the group stops sim-bridge and the autopilot it started.
            cmd.process_group(0);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {}", exe.display()))?;
        Ok(Sitl {
            child,
            log_path,
            exe,
        })
    }

    /// The exit status if the SITL has stopped by itself.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    fn signal_group(&self, signal: &str) -> bool {
        Command::new("kill")
            .args([
                format!("-{signal}"),
                "--".into(),
                format!("-{}", self.child.id()),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let grouped = cfg!(unix) && self.signal_group("TERM");
        if grouped {
            let deadline = Instant::now() + Duration::from_secs(3);
            while Instant::now() < deadline {
                // Reap sim-bridge so that its zombie does not keep the group alive.
                let _ = self.child.try_wait();
                if !self.signal_group("0") {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            self.signal_group("KILL");
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
