//! Running a test inside user-mode Linux where the kernel has no CAN
//! (docs/testing.md, CAN in user-mode Linux), for the tests that need a real vcan0: the hal's driver
//! test and the firmware's closed loop (`#[path]`-included by each).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Set in the environment of a test run inside user-mode Linux.
const INSIDE: &str = "RIDGELINE_IN_UML";

/// Run the test `function` (of the module `module`, its `module_path!()`)
/// where `iface` is a CAN interface: `body` here, if this kernel has one
/// (or can make a vcan), else the same test inside user-mode Linux, whose
/// `body` then runs there (`devices`, `limit`: as `run_in_uml`).
pub fn on_vcan(
    module: &str,
    function: &str,
    iface: &str,
    devices: bool,
    limit: Duration,
    body: impl FnOnce(),
) {
    if std::env::var_os(INSIDE).is_some() || can_up(iface) || try_host_vcan(iface) {
        body();
    } else {
        run_in_uml(&test_name(module, function), iface, devices, limit);
    }
}

/// The name libtest knows a test by inside its binary, for `--exact`:
/// `module` is the test's `module_path!()` (the binary's crate first).
pub fn test_name(module: &str, function: &str) -> String {
    match module.split_once("::") {
        Some((_, inner)) => format!("{inner}::{function}"),
        None => function.to_string(),
    }
}

/// Whether `iface` is a CAN interface this process can open.
pub fn can_up(iface: &str) -> bool {
    ridgeline_hal::socketcan_bus::SocketCanBus::open(iface).is_ok()
}

/// Try the kernel's own vcan (needs CAN in the kernel and root).
pub fn try_host_vcan(iface: &str) -> bool {
    let quiet = |c: &mut Command| {
        let _ = c.stdout(Stdio::null()).stderr(Stdio::null()).status();
    };
    quiet(Command::new("modprobe").arg("vcan"));
    quiet(Command::new("ip").args(["link", "add", "dev", iface, "type", "vcan"]));
    quiet(Command::new("ip").args(["link", "set", "up", iface]));
    can_up(iface)
}

/// Where user-mode Linux is: `RIDGELINE_UML`, else what `.ci/install-uml`
/// installs (under `RIDGELINE_UML_PREFIX`, /opt/ridgeline-uml by default),
/// else Debian's own package (which crashes at init on hosts
/// with AMX CPUs; the console check below says so).
pub fn find_uml() -> PathBuf {
    let prefix = std::env::var_os("RIDGELINE_UML_PREFIX")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/opt/ridgeline-uml"));
    let candidates: Vec<PathBuf> = std::env::var_os("RIDGELINE_UML")
        .map(PathBuf::from)
        .into_iter()
        .chain([
            prefix.join("usr/bin/linux.uml"),
            PathBuf::from("/usr/bin/linux.uml"),
        ])
        .collect();
    candidates
        .iter()
        .find(|p| p.exists())
        .cloned()
        .unwrap_or_else(|| {
            panic!(
                "this kernel has no CAN and user-mode Linux is not installed (looked at {candidates:?}): \
                 run `bash .ci/install-uml` (it installs can-utils, iproute2, kmod and a user-mode \
                 Linux that boots on this CPU; bash .ci/run does it), or set RIDGELINE_UML"
            )
        })
}

/// Boot user-mode Linux with the host's file system, load the CAN
/// modules, bring `iface` up as a vcan, and run the test `test` of this
/// very test binary inside with `INSIDE` set in its environment (and a
/// loopback, devpts and a tmpfs on /dev/shm when `devices`); its
/// exit status and output come back through files, within `limit`.
pub fn run_in_uml(test: &str, iface: &str, devices: bool, limit: Duration) {
    let uml = find_uml();
    // <prefix>/usr/bin/linux.uml → <prefix>/usr/lib/uml/modules/<version>/kernel
    let module_root = uml
        .parent()
        .and_then(Path::parent)
        .map(|usr| usr.join("lib/uml/modules"))
        .unwrap();
    let modules = std::fs::read_dir(&module_root)
        .ok()
        .and_then(|mut d| d.next())
        .and_then(|e| e.ok())
        .map(|e| e.path().join("kernel"))
        .unwrap_or_else(|| {
            panic!(
                "user-mode Linux's modules are missing under {}/<version>/kernel: reinstall it with `bash .ci/install-uml`",
                module_root.display()
            )
        });
    let dir = tempfile::tempdir().unwrap();
    let (status, log) = (dir.path().join("status"), dir.path().join("log"));
    let exe = std::env::current_exe().unwrap();
    let cwd = std::env::current_dir().unwrap();
    let script = dir.path().join("init.sh");
    let m = modules.display();
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\n\
             export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin\n\
             mount -t proc proc /proc\n\
             mount -t sysfs sys /sys\n\
             for k in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do insmod {m}/$k; done\n\
             {dev}\
             ip link add dev {iface} type vcan && ip link set up {iface}\n\
             cd {cwd}\n\
             {INSIDE}=1 {exe} --exact {test} --nocapture --test-threads 1 > {log} 2>&1\n\
             echo $? > {status}\n\
             halt -f\n",
            cwd = cwd.display(),
            exe = exe.display(),
            log = log.display(),
            status = status.display(),
            dev = if devices {
                "ip link set lo up\n\
                 mkdir -p /dev/pts /dev/shm\n\
                 mount -t devpts devpts /dev/pts\n\
                 mount -t tmpfs tmpfs /dev/shm\n"
            } else {
                ""
            },
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    // The console goes to a file: a pipe read only after the exit would
    // block the kernel once it filled.
    let console_path = dir.path().join("console");
    let console_file = std::fs::File::create(&console_path).unwrap();
    let mut child = Command::new(&uml)
        .args([
            "mem=512M",
            "root=/dev/root",
            "rootfstype=hostfs",
            "rootflags=/",
            "rw",
            &format!("init={}", script.display()),
            "con=null",
            "con0=fd:0,fd:1",
        ])
        .stdin(Stdio::null())
        .stdout(console_file.try_clone().unwrap())
        .stderr(console_file)
        .spawn()
        .expect("start linux.uml");
    let started = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > limit {
            let _ = child.kill();
            panic!("user-mode Linux did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let console =
        String::from_utf8_lossy(&std::fs::read(&console_path).unwrap_or_default()).into_owned();
    if console.contains("ptrace set fp regs failed") {
        panic!(
            "user-mode Linux crashed at init (\"ptrace set fp regs failed\"): its kernel cannot \
             restore this host CPU's floating-point state (seen with AMX hosts and UML 6.1/6.12). \
             `bash .ci/install-uml` installs one that boots here; or run on a kernel with CAN."
        );
    }
    let inner = std::fs::read_to_string(&log).unwrap_or_default();
    let code = std::fs::read_to_string(&status).unwrap_or_default();
    assert_eq!(
        code.trim(),
        "0",
        "the test inside user-mode Linux failed (status {code:?}):\n{inner}\n--- console ---\n{}",
        console
            .lines()
            .rev()
            .take(30)
            .collect::<Vec<_>>()
            .join("\n")
    );
    println!("inside user-mode Linux:\n{inner}");
    assert_ran_one(&inner, test);
}

/// The inner run's own summary says exactly one test ran and passed: a
/// renamed test, or one filtered out, runs zero tests and exits 0.
pub fn assert_ran_one(output: &str, test: &str) {
    let summary = output
        .lines()
        .find(|l| l.starts_with("test result: "))
        .unwrap_or_else(|| {
            panic!("the run inside user-mode Linux printed no test result:\n{output}")
        });
    assert!(
        summary.starts_with("test result: ok. 1 passed; 0 failed;"),
        "inside user-mode Linux, `--exact {test}` did not run exactly one passing test: {summary}"
    );
    assert!(
        output
            .lines()
            .any(|l| l.starts_with(&format!("test {test} ... "))),
        "inside user-mode Linux, {test} is not among the tests that ran:\n{output}"
    );
}
