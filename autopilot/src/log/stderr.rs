//! Lines on standard error written whole. The autopilot and sim-bridge share one stderr
//! (sim-bridge's log), and `eprintln!` on Rust's unbuffered stderr issues one write per
//! formatted piece, so another process's line could land mid-line and hide ours from a
//! reader that looks for `t=… s: <event>`.

use std::fmt::Arguments;
use std::io::{Cursor, Write};

/// Longest line written in one piece; a longer one falls back to `eprintln!`.
const MAX_LINE: usize = 1024;

/// Writes `args` and a newline to stderr in a single write (an `O_APPEND` write of this size
/// is not interleaved with another process's). Allocates nothing.
pub fn line(args: Arguments) {
    let mut buf = [0u8; MAX_LINE];
    match formatted(args, &mut buf) {
        Some(n) => {
            let _ = std::io::stderr().write_all(&buf[..n]);
        }
        None => eprintln!("{args}"),
    }
}

/// `args` and a newline in `buf`: its length, or None where it does not fit.
fn formatted(args: Arguments, buf: &mut [u8]) -> Option<usize> {
    let mut cur = Cursor::new(buf);
    writeln!(cur, "{args}")
        .ok()
        .map(|()| cur.position() as usize)
}

/// `eprintln!`, written as one piece (see [`line`]).
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::log::stderr::line(format_args!($($arg)*))
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_fits_the_buffer_and_a_long_one_does_not() {
        let mut buf = [0u8; MAX_LINE];
        let n = formatted(
            format_args!("sim-bridge: t={:.3} s: {}", 2.5, "RcSticks"),
            &mut buf,
        );
        assert_eq!(&buf[..n.unwrap()], b"sim-bridge: t=2.500 s: RcSticks\n");
        let long = "x".repeat(MAX_LINE);
        assert_eq!(formatted(format_args!("{long}"), &mut buf), None);
    }
}
