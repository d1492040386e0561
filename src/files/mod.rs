//! File formats a person hands to Ridgeline or gets back from it
//! (docs/file-formats.md), and the one way every file is written
//! ([`AtomicFile`]).

pub mod csv;
pub mod dem;
pub mod demo;
pub mod flight_log;
pub mod npy;
pub mod outputs;
pub mod path;
pub mod poses;
pub mod recording;

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

/// The temporaries of the [`AtomicFile`]s under way in this process, so
/// that a process ending on a signal can remove them
/// ([`abandon_temporaries`]).
static TEMPORARIES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn temporaries() -> MutexGuard<'static, Vec<PathBuf>> {
    TEMPORARIES.lock().unwrap_or_else(|p| p.into_inner())
}

/// A file being written so that a crash, a power loss or an error leaves
/// the old file or the new one, never half of either: the bytes go to a
/// temporary beside it (`.NAME.PID-N.tmp`, the same folder, so the same
/// file system); [`commit`](Self::commit) fsyncs it, renames it over the
/// file and fsyncs the folder. Dropped without a commit (an error on the
/// way), the temporary is removed and the file is as it was.
///
/// A symlink is written through: the file it points to is replaced.
#[derive(Debug)]
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<std::fs::File>>,
}

impl AtomicFile {
    /// Begin writing `path` (its folder must exist).
    pub fn create(path: &Path) -> std::io::Result<Self> {
        static SERIAL: AtomicU64 = AtomicU64::new(0);
        // Through a symlink to the file it names (a dangling one is replaced).
        let path = match std::fs::symlink_metadata(path) {
            Ok(m) if m.file_type().is_symlink() => {
                std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
            }
            _ => path.to_path_buf(),
        };
        let name = path
            .file_name()
            .ok_or_else(|| std::io::Error::other("no file name"))?;
        let tmp = path.with_file_name(format!(
            ".{}.{}-{}.tmp",
            name.to_string_lossy(),
            std::process::id(),
            SERIAL.fetch_add(1, Ordering::Relaxed)
        ));
        let file = {
            let mut list = temporaries();
            let file = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&tmp)?;
            list.push(tmp.clone());
            file
        };
        // A replaced file keeps its permissions.
        if let Ok(m) = std::fs::metadata(&path) {
            let _ = file.set_permissions(m.permissions());
        }
        Ok(Self {
            path,
            tmp,
            out: Some(BufWriter::new(file)),
        })
    }

    /// The file written (a symlink's target).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The temporary file, what was written so far flushed into it (to
    /// seek in and rewrite what was written; writes go on from where it
    /// is left).
    pub fn file(&mut self) -> std::io::Result<&mut std::fs::File> {
        let out = self.out.as_mut().expect("until commit");
        out.flush()?;
        Ok(out.get_mut())
    }

    /// Finish: the bytes on the disk under the file's name.
    pub fn commit(mut self) -> std::io::Result<()> {
        let out = self.out.take().expect("only commit takes it");
        let file = out.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        {
            // Under the list's lock: a process ending on a signal removes
            // the temporaries holding it, so this rename is done or never.
            let mut list = temporaries();
            std::fs::rename(&self.tmp, &self.path)?;
            list.retain(|t| t != &self.tmp);
        }
        sync_dir(self.path.parent().unwrap_or(Path::new(".")))
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.out.as_mut().expect("until commit").write(buf)
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.out.as_mut().expect("until commit").write_all(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.as_mut().expect("until commit").flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        let mut list = temporaries();
        if list.iter().any(|t| t == &self.tmp) {
            drop(self.out.take());
            let _ = std::fs::remove_file(&self.tmp);
            list.retain(|t| t != &self.tmp);
        }
    }
}

/// Write `bytes` to `path` through an [`AtomicFile`].
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

/// Write `path` through an [`AtomicFile`] with `fill`; an error from it
/// leaves the file as it was and no temporary.
pub fn write_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    fill(&mut file)?;
    file.commit()
}

/// `value` as pretty JSON with a final newline, through an [`AtomicFile`].
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    write_with(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(std::io::Error::other)?;
        w.write_all(b"\n")
    })
}

/// Remove the temporaries of every [`AtomicFile`] under way and hold
/// their list, so that none is committed after: for a process about to
/// exit on a signal (the files they would have replaced stay as they were).
pub fn abandon_temporaries() -> MutexGuard<'static, Vec<PathBuf>> {
    let mut list = temporaries();
    for t in list.drain(..) {
        let _ = std::fs::remove_file(t);
    }
    list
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

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn an_error_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("reward.json");
        std::fs::write(&path, "old").unwrap();
        // The writer fails half-way.
        let e = write_with(&path, |w| {
            w.write_all(b"half of the new")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "disk full");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert_eq!(names(dir.path()), ["reward.json"]);
        // The rename fails (a folder of that name): nothing half-written either.
        let folder = dir.path().join("taken");
        std::fs::create_dir(&folder).unwrap();
        std::fs::write(folder.join("inside"), "x").unwrap();
        assert!(write_atomically(&folder, b"new").is_err());
        assert_eq!(names(dir.path()), ["reward.json", "taken"]);
        assert_eq!(names(&folder), ["inside"]);
        // A new file is there whole, or not at all.
        let fresh = dir.path().join("new.csv");
        assert!(
            write_with(&fresh, |w| w
                .write_all(b"a,b\n")
                .and(Err(std::io::Error::other("x"))))
            .is_err()
        );
        assert!(!fresh.exists());
        write_atomically(&fresh, b"a,b\n").unwrap();
        assert_eq!(std::fs::read(&fresh).unwrap(), b"a,b\n");
        assert_eq!(names(dir.path()), ["new.csv", "reward.json", "taken"]);
    }

    #[test]
    fn a_symlink_is_written_through_and_permissions_are_kept() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("run5.csv");
        std::fs::write(&target, "old").unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o640)).unwrap();
        let link = dir.path().join("latest.csv");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomically(&link, b"new").unwrap();
        assert!(
            std::fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink()
        );
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new");
        let mode = std::fs::metadata(&target).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o640);
    }
}
