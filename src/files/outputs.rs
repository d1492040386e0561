//! What a command reads and writes, checked before it does any work: the
//! one rule by which no command destroys a file it reads or a file the
//! user did not name.
//!
//! A command declares its inputs and outputs in a [`FileUse`];
//! [`FileUse::check`] refuses, naming both paths and what to do,
//!
//! * an output that is one of the inputs: the same path, or the same file
//!   by device and inode (through a symlink or a hard link);
//! * two outputs that are one file;
//! * an output the user did not name (a default such as `path.csv`) over an
//!   existing file, unless `--force`;
//! * a folder that already holds a demonstration set (`meta.json`) as the
//!   folder of a new one, unless `--force`.
//!
//! `--force` never allows writing over an input.

use std::os::unix::fs::MetadataExt;
use std::path::{Component, Path, PathBuf};

use thiserror::Error;

use super::demo::SetMeta;

#[derive(Debug, Error, PartialEq, Eq)]
pub enum Clash {
    #[error("{output} is {input}: give another {what}")]
    IsInput {
        output: String,
        input: String,
        what: &'static str,
    },
    #[error("{second} is also {first}: give each output its own path")]
    Twice { first: String, second: String },
    #[error(
        "{path} exists (the default of {flag}): name the output with {flag} FILE, or give --force to replace it"
    )]
    DefaultExists { flag: String, path: String },
    #[error(
        "{flag} {dir} already holds a demonstration set ({meta}): give another folder, or --force to replace its files"
    )]
    HoldsSet {
        flag: String,
        dir: String,
        meta: String,
    },
}

/// An input: how to name it in a message, and its path.
#[derive(Debug, Clone)]
struct Input {
    label: String,
    path: PathBuf,
}

/// An output: the flag, what the user gave it (a file, or the folder it
/// goes into), the file written, and whether the user named it.
#[derive(Debug, Clone)]
struct Output {
    flag: String,
    given: PathBuf,
    file: PathBuf,
    in_folder: bool,
    default: bool,
}

impl Output {
    fn describe(&self) -> String {
        if self.in_folder {
            format!(
                "{} {} (its {})",
                self.flag,
                self.given.display(),
                self.file
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            )
        } else {
            format!("{} {}", self.flag, self.given.display())
        }
    }
}

/// The files a command reads and writes.
#[derive(Debug, Clone, Default)]
pub struct FileUse {
    inputs: Vec<Input>,
    outputs: Vec<Output>,
    new_sets: Vec<(String, PathBuf)>,
}

impl FileUse {
    pub fn new() -> Self {
        Self::default()
    }

    /// A file read, given with `flag`.
    pub fn input(mut self, flag: &str, path: &Path) -> Self {
        self.inputs.push(Input {
            label: format!("the {flag} input {}", path.display()),
            path: path.to_path_buf(),
        });
        self
    }

    /// [`input`](Self::input), if given.
    pub fn input_opt(self, flag: &str, path: Option<&Path>) -> Self {
        match path {
            Some(p) => self.input(flag, p),
            None => self,
        }
    }

    /// A DEM read: the file, and its `.json` sidecar beside a `.npy`.
    pub fn dem_input(mut self, flag: &str, path: &Path) -> Self {
        self = self.input(flag, path);
        if path.extension().is_some_and(|e| e == "npy") {
            let sidecar = super::dem::sidecar_path(path);
            self.inputs.push(Input {
                label: format!("the sidecar {} of the {flag} input", sidecar.display()),
                path: sidecar,
            });
        }
        self
    }

    /// A demonstration set read from `dir`: its `meta.json` and every file
    /// the meta names (the DEM and its sidecar, the demonstrations, the
    /// incomplete recordings). A meta that cannot be read adds only itself
    /// (the command then fails on it before writing anything).
    pub fn set_input(mut self, flag: &str, dir: &Path) -> Self {
        let meta_path = dir.join("meta.json");
        let mut files = vec![meta_path.clone()];
        if let Ok(meta) = SetMeta::load(&meta_path) {
            if !meta.dem.is_empty() {
                let dem = dir.join(&meta.dem);
                files.push(super::dem::sidecar_path(&dem));
                files.push(dem);
            }
            for name in meta.demos.iter().chain(&meta.incomplete) {
                files.push(dir.join(name));
                files.push(dir.join(format!("{name}.part")));
            }
        }
        for path in files {
            self.inputs.push(Input {
                label: format!("{} of the {flag} set", path.display()),
                path,
            });
        }
        self
    }

    /// A file written, named by the user with `flag`.
    pub fn output(self, flag: &str, path: &Path) -> Self {
        self.output_named(flag, path, true)
    }

    /// [`output`](Self::output), if given.
    pub fn output_opt(self, flag: &str, path: Option<&Path>) -> Self {
        match path {
            Some(p) => self.output(flag, p),
            None => self,
        }
    }

    /// A file written at `path`: named by the user, or (`named` false) the
    /// flag's default, which must not exist yet (without `--force`).
    pub fn output_named(mut self, flag: &str, path: &Path, named: bool) -> Self {
        self.outputs.push(Output {
            flag: flag.into(),
            given: path.to_path_buf(),
            file: path.to_path_buf(),
            in_folder: false,
            default: !named,
        });
        self
    }

    /// Files written into the folder `dir` (given with `flag`) under
    /// `names`.
    pub fn outputs_in(
        mut self,
        flag: &str,
        dir: &Path,
        names: impl IntoIterator<Item = impl AsRef<str>>,
    ) -> Self {
        for name in names {
            self.outputs.push(Output {
                flag: flag.into(),
                given: dir.to_path_buf(),
                file: dir.join(name.as_ref()),
                in_folder: true,
                default: false,
            });
        }
        self
    }

    /// A new demonstration set is written into `dir`: refused if one is
    /// there (without `--force`).
    pub fn new_set(mut self, flag: &str, dir: &Path) -> Self {
        self.new_sets.push((flag.into(), dir.to_path_buf()));
        self
    }

    /// Refuse what would destroy a file (see the module's text).
    pub fn check(&self, force: bool) -> Result<(), Clash> {
        for (k, out) in self.outputs.iter().enumerate() {
            for input in &self.inputs {
                if same_file(&out.file, &input.path) {
                    let input = if !same_path(&out.file, &input.path) {
                        format!("{} (the same file)", input.label)
                    } else {
                        input.label.clone()
                    };
                    return Err(Clash::IsInput {
                        output: out.describe(),
                        input,
                        what: if out.in_folder { "folder" } else { "path" },
                    });
                }
            }
            if let Some(first) = self.outputs[..k]
                .iter()
                .find(|o| same_file(&o.file, &out.file))
            {
                return Err(Clash::Twice {
                    first: first.describe(),
                    second: out.describe(),
                });
            }
        }
        if force {
            return Ok(());
        }
        for (flag, dir) in &self.new_sets {
            let meta = dir.join("meta.json");
            if std::fs::symlink_metadata(&meta).is_ok() {
                return Err(Clash::HoldsSet {
                    flag: flag.clone(),
                    dir: dir.display().to_string(),
                    meta: meta.display().to_string(),
                });
            }
        }
        for out in self.outputs.iter().filter(|o| o.default) {
            if std::fs::symlink_metadata(&out.file).is_ok() {
                return Err(Clash::DefaultExists {
                    flag: out.flag.clone(),
                    path: out.file.display().to_string(),
                });
            }
        }
        Ok(())
    }
}

/// Whether `a` and `b` are one file: the same place, or (both existing) the
/// same device and inode.
fn same_file(a: &Path, b: &Path) -> bool {
    if same_path(a, b) {
        return true;
    }
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Whether `a` and `b` name one place: compared absolute, with their
/// folders' symlinks resolved where they exist.
fn same_path(a: &Path, b: &Path) -> bool {
    place(a) == place(b)
}

fn place(p: &Path) -> PathBuf {
    let absolute = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    // Lexically without `.` and `..`, then the folder resolved if it exists.
    let mut clean = PathBuf::new();
    for c in absolute.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                clean.pop();
            }
            other => clean.push(other),
        }
    }
    match (clean.parent(), clean.file_name()) {
        (Some(dir), Some(name)) => std::fs::canonicalize(dir)
            .map(|d| d.join(name))
            .unwrap_or(clean),
        _ => clean,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_that_is_an_input_is_refused_through_links_too() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let dem = d.join("d.npy");
        std::fs::write(&dem, "dem").unwrap();
        let link = d.join("link.npy");
        std::os::unix::fs::symlink(&dem, &link).unwrap();
        let hard = d.join("hard.npy");
        std::fs::hard_link(&dem, &hard).unwrap();
        let uses = |out: &Path| FileUse::new().dem_input("--dem", &dem).output("--out", out);
        for out in [
            dem.clone(),
            link.clone(),
            hard.clone(),
            d.join("sub/../d.npy"),
            d.join("./d.npy"),
        ] {
            let e = uses(&out).check(true).unwrap_err();
            assert!(matches!(e, Clash::IsInput { .. }), "{out:?}: {e}");
        }
        let e = uses(&dem).check(false).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "--out {0} is the --dem input {0}: give another path",
                dem.display()
            )
        );
        let e = uses(&hard).check(false).unwrap_err().to_string();
        assert!(e.contains("(the same file)"), "{e}");
        // The sidecar is an input too.
        let e = uses(&d.join("d.json"))
            .check(false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("the sidecar"), "{e}");
        // Another file is fine, whether it exists or not.
        std::fs::write(d.join("other.npy"), "x").unwrap();
        uses(&d.join("other.npy")).check(false).unwrap();
        uses(&d.join("new.csv")).check(false).unwrap();
    }

    #[test]
    fn outputs_into_a_folder_twice_defaults_and_sets() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("cost.npy"), "x").unwrap();
        let e = FileUse::new()
            .dem_input("--dem", &d.join("cost.npy"))
            .outputs_in("--out-dir", d, ["slope.npy", "cost.npy"])
            .check(true)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!(
                "--out-dir {} (its cost.npy) is the --dem input",
                d.display()
            )) && e.ends_with("give another folder"),
            "{e}"
        );
        // One file twice.
        let e = FileUse::new()
            .output("--out", &d.join("p.csv"))
            .output("--png", &d.join("p.csv"))
            .check(true)
            .unwrap_err();
        assert!(matches!(e, Clash::Twice { .. }), "{e}");
        // A default that exists: refused unless forced or named.
        let path = d.join("path.csv");
        std::fs::write(&path, "mine").unwrap();
        let default = FileUse::new().output_named("--out", &path, false);
        let e = default.check(false).unwrap_err().to_string();
        assert!(e.contains("--force") && e.contains("--out FILE"), "{e}");
        default.check(true).unwrap();
        FileUse::new()
            .output_named("--out", &path, true)
            .check(false)
            .unwrap();
        // A folder holding a set.
        std::fs::write(d.join("meta.json"), "{}").unwrap();
        let set = FileUse::new().new_set("--out-dir", d);
        assert!(matches!(set.check(false), Err(Clash::HoldsSet { .. })));
        set.check(true).unwrap();
        FileUse::new()
            .new_set("--out-dir", &d.join("fresh"))
            .check(false)
            .unwrap();
    }
}
