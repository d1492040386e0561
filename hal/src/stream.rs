//! A byte stream read with a timeout: a serial port on the robot
//! ([`SerialStream`], serialport 4), a pseudo-terminal pair standing in for
//! the cable in tests ([`PtyPair`]: the driver opens its far end by path
//! exactly as it opens `/dev/ttyUSB0`), bytes in memory ([`MemoryStream`]).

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
}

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
