//! The firmware as a systemd service: logs to the journal, READY=1 once
//! started, STATUS= with the mode, and WATCHDOG=1 only while the control
//! loop is ticking (a loop that stalled lets systemd's watchdog restart the
//! service). Outside systemd (no NOTIFY_SOCKET) the notifications are
//! no-ops and logs go to stderr.

use std::time::Duration;

/// Log to the journal when the process's stderr is connected to it
/// (started by systemd), to stderr otherwise, at `RUST_LOG` or info.
/// Returns which.
pub fn init_logging() -> &'static str {
    if systemd_journal_logger::connected_to_journal() {
        let installed = systemd_journal_logger::JournalLog::new().and_then(|j| {
            j.with_extra_fields(vec![("VERSION", env!("CARGO_PKG_VERSION"))])
                .install()
                .map_err(std::io::Error::other)
        });
        if installed.is_ok() {
            log::set_max_level(
                std::env::var("RUST_LOG")
                    .ok()
                    .and_then(|l| l.parse().ok())
                    .unwrap_or(log::LevelFilter::Info),
            );
            return "journal";
        }
    }
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    "stderr"
}

use crate::runtime::supervisor::Mode;

/// Tell systemd the service is up.
pub fn notify_ready(status: &str) -> std::io::Result<()> {
    sd_notify::notify(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status(status),
    ])
}

/// The mode, as `systemctl status` shows it.
pub fn notify_mode(mode: Mode, reason: Option<&str>) -> std::io::Result<()> {
    let name = mode.name();
    let text = match reason {
        Some(r) => format!("{name} ({r})"),
        None => name.to_string(),
    };
    sd_notify::notify(&[sd_notify::NotifyState::Status(&text)])
}

/// Pets systemd's watchdog for a control loop: at most every half
/// watchdog interval, and only when the loop's tick count moved since the
/// last pet.
#[derive(Debug, Clone)]
pub struct Watchdog {
    interval: Option<Duration>,
    last_ticks: u64,
}

impl Watchdog {
    /// The watchdog systemd asked for (WATCHDOG_USEC), if any.
    pub fn from_env() -> Self {
        Self {
            interval: sd_notify::watchdog_enabled(),
            last_ticks: 0,
        }
    }

    /// How often [`Self::pet`] should be called: half the interval.
    pub fn period(&self) -> Option<Duration> {
        self.interval.map(|i| i / 2)
    }

    /// Pet the watchdog if the loop ticked since the last call (`ticks`
    /// is its tick count now); returns whether it did.
    pub fn pet(&mut self, ticks: u64) -> std::io::Result<bool> {
        if self.interval.is_none() || ticks == self.last_ticks {
            return Ok(false);
        }
        self.last_ticks = ticks;
        sd_notify::notify(&[sd_notify::NotifyState::Watchdog])?;
        Ok(true)
    }
}
