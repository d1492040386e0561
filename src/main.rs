//! The `ridgeline` command line: parse, run the command ([`ridgeline::cli`]),
//! and map its outcome to an exit status.

use std::process::ExitCode;

use clap::Parser;
use ridgeline::cli::{self, Cli};
use ridgeline::note;
use ridgeline::runtime::console::{STDOUT_CLOSED_EXIT, is_stdout_closed};
use ridgeline::runtime::stop;

/// Exit status 1 for an error; 128 + the signal for a command a signal
/// stopped (130 SIGINT, 143 SIGTERM); 141 (128 + SIGPIPE) for one whose
/// stdout was closed by its reader, quietly.
fn main() -> ExitCode {
    ridgeline::runtime::service::init_logging();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // Help, the version, or a usage error: clap's text and status,
        // or quietly 141 if stdout is closed.
        Err(e) => {
            return match e.print() {
                Err(io) if io.kind() == std::io::ErrorKind::BrokenPipe => {
                    ExitCode::from(STDOUT_CLOSED_EXIT)
                }
                _ => ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(2)),
            };
        }
    };
    match cli::execute(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_stdout_closed(&e) => ExitCode::from(STDOUT_CLOSED_EXIT),
        Err(e) => match e.downcast_ref::<stop::Interrupted>() {
            Some(i) => {
                note!("{i}");
                ExitCode::from(i.signal.exit_code())
            }
            None => {
                note!("error: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}
