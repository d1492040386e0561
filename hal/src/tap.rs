//! A copy of everything a device delivers and is sent, for the flight
//! recorder: [`Tapped`] wraps a [`DatagramSource`], a [`ByteStream`] or a
//! [`CanBus`] and pushes each datagram, chunk of bytes or CAN frame,
//! stamped on the firmware's clock (CLOCK_MONOTONIC on the robot), into a lock-free single-producer ring
//! allocated once ([`tap`]); the recorder's thread drains it with a
//! [`TapReader`]. The device's thread never waits and never allocates: a
//! record that does not fit the ring is dropped and counted.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::can::{CanBus, CanError, CanFrame};
use crate::clock::{Monotonic, Now};
use crate::stream::{ByteStream, StreamError};
use crate::udp::DatagramSource;

/// What a record holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum TapKind {
    /// One UDP datagram, as received.
    Datagram = 1,
    /// One read of a byte stream (a serial port).
    Bytes = 2,
    /// A CAN frame received ([`CAN_FRAME_BYTES`], [`encode_frame`]).
    CanRx = 3,
    /// A CAN frame sent.
    CanTx = 4,
    /// A stage's record of one step: what it took and what it decided
    /// (the control loop's tick), for a replay.
    Step = 5,
}

impl TapKind {
    fn of(b: u8) -> Option<Self> {
        [
            Self::Datagram,
            Self::Bytes,
            Self::CanRx,
            Self::CanTx,
            Self::Step,
        ]
        .into_iter()
        .find(|k| *k as u8 == b)
    }
}

/// A CAN frame as a tap records it: id (u32, little-endian), 1 if
/// extended, the data length, two zero bytes, then 8 data bytes (zero
/// past the length).
pub const CAN_FRAME_BYTES: usize = 16;

/// A frame's [`CAN_FRAME_BYTES`].
pub fn encode_frame(f: &CanFrame) -> [u8; CAN_FRAME_BYTES] {
    let mut out = [0u8; CAN_FRAME_BYTES];
    out[..4].copy_from_slice(&f.id().to_le_bytes());
    out[4] = u8::from(f.is_extended());
    out[5] = f.data().len() as u8;
    out[8..8 + f.data().len()].copy_from_slice(f.data());
    out
}

/// A frame from its [`CAN_FRAME_BYTES`] (None: not a frame's).
pub fn decode_frame(b: &[u8]) -> Option<CanFrame> {
    if b.len() != CAN_FRAME_BYTES || b[5] > 8 || b[4] > 1 {
        return None;
    }
    let id = u32::from_le_bytes(b[..4].try_into().ok()?);
    let data = &b[8..8 + b[5] as usize];
    if b[4] == 1 {
        CanFrame::new_extended(id, data)
    } else {
        CanFrame::new(id, data)
    }
}

/// Bytes before each record's own: its length (u32), kind (u8), three
/// zero bytes, its time (u64 ns).
const HEADER: usize = 16;

/// The device side of a ring.
#[derive(Debug)]
pub struct Tap {
    producer: rtrb::Producer<u8>,
    dropped: Arc<AtomicU64>,
}

/// The recorder's side of a ring.
#[derive(Debug)]
pub struct TapReader {
    consumer: rtrb::Consumer<u8>,
    dropped: Arc<AtomicU64>,
}

/// A ring of `capacity` bytes: records longer than it never fit.
pub fn tap(capacity: usize) -> (Tap, TapReader) {
    let (producer, consumer) = rtrb::RingBuffer::new(capacity);
    let dropped = Arc::new(AtomicU64::new(0));
    (
        Tap {
            producer,
            dropped: dropped.clone(),
        },
        TapReader { consumer, dropped },
    )
}

impl Tap {
    /// Push one record (whole or not at all); false: it did not fit.
    pub fn put(&mut self, kind: TapKind, t_ns: u64, bytes: &[u8]) -> bool {
        let n = HEADER + bytes.len();
        let Ok(len) = u32::try_from(bytes.len()) else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        let Ok(mut chunk) = self.producer.write_chunk(n) else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        let mut header = [0u8; HEADER];
        header[..4].copy_from_slice(&len.to_le_bytes());
        header[4] = kind as u8;
        header[8..].copy_from_slice(&t_ns.to_le_bytes());
        let (a, b) = chunk.as_mut_slices();
        // The record (header, then bytes) across the ring's two pieces.
        let mut at = 0;
        for d in [a, b] {
            let mut filled = 0;
            while filled < d.len() {
                let (src, from) = if at < HEADER {
                    (&header[..], at)
                } else {
                    (bytes, at - HEADER)
                };
                let n = (src.len() - from).min(d.len() - filled);
                d[filled..filled + n].copy_from_slice(&src[from..from + n]);
                (filled, at) = (filled + n, at + n);
            }
        }
        chunk.commit_all();
        true
    }

    /// Records that did not fit so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl TapReader {
    /// The next whole record into `out` (replacing what it held): its kind
    /// and time; None when the ring holds no whole record.
    pub fn next(&mut self, out: &mut Vec<u8>) -> Option<(TapKind, u64)> {
        let mut header = [0u8; HEADER];
        {
            let chunk = self.consumer.read_chunk(HEADER).ok()?;
            let (a, b) = chunk.as_slices();
            for (d, s) in header.iter_mut().zip(a.iter().chain(b)) {
                *d = *s;
            }
            // Not committed: the record is taken whole below.
        }
        let len = u32::from_le_bytes(header[..4].try_into().expect("4")) as usize;
        let kind = TapKind::of(header[4]).expect("only this module writes records");
        let t_ns = u64::from_le_bytes(header[8..].try_into().expect("8"));
        let chunk = self.consumer.read_chunk(HEADER + len).ok()?;
        out.clear();
        let (a, b) = chunk.as_slices();
        out.extend(a.iter().chain(b).skip(HEADER));
        chunk.commit_all();
        Some((kind, t_ns))
    }

    /// Records the device side dropped so far (the ring was full).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// A device with its [`Tap`] (None: as the device alone), stamping what it
/// receives on the firmware's clock `C`: the stamp the tap records is the
/// time the driver takes ([`DatagramSource::received_ns`],
/// [`ByteStream::received_ns`]), so a replay of the recording repeats it.
#[derive(Debug)]
pub struct Tapped<T, C: Now = Monotonic> {
    pub inner: T,
    tap: Option<Tap>,
    clock: C,
    received_ns: Option<u64>,
}

impl<T> Tapped<T> {
    /// `inner` on the monotonic clock.
    pub fn new(inner: T, tap: Option<Tap>) -> Self {
        Self::with_clock(inner, tap, Monotonic)
    }
}

impl<T, C: Now> Tapped<T, C> {
    pub fn with_clock(inner: T, tap: Option<Tap>, clock: C) -> Self {
        Self {
            inner,
            tap,
            clock,
            received_ns: None,
        }
    }

    /// Stamp `bytes` now, and record them.
    fn put(&mut self, kind: TapKind, bytes: &[u8]) -> u64 {
        let now = self.clock.now_ns();
        if let Some(t) = &mut self.tap {
            t.put(kind, now, bytes);
        }
        now
    }
}

impl<T: DatagramSource, C: Now> DatagramSource for Tapped<T, C> {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError> {
        let n = self.inner.recv(buf, timeout)?;
        self.received_ns = Some(self.put(TapKind::Datagram, &buf[..n]));
        Ok(n)
    }

    fn kernel_drops(&self) -> Option<u64> {
        self.inner.kernel_drops()
    }

    fn received_ns(&self) -> Option<u64> {
        self.received_ns
    }
}

impl<T: ByteStream, C: Now> ByteStream for Tapped<T, C> {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, StreamError> {
        let n = self.inner.read(buf, timeout)?;
        self.received_ns = Some(self.put(TapKind::Bytes, &buf[..n]));
        Ok(n)
    }

    fn received_ns(&self) -> Option<u64> {
        self.received_ns
    }
}

impl<T: CanBus, C: Now> CanBus for Tapped<T, C> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.inner.send(frame)?;
        self.put(TapKind::CanTx, &encode_frame(frame));
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<CanFrame, CanError> {
        let f = self.inner.receive(timeout)?;
        self.received_ns = Some(self.put(TapKind::CanRx, &encode_frame(&f)));
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::MemoryBus;

    #[test]
    fn records_come_out_whole_in_order_and_what_does_not_fit_is_counted() {
        let (mut tap, mut reader) = tap(1000);
        let mut out = Vec::new();
        assert!(reader.next(&mut out).is_none());
        for i in 0..10u8 {
            assert!(tap.put(TapKind::Bytes, u64::from(i), &[i; 50]));
        }
        // 10 × 66 bytes in a ring of 1000: the 16th record does not fit.
        for i in 10..16u8 {
            tap.put(TapKind::Bytes, u64::from(i), &[i; 50]);
        }
        assert_eq!(tap.dropped(), 1);
        for i in 0..15u8 {
            let (kind, t) = reader.next(&mut out).unwrap();
            assert_eq!((kind, t), (TapKind::Bytes, u64::from(i)));
            assert_eq!(out, vec![i; 50]);
        }
        assert!(reader.next(&mut out).is_none());
        // Wrapping round the ring's end keeps records whole.
        for round in 0..100u64 {
            let bytes: Vec<u8> = (0..(round % 37) as u8).collect();
            assert!(tap.put(TapKind::Datagram, round, &bytes));
            let (kind, t) = reader.next(&mut out).unwrap();
            assert_eq!((kind, t, &out), (TapKind::Datagram, round, &bytes));
        }
        // Larger than the ring: never fits, counted.
        assert!(!tap.put(TapKind::Datagram, 0, &[0; 2000]));
        assert_eq!(reader.dropped(), 2);
    }

    #[test]
    fn a_tapped_bus_records_what_it_sends_and_receives() {
        let a = MemoryBus::new();
        let mut b = a.endpoint();
        let (t, mut reader) = tap(4096);
        let mut tapped = Tapped::new(a, Some(t));
        let sent = CanFrame::new(0x111, &[1, 2, 3]).unwrap();
        tapped.send(&sent).unwrap();
        let back = CanFrame::new_extended(0x1234_5678, &[9; 8]).unwrap();
        b.send(&back).unwrap();
        assert_eq!(tapped.receive(Duration::from_millis(100)).unwrap(), back);
        let mut out = Vec::new();
        let (kind, _) = reader.next(&mut out).unwrap();
        assert_eq!((kind, decode_frame(&out)), (TapKind::CanTx, Some(sent)));
        let (kind, _) = reader.next(&mut out).unwrap();
        assert_eq!((kind, decode_frame(&out)), (TapKind::CanRx, Some(back)));
        assert!(decode_frame(&out[..15]).is_none());
    }
}
