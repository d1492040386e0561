//! How a long command ends on SIGINT (Ctrl-C) or SIGTERM: the one place
//! that knows a stop was requested.
//!
//! [`install`] takes both signals for the process. Until the command calls
//! [`cooperate`] a signal ends the process at once, after removing the
//! temporaries of the files being written ([`crate::files::abandon_temporaries`]:
//! every file is whole or as it was) and running the [`on_exit`] clean-ups:
//! right for commands that only compute (train, eval, map), whatever they
//! are doing. After [`cooperate`] the first signal only sets the request
//! ([`requested`]), which the command polls to stop the way it must (a
//! run's safe stop, its summary written); a second signal ends the process
//! at once as above.
//!
//! Either way the exit status is 128 + the signal: 130 for SIGINT, 143 for
//! SIGTERM ([`Signal::exit_code`]).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use anyhow::{Context, Result};

/// A signal that asks the process to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signal(pub i32);

impl Signal {
    pub fn name(self) -> &'static str {
        match self.0 {
            libc::SIGINT => "SIGINT",
            libc::SIGTERM => "SIGTERM",
            _ => "a signal",
        }
    }

    /// The shell's convention for a process ended by the signal.
    pub fn exit_code(self) -> u8 {
        (128 + self.0).clamp(0, 255) as u8
    }
}

/// A command that stopped because a signal asked it to (after its safe
/// stop and its summary, for one that cooperates).
#[derive(Debug, thiserror::Error)]
#[error("interrupted by {}: {what}", .signal.name())]
pub struct Interrupted {
    pub signal: Signal,
    /// What was done about it.
    pub what: String,
}

/// The first signal received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// Set with [`SIGNAL`], for loops that poll a flag.
static REQUESTED: AtomicBool = AtomicBool::new(false);
static COOPERATIVE: AtomicBool = AtomicBool::new(false);
static INSTALLED: Mutex<bool> = Mutex::new(false);
/// A clean-up, by the id of its [`OnExit`].
type Cleanup = (u64, Box<dyn Fn() + Send>);
/// Clean-ups to run before the process ends at once on a signal.
static CLEANUPS: Mutex<Vec<Cleanup>> = Mutex::new(Vec::new());

/// Take SIGINT and SIGTERM for this process (once; later calls do
/// nothing). Until [`cooperate`], a signal ends the process at once.
pub fn install() -> Result<()> {
    let mut installed = INSTALLED.lock().unwrap_or_else(|p| p.into_inner());
    if *installed {
        return Ok(());
    }
    let mut signals = signal_hook::iterator::Signals::new([libc::SIGINT, libc::SIGTERM])
        .context("cannot take SIGINT and SIGTERM")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            for s in signals.forever() {
                let first = SIGNAL
                    .compare_exchange(0, s, Ordering::SeqCst, Ordering::SeqCst)
                    .is_ok();
                let signal = Signal(s);
                REQUESTED.store(true, Ordering::SeqCst);
                if first && COOPERATIVE.load(Ordering::SeqCst) {
                    log::warn!(
                        "{}: stopping safely (a second signal ends the process at once)",
                        signal.name()
                    );
                    continue;
                }
                exit_now(signal);
            }
        })
        .context("cannot start the signal thread")?;
    // This thread, and every thread it starts from now on, blocks the two
    // signals: they come to the signal thread alone, and no blocking call
    // elsewhere (a serial port's poll, say) is cut short with EINTR.
    // SAFETY: a signal set built by sigemptyset/sigaddset, for this thread.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
    *installed = true;
    Ok(())
}

/// End the process on `signal` at once: no temporary left, the clean-ups run.
fn exit_now(signal: Signal) -> ! {
    // Held to the end: no file is committed after its temporary went.
    let _files = crate::files::abandon_temporaries();
    let cleanups = CLEANUPS.lock().unwrap_or_else(|p| p.into_inner());
    for (_, f) in cleanups.iter() {
        f();
    }
    crate::note!(
        "interrupted by {}: ended at once (files finished before are whole; none is half-written)",
        signal.name()
    );
    std::process::exit(signal.exit_code().into())
}

/// From now on the command stops itself on the first signal: it polls
/// [`requested`].
pub fn cooperate() {
    COOPERATIVE.store(true, Ordering::SeqCst);
    // A signal that came before, while the process would have ended at
    // once, and found it still running: the command sees it at its first poll.
}

/// The signal that asked the process to stop, if one did.
pub fn requested() -> Option<Signal> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(Signal(s)),
    }
}

/// [`requested`] as a flag (set once a signal came), for a loop that
/// polls one.
pub fn flag() -> &'static AtomicBool {
    &REQUESTED
}

/// `Err(Interrupted)` saying `what` was done about it, if a signal asked
/// to stop.
pub fn check(what: impl FnOnce() -> String) -> Result<(), Interrupted> {
    match requested() {
        Some(signal) => Err(Interrupted {
            signal,
            what: what(),
        }),
        None => Ok(()),
    }
}

/// A clean-up registered with [`on_exit`]; dropped, it is no longer run.
pub struct OnExit(u64);

/// Run `f` if the process ends at once on a signal (removing shared
/// memory, say), until the returned guard is dropped.
pub fn on_exit(f: impl Fn() + Send + 'static) -> OnExit {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let id = NEXT.fetch_add(1, Ordering::Relaxed);
    CLEANUPS
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .push((id, Box::new(f)));
    OnExit(id)
}

impl Drop for OnExit {
    fn drop(&mut self) {
        CLEANUPS
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .retain(|(id, _)| *id != self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_follow_the_shell() {
        assert_eq!(Signal(libc::SIGINT).exit_code(), 130);
        assert_eq!(Signal(libc::SIGTERM).exit_code(), 143);
        let e = Interrupted {
            signal: Signal(libc::SIGTERM),
            what: "the robot stopped".into(),
        };
        assert_eq!(e.to_string(), "interrupted by SIGTERM: the robot stopped");
    }
}
