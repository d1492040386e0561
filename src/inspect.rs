//! `ridgeline inspect`: field tools that decode what a device sends, one
//! JSON line per message, with the same drivers the firmware uses.

use std::io::{BufRead, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ridgeline_hal::agilex::{ControlMode, DecodeError, Feedback, Switch, VehicleState, decode};
use ridgeline_hal::can::{CanBus, CanErrorKind, CanFrame, parse_candump};
use serde_json::{Value, json};

fn mode_name(m: ControlMode) -> &'static str {
    match m {
        ControlMode::Standby => "standby",
        ControlMode::Can => "can",
        ControlMode::Uart => "uart",
        ControlMode::Rc => "rc",
    }
}

fn switch_name(s: Switch) -> Value {
    match s {
        Switch::Up => json!("up"),
        Switch::Middle => json!("middle"),
        Switch::Down => json!("down"),
        Switch::Unknown(b) => json!(b),
    }
}

/// One chassis frame as a JSON object: time, id, raw bytes, and what it says.
pub fn chassis_json(t_s: f64, frame: &CanFrame) -> Value {
    let raw: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
    let mut v = json!({"t": t_s, "id": format!("{:03X}", frame.id()), "data": raw});
    let decoded = match decode(frame) {
        Ok(Feedback::System(s)) => json!({
            "kind": "system_state",
            "vehicle": match s.vehicle {
                VehicleState::Normal => "normal",
                VehicleState::EStop => "e_stop",
                VehicleState::Exception => "exception",
            },
            "mode": mode_name(s.mode),
            "battery_v": s.battery_v,
            "error_bytes": format!("{:02X}{:02X}", s.error_bytes[0], s.error_bytes[1]),
            "count": s.count,
        }),
        Ok(Feedback::Motion(m)) => {
            json!({"kind": "motion_state", "v_m_s": m.v_m_s, "omega_rad_s": m.omega_rad_s})
        }
        Ok(Feedback::Odometry(o)) => {
            json!({"kind": "odometry", "left_m": o.left_m, "right_m": o.right_m})
        }
        Ok(Feedback::ActuatorHs(a)) => json!({
            "kind": "actuator_hs", "motor": a.motor + 1, "rpm": a.rpm,
            "current_a": a.current_a, "pulses": a.pulses,
        }),
        Ok(Feedback::ActuatorLs(a)) => json!({
            "kind": "actuator_ls", "motor": a.motor + 1,
            "driver_voltage_v": a.driver_voltage_v,
            "driver_temperature_c": a.driver_temperature_c,
            "motor_temperature_c": a.motor_temperature_c,
            "driver_state": a.driver_state,
        }),
        Ok(Feedback::Rc(r)) => json!({
            "kind": "rc_state",
            "switches": r.switches.map(switch_name),
            "sticks": r.sticks,
            "var_a": r.var_a,
        }),
        Ok(Feedback::Light(_)) => json!({"kind": "light_state"}),
        Ok(Feedback::HostCommand(id)) => {
            let d = frame.data();
            match id {
                0x111 if d.len() >= 4 => json!({
                    "kind": "motion_command",
                    "v_m_s": i16::from_be_bytes([d[0], d[1]]) as f64 / 1000.0,
                    "omega_rad_s": i16::from_be_bytes([d[2], d[3]]) as f64 / 1000.0,
                }),
                0x421 if !d.is_empty() => json!({"kind": "control_mode", "mode_byte": d[0]}),
                _ => json!({"kind": "host_command"}),
            }
        }
        Err(e @ (DecodeError::UnknownId { .. } | DecodeError::Extended { .. })) => {
            json!({"kind": "unknown", "why": e.to_string()})
        }
        Err(e) => json!({"kind": "malformed", "why": e.to_string()}),
    };
    if let (Value::Object(a), Value::Object(b)) = (&mut v, decoded) {
        a.extend(b);
    }
    v
}

/// What `inspect can` read.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct CanSummary {
    pub frames: u64,
    pub unknown: u64,
    pub malformed: u64,
    /// Log lines that are not candump frames (skipped, with a warning).
    pub bad_lines: u64,
}

impl CanSummary {
    fn count(&mut self, line: &Value) {
        self.frames += 1;
        match line["kind"].as_str() {
            Some("unknown") => self.unknown += 1,
            Some("malformed") => self.malformed += 1,
            _ => {}
        }
    }
}

/// Decode a `candump -L` log: one JSON line per frame into `out`; lines
/// that are not frames are skipped with a warning naming the line number.
pub fn inspect_candump(log: &Path, frames: Option<u64>, out: &mut dyn Write) -> Result<CanSummary> {
    let file =
        std::fs::File::open(log).with_context(|| format!("{}: cannot open", log.display()))?;
    let mut summary = CanSummary::default();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line =
            line.with_context(|| format!("{}: cannot read line {}", log.display(), n + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        match parse_candump(&line) {
            Ok((t, _, frame)) => {
                let v = chassis_json(t, &frame);
                summary.count(&v);
                writeln!(out, "{v}")?;
            }
            Err(e) => {
                log::warn!("{}:{}: skipped: {e}", log.display(), n + 1);
                summary.bad_lines += 1;
            }
        }
        if frames.is_some_and(|f| summary.frames >= f) {
            break;
        }
    }
    Ok(summary)
}

/// Decode a live bus: one JSON line per frame until `frames` frames or
/// `seconds` have passed (whichever first; neither: until interrupted).
pub fn inspect_bus(
    bus: &mut dyn CanBus,
    frames: Option<u64>,
    seconds: Option<f64>,
    out: &mut dyn Write,
) -> Result<CanSummary> {
    let t0 = Instant::now();
    let mut summary = CanSummary::default();
    loop {
        if frames.is_some_and(|f| summary.frames >= f)
            || seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s)
        {
            return Ok(summary);
        }
        match bus.receive(Duration::from_millis(100)) {
            Ok(frame) => {
                let v = chassis_json(t0.elapsed().as_secs_f64(), &frame);
                summary.count(&v);
                writeln!(out, "{v}")?;
            }
            Err(e) if e.kind() == CanErrorKind::Timeout => {}
            Err(e) if e.kind() == CanErrorKind::BusError => log::warn!("{e}"),
            Err(e) => return Err(e).context("reading the CAN bus"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_candump_log_becomes_json_lines_and_bad_lines_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("bus.log");
        std::fs::write(
            &log,
            "(1700000000.000000) can0 421#0100000000000000\n\
             (1700000000.020000) can0 111#0096000000000000 T\n\
             (1700000000.030000) can0 211#0101010000000007 R\n\
             garbage\n\
             (1700000000.040000) can0 221#00\n\
             (1700000000.050000) can0 7FF#00\n",
        )
        .unwrap();
        let mut out = Vec::new();
        let s = inspect_candump(&log, None, &mut out).unwrap();
        assert_eq!(
            s,
            CanSummary {
                frames: 5,
                unknown: 1,
                malformed: 1,
                bad_lines: 1
            }
        );
        let lines: Vec<Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines[0]["kind"], "control_mode");
        assert_eq!(lines[1]["kind"], "motion_command");
        assert_eq!(lines[1]["v_m_s"], 0.15);
        assert_eq!(lines[2]["vehicle"], "e_stop");
        assert_eq!(lines[2]["mode"], "can");
        assert_eq!(lines[2]["count"], 7);
        assert_eq!(lines[3]["kind"], "malformed");
        assert_eq!(lines[4]["kind"], "unknown");
        let mut out = Vec::new();
        assert_eq!(inspect_candump(&log, Some(2), &mut out).unwrap().frames, 2);
    }
}
