//! A byte stream read with a timeout: a serial port on the robot
//! ([`SerialStream`], serialport 4), a pseudo-terminal pair standing in for
//! the cable in tests ([`PtyPair`]: the driver opens its far end by path
//! exactly as it opens `/dev/ttyUSB0`), a file, FIFO or device opened by
//! path ([`FileStream`]), bytes in memory ([`MemoryStream`]).

use std::io::Read;
use std::time::Duration;

/// What went wrong reading a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamErrorKind {
    /// Nothing arrived within the timeout.
    Timeout,
    /// The other end is gone (end of file, device unplugged).
    Closed,
    /// The device could not be opened.
    NoDevice,
    Other,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{kind:?}: {detail}")]
pub struct StreamError {
    pub kind: StreamErrorKind,
    pub detail: String,
}

impl StreamError {
    pub fn new(kind: StreamErrorKind, detail: impl Into<String>) -> Self {
        Self {
            kind,
            detail: detail.into(),
        }
    }
}

/// A pseudo-terminal pair: the device side is written by a twin, the
/// driver opens [`Self::path`] as a serial port. The far end is kept open
/// for the pair's life, so the driver may open and close it freely.
pub struct PtyPair {
    /// The device's side.
    pub device: serialport::TTYPort,
    _far: serialport::TTYPort,
    path: String,
}

impl std::fmt::Debug for PtyPair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PtyPair({})", self.path)
    }
}

impl PtyPair {
    pub fn new() -> Result<Self, StreamError> {
        let (device, far) = serialport::TTYPort::pair().map_err(|e| {
            StreamError::new(
                StreamErrorKind::NoDevice,
                format!("cannot create a pseudo-terminal pair: {e} (is /dev/pts mounted?)"),
            )
        })?;
        let path = serialport::SerialPort::name(&far).ok_or_else(|| {
            StreamError::new(StreamErrorKind::NoDevice, "the pseudo-terminal has no name")
        })?;
        Ok(Self {
            device,
            _far: far,
            path,
        })
    }

    /// The driver's side, `/dev/pts/N`.
    pub fn path(&self) -> &str {
        &self.path
    }
}

/// A source of bytes.
pub trait ByteStream {
    /// Read at least one byte into `buf`, waiting at most `timeout`;
    /// `Err` of kind [`StreamErrorKind::Timeout`] if none came.
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError>;

    /// When the last read's bytes were received (ns, the firmware's
    /// clock), where the stream stamps them ([`Tapped`](crate::tap::Tapped),
    /// a recording's replay); a driver takes its time from here, so a
    /// replay repeats it.
    fn received_ns(&self) -> Option<u64> {
        None
    }
}

/// The baud rates a serial port is opened at: from 50, the lowest rate
/// termios names, to 4 000 000, its highest (B4000000).
pub const BAUD_RATES: std::ops::RangeInclusive<u32> = 50..=4_000_000;

/// A serial port, 8N1, raw.
pub struct SerialStream {
    port: Box<dyn serialport::SerialPort>,
    path: String,
}

impl std::fmt::Debug for SerialStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SerialStream({})", self.path)
    }
}

impl SerialStream {
    /// Open `path` (say `/dev/ttyUSB0`) at `baud` (the Ellipse's default is 115200).
    pub fn open(path: &str, baud: u32) -> Result<Self, StreamError> {
        if !BAUD_RATES.contains(&baud) {
            return Err(StreamError::new(
                StreamErrorKind::Other,
                format!(
                    "{path}: {baud} baud: a serial port runs at {} to {} baud (the Ellipse's default is 115200)",
                    BAUD_RATES.start(),
                    BAUD_RATES.end()
                ),
            ));
        }
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(100))
            .open()
            .map_err(|e| {
                StreamError::new(
                    StreamErrorKind::NoDevice,
                    format!("cannot open serial port {path} at {baud} baud: {e} (is the INS plugged in, and may this user open it? `ls -l {path}`)"),
                )
            })?;
        Ok(Self {
            port,
            path: path.to_string(),
        })
    }
}

impl ByteStream for SerialStream {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError> {
        self.port
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(|e| StreamError::new(StreamErrorKind::Other, format!("{}: {e}", self.path)))?;
        match self.port.read(buf) {
            Ok(0) => Err(StreamError::new(
                StreamErrorKind::Closed,
                format!("{}: end of stream", self.path),
            )),
            Ok(n) => Ok(n),
            // A wait a signal cut short (EINTR: the port's poll takes every
            // signal) received nothing either; the caller reads again.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted
                ) =>
            {
                Err(StreamError::new(
                    StreamErrorKind::Timeout,
                    format!("{}: nothing within {} ms", self.path, timeout.as_millis()),
                ))
            }
            Err(e) => Err(StreamError::new(
                StreamErrorKind::Closed,
                format!("{}: {e}", self.path),
            )),
        }
    }
}

/// A file read as a byte stream: a recording of the serial line, a FIFO
/// another program writes into, a character device. Opened without
/// blocking (opening a FIFO waits for a writer otherwise) and read after
/// poll(2) with the timeout, so a FIFO or device that stays silent times
/// out instead of blocking forever. The end of a file, or of a FIFO whose
/// writer closed it, is `Closed`.
#[derive(Debug)]
pub struct FileStream {
    file: std::fs::File,
    path: String,
}

impl FileStream {
    pub fn open(path: &std::path::Path) -> Result<Self, StreamError> {
        use std::os::unix::fs::OpenOptionsExt;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(path)
            .map_err(|e| {
                StreamError::new(
                    StreamErrorKind::NoDevice,
                    format!("{}: cannot open: {e}", path.display()),
                )
            })?;
        Ok(Self {
            file,
            path: path.display().to_string(),
        })
    }
}

impl ByteStream for FileStream {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError> {
        use std::os::fd::AsRawFd;
        let mut fd = libc::pollfd {
            fd: self.file.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = libc::c_int::try_from(timeout.as_millis()).unwrap_or(libc::c_int::MAX);
        // SAFETY: one pollfd, valid for the call; the descriptor is ours.
        let ready = unsafe { libc::poll(&mut fd, 1, ms) };
        let timed_out = || {
            StreamError::new(
                StreamErrorKind::Timeout,
                format!("{}: nothing within {} ms", self.path, timeout.as_millis()),
            )
        };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                return Err(timed_out());
            }
            return Err(StreamError::new(
                StreamErrorKind::Other,
                format!("{}: {e}", self.path),
            ));
        }
        if ready == 0 {
            // A FIFO that no writer has opened yet polls as quiet too.
            return Err(timed_out());
        }
        match self.file.read(buf) {
            Ok(0) => Err(StreamError::new(
                StreamErrorKind::Closed,
                format!("{}: end of file", self.path),
            )),
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
                ) =>
            {
                Err(timed_out())
            }
            Err(e) => Err(StreamError::new(
                StreamErrorKind::Other,
                format!("{}: {e}", self.path),
            )),
        }
    }
}

/// Bytes in memory, handed out in pieces of at most `piece` bytes; then
/// `Closed` (a recorded capture played back).
#[derive(Debug, Clone)]
pub struct MemoryStream {
    bytes: Vec<u8>,
    at: usize,
    piece: usize,
}

impl MemoryStream {
    pub fn new(bytes: Vec<u8>, piece: usize) -> Self {
        Self {
            bytes,
            at: 0,
            piece: piece.max(1),
        }
    }
}

impl ByteStream for MemoryStream {
    fn read(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<usize, StreamError> {
        if self.at >= self.bytes.len() {
            return Err(StreamError::new(
                StreamErrorKind::Closed,
                "end of the recorded bytes",
            ));
        }
        let n = buf.len().min(self.piece).min(self.bytes.len() - self.at);
        buf[..n].copy_from_slice(&self.bytes[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn mkfifo(path: &std::path::Path) {
        use std::os::unix::ffi::OsStrExt;
        let c = std::ffi::CString::new(path.as_os_str().as_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }

    #[test]
    fn a_fifo_times_out_while_silent_and_closes_when_its_writer_does() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("ins");
        mkfifo(&fifo);
        // No writer yet: opening does not wait, reading times out.
        let mut s = FileStream::open(&fifo).unwrap();
        let mut buf = [0u8; 16];
        let t0 = Instant::now();
        let e = s.read(&mut buf, Duration::from_millis(200)).unwrap_err();
        assert_eq!(e.kind, StreamErrorKind::Timeout);
        assert!(
            t0.elapsed() >= Duration::from_millis(190),
            "{:?}",
            t0.elapsed()
        );
        // A writer that sends nothing: still a timeout, then its bytes, then the end.
        let mut w = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
        let e = s.read(&mut buf, Duration::from_millis(50)).unwrap_err();
        assert_eq!(e.kind, StreamErrorKind::Timeout);
        std::io::Write::write_all(&mut w, b"abc").unwrap();
        assert_eq!(s.read(&mut buf, Duration::from_millis(500)).unwrap(), 3);
        assert_eq!(&buf[..3], b"abc");
        drop(w);
        let e = s.read(&mut buf, Duration::from_millis(500)).unwrap_err();
        assert_eq!(e.kind, StreamErrorKind::Closed);
    }

    #[test]
    fn a_file_reads_to_its_end_and_a_missing_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.bin");
        std::fs::write(&path, [1u8; 40]).unwrap();
        let mut s = FileStream::open(&path).unwrap();
        let mut buf = [0u8; 32];
        assert_eq!(s.read(&mut buf, Duration::ZERO).unwrap(), 32);
        assert_eq!(s.read(&mut buf, Duration::ZERO).unwrap(), 8);
        let e = s.read(&mut buf, Duration::ZERO).unwrap_err();
        assert_eq!(e.kind, StreamErrorKind::Closed);
        let e = FileStream::open(&dir.path().join("none")).unwrap_err();
        assert_eq!(e.kind, StreamErrorKind::NoDevice);
        assert!(e.detail.contains("none"), "{e}");
    }

    #[test]
    fn a_baud_rate_outside_what_termios_names_is_refused() {
        for baud in [0, 49, 4_000_001] {
            let e = SerialStream::open("/dev/null", baud).unwrap_err();
            assert!(e.detail.contains(&format!("{baud} baud")), "{e}");
            assert!(e.detail.contains("50 to 4000000"), "{e}");
        }
    }
}
