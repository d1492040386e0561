//! `ridgeline view`: the firmware's map, plan and state, or a recording,
//! served to Foxglove.

use std::path::PathBuf;

use anyhow::{Result, bail};

use super::{Context, Report};
use crate::runtime::view::ViewSummary;

/// Serve the running firmware's bus, or a recording, to Foxglove over its
/// WebSocket protocol (Foxglove: Open connection → Foxglove WebSocket →
/// ws://HOST:PORT), until Ctrl-C or SIGTERM. Live, a process of its own
/// that only subscribes: it never slows the firmware and takes no
/// commands. A recording starts paused; Foxglove's playback controls play,
/// pause, seek and set the speed.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// A recording (`run --record`, the service's flight recorder) to
    /// serve instead of the live bus.
    #[arg(value_name = "FILE.mcap", conflicts_with = "sim")]
    pub file: Option<PathBuf>,
    /// The real-time simulation's firmware (`run --sim`), not the robot's.
    #[arg(long)]
    pub sim: bool,
    /// The TCP port ([view] port, 8765; 0: any free one, said at start).
    #[arg(long)]
    pub port: Option<u16>,
    /// The address to listen on ([view] bind, 127.0.0.1: this machine
    /// only). Another, such as 0.0.0.0, shows the robot's map, plan, pose
    /// and state to whoever reaches the port.
    #[arg(long, value_name = "ADDR")]
    pub bind: Option<String>,
}

impl super::Command for Args {
    type Summary = Summary;

    fn run(self, ctx: &Context) -> Result<Summary> {
        let mut config = ctx.config.clone();
        if let Some(port) = self.port {
            config.view.port = port;
        }
        if let Some(bind) = self.bind {
            if bind.parse::<std::net::IpAddr>().is_err() {
                bail!("--bind {bind}: not an IP address (127.0.0.1, 0.0.0.0, ::1, …)");
            }
            config.view.bind = bind;
        }
        crate::runtime::stop::install()?;
        crate::runtime::stop::cooperate();
        let stop = || crate::runtime::stop::requested().is_some();
        let summary = match &self.file {
            Some(file) => crate::runtime::view::serve_file(
                &config,
                file,
                |address, r| {
                    crate::note!(
                        "serving {} ({:.1} s, {} channels) on {address} (Foxglove: Open \
                         connection, Foxglove WebSocket), paused at its start: play, pause, \
                         seek and speed are Foxglove's; Ctrl-C ends",
                        file.display(),
                        r.end_ns.saturating_sub(r.start_ns) as f64 * 1e-9,
                        r.channels
                    )
                },
                stop,
            )?,
            None => crate::runtime::view::serve_live(
                &config,
                self.sim,
                |address| {
                    crate::note!(
                        "serving the firmware's bus on {address} (Foxglove: Open connection, \
                         Foxglove WebSocket); Ctrl-C ends"
                    )
                },
                stop,
            )?,
        };
        Ok(Summary(summary))
    }
}

/// What the viewer served.
#[derive(Debug, serde::Serialize)]
#[serde(transparent)]
pub struct Summary(pub ViewSummary);

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.0;
        writeln!(
            f,
            "served on {} to {} client(s) ({} disconnected):",
            s.address, s.clients.connected, s.clients.disconnected
        )?;
        for (channel, c) in &s.served {
            let how = if c.drawn { "drawn from" } else { "from" };
            writeln!(f, "  {channel:<14} {:>7}  {how} {}", c.messages, c.from)?;
        }
        Ok(())
    }
}

impl Report for Summary {}
