//! The flight recorder's file (docs/file-formats.md, flight recordings):
//! MCAP, zstd-compressed chunks closed at least once a second (a firmware
//! killed mid-run leaves every closed chunk readable), an index and a
//! summary when the recording ends cleanly. Each channel is one topic:
//! Foxglove schemas (protobuf) for what Foxglove draws, the firmware's bus
//! messages as their own bytes (`ridgeline.pod`) for replay, and the
//! recorder's own counters (`/recorder/stats`, JSON).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use serde::Serialize;

/// The message encoding of a bus message recorded as its bytes: the
/// `#[repr(C)]` struct named by the channel's schema (its type name, with
/// its version), little-endian, padding explicit and zero.
pub const POD_ENCODING: &str = "ridgeline.pod";

/// The topic of the recorder's counters (JSON, [`RecorderStats`]).
pub const STATS_TOPIC: &str = "/recorder/stats";

/// One channel of a recording: its topic and what its messages are.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    pub topic: String,
    pub schema_name: String,
    /// `protobuf`, `jsonschema` or [`POD_ENCODING`].
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
    /// `protobuf`, `json` or [`POD_ENCODING`].
    pub message_encoding: String,
}

impl ChannelSpec {
    /// A channel of Foxglove's schema `T` (protobuf).
    pub fn foxglove<T: foxglove::Encode>(topic: &str) -> Result<Self> {
        let schema =
            T::get_schema().ok_or_else(|| anyhow!("no Foxglove schema for the channel {topic}"))?;
        Ok(Self {
            topic: topic.into(),
            schema_name: schema.name,
            schema_encoding: schema.encoding,
            schema_data: schema.data.into_owned(),
            message_encoding: T::get_message_encoding(),
        })
    }

    /// A channel of a bus message's bytes: its type name, and its size
    /// (bytes) as the schema's text.
    pub fn pod(topic: &str, type_name: &str, size: usize) -> Self {
        Self {
            topic: topic.into(),
            schema_name: type_name.into(),
            schema_encoding: POD_ENCODING.into(),
            schema_data: format!("repr(C), {size} bytes, little-endian").into_bytes(),
            message_encoding: POD_ENCODING.into(),
        }
    }

    /// The recorder's counters.
    pub fn stats() -> Self {
        Self {
            topic: STATS_TOPIC.into(),
            schema_name: "ridgeline.RecorderStats".into(),
            schema_encoding: "jsonschema".into(),
            schema_data: br#"{"type":"object","properties":{"received":{"type":"integer"},"dropped":{"type":"integer"},"dropped_by_topic":{"type":"object"}}}"#.to_vec(),
            message_encoding: "json".into(),
        }
    }
}

/// The recorder's counters, written to [`STATS_TOPIC`] at each chunk.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct RecorderStats {
    /// Messages taken off the bus.
    pub received: u64,
    /// Messages that did not fit the writer's queue, dropped.
    pub dropped: u64,
    /// Of those, per bus topic.
    pub dropped_by_topic: BTreeMap<String, u64>,
}

/// A recording being written. Nothing is replaced: the file must not
/// exist.
pub struct FlightLogWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

impl FlightLogWriter {
    /// Uncompressed bytes of a chunk before it is closed.
    const CHUNK_BYTES: u64 = 4 << 20;

    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create_new(path).with_context(|| {
            format!(
                "cannot create the recording {} (an existing recording is never replaced: \
                 give a new name)",
                path.display()
            )
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .chunk_size(Some(Self::CHUNK_BYTES))
            .profile("")
            .library(concat!("ridgeline ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("cannot start the recording {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The channel of `spec`, added on first use.
    pub fn channel(&mut self, spec: &ChannelSpec) -> Result<u16> {
        if let Some(&id) = self.channels.get(&spec.topic) {
            return Ok(id);
        }
        let schema = self
            .writer
            .add_schema(&spec.schema_name, &spec.schema_encoding, &spec.schema_data)
            .map_err(|e| {
                anyhow!(
                    "{}: cannot add the schema of {}: {e}",
                    self.path.display(),
                    spec.topic
                )
            })?;
        let id = self
            .writer
            .add_channel(
                schema,
                &spec.topic,
                &spec.message_encoding,
                &BTreeMap::new(),
            )
            .map_err(|e| {
                anyhow!(
                    "{}: cannot add the channel {}: {e}",
                    self.path.display(),
                    spec.topic
                )
            })?;
        self.channels.insert(spec.topic.clone(), id);
        Ok(id)
    }

    /// One message: received at `log_ns`, stamped `publish_ns` by its
    /// publisher (both ns on the firmware's monotonic clock).
    pub fn write(&mut self, channel: u16, log_ns: u64, publish_ns: u64, data: &[u8]) -> Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| anyhow!("cannot write to the recording {}: {e}", self.path.display()))
    }

    /// Close the chunk under way and hand it to the file system: what a
    /// killed process leaves readable.
    pub fn flush(&mut self) -> Result<()> {
        self.writer
            .flush()
            .map_err(|e| anyhow!("cannot write to the recording {}: {e}", self.path.display()))
    }

    /// End the recording: its index and summary.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.writer
            .finish()
            .map_err(|e| anyhow!("cannot finish the recording {}: {e}", self.path.display()))?;
        let file = self.writer.into_inner();
        let file = file
            .into_inner()
            .map_err(|e| anyhow!("cannot finish the recording {}: {e}", self.path.display()))?;
        file.sync_all()
            .with_context(|| format!("cannot finish the recording {}", self.path.display()))?;
        Ok(self.path)
    }
}

/// One channel of a recording as `log info` reports it.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub messages: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

/// What a recording holds (`ridgeline log info`).
#[derive(Debug, Clone, Serialize)]
pub struct LogInfo {
    pub file: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    /// Receive times of the first and last message (ns, the firmware's
    /// monotonic clock).
    pub start_ns: u64,
    pub end_ns: u64,
    /// It ends with its summary and closing magic (the recorder finished).
    pub complete: bool,
    /// Where reading stopped when not complete: what was wrong there.
    pub cut_short: Option<String>,
    /// The recorder's last counters in the file.
    pub stats: Option<RecorderStats>,
    pub channels: Vec<ChannelInfo>,
}

/// Read a recording through, up to where it ends or is cut short (a
/// recorder killed mid-chunk): every message in a closed chunk counts.
pub fn info(path: &Path) -> Result<LogInfo> {
    let file = File::open(path)
        .with_context(|| format!("cannot open the recording {}", path.display()))?;
    // SAFETY: the map is only read; a recording still being written grows
    // at its end, past what was mapped.
    let map = unsafe { memmap2::Mmap::map(&file) }
        .with_context(|| format!("cannot map the recording {}", path.display()))?;
    let not_mcap = || {
        anyhow!(
            "{} is not an MCAP recording (it does not begin with MCAP's magic bytes)",
            path.display()
        )
    };
    if map.len() < 8 || &map[..8] != mcap::MAGIC {
        return Err(not_mcap());
    }
    let complete = mcap::read::footer(&map).is_ok() && map.ends_with(mcap::MAGIC);
    let stream =
        mcap::MessageStream::new_with_options(&map, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let (mut messages, mut start, mut end) = (0u64, u64::MAX, 0u64);
    let mut stats = None;
    let mut cut_short = None;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                cut_short = Some(e.to_string());
                break;
            }
        };
        messages += 1;
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        let c = channels.entry(m.channel.id).or_insert_with(|| ChannelInfo {
            topic: m.channel.topic.clone(),
            schema: m
                .channel
                .schema
                .as_ref()
                .map_or(String::new(), |s| s.name.clone()),
            encoding: m.channel.message_encoding.clone(),
            messages: 0,
            first_ns: m.log_time,
            last_ns: m.log_time,
        });
        c.messages += 1;
        c.first_ns = c.first_ns.min(m.log_time);
        c.last_ns = c.last_ns.max(m.log_time);
        if m.channel.topic == STATS_TOPIC
            && let Ok(s) = serde_json::from_slice::<RecorderStats>(&m.data)
        {
            stats = Some(s);
        }
    }
    if !complete && cut_short.is_none() {
        cut_short = Some("it ends without its summary (the recorder did not finish)".into());
    }
    let mut channels: Vec<ChannelInfo> = channels.into_values().collect();
    channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    Ok(LogInfo {
        file: path.to_path_buf(),
        bytes: map.len() as u64,
        messages,
        start_ns: if messages == 0 { 0 } else { start },
        end_ns: end,
        complete: complete && cut_short.is_none(),
        cut_short,
        stats,
        channels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ChannelSpec {
        ChannelSpec::pod("/bus/test", "ridgeline::Test.v1", 8)
    }

    #[test]
    fn a_recording_reads_back_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let mut w = FlightLogWriter::create(&path).unwrap();
        let c = w.channel(&spec()).unwrap();
        assert_eq!(w.channel(&spec()).unwrap(), c, "a channel is added once");
        for i in 0..1000u64 {
            w.write(c, 1_000 + i, i, &i.to_le_bytes()).unwrap();
        }
        w.finish().unwrap();
        let info = super::info(&path).unwrap();
        assert!(info.complete && info.cut_short.is_none(), "{info:?}");
        assert_eq!(info.messages, 1000);
        assert_eq!((info.start_ns, info.end_ns), (1_000, 1_999));
        assert_eq!(info.channels.len(), 1);
        assert_eq!(info.channels[0].schema, "ridgeline::Test.v1");
        // An existing recording is not replaced.
        let e = FlightLogWriter::create(&path).err().unwrap();
        assert!(format!("{e:#}").contains("never replaced"), "{e:#}");
    }

    #[test]
    fn a_recording_cut_short_keeps_its_closed_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.mcap");
        let mut w = FlightLogWriter::create(&path).unwrap();
        let c = w.channel(&spec()).unwrap();
        for i in 0..100u64 {
            w.write(c, i, i, &[7u8; 64]).unwrap();
        }
        w.flush().unwrap();
        for i in 100..150u64 {
            w.write(c, i, i, &[7u8; 64]).unwrap();
        }
        // Killed: the open chunk never reaches the file.
        std::mem::forget(w);
        let full = std::fs::read(&path).unwrap();
        let info = super::info(&path).unwrap();
        assert!(!info.complete && info.cut_short.is_some(), "{info:?}");
        assert_eq!(info.messages, 100);
        // Cut anywhere, the file still reads up to its last whole chunk.
        for cut in [full.len() - 1, full.len() / 2, 9] {
            std::fs::write(&path, &full[..cut]).unwrap();
            let info = super::info(&path).unwrap();
            assert!(!info.complete);
            assert!(info.messages == 0 || info.messages == 100, "{info:?}");
        }
        std::fs::write(&path, b"not a recording").unwrap();
        let e = super::info(&path).unwrap_err().to_string();
        assert!(e.contains("not an MCAP recording"), "{e}");
    }
}
