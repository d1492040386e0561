//! Running the `ridgeline` binary from an integration test.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn ridgeline(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ridgeline"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run the ridgeline binary")
}

/// Run it, require success, return stdout.
pub fn ok(args: &[&str]) -> String {
    let out = ridgeline(args);
    assert!(
        out.status.success(),
        "ridgeline {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Run it, require failure, return stderr.
#[allow(dead_code)] // not every test file checks failures
pub fn fails(args: &[&str]) -> String {
    let out = ridgeline(args);
    assert!(!out.status.success(), "ridgeline {args:?} should fail");
    String::from_utf8(out.stderr).unwrap()
}

/// `ridgeline scenario --name NAME --demos 1` into `dir/NAME`; returns that folder.
#[allow(dead_code)] // not every test file makes sets
pub fn scenario_set(dir: &Path, name: &str) -> PathBuf {
    let set = dir.join(name);
    ok(&[
        "scenario",
        "--name",
        name,
        "--demos",
        "1",
        "--out-dir",
        set.to_str().unwrap(),
    ]);
    set
}

/// A configuration of a bus of this test's own: prefix `t<tag><pid>_`,
/// root under `dir`.
#[allow(dead_code)] // not every test file runs a firmware
pub fn isolated_config(dir: &Path, tag: &str) -> PathBuf {
    let root = dir.join("iceoryx2");
    std::fs::create_dir_all(&root).unwrap();
    let path = dir.join("ridgeline.toml");
    std::fs::write(
        &path,
        format!(
            "[runtime]\nbus_prefix = \"t{tag}{}_\"\nbus_root = \"{}/\"\n",
            std::process::id(),
            root.display()
        ),
    )
    .unwrap();
    path
}

/// The real-time firmwares of the tests run one at a time: two at once
/// on two cores would starve each other's sensors (a stale pose is a safe
/// stop, as it must be).
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}
