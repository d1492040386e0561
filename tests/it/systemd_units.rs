//! The files of systemd/: the unit passes `systemd-analyze verify` (with
//! its ExecStart pointed at the binary under test), asks for what the
//! runtime needs, the CAN set-up is 500 kbit/s on can0, and the default
//! configuration is valid and names the unit's runtime directory as the
//! bus root.

use std::path::Path;

fn read(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("systemd")
            .join(name),
    )
    .unwrap_or_else(|e| panic!("systemd/{name}: {e}"))
}

/// `key=value` lines of a unit-style file, section by section.
fn keys(text: &str) -> Vec<(String, String, String)> {
    let mut section = String::new();
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = s.to_string();
        } else if let Some((k, v)) = line.split_once('=') {
            out.push((section.clone(), k.trim().to_string(), v.trim().to_string()));
        }
    }
    out
}

fn value<'a>(keys: &'a [(String, String, String)], section: &str, key: &str) -> Option<&'a str> {
    keys.iter()
        .find(|(s, k, _)| s == section && k == key)
        .map(|(_, _, v)| v.as_str())
}

#[test]
fn the_unit_passes_systemd_analyze_verify() {
    let which = std::process::Command::new("systemd-analyze")
        .arg("--version")
        .output();
    assert!(
        which.is_ok_and(|o| o.status.success()),
        "systemd-analyze is missing: install systemd (Debian: apt-get install systemd); .ci/run does"
    );
    let unit = read("ridgeline.service")
        .replace("/usr/local/bin/ridgeline", env!("CARGO_BIN_EXE_ridgeline"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ridgeline.service");
    std::fs::write(&path, unit).unwrap();
    let out = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "systemd-analyze verify: {stderr}");
    assert!(
        !stderr.contains("ridgeline.service:"),
        "systemd-analyze verify complains: {stderr}"
    );
}

#[test]
fn the_unit_asks_for_what_the_runtime_needs() {
    let k = keys(&read("ridgeline.service"));
    let s = |key| value(&k, "Service", key);
    assert_eq!(s("Type"), Some("notify"));
    assert!(s("WatchdogSec").is_some());
    assert_eq!(s("Restart"), Some("on-failure"));
    assert_eq!(s("RuntimeDirectory"), Some("ridgeline"));
    assert_eq!(s("LimitMEMLOCK"), Some("infinity"));
    assert!(s("LimitRTPRIO").is_some_and(|v| v.parse::<u32>().unwrap() >= 80));
    assert!(
        s("ExecStart")
            .unwrap()
            .ends_with("--config /etc/ridgeline/ridgeline.toml run")
    );
    // These would delete the bus's shared memory.
    assert_eq!(s("DynamicUser"), None);
    assert_eq!(s("RemoveIPC"), None);
    assert_eq!(s("PrivateDevices"), None);
}

#[test]
fn can0_comes_up_at_500_kbit_s() {
    let k = keys(&read("80-can0.network"));
    assert_eq!(value(&k, "Match", "Name"), Some("can0"));
    assert_eq!(value(&k, "CAN", "BitRate"), Some("500K"));
}

#[test]
fn the_default_configuration_is_valid_and_uses_the_runtime_directory() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/ridgeline.toml");
    let config = ridgeline::config::Config::load(&path).unwrap();
    assert_eq!(config.runtime.bus_root, "/run/ridgeline/");
    assert_eq!(config.runtime.can_interface, "can0");
    assert!(
        config.runtime.rt_priority <= 90,
        "within the unit's LimitRTPRIO"
    );
}
