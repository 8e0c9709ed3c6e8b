//! What every subcommand reports through: the exit codes and [`Out`] (a human line, or
//! JSON with `--json`). Below `cli` and the subcommand files, so none of them import
//! each other to report.

use crate::json::Json;
use crate::services::ServiceError;
use std::path::Path;

/// Exit codes.
pub mod exit {
    pub const OK: u8 = 0;
    /// Refused, by the vehicle (its reason is printed) or by our own checks before sending.
    pub const REFUSED: u8 = 1;
    /// No vehicle heartbeat within the wait, or the link could not be opened.
    pub const NO_VEHICLE: u8 = 2;
    /// The vehicle stopped answering (a service ran out of retries, the link was lost).
    pub const NO_ANSWER: u8 = 3;
    pub const USAGE: u8 = 64;
    pub const INTERRUPTED: u8 = 130;
}

/// Where results go: a human line, or JSON on stdout; failures also to stderr.
pub struct Out {
    pub json: bool,
}

impl Out {
    pub(crate) fn ok(&self, human: impl AsRef<str>, json: Json) -> u8 {
        if self.json {
            println!("{json}");
        } else {
            println!("{}", human.as_ref());
        }
        exit::OK
    }

    pub(crate) fn fail(&self, code: u8, human: impl AsRef<str>, mut json: Json) -> u8 {
        eprintln!("gcs: {}", human.as_ref());
        if self.json {
            if let Json::Obj(fields) = &mut json {
                fields.insert(0, ("ok".into(), Json::Bool(false)));
                fields.push(("error".into(), Json::from(human.as_ref())));
            }
            println!("{json}");
        }
        code
    }

    pub(crate) fn service_error(&self, what: &str, e: &ServiceError) -> u8 {
        let code = match e {
            ServiceError::Timeout { .. } => exit::NO_ANSWER,
            _ => exit::REFUSED,
        };
        self.fail(
            code,
            format!("{what}: {e}"),
            Json::obj([("what", Json::from(what))]),
        )
    }
}

/// A file's text, or the line that says why not.
pub(crate) fn read_text(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

pub(crate) fn write_text(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}
