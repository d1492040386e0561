//! The chassis driver and its twin over a real `vcan0`, with can-utils as
//! an independent party: `candump -L` records the bus, `cansend` injects
//! an E-stop. Where the kernel has CAN the test runs directly (setting up
//! vcan0 if it can); where it has none (as on the build machines) it
//! boots user-mode Linux (DESIGN.md §7) and runs itself inside it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ridgeline_hal::agilex::{Chassis, ControlMode, MOTION_COMMAND, motion_command_frame};
use ridgeline_hal::agilex_twin::{ChassisTwin, TwinParams};
use ridgeline_hal::can::parse_candump;
use ridgeline_hal::socketcan_bus::SocketCanBus;

const IFACE: &str = "vcan0";
const TEST: &str = "chassis_driver_and_twin_over_vcan";
const INSIDE: &str = "RIDGELINE_IN_UML";

fn vcan_up() -> bool {
    SocketCanBus::open(IFACE).is_ok()
}

/// Try the kernel's own vcan (needs CAN in the kernel and root).
fn try_host_vcan() -> bool {
    let quiet = |c: &mut Command| {
        let _ = c.stdout(Stdio::null()).stderr(Stdio::null()).status();
    };
    quiet(Command::new("modprobe").arg("vcan"));
    quiet(Command::new("ip").args(["link", "add", "dev", IFACE, "type", "vcan"]));
    quiet(Command::new("ip").args(["link", "set", "up", IFACE]));
    vcan_up()
}

#[test]
fn chassis_driver_and_twin_over_vcan() {
    if std::env::var_os(INSIDE).is_some() || vcan_up() || try_host_vcan() {
        run_on_vcan();
    } else {
        run_in_uml();
    }
}

/// Boot user-mode Linux with the host's file system, load the CAN
/// modules, bring vcan0 up and run this very test inside; its exit status
/// and output come back through files.
/// Where user-mode Linux is: `RIDGELINE_UML`, else what `.ci/install-uml`
/// installs (under `RIDGELINE_UML_PREFIX`, /opt/ridgeline-uml by default),
/// else Debian's own package (which crashes at init on hosts
/// with AMX CPUs; the console check below says so).
fn find_uml() -> PathBuf {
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

fn run_in_uml() {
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
             ip link add dev {IFACE} type vcan && ip link set up {IFACE}\n\
             cd {cwd}\n\
             {INSIDE}=1 {exe} --exact {TEST} --nocapture --test-threads 1 > {log} 2>&1\n\
             echo $? > {status}\n\
             halt -f\n",
            cwd = cwd.display(),
            exe = exe.display(),
            log = log.display(),
            status = status.display(),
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
    let limit = Duration::from_secs(120);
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
}

fn now_s(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

/// The test proper, on a live vcan0.
fn run_on_vcan() {
    let dir = tempfile::tempdir().unwrap();
    let dump_path: PathBuf = dir.path().join("candump.log");
    let mut dump = Command::new("candump")
        .args(["-L", IFACE])
        .stdout(std::fs::File::create(&dump_path).unwrap())
        .spawn()
        .expect("candump (can-utils) is installed");
    std::thread::sleep(Duration::from_millis(200));

    let t0 = Instant::now();
    let twin_bus = SocketCanBus::open(IFACE).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let twin_stop = stop.clone();
    let twin = std::thread::spawn(move || {
        let mut twin = ChassisTwin::new(twin_bus, TwinParams::default());
        while !twin_stop.load(std::sync::atomic::Ordering::Relaxed) {
            twin.step(now_s(t0), Duration::from_millis(5)).unwrap();
        }
        twin
    });
    let mut chassis = Chassis::new(SocketCanBus::open(IFACE).unwrap(), [1.5, 2.0]);
    chassis.enable_can_mode().unwrap();
    // One second of commands at 50 Hz on absolute deadlines.
    let (v, w) = (0.8, 0.3);
    for k in 0..50u32 {
        chassis.command(v, w).unwrap();
        let deadline = t0 + Duration::from_millis(20 * (k as u64 + 1));
        while Instant::now() < deadline {
            let left = deadline.saturating_duration_since(Instant::now());
            chassis
                .poll(left.min(Duration::from_millis(5)), now_s(t0))
                .unwrap();
        }
    }
    chassis.poll(Duration::from_millis(50), now_s(t0)).unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let twin = twin.join().unwrap();
    let state = *chassis.state();
    assert!(state.in_can_mode(), "{state:?}");
    let m = state.motion.expect("motion state frames arrived");
    assert!(
        (m.v_m_s - v).abs() < 0.1 && (m.omega_rad_s - w).abs() < 0.1,
        "{m:?}"
    );
    assert!(twin.counters().commands >= 40, "{:?}", twin.counters());
    assert_eq!(twin.mode(), ControlMode::Can);
    assert!(!state.e_stop());

    // An E-stop from another party on the bus: the driver must report it.
    let sent = Command::new("cansend")
        .args([IFACE, "211#0101010000000000"])
        .status()
        .expect("cansend (can-utils) is installed");
    assert!(sent.success());
    chassis.poll(Duration::from_millis(500), now_s(t0)).unwrap();
    assert!(chassis.state().e_stop(), "{:?}", chassis.state().system);

    std::thread::sleep(Duration::from_millis(200));
    // SIGTERM, so that candump flushes its buffered output before it exits.
    let _ = Command::new("kill")
        .args(["-TERM", &dump.id().to_string()])
        .status();
    let _ = dump.wait();
    let text = std::fs::read_to_string(&dump_path).unwrap();
    let frames: Vec<_> = text
        .lines()
        .map(|l| parse_candump(l).unwrap_or_else(|e| panic!("{e}")))
        .collect();
    let of = |id: u32| -> Vec<(f64, Vec<u8>)> {
        frames
            .iter()
            .filter(|(_, _, f)| f.id() == id)
            .map(|(t, _, f)| (*t, f.data().to_vec()))
            .collect()
    };
    // The independent record: the mode switch once, 50 commands with the
    // protocol's bytes at about 20 ms, the chassis's own frames, the E-stop.
    assert_eq!(of(0x421).len(), 1, "{text}");
    let commands = of(MOTION_COMMAND);
    assert_eq!(commands.len(), 50);
    let expected = motion_command_frame(v, w, [1.5, 2.0]);
    assert!(commands.iter().all(|(_, d)| d == expected.data()));
    let mut gaps: Vec<f64> = commands.windows(2).map(|p| p[1].0 - p[0].0).collect();
    gaps.sort_by(|a, b| a.total_cmp(b));
    let median = gaps[gaps.len() / 2];
    assert!(
        (0.010..0.040).contains(&median),
        "median command period {median} s"
    );
    let motion = of(0x221);
    assert!(motion.len() >= 25, "{} motion-state frames", motion.len());
    assert!(of(0x311).len() >= 25);
    let system = of(0x211);
    assert!(system.len() >= 5, "{} system-state frames", system.len());
    assert_eq!(system.last().unwrap().1, vec![1, 1, 1, 0, 0, 0, 0, 0]);
    println!(
        "vcan: {} frames recorded, command period median {:.1} ms, {} motion states, {} system states",
        frames.len(),
        median * 1e3,
        motion.len(),
        system.len()
    );
}
