//! `ridgeline inspect`: field tools that decode what a device sends, one
//! JSON line per message, with the same drivers the firmware uses.

use std::io::{BufRead, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use ridgeline_hal::agilex::{ControlMode, DecodeError, Feedback, Switch, VehicleState, decode};
use ridgeline_hal::can::{CanBus, CanErrorKind, CanFrame, parse_candump};
use ridgeline_hal::sbg::{Log, SbgReader, SolutionStatus};
use ridgeline_hal::stream::{ByteStream, StreamErrorKind};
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
    let raw = frame
        .data()
        .iter()
        .fold(String::with_capacity(16), |mut s, b| {
            use std::fmt::Write as _;
            let _ = write!(s, "{b:02X}");
            s
        });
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

/// The longest `candump -L` line read: a CAN FD frame's is under 200
/// bytes. A longer line is a bad line, skipped without being held.
const MAX_CANDUMP_LINE: usize = 4096;

/// The next line of `input` (without its newline) into `line`: `None` at
/// the end, `Some(false)` for a line longer than [`MAX_CANDUMP_LINE`]
/// (skipped to its end, `line` holding only its start).
fn next_line(input: &mut impl BufRead, line: &mut Vec<u8>) -> std::io::Result<Option<bool>> {
    line.clear();
    let n = input
        .by_ref()
        .take(MAX_CANDUMP_LINE as u64 + 1)
        .read_until(b'\n', line)?;
    if n == 0 {
        return Ok(None);
    }
    if line.last() == Some(&b'\n') {
        line.pop();
        return Ok(Some(true));
    }
    if line.len() <= MAX_CANDUMP_LINE {
        return Ok(Some(true)); // the last line, without a newline
    }
    // Too long: skip to the end of the line without keeping it.
    loop {
        let buf = input.fill_buf()?;
        if buf.is_empty() {
            return Ok(Some(false));
        }
        match buf.iter().position(|&b| b == b'\n') {
            Some(at) => {
                input.consume(at + 1);
                return Ok(Some(false));
            }
            None => {
                let all = buf.len();
                input.consume(all);
            }
        }
    }
}

/// Decode a `candump -L` log: one JSON line per frame into `out`; lines
/// that are not frames (not text, too long, not candump's format) are
/// skipped and counted, with a warning naming the line number. Memory is
/// bounded whatever the log holds: one line at a time.
pub fn inspect_candump(log: &Path, frames: Option<u64>, out: &mut dyn Write) -> Result<CanSummary> {
    let file =
        std::fs::File::open(log).with_context(|| format!("{}: cannot open", log.display()))?;
    let mut input = std::io::BufReader::with_capacity(1 << 16, file);
    let mut summary = CanSummary::default();
    let mut line = Vec::with_capacity(256);
    let mut n = 0u64;
    let bad = |n: u64, why: &dyn std::fmt::Display, summary: &mut CanSummary| {
        log::warn!("{}:{n}: skipped: {why}", log.display());
        summary.bad_lines += 1;
    };
    while let Some(fits) = next_line(&mut input, &mut line)
        .with_context(|| format!("{}: cannot read line {}", log.display(), n + 1))?
    {
        n += 1;
        if !fits {
            bad(
                n,
                &format!("longer than {MAX_CANDUMP_LINE} bytes"),
                &mut summary,
            );
            continue;
        }
        let text = match std::str::from_utf8(&line) {
            Ok(text) => text,
            Err(e) => {
                bad(
                    n,
                    &format!(
                        "not text: a byte that is not UTF-8 at column {}",
                        e.valid_up_to() + 1
                    ),
                    &mut summary,
                );
                continue;
            }
        };
        if text.trim().is_empty() {
            continue;
        }
        match parse_candump(text) {
            Ok((t, _, frame)) => {
                let v = chassis_json(t, &frame);
                summary.count(&v);
                writeln!(out, "{v}")?;
            }
            Err(e) => bad(n, &e, &mut summary),
        }
        if frames.is_some_and(|f| summary.frames >= f) {
            break;
        }
    }
    Ok(summary)
}

/// The longest `--seconds` of the field tools: a year.
pub const MAX_SECONDS: f64 = 365.0 * 86_400.0;

/// A `--seconds` value: a number of seconds, more than 0 and at most
/// [`MAX_SECONDS`] (NaN, infinities, zero and negatives refused).
pub fn parse_seconds(text: &str) -> std::result::Result<Duration, String> {
    let s: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("'{text}' is not a number of seconds"))?;
    if !(s > 0.0 && s <= MAX_SECONDS) {
        return Err(format!(
            "{text} s: the time must be more than 0 and at most {MAX_SECONDS} s (a year)"
        ));
    }
    Ok(Duration::from_secs_f64(s))
}

/// Decode a live bus: one JSON line per frame until `frames` frames or
/// `seconds` have passed (whichever first; neither: until interrupted).
pub fn inspect_bus(
    bus: &mut dyn CanBus,
    frames: Option<u64>,
    seconds: Option<Duration>,
    out: &mut dyn Write,
) -> Result<CanSummary> {
    let t0 = Instant::now();
    let mut summary = CanSummary::default();
    loop {
        if frames.is_some_and(|f| summary.frames >= f)
            || seconds.is_some_and(|s| t0.elapsed() >= s)
            || crate::runtime::stop::requested().is_some()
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

/// An f32 as the f64 of its shortest decimal form, so JSON shows 0.05, not 0.05000000074505806.
fn f(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::NAN)
}

fn fs<const N: usize>(x: [f32; N]) -> [f64; N] {
    x.map(f)
}

fn status_json(s: SolutionStatus) -> Value {
    json!({
        "raw": s.0,
        "mode": format!("{:?}", s.mode()),
        "attitude_valid": s.attitude_valid(),
        "heading_valid": s.heading_valid(),
        "velocity_valid": s.velocity_valid(),
        "position_valid": s.position_valid(),
    })
}

/// One sbgECom log as a JSON object.
pub fn log_json(log: &Log) -> Value {
    match log {
        Log::Status(s) => json!({
            "kind": "status", "time_us": s.time_us, "general": s.general, "com": s.com,
            "com2": s.com2, "aiding": s.aiding, "up_time_s": s.up_time_s, "cpu_percent": s.cpu_percent,
        }),
        Log::UtcTime(u) => json!({
            "kind": "utc_time", "time_us": u.time_us, "status": u.status, "date": u.date,
            "nanosecond": u.nanosecond, "gps_tow_ms": u.gps_tow_ms,
        }),
        Log::ImuData(i) => json!({
            "kind": "imu_data", "time_us": i.time_us, "status": i.status,
            "accel_m_s2": fs(i.accel_m_s2), "gyro_rad_s": fs(i.gyro_rad_s), "temperature_c": f(i.temperature_c),
        }),
        Log::EkfEuler(e) => json!({
            "kind": "ekf_euler", "time_us": e.time_us, "rpy_rad": fs(e.rpy_rad),
            "rpy_std_rad": fs(e.rpy_std_rad), "status": status_json(e.status),
            "mag_decl_incl_rad": e.mag_decl_incl_rad.map(fs),
        }),
        Log::EkfQuat(q) => json!({
            "kind": "ekf_quat", "time_us": q.time_us, "q_wxyz": fs(q.q_wxyz),
            "rpy_std_rad": fs(q.rpy_std_rad), "status": status_json(q.status),
        }),
        Log::EkfNav(n) => json!({
            "kind": "ekf_nav", "time_us": n.time_us, "velocity_ned_m_s": fs(n.velocity_ned_m_s),
            "lat_deg": n.lat_deg, "lon_deg": n.lon_deg, "altitude_m": n.altitude_m,
            "undulation_m": f(n.undulation_m), "position_std_m": fs(n.position_std_m),
            "status": status_json(n.status),
        }),
    }
}

/// Decode an sbgECom byte stream (a file, a FIFO or a serial port): one
/// JSON line per log into `out` until the stream ends, `seconds` pass
/// (however the bytes come: none, or noise without a log) or `logs` logs
/// were printed; then the summary (frames, CRC errors, resyncs, …).
pub fn inspect_ins(
    stream: impl ByteStream,
    logs: Option<u64>,
    seconds: Option<Duration>,
    out: &mut dyn Write,
) -> Result<Value> {
    let end = seconds.map(|s| Instant::now() + s);
    let mut reader = SbgReader::new(stream);
    let mut n = 0u64;
    loop {
        let now = Instant::now();
        if logs.is_some_and(|l| n >= l)
            || end.is_some_and(|e| now >= e)
            || crate::runtime::stop::requested().is_some()
        {
            break;
        }
        let slice = now + Duration::from_millis(200);
        match reader.next_log_until(end.map_or(slice, |e| e.min(slice))) {
            Ok(log) => {
                writeln!(out, "{}", log_json(&log))?;
                n += 1;
            }
            Err(e) if e.kind == StreamErrorKind::Timeout => {}
            Err(e) if e.kind == StreamErrorKind::Closed => break,
            Err(e) => return Err(e).context("reading the INS"),
        }
    }
    let c = reader.counters();
    Ok(json!({"summary": {
        "logs": n, "frames": c.frames, "crc_errors": c.crc_errors, "etx_errors": c.etx_errors,
        "bad_lengths": c.bad_lengths, "resyncs": c.resyncs, "skipped_bytes": c.skipped_bytes,
        "unsupported": reader.unsupported, "short": reader.short,
    }}))
}

/// Decode lidar packets from `source` into frames with `meta`: one JSON
/// line of statistics per complete frame, the first `frames` frames'
/// XYZ (sensor frame, m, NaN for no return; destaggered if asked) into
/// `out_npy` as float32 of shape (frames, rows, columns, 3). A frame is
/// complete when the next one begins, so a capture's last frame is not.
/// Frames are written as they come, one held at a time, so any count
/// fits in memory; a count past what the input holds means "until it
/// ends". `out_npy` is replaced only when the frames are all written;
/// a closed `out` (its reader gone) ends the lines, not the file, and then
/// the command with [`StdoutClosed`](crate::runtime::console::StdoutClosed).
pub fn inspect_lidar(
    meta: ridgeline_hal::ouster::Metadata,
    source: &mut dyn ridgeline_hal::udp::DatagramSource,
    frames: u64,
    destagger: bool,
    out_npy: &Path,
    out: &mut dyn Write,
) -> Result<Value> {
    use ridgeline_hal::ouster::FrameAssembler;
    let (rows, cols) = (meta.pixels_per_column, meta.columns_per_frame);
    let shift = meta.pixel_shift_by_row.clone();
    let mut assembler = FrameAssembler::new(meta);
    let mut buf = vec![0u8; 65_536];
    let mut xyz = crate::files::npy::NpyF32Stream::create(out_npy, &[rows, cols, 3])?;
    let mut refused = 0u64;
    let mut staggered = Vec::new();
    let mut ranges = Vec::with_capacity(rows * cols);
    let mut stdout_closed = false;
    while xyz.items() < frames && crate::runtime::stop::requested().is_none() {
        let len = match source.recv(&mut buf, Duration::from_secs(1)) {
            Ok(len) => len,
            Err(e) if e.kind == StreamErrorKind::Timeout => continue,
            Err(e) if e.kind == StreamErrorKind::Closed => break,
            Err(e) => return Err(e).context("reading lidar packets"),
        };
        let frame = match assembler.push(&buf[..len]) {
            Ok(Some(f)) => f,
            Ok(None) => continue,
            Err(e) => {
                if refused == 0 {
                    log::warn!("a packet was refused: {e}");
                }
                refused += 1;
                continue;
            }
        };
        ranges.clear();
        ranges.extend(frame.range_mm.iter().copied().filter(|&r| r > 0));
        ranges.sort_unstable();
        let pick = |q: f64| {
            ranges
                .get(((ranges.len() as f64 - 1.0) * q) as usize)
                .map(|&r| r as f64 / 1000.0)
        };
        if !stdout_closed {
            let line = json!({
                "frame_id": frame.frame_id,
                "packets": frame.packets,
                "valid_columns": frame.column_valid.iter().filter(|&&v| v).count(),
                "returns": ranges.len() as f64 / (rows * cols) as f64,
                "range_m": {"min": pick(0.0), "median": pick(0.5), "max": pick(1.0)},
            });
            match writeln!(out, "{line}") {
                Ok(()) => {}
                // `… | head -1`: the frames asked for still go into the file.
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => stdout_closed = true,
                Err(e) => return Err(e).context("printing a frame's line"),
            }
        }
        let points = if destagger {
            frame.destagger(&frame.xyz, &shift, &mut staggered);
            &staggered
        } else {
            &frame.xyz
        };
        xyz.push(points.as_flattened())?;
    }
    if xyz.items() == 0 {
        anyhow::bail!(
            "no complete lidar frame in the input ({refused} packets refused): is the metadata that of this recording (profile, columns per frame), and does the input hold at least two frames?"
        );
    }
    let n = xyz.finish()?;
    if stdout_closed {
        // A signal that came as well is the one to report (130, 143).
        crate::runtime::stop::check(|| "the frames until then are in the file".into())?;
        return Err(crate::runtime::console::StdoutClosed.into());
    }
    let c = assembler.counters();
    Ok(json!({"summary": {
        "frames_written": n, "shape": [n, rows, cols, 3], "destaggered": destagger,
        "packets": c.packets, "refused": refused, "crc_errors": c.crc_errors,
        "dropped_packets": c.dropped_packets, "out_of_order": c.out_of_order,
        "kernel_drops": source.kernel_drops(),
        "out": out_npy.display().to_string(),
    }}))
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

    #[test]
    fn an_sbg_recording_becomes_json_lines_with_its_counters() {
        use ridgeline_hal::sbg::{LOG_EKF_EULER, encode_frame};
        use ridgeline_hal::stream::MemoryStream;
        let mut bytes = vec![0xAA, 0xFF];
        let mut euler = vec![0u8; 40];
        euler[28..32].copy_from_slice(&0x34u32.to_le_bytes());
        encode_frame(0, LOG_EKF_EULER, &euler, &mut bytes).unwrap();
        let mut bad = Vec::new();
        encode_frame(0, LOG_EKF_EULER, &euler, &mut bad).unwrap();
        bad[20] ^= 1;
        bytes.extend_from_slice(&bad);
        encode_frame(0, LOG_EKF_EULER, &euler, &mut bytes).unwrap();
        let mut out = Vec::new();
        let summary = inspect_ins(MemoryStream::new(bytes, 9), None, None, &mut out).unwrap();
        let lines: Vec<Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["kind"], "ekf_euler");
        assert_eq!(lines[0]["status"]["heading_valid"], true);
        assert_eq!(summary["summary"]["crc_errors"], 1);
        assert_eq!(summary["summary"]["frames"], 2);
    }

    /// A stream that never stops and never holds a log (noise, or the
    /// wrong baud rate): `seconds` still ends the reading.
    #[test]
    fn seconds_end_a_stream_of_endless_noise() {
        struct Noise;
        impl ByteStream for Noise {
            fn read(
                &mut self,
                buf: &mut [u8],
                _timeout: Duration,
            ) -> std::result::Result<usize, ridgeline_hal::stream::StreamError> {
                buf.fill(0x33);
                Ok(buf.len())
            }
        }
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let summary = inspect_ins(
                Noise,
                None,
                Some(Duration::from_millis(300)),
                &mut Vec::new(),
            );
            let _ = tx.send((t0.elapsed(), summary.map_err(|e| e.to_string())));
        });
        let (took, summary) = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("inspect_ins ends after its seconds");
        assert!(took >= Duration::from_millis(300), "{took:?}");
        let summary = summary.unwrap();
        assert_eq!(summary["summary"]["logs"], 0);
        assert!(
            summary["summary"]["skipped_bytes"].as_u64().unwrap() > 1000,
            "{summary}"
        );
    }

    #[test]
    fn seconds_are_a_positive_finite_time_of_at_most_a_year() {
        assert_eq!(parse_seconds("0.25"), Ok(Duration::from_millis(250)));
        assert_eq!(
            parse_seconds("31536000"),
            Ok(Duration::from_secs(31_536_000))
        );
        for bad in [
            "nan", "NaN", "inf", "-inf", "-1", "0", "-0", "31536001", "1e300", "abc", "",
        ] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn candump_lines_that_are_not_text_or_too_long_are_bad_lines() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("bus.log");
        let mut bytes = b"(1.000000) can0 421#01\n(1.1) can0 \xC3\x28#00\n".to_vec();
        bytes.extend(std::iter::repeat_n(b'(', 3 * MAX_CANDUMP_LINE));
        bytes.extend_from_slice(b"\n(1.200000) can0 421#01");
        std::fs::write(&log, bytes).unwrap();
        let mut out = Vec::new();
        let s = inspect_candump(&log, None, &mut out).unwrap();
        assert_eq!((s.frames, s.bad_lines), (2, 2));
        assert_eq!(String::from_utf8(out).unwrap().lines().count(), 2);
    }

    #[test]
    fn a_capture_becomes_frames_of_xyz_in_an_npy() {
        use ridgeline_hal::ouster::{Metadata, frame_packets};
        use ridgeline_hal::pcap::{PcapReader, write_pcap};
        use ridgeline_hal::udp::CaptureSource;
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/hal/tests/data/ouster/os0-128-1024x10-legacy.json"
        ))
        .unwrap();
        let m = Metadata::parse(&text).unwrap();
        let mut datagrams = Vec::new();
        for id in 0..3u16 {
            for p in frame_packets(&m, id, |_| 0, |_, _| 5000) {
                datagrams.push((id as f64 * 0.1, p));
            }
        }
        let mut capture = Vec::new();
        write_pcap(&datagrams, 7502, 9000, &mut capture);
        let mut source = CaptureSource::new(PcapReader::new("c", &capture[..], 7502).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let npy = dir.path().join("xyz.npy");
        let mut out = Vec::new();
        let summary = inspect_lidar(m, &mut source, 5, true, &npy, &mut out).unwrap();
        // Three frames sent: two complete (the third is never closed).
        assert_eq!(summary["summary"]["frames_written"], 2);
        assert_eq!(summary["summary"]["shape"], json!([2, 128, 1024, 3]));
        let line: Value =
            serde_json::from_str(String::from_utf8(out).unwrap().lines().next().unwrap()).unwrap();
        assert_eq!(line["returns"], 1.0);
        assert_eq!(line["range_m"]["median"], 5.0);
        let bytes = std::fs::read(&npy).unwrap();
        assert_eq!(bytes.len() % 64, (2 * 128 * 1024 * 3 * 4) % 64);
        let header = String::from_utf8_lossy(&bytes[10..118]).to_string();
        assert!(header.contains("'shape': (2, 128, 1024, 3)"), "{header}");
    }
}
