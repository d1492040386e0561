//! Shortest Reeds-Shepp paths for queries read from standard input, for
//! cross-checks against other implementations.
//!
//! Each line is `x0 y0 yaw0 x1 y1 yaw1 radius` (metres, radians, whitespace
//! separated); blank lines and lines starting with `#` are skipped. Prints
//! `length word` per query, e.g. `3.570796327 L+S+`. A malformed line is
//! reported on standard error with its line number and the run goes on; the
//! exit code is then 1.
//!
//! ```text
//! echo "0 0 0 0 0 3.141592653589793 1" | cargo run --release --example reeds_shepp
//! ```

use ridgeline::plan::Pose;
use ridgeline::plan::reeds_shepp;
use std::io::{self, BufRead, BufWriter, Write};
use std::process::ExitCode;

const FIELDS: [&str; 7] = ["x0", "y0", "yaw0", "x1", "y1", "yaw1", "radius"];

/// The seven numbers of one query line, or what is wrong with it.
fn parse(line: &str) -> Result<[f64; 7], String> {
    let mut values = [0.0; 7];
    let mut words = line.split_whitespace();
    for (i, name) in FIELDS.iter().enumerate() {
        let word = words
            .next()
            .ok_or_else(|| format!("expected 7 numbers, got {i} (missing {name})"))?;
        let v: f64 = word
            .parse()
            .map_err(|_| format!("{name} is not a number: {word:?}"))?;
        if !v.is_finite() {
            return Err(format!("{name} is not finite: {word:?}"));
        }
        values[i] = v;
    }
    if let Some(extra) = words.next() {
        return Err(format!("expected 7 numbers, found more (from {extra:?})"));
    }
    if values[6] <= 0.0 {
        return Err(format!("radius must be positive, got {}", values[6]));
    }
    Ok(values)
}

fn main() -> ExitCode {
    let stdin = io::stdin();
    let stdout = io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    let mut bad = 0usize;
    for (index, line) in stdin.lock().lines().enumerate() {
        let number = index + 1;
        let line = match line {
            Ok(line) => line,
            Err(e) => {
                eprintln!("line {number}: cannot read: {e}");
                bad += 1;
                break;
            }
        };
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let v = match parse(trimmed) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("line {number}: {e}");
                bad += 1;
                continue;
            }
        };
        let start = Pose::new(v[0], v[1], v[2]);
        let goal = Pose::new(v[3], v[4], v[5]);
        match reeds_shepp::shortest(start, goal, v[6]) {
            Some(path) => {
                if writeln!(out, "{:.9} {}", path.length_m(), path.word()).is_err() {
                    return ExitCode::FAILURE;
                }
            }
            None => {
                eprintln!("line {number}: no path (goal too many turning radii away)");
                bad += 1;
            }
        }
    }
    if out.flush().is_err() {
        return ExitCode::FAILURE;
    }
    if bad > 0 {
        eprintln!("{bad} bad line(s)");
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
