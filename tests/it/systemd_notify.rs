//! The service's messages to systemd, read by a fake service manager on a
//! Unix datagram socket (NOTIFY_SOCKET): READY=1 with the status, the mode
//! as STATUS=, and WATCHDOG=1 only while the control loop ticks. One test
//! in its own binary: it sets process-wide environment variables.

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use ridgeline::runtime::service::{Watchdog, notify_mode, notify_ready};
use ridgeline::runtime::supervisor::Mode;

fn next(socket: &UnixDatagram) -> Option<String> {
    let mut buf = [0u8; 512];
    socket
        .recv(&mut buf)
        .ok()
        .map(|n| String::from_utf8_lossy(&buf[..n]).into_owned())
}

#[test]
fn ready_status_and_a_watchdog_that_needs_ticks() {
    // Outside systemd everything is a quiet no-op.
    notify_ready("starting").unwrap();
    let mut idle = Watchdog::from_env();
    assert_eq!(idle.period(), None);
    assert!(!idle.pet(5).unwrap());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify");
    let manager = UnixDatagram::bind(&path).unwrap();
    manager
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    // SAFETY: this test binary has this one test; no other thread reads
    // the environment.
    unsafe {
        std::env::set_var("NOTIFY_SOCKET", &path);
        std::env::set_var("WATCHDOG_USEC", "500000");
        std::env::set_var("WATCHDOG_PID", std::process::id().to_string());
    }
    notify_ready("control loop running").unwrap();
    assert_eq!(
        next(&manager).unwrap(),
        "READY=1\nSTATUS=control loop running\n"
    );
    notify_mode(Mode::SafeStop, Some("stale pose")).unwrap();
    assert_eq!(next(&manager).unwrap(), "STATUS=safe-stop (stale pose)\n");

    let mut watchdog = Watchdog::from_env();
    assert_eq!(watchdog.period(), Some(Duration::from_millis(250)));
    // Ticking: pets. Stalled (same tick count): silence, so systemd's
    // watchdog fires and restarts the service.
    assert!(watchdog.pet(10).unwrap());
    assert_eq!(next(&manager).unwrap(), "WATCHDOG=1\n");
    assert!(!watchdog.pet(10).unwrap());
    assert_eq!(next(&manager), None);
    assert!(watchdog.pet(11).unwrap());
    assert_eq!(next(&manager).unwrap(), "WATCHDOG=1\n");
}
