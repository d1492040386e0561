//! The numeric CSV tables Ridgeline reads and writes (demonstrations, paths):
//! one header line naming the columns, then rows of finite numbers.

use std::fmt::Write as _;
use std::path::Path;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum CsvError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
    #[error("{path}: line {line}: {what}")]
    Line {
        path: String,
        line: usize,
        what: String,
    },
}

/// The header line of a table, spaces removed: for files that come in
/// more than one layout.
pub fn read_header(path: &Path) -> Result<String, CsvError> {
    let text = std::fs::read_to_string(path).map_err(|cause| CsvError::Read {
        path: path.display().to_string(),
        cause,
    })?;
    Ok(text.lines().next().unwrap_or_default().replace(' ', ""))
}

/// Read a table whose header is exactly `columns` (spaces ignored): every
/// row `N` finite numbers. Returns each row with its file line (1-based) so
/// that later checks can name the line; blank lines are skipped.
pub fn read_table<const N: usize>(
    path: &Path,
    columns: [&str; N],
) -> Result<Vec<(usize, [f64; N])>, CsvError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|cause| CsvError::Read {
        path: p.clone(),
        cause,
    })?;
    let header = columns.join(",");
    let err = |line: usize, what: String| CsvError::Line {
        path: p.clone(),
        line,
        what,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim().replace(' ', "") == header => {}
        Some((_, h)) => return Err(err(1, format!("header is '{h}', expected '{header}'"))),
        None => return Err(err(1, format!("file is empty, expected header '{header}'"))),
    }
    let mut rows = Vec::new();
    for (n, line) in lines {
        let line_no = n + 1;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != N {
            return Err(err(
                line_no,
                format!("{} fields, expected {N} ({header})", fields.len()),
            ));
        }
        let mut v = [0.0; N];
        for (i, (f, name)) in fields.iter().zip(columns).enumerate() {
            v[i] = f
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(line_no, format!("{name} = '{f}' is not a finite number")))?;
        }
        rows.push((line_no, v));
    }
    Ok(rows)
}

/// Write a table: the header, then one row per item, numbers printed with
/// enough digits to read back exactly.
pub fn write_table<const N: usize>(
    path: &Path,
    columns: [&str; N],
    rows: impl ExactSizeIterator<Item = [f64; N]>,
) -> Result<(), CsvError> {
    let mut text = String::with_capacity(rows.len() * 12 * N + 32);
    text.push_str(&columns.join(","));
    text.push('\n');
    for row in rows {
        for (i, v) in row.iter().enumerate() {
            let sep = if i + 1 == N { '\n' } else { ',' };
            write!(text, "{v}{sep}").expect("writing to a String");
        }
    }
    super::write_atomically(path, text.as_bytes()).map_err(|cause| CsvError::Write {
        path: path.display().to_string(),
        cause,
    })
}
