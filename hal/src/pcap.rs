//! UDP payloads from a packet capture, the usual way Ouster data is
//! recorded. Both capture formats are read, with the `pcap-file` crate:
//! classic pcap (µs or ns time stamps, either byte order) and pcapng, what
//! tcpdump and Wireshark write by default (either byte order, sections,
//! several interfaces, each with its link type and time resolution). Link
//! layers: Ethernet (with an optional VLAN tag) or Linux cooked (SLL,
//! SLL2); IPv4 with fragments reassembled (a 24 KB lidar packet travels as
//! some 17 fragments); UDP to one destination port.
//!
//! A cut or corrupt capture is an error that names the record (pcap) or
//! block (pcapng) and its byte offset in the file.

use std::collections::HashMap;
use std::io::{Chain, Cursor, Read};
use std::time::Duration;

use pcap_file::pcapng::Block;
use pcap_file::pcapng::blocks::enhanced_packet::EnhancedPacketBlock;
use pcap_file::pcapng::blocks::interface_description::{
    InterfaceDescriptionBlock, InterfaceDescriptionOption,
};
use pcap_file::{DataLink, Endianness, TsResolution};

/// Where in a capture something went wrong: the `unit` (a pcap "record",
/// a pcapng "block") numbered from 1, and the byte where it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Position {
    pub unit: &'static str,
    pub number: u64,
    pub offset: u64,
}

impl std::fmt::Display for Position {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} (at byte {})", self.unit, self.number, self.offset)
    }
}

/// Why a capture cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum PcapError {
    #[error("{0}: cannot read: {1}")]
    Io(String, std::io::Error),
    #[error(
        "{0}: neither a pcap nor a pcapng capture (it begins with {1:#010x}); record with `tcpdump -w FILE` or Wireshark"
    )]
    Magic(String, u32),
    #[error("{0}: link type {1} is neither Ethernet (1) nor Linux cooked (113, 276)")]
    LinkType(String, u32),
    #[error(
        "{0}: the capture ends inside {1}: it was cut short (a recording stopped by force, a partial copy), or that {unit}'s length is corrupt",
        unit = .1.unit
    )]
    Truncated(String, Position),
    #[error("{0}: {1} is corrupt: {2}")]
    Corrupt(String, Position, String),
}

/// Counters of what was read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PcapCounters {
    /// Captured packets (pcap records, pcapng packet blocks).
    pub records: u64,
    pub datagrams: u64,
    /// Records that are not IPv4 UDP to the port, or are malformed, or
    /// came on an interface whose link layer is not read.
    pub skipped: u64,
    pub fragments: u64,
    /// Fragmented datagrams never completed.
    pub incomplete: u64,
}

/// Fragmented datagrams held at once while their other fragments are
/// awaited: a sensor's arrive one after another, so a few are enough, and
/// a capture of fragments that never complete cannot fill the memory
/// (past this, the oldest is given up and counted incomplete).
const MAX_PARTIAL: usize = 64;

/// Fragments held for one datagram: a sensor's 24 KB packet is some 17 at
/// an MTU of 1500, 45 at 576; the largest datagram (64 KiB) at 512-byte
/// fragments is 128. Past this (duplicates, or a crafted capture of tiny
/// fragments) the datagram is given up and counted incomplete, so each
/// record costs a bounded amount of work and memory.
const MAX_FRAGMENTS: usize = 128;

#[derive(Debug, Default)]
struct Partial {
    data: Vec<u8>,
    /// Byte ranges received.
    have: Vec<(usize, usize)>,
    total: Option<usize>,
}

/// The capture's first bytes, read to tell the format, handed back in
/// front of the rest.
type Input<R> = Chain<Cursor<Vec<u8>>, R>;

/// A pcapng interface: its link type and how its time stamps count.
#[derive(Debug, Clone, Copy)]
struct Interface {
    link: u32,
    /// Seconds per time stamp unit (10^-6 unless the interface says).
    unit_s: f64,
    offset_s: f64,
    /// At most this many bytes of each packet were kept (0: no limit).
    snaplen: u32,
}

impl Interface {
    fn of(idb: &InterfaceDescriptionBlock) -> Self {
        let mut i = Self {
            link: u32::from(idb.linktype),
            unit_s: 1e-6,
            offset_s: 0.0,
            snaplen: idb.snaplen,
        };
        for option in &idb.options {
            match *option {
                // Bit 7 set: a negative power of 2, else of 10.
                InterfaceDescriptionOption::IfTsResol(r) if r & 0x80 != 0 => {
                    i.unit_s = 2f64.powi(-i32::from(r & 0x7F));
                }
                InterfaceDescriptionOption::IfTsResol(r) => i.unit_s = 10f64.powi(-i32::from(r)),
                InterfaceDescriptionOption::IfTsOffset(s) => i.offset_s = s as f64,
                _ => {}
            }
        }
        i
    }
}

enum Format<R: Read> {
    Pcap {
        reader: pcap_file::pcap::PcapReader<Input<R>>,
        link: u32,
        frac_s: f64,
    },
    PcapNg {
        reader: pcap_file::pcapng::PcapNgReader<Input<R>>,
        big_endian: bool,
        interfaces: Vec<Interface>,
        /// Interfaces whose link type was already warned about.
        warned: Vec<u32>,
    },
}

/// A pcap or pcapng capture read packet by packet.
pub struct PcapReader<R: Read> {
    name: String,
    format: Format<R>,
    port: u16,
    record: Vec<u8>,
    /// Where the next record or block begins.
    next: Position,
    partial: HashMap<(u32, u32, u16), Partial>,
    /// The keys of `partial`, oldest first.
    partial_order: std::collections::VecDeque<(u32, u32, u16)>,
    counters: PcapCounters,
}

fn is_supported(link: u32) -> bool {
    matches!(link, 1 | 113 | 276)
}

/// Read up to `buf.len()` bytes (fewer only at the end of the input).
fn read_up_to(input: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

/// The crate's error at `at` as ours: the input ending inside an element
/// is a truncation, anything else corruption.
fn classify(name: &str, at: Position, e: pcap_file::PcapError) -> PcapError {
    match e {
        pcap_file::PcapError::IoError(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            PcapError::Truncated(name.to_string(), at)
        }
        pcap_file::PcapError::IncompleteBuffer => PcapError::Truncated(name.to_string(), at),
        pcap_file::PcapError::IoError(e) => PcapError::Io(name.to_string(), e),
        pcap_file::PcapError::InvalidField(what) => {
            PcapError::Corrupt(name.to_string(), at, what.to_string())
        }
        other => PcapError::Corrupt(name.to_string(), at, other.to_string()),
    }
}

/// What the crate's readers hand over (`None` at the end) with our error.
fn item<T>(
    next: Option<Result<T, pcap_file::PcapError>>,
    name: &str,
    at: Position,
) -> Result<Option<T>, PcapError> {
    next.transpose().map_err(|e| classify(name, at, e))
}

impl<R: Read> PcapReader<R> {
    /// Read the capture's header (pcap or pcapng, told by its first
    /// bytes); datagrams to `port` will be returned.
    pub fn new(name: &str, mut input: R, port: u16) -> Result<Self, PcapError> {
        let mut head = [0u8; 12];
        let got = read_up_to(&mut input, &mut head).map_err(|e| PcapError::Io(name.into(), e))?;
        if got < 4 {
            return Err(PcapError::Io(
                name.into(),
                std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("{got} bytes: not a capture"),
                ),
            ));
        }
        let magic = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let chained = Cursor::new(head[..got].to_vec()).chain(input);
        let header = |unit| Position {
            unit,
            number: 1,
            offset: 0,
        };
        let format = match magic {
            // A section header block: its type reads the same in both orders.
            0x0A0D_0D0A => {
                let reader = pcap_file::pcapng::PcapNgReader::new(chained)
                    .map_err(|e| classify(name, header("block"), e))?;
                let big_endian = reader.section().endianness == Endianness::Big;
                let len = [head[4], head[5], head[6], head[7]];
                let len = if big_endian {
                    u32::from_be_bytes(len)
                } else {
                    u32::from_le_bytes(len)
                };
                let format = Format::PcapNg {
                    reader,
                    big_endian,
                    interfaces: Vec::new(),
                    warned: Vec::new(),
                };
                return Ok(Self::with(
                    name,
                    format,
                    port,
                    Position {
                        unit: "block",
                        number: 2,
                        offset: u64::from(len),
                    },
                ));
            }
            0xA1B2_C3D4 | 0xA1B2_3C4D | 0xD4C3_B2A1 | 0x4D3C_B2A1 => {
                let reader = pcap_file::pcap::PcapReader::new(chained)
                    .map_err(|e| classify(name, header("file header"), e))?;
                let h = reader.header();
                // The upper bits of the link field carry FCS information.
                let link = u32::from(h.datalink) & 0x0FFF_FFFF;
                if !is_supported(link) {
                    return Err(PcapError::LinkType(name.to_string(), link));
                }
                let frac_s = match h.ts_resolution {
                    TsResolution::MicroSecond => 1e-6,
                    TsResolution::NanoSecond => 1e-9,
                };
                Format::Pcap {
                    reader,
                    link,
                    frac_s,
                }
            }
            m => return Err(PcapError::Magic(name.to_string(), m)),
        };
        Ok(Self::with(
            name,
            format,
            port,
            Position {
                unit: "record",
                number: 1,
                offset: 24,
            },
        ))
    }

    fn with(name: &str, format: Format<R>, port: u16, next: Position) -> Self {
        Self {
            name: name.to_string(),
            format,
            port,
            record: Vec::with_capacity(65_536),
            next,
            partial: HashMap::new(),
            partial_order: std::collections::VecDeque::new(),
            counters: PcapCounters::default(),
        }
    }

    pub fn counters(&self) -> PcapCounters {
        let mut c = self.counters;
        c.incomplete += self.partial.len() as u64;
        c
    }

    /// The next UDP payload to the port, with its capture time (s; NaN
    /// for a pcapng simple packet block, which has none), into `out`;
    /// `None` at the end of the capture.
    pub fn next_datagram(&mut self, out: &mut Vec<u8>) -> Result<Option<f64>, PcapError> {
        while let Some((t, link)) = self.next_packet()? {
            self.counters.records += 1;
            if self.take_record(link, out) {
                self.counters.datagrams += 1;
                return Ok(Some(t));
            }
        }
        Ok(None)
    }

    /// The next captured packet into `self.record`, with its time and
    /// link type; `None` at the end.
    fn next_packet(&mut self) -> Result<Option<(f64, u32)>, PcapError> {
        loop {
            let at = self.next;
            let name = &self.name;
            match &mut self.format {
                Format::Pcap {
                    reader,
                    link,
                    frac_s,
                } => {
                    let Some(p) = item(reader.next_raw_packet(), name, at)? else {
                        return Ok(None);
                    };
                    self.record.clear();
                    self.record.extend_from_slice(&p.data);
                    self.next.number += 1;
                    self.next.offset += 16 + u64::from(p.incl_len);
                    let t = f64::from(p.ts_sec) + f64::from(p.ts_frac) * *frac_s;
                    return Ok(Some((t, *link)));
                }
                Format::PcapNg {
                    reader,
                    big_endian,
                    interfaces,
                    warned,
                } => {
                    let Some(raw) = item(reader.next_raw_block(), name, at)? else {
                        return Ok(None);
                    };
                    self.next.number += 1;
                    self.next.offset += u64::from(raw.initial_len);
                    let block = if *big_endian {
                        raw.try_into_block::<byteorder_slice::BigEndian>()
                    } else {
                        raw.try_into_block::<byteorder_slice::LittleEndian>()
                    }
                    .map_err(|e| classify(name, at, e))?;
                    let corrupt = |what: String| PcapError::Corrupt(name.clone(), at, what);
                    let interface = |id: u32| {
                        interfaces.get(id as usize).copied().ok_or_else(|| {
                            corrupt(format!(
                                "a packet of interface {id}, but the section describes {} interfaces",
                                interfaces.len()
                            ))
                        })
                    };
                    let (i, t) = match block {
                        Block::SectionHeader(s) => {
                            *big_endian = s.endianness == Endianness::Big;
                            interfaces.clear();
                            continue;
                        }
                        Block::InterfaceDescription(idb) => {
                            interfaces.push(Interface::of(&idb));
                            continue;
                        }
                        Block::EnhancedPacket(EnhancedPacketBlock {
                            interface_id,
                            timestamp,
                            data,
                            ..
                        }) => {
                            let i = interface(interface_id)?;
                            self.record.clear();
                            self.record.extend_from_slice(&data);
                            (i, ticks(timestamp) as f64 * i.unit_s + i.offset_s)
                        }
                        Block::Packet(p) => {
                            let i = interface(u32::from(p.interface_id))?;
                            self.record.clear();
                            self.record.extend_from_slice(&p.data);
                            (i, p.timestamp as f64 * i.unit_s + i.offset_s)
                        }
                        Block::SimplePacket(p) => {
                            let i = interface(0)?;
                            // The block pads the data: the packet is its
                            // original length, cut at the snap length.
                            let mut keep = p.original_len as usize;
                            if i.snaplen > 0 {
                                keep = keep.min(i.snaplen as usize);
                            }
                            self.record.clear();
                            self.record
                                .extend_from_slice(&p.data[..keep.min(p.data.len())]);
                            (i, f64::NAN)
                        }
                        _ => continue,
                    };
                    if !is_supported(i.link) && !warned.contains(&i.link) {
                        log::warn!(
                            "{name}: packets of link type {} are skipped: only Ethernet (1) and Linux cooked (113, 276) are read",
                            i.link
                        );
                        warned.push(i.link);
                    }
                    return Ok(Some((t, i.link)));
                }
            }
        }
    }

    /// Whether the record completed a datagram to the port (then in `out`).
    fn take_record(&mut self, link: u32, out: &mut Vec<u8>) -> bool {
        let skipped = |c: &mut PcapCounters| {
            c.skipped += 1;
            false
        };
        let r = &self.record;
        let ip_start = match link {
            1 => {
                if r.len() < 14 {
                    return skipped(&mut self.counters);
                }
                let mut et = u16::from_be_bytes([r[12], r[13]]);
                let mut at = 14;
                if et == 0x8100 && r.len() >= 18 {
                    et = u16::from_be_bytes([r[16], r[17]]);
                    at = 18;
                }
                if et != 0x0800 {
                    return skipped(&mut self.counters);
                }
                at
            }
            113 => {
                if r.len() < 16 || u16::from_be_bytes([r[14], r[15]]) != 0x0800 {
                    return skipped(&mut self.counters);
                }
                16
            }
            276 => {
                if r.len() < 20 || u16::from_be_bytes([r[0], r[1]]) != 0x0800 {
                    return skipped(&mut self.counters);
                }
                20
            }
            _ => return skipped(&mut self.counters),
        };
        let ip = &r[ip_start..];
        if ip.len() < 20 || ip[0] >> 4 != 4 || ip[9] != 17 {
            return skipped(&mut self.counters);
        }
        let ihl = (ip[0] & 0xF) as usize * 4;
        let total = (u16::from_be_bytes([ip[2], ip[3]]) as usize).min(ip.len());
        if ihl < 20 || total < ihl {
            return skipped(&mut self.counters);
        }
        let id = u16::from_be_bytes([ip[4], ip[5]]);
        let flags_frag = u16::from_be_bytes([ip[6], ip[7]]);
        let more = flags_frag & 0x2000 != 0;
        let offset = (flags_frag & 0x1FFF) as usize * 8;
        let src = u32::from_be_bytes([ip[12], ip[13], ip[14], ip[15]]);
        let dst = u32::from_be_bytes([ip[16], ip[17], ip[18], ip[19]]);
        let body = &ip[ihl..total];
        let whole: Vec<u8>;
        let datagram: &[u8] = if !more && offset == 0 {
            body
        } else {
            self.counters.fragments += 1;
            let key = (src, dst, id);
            if !self.partial.contains_key(&key) {
                if self.partial.len() >= MAX_PARTIAL
                    && let Some(old) = self.partial_order.pop_front()
                {
                    self.partial.remove(&old);
                    self.counters.incomplete += 1;
                }
                self.partial_order.push_back(key);
            }
            let p = self.partial.entry(key).or_default();
            let end = offset + body.len();
            if end > 65_535 {
                self.partial.remove(&key);
                self.partial_order.retain(|k| *k != key);
                return skipped(&mut self.counters);
            }
            if p.data.len() < end {
                p.data.resize(end, 0);
            }
            if p.have.len() >= MAX_FRAGMENTS {
                self.partial.remove(&key);
                self.partial_order.retain(|k| *k != key);
                self.counters.incomplete += 1;
                return false;
            }
            p.data[offset..end].copy_from_slice(body);
            p.have.push((offset, end));
            if !more {
                p.total = Some(end);
            }
            let Some(total) = p.total else {
                return false;
            };
            p.have.sort_unstable();
            let mut reach = 0;
            for &(a, b) in &p.have {
                if a > reach {
                    return false;
                }
                reach = reach.max(b);
            }
            if reach < total {
                return false;
            }
            whole = self.partial.remove(&key).expect("present").data;
            self.partial_order.retain(|k| *k != key);
            &whole[..total]
        };
        if datagram.len() < 8 {
            return skipped(&mut self.counters);
        }
        let dport = u16::from_be_bytes([datagram[2], datagram[3]]);
        let ulen = (u16::from_be_bytes([datagram[4], datagram[5]]) as usize).min(datagram.len());
        if dport != self.port || ulen < 8 {
            return skipped(&mut self.counters);
        }
        out.clear();
        out.extend_from_slice(&datagram[8..ulen]);
        true
    }
}

/// A pcapng time stamp in the interface's units. The crate hands it over
/// as a Duration of that many nanoseconds, whatever the interface's
/// resolution; this takes the count back.
fn ticks(timestamp: Duration) -> u64 {
    u64::try_from(timestamp.as_nanos()).unwrap_or(u64::MAX)
}
/// The Ethernet frames that carry `datagrams` as IPv4 UDP to `port`,
/// fragmented at `mtu` like a sensor's, each with its time (s).
fn ethernet_frames(
    datagrams: &[(f64, Vec<u8>)],
    port: u16,
    mtu: usize,
    mut frame: impl FnMut(f64, &[u8]),
) {
    let chunk = ((mtu.clamp(68, 65_000) - 20) / 8) * 8;
    let mut bytes = Vec::with_capacity(14 + 20 + chunk);
    for (k, (t, payload)) in datagrams.iter().enumerate() {
        let mut udp = Vec::with_capacity(payload.len() + 8);
        udp.extend_from_slice(&7502u16.to_be_bytes());
        udp.extend_from_slice(&port.to_be_bytes());
        udp.extend_from_slice(&((payload.len() + 8) as u16).to_be_bytes());
        udp.extend_from_slice(&[0, 0]);
        udp.extend_from_slice(payload);
        let mut offset = 0;
        while offset < udp.len() {
            let end = (offset + chunk).min(udp.len());
            let more = end < udp.len();
            bytes.clear();
            bytes.extend_from_slice(&[0; 12]);
            bytes.extend_from_slice(&0x0800u16.to_be_bytes());
            let total = 20 + end - offset;
            bytes.extend_from_slice(&[0x45, 0]);
            bytes.extend_from_slice(&(total as u16).to_be_bytes());
            bytes.extend_from_slice(&(k as u16).to_be_bytes());
            let ff = ((offset / 8) as u16) | if more { 0x2000 } else { 0 };
            bytes.extend_from_slice(&ff.to_be_bytes());
            bytes.extend_from_slice(&[64, 17, 0, 0, 10, 5, 5, 87, 10, 5, 5, 1]);
            bytes.extend_from_slice(&udp[offset..end]);
            frame(*t, &bytes);
            offset = end;
        }
    }
}

/// A time (s) as a capture's time stamp: from 1970 to 2106 (a classic
/// pcap's 32-bit seconds), anything else clamped.
fn stamp(t: f64) -> Duration {
    Duration::try_from_secs_f64(t.clamp(0.0, f64::from(u32::MAX))).unwrap_or_default()
}

/// Write a classic pcap (µs, little-endian, Ethernet) holding `datagrams`
/// as IPv4 UDP to `port`, fragmented at `mtu` like a sensor's: what the
/// tests read back, and a way to record the Ouster twin.
pub fn write_pcap(datagrams: &[(f64, Vec<u8>)], port: u16, mtu: usize, out: &mut Vec<u8>) {
    let header = pcap_file::pcap::PcapHeader {
        endianness: Endianness::Little,
        ..Default::default()
    };
    let mut w = pcap_file::pcap::PcapWriter::with_header(out, header)
        .expect("writing to memory cannot fail");
    ethernet_frames(datagrams, port, mtu, |t, frame| {
        let packet = pcap_file::pcap::PcapPacket::new(stamp(t), frame.len() as u32, frame);
        w.write_packet(&packet)
            .expect("frames within the snap length, times within 32 bits");
    });
}

/// The same as [`write_pcap`] in pcapng, as tcpdump and Wireshark write
/// by default: a section, one Ethernet interface with nanosecond time
/// stamps, an enhanced packet block per frame.
pub fn write_pcapng(datagrams: &[(f64, Vec<u8>)], port: u16, mtu: usize, out: &mut Vec<u8>) {
    let mut w = pcap_file::pcapng::PcapNgWriter::with_endianness(out, Endianness::Little)
        .expect("writing to memory cannot fail");
    let interface = InterfaceDescriptionBlock {
        linktype: DataLink::ETHERNET,
        snaplen: 65_535,
        options: vec![InterfaceDescriptionOption::IfTsResol(9)],
    };
    w.write_pcapng_block(interface)
        .expect("writing to memory cannot fail");
    ethernet_frames(datagrams, port, mtu, |t, frame| {
        let packet = EnhancedPacketBlock {
            interface_id: 0,
            timestamp: stamp(t),
            original_len: frame.len() as u32,
            data: std::borrow::Cow::Borrowed(frame),
            options: vec![],
        };
        w.write_pcapng_block(packet)
            .expect("writing to memory cannot fail");
    });
}
#[cfg(test)]
mod tests {
    use super::*;

    /// Every datagram of a capture, with its time, then the end (or the error).
    type Datagrams = Vec<(f64, Vec<u8>)>;

    fn read_all(bytes: &[u8], port: u16) -> (Datagrams, Result<PcapCounters, PcapError>) {
        let mut r = match PcapReader::new("t", bytes, port) {
            Ok(r) => r,
            Err(e) => return (Vec::new(), Err(e)),
        };
        let mut out = Vec::new();
        let mut got = Vec::new();
        loop {
            match r.next_datagram(&mut out) {
                Ok(Some(t)) => got.push((t, out.clone())),
                Ok(None) => return (got, Ok(r.counters())),
                Err(e) => return (got, Err(e)),
            }
        }
    }

    fn sample() -> Datagrams {
        let big: Vec<u8> = (0..24_896u32).map(|i| (i % 251) as u8).collect();
        vec![(1.5, big.clone()), (1.6, vec![1, 2, 3]), (1.7, big)]
    }

    #[test]
    fn fragmented_datagrams_come_back_whole_and_others_are_skipped() {
        let datagrams = sample();
        let mut bytes = Vec::new();
        write_pcap(&datagrams, 7502, 1500, &mut bytes);
        let (got, end) = read_all(&bytes, 7502);
        let c = end.unwrap();
        assert_eq!(got.len(), 3);
        assert_eq!(got[0].1, datagrams[0].1);
        assert_eq!(got[1].1, vec![1, 2, 3]);
        assert!((got[2].0 - 1.7).abs() < 1e-6);
        assert!(c.fragments >= 2 * 17, "{c:?}");
        assert_eq!((c.datagrams, c.incomplete, c.skipped), (3, 0, 0));
        // Another port: all skipped.
        let (got, end) = read_all(&bytes, 7503);
        assert!(got.is_empty());
        assert!(end.unwrap().skipped >= 3);
        // Neither format.
        let e = PcapReader::new("x", &b"GIF89a0123456789012345678901"[..], 7502).err();
        assert!(matches!(e, Some(PcapError::Magic(..))), "{e:?}");
    }

    #[test]
    fn a_pcapng_capture_gives_the_same_datagrams_and_times_as_a_pcap() {
        let datagrams = sample();
        let (mut pcap, mut pcapng) = (Vec::new(), Vec::new());
        write_pcap(&datagrams, 7502, 1500, &mut pcap);
        write_pcapng(&datagrams, 7502, 1500, &mut pcapng);
        assert_eq!(&pcapng[..4], &[0x0A, 0x0D, 0x0D, 0x0A]);
        let (a, end_a) = read_all(&pcap, 7502);
        let (b, end_b) = read_all(&pcapng, 7502);
        assert_eq!(end_a.unwrap(), end_b.unwrap());
        assert_eq!(a.len(), 3);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.1, y.1);
            assert!((x.0 - y.0).abs() < 1e-6, "{} {}", x.0, y.0);
        }
    }

    /// A big-endian pcapng whose interface does not state its resolution
    /// (then microseconds), after a name-resolution block, with a second,
    /// non-Ethernet interface whose packets are skipped.
    #[test]
    fn pcapng_in_either_byte_order_with_its_interfaces_time_units() {
        use pcap_file::pcapng::PcapNgWriter;
        use pcap_file::pcapng::blocks::name_resolution::NameResolutionBlock;
        let mut bytes = Vec::new();
        let mut w = PcapNgWriter::with_endianness(&mut bytes, Endianness::Big).unwrap();
        w.write_pcapng_block(NameResolutionBlock {
            records: vec![],
            options: vec![],
        })
        .unwrap();
        for link in [DataLink::ETHERNET, DataLink::USB_LINUX] {
            w.write_pcapng_block(InterfaceDescriptionBlock::new(link, 0))
                .unwrap();
        }
        ethernet_frames(&[(2.25, vec![9; 100])], 7502, 1500, |_, frame| {
            for interface_id in [1, 0] {
                w.write_pcapng_block(EnhancedPacketBlock {
                    interface_id,
                    // 2.25 s in microseconds (the crate carries the count as nanoseconds).
                    timestamp: Duration::from_nanos(2_250_000),
                    original_len: frame.len() as u32,
                    data: std::borrow::Cow::Borrowed(frame),
                    options: vec![],
                })
                .unwrap();
            }
        });
        let (got, end) = read_all(&bytes, 7502);
        let c = end.unwrap();
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].1, vec![9; 100]);
        assert!((got[0].0 - 2.25).abs() < 1e-9, "{}", got[0].0);
        assert_eq!((c.records, c.skipped), (2, 1));
    }

    #[test]
    fn a_cut_or_corrupt_capture_names_the_record_or_block_and_its_offset() {
        let datagrams = sample();
        let (mut pcap, mut pcapng) = (Vec::new(), Vec::new());
        write_pcap(&datagrams, 7502, 1500, &mut pcap);
        write_pcapng(&datagrams, 7502, 1500, &mut pcapng);
        // Cut inside the last record: the datagrams before it, then the error.
        let (got, end) = read_all(&pcap[..pcap.len() - 10], 7502);
        assert_eq!(got.len(), 2);
        let Err(e @ PcapError::Truncated(_, at)) = end else {
            panic!("{end:?}")
        };
        assert_eq!(at.unit, "record");
        // The last record is the last fragment: 16 bytes of header and its frame.
        let last = at.offset as usize;
        assert!(last > pcap.len() - 1514 && last < pcap.len() - 10, "{at:?}");
        assert!(
            e.to_string().contains(&format!("record {}", at.number)),
            "{e}"
        );
        let (got, end) = read_all(&pcapng[..pcapng.len() - 10], 7502);
        assert_eq!(got.len(), 2);
        let Err(e @ PcapError::Truncated(_, at)) = end else {
            panic!("{end:?}")
        };
        assert_eq!(at.unit, "block");
        assert!(
            e.to_string().contains(&format!("at byte {}", at.offset)),
            "{e}"
        );
        // Every cut gives the datagrams before it and an error or the end, never a panic.
        for cut in (0..pcapng.len()).step_by(97) {
            let _ = read_all(&pcapng[..cut], 7502);
            let _ = read_all(&pcap[..cut.min(pcap.len())], 7502);
        }
        // A block whose trailing length disagrees with its leading one.
        let mut bad = pcapng.clone();
        let shb = u32::from_le_bytes(bad[4..8].try_into().unwrap()) as usize;
        let idb = u32::from_le_bytes(bad[shb + 4..shb + 8].try_into().unwrap()) as usize;
        let epb = shb + idb;
        let epb_len = u32::from_le_bytes(bad[epb + 4..epb + 8].try_into().unwrap()) as usize;
        bad[epb + epb_len - 4] ^= 0x40;
        let (got, end) = read_all(&bad, 7502);
        assert!(got.is_empty());
        let Err(e @ PcapError::Corrupt(_, at, _)) = end else {
            panic!("{end:?}")
        };
        assert_eq!((at.number, at.offset), (3, epb as u64), "{e}");
    }

    #[test]
    fn a_datagram_of_endless_fragments_is_given_up_past_a_bound() {
        // One datagram's first fragment repeated 10 000 times, then the
        // rest: never more than MAX_FRAGMENTS ranges held, the datagram
        // given up (counted) at every MAX_FRAGMENTS + 1 copies; the copies
        // after the last give-up and the rest make it whole again, and the
        // next datagram is read whole.
        let mut frames = Vec::new();
        ethernet_frames(&[(0.0, vec![7; 3000])], 7502, 1500, |_, f| {
            frames.push(f.to_vec())
        });
        let mut whole = Vec::new();
        ethernet_frames(&[(1.0, vec![9; 100])], 7502, 1500, |_, f| {
            whole.push(f.to_vec())
        });
        let mut bytes = Vec::new();
        let mut w = pcap_file::pcap::PcapWriter::with_header(
            &mut bytes,
            pcap_file::pcap::PcapHeader {
                endianness: Endianness::Little,
                ..Default::default()
            },
        )
        .unwrap();
        let records = std::iter::repeat_n(&frames[0], 10_000)
            .chain(&frames[1..])
            .chain(&whole);
        for f in records {
            w.write_packet(&pcap_file::pcap::PcapPacket::new(
                stamp(0.0),
                f.len() as u32,
                f,
            ))
            .unwrap();
        }
        let mut r = PcapReader::new("t", &bytes[..], 7502).unwrap();
        let mut out = Vec::new();
        let mut got = Vec::new();
        while r.next_datagram(&mut out).unwrap().is_some() {
            got.push(out.clone());
            assert!(r.partial.values().all(|p| p.have.len() <= MAX_FRAGMENTS));
        }
        assert_eq!(got, [vec![7u8; 3000], vec![9u8; 100]]);
        let c = r.counters();
        assert_eq!(c.incomplete, 10_000 / (MAX_FRAGMENTS as u64 + 1), "{c:?}");
        assert!(r.partial.len() <= MAX_PARTIAL);
    }

    #[test]
    fn fragments_that_never_complete_are_given_up_past_a_bound() {
        // 1000 datagrams, each missing its last fragment.
        let mut bytes = Vec::new();
        let datagrams: Vec<(f64, Vec<u8>)> = (0..1000).map(|k| (k as f64, vec![7; 3000])).collect();
        let mut w = pcap_file::pcap::PcapWriter::with_header(
            &mut bytes,
            pcap_file::pcap::PcapHeader {
                endianness: Endianness::Little,
                ..Default::default()
            },
        )
        .unwrap();
        ethernet_frames(&datagrams, 7502, 1500, |t, frame| {
            if frame[20] & 0x20 != 0 {
                w.write_packet(&pcap_file::pcap::PcapPacket::new(
                    stamp(t),
                    frame.len() as u32,
                    frame,
                ))
                .unwrap();
            }
        });
        let mut r = PcapReader::new("t", &bytes[..], 7502).unwrap();
        let mut out = Vec::new();
        assert_eq!(r.next_datagram(&mut out).unwrap(), None);
        assert!(r.partial.len() <= MAX_PARTIAL);
        assert_eq!(r.counters().incomplete, 1000);
    }
}
