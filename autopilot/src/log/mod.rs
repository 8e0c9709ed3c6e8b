//! The flight log: PX4 ULog files written on the vehicle. [`ulog`] encodes the messages
//! (pure), [`ring`] is the preallocated buffer between the control thread and the writer,
//! [`logger`] taps the flight loop each tick, and [`writer`] puts the bytes in files.

pub mod logger;
pub mod ring;
pub mod stderr;
pub mod ulog;
pub mod writer;

pub use logger::{text_channel, FlightLogger, LogConfig, LogSetup, TextSource, TextTap, TickInput};
pub use writer::WriterShared;
