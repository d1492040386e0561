//! UDP payloads from a pcap capture, the usual way Ouster data is
//! recorded: classic pcap (µs or ns time stamps, either byte order),
//! Ethernet (with an optional VLAN tag) or Linux cooked (SLL, SLL2) link
//! layers, IPv4 with fragments reassembled (a 24 KB lidar packet travels
//! as some 17 fragments), UDP to one destination port.

use std::collections::HashMap;
use std::io::Read;

/// Why a capture cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum PcapError {
    #[error("{0}: cannot read: {1}")]
    Io(String, std::io::Error),
    #[error(
        "{0}: not a pcap capture (magic {1:#010x}); pcapng is not read: convert with `editcap -F pcap in.pcapng out.pcap`"
    )]
    Magic(String, u32),
    #[error("{0}: link type {1} is neither Ethernet (1) nor Linux cooked (113, 276)")]
    LinkType(String, u32),
    #[error("{0}: the capture ends inside a record")]
    Truncated(String),
}

/// Counters of what was read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PcapCounters {
    pub records: u64,
    pub datagrams: u64,
    /// Records that are not IPv4 UDP to the port, or are malformed.
    pub skipped: u64,
    pub fragments: u64,
    /// Fragmented datagrams never completed.
    pub incomplete: u64,
}

#[derive(Debug, Default)]
struct Partial {
    data: Vec<u8>,
    /// Byte ranges received.
    have: Vec<(usize, usize)>,
    total: Option<usize>,
}

/// A pcap capture read record by record.
pub struct PcapReader<R: Read> {
    name: String,
    input: R,
    swapped: bool,
    nanos: bool,
    link: u32,
    port: u16,
    record: Vec<u8>,
    partial: HashMap<(u32, u32, u16), Partial>,
    counters: PcapCounters,
}

impl<R: Read> PcapReader<R> {
    /// Read the global header; datagrams to `port` will be returned.
    pub fn new(name: &str, mut input: R, port: u16) -> Result<Self, PcapError> {
        let mut h = [0u8; 24];
        input
            .read_exact(&mut h)
            .map_err(|e| PcapError::Io(name.to_string(), e))?;
        let magic = u32::from_le_bytes([h[0], h[1], h[2], h[3]]);
        let (swapped, nanos) = match magic {
            0xA1B2_C3D4 => (false, false),
            0xA1B2_3C4D => (false, true),
            0xD4C3_B2A1 => (true, false),
            0x4D3C_B2A1 => (true, true),
            m => return Err(PcapError::Magic(name.to_string(), m)),
        };
        let u32_at = |b: &[u8]| {
            let v = [b[0], b[1], b[2], b[3]];
            if swapped {
                u32::from_be_bytes(v)
            } else {
                u32::from_le_bytes(v)
            }
        };
        let link = u32_at(&h[20..24]) & 0x0FFF_FFFF;
        if !matches!(link, 1 | 113 | 276) {
            return Err(PcapError::LinkType(name.to_string(), link));
        }
        Ok(Self {
            name: name.to_string(),
            input,
            swapped,
            nanos,
            link,
            port,
            record: Vec::with_capacity(65_536),
            partial: HashMap::new(),
            counters: PcapCounters::default(),
        })
    }

    pub fn counters(&self) -> PcapCounters {
        let mut c = self.counters;
        c.incomplete += self.partial.len() as u64;
        c
    }

    fn u32(&self, b: &[u8]) -> u32 {
        let v = [b[0], b[1], b[2], b[3]];
        if self.swapped {
            u32::from_be_bytes(v)
        } else {
            u32::from_le_bytes(v)
        }
    }

    /// The next UDP payload to the port, with its capture time (s), into
    /// `out`; `None` at the end of the capture.
    pub fn next_datagram(&mut self, out: &mut Vec<u8>) -> Result<Option<f64>, PcapError> {
        loop {
            let mut h = [0u8; 16];
            match self.input.read_exact(&mut h) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
                Err(e) => return Err(PcapError::Io(self.name.clone(), e)),
            }
            let (sec, frac, caplen) = (self.u32(&h[0..4]), self.u32(&h[4..8]), self.u32(&h[8..12]));
            if caplen > 1 << 24 {
                return Err(PcapError::Truncated(self.name.clone()));
            }
            self.record.resize(caplen as usize, 0);
            self.input
                .read_exact(&mut self.record)
                .map_err(|_| PcapError::Truncated(self.name.clone()))?;
            self.counters.records += 1;
            let t = sec as f64 + frac as f64 * if self.nanos { 1e-9 } else { 1e-6 };
            if self.take_record(out) {
                self.counters.datagrams += 1;
                return Ok(Some(t));
            }
        }
    }

    /// Whether the record completed a datagram to the port (then in `out`).
    fn take_record(&mut self, out: &mut Vec<u8>) -> bool {
        let r = &self.record;
        let ip_start = match self.link {
            1 => {
                if r.len() < 14 {
                    {
                        self.counters.skipped += 1;
                        return false;
                    }
                }
                let mut et = u16::from_be_bytes([r[12], r[13]]);
                let mut at = 14;
                if et == 0x8100 && r.len() >= 18 {
                    et = u16::from_be_bytes([r[16], r[17]]);
                    at = 18;
                }
                if et != 0x0800 {
                    {
                        self.counters.skipped += 1;
                        return false;
                    }
                }
                at
            }
            113 => {
                if r.len() < 16 || u16::from_be_bytes([r[14], r[15]]) != 0x0800 {
                    {
                        self.counters.skipped += 1;
                        return false;
                    }
                }
                16
            }
            _ => {
                if r.len() < 20 || u16::from_be_bytes([r[0], r[1]]) != 0x0800 {
                    {
                        self.counters.skipped += 1;
                        return false;
                    }
                }
                20
            }
        };
        let ip = &r[ip_start..];
        if ip.len() < 20 || ip[0] >> 4 != 4 || ip[9] != 17 {
            {
                self.counters.skipped += 1;
                return false;
            }
        }
        let ihl = (ip[0] & 0xF) as usize * 4;
        let total = (u16::from_be_bytes([ip[2], ip[3]]) as usize).min(ip.len());
        if ihl < 20 || total < ihl {
            {
                self.counters.skipped += 1;
                return false;
            }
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
            let p = self.partial.entry(key).or_default();
            let end = offset + body.len();
            if end > 65_535 {
                self.partial.remove(&key);
                {
                    self.counters.skipped += 1;
                    return false;
                }
            }
            if p.data.len() < end {
                p.data.resize(end, 0);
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
            &whole[..total]
        };
        if datagram.len() < 8 {
            {
                self.counters.skipped += 1;
                return false;
            }
        }
        let dport = u16::from_be_bytes([datagram[2], datagram[3]]);
        let ulen = (u16::from_be_bytes([datagram[4], datagram[5]]) as usize).min(datagram.len());
        if dport != self.port || ulen < 8 {
            {
                self.counters.skipped += 1;
                return false;
            }
        }
        out.clear();
        out.extend_from_slice(&datagram[8..ulen]);
        true
    }
}

/// Write a classic pcap (µs, little-endian, Ethernet) holding `datagrams`
/// as IPv4 UDP to `port`, fragmented at `mtu` like a sensor's: what the
/// tests read back, and a way to record the Ouster twin.
pub fn write_pcap(datagrams: &[(f64, Vec<u8>)], port: u16, mtu: usize, out: &mut Vec<u8>) {
    out.extend_from_slice(&0xA1B2_C3D4u32.to_le_bytes());
    out.extend_from_slice(&2u16.to_le_bytes());
    out.extend_from_slice(&4u16.to_le_bytes());
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&65_535u32.to_le_bytes());
    out.extend_from_slice(&1u32.to_le_bytes());
    let chunk = ((mtu.max(68) - 20) / 8) * 8;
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
            let mut frame = vec![0u8; 12];
            frame.extend_from_slice(&0x0800u16.to_be_bytes());
            let total = 20 + end - offset;
            frame.extend_from_slice(&[0x45, 0]);
            frame.extend_from_slice(&(total as u16).to_be_bytes());
            frame.extend_from_slice(&(k as u16).to_be_bytes());
            let ff = ((offset / 8) as u16) | if more { 0x2000 } else { 0 };
            frame.extend_from_slice(&ff.to_be_bytes());
            frame.extend_from_slice(&[64, 17, 0, 0, 10, 5, 5, 87, 10, 5, 5, 1]);
            frame.extend_from_slice(&udp[offset..end]);
            let (sec, usec) = (t.floor() as u32, ((t - t.floor()) * 1e6) as u32);
            out.extend_from_slice(&sec.to_le_bytes());
            out.extend_from_slice(&usec.to_le_bytes());
            out.extend_from_slice(&(frame.len() as u32).to_le_bytes());
            out.extend_from_slice(&(frame.len() as u32).to_le_bytes());
            out.extend_from_slice(&frame);
            offset = end;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fragmented_datagrams_come_back_whole_and_others_are_skipped() {
        let big: Vec<u8> = (0..24_896u32).map(|i| (i % 251) as u8).collect();
        let datagrams = vec![(1.5, big.clone()), (1.6, vec![1, 2, 3]), (1.7, big.clone())];
        let mut bytes = Vec::new();
        write_pcap(&datagrams, 7502, 1500, &mut bytes);
        let mut r = PcapReader::new("t.pcap", &bytes[..], 7502).unwrap();
        let mut out = Vec::new();
        let mut got = Vec::new();
        while let Some(t) = r.next_datagram(&mut out).unwrap() {
            got.push((t, out.clone()));
        }
        assert_eq!(got.len(), 3);
        assert_eq!(got[0].1, big);
        assert_eq!(got[1].1, vec![1, 2, 3]);
        assert!((got[2].0 - 1.7).abs() < 1e-6);
        let c = r.counters();
        assert!(c.fragments >= 2 * 17, "{c:?}");
        assert_eq!((c.datagrams, c.incomplete, c.skipped), (3, 0, 0));
        // Another port: all skipped.
        let mut r = PcapReader::new("t.pcap", &bytes[..], 7503).unwrap();
        assert_eq!(r.next_datagram(&mut out).unwrap(), None);
        assert!(r.counters().skipped >= 3);
        // Not a pcap, and a truncated one.
        assert!(matches!(
            PcapReader::new("x", &b"\x0a\x0d\x0d\x0a0123456789012345678901"[..], 7502),
            Err(PcapError::Magic(..))
        ));
        let mut r = PcapReader::new("t.pcap", &bytes[..bytes.len() - 10], 7502).unwrap();
        let mut n = 0;
        let end = loop {
            match r.next_datagram(&mut out) {
                Ok(Some(_)) => n += 1,
                other => break other,
            }
        };
        assert_eq!(n, 2);
        assert!(matches!(end, Err(PcapError::Truncated(_))));
    }
}
