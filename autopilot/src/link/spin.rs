//! A TCP reader for the simulator lockstep that polls briefly before it blocks. Each
//! step is a ping-pong between two processes; blocking at once puts the waiting core to
//! sleep, and waking it costs more than the step itself (measured: 11× real time
//! blocking, see the README), so the reader spins for a short while first.

use std::io::{self, Read};
use std::net::TcpStream;
use std::time::{Duration, Instant};

pub struct SpinReader {
    stream: TcpStream,
    spin: Duration,
    nonblocking: bool,
}

impl SpinReader {
    /// Reads from `stream`, polling for up to `spin` before a blocking read (which keeps
    /// the stream's read timeout).
    pub fn new(stream: TcpStream, spin: Duration) -> io::Result<Self> {
        stream.set_nonblocking(true)?;
        Ok(SpinReader {
            stream,
            spin,
            nonblocking: true,
        })
    }

    fn set_nonblocking(&mut self, on: bool) -> io::Result<()> {
        if self.nonblocking != on {
            self.stream.set_nonblocking(on)?;
            self.nonblocking = on;
        }
        Ok(())
    }
}

impl Read for SpinReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.set_nonblocking(true)?;
        let start = Instant::now();
        loop {
            match self.stream.read(buf) {
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if start.elapsed() >= self.spin {
                        break;
                    }
                    std::hint::spin_loop();
                }
                other => return other,
            }
        }
        self.set_nonblocking(false)?;
        self.stream.read(buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::net::TcpListener;

    #[test]
    fn reads_data_that_arrives_during_the_spin_and_after_it() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let writer = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.write_all(b"fast").unwrap();
            std::thread::sleep(Duration::from_millis(50));
            s.write_all(b"slow").unwrap();
        });
        let mut r = SpinReader::new(
            TcpStream::connect(addr).unwrap(),
            Duration::from_micros(200),
        )
        .unwrap();
        let mut buf = [0u8; 4];
        r.read_exact(&mut buf).unwrap();
        assert_eq!(&buf, b"fast");
        r.read_exact(&mut buf).unwrap();
        assert_eq!(&buf, b"slow");
        writer.join().unwrap();
        assert_eq!(r.read(&mut buf).unwrap(), 0, "end of stream");
    }
}
