//! `gcs log list|download|erase` and `gcs plot`: the log services driven over a session,
//! with a progress bar on a terminal and one line (or JSON object) of result.

use super::out::{exit, Out};
use crate::json::Json;
use crate::log_services::{erase, utc_text, LogDownload, LogEntry, LogList};
use crate::services::{Service, ServiceError, Target};
use crate::session::Session;
use clap::Subcommand;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Subcommand, Debug)]
pub enum LogCmd {
    /// The logs on the vehicle: id, size, start time (UTC).
    List,
    /// Download a log (an id from `gcs log list`, or `latest`), byte for byte; resumes
    /// over a lossy link.
    Download {
        id: String,
        /// Where to write it [default: log_ID_START.ulg in the current folder].
        #[arg(long, short, value_name = "FILE")]
        output: Option<PathBuf>,
    },
    /// Delete every log on the vehicle (the one being written stays).
    Erase,
}

impl LogCmd {
    /// Checks that need no vehicle.
    pub fn check(&self) -> Result<(), String> {
        match self {
            LogCmd::Download { id, .. }
                if id != "latest" && id.parse::<u16>().map_or(true, |n| n == 0) =>
            {
                Err(format!(
                    "log id {id:?}: give a number from `gcs log list` (1, 2, …) or `latest`"
                ))
            }
            _ => Ok(()),
        }
    }
}

fn entry_json(e: &LogEntry) -> Json {
    Json::obj([
        ("id", Json::from(u64::from(e.id))),
        ("size", Json::from(u64::from(e.size))),
        ("time_utc", Json::from(u64::from(e.time_utc))),
        ("start", Json::from(utc_text(e.time_utc))),
    ])
}

async fn list(s: &mut Session, out: &Out, target: Target) -> Result<Vec<LogEntry>, u8> {
    s.run(&mut LogList::new(target))
        .await
        .map_err(|e| out.service_error("log list", &e))
}

pub async fn run(s: &mut Session, out: &Out, target: Target, cmd: &LogCmd) -> u8 {
    match cmd {
        LogCmd::List => {
            let logs = match list(s, out, target).await {
                Ok(l) => l,
                Err(code) => return code,
            };
            let mut human = format!("{} log(s) on the vehicle", logs.len());
            for e in &logs {
                human.push_str(&format!(
                    "\n{:>4}  {:>10} bytes  {}",
                    e.id,
                    e.size,
                    utc_text(e.time_utc)
                ));
            }
            out.ok(
                human,
                Json::obj([
                    ("ok", Json::Bool(true)),
                    ("logs", Json::Arr(logs.iter().map(entry_json).collect())),
                ]),
            )
        }
        LogCmd::Erase => {
            let before = match list(s, out, target).await {
                Ok(l) => l.len(),
                Err(code) => return code,
            };
            // LOG_ERASE has no answer: erase, then list, and try again if nothing went.
            let mut left = before;
            for _ in 0..3 {
                s.send([erase(target)]);
                s.settle(Duration::from_millis(500), |_| false).await;
                left = match list(s, out, target).await {
                    Ok(l) => l.len(),
                    Err(code) => return code,
                };
                if left < before || left == 0 {
                    break;
                }
            }
            if left >= before && before > 0 {
                return out.fail(
                    exit::NO_ANSWER,
                    format!("log erase: the vehicle still lists {left} log(s)"),
                    Json::obj([("left", Json::from(left as u64))]),
                );
            }
            out.ok(
                format!(
                    "erased {} log(s); {left} left (the one being written stays)",
                    before - left
                ),
                Json::obj([
                    ("ok", Json::Bool(true)),
                    ("erased", Json::from((before - left) as u64)),
                    ("left", Json::from(left as u64)),
                ]),
            )
        }
        LogCmd::Download { id, output } => download(s, out, target, id, output.as_deref()).await,
    }
}

async fn download(
    s: &mut Session,
    out: &Out,
    target: Target,
    id: &str,
    output: Option<&Path>,
) -> u8 {
    let logs = match list(s, out, target).await {
        Ok(l) => l,
        Err(code) => return code,
    };
    let entry = if id == "latest" {
        logs.last().copied()
    } else {
        logs.iter().find(|e| id.parse() == Ok(e.id)).copied()
    };
    let Some(entry) = entry else {
        return out.fail(
            exit::REFUSED,
            format!(
                "no log {id} on the vehicle ({} log(s): see gcs log list)",
                logs.len()
            ),
            Json::obj([("id", Json::from(id))]),
        );
    };
    let path = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(crate::log_services::default_file_name(&entry)));
    let mut dl = LogDownload::new(target, entry);
    let t0 = Instant::now();
    let bar = std::io::stderr().is_terminal() && !out.json;
    let result = drive(s, &mut dl, |d| {
        if bar {
            let (got, total) = d.progress();
            let rate = got as f64 / t0.elapsed().as_secs_f64().max(1e-3) / 1000.0;
            eprint!(
                "\rlog {}: {} {:>3}% {got}/{total} bytes {rate:.0} kB/s ",
                entry.id,
                crate::fly::progress_bar(got, total, 30),
                (got * 100).checked_div(total).unwrap_or(100)
            );
            let _ = std::io::stderr().flush();
        }
    })
    .await;
    if bar {
        eprintln!();
    }
    let done = match result {
        Ok(d) => d,
        Err(e) => return out.service_error("log download", &e),
    };
    if let Err(e) = params::write_atomic(&path, &done.bytes) {
        return out.fail(
            exit::REFUSED,
            format!("cannot write {}: {e}", path.display()),
            Json::obj([("file", Json::from(path.display().to_string()))]),
        );
    }
    let secs = t0.elapsed().as_secs_f64();
    out.ok(
        format!(
            "log {} → {} ({} bytes in {secs:.1} s, {:.0} kB/s, {} gap requests)",
            entry.id,
            path.display(),
            done.bytes.len(),
            done.bytes.len() as f64 / secs.max(1e-3) / 1000.0,
            done.gap_requests
        ),
        Json::obj([
            ("ok", Json::Bool(true)),
            ("id", Json::from(u64::from(entry.id))),
            ("file", Json::from(path.display().to_string())),
            ("size", Json::from(done.bytes.len() as u64)),
            ("seconds", Json::from(secs)),
            ("gap_requests", Json::from(u64::from(done.gap_requests))),
        ]),
    )
}

/// [`Session::run`] with a progress callback every 200 ms.
async fn drive(
    s: &mut Session,
    svc: &mut LogDownload,
    progress: impl Fn(&LogDownload),
) -> Result<crate::log_services::Downloaded, ServiceError> {
    let mut out = Vec::new();
    svc.start(s.now_us(), &mut out);
    s.send(out.drain(..));
    let mut next_bar = Instant::now();
    loop {
        if let Some(inb) = s.recv(Duration::from_millis(20)).await {
            let done = svc.handle(inb.rx(), &mut out);
            s.send(out.drain(..));
            if let Some(r) = done {
                progress(svc);
                return r;
            }
        }
        let done = svc.poll(s.now_us(), &mut out);
        s.send(out.drain(..));
        if let Some(r) = done {
            return r;
        }
        if Instant::now() >= next_bar {
            next_bar = Instant::now() + Duration::from_millis(200);
            progress(svc);
        }
    }
}

/// `gcs plot LOG.ulg [--out DIR]`.
pub fn plot(out: &Out, file: &Path, dir: Option<&Path>) -> u8 {
    let fail = |code, e: String| {
        out.fail(
            code,
            e,
            Json::obj([("file", Json::from(file.display().to_string()))]),
        )
    };
    let bytes = match std::fs::read(file) {
        Ok(b) => b,
        Err(e) => return fail(exit::USAGE, format!("cannot read {}: {e}", file.display())),
    };
    let log = match crate::log_ulog::parse(&bytes) {
        Ok(l) => l,
        Err(e) => return fail(exit::REFUSED, format!("{}: {e}", file.display())),
    };
    let dir = dir
        .map(Path::to_path_buf)
        .unwrap_or_else(|| crate::plot::default_dir(file));
    match crate::plot::plot(&log, &dir) {
        Ok(files) if files.is_empty() => fail(
            exit::REFUSED,
            format!("{}: no topic to plot", file.display()),
        ),
        Ok(files) => out.ok(
            format!(
                "{} plot(s) in {}: {}",
                files.len(),
                dir.display(),
                files
                    .iter()
                    .filter_map(|f| f.file_name())
                    .map(|f| f.to_string_lossy())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Json::obj([
                ("ok", Json::Bool(true)),
                ("dir", Json::from(dir.display().to_string())),
                (
                    "files",
                    Json::Arr(
                        files
                            .iter()
                            .map(|f| Json::from(f.display().to_string()))
                            .collect(),
                    ),
                ),
                ("dropouts", Json::from(log.dropouts.len() as u64)),
            ]),
        ),
        Err(e) => fail(exit::REFUSED, e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn download_ids_are_checked_before_connecting() {
        let dl = |id: &str| {
            LogCmd::Download {
                id: id.into(),
                output: None,
            }
            .check()
        };
        assert!(dl("1").is_ok() && dl("latest").is_ok());
        for bad in ["0", "-1", "first", "70000"] {
            assert!(dl(bad).unwrap_err().contains("gcs log list"), "{bad}");
        }
    }
}
