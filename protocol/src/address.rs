//! Transport addresses in rust-mavlink's syntax (`udpin:`, `udpout:`, `udpbcast:`,
//! `tcpin:`, `tcpout:`, `serial:PATH:BAUD`), parsed the same way by the vehicle and the
//! ground station so that each scheme either works or is refused by name.

use std::net::{IpAddr, SocketAddr, ToSocketAddrs};
use std::path::PathBuf;

/// What the address syntax offers, for error messages.
pub const SUPPORTED: &str = "udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT, serial:PATH:BAUD";

/// A transport address in rust-mavlink's syntax.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Address {
    /// Listen on a local UDP port and answer whoever writes to it.
    UdpIn(SocketAddr),
    /// Push to a UDP address (from a local port) and answer whoever writes back.
    UdpOut(SocketAddr),
    /// Push to a UDP broadcast address.
    UdpBcast(SocketAddr),
    /// A TCP server: every connected client hears everything.
    TcpIn(SocketAddr),
    /// A TCP client to `HOST:PORT`, reconnecting whenever the connection drops.
    TcpOut(String),
    /// A serial port (a telemetry radio on a UART) at a baud rate.
    Serial { path: PathBuf, baud: u32 },
}

fn host_port(scheme: &str, rest: &str) -> Result<(String, u16), String> {
    let example = format!("{scheme}:127.0.0.1:14550");
    let (host, port) = rest
        .rsplit_once(':')
        .ok_or_else(|| format!("{scheme}:{rest}: expected {scheme}:HOST:PORT, e.g. {example}"))?;
    let port: u16 = port.parse().map_err(|_| {
        format!("{scheme}:{rest}: port {port:?} is not a number 0..65535, e.g. {example}")
    })?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(format!("{scheme}:{rest}: no host, e.g. {example}"));
    }
    Ok((host.to_string(), port))
}

fn resolve(scheme: &str, rest: &str) -> Result<SocketAddr, String> {
    let (host, port) = host_port(scheme, rest)?;
    (host.as_str(), port)
        .to_socket_addrs()
        .map_err(|e| format!("{scheme}:{rest}: cannot resolve {host:?}: {e}"))?
        .next()
        .ok_or_else(|| format!("{scheme}:{rest}: {host:?} resolves to no address"))
}

impl Address {
    /// Parses `SCHEME:...`; the error names the problem and the supported schemes.
    pub fn parse(text: &str) -> Result<Address, String> {
        let Some((scheme, rest)) = text.split_once(':') else {
            return Err(format!("{text:?} has no scheme: use one of {SUPPORTED}"));
        };
        Ok(match scheme {
            "udpin" => Address::UdpIn(resolve(scheme, rest)?),
            "udpout" => Address::UdpOut(resolve(scheme, rest)?),
            "udpbcast" => Address::UdpBcast(resolve(scheme, rest)?),
            "tcpin" => Address::TcpIn(resolve(scheme, rest)?),
            "tcpout" => {
                // Resolved at every (re)connection: the ground station may come later.
                let (host, port) = host_port(scheme, rest)?;
                Address::TcpOut(format!("{host}:{port}"))
            }
            "serial" => {
                let (path, baud) = rest.rsplit_once(':').ok_or_else(|| {
                    format!(
                        "serial:{rest}: expected serial:PATH:BAUD, e.g. serial:/dev/ttyAMA0:57600"
                    )
                })?;
                let baud: u32 = baud
                    .parse()
                    .ok()
                    .filter(|b| *b > 0)
                    .ok_or_else(|| format!("serial:{rest}: baud rate {baud:?} is not a positive number, e.g. serial:/dev/ttyAMA0:57600"))?;
                if path.is_empty() {
                    return Err(format!(
                        "serial:{rest}: no device path, e.g. serial:/dev/ttyAMA0:57600"
                    ));
                }
                Address::Serial {
                    path: PathBuf::from(path),
                    baud,
                }
            }
            // Digits before the colon: a bare HOST:PORT (or an IPv6 address).
            _ if scheme.parse::<IpAddr>().is_ok() || scheme == "localhost" => {
                return Err(format!(
                    "{text:?} has no scheme: use one of {SUPPORTED} (e.g. udpout:{text})"
                ))
            }
            _ => {
                return Err(format!(
                    "scheme {scheme:?} in {text:?} is not supported: use one of {SUPPORTED}"
                ))
            }
        })
    }

    pub fn scheme(&self) -> &'static str {
        match self {
            Address::UdpIn(_) => "udpin",
            Address::UdpOut(_) => "udpout",
            Address::UdpBcast(_) => "udpbcast",
            Address::TcpIn(_) => "tcpin",
            Address::TcpOut(_) => "tcpout",
            Address::Serial { .. } => "serial",
        }
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Address::UdpIn(a) | Address::UdpOut(a) | Address::UdpBcast(a) | Address::TcpIn(a) => {
                write!(f, "{}:{a}", self.scheme())
            }
            Address::TcpOut(a) => write!(f, "tcpout:{a}"),
            Address::Serial { path, baud } => write!(f, "serial:{}:{baud}", path.display()),
        }
    }
}
