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
    /// Where it goes once whole ([`Self::create_in_place_of`]), and
    /// whether it may replace a file there.
    target: Option<(PathBuf, bool)>,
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
            target: None,
            writer,
            channels: BTreeMap::new(),
            sequence: 0,
            metadata: Vec::new(),
        })
    }

    /// A recording that becomes `target` when it is whole
    /// ([`Self::finish`]): written beside it under a hidden name of this
    /// process's, so a command that fails leaves `target` as it was (and
    /// [`Self::abandon`] removes what it wrote). An existing `target` is
    /// refused unless `replace` (the user asked: `--force`).
    pub fn create_in_place_of(target: &Path, replace: bool) -> Result<Self> {
        refuse_existing(target, replace)?;
        let name = target.file_name().map_or_else(
            || "recording.mcap".into(),
            |n| n.to_string_lossy().into_owned(),
        );
        let partial = target.with_file_name(format!(".{name}.{}.partial", std::process::id()));
        let mut log = Self::create(&partial)?;
        log.target = Some((target.to_path_buf(), replace));
        Ok(log)
    }

    /// A recording of [`Self::create_in_place_of`] given up: what it wrote
    /// is removed.
    pub fn abandon(self) {
        let path = self.path.clone();
        drop(self);
        let _ = std::fs::remove_file(path);
    }

    /// A new file at `path` that continues this recording (a rotation):
    /// the same metadata records, a [`PART_METADATA`] record saying which
    /// part of the run it is, channels declared again on first use.
    pub fn create_next(&self, path: &Path) -> Result<Self> {
        let mut next = Self::create(path)?;
        for (name, entries) in &self.metadata {
            if name != PART_METADATA {
                next.metadata(name, entries.clone())?;
            }
        }
        let part = self
            .metadata
            .iter()
            .find(|(n, _)| n == PART_METADATA)
            .and_then(|(_, e)| e.get("part")?.parse::<u64>().ok())
            .unwrap_or(1);
        let follows = self
            .path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        next.metadata(
            PART_METADATA,
            BTreeMap::from([
                ("part".to_string(), (part + 1).to_string()),
                ("follows".to_string(), follows),
            ]),
        )?;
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

    /// End the recording: its index and summary. One of
    /// [`Self::create_in_place_of`] is then put in place (and on any
    /// failure removed): without `replace`, by a hard link, which fails if
    /// the target has come to exist meanwhile, so nothing is ever replaced
    /// that the user did not ask to.
    pub fn finish(mut self) -> Result<PathBuf> {
        let path = self.path.clone();
        let target = self.target.take();
        let finished = (|| -> Result<()> {
            self.writer
                .finish()
                .map_err(|e| anyhow!("cannot finish the recording {}: {e}", path.display()))?;
            let file = self
                .writer
                .into_inner()
                .into_inner()
                .map_err(|e| anyhow!("cannot finish the recording {}: {e}", path.display()))?;
            file.sync_all()
                .with_context(|| format!("cannot finish the recording {}", path.display()))
        })();
        let Some((target, replace)) = target else {
            return finished.map(|()| path);
        };
        let placed = finished.and_then(|()| {
            if replace {
                std::fs::rename(&path, &target)
            } else {
                std::fs::hard_link(&path, &target).and_then(|()| std::fs::remove_file(&path))
            }
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => {
                    anyhow!(
                        "{}",
                        refuse_existing(&target, false)
                            .err()
                            .map_or(String::new(), |e| e.to_string())
                    )
                }
                _ => anyhow!(
                    "cannot put {} in place as {}: {e}",
                    path.display(),
                    target.display()
                ),
            })
        });
        match placed {
            Ok(()) => Ok(target),
            Err(e) => {
                let _ = std::fs::remove_file(&path);
                Err(e)
            }
        }
    }
}

/// An existing `path` is replaced only when the user asked (`--force`).
fn refuse_existing(path: &Path, replace: bool) -> Result<()> {
    if !replace && path.exists() {
        bail!(
            "{} exists: give another name, or --force to replace it",
            path.display()
        );
    }
    Ok(())
}

/// The metadata record of a rotated recording's later files: `part` (2,
/// 3, …) and the file it `follows`. Such a file starts mid-run.
pub const PART_METADATA: &str = "ridgeline.part";

/// The metadata record of a recording `log recover` made of one cut
/// short: `cut_short`, where and why the last file it read ended early.
pub const RECOVERED_METADATA: &str = "ridgeline.recovered";

/// Where a mapped recording's messages end early: where reading stops
/// (`read` of [`read_messages`]), or that it has no summary (a firmware
/// killed just after a chunk it closed: it reads through), or where the
/// file `log recover` made it of was cut.
pub fn cut_short(file: &[u8], read: Option<String>) -> Option<String> {
    ends_early(file, read).or_else(|| {
        let recovered = read_metadata(file, RECOVERED_METADATA).ok().flatten()?;
        Some(format!(
            "made (by `log recover` or `replay --out`) of a recording cut short: {}",
            recovered.get("cut_short").map_or("?", |w| w.as_str())
        ))
    })
}

/// Every metadata record of a mapped recording, in file order (those
/// before where it breaks, if it does).
pub fn read_all_metadata(file: &[u8]) -> Result<Vec<(String, BTreeMap<String, String>)>> {
    let reader = mcap::read::LinearReader::new_with_options(
        file,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .context("not an MCAP file")?;
    let mut out = Vec::new();
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => out.push((m.name, m.metadata)),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(out)
}

/// One recording read into [`recover`]'s new one.
#[derive(Debug, Clone, Serialize)]
pub struct Recovered {
    pub file: PathBuf,
    pub messages: u64,
    /// Where it ends early (what was wrong there), if it does.
    pub cut_short: Option<String>,
}

/// Every message `inputs` hold (each read up to its last closed chunk),
/// in order, into one new complete recording `out` with its index and
/// summary, the first file's metadata records at its head: a recording
/// cut short made whole, or a rotated run's parts joined into one file.
/// The parts must be of one run (one configuration), in their order.
pub fn recover(inputs: &[PathBuf], out: &Path, replace: bool) -> Result<Vec<Recovered>> {
    if inputs.is_empty() {
        bail!("give the recordings to recover");
    }
    let maps = inputs.iter().map(|p| map(p)).collect::<Result<Vec<_>>>()?;
    let config_of = |m: &[u8]| read_metadata(m, CONFIG_METADATA).ok().flatten();
    let first_config = config_of(&maps[0]);
    for (p, m) in inputs.iter().zip(&maps).skip(1) {
        if config_of(m) != first_config {
            bail!(
                "{} is not a part of the run {} records (its configuration differs): recover each run on its own",
                p.display(),
                inputs[0].display()
            );
        }
    }
    // Each file after the first is the next part of the same run.
    let part_of = |m: &[u8]| read_metadata(m, PART_METADATA).ok().flatten();
    let number = |p: &Option<BTreeMap<String, String>>| {
        p.as_ref().map_or(Some(1), |p| {
            p.get("part").and_then(|n| n.parse::<u64>().ok())
        })
    };
    for w in inputs.iter().zip(&maps).collect::<Vec<_>>().windows(2) {
        let ((prev, prev_map), (next, next_map)) = (w[0], w[1]);
        let part = part_of(next_map);
        let name = prev.file_name().map(|n| n.to_string_lossy().into_owned());
        let follows = part.as_ref().and_then(|p| p.get("follows").cloned());
        let expected = number(&part_of(prev_map)).map(|n| n + 1);
        if part.is_none() || follows != name || number(&part) != expected {
            bail!(
                "{} is not the part of a rotated run that follows {} (its {PART_METADATA} record \
                 says {}): give one run's files, in the order they were recorded",
                next.display(),
                prev.display(),
                part.map_or("nothing: it starts a run".into(), |p| format!("{p:?}"))
            );
        }
    }
    let mut log = FlightLogWriter::create_in_place_of(out, replace)?;
    let written = (|| -> Result<Vec<Recovered>> {
        for (name, entries) in read_all_metadata(&maps[0])? {
            log.metadata(&name, entries)?;
        }
        let mut report = Vec::new();
        let mut last_start: Option<(u64, &Path)> = None;
        for (path, m) in inputs.iter().zip(&maps) {
            let mut messages = 0u64;
            let mut first = None;
            let mut failure = None;
            let cut = read_messages(m, |c, h, data| {
                if failure.is_some() {
                    return;
                }
                first.get_or_insert(h.log_time);
                let put = match log.channel_id(&c.topic) {
                    Some(id) => Ok(id),
                    None => log.channel(&c.spec()),
                }
                .and_then(|id| log.write(id, h.log_time, h.publish_time, data));
                match put {
                    Ok(()) => messages += 1,
                    Err(e) => failure = Some(e),
                }
            });
            if let Some(e) = failure {
                return Err(e);
            }
            if let (Some(t), Some((before, prev))) = (first, last_start)
                && t < before
            {
                bail!(
                    "{} begins before {}: give a run's parts in the order they were recorded",
                    path.display(),
                    prev.display()
                );
            }
            if let Some(t) = first {
                last_start = Some((t, path));
            }
            if let Some(before) = report.last().and_then(|r: &Recovered| r.cut_short.as_ref()) {
                bail!(
                    "{} is cut short ({before}), so {} does not continue it (a rotated run's \
                     parts are cut only at its last): recover each on its own",
                    report.last().map_or(path, |r| &r.file).display(),
                    path.display()
                );
            }
            report.push(Recovered {
                file: path.clone(),
                messages,
                cut_short: ends_early(m, cut),
            });
        }
        // What ends early stays said: a replay does not judge the outputs
        // whose inputs went with the cut.
        if let Some(why) = report.last().and_then(|r| r.cut_short.clone()) {
            log.metadata(
                RECOVERED_METADATA,
                BTreeMap::from([("cut_short".into(), why)]),
            )?;
        }
        Ok(report)
    })();
    match written {
        Ok(report) => {
            log.finish()?;
            Ok(report)
        }
        Err(e) => {
            log.abandon();
            Err(e)
        }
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
    /// A rotated recording's later file: its part number and the file it
    /// follows ([`PART_METADATA`]).
    pub part: Option<BTreeMap<String, String>>,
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
    cut_short = ends_early(&map, cut_short);
    let mut channels: Vec<ChannelInfo> = channels.into_values().collect();
    channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    Ok(LogInfo {
        file: path.to_path_buf(),
        bytes: map.len() as u64,
        messages,
        start_ns: if messages == 0 { 0 } else { start },
        end_ns: end,
        complete: cut_short.is_none(),
        cut_short,
        stats,
        part: read_metadata(&map, PART_METADATA).ok().flatten(),
        channels,
    })
}

/// Where a mapped recording ends early: where reading it stopped
/// (`cut`), or, read through, that it has no summary.
fn ends_early(file: &[u8], cut: Option<String>) -> Option<String> {
    let complete = mcap::read::footer(file).is_ok() && file.ends_with(mcap::MAGIC);
    cut.or_else(|| {
        (!complete).then(|| "it ends without its summary (the recorder did not finish)".into())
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
pub(crate) const MAX_CHUNK_BYTES: u64 = 256 << 20;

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
    fn a_recording_in_place_of_a_file_never_replaces_one_unasked() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("new.mcap");
        let w = FlightLogWriter::create_in_place_of(&target, false).unwrap();
        // Made meanwhile by someone else: kept, and the new one given up.
        std::fs::write(&target, b"theirs").unwrap();
        let e = w.finish().unwrap_err();
        assert!(format!("{e:#}").contains("--force"), "{e:#}");
        assert_eq!(std::fs::read(&target).unwrap(), b"theirs");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no partial left"
        );
        // Asked to replace it: replaced once whole.
        let w = FlightLogWriter::create_in_place_of(&target, true).unwrap();
        assert_eq!(
            std::fs::read(&target).unwrap(),
            b"theirs",
            "not before it is whole"
        );
        w.finish().unwrap();
        assert!(info(&target).unwrap().complete);
        // Given up: what it wrote goes, the target stays.
        FlightLogWriter::create_in_place_of(&target, true)
            .unwrap()
            .abandon();
        assert!(info(&target).unwrap().complete);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_file_killed_just_after_a_chunk_it_closed_is_cut_short() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("killed.mcap");
        let mut w = FlightLogWriter::create(&path).unwrap();
        let c = w.channel(&spec()).unwrap();
        w.write(c, 1, 1, &[0; 8]).unwrap();
        w.flush().unwrap();
        // The process ends here (SIGKILL): what was flushed is the file.
        let file = std::fs::read(&path).unwrap();
        drop(w);
        let read = read_messages(&file, |_, _, _| {});
        assert!(read.is_none(), "it reads through: {read:?}");
        assert!(cut_short(&file, read).is_some());
    }

    /// A rotated run's parts, `n` messages each at times 10·i: a, b, c.
    fn rotated(dir: &Path, n: u64) -> Vec<PathBuf> {
        let paths: Vec<PathBuf> = ["a", "b", "c"]
            .iter()
            .map(|p| dir.join(format!("{p}.mcap")))
            .collect();
        let mut w = FlightLogWriter::create(&paths[0]).unwrap();
        w.metadata(
            CONFIG_METADATA,
            BTreeMap::from([("toml".into(), "x = 1\n".into())]),
        )
        .unwrap();
        let mut t = 0;
        for (i, next) in paths.iter().enumerate() {
            if i > 0 {
                let n = w.create_next(next).unwrap();
                std::mem::replace(&mut w, n).finish().unwrap();
            }
            let c = w.channel(&spec()).unwrap();
            for _ in 0..n {
                t += 10;
                w.write(c, t, t, &t.to_le_bytes()).unwrap();
            }
        }
        w.finish().unwrap();
        paths
    }

    #[test]
    fn a_rotated_runs_later_files_say_which_part_they_are() {
        let dir = tempfile::tempdir().unwrap();
        let paths = rotated(dir.path(), 3);
        let part = |p: &Path| read_metadata(&std::fs::read(p).unwrap(), PART_METADATA).unwrap();
        assert_eq!(part(&paths[0]), None);
        let b = part(&paths[1]).unwrap();
        assert_eq!((b["part"].as_str(), b["follows"].as_str()), ("2", "a.mcap"));
        let c = part(&paths[2]).unwrap();
        assert_eq!((c["part"].as_str(), c["follows"].as_str()), ("3", "b.mcap"));
        assert_eq!(info(&paths[2]).unwrap().part, Some(c));
    }

    #[test]
    fn recover_joins_a_runs_parts_and_makes_a_cut_file_whole() {
        let dir = tempfile::tempdir().unwrap();
        let mut paths = rotated(dir.path(), 40);
        // The last part cut short after its chunk (a firmware killed before
        // it finished): what its closed chunks hold is kept.
        let last = std::fs::read(&paths[2]).unwrap();
        std::fs::write(&paths[2], &last[..last.len() / 2]).unwrap();
        let out = dir.path().join("run.mcap");
        let read = recover(&paths, &out, false).unwrap();
        assert_eq!(
            read.iter().map(|r| r.messages).collect::<Vec<_>>(),
            [40, 40, 40]
        );
        assert!(read[0].cut_short.is_none() && read[2].cut_short.is_some());
        let joined = info(&out).unwrap();
        assert!(joined.complete, "{:?}", joined.cut_short);
        assert_eq!(
            (joined.messages, joined.start_ns, joined.end_ns),
            (120, 10, 1200)
        );
        // The first part's records; it is not a later part.
        let file = std::fs::read(&out).unwrap();
        assert!(read_metadata(&file, CONFIG_METADATA).unwrap().is_some());
        assert_eq!(joined.part, None);
        // The messages in order, as they were.
        let mut times = Vec::new();
        read_messages(&file, |_, h, data| {
            assert_eq!(data, h.log_time.to_le_bytes());
            times.push(h.log_time);
        });
        assert!(times.windows(2).all(|w| w[0] < w[1]));

        // An existing output is refused, untouched; replaced when asked.
        let before = std::fs::read(&out).unwrap();
        let e = recover(&paths[..1], &out, false).unwrap_err();
        assert!(format!("{e:#}").contains("--force"), "{e:#}");
        assert_eq!(std::fs::read(&out).unwrap(), before);
        recover(&paths[..1], &out, true).unwrap();
        assert_eq!(info(&out).unwrap().messages, 40);
        // Parts out of order, with one left out, or of another run, are
        // refused and leave nothing.
        let gap = recover(
            &[paths[0].clone(), paths[2].clone()],
            &dir.path().join("x.mcap"),
            false,
        );
        assert!(format!("{:#}", gap.unwrap_err()).contains("follows"));
        paths.swap(0, 1);
        let e = recover(&paths[..2], &dir.path().join("x.mcap"), false).unwrap_err();
        assert!(format!("{e:#}").contains("in the order"), "{e:#}");
        let other = dir.path().join("other.mcap");
        let mut w = FlightLogWriter::create(&other).unwrap();
        w.metadata(
            CONFIG_METADATA,
            BTreeMap::from([("toml".into(), "x = 2\n".into())]),
        )
        .unwrap();
        w.finish().unwrap();
        let e = recover(
            &[paths[1].clone(), other],
            &dir.path().join("x.mcap"),
            false,
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("configuration differs"), "{e:#}");
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(".") || n == "x.mcap")
            .collect();
        assert!(left.is_empty(), "{left:?}");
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
