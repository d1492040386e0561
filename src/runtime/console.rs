//! What the command line prints. Stdout goes through [`say!`](crate::say)
//! (or [`Stdout`]): a reader that closed it early (`ridgeline plan … | head -1`)
//! makes the command end quietly with [`StdoutClosed`], exit status 141 (128 +
//! SIGPIPE, as a tool the signal ended), never a panic. Messages to a person
//! go to stderr through [`note!`](crate::note), which never fails a command.

use std::io::Write;

/// Stdout is closed: whoever read it has gone.
#[derive(Debug, thiserror::Error)]
#[error("stdout is closed")]
pub struct StdoutClosed;

/// The exit status of a command whose stdout was closed.
pub const STDOUT_CLOSED_EXIT: u8 = 141;

fn closed(e: std::io::Error) -> std::io::Error {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::io::Error::new(std::io::ErrorKind::BrokenPipe, StdoutClosed)
    } else {
        e
    }
}

/// Stdout as a writer whose closed pipe is a [`StdoutClosed`] error.
pub struct Stdout(std::io::StdoutLock<'static>);

impl Stdout {
    pub fn lock() -> Self {
        Self(std::io::stdout().lock())
    }
}

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf).map_err(closed)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush().map_err(closed)
    }
}

/// Print to stdout (see [`say!`](crate::say)).
pub fn print(args: std::fmt::Arguments<'_>) -> anyhow::Result<()> {
    let mut out = Stdout::lock();
    out.write_fmt(args)
        .and_then(|()| out.flush())
        .map_err(|e| anyhow::Error::new(e).context("cannot write to stdout"))
}

/// Whether `e` is, or was caused by, a closed stdout.
pub fn is_stdout_closed(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.is::<StdoutClosed>()
            || c.downcast_ref::<std::io::Error>()
                .and_then(|io| io.get_ref())
                .is_some_and(|inner| inner.is::<StdoutClosed>())
    })
}

/// `println!` that returns an `anyhow::Result` instead of panicking on a
/// closed stdout.
#[macro_export]
macro_rules! say {
    () => {
        $crate::runtime::console::print(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::runtime::console::print(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` that never fails or panics (stderr closed: the line is lost).
#[macro_export]
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_closed_pipe_is_known_through_the_error_chain() {
        let io = closed(std::io::Error::from(std::io::ErrorKind::BrokenPipe));
        let e = anyhow::Error::new(io).context("printing the plan");
        assert!(is_stdout_closed(&e));
        let other = anyhow::Error::new(std::io::Error::from(std::io::ErrorKind::BrokenPipe));
        assert!(!is_stdout_closed(&other), "another pipe is another error");
    }
}
