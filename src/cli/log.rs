//! `ridgeline log`: what a flight recording holds.

use std::path::PathBuf;

use anyhow::Result;

use super::{Context, Report};
use crate::files::flight_log::{self, LogInfo};
use crate::files::outputs::FileUse;

/// Flight recordings (MCAP, from `run --record` or the service's
/// [recorder]).
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Log {
    Info(Info),
    Export(Export),
    Recover(Recover),
}

/// Make a recording whole: every message the files hold (a file cut short,
/// by a firmware killed or a power cut, read up to its last closed chunk),
/// in order, into one new recording with its index and summary. Given a
/// rotated run's files in order (the service's folder), they are joined
/// into one, which replays from the run's start.
#[derive(Debug, Clone, clap::Args)]
pub struct Recover {
    /// The recording, or a run's files in the order they were recorded.
    #[arg(value_name = "FILE.mcap", required = true)]
    pub files: Vec<PathBuf>,
    /// The new recording (an existing file is replaced only with --force).
    #[arg(long, value_name = "NEW.mcap")]
    pub out: PathBuf,
}

/// What `log recover` wrote.
#[derive(Debug, serde::Serialize)]
pub struct RecoveredSummary {
    pub read: Vec<flight_log::Recovered>,
    pub messages: u64,
    pub files: Vec<PathBuf>,
}

impl super::Command for Recover {
    type Summary = RecoveredSummary;

    fn files(&self, f: FileUse, _config: &crate::config::Config) -> Result<FileUse> {
        Ok(self
            .files
            .iter()
            .fold(f, |f, p| f.input("FILE", p))
            .output("--out", &self.out))
    }

    fn run(self, ctx: &Context) -> Result<RecoveredSummary> {
        let read = flight_log::recover(&self.files, &self.out, ctx.force)?;
        Ok(RecoveredSummary {
            messages: read.iter().map(|r| r.messages).sum(),
            read,
            files: vec![self.out],
        })
    }
}

impl std::fmt::Display for RecoveredSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for r in &self.read {
            writeln!(
                f,
                "{}: {} messages{}",
                r.file.display(),
                r.messages,
                r.cut_short
                    .as_deref()
                    .map_or(" (complete)".to_string(), |w| format!("; cut short: {w}"))
            )?;
        }
        writeln!(f, "{} messages in all", self.messages)?;
        super::fmt_wrote(f, &self.files)
    }
}

impl Report for RecoveredSummary {}

/// What people plot, as CSV: the wheel commands, the INS's poses, or the
/// control loop's timings and the watchdogs' ages, each row with its
/// receive time and stamp (ns, the firmware's monotonic clock).
#[derive(Debug, Clone, clap::Args)]
pub struct Export {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Which: commands (/bus/chassis/command), poses (/bus/ins/pose),
    /// status (/bus/status) or plans (/bus/planner/event).
    #[arg(long, value_parser = parse_export)]
    pub channel: crate::runtime::flight::Export,
    /// The CSV written.
    #[arg(long, value_name = "FILE.csv")]
    pub out: PathBuf,
}

fn parse_export(s: &str) -> Result<crate::runtime::flight::Export, String> {
    use crate::runtime::flight::Export;
    Export::ALL
        .into_iter()
        .find(|e| e.name() == s || e.topic() == s)
        .ok_or_else(|| {
            let names: Vec<&str> = Export::ALL.iter().map(|e| e.name()).collect();
            format!("not a channel to export: give one of {}", names.join(", "))
        })
}

/// What `log export` wrote.
#[derive(Debug, serde::Serialize)]
pub struct Exported {
    pub channel: crate::runtime::flight::Export,
    #[serde(flatten)]
    pub written: crate::runtime::flight::Exported,
    pub files: Vec<PathBuf>,
}

impl super::Command for Export {
    type Summary = Exported;

    fn files(&self, f: FileUse, _config: &crate::config::Config) -> Result<FileUse> {
        Ok(f.input("FILE", &self.file).output("--out", &self.out))
    }

    fn run(self, _ctx: &Context) -> Result<Exported> {
        let written = crate::runtime::flight::export(&self.file, self.channel, &self.out)?;
        Ok(Exported {
            channel: self.channel,
            written,
            files: vec![self.out],
        })
    }
}

impl std::fmt::Display for Exported {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} rows of {} ({}){}{}",
            self.written.rows,
            self.channel.name(),
            self.channel.topic(),
            if self.written.skipped > 0 {
                format!(
                    ", {} messages of another size skipped",
                    self.written.skipped
                )
            } else {
                String::new()
            },
            self.written
                .cut_short
                .as_deref()
                .map_or(String::new(), |w| format!(
                    "; the recording is cut short: {w}"
                ))
        )?;
        super::fmt_wrote(f, &self.files)
    }
}

impl Report for Exported {}

/// What a recording holds: its channels, their message counts and time
/// spans, the recorder's drops, and whether it ends cleanly or was cut
/// short (a firmware killed: everything up to its last closed chunk is
/// read).
#[derive(Debug, Clone, clap::Args)]
pub struct Info {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
}

impl super::Command for Info {
    type Summary = LogInfo;

    fn files(&self, f: FileUse, _config: &crate::config::Config) -> Result<FileUse> {
        Ok(f.input("FILE", &self.file))
    }

    fn run(self, _ctx: &Context) -> Result<LogInfo> {
        flight_log::info(&self.file)
    }
}

impl std::fmt::Display for LogInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let span_s = self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9;
        writeln!(
            f,
            "{}: {} messages on {} channels over {span_s:.1} s, {:.1} MiB",
            self.file.display(),
            self.messages,
            self.channels.len(),
            self.bytes as f64 / (1 << 20) as f64
        )?;
        for c in &self.channels {
            writeln!(
                f,
                "  {:<24} {:>8}  {:<32} {:.1} s",
                c.topic,
                c.messages,
                c.schema,
                c.last_ns.saturating_sub(c.first_ns) as f64 * 1e-9
            )?;
        }
        match &self.stats {
            Some(s) => writeln!(
                f,
                "recorder: {} messages taken, {} dropped{}",
                s.received,
                s.dropped,
                if s.dropped_by_topic.is_empty() {
                    String::new()
                } else {
                    format!(" ({:?})", s.dropped_by_topic)
                }
            )?,
            None => writeln!(f, "recorder: no counters in the file")?,
        }
        if let Some(part) = &self.part {
            let get = |k: &str| part.get(k).map_or("?", |v| v.as_str());
            writeln!(
                f,
                "starts: mid-run, part {} of a rotated recording (follows {}; `log recover` \
                 joins a run's parts)",
                get("part"),
                get("follows")
            )?;
        }
        match &self.cut_short {
            None => writeln!(f, "ends: complete (summary and index)"),
            Some(why) => writeln!(
                f,
                "ends: cut short, read up to its last whole chunk ({why}; `log recover` makes \
                 it whole)"
            ),
        }
    }
}

impl Report for LogInfo {}
