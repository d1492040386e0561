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
}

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
        match &self.cut_short {
            None => writeln!(f, "ends: complete (summary and index)"),
            Some(why) => writeln!(
                f,
                "ends: cut short, read up to its last whole chunk ({why})"
            ),
        }
    }
}

impl Report for LogInfo {}
