//! The Ouster OS0-128 lidar (docs/hardware.md, Ouster): sensor metadata as served
//! by `/api/v1/sensor/metadata`, lidar packets of the LEGACY and
//! RNG19_RFL8_SIG16_NIR16 profiles, frame assembly by frame id, and XYZ
//! by the documented formula through a table built once.

use serde_json::Value;

/// The lidar packet profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    Legacy,
    /// RNG19_RFL8_SIG16_NIR16: single return, packet header and footer.
    Rng19,
}

/// Metadata of a real OS0-128 in 1024 × 10 mode, as its
/// `/api/v1/sensor/metadata` served it: what the simulations sense with.
pub mod sample {
    /// RNG19_RFL8_SIG16_NIR16 profile.
    pub const OS0_128_1024X10_RNG19: &str =
        include_str!("../tests/data/ouster/os0-128-1024x10-rng19.json");
    /// LEGACY profile.
    pub const OS0_128_1024X10_LEGACY: &str =
        include_str!("../tests/data/ouster/os0-128-1024x10-legacy.json");
}

/// The packet header layout of the non-legacy profiles (absent: STANDARD).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeaderType {
    Standard,
    Fusa,
}

/// What the driver needs of the metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    pub prod_line: String,
    pub columns_per_frame: usize,
    pub columns_per_packet: usize,
    pub pixels_per_column: usize,
    pub pixel_shift_by_row: Vec<i64>,
    /// First and last valid column.
    pub column_window: [usize; 2],
    pub profile: Profile,
    pub header_type: HeaderType,
    pub beam_altitude_deg: Vec<f64>,
    pub beam_azimuth_deg: Vec<f64>,
    /// Row-major 4 × 4, mm.
    pub beam_to_lidar: [f64; 16],
    pub lidar_to_sensor: [f64; 16],
    pub udp_port_lidar: u16,
    /// Frames per second, from `config_params.lidar_mode` ("1024x10": 10);
    /// 10 where the metadata does not say.
    pub frame_rate_hz: u32,
}

/// What is wrong with a metadata file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetadataError {
    #[error("the metadata is not JSON: {0}")]
    Json(String),
    #[error(
        "the metadata lacks `{0}` (is it the full /api/v1/sensor/metadata, firmware 2.x or later?)"
    )]
    Missing(&'static str),
    #[error("`{key}` is {found}: {expected}")]
    Bad {
        key: &'static str,
        found: String,
        expected: &'static str,
    },
}

fn at<'a>(v: &'a Value, path: &'static str) -> Result<&'a Value, MetadataError> {
    path.split('.')
        .try_fold(v, |v, k| v.get(k))
        .ok_or(MetadataError::Missing(path))
}

fn uint(
    v: &Value,
    path: &'static str,
    range: std::ops::RangeInclusive<u64>,
) -> Result<usize, MetadataError> {
    let x = at(v, path)?;
    x.as_u64()
        .filter(|n| range.contains(n))
        .map(|n| n as usize)
        .ok_or(MetadataError::Bad {
            key: path,
            found: x.to_string(),
            expected: "a whole number in the sensor's range",
        })
}

fn numbers(v: &Value, path: &'static str, len: usize) -> Result<Vec<f64>, MetadataError> {
    let x = at(v, path)?;
    let bad = || MetadataError::Bad {
        key: path,
        found: format!("{:.60}", x.to_string()),
        expected: "a list of finite numbers of the right length",
    };
    let list = x.as_array().ok_or_else(bad)?;
    if list.len() != len {
        return Err(bad());
    }
    list.iter()
        .map(|n| n.as_f64().filter(|f| f.is_finite()).ok_or_else(bad))
        .collect()
}

fn matrix(v: &Value, path: &'static str) -> Result<[f64; 16], MetadataError> {
    let m = numbers(v, path, 16)?;
    let mut out = [0.0; 16];
    out.copy_from_slice(&m);
    Ok(out)
}

impl Metadata {
    /// Parse and check the metadata JSON; the error names the key.
    pub fn parse(text: &str) -> Result<Self, MetadataError> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| MetadataError::Json(e.to_string()))?;
        let rows = uint(&v, "lidar_data_format.pixels_per_column", 1..=512)?;
        let cols = uint(&v, "lidar_data_format.columns_per_frame", 1..=8192)?;
        let per_packet = uint(&v, "lidar_data_format.columns_per_packet", 1..=64)?;
        if cols % per_packet != 0 {
            return Err(MetadataError::Bad {
                key: "lidar_data_format.columns_per_packet",
                found: per_packet.to_string(),
                expected: "a divisor of columns_per_frame",
            });
        }
        let profile = match at(&v, "lidar_data_format.udp_profile_lidar")?.as_str() {
            Some("LEGACY") => Profile::Legacy,
            Some("RNG19_RFL8_SIG16_NIR16") => Profile::Rng19,
            _ => {
                return Err(MetadataError::Bad {
                    key: "lidar_data_format.udp_profile_lidar",
                    found: at(&v, "lidar_data_format.udp_profile_lidar")?.to_string(),
                    expected: "LEGACY or RNG19_RFL8_SIG16_NIR16 (set it with the sensor's config API)",
                });
            }
        };
        let header_type = match v
            .pointer("/lidar_data_format/header_type")
            .and_then(Value::as_str)
        {
            None | Some("STANDARD") => HeaderType::Standard,
            Some("FUSA") => HeaderType::Fusa,
            Some(other) => {
                return Err(MetadataError::Bad {
                    key: "lidar_data_format.header_type",
                    found: other.to_string(),
                    expected: "STANDARD or FUSA",
                });
            }
        };
        let shift = numbers(&v, "lidar_data_format.pixel_shift_by_row", rows)?
            .into_iter()
            .map(|s| s as i64)
            .collect();
        let window = numbers(&v, "lidar_data_format.column_window", 2)?;
        let column_window = [window[0] as usize, window[1] as usize];
        if column_window[0] > column_window[1] || column_window[1] >= cols {
            return Err(MetadataError::Bad {
                key: "lidar_data_format.column_window",
                found: format!("{window:?}"),
                expected: "[first, last] within the frame's columns",
            });
        }
        let frame_rate_hz = match v.pointer("/config_params/lidar_mode") {
            None => 10,
            Some(mode) => {
                let bad = || MetadataError::Bad {
                    key: "config_params.lidar_mode",
                    found: mode.to_string(),
                    expected: "COLUMNSxRATE with the frame's columns and 5, 10 or 20 Hz, as \"1024x10\"",
                };
                let (w, hz) = mode
                    .as_str()
                    .and_then(|m| m.split_once('x'))
                    .ok_or_else(bad)?;
                let (w, hz) = (w.parse::<usize>(), hz.parse::<u32>());
                match (w, hz) {
                    (Ok(w), Ok(hz)) if w == cols && matches!(hz, 5 | 10 | 20) => hz,
                    _ => return Err(bad()),
                }
            }
        };
        Ok(Self {
            frame_rate_hz,
            prod_line: at(&v, "sensor_info.prod_line")?
                .as_str()
                .unwrap_or_default()
                .to_string(),
            columns_per_frame: cols,
            columns_per_packet: per_packet,
            pixels_per_column: rows,
            pixel_shift_by_row: shift,
            column_window,
            profile,
            header_type,
            beam_altitude_deg: numbers(&v, "beam_intrinsics.beam_altitude_angles", rows)?,
            beam_azimuth_deg: numbers(&v, "beam_intrinsics.beam_azimuth_angles", rows)?,
            beam_to_lidar: matrix(&v, "beam_intrinsics.beam_to_lidar_transform")?,
            lidar_to_sensor: matrix(&v, "lidar_intrinsics.lidar_to_sensor_transform")?,
            udp_port_lidar: v
                .pointer("/config_params/udp_port_lidar")
                .and_then(Value::as_u64)
                .and_then(|p| u16::try_from(p).ok())
                .unwrap_or(7502),
        })
    }

    /// Bytes of one column and of one lidar packet.
    pub fn column_size(&self) -> usize {
        match self.profile {
            Profile::Legacy => 16 + 12 * self.pixels_per_column + 4,
            Profile::Rng19 => 12 + 12 * self.pixels_per_column,
        }
    }

    pub fn packet_size(&self) -> usize {
        let body = self.columns_per_packet * self.column_size();
        match self.profile {
            Profile::Legacy => body,
            Profile::Rng19 => 32 + body + 32,
        }
    }

    /// Offset of the first column in a packet.
    fn columns_offset(&self) -> usize {
        match self.profile {
            Profile::Legacy => 0,
            Profile::Rng19 => 32,
        }
    }
}

/// The byte-wise table of CRC-64/XZ (ECMA-182 polynomial, reflected).
const CRC64_TABLE: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u64;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xC96C_5795_D787_0F42
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// CRC-64/XZ (ECMA-182 reflected, init and final XOR all ones), the
/// footer check of the non-legacy profiles. Carry-less multiplication
/// (PCLMULQDQ) through `crc64fast`, where the CPU has it: a frame's 1.6 MB
/// of packets cost 1 ms with an 8-byte table, a tenth of that with SIMD.
pub fn crc64(bytes: &[u8]) -> u64 {
    let mut digest = crc64fast::Digest::new();
    digest.write(bytes);
    digest.sum64()
}

/// The same CRC a byte at a time: the reference the fast one is tested against.
pub fn crc64_bytewise(bytes: &[u8]) -> u64 {
    let mut crc = !0u64;
    for &b in bytes {
        crc = CRC64_TABLE[((crc ^ b as u64) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

/// Per-pixel unit vectors and offsets of the XYZ formula (docs/hardware.md,
/// Ouster XYZ), built once: xyz = range_mm·dir + offset, in the sensor frame (m).
#[derive(Debug, Clone)]
pub struct XyzLut {
    rows: usize,
    cols: usize,
    /// By column, then row (a column's pixels are decoded together):
    /// direction (m per mm) and offset (m).
    dir: Vec<[f32; 3]>,
    offset: Vec<[f32; 3]>,
}

impl XyzLut {
    pub fn new(m: &Metadata) -> Self {
        let (rows, cols) = (m.pixels_per_column, m.columns_per_frame);
        let b = &m.beam_to_lidar;
        let (b03, b23) = (b[3], b[11]);
        let n = (b03 * b03 + b23 * b23).sqrt();
        let t = &m.lidar_to_sensor;
        let rot = |v: [f64; 3]| {
            [
                t[0] * v[0] + t[1] * v[1] + t[2] * v[2],
                t[4] * v[0] + t[5] * v[1] + t[6] * v[2],
                t[8] * v[0] + t[9] * v[1] + t[10] * v[2],
            ]
        };
        let mut dir = Vec::with_capacity(rows * cols);
        let mut offset = Vec::with_capacity(rows * cols);
        for v in 0..cols {
            for u in 0..rows {
                let az = -std::f64::consts::TAU * m.beam_azimuth_deg[u] / 360.0;
                let alt = std::f64::consts::TAU * m.beam_altitude_deg[u] / 360.0;
                let enc = std::f64::consts::TAU * (1.0 - v as f64 / cols as f64);
                let d = [
                    (enc + az).cos() * alt.cos(),
                    (enc + az).sin() * alt.cos(),
                    alt.sin(),
                ];
                // x_L = (r − n)·d + beam origin; so offset = −n·d + origin.
                let o = [
                    -n * d[0] + b03 * enc.cos(),
                    -n * d[1] + b03 * enc.sin(),
                    -n * d[2] + b23,
                ];
                let (ds, os) = (rot(d), rot(o));
                dir.push(ds.map(|x| (x * 1e-3) as f32));
                offset.push([
                    ((os[0] + t[3]) * 1e-3) as f32,
                    ((os[1] + t[7]) * 1e-3) as f32,
                    ((os[2] + t[11]) * 1e-3) as f32,
                ]);
            }
        }
        Self {
            rows,
            cols,
            dir,
            offset,
        }
    }

    /// XYZ (m, sensor frame) of pixel (row, col) at `range_mm`; NaN for no return.
    #[inline]
    pub fn xyz(&self, row: usize, col: usize, range_mm: u32) -> [f32; 3] {
        if range_mm == 0 {
            return [f32::NAN; 3];
        }
        let i = col * self.rows + row;
        let (d, o, r) = (self.dir[i], self.offset[i], range_mm as f32);
        [r * d[0] + o[0], r * d[1] + o[1], r * d[2] + o[2]]
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The ray of pixel (row, col) in the sensor frame: the point of range
    /// zero (m) and the unit direction; a range of r mm lies at
    /// origin + (r / 1000)·direction.
    pub fn ray(&self, row: usize, col: usize) -> ([f32; 3], [f32; 3]) {
        let i = col * self.rows + row;
        (self.offset[i], self.dir[i].map(|x| x * 1e3))
    }
}

/// One frame: per pixel (row-major by row, then column, staggered as
/// measured) range, signal, reflectivity, near-IR, XYZ; per column the
/// time stamp and validity.
#[derive(Debug, Clone)]
pub struct Frame {
    pub frame_id: u32,
    pub rows: usize,
    pub cols: usize,
    pub range_mm: Vec<u32>,
    pub reflectivity: Vec<u8>,
    pub signal: Vec<u16>,
    pub near_ir: Vec<u16>,
    /// Sensor frame, m; NaN where there was no return or the column was bad.
    pub xyz: Vec<[f32; 3]>,
    pub column_ts_ns: Vec<u64>,
    pub column_valid: Vec<bool>,
    /// Packets that made this frame.
    pub packets: usize,
}

impl Frame {
    /// An empty frame of `rows × cols`, its buffers allocated once.
    pub fn new(rows: usize, cols: usize) -> Self {
        Self {
            frame_id: 0,
            rows,
            cols,
            range_mm: vec![0; rows * cols],
            reflectivity: vec![0; rows * cols],
            signal: vec![0; rows * cols],
            near_ir: vec![0; rows * cols],
            xyz: vec![[f32::NAN; 3]; rows * cols],
            column_ts_ns: vec![0; cols],
            column_valid: vec![false; cols],
            packets: 0,
        }
    }

    fn clear(&mut self) {
        self.range_mm.fill(0);
        self.xyz.fill([f32::NAN; 3]);
        self.column_valid.fill(false);
        self.packets = 0;
    }

    /// `field` destaggered: out[u][v] = in[u][(v − shift[u]) mod W].
    pub fn destagger<T: Copy>(&self, field: &[T], shift: &[i64], out: &mut Vec<T>) {
        out.clear();
        let w = self.cols as i64;
        for u in 0..self.rows {
            for v in 0..self.cols as i64 {
                let src = (v - shift[u]).rem_euclid(w) as usize;
                out.push(field[u * self.cols + src]);
            }
        }
    }
}

/// Why a packet was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("a packet of {got} bytes; the metadata's profile makes {want}")]
    Size { got: usize, want: usize },
    #[error("packet type {0:#06x} is not a lidar packet")]
    Type(u16),
    #[error("CRC-64 of the packet is {computed:#018x}, its footer says {stored:#018x}")]
    Crc { stored: u64, computed: u64 },
    #[error("measurement id {0} is beyond the frame's columns")]
    MeasurementId(u16),
}

/// Counters of the packet stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LidarCounters {
    pub packets: u64,
    pub frames: u64,
    /// Packets refused (size, type, CRC, id).
    pub bad_packets: u64,
    /// Packets missing from completed frames.
    pub dropped_packets: u64,
    /// Packets of an older frame arriving after a newer one began.
    pub out_of_order: u64,
    pub crc_errors: u64,
}

/// Assembles packets into frames by frame id, with XYZ, into a buffer
/// allocated once; the frame in progress is handed over when the next
/// frame id appears.
#[derive(Debug)]
pub struct FrameAssembler {
    meta: Metadata,
    lut: XyzLut,
    current: Frame,
    done: Frame,
    started: bool,
    /// Check the CRC-64 footer (non-legacy profiles; zeros are not checked).
    pub check_crc: bool,
    counters: LidarCounters,
}

impl FrameAssembler {
    pub fn new(meta: Metadata) -> Self {
        let lut = XyzLut::new(&meta);
        let (rows, cols) = (meta.pixels_per_column, meta.columns_per_frame);
        Self {
            meta,
            lut,
            current: Frame::new(rows, cols),
            done: Frame::new(rows, cols),
            started: false,
            check_crc: true,
            counters: LidarCounters::default(),
        }
    }

    pub fn counters(&self) -> LidarCounters {
        self.counters
    }

    /// Hand over the frame in progress now (its missing packets counted as
    /// dropped): at the end of a capture, or when the caller knows the
    /// frame is whole. The next packet starts a new frame. `None` if no
    /// packet came since the last frame.
    pub fn finish(&mut self) -> Option<&Frame> {
        if !self.started || self.current.packets == 0 {
            return None;
        }
        let m = &self.meta;
        let expected = m.columns_per_frame / m.columns_per_packet;
        self.counters.dropped_packets += expected.saturating_sub(self.current.packets) as u64;
        self.counters.frames += 1;
        std::mem::swap(&mut self.current, &mut self.done);
        self.current.clear();
        self.started = false;
        Some(&self.done)
    }

    /// Forget the frame in progress and the counters, keeping the buffers
    /// (after the sensor restarted, say).
    pub fn reset(&mut self) {
        self.current.clear();
        self.done.clear();
        self.current.frame_id = 0;
        self.started = false;
        self.counters = LidarCounters::default();
    }

    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Every packet of the frame in progress has come: the caller may
    /// [`finish`](Self::finish) it now rather than wait for the next
    /// frame's first packet (a frame period of latency saved).
    pub fn frame_complete(&self) -> bool {
        let m = &self.meta;
        self.started && self.current.packets >= m.columns_per_frame / m.columns_per_packet
    }

    /// Take one packet. Returns the previous frame when this packet starts
    /// a new one (a packet of a newer frame id).
    pub fn push(&mut self, packet: &[u8]) -> Result<Option<&Frame>, PacketError> {
        let m = &self.meta;
        let want = m.packet_size();
        let refuse = |c: &mut LidarCounters, e| {
            c.bad_packets += 1;
            Err(e)
        };
        if packet.len() != want {
            return refuse(
                &mut self.counters,
                PacketError::Size {
                    got: packet.len(),
                    want,
                },
            );
        }
        let le16 = |at: usize| u16::from_le_bytes([packet[at], packet[at + 1]]);
        let le32 = |at: usize| u32::from_le_bytes(packet[at..at + 4].try_into().expect("4"));
        let le64 = |at: usize| u64::from_le_bytes(packet[at..at + 8].try_into().expect("8"));
        let frame_id = match (m.profile, m.header_type) {
            (Profile::Legacy, _) => le16(10) as u32,
            (Profile::Rng19, HeaderType::Standard) => {
                let t = le16(0);
                if t != 1 {
                    return refuse(&mut self.counters, PacketError::Type(t));
                }
                le16(2) as u32
            }
            (Profile::Rng19, HeaderType::Fusa) => {
                if packet[0] != 1 {
                    return refuse(&mut self.counters, PacketError::Type(packet[0] as u16));
                }
                le32(4)
            }
        };
        if m.profile == Profile::Rng19 && self.check_crc && m.header_type == HeaderType::Standard {
            let stored = le64(want - 8);
            if stored != 0 {
                let computed = crc64(&packet[..want - 8]);
                if computed != stored {
                    self.counters.crc_errors += 1;
                    return refuse(&mut self.counters, PacketError::Crc { stored, computed });
                }
            }
        }
        // Every column's measurement id is checked before anything is
        // counted, handed over or written: a bad packet changes nothing.
        let (cols, col_size, first) = (m.columns_per_frame, m.column_size(), m.columns_offset());
        for c in 0..m.columns_per_packet {
            let mid = le16(first + c * col_size + 8);
            if mid as usize >= cols {
                return refuse(&mut self.counters, PacketError::MeasurementId(mid));
            }
        }
        self.counters.packets += 1;
        // A new frame id hands over the frame in progress.
        let mut finished = false;
        if !self.started {
            self.started = true;
            self.current.frame_id = frame_id;
        } else if frame_id != self.current.frame_id {
            // Frame ids wrap at 16 bits (32 for FUSA): newer is ahead by less than half.
            let modulus: u64 = if m.header_type == HeaderType::Fusa && m.profile == Profile::Rng19 {
                1 << 32
            } else {
                1 << 16
            };
            let ahead = (frame_id as u64 + modulus - self.current.frame_id as u64) % modulus;
            if ahead > modulus / 2 {
                self.counters.out_of_order += 1;
                return Ok(None);
            }
            let expected = m.columns_per_frame / m.columns_per_packet;
            self.counters.dropped_packets += expected.saturating_sub(self.current.packets) as u64;
            self.counters.frames += 1;
            std::mem::swap(&mut self.current, &mut self.done);
            self.current.clear();
            self.current.frame_id = frame_id;
            finished = true;
        }
        let (rows, cols, col_size, first) = (
            m.pixels_per_column,
            m.columns_per_frame,
            m.column_size(),
            m.columns_offset(),
        );
        for c in 0..m.columns_per_packet {
            let base = first + c * col_size;
            let ts = le64(base);
            let v = le16(base + 8) as usize;
            let valid = match m.profile {
                Profile::Legacy => le32(base + 16 + 12 * rows) & 1 != 0,
                Profile::Rng19 => le16(base + 10) & 1 != 0,
            };
            let blocks = base + if m.profile == Profile::Legacy { 16 } else { 12 };
            let f = &mut self.current;
            f.column_ts_ns[v] = ts;
            f.column_valid[v] = valid;
            for u in 0..rows {
                let b = blocks + 12 * u;
                let word = le32(b);
                let range = if !valid {
                    0
                } else if m.profile == Profile::Legacy {
                    word & 0x000F_FFFF
                } else {
                    word & 0x0007_FFFF
                };
                let i = u * cols + v;
                f.range_mm[i] = range;
                f.reflectivity[i] = packet[b + 4];
                f.signal[i] = le16(b + 6);
                f.near_ir[i] = le16(b + 8);
                f.xyz[i] = self.lut.xyz(u, v, range);
            }
        }
        self.current.packets += 1;
        Ok(finished.then_some(&self.done))
    }
}

/// One lidar packet of `m`'s profile, as the sensor would send it: what
/// the Ouster twin emits, and what the tests feed. Columns `first_column..`
/// of the frame; column `v` stamped `ts_ns(v)`, pixel (row `u`, column `v`)
/// at `range_mm(u, v)`. The STANDARD header and the CRC-64 footer for the
/// non-legacy profile. `out` is resized to the packet, allocating only the
/// first time.
pub fn encode_packet(
    m: &Metadata,
    frame_id: u16,
    first_column: usize,
    ts_ns: impl Fn(usize) -> u64,
    range_mm: impl Fn(usize, usize) -> u32,
    out: &mut Vec<u8>,
) {
    let size = m.packet_size();
    out.clear();
    out.resize(size, 0);
    let rows = m.pixels_per_column;
    if m.profile == Profile::Rng19 {
        out[0..2].copy_from_slice(&1u16.to_le_bytes());
        out[2..4].copy_from_slice(&frame_id.to_le_bytes());
    }
    let mask = if m.profile == Profile::Legacy {
        0x000F_FFFF
    } else {
        0x0007_FFFF
    };
    for c in 0..m.columns_per_packet {
        let v = first_column + c;
        let base = m.columns_offset() + c * m.column_size();
        out[base..base + 8].copy_from_slice(&ts_ns(v).to_le_bytes());
        out[base + 8..base + 10].copy_from_slice(&(v as u16).to_le_bytes());
        let blocks = match m.profile {
            Profile::Legacy => {
                out[base + 10..base + 12].copy_from_slice(&frame_id.to_le_bytes());
                let status = base + 16 + 12 * rows;
                out[status..status + 4].copy_from_slice(&u32::MAX.to_le_bytes());
                base + 16
            }
            Profile::Rng19 => {
                out[base + 10..base + 12].copy_from_slice(&1u16.to_le_bytes());
                base + 12
            }
        };
        for u in 0..rows {
            let b = blocks + 12 * u;
            out[b..b + 4].copy_from_slice(&(range_mm(u, v) & mask).to_le_bytes());
            out[b + 4] = 100;
            out[b + 6..b + 8].copy_from_slice(&500u16.to_le_bytes());
            out[b + 8..b + 10].copy_from_slice(&50u16.to_le_bytes());
        }
    }
    if m.profile == Profile::Rng19 {
        let crc = crc64(&out[..size - 8]);
        out[size - 8..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// Every packet of one whole frame (see [`encode_packet`]).
pub fn frame_packets(
    m: &Metadata,
    frame_id: u16,
    ts_ns: impl Fn(usize) -> u64,
    range_mm: impl Fn(usize, usize) -> u32,
) -> Vec<Vec<u8>> {
    let per = m.columns_per_packet;
    (0..m.columns_per_frame / per)
        .map(|p| {
            let mut out = Vec::new();
            encode_packet(m, frame_id, p * per, &ts_ns, &range_mm, &mut out);
            out
        })
        .collect()
}
