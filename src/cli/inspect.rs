//! `ridgeline inspect`: decode what a device sends, one JSON line per
//! message, then a summary line. Each runs until its count, its time, the
//! end of its input, or a signal (then the summary of what came, exit 130
//! or 143).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context as _, Result};
use serde::Serialize;

use super::{Context, Report, named_or};
use crate::config::Config;
use crate::files::outputs::FileUse;
use crate::runtime::console::Stdout;
use crate::runtime::stop;

/// The default output of `inspect lidar`, in the current folder.
pub const LIDAR_OUT: &str = "xyz.npy";

/// Field tools: decode what a device sends, one JSON line per message.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Inspect {
    Can(Can),
    Lidar(Lidar),
    Ins(Ins),
}

/// Chassis CAN frames (AgileX protocol V2), from a `candump -L` log or a live interface.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["candump", "iface"])))]
pub struct Can {
    /// A `candump -L` log (lines with or without the trailing R/T token).
    #[arg(long, value_name = "LOG")]
    pub candump: Option<PathBuf>,
    /// A SocketCAN interface (can0, vcan0).
    #[arg(long, value_name = "IF")]
    pub iface: Option<String>,
    /// Stop after this many frames.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    pub frames: Option<u64>,
    /// Stop after this many seconds (live interface only).
    #[arg(long, value_parser = crate::inspect::parse_seconds, allow_negative_numbers = true)]
    pub seconds: Option<std::time::Duration>,
}

/// Lidar frames (Ouster), from a capture (pcap or pcapng) or live UDP, to XYZ in an .npy.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["pcap", "udp"])))]
pub struct Lidar {
    /// The sensor's metadata JSON (GET http://SENSOR/api/v1/sensor/metadata).
    #[arg(long, value_name = "FILE")]
    pub metadata: PathBuf,
    /// A capture, pcap or pcapng (UDP to the metadata's lidar port).
    #[arg(long, value_name = "FILE")]
    pub pcap: Option<PathBuf>,
    /// Listen on this address, say 0.0.0.0:7502.
    #[arg(long, value_name = "ADDR:PORT")]
    pub udp: Option<std::net::SocketAddr>,
    /// Complete frames to write (more than the input holds: until it ends).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    pub frames: u64,
    /// Shift each row by its pixel_shift_by_row (an image-like frame).
    #[arg(long)]
    pub destagger: bool,
    /// Where to write the float32 array (frames, rows, columns, 3), metres
    /// [default: xyz.npy, not replaced without --force].
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// INS logs (SBG sbgECom), from a recording of the serial line or a live port.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["file", "serial"])))]
pub struct Ins {
    /// A file of raw bytes from the INS's serial line.
    #[arg(long, value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// A serial port (say /dev/ttyUSB0).
    #[arg(long, value_name = "DEV")]
    pub serial: Option<String>,
    /// Baud rate of the serial port (the Ellipse's default).
    #[arg(long, default_value_t = 115_200, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(
        i64::from(*ridgeline_hal::stream::BAUD_RATES.start())..=i64::from(*ridgeline_hal::stream::BAUD_RATES.end())
    ))]
    pub baud: u32,
    /// Stop after this many logs.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..), allow_negative_numbers = true)]
    pub logs: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = crate::inspect::parse_seconds, allow_negative_numbers = true)]
    pub seconds: Option<std::time::Duration>,
}

/// The summary line that ends an inspection (`{"summary": {…}}`), the
/// same with or without `--json`: the tool speaks JSON lines.
#[derive(Debug, Serialize)]
#[serde(transparent)]
pub struct Summary(pub serde_json::Value);

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}", self.0)
    }
}

impl Report for Summary {
    /// A signal ended it: exit 130 or 143, after the summary.
    fn verdict(&self) -> Result<()> {
        stop::check(|| "the summary is of what came before".into())?;
        Ok(())
    }
}

/// A live source runs until a signal, so one ends it with a summary.
fn stop_on_signal() -> Result<()> {
    stop::install()?;
    stop::cooperate();
    Ok(())
}

impl super::Command for Can {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(f.input_opt("--candump", self.candump.as_deref()))
    }

    fn run(self, _ctx: &Context) -> Result<Summary> {
        // A log is read as fast as it can be written: buffered (a live
        // bus is printed line by line, as it comes).
        let summary = match (self.candump, self.iface) {
            (Some(log), _) => {
                let mut out = std::io::BufWriter::with_capacity(1 << 16, Stdout::lock());
                let s = crate::inspect::inspect_candump(&log, self.frames, &mut out)?;
                out.flush()?;
                s
            }
            (None, Some(iface)) => {
                stop_on_signal()?;
                let mut bus = ridgeline_hal::socketcan_bus::SocketCanBus::open(&iface)?;
                crate::inspect::inspect_bus(
                    &mut bus,
                    self.frames,
                    self.seconds,
                    &mut Stdout::lock(),
                )?
            }
            (None, None) => anyhow::bail!("give --candump LOG or --iface IF"),
        };
        Ok(Summary(serde_json::json!({
            "summary": {
                "frames": summary.frames,
                "unknown_ids": summary.unknown,
                "malformed": summary.malformed,
                "bad_lines": summary.bad_lines,
            }
        })))
    }
}

impl super::Command for Lidar {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        let (out, named) = named_or(&self.out, LIDAR_OUT);
        Ok(f.input("--metadata", &self.metadata)
            .input_opt("--pcap", self.pcap.as_deref())
            .output_named("--out", &out, named))
    }

    fn run(self, _ctx: &Context) -> Result<Summary> {
        stop_on_signal()?;
        let (out, _) = named_or(&self.out, LIDAR_OUT);
        let text = std::fs::read_to_string(&self.metadata)
            .with_context(|| format!("{}: cannot read", self.metadata.display()))?;
        let meta = ridgeline_hal::ouster::Metadata::parse(&text)
            .with_context(|| format!("{}", self.metadata.display()))?;
        let port = meta.udp_port_lidar;
        let mut lines = Stdout::lock();
        let (frames, destagger) = (self.frames, self.destagger);
        let summary = match (self.pcap, self.udp) {
            (Some(path), _) => {
                let f = std::fs::File::open(&path)
                    .with_context(|| format!("{}: cannot open", path.display()))?;
                let reader = ridgeline_hal::pcap::PcapReader::new(
                    &path.display().to_string(),
                    std::io::BufReader::new(f),
                    port,
                )?;
                let mut source = ridgeline_hal::udp::CaptureSource::new(reader);
                crate::inspect::inspect_lidar(
                    meta,
                    &mut source,
                    frames,
                    destagger,
                    &out,
                    &mut lines,
                )?
            }
            (None, Some(addr)) => {
                let mut source = ridgeline_hal::udp::UdpSource::bind(addr, 16 << 20)?;
                crate::inspect::inspect_lidar(
                    meta,
                    &mut source,
                    frames,
                    destagger,
                    &out,
                    &mut lines,
                )?
            }
            (None, None) => anyhow::bail!("give --pcap FILE or --udp ADDR:PORT"),
        };
        Ok(Summary(summary))
    }
}

impl super::Command for Ins {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(f.input_opt("--file", self.file.as_deref()))
    }

    fn run(self, _ctx: &Context) -> Result<Summary> {
        stop_on_signal()?;
        let mut out = Stdout::lock();
        let summary = match (self.file, self.serial) {
            (Some(path), _) => {
                let file = ridgeline_hal::stream::FileStream::open(&path)?;
                crate::inspect::inspect_ins(file, self.logs, self.seconds, &mut out)?
            }
            (None, Some(dev)) => {
                let port = ridgeline_hal::stream::SerialStream::open(&dev, self.baud)?;
                crate::inspect::inspect_ins(port, self.logs, self.seconds, &mut out)?
            }
            (None, None) => anyhow::bail!("give --file FILE or --serial DEV"),
        };
        Ok(Summary(summary))
    }
}
