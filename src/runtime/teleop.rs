//! `ridgeline teleop --keyboard`: drive the robot by hand. A separate
//! process that publishes [`Teleop`] commands at 50 Hz and shows the
//! firmware's status. The keys' meaning is a plain state machine
//! ([`Keyboard`]); the terminal and the bus are the loop around it.
//!
//! Keys: ↑/w faster, ↓/s slower (or backward), ←/a turn left, →/d turn
//! right, each a step; space stops; r starts or stops recording a
//! demonstration; q quits. The dead-man is held while
//! the UI runs: if the process ends or hangs, the commands stop coming and
//! the firmware's supervisor stops the robot after
//! `supervisor.teleop_timeout_ms`.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use crate::config::Config;
use crate::runtime::bus::{self, publish_in_place, publisher, subscriber, topic};
use crate::runtime::clock::monotonic_ns;
use crate::runtime::messages::{RecordRequest, Status, Teleop, put_text};
use crate::runtime::pipeline::Ipc;
use crate::runtime::run::{domain, latest_status};
use crate::runtime::supervisor::{Mode, Reason};

/// Speed and turn-rate steps of one key press (m/s, rad/s).
pub const V_STEP_M_S: f64 = 0.1;
pub const OMEGA_STEP_RAD_S: f64 = 0.1;

/// What a key asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyAction {
    /// The command changed (or stayed at a limit).
    Command,
    /// Start or stop recording.
    Record,
    Quit,
    /// A key with no meaning here.
    Ignored,
}

/// The keyboard's command: speed and turn rate changed in steps, within
/// the supervisor's teleop limits (which it enforces again).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyboard {
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    limits: [f64; 2],
}

impl Keyboard {
    /// At rest, within `[v_max m/s, ω_max rad/s]`.
    pub fn new(limits: [f64; 2]) -> Self {
        Self {
            v_m_s: 0.0,
            omega_rad_s: 0.0,
            limits,
        }
    }

    /// Take one key press.
    pub fn key(&mut self, code: KeyCode, modifiers: KeyModifiers) -> KeyAction {
        let [vm, wm] = self.limits;
        let step = |x: f64, d: f64, max: f64| {
            // Whole steps, so that repeated presses come back to exactly 0.
            (((x + d) / d.abs()).round() * d.abs()).clamp(-max, max)
        };
        match code {
            KeyCode::Up | KeyCode::Char('w') => self.v_m_s = step(self.v_m_s, V_STEP_M_S, vm),
            KeyCode::Down | KeyCode::Char('s') => self.v_m_s = step(self.v_m_s, -V_STEP_M_S, vm),
            KeyCode::Left | KeyCode::Char('a') => {
                self.omega_rad_s = step(self.omega_rad_s, OMEGA_STEP_RAD_S, wm)
            }
            KeyCode::Right | KeyCode::Char('d') => {
                self.omega_rad_s = step(self.omega_rad_s, -OMEGA_STEP_RAD_S, wm)
            }
            KeyCode::Char(' ') => (self.v_m_s, self.omega_rad_s) = (0.0, 0.0),
            KeyCode::Char('r') => return KeyAction::Record,
            KeyCode::Char('q') | KeyCode::Esc => return KeyAction::Quit,
            KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => {
                return KeyAction::Quit;
            }
            _ => return KeyAction::Ignored,
        }
        KeyAction::Command
    }
}

/// The screen's lines for the keyboard's command and the firmware's
/// status (`None`: none heard yet).
pub fn screen(k: &Keyboard, status: Option<&Status>, sent: u64) -> Vec<String> {
    let mut lines = vec![
        "ridgeline teleop — ↑/w ↓/s speed, ←/a →/d turn, space stop, r record, q quit".to_string(),
        format!(
            "command   {:+.2} m/s  {:+.2} rad/s   ({sent} sent)",
            k.v_m_s, k.omega_rad_s
        ),
    ];
    match status {
        None => lines.push("firmware  not heard yet (is `ridgeline run` running?)".into()),
        Some(s) => {
            let mode = Mode::from_code(s.mode).map_or("?", Mode::name);
            let reason =
                Reason::from_code(s.reason).map_or(String::new(), |r| format!(" ({})", r.name()));
            let hint = if s.mode == Mode::Standby.code() && (k.v_m_s, k.omega_rad_s) != (0.0, 0.0) {
                "   — space to take over (teleop starts from a zero command)"
            } else {
                ""
            };
            lines.push(format!("mode      {mode}{reason}{hint}"));
            lines.push(format!(
                "written   {:+.2} m/s  {:+.2} rad/s   measured {:+.2} m/s  {:+.2} rad/s",
                s.command[0], s.command[1], s.measured[0], s.measured[1]
            ));
            lines.push(format!(
                "pose      ({:.2}, {:.2}) m, yaw {:+.2} rad   battery {:.1} V",
                s.pose[0], s.pose[1], s.pose[2], s.battery_v
            ));
            lines.push(format!(
                "faults    {} CAN write errors; pose age {:.0} ms, LiDAR age {:.0} ms",
                s.can_write_errors, s.pose_age_ms, s.lidar_age_ms
            ));
            lines.push(format!(
                "recording {}; {} demonstrations in the set{}",
                if s.recording == 1 {
                    format!("ON, {} poses", s.recorded_poses)
                } else {
                    "off".to_string()
                },
                s.demos,
                if s.record_error().is_empty() {
                    String::new()
                } else {
                    format!("; {}", s.record_error())
                }
            ));
        }
    }
    lines
}

/// Restores the terminal however the UI ends.
struct RawMode;

impl Drop for RawMode {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
        let _ = crossterm::execute!(std::io::stdout(), crossterm::cursor::Show);
        println!();
    }
}

/// `ridgeline teleop --keyboard [--sim] [--set NAME]`: until q; `r`
/// records into `set` (empty: `recording.set`).
pub fn keyboard(config: &Config, sim: bool, set: &str) -> Result<()> {
    crate::files::recording::check_set_name(if set.is_empty() {
        &config.recording.set
    } else {
        set
    })?;
    let domain = domain(&config.runtime, sim);
    let (node, _) = bus::node::<Ipc>("teleop", &domain)?;
    let commands = publisher::<_, Teleop>(&node, topic::TELEOP)?;
    let records = publisher::<_, RecordRequest>(&node, topic::RECORD)?;
    let statuses = subscriber::<_, Status>(&node, topic::STATUS)?;
    let c = &config.supervisor;
    let mut k = Keyboard::new([c.teleop_v_max_m_s, c.teleop_omega_max_rad_s]);
    crossterm::terminal::enable_raw_mode().context(
        "cannot put the terminal in raw mode: run `ridgeline teleop --keyboard` in a terminal",
    )?;
    let _restore = RawMode;
    let period = Duration::from_millis(20);
    let (mut seq, mut status, mut drawn) = (0u64, None, Instant::now() - Duration::from_secs(1));
    let mut next = Instant::now();
    let send = |seq: u64, k: &Keyboard, deadman: u8| {
        publish_in_place(&commands, |t: &mut Teleop| {
            *t = Teleop {
                seq,
                stamp_ns: monotonic_ns(),
                v_m_s: k.v_m_s,
                omega_rad_s: k.omega_rad_s,
                deadman,
            };
            Ok::<_, std::convert::Infallible>(())
        })
    };
    loop {
        // Keys until the next send.
        while let Some(wait) = next.checked_duration_since(Instant::now()) {
            if !event::poll(wait).context("reading the terminal")? {
                break;
            }
            if let Event::Key(KeyEvent {
                code,
                modifiers,
                kind: KeyEventKind::Press | KeyEventKind::Repeat,
                ..
            }) = event::read().context("reading the terminal")?
            {
                match k.key(code, modifiers) {
                    KeyAction::Quit => {}
                    KeyAction::Record => {
                        // The opposite of what the firmware says it does.
                        let start = status.as_ref().is_none_or(|s: &Status| s.recording == 0);
                        seq += 1;
                        publish_in_place(&records, |r: &mut RecordRequest| {
                            *r = RecordRequest {
                                seq,
                                start: u8::from(start),
                                ..RecordRequest::default()
                            };
                            put_text(&mut r.set, set);
                            Ok::<_, std::convert::Infallible>(())
                        })?;
                        continue;
                    }
                    _ => continue,
                }
                // The dead-man released, said a few times: the robot stops
                // at once rather than after the timeout.
                k = Keyboard::new(k.limits);
                for _ in 0..3 {
                    seq += 1;
                    send(seq, &k, 0)?;
                }
                return Ok(());
            }
        }
        next += period;
        seq += 1;
        send(seq, &k, 1)?;
        if let Some(s) = latest_status(&statuses)? {
            status = Some(s);
        }
        if drawn.elapsed() >= Duration::from_millis(100) {
            drawn = Instant::now();
            let mut out = std::io::stdout();
            crossterm::queue!(
                out,
                crossterm::cursor::MoveTo(0, 0),
                crossterm::terminal::Clear(crossterm::terminal::ClearType::All)
            )?;
            for (row, line) in screen(&k, status.as_ref(), seq).iter().enumerate() {
                crossterm::queue!(
                    out,
                    crossterm::cursor::MoveTo(0, row as u16),
                    crossterm::style::Print(line)
                )?;
            }
            out.flush()?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_step_the_command_within_the_limits_and_space_stops() {
        let mut k = Keyboard::new([0.3, 0.2]);
        let none = KeyModifiers::NONE;
        for _ in 0..5 {
            assert_eq!(k.key(KeyCode::Up, none), KeyAction::Command);
        }
        assert_eq!(k.v_m_s, 0.3, "held at the limit");
        k.key(KeyCode::Char('s'), none);
        k.key(KeyCode::Down, none);
        k.key(KeyCode::Down, none);
        assert_eq!(k.v_m_s, 0.0, "whole steps come back to exactly 0");
        k.key(KeyCode::Down, none);
        assert!((k.v_m_s + 0.1).abs() < 1e-12, "backward");
        k.key(KeyCode::Left, none);
        k.key(KeyCode::Char('a'), none);
        k.key(KeyCode::Char('a'), none);
        assert_eq!(k.omega_rad_s, 0.2);
        k.key(KeyCode::Right, none);
        assert!((k.omega_rad_s - 0.1).abs() < 1e-12);
        assert_eq!(k.key(KeyCode::Char(' '), none), KeyAction::Command);
        assert_eq!((k.v_m_s, k.omega_rad_s), (0.0, 0.0));
        assert_eq!(k.key(KeyCode::Char('x'), none), KeyAction::Ignored);
        assert_eq!(k.key(KeyCode::Char('q'), none), KeyAction::Quit);
        assert_eq!(
            k.key(KeyCode::Char('c'), KeyModifiers::CONTROL),
            KeyAction::Quit
        );
    }

    #[test]
    fn the_screen_says_whether_the_firmware_is_heard() {
        let k = Keyboard::new([1.0, 1.0]);
        let lines = screen(&k, None, 0);
        assert!(lines.iter().any(|l| l.contains("not heard yet")));
        let s = Status {
            mode: Mode::Teleop.code(),
            measured: [0.25, 0.0],
            ..Status::default()
        };
        let lines = screen(&k, Some(&s), 7);
        assert!(
            lines.iter().any(|l| l.contains("mode      teleop")),
            "{lines:?}"
        );
        assert!(
            lines.iter().any(|l| l.contains("measured +0.25 m/s")),
            "{lines:?}"
        );
    }
}
