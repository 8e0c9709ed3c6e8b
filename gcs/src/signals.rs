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

/// Runs `f` unless Ctrl-C comes first.
pub async fn unless_interrupted<T>(f: impl std::future::Future<Output = T>) -> Option<T> {
    tokio::select! {
        v = f => Some(v),
        _ = tokio::signal::ctrl_c() => None,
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
