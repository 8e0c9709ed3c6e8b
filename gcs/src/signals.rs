//! Process signals for the subcommands and the TUI: its own module, so the TUI's runtime
//! and the command line do not import each other.

/// Resolves on SIGTERM only: `fly` answers Ctrl-C itself (the first one commands Hold).
pub async fn terminate_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                term.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    }
    #[cfg(not(unix))]
    std::future::pending::<()>().await;
}

/// Resolves on SIGHUP or SIGTERM: the TUI's terminal closed (tmux kill-session, a closed
/// ssh window) or a service manager stopping it. The TUI then quits as if `q` were pressed,
/// so the SITL it started is stopped rather than orphaned.
pub async fn hangup_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match (
            signal(SignalKind::hangup()),
            signal(SignalKind::terminate()),
        ) {
            (Ok(mut hup), Ok(mut term)) => {
                tokio::select! {
                    _ = hup.recv() => {}
                    _ = term.recv() => {}
                }
            }
            _ => std::future::pending::<()>().await,
        }
    }
    #[cfg(not(unix))]
    std::future::pending::<()>().await;
}

/// Ctrl-C presses from the moment this is made. One that comes while nobody is waiting is
/// kept for the next wait: a fresh `ctrl_c()` per wait would miss it.
pub struct Interrupts {
    #[cfg(unix)]
    sigint: Option<tokio::signal::unix::Signal>,
}

impl Interrupts {
    pub fn new() -> Self {
        Interrupts {
            #[cfg(unix)]
            sigint: tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt()).ok(),
        }
    }

    /// The next Ctrl-C.
    pub async fn next(&mut self) {
        #[cfg(unix)]
        match &mut self.sigint {
            Some(s) => {
                s.recv().await;
            }
            None => std::future::pending::<()>().await,
        }
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
    }

    /// Runs `f` unless Ctrl-C comes first.
    pub async fn unless<T>(&mut self, f: impl std::future::Future<Output = T>) -> Option<T> {
        tokio::select! {
            v = f => Some(v),
            _ = self.next() => None,
        }
    }
}

impl Default for Interrupts {
    fn default() -> Self {
        Self::new()
    }
}

/// Resolves on Ctrl-C (SIGINT) or SIGTERM; in the TUI's raw mode Ctrl-C is a key instead.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            },
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}
