//! The files of systemd/: the unit passes `systemd-analyze verify` (with
//! its ExecStart pointed at the binary under test) and `systemd-analyze
//! security` rates it at most [`MAX_EXPOSURE`]; it asks for what the
//! runtime needs, and its limits and device list agree with the default
//! configuration; its Documentation= is a file the install steps install;
//! the CAN set-up is 500 kbit/s on can0, and the default configuration is
//! valid and names the unit's runtime directory as the bus root.
//!
//! The hardening is checked against the firmware itself: a run traced by
//! strace (real time on the simulated hardware; and lock-step over a vcan,
//! inside user-mode Linux where the kernel has no CAN) makes only system
//! calls the unit's SystemCallFilter= allows, opens only the address
//! families of RestrictAddressFamilies=, only the devices of
//! DeviceAllow=, only its own /proc files (ProcSubset=pid), no writable
//! and executable memory (MemoryDenyWriteExecute=), no namespace
//! (RestrictNamespaces=), no set-id file (RestrictSUIDSGID=), no other
//! personality (LockPersonality=).

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common::uml;

use crate::common::cli;

/// The highest overall exposure `systemd-analyze security` may give the unit.
const MAX_EXPOSURE: f64 = 3.5;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn read(name: &str) -> String {
    std::fs::read_to_string(repo().join("systemd").join(name))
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

/// Every value of `key` in `section`, in order (a key may repeat).
fn values<'a>(keys: &'a [(String, String, String)], section: &str, key: &str) -> Vec<&'a str> {
    keys.iter()
        .filter(|(s, k, _)| s == section && k == key)
        .map(|(_, _, v)| v.as_str())
        .collect()
}

fn value<'a>(keys: &'a [(String, String, String)], section: &str, key: &str) -> Option<&'a str> {
    values(keys, section, key).first().copied()
}

fn unit() -> Vec<(String, String, String)> {
    keys(&read("ridgeline.service"))
}

fn default_config() -> ridgeline::config::Config {
    ridgeline::config::Config::load(&repo().join("systemd/ridgeline.toml")).unwrap()
}

fn require_systemd_analyze() {
    let which = Command::new("systemd-analyze").arg("--version").output();
    assert!(
        which.is_ok_and(|o| o.status.success()),
        "systemd-analyze is missing: install systemd (Debian: apt-get install systemd); .ci/run does"
    );
}

#[test]
fn the_unit_passes_systemd_analyze_verify() {
    require_systemd_analyze();
    let unit = read("ridgeline.service")
        .replace("/usr/local/bin/ridgeline", env!("CARGO_BIN_EXE_ridgeline"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ridgeline.service");
    std::fs::write(&path, unit).unwrap();
    let out = Command::new("systemd-analyze")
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

/// The figure of `→ Overall exposure level for NAME: 2.1 OK 🙂`.
fn overall_exposure(report: &str) -> Option<(f64, &str)> {
    let line = report
        .lines()
        .find(|l| l.contains("Overall exposure level for"))?;
    let figure = line.rsplit_once(": ")?.1.split_whitespace().next()?;
    Some((figure.parse().ok()?, line))
}

#[test]
fn systemd_analyze_security_rates_the_unit_at_most_3_5() {
    require_systemd_analyze();
    let out = Command::new("systemd-analyze")
        .args(["security", "--offline=true", "--no-pager"])
        .arg(repo().join("systemd/ridgeline.service"))
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    let (exposure, line) = overall_exposure(&report).unwrap_or_else(|| {
        panic!(
            "no overall exposure in `systemd-analyze security --offline=true`: {report}{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    println!("{line}");
    assert!(
        exposure <= MAX_EXPOSURE,
        "the unit's exposure is {exposure}, above {MAX_EXPOSURE}:\n{report}"
    );
}

#[test]
fn the_exposure_figure_is_read_from_the_report() {
    let report = "  NAME  DESCRIPTION  EXPOSURE\n✗ UMask=  Files …  0.1\n\n\
                  → Overall exposure level for ridgeline.service: 5.9 MEDIUM 😐\n";
    assert_eq!(overall_exposure(report).map(|(e, _)| e), Some(5.9));
    assert_eq!(overall_exposure("no such line"), None);
}

#[test]
fn the_unit_asks_for_what_the_runtime_needs() {
    let k = unit();
    let s = |key| value(&k, "Service", key);
    assert_eq!(s("Type"), Some("notify"));
    assert!(s("WatchdogSec").is_some());
    assert_eq!(s("Restart"), Some("on-failure"));
    assert_eq!(s("RuntimeDirectory"), Some("ridgeline"));
    assert_eq!(s("LimitMEMLOCK"), Some("infinity"));
    assert!(
        s("ExecStart")
            .unwrap()
            .ends_with("--config /etc/ridgeline/ridgeline.toml run")
    );
    // These would delete the bus's shared memory or hide the INS's port.
    assert_eq!(s("DynamicUser"), None);
    assert_eq!(s("RemoveIPC"), None);
    assert_eq!(s("PrivateDevices"), None);
    // SCHED_FIFO for the control thread.
    assert_eq!(s("RestrictRealtime"), None);
}

/// The soft limit of a `LimitRTPRIO=` value (`90`, `80:90`, `infinity`):
/// the highest SCHED_FIFO priority it lets the service set.
fn rtprio_soft_limit(value: &str) -> Option<u64> {
    let soft = value.split(':').next()?.trim();
    match soft {
        "infinity" => Some(u64::MAX),
        n => n.parse().ok(),
    }
}

/// Whether a unit's `LimitRTPRIO=` allows `[runtime] rt_priority`.
fn rtprio_allows(limit: Option<&str>, rt_priority: u32) -> bool {
    rt_priority == 0 || limit.and_then(rtprio_soft_limit).unwrap_or(0) >= u64::from(rt_priority)
}

#[test]
fn the_units_limitrtprio_allows_the_configurations_rt_priority() {
    let k = unit();
    let limit = value(&k, "Service", "LimitRTPRIO");
    let rt_priority = default_config().runtime.rt_priority;
    assert!(
        rt_priority > 0,
        "systemd/ridgeline.toml runs the control thread SCHED_FIFO"
    );
    assert!(
        rtprio_allows(limit, rt_priority),
        "ridgeline.service's LimitRTPRIO={limit:?} does not allow ridgeline.toml's rt_priority = {rt_priority}"
    );
}

#[test]
fn the_limit_check_refuses_a_priority_above_the_limit() {
    assert!(!rtprio_allows(Some("79"), 80));
    assert!(!rtprio_allows(Some("50:90"), 80));
    assert!(!rtprio_allows(None, 1));
    assert!(rtprio_allows(Some("80"), 80));
    assert!(rtprio_allows(Some("infinity"), 99));
    assert!(rtprio_allows(None, 0));
}

/// The device paths of the unit's `DeviceAllow=` lines with their access.
fn allowed_devices(k: &[(String, String, String)]) -> Vec<(&str, &str)> {
    values(k, "Service", "DeviceAllow")
        .into_iter()
        .filter_map(|v| {
            let mut words = v.split_whitespace();
            Some((words.next()?, words.next().unwrap_or("rwm")))
        })
        .collect()
}

#[test]
fn the_unit_lets_the_firmware_open_the_configured_ins_port() {
    let k = unit();
    let port = default_config().runtime.ins_port;
    let devices = allowed_devices(&k);
    assert!(
        devices
            .iter()
            .any(|(d, access)| *d == port && access.contains('r') && access.contains('w')),
        "ridgeline.service's DeviceAllow= {devices:?} does not give read and write to \
         ridgeline.toml's ins_port = {port:?}: change both together"
    );
    assert!(
        matches!(
            value(&k, "Service", "DevicePolicy"),
            Some("closed" | "strict")
        ),
        "DeviceAllow= without DevicePolicy=closed or strict"
    );
}

/// The `install … SRC DEST` commands of systemd/README.md's install steps
/// (its `## Install` section), as (SRC, the file's installed path).
fn installed_files() -> Vec<(String, String)> {
    let readme = read("README.md");
    let section = readme
        .split("\n## ")
        .find(|s| s.starts_with("Install"))
        .expect("systemd/README.md has a section `## Install`");
    section
        .lines()
        .filter_map(|l| {
            let words: Vec<&str> = l.split_whitespace().collect();
            let at = words.iter().position(|w| *w == "install")?;
            let args: Vec<&str> = words[at + 1..].to_vec();
            // `install -d DIR` makes folders; the copies end with SRC DEST.
            if args.contains(&"-d") || args.len() < 2 {
                return None;
            }
            let (src, dest) = (args[args.len() - 2], args[args.len() - 1]);
            // Into a folder (`DEST/`): under the source's own name.
            let dest = match dest.strip_suffix('/') {
                Some(dir) => format!("{dir}/{}", src.rsplit('/').next().unwrap_or(src)),
                None => dest.to_string(),
            };
            Some((src.to_string(), dest))
        })
        .collect()
}

#[test]
fn the_documentation_the_unit_names_is_installed_by_the_install_steps() {
    let k = unit();
    let docs: Vec<&str> = values(&k, "Unit", "Documentation")
        .into_iter()
        .flat_map(str::split_whitespace)
        .collect();
    assert!(!docs.is_empty(), "the unit has no Documentation=");
    let installed = installed_files();
    for doc in docs {
        let path = doc.strip_prefix("file:").unwrap_or_else(|| {
            panic!("Documentation={doc}: name a file the install steps install (file:/…)")
        });
        let (src, _) = installed
            .iter()
            .find(|(_, dest)| dest == path)
            .unwrap_or_else(|| {
                panic!(
                    "Documentation={doc}: no install step in systemd/README.md puts a file there \
                     (it installs {installed:?})"
                )
            });
        assert!(
            repo().join(src).is_file(),
            "Documentation={doc} is installed from {src}, which the repository lacks"
        );
    }
}

#[test]
fn can0_comes_up_at_500_kbit_s() {
    let k = keys(&read("80-can0.network"));
    assert_eq!(value(&k, "Match", "Name"), Some("can0"));
    assert_eq!(value(&k, "CAN", "BitRate"), Some("500K"));
}

#[test]
fn the_default_configuration_is_valid_and_uses_the_runtime_directory() {
    let config = default_config();
    assert_eq!(config.runtime.bus_root, "/run/ridgeline/");
    assert_eq!(config.runtime.can_interface, "can0");
}

// ---------------------------------------------------------------------
// The firmware's system calls against the unit's restrictions.

/// systemd's system-call sets (`systemd-analyze syscall-filter`), by name.
fn syscall_sets() -> HashMap<String, Vec<String>> {
    require_systemd_analyze();
    let out = Command::new("systemd-analyze")
        .args(["syscall-filter", "--no-pager"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "systemd-analyze syscall-filter failed"
    );
    let mut sets: HashMap<String, Vec<String>> = HashMap::new();
    let mut current = None;
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        if line.starts_with('@') {
            current = Some(line.trim().to_string());
            sets.insert(line.trim().to_string(), Vec::new());
        } else if line.trim().is_empty() || !line.starts_with(' ') {
            current = None;
        } else if let Some(set) = &current {
            let member = line.trim();
            if !member.starts_with('#') {
                sets.get_mut(set).unwrap().push(member.to_string());
            }
        }
    }
    assert!(
        sets.contains_key("@system-service"),
        "systemd-analyze syscall-filter listed no @system-service"
    );
    sets
}

fn expand(name: &str, sets: &HashMap<String, Vec<String>>, out: &mut BTreeSet<String>) {
    // `name:ERRNO` gives a call its own error number.
    let name = name.split(':').next().unwrap();
    if name.starts_with('@') {
        let members = sets
            .get(name)
            .unwrap_or_else(|| panic!("SystemCallFilter={name}: systemd knows no such set"));
        for m in members {
            expand(m, sets, out);
        }
    } else {
        out.insert(name.to_string());
    }
}

/// The filter the unit's `SystemCallFilter=` lines make, merged as
/// systemd merges them: the first line decides allow- or deny-list (an
/// allow list always holds @default), later lines of the same kind add,
/// of the other kind remove; an empty value resets.
#[derive(Debug)]
struct Filter {
    allow_list: bool,
    calls: BTreeSet<String>,
}

impl Filter {
    fn of(lines: &[&str], sets: &HashMap<String, Vec<String>>) -> Option<Self> {
        let mut filter: Option<Self> = None;
        for line in lines {
            if line.is_empty() {
                filter = None;
                continue;
            }
            let (deny, names) = match line.strip_prefix('~') {
                Some(rest) => (true, rest),
                None => (false, *line),
            };
            let mut calls = BTreeSet::new();
            for n in names.split_whitespace() {
                expand(n, sets, &mut calls);
            }
            match &mut filter {
                None => {
                    if !deny {
                        expand("@default", sets, &mut calls);
                    }
                    filter = Some(Self {
                        allow_list: !deny,
                        calls,
                    });
                }
                Some(f) if f.allow_list != deny => f.calls.extend(calls),
                Some(f) => f.calls.retain(|c| !calls.contains(c)),
            }
        }
        filter
    }

    fn permits(&self, call: &str) -> bool {
        self.calls.contains(call) == self.allow_list
    }
}

#[test]
fn the_filter_merges_lines_as_systemd_does() {
    let sets = syscall_sets();
    let f = Filter::of(&["@system-service", "~@privileged"], &sets).unwrap();
    assert!(f.permits("sched_setscheduler") && f.permits("mlockall") && f.permits("read"));
    assert!(!f.permits("chown") && !f.permits("setuid") && !f.permits("reboot"));
    let deny = Filter::of(&["~@mount", "mount"], &sets).unwrap();
    assert!(deny.permits("mount") && !deny.permits("umount2") && deny.permits("read"));
    assert!(Filter::of(&["@basic-io", ""], &sets).is_none());
}

/// What a run traced by `strace -f -o` did.
#[derive(Debug, Default)]
struct Trace {
    /// System call names, with a line that made each.
    calls: HashMap<String, String>,
    /// Calls that returned 0 at least once.
    succeeded: BTreeSet<String>,
    /// Address families of socket() and socketpair().
    families: BTreeSet<String>,
    /// Absolute paths given to calls that take one, and whether opened.
    paths: Vec<(String, bool)>,
    /// The CAN sockets open at the moment (and the threads in the middle
    /// of opening one), and the reads and writes on them.
    can_fds: BTreeSet<String>,
    opening_can: BTreeSet<String>,
    can_io: usize,
    /// Lines the unit's other restrictions would refuse, with why.
    suspicious: Vec<String>,
}

/// Calls whose quoted arguments are paths; of them, those that open.
const PATH_CALLS: &str = "open openat openat2 creat stat lstat newfstatat statx access faccessat \
    faccessat2 readlink readlinkat execve mkdir mkdirat unlink unlinkat rmdir rename renameat \
    renameat2 chmod fchmodat truncate link linkat symlink symlinkat chdir statfs utimensat \
    inotify_add_watch";
const OPEN_CALLS: &str = "open openat openat2 creat";

fn one_of(list: &str, name: &str) -> bool {
    list.split_whitespace().any(|c| c == name)
}

/// The quoted strings of an strace argument list.
fn quoted(args: &str) -> Vec<&str> {
    args.split('"').skip(1).step_by(2).collect()
}

impl Trace {
    fn parse(text: &str) -> Self {
        let mut t = Self::default();
        for line in text.lines() {
            if line.contains("runs in 32 bit mode") {
                t.suspicious.push(format!(
                    "another ABI (SystemCallArchitectures=native): {line}"
                ));
            }
            // "PID name(args…) = ret", "PID name(args <unfinished ...>" or
            // "PID <... name resumed>…) = ret"; signals and exits skipped.
            let Some((pid, rest)) = line.split_once(' ') else {
                continue;
            };
            let rest = rest.trim_start();
            let returned_0 = line.trim_end().ends_with(" = 0");
            if let Some(resumed) = rest.strip_prefix("<... ") {
                if let Some((name, _)) = resumed.split_once(" resumed>") {
                    if returned_0 {
                        t.succeeded.insert(name.to_string());
                    }
                    if name == "socket" && t.opening_can.remove(pid) {
                        t.can_socket_returned(line);
                    }
                }
                continue;
            }
            let Some((name, args)) = rest.split_once('(') else {
                continue;
            };
            if name.is_empty()
                || !name
                    .bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
            {
                continue;
            }
            t.calls
                .entry(name.to_string())
                .or_insert_with(|| line.to_string());
            if returned_0 {
                t.succeeded.insert(name.to_string());
            }
            if name == "socket" && args.starts_with("AF_CAN") {
                if line.ends_with("<unfinished ...>") {
                    t.opening_can.insert(pid.to_string());
                } else {
                    t.can_socket_returned(line);
                }
            }
            t.look_at(name, args, line);
        }
        t
    }

    fn can_socket_returned(&mut self, line: &str) {
        if let Some((_, fd)) = line.rsplit_once(" = ")
            && fd.bytes().all(|b| b.is_ascii_digit())
        {
            self.can_fds.insert(fd.to_string());
        }
    }

    fn look_at(&mut self, name: &str, args: &str, line: &str) {
        let flag = |why: &str| format!("{why}: {line}");
        match name {
            "socket" | "socketpair" => {
                if let Some(family) = args.split([',', ' ']).next() {
                    self.families.insert(family.to_string());
                }
            }
            "close" => {
                self.can_fds.remove(args.split(')').next().unwrap_or(""));
            }
            "sendto" | "sendmsg" | "write" | "recvfrom" | "recvmsg" | "read"
                if args
                    .split(',')
                    .next()
                    .is_some_and(|fd| self.can_fds.contains(fd)) =>
            {
                self.can_io += 1;
            }
            "mmap" | "mmap2" if args.contains("PROT_WRITE") && args.contains("PROT_EXEC") => {
                self.suspicious.push(flag(
                    "writable and executable memory (MemoryDenyWriteExecute=)",
                ));
            }
            "mprotect" | "pkey_mprotect" if args.contains("PROT_EXEC") => self
                .suspicious
                .push(flag("memory made executable (MemoryDenyWriteExecute=)")),
            "unshare" | "setns" => self
                .suspicious
                .push(flag("a namespace (RestrictNamespaces=)")),
            "personality" if !args.starts_with("0xffffffff") => self
                .suspicious
                .push(flag("another personality (LockPersonality=)")),
            _ => {}
        }
        if args.contains("CLONE_NEW") {
            self.suspicious
                .push(flag("a namespace (RestrictNamespaces=)"));
        }
        if matches!(
            name,
            "chmod" | "fchmod" | "fchmodat" | "fchmodat2" | "open" | "openat" | "creat" | "mkdir"
        ) {
            let setid = args
                .split([',', ' ', ')'])
                .filter(|w| w.len() >= 4 && w.starts_with('0'))
                .filter_map(|w| u32::from_str_radix(w, 8).ok())
                .any(|mode| mode & 0o6000 != 0);
            if setid {
                self.suspicious
                    .push(flag("a set-user/group-id mode (RestrictSUIDSGID=)"));
            }
        }
        if one_of(PATH_CALLS, name) {
            for p in quoted(args).into_iter().filter(|p| p.starts_with('/')) {
                self.paths.push((p.to_string(), one_of(OPEN_CALLS, name)));
            }
        }
    }
}

/// Whether `path` is a file of the process's own under /proc (what
/// ProcSubset=pid leaves).
fn own_proc_file(path: &str) -> bool {
    let rest = path.trim_start_matches("/proc/");
    let first = rest.split('/').next().unwrap_or("");
    first == "self" || first == "thread-self" || first.bytes().all(|b| b.is_ascii_digit())
}

/// Everything the traced run did that the unit would refuse, with why.
fn refused_by_the_unit(trace: &Trace) -> Vec<String> {
    let k = unit();
    let s = |key| values(&k, "Service", key);
    let yes = |key| s(key).last().is_some_and(|v| matches!(*v, "yes" | "true"));
    let mut refused = trace.suspicious.clone();

    let filter = Filter::of(&s("SystemCallFilter"), &syscall_sets())
        .expect("the unit has a SystemCallFilter=");
    for (call, line) in &trace.calls {
        if !filter.permits(call) {
            refused.push(format!("{call} (SystemCallFilter=): {line}"));
        }
    }

    let families: BTreeSet<&str> = s("RestrictAddressFamilies")
        .into_iter()
        .flat_map(str::split_whitespace)
        .collect();
    assert!(
        !families.is_empty() && !families.iter().any(|f| f.starts_with('~')),
        "RestrictAddressFamilies= is an allow list"
    );
    for f in &trace.families {
        if !families.contains(f.as_str()) {
            refused.push(format!("a socket of {f} (RestrictAddressFamilies=)"));
        }
    }

    let proc_pid = s("ProcSubset").last() == Some(&"pid");
    let policy = s("DevicePolicy").last().copied().unwrap_or("auto");
    let devices: Vec<&str> = allowed_devices(&k).into_iter().map(|(d, _)| d).collect();
    let pseudo = [
        "/dev/null",
        "/dev/zero",
        "/dev/full",
        "/dev/random",
        "/dev/urandom",
    ];
    for (path, opened) in &trace.paths {
        if proc_pid && path.starts_with("/proc/") && !own_proc_file(path) {
            refused.push(format!("{path}, not its own (ProcSubset=pid)"));
        }
        if yes("ProtectKernelModules")
            && (path.starts_with("/lib/modules") || path.starts_with("/usr/lib/modules"))
        {
            refused.push(format!("{path} (ProtectKernelModules=)"));
        }
        if *opened && path.starts_with("/dev/") && policy != "auto" {
            // The simulation's INS is a pseudo-terminal; on the robot the
            // port is ins_port, which DeviceAllow= names (checked above).
            let sim_ins = path == "/dev/ptmx" || path.starts_with("/dev/pts/");
            let is_device = std::fs::metadata(path).is_ok_and(|m| {
                use std::os::unix::fs::FileTypeExt;
                m.file_type().is_char_device() || m.file_type().is_block_device()
            });
            let allowed = devices.contains(&path.as_str())
                || (policy == "closed" && pseudo.contains(&path.as_str()));
            if is_device && !sim_ins && !allowed {
                refused.push(format!(
                    "the device {path} (DevicePolicy={policy}, DeviceAllow=)"
                ));
            }
        }
    }
    refused
}

/// Fails, listing them, if the traced run did anything the unit would refuse.
fn assert_the_unit_allows(trace: &Trace) {
    let refused = refused_by_the_unit(trace);
    assert!(
        refused.is_empty(),
        "the unit would refuse what the firmware does:\n{}",
        refused.join("\n")
    );
}

#[test]
fn the_checks_catch_what_the_unit_refuses() {
    let trace = Trace::parse(
        "100 openat(AT_FDCWD, \"/proc/meminfo\", O_RDONLY|O_CLOEXEC) = 3\n\
         100 openat(AT_FDCWD, \"/proc/self/status\", O_RDONLY|O_CLOEXEC) = 3\n\
         100 openat(AT_FDCWD, \"/dev/tty\", O_RDWR) = 4\n\
         100 openat(AT_FDCWD, \"/dev/null\", O_RDWR) = 4\n\
         100 mmap(NULL, 4096, PROT_READ|PROT_WRITE|PROT_EXEC, MAP_PRIVATE|MAP_ANONYMOUS, -1, 0) = 0x7f00\n\
         100 clone3({flags=CLONE_VM|CLONE_NEWNS, exit_signal=SIGCHLD}, 88) = 101\n\
         100 socket(AF_PACKET, SOCK_RAW, 768) = 5\n\
         100 fchmod(6, 04755) = 0\n\
         100 personality(PER_LINUX32) = 0\n\
         100 mount(\"none\", \"/mnt\", \"tmpfs\", 0, NULL) = -1 EPERM (Operation not permitted)\n\
         101 socket(AF_CAN, SOCK_RAW, CAN_RAW <unfinished ...>\n\
         100 read(3, \"\", 16) = 0\n\
         101 <... socket resumed>) = 7\n\
         101 sendto(7, \"!\\2\\0\\0\", 16, 0, NULL, 0) = 16\n\
         101 +++ exited with 0 +++\n",
    );
    assert_eq!(trace.can_io, 1);
    assert!(trace.succeeded.contains("fchmod") && !trace.succeeded.contains("mount"));
    let refused = refused_by_the_unit(&trace);
    for why in [
        "/proc/meminfo, not its own (ProcSubset=pid)",
        "the device /dev/tty",
        "(MemoryDenyWriteExecute=)",
        "(RestrictNamespaces=)",
        "a socket of AF_PACKET",
        "(RestrictSUIDSGID=)",
        "(LockPersonality=)",
        "mount (SystemCallFilter=)",
    ] {
        assert!(
            refused.iter().any(|r| r.contains(why)),
            "{why} not among {refused:#?}"
        );
    }
    assert_eq!(refused.len(), 8, "{refused:#?}");
}

/// Whether strace can trace here: Err with the reason where it cannot
/// (ptrace refused, as in some containers). Missing strace fails the test.
fn strace_runs() -> Result<(), String> {
    let probe = Command::new("strace")
        .args(["-f", "-qq", "-o", "/dev/null", "true"])
        .output();
    match probe {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            panic!("strace is missing: install it (Debian: apt-get install strace); .ci/run does")
        }
        Err(e) => Err(format!("strace does not start: {e}")),
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "strace cannot trace here: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
    }
}

/// A bus of its own under `dir`, with the default configuration's
/// real-time settings (SCHED_FIFO priority, memory locked) and the
/// control thread on CPU 0, which every machine has. Where this process
/// could not get them (not root, and limits below them) they are left
/// out, saying so; returns the file and whether they are in.
fn traced_config(dir: &Path, tag: &str) -> (PathBuf, bool) {
    let path = cli::isolated_config(dir, tag);
    let rt = default_config().runtime;
    // SCHED_FIFO tried on a probe thread (root without CAP_SYS_NICE, as
    // in a container, is refused); mlockall needs root or no limit.
    // SAFETY: plain system calls filling a local struct.
    let permitted = crate::common::cyclictest::realtime_permitted(rt.rt_priority)
        && unsafe {
            let mut memlock = std::mem::zeroed::<libc::rlimit>();
            libc::geteuid() == 0
                || (libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut memlock) == 0
                    && memlock.rlim_cur == libc::RLIM_INFINITY)
        };
    let mut toml = std::fs::read_to_string(&path).unwrap();
    if permitted {
        toml.push_str(&format!(
            "rt_priority = {}\nlock_memory = {}\n",
            rt.rt_priority, rt.lock_memory
        ));
    } else {
        println!(
            "not root and the limits are below rt_priority = {} / lock_memory: the trace runs \
             without SCHED_FIFO and mlockall",
            rt.rt_priority
        );
    }
    toml.push_str("control_cpu = 0\n");
    std::fs::write(&path, toml).unwrap();
    (path, permitted && rt.rt_priority > 0)
}

/// What a traced run did and said.
struct Traced {
    trace: Trace,
    /// Its `--summary`.
    summary: serde_json::Value,
    /// What came on NOTIFY_SOCKET.
    notes: String,
    /// Whether it ran with the real-time settings.
    realtime: bool,
}

/// Run `ridgeline --config CONFIG ARGS…` under `strace -f`, CONFIG a
/// [`traced_config`], with NOTIFY_SOCKET at a socket of this test's and
/// stderr taken for the journal's stream (as under systemd the firmware
/// then logs through the journal's socket; where no journald listens, it
/// falls back to stderr after the attempt). None, saying why, where
/// strace cannot trace.
fn traced_run(tag: &str, args: &[&str]) -> Option<Traced> {
    if let Err(why) = strace_runs() {
        // CI sets RIDGELINE_REQUIRE_TRACE: there a trace that cannot run is
        // a failure, not a skip.
        assert!(
            std::env::var_os("RIDGELINE_REQUIRE_TRACE").is_none(),
            "RIDGELINE_REQUIRE_TRACE is set and strace cannot trace: {why}"
        );
        println!("SKIPPED the trace: {why}");
        return None;
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (config, realtime) = traced_config(dir, tag);
    use std::os::unix::fs::MetadataExt;
    let notify_path = dir.join("notify");
    let notify = std::os::unix::net::UnixDatagram::bind(&notify_path).unwrap();
    notify.set_nonblocking(true).unwrap();
    let trace_path = dir.join("trace");
    let summary = dir.join("run.json");
    let stderr_path = dir.join("stderr");
    let stderr = std::fs::File::create(&stderr_path).unwrap();
    let meta = stderr.metadata().unwrap();
    let out = Command::new("strace")
        .args(["-f", "-qq", "-o"])
        .arg(&trace_path)
        .arg(env!("CARGO_BIN_EXE_ridgeline"))
        .arg("--config")
        .arg(config)
        .args(args)
        .arg("--summary")
        .arg(&summary)
        .env("RUST_LOG", "warn")
        .env("NOTIFY_SOCKET", &notify_path)
        .env("JOURNAL_STREAM", format!("{}:{}", meta.dev(), meta.ino()))
        .stderr(stderr)
        .output()
        .unwrap();
    let stderr = std::fs::read_to_string(&stderr_path).unwrap_or_default();
    let summary: serde_json::Value = std::fs::read_to_string(&summary)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_else(|| {
            panic!(
                "the traced run wrote no summary (exit {:?}): {stderr}",
                out.status
            )
        });
    let mut notes = String::new();
    let mut buf = [0u8; 4096];
    while let Ok(n) = notify.recv(&mut buf) {
        notes.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    let trace = Trace::parse(&std::fs::read_to_string(&trace_path).unwrap());
    println!(
        "traced run: {} calls, families {:?}, {} reads and writes on CAN, summary ticks {} (stderr: {})",
        trace.calls.len(),
        trace.families,
        trace.can_io,
        summary["ticks"],
        stderr.lines().last().unwrap_or("")
    );
    Some(Traced {
        trace,
        summary,
        notes,
        realtime,
    })
}

fn count(summary: &serde_json::Value, key: &str) -> u64 {
    summary[key].as_u64().unwrap_or(0)
}

#[test]
fn the_real_time_firmware_does_only_what_the_unit_allows() {
    let Some(Traced {
        trace,
        summary,
        notes,
        realtime,
    }) = traced_run("sec", &["run", "--sim", "--geometric", "--timeout", "5"])
    else {
        return;
    };
    // It ran: the control loop ticked on the LiDAR's frames and the INS's
    // poses, cost maps came, and systemd heard the mode.
    for key in ["ticks", "lidar_frames", "costmaps"] {
        assert!(count(&summary, key) > 0, "no {key} in {summary}");
    }
    assert!(
        notes.contains("STATUS="),
        "nothing on NOTIFY_SOCKET: {notes:?}"
    );
    assert!(trace.families.contains("AF_INET") && trace.families.contains("AF_UNIX"));
    if realtime {
        // SCHED_FIFO, the control thread's CPU and the locked memory.
        for call in ["sched_setscheduler", "sched_setaffinity", "mlockall"] {
            assert!(
                trace.succeeded.contains(call),
                "the real-time settings: {call} did not succeed: {:?}",
                trace.calls.get(call)
            );
        }
    }
    assert_the_unit_allows(&trace);
}

const IFACE: &str = "vcan0";

#[test]
fn over_can_the_firmware_does_only_what_the_unit_allows() {
    uml::on_vcan(
        module_path!(),
        "over_can_the_firmware_does_only_what_the_unit_allows",
        IFACE,
        true,
        Duration::from_secs(300),
        traced_over_can,
    );
}

/// Lock-step over SocketCAN (the chassis twin on a socket of its own):
/// the firmware's CAN driver opens, binds, filters, writes and reads.
fn traced_over_can() {
    let Some(Traced { trace, summary, .. }) = traced_run(
        "seccan",
        &[
            "run",
            "--sim",
            "--lockstep",
            "--geometric",
            "--can",
            IFACE,
            "--timeout",
            "3",
        ],
    ) else {
        return;
    };
    assert!(count(&summary, "ticks") > 0, "no ticks in {summary}");
    assert!(
        trace.succeeded.contains("bind") && trace.families.contains("AF_CAN") && trace.can_io > 0,
        "the run opened no CAN socket or sent and read nothing on it: families {:?}, {} reads and writes",
        trace.families,
        trace.can_io
    );
    assert_the_unit_allows(&trace);
}
