//! Datagrams with a timeout: a UDP socket bound to the lidar port with a
//! large receive buffer ([`UdpSource`]), or a capture played back
//! ([`CaptureSource`]). Lost datagrams show twice: as packets missing from
//! frames (`ouster::LidarCounters::dropped_packets`) and, for a socket, as
//! the kernel's own count of datagrams its full buffer refused
//! ([`DatagramSource::kernel_drops`]).

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use crate::stream::{StreamError, StreamErrorKind};

/// A source of datagrams.
pub trait DatagramSource {
    /// The next datagram into `buf` (its length), waiting at most `timeout`.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError>;

    /// Datagrams lost before they reached this source (a full socket
    /// buffer), where the source can tell.
    fn kernel_drops(&self) -> Option<u64> {
        None
    }

    /// When the last datagram was received (ns, the firmware's clock),
    /// where the source stamps what it receives ([`Tapped`](crate::tap::Tapped),
    /// a recording's replay); a driver takes its time from here, so a
    /// replay repeats it.
    fn received_ns(&self) -> Option<u64> {
        None
    }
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

/// The `drops` column of the /proc/net/udp line whose inode is `inode`.
fn udp_table_drops(table: &str, inode: &str) -> Option<u64> {
    table.lines().skip(1).find_map(|line| {
        let f: Vec<&str> = line.split_whitespace().collect();
        // sl local rem st tx:rx tr:when retrnsmt uid timeout inode ref pointer drops
        (f.len() >= 13 && f[9] == inode).then(|| f[12].parse().ok())?
    })
}

impl DatagramSource for UdpSource {
    /// Datagrams the kernel dropped for this socket because its receive
    /// buffer was full (the `drops` column of /proc/net/udp, found by the
    /// socket's inode): losses before the driver ever saw them. `None`
    /// where /proc does not say (not Linux, or no /proc).
    fn kernel_drops(&self) -> Option<u64> {
        use std::os::fd::AsRawFd;
        let link = std::fs::read_link(format!("/proc/self/fd/{}", self.socket.as_raw_fd())).ok()?;
        let inode = link
            .to_str()?
            .strip_prefix("socket:[")?
            .strip_suffix(']')?
            .to_string();
        let table = if self.addr.is_ipv4() {
            "/proc/net/udp"
        } else {
            "/proc/net/udp6"
        };
        udp_table_drops(&std::fs::read_to_string(table).ok()?, &inode)
    }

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
    fn the_drops_column_is_read_by_inode() {
        let table = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode ref pointer drops\n\
          1: 0100007F:1D4E 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4242 2 0000000000000000 17\n\
          2: 00000000:0044 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 99 2 0000000000000000 0\n";
        assert_eq!(udp_table_drops(table, "4242"), Some(17));
        assert_eq!(udp_table_drops(table, "99"), Some(0));
        assert_eq!(udp_table_drops(table, "7"), None);
        assert_eq!(udp_table_drops("garbage", "7"), None);
    }

    #[test]
    fn a_full_receive_buffer_shows_as_kernel_drops() {
        let mut source = UdpSource::bind("127.0.0.1:0".parse().unwrap(), 4096).unwrap();
        let dest = source.local_addr().unwrap();
        assert_eq!(source.kernel_drops(), Some(0));
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let sent = 400;
        for _ in 0..sent {
            socket.send_to(&[7u8; 8000], dest).unwrap();
        }
        let mut buf = vec![0u8; 65536];
        let mut received = 0u64;
        while source.recv(&mut buf, Duration::from_millis(50)).is_ok() {
            received += 1;
        }
        let drops = source.kernel_drops().unwrap();
        assert!(drops > 0, "received {received} of {sent}");
        assert_eq!(received + drops, sent);
    }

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
