//! A CAN bus: classic CAN 2.0 frames with standard (11-bit) or extended
//! (29-bit) ids, sent and received with a timeout. Errors are values with
//! a kind, in the manner of embedded-hal, so that a driver can tell a
//! full transmit queue (retry later) from a bus-off (stop and report).
//!
//! Implementations: [`MemoryBus`] (an in-process bus for tests and twins)
//! and, on Linux, `socketcan::SocketCanBus` (a real interface, `can0` or
//! `vcan0`).

use std::collections::VecDeque;
use std::fmt;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Largest standard id.
pub const MAX_STANDARD_ID: u32 = 0x7FF;
/// Largest extended id.
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

/// One classic CAN data frame: id, 0–8 data bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u32,
    extended: bool,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A standard-id frame; `None` if the id exceeds 11 bits or the data 8 bytes.
    pub fn new(id: u32, data: &[u8]) -> Option<Self> {
        Self::with_id(id, false, data)
    }

    /// An extended-id frame; `None` if the id exceeds 29 bits or the data 8 bytes.
    pub fn new_extended(id: u32, data: &[u8]) -> Option<Self> {
        Self::with_id(id, true, data)
    }

    fn with_id(id: u32, extended: bool, data: &[u8]) -> Option<Self> {
        let max = if extended {
            MAX_EXTENDED_ID
        } else {
            MAX_STANDARD_ID
        };
        if id > max || data.len() > 8 {
            return None;
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Some(Self {
            id,
            extended,
            len: data.len() as u8,
            data: bytes,
        })
    }

    pub fn id(&self) -> u32 {
        self.id
    }

    pub fn is_extended(&self) -> bool {
        self.extended
    }

    /// The data bytes (DLC of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

impl fmt::Debug for CanFrame {
    /// candump's notation: `111#0096000000000000`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.extended {
            write!(f, "{:08X}#", self.id)?;
        } else {
            write!(f, "{:03X}#", self.id)?;
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// What went wrong on the bus, coarsely: what a driver decides on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CanErrorKind {
    /// Nothing arrived within the timeout.
    Timeout,
    /// The transmit queue is full (ENOBUFS): the frame was not sent; the
    /// bus is congested or nothing acknowledges.
    QueueFull,
    /// The controller went bus-off: it no longer takes part in the bus.
    BusOff,
    /// The controller reported bus errors (an error frame), other than bus-off.
    BusError,
    /// The interface is gone or was never there.
    NoDevice,
    /// Anything else from the operating system.
    Other,
}

/// A CAN error: its kind and what the implementation knows of it. The
/// commonest, a receive timeout, carries a static text, so that polling an
/// idle bus allocates nothing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("CAN {kind:?}: {detail}")]
pub struct CanError {
    pub kind: CanErrorKind,
    pub detail: std::borrow::Cow<'static, str>,
}

/// The detail of a receive that timed out.
pub const NO_FRAME_IN_TIME: &str = "no frame within the timeout";

impl CanError {
    pub fn new(kind: CanErrorKind, detail: impl Into<std::borrow::Cow<'static, str>>) -> Self {
        Self {
            kind,
            detail: detail.into(),
        }
    }

    pub fn kind(&self) -> CanErrorKind {
        self.kind
    }
}

/// A CAN bus endpoint.
pub trait CanBus {
    /// Queue one frame for sending.
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError>;
    /// The next frame from the bus (never one this endpoint sent), waiting
    /// at most `timeout`; `Err` of kind [`CanErrorKind::Timeout`] if none came.
    fn receive(&mut self, timeout: Duration) -> Result<CanFrame, CanError>;
}

/// Frames a [`MemoryBus`] endpoint can hold before the sender sees
/// [`CanErrorKind::QueueFull`] (a socket's receive buffer, roughly).
pub const MEMORY_BUS_QUEUE: usize = 1024;

#[derive(Debug)]
struct Hub {
    /// One receive queue per endpoint; `None` once it is dropped.
    queues: Vec<Option<VecDeque<CanFrame>>>,
    /// Injected faults: the next sends fail with these kinds, in order.
    faults: VecDeque<CanErrorKind>,
}

/// An in-process CAN bus: every frame an endpoint sends reaches every
/// other endpoint, in order, as on a real bus. Queues are allocated when
/// an endpoint is made, so sending and receiving allocate nothing.
#[derive(Debug)]
pub struct MemoryBus {
    hub: Arc<(Mutex<Hub>, Condvar)>,
    index: usize,
}

impl MemoryBus {
    /// A bus with its first endpoint; [`Self::endpoint`] adds more.
    pub fn new() -> Self {
        let hub = Hub {
            queues: vec![Some(VecDeque::with_capacity(MEMORY_BUS_QUEUE))],
            faults: VecDeque::new(),
        };
        Self {
            hub: Arc::new((Mutex::new(hub), Condvar::new())),
            index: 0,
        }
    }

    /// Another endpoint on the same bus.
    pub fn endpoint(&self) -> Self {
        let mut hub = self.hub.0.lock().unwrap_or_else(|p| p.into_inner());
        hub.queues
            .push(Some(VecDeque::with_capacity(MEMORY_BUS_QUEUE)));
        Self {
            hub: Arc::clone(&self.hub),
            index: hub.queues.len() - 1,
        }
    }

    /// Make the next sends (of any endpoint) fail with these kinds, one
    /// each: how tests meet ENOBUFS and bus-off.
    pub fn inject_send_faults(&self, kinds: &[CanErrorKind]) {
        self.fault_injector().inject_send_faults(kinds);
    }

    /// A handle on this bus that only injects faults: it is no endpoint,
    /// so no frames queue up for it.
    pub fn fault_injector(&self) -> FaultInjector {
        FaultInjector {
            hub: Arc::clone(&self.hub),
        }
    }
}

/// Injects send faults into a [`MemoryBus`].
#[derive(Debug, Clone)]
pub struct FaultInjector {
    hub: Arc<(Mutex<Hub>, Condvar)>,
}

impl FaultInjector {
    /// See [`MemoryBus::inject_send_faults`].
    pub fn inject_send_faults(&self, kinds: &[CanErrorKind]) {
        let mut hub = self.hub.0.lock().unwrap_or_else(|p| p.into_inner());
        hub.faults.extend(kinds.iter().copied());
    }
}

impl Default for MemoryBus {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for MemoryBus {
    fn drop(&mut self) {
        let mut hub = self.hub.0.lock().unwrap_or_else(|p| p.into_inner());
        hub.queues[self.index] = None;
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let (lock, ready) = &*self.hub;
        let mut hub = lock.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(kind) = hub.faults.pop_front() {
            return Err(CanError::new(
                kind,
                "injected by MemoryBus::inject_send_faults",
            ));
        }
        let me = self.index;
        let full = hub
            .queues
            .iter()
            .enumerate()
            .any(|(i, q)| i != me && q.as_ref().is_some_and(|q| q.len() >= MEMORY_BUS_QUEUE));
        if full {
            return Err(CanError::new(
                CanErrorKind::QueueFull,
                format!("a receiver holds {MEMORY_BUS_QUEUE} unread frames"),
            ));
        }
        for (i, q) in hub.queues.iter_mut().enumerate() {
            if let Some(q) = q.as_mut().filter(|_| i != me) {
                q.push_back(*frame);
            }
        }
        ready.notify_all();
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<CanFrame, CanError> {
        let (lock, ready) = &*self.hub;
        let deadline = Instant::now() + timeout;
        let mut hub = lock.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(f) = hub.queues[self.index]
                .as_mut()
                .and_then(VecDeque::pop_front)
            {
                return Ok(f);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(CanError::new(CanErrorKind::Timeout, NO_FRAME_IN_TIME));
            }
            hub = ready
                .wait_timeout(hub, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

/// A frame as candump writes it with `-L`: `(1700000000.020000) can0 111#0096000000000000`.
pub fn format_candump(t_s: f64, iface: &str, frame: &CanFrame) -> String {
    let secs = t_s.floor();
    let micros = ((t_s - secs) * 1e6).round().min(999_999.0);
    format!(
        "({:010}.{:06}) {iface} {frame:?}",
        secs as u64, micros as u64
    )
}

/// Why a candump line could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("candump line `{line}`: {why}")]
pub struct CandumpError {
    pub line: String,
    pub why: &'static str,
}

/// One line of `candump -L` (optionally with the trailing `R`/`T` token
/// of `-x` and python-can): time (s), interface, frame.
pub fn parse_candump(line: &str) -> Result<(f64, String, CanFrame), CandumpError> {
    let err = |why| CandumpError {
        line: line.chars().take(120).collect(),
        why,
    };
    // candump writes ASCII: a Unicode space (U+00A0 after the data, found
    // by the property test) is no separator but a character of the frame.
    let mut parts = line.split_ascii_whitespace();
    let stamp = parts.next().ok_or_else(|| err("empty line"))?;
    let stamp = stamp
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| err("the time stamp is not in parentheses"))?;
    let t: f64 = stamp
        .parse()
        .map_err(|_| err("the time stamp is not a number"))?;
    if !t.is_finite() {
        return Err(err("the time stamp is not finite"));
    }
    let iface = parts.next().ok_or_else(|| err("no interface"))?.to_string();
    let frame = parts.next().ok_or_else(|| err("no frame"))?;
    match parts.next() {
        None | Some("R") | Some("T") => {}
        Some(_) => return Err(err("unexpected text after the frame")),
    }
    if parts.next().is_some() {
        return Err(err("unexpected text after the frame"));
    }
    let (id, data) = frame
        .split_once('#')
        .ok_or_else(|| err("no # in the frame"))?;
    if data.starts_with('#') {
        return Err(err("CAN FD frames are not supported"));
    }
    if data.starts_with('R') {
        return Err(err("remote frames are not supported"));
    }
    if !id.chars().all(|c| c.is_ascii_hexdigit())
        || !data.chars().all(|c| c.is_ascii_hexdigit())
        || data.len() % 2 != 0
        || data.len() > 16
    {
        return Err(err("the id or data is not hex of 0 to 8 bytes"));
    }
    let raw = u32::from_str_radix(id, 16).map_err(|_| err("the id is not hex"))?;
    let mut bytes = [0u8; 8];
    for (k, b) in bytes.iter_mut().take(data.len() / 2).enumerate() {
        *b = u8::from_str_radix(&data[2 * k..2 * k + 2], 16)
            .map_err(|_| err("the data is not hex"))?;
    }
    let n = data.len() / 2;
    let frame = match id.len() {
        3 => CanFrame::new(raw, &bytes[..n]),
        8 => CanFrame::new_extended(raw, &bytes[..n]),
        _ => None,
    }
    .ok_or_else(|| err("the id is neither 3 hex digits (standard) nor 8 (extended) in range"))?;
    Ok((t, iface, frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_reach_every_other_endpoint_in_order() {
        let mut a = MemoryBus::new();
        let mut b = a.endpoint();
        let mut c = a.endpoint();
        for k in 0..3u8 {
            a.send(&CanFrame::new(0x111, &[k]).unwrap()).unwrap();
        }
        for rx in [&mut b, &mut c] {
            for k in 0..3u8 {
                assert_eq!(rx.receive(Duration::ZERO).unwrap().data(), &[k]);
            }
        }
        let e = a.receive(Duration::from_millis(5)).unwrap_err();
        assert_eq!(
            e.kind(),
            CanErrorKind::Timeout,
            "a sender does not hear itself"
        );
    }

    #[test]
    fn a_full_receiver_and_injected_faults_are_errors_with_kinds() {
        let mut a = MemoryBus::new();
        let _b = a.endpoint();
        let f = CanFrame::new(0x111, &[0; 8]).unwrap();
        for _ in 0..MEMORY_BUS_QUEUE {
            a.send(&f).unwrap();
        }
        assert_eq!(a.send(&f).unwrap_err().kind(), CanErrorKind::QueueFull);
        let mut c = MemoryBus::new();
        c.inject_send_faults(&[CanErrorKind::BusOff]);
        assert_eq!(c.send(&f).unwrap_err().kind(), CanErrorKind::BusOff);
        c.send(&f).unwrap();
    }

    #[test]
    fn a_receive_waits_for_a_frame_from_another_thread() {
        let mut a = MemoryBus::new();
        let mut b = a.endpoint();
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            a.send(&CanFrame::new(0x211, &[1]).unwrap()).unwrap();
        });
        let f = b.receive(Duration::from_secs(2)).unwrap();
        assert_eq!(f.id(), 0x211);
        t.join().unwrap();
    }

    #[test]
    fn candump_lines_round_trip_and_bad_ones_are_named() {
        let f = CanFrame::new(0x111, &[0x00, 0x96, 0, 0, 0, 0, 0, 0]).unwrap();
        let line = format_candump(1_700_000_000.02, "can0", &f);
        assert_eq!(line, "(1700000000.020000) can0 111#0096000000000000");
        let (t, iface, g) = parse_candump(&line).unwrap();
        assert!((t - 1_700_000_000.02).abs() < 1e-6);
        assert_eq!((iface.as_str(), g), ("can0", f));
        // python-can's trailing direction token.
        assert_eq!(parse_candump(&format!("{line} R")).unwrap().2, f);
        let ext = parse_candump("(0.5) vcan0 18FF50E5#0102").unwrap().2;
        assert!(ext.is_extended() && ext.id() == 0x18FF_50E5 && ext.data() == [1, 2]);
        assert_eq!(
            parse_candump("(0.5) vcan0 421#").unwrap().2.data(),
            &[] as &[u8]
        );
        for bad in [
            "",
            "1.0 can0 111#00",
            "(x) can0 111#00",
            "(1.0) can0",
            "(1.0) can0 111",
            "(1.0) can0 1111#00",
            "(1.0) can0 800#00",
            "(1.0) can0 111#0",
            "(1.0) can0 111#001122334455667788",
            "(1.0) can0 111#zz",
            "(1.0) can0 111##1ff",
            "(1.0) can0 111#R",
            "(1.0) can0 111#00 X",
        ] {
            assert!(parse_candump(bad).is_err(), "{bad}");
        }
    }
}
