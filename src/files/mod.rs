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
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

/// A file written bit by bit that replaces `path` only when committed,
/// as [`write_atomically`] does for bytes in memory: until then it is a
/// temporary file beside `path` (removed if dropped uncommitted), and
/// `path`, if it exists, is untouched.
#[derive(Debug)]
pub struct AtomicFile {
    file: std::fs::File,
    tmp: std::path::PathBuf,
    path: std::path::PathBuf,
    committed: bool,
}

impl AtomicFile {
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let name = path
            .file_name()
            .ok_or_else(|| std::io::Error::other("no file name"))?;
        let tmp = path.with_file_name(format!(".{}.tmp", name.to_string_lossy()));
        Ok(Self {
            file: std::fs::File::create(&tmp)?,
            tmp,
            path: path.to_path_buf(),
            committed: false,
        })
    }

    /// The temporary file (to seek in and rewrite what was written).
    pub fn file(&mut self) -> &mut std::fs::File {
        &mut self.file
    }

    /// fsync, rename over `path`, fsync of the folder.
    pub fn commit(mut self) -> std::io::Result<()> {
        self.file.sync_all()?;
        std::fs::rename(&self.tmp, &self.path)?;
        self.committed = true;
        sync_dir(self.path.parent().unwrap_or(Path::new(".")))
    }
}

impl std::io::Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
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
