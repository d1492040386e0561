//! The SBG sbgECom binary protocol (Ellipse-N INS; docs/hardware.md, SBG):
//! frame sync and resync on garbage, CRC-16 (KERMIT) and ETX checks,
//! length limits, and the output logs the firmware uses. Fields are only
//! ever appended by newer firmware, so every log is read up to its known
//! fields and optional trailing fields are read when present.
//!
//! Frame: `FF 5A | MSG | CLASS | LEN u16 LE | payload | CRC u16 LE | 33`,
//! the CRC over MSG, CLASS, LEN and the payload.

/// First and second sync bytes.
pub const SYNC: [u8; 2] = [0xFF, 0x5A];
/// End-of-frame byte.
pub const ETX: u8 = 0x33;
/// Largest payload of a standard frame.
pub const MAX_PAYLOAD: usize = 4086;
/// Bytes of a frame besides its payload.
pub const OVERHEAD: usize = 9;

/// Output-log class.
pub const CLASS_LOG_ECOM_0: u8 = 0x00;
pub const LOG_STATUS: u8 = 1;
pub const LOG_UTC_TIME: u8 = 2;
pub const LOG_IMU_DATA: u8 = 3;
pub const LOG_EKF_EULER: u8 = 6;
pub const LOG_EKF_QUAT: u8 = 7;
pub const LOG_EKF_NAV: u8 = 8;

/// CRC-16/KERMIT: reflected polynomial 0x8408, initial 0, no final XOR.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bytes {
        crc ^= b as u16;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x8408
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// A whole standard frame around `payload` (what the SBG twin writes).
/// `None` if the payload is longer than [`MAX_PAYLOAD`].
pub fn encode_frame(class: u8, msg: u8, payload: &[u8], out: &mut Vec<u8>) -> Option<()> {
    if payload.len() > MAX_PAYLOAD || class & 0x80 != 0 {
        return None;
    }
    let start = out.len();
    out.extend_from_slice(&SYNC);
    out.push(msg);
    out.push(class);
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    let crc = crc16(&out[start + 2..]);
    out.extend_from_slice(&crc.to_le_bytes());
    out.push(ETX);
    Some(())
}

/// Counters of a stream: what was found, and what was thrown away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamCounters {
    pub frames: u64,
    pub crc_errors: u64,
    pub etx_errors: u64,
    /// Headers announcing more than [`MAX_PAYLOAD`] bytes (or a large
    /// frame, which the output logs never use).
    pub bad_lengths: u64,
    /// Times the parser dropped bytes to look for the next sync.
    pub resyncs: u64,
    /// Bytes dropped while resynchronising.
    pub skipped_bytes: u64,
}

/// One frame found in a stream: class, message id, payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRef<'a> {
    pub class: u8,
    pub msg: u8,
    pub payload: &'a [u8],
}

/// A byte-stream parser with a fixed buffer (two maximal frames): bytes
/// go in with [`Self::push`], frames come out of [`Self::next_frame`].
/// Allocates once, at creation.
#[derive(Debug)]
pub struct StreamParser {
    buf: Vec<u8>,
    len: usize,
    /// Start of the unread bytes in `buf`.
    start: usize,
    counters: StreamCounters,
}

impl Default for StreamParser {
    fn default() -> Self {
        Self::new()
    }
}

impl StreamParser {
    pub fn new() -> Self {
        Self {
            buf: vec![0; 2 * (MAX_PAYLOAD + OVERHEAD)],
            len: 0,
            start: 0,
            counters: StreamCounters::default(),
        }
    }

    pub fn counters(&self) -> StreamCounters {
        self.counters
    }

    /// Take as many of `bytes` as fit; returns how many were taken (call
    /// [`Self::next_frame`] until `None` to make room for the rest).
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.len, 0);
            self.len -= self.start;
            self.start = 0;
        }
        let n = bytes.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&bytes[..n]);
        self.len += n;
        n
    }

    fn skip(&mut self, n: usize) {
        self.start += n;
        self.counters.skipped_bytes += n as u64;
    }

    /// The next valid frame of the bytes pushed so far, or `None` if more
    /// bytes are needed. Garbage, bad CRCs, bad ETX and impossible lengths
    /// are counted and skipped, resynchronising on the next `FF 5A`.
    pub fn next_frame(&mut self) -> Option<FrameRef<'_>> {
        loop {
            let data = &self.buf[self.start..self.len];
            // Find a sync pair; keep a lone trailing 0xFF for the next push.
            let at = data.windows(2).position(|w| w == SYNC);
            match at {
                Some(0) => {}
                Some(k) => {
                    self.counters.resyncs += 1;
                    self.skip(k);
                    continue;
                }
                None => {
                    let keep = usize::from(data.last() == Some(&SYNC[0]));
                    if data.len() > keep {
                        self.counters.resyncs += 1;
                        self.skip(data.len() - keep);
                    }
                    return None;
                }
            }
            if data.len() < 6 {
                return None;
            }
            let (msg, class) = (data[2], data[3]);
            let length = u16::from_le_bytes([data[4], data[5]]) as usize;
            if length > MAX_PAYLOAD || class & 0x80 != 0 {
                self.counters.bad_lengths += 1;
                self.counters.resyncs += 1;
                self.skip(1);
                continue;
            }
            let total = length + OVERHEAD;
            if data.len() < total {
                return None;
            }
            let crc = u16::from_le_bytes([data[6 + length], data[7 + length]]);
            if crc != crc16(&data[2..6 + length]) {
                self.counters.crc_errors += 1;
                self.counters.resyncs += 1;
                self.skip(1);
                continue;
            }
            if data[8 + length] != ETX {
                self.counters.etx_errors += 1;
                self.counters.resyncs += 1;
                self.skip(1);
                continue;
            }
            self.counters.frames += 1;
            let s = self.start;
            self.start += total;
            return Some(FrameRef {
                class,
                msg,
                payload: &self.buf[s + 6..s + 6 + length],
            });
        }
    }
}

/// SOLUTION_STATUS of the EKF logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SolutionStatus(pub u32);

/// The EKF's solution mode (bits 0–3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolutionMode {
    Uninitialized,
    VerticalGyro,
    Ahrs,
    NavVelocity,
    NavPosition,
    Unknown(u8),
}

impl SolutionStatus {
    pub fn mode(self) -> SolutionMode {
        match self.0 & 0xF {
            0 => SolutionMode::Uninitialized,
            1 => SolutionMode::VerticalGyro,
            2 => SolutionMode::Ahrs,
            3 => SolutionMode::NavVelocity,
            4 => SolutionMode::NavPosition,
            m => SolutionMode::Unknown(m as u8),
        }
    }
    pub fn attitude_valid(self) -> bool {
        self.0 & (1 << 4) != 0
    }
    pub fn heading_valid(self) -> bool {
        self.0 & (1 << 5) != 0
    }
    pub fn velocity_valid(self) -> bool {
        self.0 & (1 << 6) != 0
    }
    pub fn position_valid(self) -> bool {
        self.0 & (1 << 7) != 0
    }
}

/// EKF_EULER: attitude (rad; yaw is the true heading, NED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfEuler {
    pub time_us: u32,
    pub rpy_rad: [f32; 3],
    pub rpy_std_rad: [f32; 3],
    pub status: SolutionStatus,
    /// Magnetic declination and inclination (rad), from sbgECom 5.0.
    pub mag_decl_incl_rad: Option<[f32; 2]>,
}

/// EKF_QUAT: attitude as a quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfQuat {
    pub time_us: u32,
    pub q_wxyz: [f32; 4],
    pub rpy_std_rad: [f32; 3],
    pub status: SolutionStatus,
}

/// EKF_NAV: velocity (NED, m/s) and position (deg, deg, m above MSL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfNav {
    pub time_us: u32,
    pub velocity_ned_m_s: [f32; 3],
    pub velocity_std_m_s: [f32; 3],
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub altitude_m: f64,
    pub undulation_m: f32,
    pub position_std_m: [f32; 3],
    pub status: SolutionStatus,
}

/// IMU_DATA (deprecated but still sent): body-frame accel and rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuData {
    pub time_us: u32,
    pub status: u16,
    pub accel_m_s2: [f32; 3],
    pub gyro_rad_s: [f32; 3],
    pub temperature_c: f32,
}

/// STATUS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub time_us: u32,
    pub general: u16,
    pub com2: u16,
    pub com: u32,
    pub aiding: u32,
    /// Seconds since power-up, from v1.7.
    pub up_time_s: Option<u32>,
    /// CPU use (%), from v5.0; `None` also for 0xFF (not available).
    pub cpu_percent: Option<u8>,
}

/// UTC_TIME.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UtcTime {
    pub time_us: u32,
    pub status: u16,
    /// Year, month, day, hour, minute, second.
    pub date: [u16; 6],
    pub nanosecond: u32,
    pub gps_tow_ms: u32,
}

/// A decoded output log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Log {
    Status(Status),
    UtcTime(UtcTime),
    ImuData(ImuData),
    EkfEuler(EkfEuler),
    EkfQuat(EkfQuat),
    EkfNav(EkfNav),
}

/// Why a frame did not decode to a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LogError {
    #[error("class {class:#04x} message {msg}: not a log this driver reads")]
    Unsupported { class: u8, msg: u8 },
    #[error(
        "class {class:#04x} message {msg}: {len} payload bytes, fewer than the {need} it must have"
    )]
    Short {
        class: u8,
        msg: u8,
        len: usize,
        need: usize,
    },
}

/// Little-endian reader over a payload, each read at a fixed offset.
struct Le<'a>(&'a [u8]);

impl Le<'_> {
    fn u8(&self, at: usize) -> u8 {
        self.0[at]
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.0[at], self.0[at + 1]])
    }
    fn u32(&self, at: usize) -> u32 {
        u32::from_le_bytes(self.0[at..at + 4].try_into().expect("4 bytes"))
    }
    fn f32(&self, at: usize) -> f32 {
        f32::from_bits(self.u32(at))
    }
    fn f64(&self, at: usize) -> f64 {
        f64::from_le_bytes(self.0[at..at + 8].try_into().expect("8 bytes"))
    }
    fn f32x3(&self, at: usize) -> [f32; 3] {
        [self.f32(at), self.f32(at + 4), self.f32(at + 8)]
    }
    fn has(&self, end: usize) -> bool {
        self.0.len() >= end
    }
}

/// Decode a frame's payload to the log it carries (docs/hardware.md, SBG logs).
pub fn decode_log(frame: &FrameRef<'_>) -> Result<Log, LogError> {
    let (class, msg) = (frame.class, frame.msg);
    let need = match (class, msg) {
        (CLASS_LOG_ECOM_0, LOG_STATUS) => 22,
        (CLASS_LOG_ECOM_0, LOG_UTC_TIME) => 21,
        (CLASS_LOG_ECOM_0, LOG_IMU_DATA) => 34,
        (CLASS_LOG_ECOM_0, LOG_EKF_EULER) => 32,
        (CLASS_LOG_ECOM_0, LOG_EKF_QUAT) => 36,
        (CLASS_LOG_ECOM_0, LOG_EKF_NAV) => 72,
        _ => return Err(LogError::Unsupported { class, msg }),
    };
    let p = Le(frame.payload);
    if !p.has(need) {
        return Err(LogError::Short {
            class,
            msg,
            len: frame.payload.len(),
            need,
        });
    }
    Ok(match msg {
        LOG_STATUS => Log::Status(Status {
            time_us: p.u32(0),
            general: p.u16(4),
            com2: p.u16(6),
            com: p.u32(8),
            aiding: p.u32(12),
            up_time_s: p.has(26).then(|| p.u32(22)),
            cpu_percent: p.has(27).then(|| p.u8(26)).filter(|&c| c != 0xFF),
        }),
        LOG_UTC_TIME => Log::UtcTime(UtcTime {
            time_us: p.u32(0),
            status: p.u16(4),
            date: [
                p.u16(6),
                p.u8(8) as u16,
                p.u8(9) as u16,
                p.u8(10) as u16,
                p.u8(11) as u16,
                p.u8(12) as u16,
            ],
            nanosecond: p.u32(13),
            gps_tow_ms: p.u32(17),
        }),
        LOG_IMU_DATA => Log::ImuData(ImuData {
            time_us: p.u32(0),
            status: p.u16(4),
            accel_m_s2: p.f32x3(6),
            gyro_rad_s: p.f32x3(18),
            temperature_c: p.f32(30),
        }),
        LOG_EKF_EULER => Log::EkfEuler(EkfEuler {
            time_us: p.u32(0),
            rpy_rad: p.f32x3(4),
            rpy_std_rad: p.f32x3(16),
            status: SolutionStatus(p.u32(28)),
            mag_decl_incl_rad: p.has(40).then(|| [p.f32(32), p.f32(36)]),
        }),
        LOG_EKF_QUAT => Log::EkfQuat(EkfQuat {
            time_us: p.u32(0),
            q_wxyz: [p.f32(4), p.f32(8), p.f32(12), p.f32(16)],
            rpy_std_rad: p.f32x3(20),
            status: SolutionStatus(p.u32(32)),
        }),
        _ => Log::EkfNav(EkfNav {
            time_us: p.u32(0),
            velocity_ned_m_s: p.f32x3(4),
            velocity_std_m_s: p.f32x3(16),
            lat_deg: p.f64(28),
            lon_deg: p.f64(36),
            altitude_m: p.f64(44),
            undulation_m: p.f32(52),
            position_std_m: p.f32x3(56),
            status: SolutionStatus(p.u32(68)),
        }),
    })
}

/// Logs from a byte stream: the parser fed from the stream, frames
/// decoded, what does not decode counted.
#[derive(Debug)]
pub struct SbgReader<S: crate::stream::ByteStream> {
    stream: S,
    parser: StreamParser,
    scratch: [u8; 512],
    pending: (usize, usize),
    /// Frames that were valid but not a log this driver reads.
    pub unsupported: u64,
    /// Logs shorter than their known fields.
    pub short: u64,
}

impl<S: crate::stream::ByteStream> SbgReader<S> {
    pub fn new(stream: S) -> Self {
        Self {
            stream,
            parser: StreamParser::new(),
            scratch: [0; 512],
            pending: (0, 0),
            unsupported: 0,
            short: 0,
        }
    }

    pub fn counters(&self) -> StreamCounters {
        self.parser.counters()
    }

    /// The stream read from.
    pub fn stream(&self) -> &S {
        &self.stream
    }

    pub fn stream_mut(&mut self) -> &mut S {
        &mut self.stream
    }

    /// The next log, reading the stream as needed, each read waiting at
    /// most `timeout`. Stream errors (timeout, closed) are returned as they come.
    pub fn next_log(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Log, crate::stream::StreamError> {
        self.next_log_reading(|| Some(timeout))
    }

    /// The next log if it comes by `deadline`, else an error of kind
    /// `Timeout`, however the bytes come: none at all, or a stream that
    /// never stops but never holds a log (noise, the wrong baud rate).
    pub fn next_log_until(
        &mut self,
        deadline: std::time::Instant,
    ) -> Result<Log, crate::stream::StreamError> {
        self.next_log_reading(|| {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            (!left.is_zero()).then_some(left)
        })
    }

    /// The next log, each read waiting what `wait` says; `wait` saying
    /// `None` is a timeout.
    fn next_log_reading(
        &mut self,
        mut wait: impl FnMut() -> Option<std::time::Duration>,
    ) -> Result<Log, crate::stream::StreamError> {
        loop {
            if let Some(log) = self.take_buffered() {
                return Ok(log);
            }
            let Some(timeout) = wait() else {
                return Err(crate::stream::StreamError::new(
                    crate::stream::StreamErrorKind::Timeout,
                    "no log by the deadline",
                ));
            };
            if self.pending.0 >= self.pending.1 {
                let n = self.stream.read(&mut self.scratch, timeout)?;
                self.pending = (0, n);
            }
        }
    }

    /// A log from the bytes already read, if they hold one; what they
    /// hold that is not a log is counted.
    fn take_buffered(&mut self) -> Option<Log> {
        // Bytes read but not yet taken by the parser go in first.
        let (from, to) = self.pending;
        if from < to {
            let n = self.parser.push(&self.scratch[from..to]);
            self.pending = (from + n, to);
        }
        while let Some(f) = self.parser.next_frame() {
            match decode_log(&f) {
                Ok(log) => return Some(log),
                Err(LogError::Unsupported { .. }) => self.unsupported += 1,
                Err(LogError::Short { .. }) => self.short += 1,
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    /// EKF_EULER as the official C library writes it (docs/hardware.md, SBG test vector).
    const EULER: &str = "ff5a0600280015cd5b07cdcccc3dcdcc4cbe000040400ad7233c0ad7a33c8fc2f53c34000000cdcc4c3dcdcc8c3f503433";

    #[test]
    fn crc_is_kermit_and_the_reference_frames_check() {
        assert_eq!(crc16(b"123456789"), 0x2189);
        let mut out = Vec::new();
        encode_frame(0x10, 4, &[], &mut out).unwrap();
        assert_eq!(out, hex("ff5a0410000079f733"), "CMD_INFO query");
        let euler = hex(EULER);
        let mut again = Vec::new();
        encode_frame(0, LOG_EKF_EULER, &euler[6..euler.len() - 3], &mut again).unwrap();
        assert_eq!(again, euler);
        assert!(encode_frame(0, 1, &[0; MAX_PAYLOAD + 1], &mut again).is_none());
    }

    #[test]
    fn the_reference_euler_log_decodes() {
        let mut p = StreamParser::new();
        p.push(&hex(EULER));
        let f = p.next_frame().unwrap();
        match decode_log(&f).unwrap() {
            Log::EkfEuler(e) => {
                assert_eq!(e.time_us, 123_456_789);
                assert_eq!(e.rpy_rad, [0.1, -0.2, 3.0]);
                assert_eq!(e.rpy_std_rad, [0.01, 0.02, 0.03]);
                assert_eq!(e.status.0, 0x34);
                assert_eq!(e.status.mode(), SolutionMode::NavPosition);
                assert!(e.status.attitude_valid() && e.status.heading_valid());
                assert!(!e.status.velocity_valid());
                assert_eq!(e.mag_decl_incl_rad, Some([0.05, 1.1]));
            }
            other => panic!("{other:?}"),
        }
        // Older firmware: 32 bytes, no magnetic fields.
        let euler = hex(EULER);
        let mut old = Vec::new();
        encode_frame(0, LOG_EKF_EULER, &euler[6..6 + 32], &mut old).unwrap();
        let mut p = StreamParser::new();
        p.push(&old);
        match decode_log(&p.next_frame().unwrap()).unwrap() {
            Log::EkfEuler(e) => assert_eq!(e.mag_decl_incl_rad, None),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn garbage_bad_crcs_and_split_frames_are_survived_and_counted() {
        let euler = hex(EULER);
        let mut stream = vec![0x00, 0xFF, 0x13, 0xFF]; // garbage with false syncs
        stream.extend_from_slice(&euler);
        let mut corrupt = euler.clone();
        corrupt[10] ^= 0x40; // a flipped payload bit: CRC error
        stream.extend_from_slice(&corrupt);
        let mut bad_etx = euler.clone();
        *bad_etx.last_mut().unwrap() = 0x00;
        stream.extend_from_slice(&bad_etx);
        stream.extend_from_slice(&[0xFF, 0x5A, 1, 0, 0xFF, 0xFF]); // 65535 bytes: impossible
        stream.extend_from_slice(&euler);
        let mut p = StreamParser::new();
        let mut found = 0;
        // Fed in pieces of 7 bytes: frames span pushes.
        for piece in stream.chunks(7) {
            let mut rest = piece;
            while !rest.is_empty() {
                let n = p.push(rest);
                rest = &rest[n..];
                while let Some(f) = p.next_frame() {
                    assert!(matches!(decode_log(&f), Ok(Log::EkfEuler(_))));
                    found += 1;
                }
            }
        }
        assert_eq!(found, 2);
        let c = p.counters();
        assert_eq!(
            (c.frames, c.crc_errors, c.etx_errors, c.bad_lengths),
            (2, 1, 1, 1)
        );
        assert!(c.resyncs >= 4 && c.skipped_bytes > 0, "{c:?}");
    }

    #[test]
    fn nav_status_and_short_logs() {
        let mut nav = vec![0u8; 72];
        nav[0..4].copy_from_slice(&7u32.to_le_bytes());
        nav[4..8].copy_from_slice(&1.5f32.to_le_bytes());
        nav[28..36].copy_from_slice(&48.8566f64.to_le_bytes());
        nav[36..44].copy_from_slice(&2.3522f64.to_le_bytes());
        nav[44..52].copy_from_slice(&35.0f64.to_le_bytes());
        nav[68..72].copy_from_slice(&0xF4u32.to_le_bytes());
        let f = FrameRef {
            class: 0,
            msg: LOG_EKF_NAV,
            payload: &nav,
        };
        match decode_log(&f).unwrap() {
            Log::EkfNav(n) => {
                assert_eq!(
                    (n.lat_deg, n.lon_deg, n.altitude_m),
                    (48.8566, 2.3522, 35.0)
                );
                assert_eq!(n.velocity_ned_m_s[0], 1.5);
                assert!(n.status.position_valid() && n.status.velocity_valid());
            }
            other => panic!("{other:?}"),
        }
        let short = FrameRef {
            class: 0,
            msg: LOG_EKF_NAV,
            payload: &nav[..71],
        };
        assert!(matches!(
            decode_log(&short),
            Err(LogError::Short { need: 72, .. })
        ));
        let mut status = vec![0u8; 27];
        status[26] = 0xFF;
        status[22..26].copy_from_slice(&3600u32.to_le_bytes());
        let f = FrameRef {
            class: 0,
            msg: LOG_STATUS,
            payload: &status,
        };
        match decode_log(&f).unwrap() {
            Log::Status(s) => assert_eq!((s.up_time_s, s.cpu_percent), (Some(3600), None)),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            decode_log(&FrameRef {
                class: 0x10,
                msg: 0,
                payload: &[]
            }),
            Err(LogError::Unsupported { .. })
        ));
    }
}

#[cfg(test)]
mod reader_tests {
    use super::*;
    use crate::stream::{MemoryStream, StreamErrorKind};
    use serialport::SerialPort;
    use std::io::Write;
    use std::time::Duration;

    fn euler_payload(yaw: f32) -> Vec<u8> {
        let mut p = vec![0u8; 40];
        p[12..16].copy_from_slice(&yaw.to_le_bytes());
        p[28..32].copy_from_slice(&0x34u32.to_le_bytes());
        p
    }

    fn stream_of(n: usize) -> Vec<u8> {
        let mut bytes = vec![0x13, 0x37, 0xFF];
        for k in 0..n {
            encode_frame(0, LOG_EKF_EULER, &euler_payload(k as f32), &mut bytes).unwrap();
            encode_frame(0, 44, &[0; 32], &mut bytes).unwrap(); // IMU_SHORT: not read
        }
        bytes
    }

    #[test]
    fn a_recorded_stream_gives_every_log_in_order_then_closed() {
        let mut r = SbgReader::new(MemoryStream::new(stream_of(50), 13));
        for k in 0..50 {
            match r.next_log(Duration::ZERO).unwrap() {
                Log::EkfEuler(e) => assert_eq!(e.rpy_rad[2], k as f32),
                other => panic!("{other:?}"),
            }
        }
        let end = r.next_log(Duration::ZERO).unwrap_err();
        assert_eq!(end.kind, StreamErrorKind::Closed);
        assert_eq!(r.unsupported, 50);
        assert_eq!(r.counters().frames, 100);
    }

    #[test]
    fn a_serial_port_reads_what_the_device_writes() {
        let (mut device, host) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        let path = host.name().expect("the pty's path");
        drop(host);
        let stream = crate::stream::SerialStream::open(&path, 115_200).unwrap();
        let mut r = SbgReader::new(stream);
        device.write_all(&stream_of(20)).unwrap();
        for k in 0..20 {
            match r.next_log(Duration::from_millis(500)).unwrap() {
                Log::EkfEuler(e) => assert_eq!(e.rpy_rad[2], k as f32),
                other => panic!("{other:?}"),
            }
        }
        let quiet = r.next_log(Duration::from_millis(30)).unwrap_err();
        assert_eq!(quiet.kind, StreamErrorKind::Timeout);
        let missing =
            crate::stream::SerialStream::open("/dev/nonexistent-tty", 115_200).unwrap_err();
        assert_eq!(missing.kind, StreamErrorKind::NoDevice);
        assert!(missing.detail.contains("/dev/nonexistent-tty"));
    }
}
