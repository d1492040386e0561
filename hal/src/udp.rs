//! Datagrams with a timeout: a UDP socket bound to the lidar port with a
//! large receive buffer ([`UdpSource`]), or a capture played back
//! ([`CaptureSource`]). Lost datagrams show as packets missing from
//! frames (`ouster::LidarCounters::dropped_packets`).

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use crate::stream::{StreamError, StreamErrorKind};

/// A source of datagrams.
pub trait DatagramSource {
    /// The next datagram into `buf` (its length), waiting at most `timeout`.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError>;
}

/// A UDP socket.
#[derive(Debug)]
pub struct UdpSource {
    socket: UdpSocket,
    addr: SocketAddr,
    /// The receive buffer the kernel granted (bytes).
    pub receive_buffer: usize,
}

impl UdpSource {
    /// Bind `addr` (say `0.0.0.0:7502`) asking for a receive buffer of
    /// `buffer_bytes` (the kernel may cap it at net.core.rmem_max).
    pub fn bind(addr: SocketAddr, buffer_bytes: usize) -> Result<Self, StreamError> {
        let fail = |what: &str, e: std::io::Error| {
            StreamError::new(
                StreamErrorKind::NoDevice,
                format!("UDP {addr}: {what}: {e}"),
            )
        };
        let domain = socket2::Domain::for_address(addr);
        let s = socket2::Socket::new(domain, socket2::Type::DGRAM, Some(socket2::Protocol::UDP))
            .map_err(|e| fail("cannot create the socket", e))?;
        s.set_reuse_address(true)
            .map_err(|e| fail("SO_REUSEADDR", e))?;
        s.set_recv_buffer_size(buffer_bytes)
            .map_err(|e| fail("SO_RCVBUF", e))?;
        s.bind(&addr.into())
            .map_err(|e| fail("cannot bind (is another program on this port?)", e))?;
        let receive_buffer = s.recv_buffer_size().unwrap_or(0);
        if receive_buffer < buffer_bytes {
            log::warn!(
                "UDP {addr}: receive buffer {receive_buffer} bytes of {buffer_bytes} asked; raise net.core.rmem_max"
            );
        }
        Ok(Self {
            socket: s.into(),
            addr,
            receive_buffer,
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }
}

impl DatagramSource for UdpSource {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))
            .map_err(|e| {
                StreamError::new(StreamErrorKind::Other, format!("UDP {}: {e}", self.addr))
            })?;
        match self.socket.recv(buf) {
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Err(StreamError::new(
                    StreamErrorKind::Timeout,
                    format!(
                        "UDP {}: nothing within {} ms",
                        self.addr,
                        timeout.as_millis()
                    ),
                ))
            }
            Err(e) => Err(StreamError::new(
                StreamErrorKind::Other,
                format!("UDP {}: {e}", self.addr),
            )),
        }
    }
}

/// A pcap capture as a datagram source (no waiting; `Closed` at its end).
pub struct CaptureSource<R: std::io::Read> {
    reader: crate::pcap::PcapReader<R>,
    scratch: Vec<u8>,
}

impl<R: std::io::Read> CaptureSource<R> {
    pub fn new(reader: crate::pcap::PcapReader<R>) -> Self {
        Self {
            reader,
            scratch: Vec::with_capacity(65_536),
        }
    }
}

impl<R: std::io::Read> DatagramSource for CaptureSource<R> {
    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<usize, StreamError> {
        match self.reader.next_datagram(&mut self.scratch) {
            Ok(Some(_)) => {
                let n = self.scratch.len().min(buf.len());
                buf[..n].copy_from_slice(&self.scratch[..n]);
                Ok(n)
            }
            Ok(None) => Err(StreamError::new(
                StreamErrorKind::Closed,
                "end of the capture",
            )),
            Err(e) => Err(StreamError::new(StreamErrorKind::Other, e.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bound_socket_receives_what_is_sent_and_times_out_when_quiet() {
        let mut src = UdpSource::bind("127.0.0.1:0".parse().unwrap(), 4 << 20).unwrap();
        let to = src.local_addr().unwrap();
        assert!(src.receive_buffer > 0);
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let packet = vec![7u8; 24_832];
        tx.send_to(&packet, to).unwrap();
        let mut buf = vec![0u8; 65_536];
        let n = src.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert_eq!(&buf[..n], &packet[..]);
        let quiet = src.recv(&mut buf, Duration::from_millis(20)).unwrap_err();
        assert_eq!(quiet.kind, StreamErrorKind::Timeout);
        // An address this machine does not have is named in the error.
        let e = UdpSource::bind("203.0.113.1:7502".parse().unwrap(), 1 << 20).unwrap_err();
        assert!(e.detail.contains("203.0.113.1:7502"), "{e}");
    }
}
