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

use anyhow::{Context, Result, anyhow, bail};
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
    /// Its metadata records, which a file that continues it repeats.
    metadata: Vec<(String, BTreeMap<String, String>)>,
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
            metadata: Vec::new(),
        })
    }

    /// A new file at `path` that continues this recording (a rotation):
    /// the same metadata records, channels declared again on first use.
    pub fn create_next(&self, path: &Path) -> Result<Self> {
        let mut next = Self::create(path)?;
        for (name, entries) in &self.metadata {
            next.metadata(name, entries.clone())?;
        }
        Ok(next)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A metadata record: `name` with its entries (the configuration a run
    /// used, [`CONFIG_METADATA`]).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: name.to_string(),
                metadata: entries.clone(),
            })
            .with_context(|| format!("cannot write to the recording {}", self.path.display()))?;
        self.metadata.push((name.to_string(), entries));
        Ok(())
    }

    /// The channel on `topic`, if it has been added.
    pub fn channel_id(&self, topic: &str) -> Option<u16> {
        self.channels.get(topic).copied()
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
    let map = map(path)?;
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
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let (mut messages, mut start, mut end) = (0u64, u64::MAX, 0u64);
    let mut stats = None;
    let mut cut_short = read_messages(&map, |c, header, data| {
        messages += 1;
        start = start.min(header.log_time);
        end = end.max(header.log_time);
        let info = channels
            .entry(header.channel_id)
            .or_insert_with(|| ChannelInfo {
                topic: c.topic.clone(),
                schema: c.schema.clone(),
                encoding: c.encoding.clone(),
                messages: 0,
                first_ns: header.log_time,
                last_ns: header.log_time,
            });
        info.messages += 1;
        info.first_ns = info.first_ns.min(header.log_time);
        info.last_ns = info.last_ns.max(header.log_time);
        if c.topic == STATS_TOPIC
            && let Ok(s) = serde_json::from_slice::<RecorderStats>(data)
        {
            stats = Some(s);
        }
    });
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

/// A recording mapped for reading (not read into memory whole).
pub fn map(path: &Path) -> Result<memmap2::Mmap> {
    let file = File::open(path)
        .with_context(|| format!("cannot open the recording {}", path.display()))?;
    // SAFETY: the map is only read; a recording still being written grows
    // at its end, past what was mapped.
    unsafe { memmap2::Mmap::map(&file) }
        .with_context(|| format!("cannot map the recording {}", path.display()))
}

/// The metadata record of a recording that holds the firmware's
/// configuration, as TOML under the key `toml`.
pub const CONFIG_METADATA: &str = "ridgeline.config";

/// The first metadata record named `name` of a mapped recording: None if
/// it has none, an error saying why if the file cannot be read that far.
pub fn read_metadata(file: &[u8], name: &str) -> Result<Option<BTreeMap<String, String>>> {
    let reader = mcap::read::LinearReader::new_with_options(
        file,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .context("not an MCAP file")?;
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == name => {
                return Ok(Some(m.metadata));
            }
            Ok(_) => {}
            Err(e) => bail!("it ends or breaks before its {name} record: {e}"),
        }
    }
    Ok(None)
}

/// A chunk claiming more than this uncompressed is corrupt (the recorder's
/// are 4 MiB and one message): refused before anything is allocated for it.
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// A channel as [`read_messages`] hands it over.
#[derive(Debug, Clone)]
pub struct ChannelMeta {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    /// The schema's encoding and data (a Foxglove schema's descriptor).
    pub schema_encoding: String,
    pub schema_data: Vec<u8>,
}

impl ChannelMeta {
    /// The channel declared again in another recording.
    pub fn spec(&self) -> ChannelSpec {
        ChannelSpec {
            topic: self.topic.clone(),
            schema_name: self.schema.clone(),
            schema_encoding: self.schema_encoding.clone(),
            schema_data: self.schema_data.clone(),
            message_encoding: self.encoding.clone(),
        }
    }
}

/// Every message of a mapped recording, in file order, to `each`, up to
/// its end or the first record that cannot be read; returns what stopped
/// it there (None: the data section read to its end). A chunk is
/// decompressed only if it claims at most [`MAX_CHUNK_BYTES`], so memory
/// stays within the file's own size (a record is copied whole) and that,
/// whatever the file says.
pub fn read_messages(
    file: &[u8],
    mut each: impl FnMut(&ChannelMeta, &mcap::records::MessageHeader, &[u8]),
) -> Option<String> {
    use mcap::records::Record;
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, ChannelMeta> = BTreeMap::new();
    let reader = match mcap::read::LinearReader::new_with_options(
        file,
        mcap::read::Options::IgnoreEndMagic.into(),
    ) {
        Ok(r) => r,
        Err(e) => return Some(e.to_string()),
    };
    // A record inside a chunk or at the top level.
    let mut take = |r: Record<'_>| -> Option<String> {
        match r {
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                let (schema, schema_encoding, schema_data) =
                    schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let meta = ChannelMeta {
                    topic: c.topic,
                    schema,
                    encoding: c.message_encoding,
                    schema_encoding,
                    schema_data,
                };
                channels.insert(c.id, meta);
            }
            Record::Message { header, data } => match channels.get(&header.channel_id) {
                Some(c) => each(c, &header, &data),
                None => {
                    return Some(format!(
                        "a message on channel {} before that channel was declared",
                        header.channel_id
                    ));
                }
            },
            _ => {}
        }
        None
    };
    for record in reader {
        let record = match record {
            Ok(r) => r,
            Err(e) => return Some(e.to_string()),
        };
        if let Record::Chunk { header, data } = record {
            if header.uncompressed_size > MAX_CHUNK_BYTES {
                return Some(format!(
                    "a chunk claims {} bytes uncompressed, more than any the recorder writes: \
                     the file is corrupt there",
                    header.uncompressed_size
                ));
            }
            let inner = match mcap::read::ChunkReader::new(header, &data) {
                Ok(r) => r,
                Err(e) => return Some(e.to_string()),
            };
            for r in inner {
                match r {
                    Ok(r) => {
                        if let Some(why) = take(r) {
                            return Some(why);
                        }
                    }
                    Err(e) => return Some(e.to_string()),
                }
            }
        } else if let Record::DataEnd(_) = record {
            return None;
        } else if let Some(why) = take(record) {
            return Some(why);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ChannelSpec {
        ChannelSpec::pod("/bus/test", "ridgeline::Test.v1", 8)
    }

    #[test]
    fn metadata_reads_back_and_a_continuing_file_repeats_it() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        let mut w = FlightLogWriter::create(&a).unwrap();
        let entries = BTreeMap::from([("toml".to_string(), "[planner]\n".to_string())]);
        w.metadata(CONFIG_METADATA, entries.clone()).unwrap();
        let c = w.channel(&spec()).unwrap();
        w.write(c, 1, 1, &[0; 8]).unwrap();
        let next = w.create_next(&b).unwrap();
        w.finish().unwrap();
        next.finish().unwrap();
        for path in [&a, &b] {
            let file = std::fs::read(path).unwrap();
            assert_eq!(
                read_metadata(&file, CONFIG_METADATA).unwrap(),
                Some(entries.clone())
            );
            assert_eq!(read_metadata(&file, "other").unwrap(), None);
        }
        // A file that breaks before its record says so.
        let file = std::fs::read(&a).unwrap();
        assert!(read_metadata(&file[..30], CONFIG_METADATA).is_err());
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
        // A chunk that claims a huge size is refused, not allocated.
        let mut corrupt = full.clone();
        let header_len = u64::from_le_bytes(corrupt[9..17].try_into().unwrap()) as usize;
        let chunk = 17 + header_len;
        assert_eq!(
            corrupt[chunk], 0x06,
            "the first record after the header is a chunk"
        );
        let size_at = chunk + 1 + 8 + 16;
        corrupt[size_at..size_at + 8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        std::fs::write(&path, &corrupt).unwrap();
        let info = super::info(&path).unwrap();
        assert_eq!(info.messages, 0);
        assert!(
            info.cut_short.as_ref().unwrap().contains("corrupt"),
            "{info:?}"
        );
        std::fs::write(&path, b"not a recording").unwrap();
        let e = super::info(&path).unwrap_err().to_string();
        assert!(e.contains("not an MCAP recording"), "{e}");
    }
}
