//! File formats a person hands to Ridgeline or gets back from it (docs/file-formats.md).

pub mod csv;
pub mod dem;
pub mod demo;
pub mod npy;
pub mod path;
pub mod poses;
pub mod recording;

use std::io::Write as _;
use std::path::Path;

/// Write `bytes` to `path` so that a crash or power loss leaves the old
/// file or the new one, never half of either: a temporary file beside it,
/// fsync, rename over it, fsync of the folder.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other("no file name"))?;
    let tmp = path.with_file_name(format!(".{}.tmp", name.to_string_lossy()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// fsync a file written before (its data on the disk).
pub fn sync_file(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(path)?.sync_all()
}

/// fsync a folder: the names created or renamed in it are on the disk.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    std::fs::File::open(dir)?.sync_all()
}
