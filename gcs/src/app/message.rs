//! The Elm architecture's vocabulary: every [`Message`] `update` takes in, and every
//! [`Effect`] it gives back for the runtime to execute.

use crate::link::LinkStatus;
use crossterm::event::KeyEvent;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;

// MAVLink messages are most of the traffic; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Message {
    Key(KeyEvent),
    Mavlink {
        header: MavHeader,
        msg: MavMessage,
        now_us: u64,
    },
    LinkClosed(String),
    /// The link itself reports (a TCP link lost and reconnecting, or back; signing refusals).
    LinkStatus(LinkStatus),
    Tick {
        now_us: u64,
    },
    FileRead {
        purpose: FilePurpose,
        path: String,
        result: Result<String, String>,
    },
    FileWritten {
        path: String,
        result: Result<(), String>,
    },
    /// A plot of a downloaded log finished: the SVG files, or why not.
    Plotted {
        log: String,
        result: Result<Vec<String>, String>,
    },
    /// Ctrl-C or SIGTERM from outside the terminal.
    Quit,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FilePurpose {
    MissionLoad,
    ParamLoad,
    ParamDiff,
}

// Sends are most of the effects; boxing each would cost an allocation apiece.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    Send(MavMessage),
    ReadFile {
        path: String,
        purpose: FilePurpose,
    },
    WriteFile {
        path: String,
        contents: String,
    },
    /// A downloaded log, written atomically.
    WriteBytes {
        path: String,
        bytes: Vec<u8>,
    },
    /// `gcs plot` of a log file, off the UI thread; answers with `Message::Plotted`.
    Plot {
        log: String,
    },
    Quit,
}
