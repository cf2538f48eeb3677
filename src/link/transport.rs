//! Byte transports of the link: UDP (listening or sending), TCP (server or
//! client) and serial ports, addressed by the `mavlink` crate's strings:
//! `udpin:0.0.0.0:14540`, `udpout:127.0.0.1:14550`, `tcpin:0.0.0.0:5760`,
//! `tcpout:127.0.0.1:5760`, `serial:/dev/ttyAMA0:921600`.
//!
//! A transport carries bytes only; framing is [`super::frame`]'s, so the
//! link can count what the crate's own transports would hide. UDP keeps
//! datagram boundaries (a frame never spans two datagrams); TCP and serial
//! are streams.
//!
//! `udpin` answers whoever sent to it last, as MAVProxy and PX4 do: a
//! companion listening for a flight controller does not know its port
//! until the first datagram arrives, and sends nothing before that.

use std::net::SocketAddr;
use std::str::FromStr;
use std::sync::Arc;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::Mutex;

/// Errors of parsing an address or opening a transport.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The address string is malformed.
    #[error(
        "invalid link address {address:?}: {reason} (expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:PORT:BAUD)"
    )]
    Address {
        /// The string given.
        address: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The OS refused to open it.
    #[error("cannot open {address}: {source}")]
    Open {
        /// The address.
        address: String,
        /// What the OS said.
        source: std::io::Error,
    },
}

/// Where the link connects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Address {
    /// Listen for datagrams on this address and answer their sender.
    UdpIn(SocketAddr),
    /// Send datagrams to this address (from an ephemeral port) and accept
    /// what comes back.
    UdpOut(SocketAddr),
    /// Accept TCP clients on this address (one at a time).
    TcpIn(SocketAddr),
    /// Connect to this TCP server.
    TcpOut(SocketAddr),
    /// A serial port at a baud rate.
    Serial {
        /// Device path, e.g. `/dev/ttyAMA0` or `COM3`.
        port: String,
        /// Baud rate, e.g. 57600 or 921600.
        baud: u32,
    },
}

impl Address {
    /// Whether the transport is a byte stream (TCP, serial) that can drop
    /// and must be reopened.
    pub fn is_stream(&self) -> bool {
        matches!(self, Address::TcpIn(_) | Address::TcpOut(_) | Address::Serial { .. })
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Address::UdpIn(a) => write!(f, "udpin:{a}"),
            Address::UdpOut(a) => write!(f, "udpout:{a}"),
            Address::TcpIn(a) => write!(f, "tcpin:{a}"),
            Address::TcpOut(a) => write!(f, "tcpout:{a}"),
            Address::Serial { port, baud } => write!(f, "serial:{port}:{baud}"),
        }
    }
}

impl FromStr for Address {
    type Err = TransportError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |reason: &str| TransportError::Address { address: s.to_string(), reason: reason.to_string() };
        let (scheme, rest) = s.split_once(':').ok_or_else(|| bad("no scheme"))?;
        let socket = || {
            use std::net::ToSocketAddrs;
            rest.to_socket_addrs()
                .map_err(|e| bad(&format!("{rest:?} is not HOST:PORT ({e})")))?
                .next()
                .ok_or_else(|| bad(&format!("{rest:?} resolves to no address")))
        };
        match scheme {
            "udpin" => Ok(Address::UdpIn(socket()?)),
            "udpout" | "udp" => Ok(Address::UdpOut(socket()?)),
            "tcpin" => Ok(Address::TcpIn(socket()?)),
            "tcpout" | "tcp" => Ok(Address::TcpOut(socket()?)),
            "serial" => {
                let (port, baud) = rest.rsplit_once(':').ok_or_else(|| bad("serial needs PORT:BAUD"))?;
                let baud = baud.parse().map_err(|_| bad(&format!("baud {baud:?} is not a number")))?;
                if port.is_empty() {
                    return Err(bad("empty serial port"));
                }
                Ok(Address::Serial { port: port.to_string(), baud })
            }
            other => Err(bad(&format!("unknown scheme {other:?}"))),
        }
    }
}

/// What one read returned.
pub enum Chunk {
    /// One UDP datagram.
    Datagram(Vec<u8>),
    /// Some bytes of a stream.
    Stream(Vec<u8>),
}

/// The receiving half of an open transport.
pub enum Reader {
    /// UDP socket (shared with the writer), where replies go, and whether
    /// replies follow the last sender (udpin) or stay on the target (udpout).
    Udp(Arc<UdpSocket>, Arc<Mutex<Option<SocketAddr>>>, bool),
    /// TCP stream.
    Tcp(tokio::net::tcp::OwnedReadHalf),
    /// Serial port.
    Serial(tokio::io::ReadHalf<tokio_serial::SerialStream>),
}

/// The sending half of an open transport.
pub enum Writer {
    /// UDP socket and the peer to send to (unknown until heard, for udpin).
    Udp(Arc<UdpSocket>, Arc<Mutex<Option<SocketAddr>>>),
    /// TCP stream.
    Tcp(tokio::net::tcp::OwnedWriteHalf),
    /// Serial port.
    Serial(tokio::io::WriteHalf<tokio_serial::SerialStream>),
}

/// Opens a transport. For `tcpin` this waits for a client.
pub async fn open(address: &Address) -> Result<(Reader, Writer, Option<SocketAddr>), TransportError> {
    let open_err = |source| TransportError::Open { address: address.to_string(), source };
    match address {
        Address::UdpIn(bind) => {
            let socket = Arc::new(UdpSocket::bind(bind).await.map_err(open_err)?);
            let local = socket.local_addr().ok();
            let peer = Arc::new(Mutex::new(None));
            Ok((Reader::Udp(socket.clone(), peer.clone(), true), Writer::Udp(socket, peer), local))
        }
        Address::UdpOut(target) => {
            let bind: SocketAddr =
                if target.is_ipv4() { SocketAddr::from(([0, 0, 0, 0], 0)) } else { SocketAddr::from(([0u16; 8], 0)) };
            let socket = Arc::new(UdpSocket::bind(bind).await.map_err(open_err)?);
            let local = socket.local_addr().ok();
            let peer = Arc::new(Mutex::new(Some(*target)));
            Ok((Reader::Udp(socket.clone(), peer.clone(), false), Writer::Udp(socket, peer), local))
        }
        Address::TcpIn(bind) => {
            let listener = TcpListener::bind(bind).await.map_err(open_err)?;
            let (stream, _) = listener.accept().await.map_err(open_err)?;
            let local = stream.local_addr().ok();
            stream.set_nodelay(true).map_err(open_err)?;
            let (r, w) = stream.into_split();
            Ok((Reader::Tcp(r), Writer::Tcp(w), local))
        }
        Address::TcpOut(target) => {
            let stream = TcpStream::connect(target).await.map_err(open_err)?;
            stream.set_nodelay(true).map_err(open_err)?;
            let local = stream.local_addr().ok();
            let (r, w) = stream.into_split();
            Ok((Reader::Tcp(r), Writer::Tcp(w), local))
        }
        Address::Serial { port, baud } => {
            use tokio_serial::SerialPortBuilderExt;
            let stream = tokio_serial::new(port, *baud)
                .open_native_async()
                .map_err(|e| open_err(std::io::Error::other(e.to_string())))?;
            let (r, w) = tokio::io::split(stream);
            Ok((Reader::Serial(r), Writer::Serial(w), None))
        }
    }
}

impl Reader {
    /// Waits for the next chunk. An error or an empty stream read means the
    /// transport is gone (streams) or failed.
    pub async fn read(&mut self) -> std::io::Result<Chunk> {
        let mut buf = vec![0u8; 4096];
        match self {
            Reader::Udp(socket, peer, follow_sender) => {
                let (n, from) = socket.recv_from(&mut buf).await?;
                if *follow_sender {
                    *peer.lock().await = Some(from);
                }
                buf.truncate(n);
                Ok(Chunk::Datagram(buf))
            }
            Reader::Tcp(stream) => read_stream(stream, buf).await,
            Reader::Serial(stream) => read_stream(stream, buf).await,
        }
    }
}

async fn read_stream<R: tokio::io::AsyncRead + Unpin>(stream: &mut R, mut buf: Vec<u8>) -> std::io::Result<Chunk> {
    let n = stream.read(&mut buf).await?;
    if n == 0 {
        return Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "peer closed the connection"));
    }
    buf.truncate(n);
    Ok(Chunk::Stream(buf))
}

impl Writer {
    /// Sends one frame's bytes. Returns false when there is nobody to send
    /// to yet (udpin before the first datagram).
    pub async fn write(&mut self, bytes: &[u8]) -> std::io::Result<bool> {
        match self {
            Writer::Udp(socket, peer) => {
                let Some(to) = *peer.lock().await else {
                    return Ok(false);
                };
                socket.send_to(bytes, to).await?;
                Ok(true)
            }
            Writer::Tcp(stream) => stream.write_all(bytes).await.map(|()| true),
            Writer::Serial(stream) => stream.write_all(bytes).await.map(|()| true),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scheme_parses_and_prints_back() {
        for s in [
            "udpin:0.0.0.0:14540",
            "udpout:127.0.0.1:14550",
            "tcpin:127.0.0.1:5760",
            "tcpout:127.0.0.1:5760",
            "serial:/dev/ttyAMA0:921600",
        ] {
            assert_eq!(s.parse::<Address>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn a_malformed_address_names_the_string_and_what_is_expected() {
        for s in ["udpin:nowhere", "carrier-pigeon:1", "serial:/dev/ttyS0:fast", "serial::57600", "14550"] {
            let err = s.parse::<Address>().unwrap_err().to_string();
            assert!(err.contains(&format!("{s:?}")), "{err}");
            assert!(err.contains("expected"), "{err}");
        }
    }
}
