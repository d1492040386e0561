//! `ridgeline teleop --keyboard | --gamepad`: drive the robot by hand. A
//! separate process that publishes [`Teleop`] commands at 50 Hz and shows
//! the firmware's status. The keys' meaning is a plain state machine
//! ([`Keyboard`]); the terminal and the bus are the loop around it.
//!
//! Keys: ↑/w faster, ↓/s slower (or backward), ←/a turn left, →/d turn
//! right, each a step; space stops; r starts or stops recording a
//! demonstration; q quits. The dead-man is held while keys come: a key
//! within [`KEYBOARD_DEADMAN_S`] (hold `h`, which changes nothing, or any
//! key, which repeats while held). Released, the UI sends the dead-man
//! released and its command falls to zero; if the process ends or hangs,
//! the commands stop coming. Either way the firmware's supervisor stops
//! the robot.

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
    /// When the last key came (s, the caller's clock).
    last_key_s: Option<f64>,
}

/// The keyboard's dead-man: held while a key came within this long (a
/// held key repeats; `h` changes nothing else).
pub const KEYBOARD_DEADMAN_S: f64 = 1.0;

impl Keyboard {
    /// At rest, within `[v_max m/s, ω_max rad/s]`, the dead-man released.
    pub fn new(limits: [f64; 2]) -> Self {
        Self {
            v_m_s: 0.0,
            omega_rad_s: 0.0,
            limits,
            last_key_s: None,
        }
    }

    /// Whether the dead-man is held at `now_s`: a key within
    /// [`KEYBOARD_DEADMAN_S`]. Released, the command falls to zero (the
    /// operator steps it up again).
    pub fn held(&mut self, now_s: f64) -> bool {
        let held = self
            .last_key_s
            .is_some_and(|t| now_s - t <= KEYBOARD_DEADMAN_S);
        if !held {
            (self.v_m_s, self.omega_rad_s) = (0.0, 0.0);
        }
        held
    }

    /// Take one key press (or repeat) at `now_s`.
    pub fn key(&mut self, code: KeyCode, modifiers: KeyModifiers, now_s: f64) -> KeyAction {
        self.last_key_s = Some(now_s);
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
            KeyCode::Char('h') | KeyCode::Enter => {}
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
pub fn screen(k: &Keyboard, held: bool, status: Option<&Status>, sent: u64) -> Vec<String> {
    let mut lines = vec![
        "ridgeline teleop — hold h (or keys) to drive; ↑/w ↓/s speed, ←/a →/d turn, space stop, r record, q quit".to_string(),
        format!(
            "command   {:+.2} m/s  {:+.2} rad/s   ({sent} sent); dead-man {}",
            k.v_m_s,
            k.omega_rad_s,
            if held { "held" } else { "released" }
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
        let _ = writeln!(std::io::stdout());
    }
}

/// The teleop process's end of the bus: commands and recording requests
/// out, the firmware's status in.
struct Link {
    commands: iceoryx2::port::publisher::Publisher<Ipc, Teleop, ()>,
    records: iceoryx2::port::publisher::Publisher<Ipc, RecordRequest, ()>,
    statuses: iceoryx2::port::subscriber::Subscriber<Ipc, Status, ()>,
    _node: iceoryx2::node::Node<Ipc>,
    seq: u64,
    /// The set `r` records into (empty: the firmware's `recording.set`).
    set: String,
    /// The firmware's newest status.
    status: Option<Status>,
}

impl Link {
    fn new(config: &Config, sim: bool, set: &str) -> Result<Self> {
        crate::files::recording::check_set_name(if set.is_empty() {
            &config.recording.set
        } else {
            set
        })?;
        let domain = domain(&config.runtime, sim);
        let (node, _) = bus::node::<Ipc>("teleop", &domain)?;
        Ok(Self {
            commands: publisher(&node, topic::TELEOP)?,
            records: publisher(&node, topic::RECORD)?,
            statuses: subscriber(&node, topic::STATUS)?,
            _node: node,
            seq: 0,
            set: set.to_string(),
            status: None,
        })
    }

    fn send(&mut self, [v, w]: [f64; 2], deadman: bool) -> Result<()> {
        self.seq += 1;
        let seq = self.seq;
        publish_in_place(&self.commands, |t: &mut Teleop| {
            *t = Teleop {
                _pad: Default::default(),
                seq,
                stamp_ns: monotonic_ns(),
                v_m_s: v,
                omega_rad_s: w,
                deadman: u8::from(deadman),
            };
            Ok::<_, std::convert::Infallible>(())
        })?;
        if let Some(s) = latest_status(&self.statuses)? {
            self.status = Some(s);
        }
        Ok(())
    }

    /// The dead-man released, said a few times: the robot stops at once
    /// rather than after the timeout.
    fn release(&mut self) -> Result<()> {
        for _ in 0..3 {
            self.send([0.0; 2], false)?;
        }
        Ok(())
    }

    /// Start a recording, or stop the one the firmware says it makes.
    fn toggle_recording(&mut self) -> Result<()> {
        let start = self.status.as_ref().is_none_or(|s| s.recording == 0);
        self.seq += 1;
        let (seq, set) = (self.seq, &self.set);
        publish_in_place(&self.records, |r: &mut RecordRequest| {
            *r = RecordRequest {
                seq,
                start: u8::from(start),
                ..RecordRequest::default()
            };
            put_text(&mut r.set, set);
            Ok::<_, std::convert::Infallible>(())
        })?;
        Ok(())
    }
}

/// `ridgeline teleop --keyboard [--sim] [--set NAME]`: until q; `r`
/// records into `set` (empty: `recording.set`).
pub fn keyboard(config: &Config, sim: bool, set: &str) -> Result<()> {
    let mut link = Link::new(config, sim, set)?;
    let c = &config.supervisor;
    let mut k = Keyboard::new([c.teleop_v_max_m_s, c.teleop_omega_max_rad_s]);
    crossterm::terminal::enable_raw_mode().context(
        "cannot put the terminal in raw mode: run `ridgeline teleop --keyboard` in a terminal",
    )?;
    let _restore = RawMode;
    let period = Duration::from_millis(20);
    let mut drawn = Instant::now() - Duration::from_secs(1);
    let mut next = Instant::now();
    let t0 = Instant::now();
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
                match k.key(code, modifiers, t0.elapsed().as_secs_f64()) {
                    KeyAction::Quit => return link.release(),
                    KeyAction::Record => link.toggle_recording()?,
                    KeyAction::Command | KeyAction::Ignored => {}
                }
            }
        }
        next += period;
        let held = k.held(t0.elapsed().as_secs_f64());
        link.send([k.v_m_s, k.omega_rad_s], held)?;
        if drawn.elapsed() >= Duration::from_millis(100) {
            drawn = Instant::now();
            let mut out = std::io::stdout();
            crossterm::queue!(
                out,
                crossterm::cursor::MoveTo(0, 0),
                crossterm::terminal::Clear(crossterm::terminal::ClearType::All)
            )?;
            for (row, line) in screen(&k, held, link.status.as_ref(), link.seq)
                .iter()
                .enumerate()
            {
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

/// A gamepad as the teleop process reads it: the left stick's y (up +1),
/// the right stick's x (right +1), the dead-man (left shoulder) held.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pad {
    pub left_y: f32,
    pub right_x: f32,
    pub deadman: bool,
}

/// Stick travel ignored around the centre.
pub const DEAD_ZONE: f32 = 0.1;

/// The command of a pad: speed from the left stick, turn rate from the
/// right (right turns clockwise, ω < 0), each linear from the dead zone's
/// edge to full travel at `limits` (m/s, rad/s); zero and released
/// without the dead-man.
pub fn pad_command(p: Pad, limits: [f64; 2]) -> ([f64; 2], bool) {
    if !p.deadman {
        return ([0.0; 2], false);
    }
    let shape = |a: f32| -> f64 {
        let a = if a.is_finite() {
            a.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        if a.abs() < DEAD_ZONE {
            0.0
        } else {
            f64::from((a - DEAD_ZONE * a.signum()) / (1.0 - DEAD_ZONE))
        }
    };
    (
        [shape(p.left_y) * limits[0], -shape(p.right_x) * limits[1]],
        true,
    )
}

/// `ridgeline teleop --gamepad [--sim] [--set NAME]`: hold the left
/// shoulder (the dead-man) and steer with the sticks; Start records,
/// Select quits; until then or Ctrl-C.
#[cfg(feature = "gamepad")]
pub fn gamepad(config: &Config, sim: bool, set: &str) -> Result<()> {
    use gilrs::{Axis, Button, EventType, Gilrs};
    let mut gilrs = Gilrs::new().map_err(|e| anyhow::anyhow!("cannot read gamepads: {e}"))?;
    let began = Instant::now();
    let id = loop {
        while gilrs.next_event().is_some() {}
        if let Some((id, _)) = gilrs.gamepads().next() {
            break id;
        }
        if began.elapsed() > Duration::from_secs(5) {
            anyhow::bail!(
                "no gamepad found within 5 s: plug one in (it shows as /dev/input/by-id/*-event-joystick) \
                 and let this user read /dev/input/event* (group input)"
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut link = Link::new(config, sim, set)?;
    crate::runtime::stop::install()?;
    crate::runtime::stop::cooperate();
    let stop = crate::runtime::stop::flag();
    crate::say!(
        "gamepad {}: hold the left shoulder (dead-man) and steer with the sticks; Start records, Select quits",
        gilrs.gamepad(id).name()
    )?;
    let c = &config.supervisor;
    let limits = [c.teleop_v_max_m_s, c.teleop_omega_max_rad_s];
    let period = Duration::from_millis(20);
    let (mut next, mut said) = (Instant::now(), Instant::now());
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        while let Some(e) = gilrs.next_event() {
            match e.event {
                EventType::ButtonPressed(Button::Start, _) if e.id == id => {
                    link.toggle_recording()?
                }
                EventType::ButtonPressed(Button::Select, _) if e.id == id => {
                    return link.release();
                }
                EventType::Disconnected if e.id == id => {
                    crate::say!("the gamepad is gone: stopping")?
                }
                _ => {}
            }
        }
        let pad = gilrs.connected_gamepad(id).map_or(Pad::default(), |g| Pad {
            left_y: g.value(Axis::LeftStickY),
            right_x: g.value(Axis::RightStickX),
            deadman: g.is_pressed(Button::LeftTrigger),
        });
        let (command, held) = pad_command(pad, limits);
        link.send(command, held)?;
        if said.elapsed() >= Duration::from_secs(1) {
            said = Instant::now();
            let k = Keyboard {
                v_m_s: command[0],
                omega_rad_s: command[1],
                ..Keyboard::new(limits)
            };
            crate::say!(
                "{}",
                screen(&k, held, link.status.as_ref(), link.seq)[1..].join(" | ")
            )?;
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    link.release()
}

/// Without the `gamepad` feature (it needs libudev to build).
#[cfg(not(feature = "gamepad"))]
pub fn gamepad(_config: &Config, _sim: bool, _set: &str) -> Result<()> {
    anyhow::bail!(
        "this ridgeline was built without gamepad support: build it with \
         `cargo build --release --features gamepad` (needs libudev: apt install libudev-dev pkg-config), \
         or drive with --keyboard"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_step_the_command_within_the_limits_and_space_stops() {
        let mut k = Keyboard::new([0.3, 0.2]);
        let none = KeyModifiers::NONE;
        let mut t = 0.0;
        let mut key = |k: &mut Keyboard, c: KeyCode, m: KeyModifiers| {
            t += 0.1;
            k.key(c, m, t)
        };
        for _ in 0..5 {
            assert_eq!(key(&mut k, KeyCode::Up, none), KeyAction::Command);
        }
        assert_eq!(k.v_m_s, 0.3, "held at the limit");
        key(&mut k, KeyCode::Char('s'), none);
        key(&mut k, KeyCode::Down, none);
        key(&mut k, KeyCode::Down, none);
        assert_eq!(k.v_m_s, 0.0, "whole steps come back to exactly 0");
        key(&mut k, KeyCode::Down, none);
        assert!((k.v_m_s + 0.1).abs() < 1e-12, "backward");
        key(&mut k, KeyCode::Left, none);
        key(&mut k, KeyCode::Char('a'), none);
        key(&mut k, KeyCode::Char('a'), none);
        assert_eq!(k.omega_rad_s, 0.2);
        key(&mut k, KeyCode::Right, none);
        assert!((k.omega_rad_s - 0.1).abs() < 1e-12);
        assert_eq!(key(&mut k, KeyCode::Char(' '), none), KeyAction::Command);
        assert_eq!((k.v_m_s, k.omega_rad_s), (0.0, 0.0));
        assert_eq!(key(&mut k, KeyCode::Char('x'), none), KeyAction::Ignored);
        assert_eq!(key(&mut k, KeyCode::Char('q'), none), KeyAction::Quit);
        assert_eq!(
            key(&mut k, KeyCode::Char('c'), KeyModifiers::CONTROL),
            KeyAction::Quit
        );
    }

    #[test]
    fn the_keyboard_dead_man_is_held_while_keys_come_and_released_it_zeroes() {
        let mut k = Keyboard::new([1.0, 1.0]);
        assert!(!k.held(0.0), "released until a key comes");
        k.key(KeyCode::Up, KeyModifiers::NONE, 1.0);
        k.key(KeyCode::Up, KeyModifiers::NONE, 1.5);
        assert!(k.held(2.0));
        assert!((k.v_m_s - 0.2).abs() < 1e-12);
        // `h` holds it without changing the command.
        k.key(KeyCode::Char('h'), KeyModifiers::NONE, 2.4);
        assert!(k.held(3.3) && (k.v_m_s - 0.2).abs() < 1e-12);
        // No key for longer than the dead-man's time: released, at rest.
        assert!(!k.held(3.5));
        assert_eq!((k.v_m_s, k.omega_rad_s), (0.0, 0.0));
    }

    #[test]
    fn the_sticks_give_speed_and_turn_rate_only_with_the_dead_man() {
        let limits = [1.0, 0.5];
        let held = |left_y, right_x| Pad {
            left_y,
            right_x,
            deadman: true,
        };
        assert_eq!(pad_command(held(0.05, -0.08), limits), ([0.0, 0.0], true));
        assert_eq!(pad_command(held(1.0, 1.0), limits), ([1.0, -0.5], true));
        let ([v, w], _) = pad_command(held(-0.55, -0.55), limits);
        assert!((v + 0.5).abs() < 1e-6 && (w - 0.25).abs() < 1e-6, "{v} {w}");
        assert_eq!(pad_command(held(7.0, f32::NAN), limits), ([1.0, 0.0], true));
        let released = Pad {
            deadman: false,
            ..held(1.0, 1.0)
        };
        assert_eq!(pad_command(released, limits), ([0.0, 0.0], false));
    }

    #[test]
    fn the_screen_says_whether_the_firmware_is_heard() {
        let k = Keyboard::new([1.0, 1.0]);
        let lines = screen(&k, false, None, 0);
        assert!(lines.iter().any(|l| l.contains("not heard yet")));
        let s = Status {
            mode: Mode::Teleop.code(),
            measured: [0.25, 0.0],
            ..Status::default()
        };
        let lines = screen(&k, true, Some(&s), 7);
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
