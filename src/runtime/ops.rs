//! The operator's small processes over the firmware's services:
//! `ridgeline goal`, `ridgeline status`, `ridgeline stop`. Each opens a
//! node in the bus domain of `[runtime]`, says what it has to say, and
//! waits for the firmware's status to show it was heard; it returns what
//! the firmware answered (the CLI prints it).

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use serde::Serialize;

use crate::config::Config;
use crate::runtime::bus::{self, Domain, publish_in_place, publisher, subscriber, topic};
use crate::runtime::messages::{Goal, REQUEST_STOP, RecorderStatus, Request, Status};
use crate::runtime::pipeline::Ipc;
use crate::runtime::run::{domain, latest_status};
use crate::runtime::supervisor::{Mode, Reason};

/// How long an operator's command waits for the firmware's status.
const ANSWER_WITHIN: Duration = Duration::from_secs(3);

fn no_answer(domain: &Domain) -> anyhow::Error {
    anyhow!(
        "no firmware answered on the bus {:?} within {} s: is `ridgeline run` running, \
         with the same [runtime] bus_prefix and bus_root (and --sim for `run --sim`)?",
        domain.prefix,
        ANSWER_WITHIN.as_secs()
    )
}

/// Wait for a status that `done` accepts.
fn wait_for(
    sub: &iceoryx2::port::subscriber::Subscriber<Ipc, Status, ()>,
    domain: &Domain,
    mut done: impl FnMut(&Status) -> bool,
) -> Result<Status> {
    let deadline = Instant::now() + ANSWER_WITHIN;
    while Instant::now() < deadline {
        if let Some(s) = latest_status(sub)?
            && done(&s)
        {
            return Ok(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(no_answer(domain))
}

/// A sequence number no other operator process picks (the wall clock's ns).
fn unique_seq() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64)
        .max(2)
}

/// `ridgeline goal X,Y,YAW`: the firmware's mode once it follows the goal.
pub fn goal(config: &Config, sim: bool, g: [f64; 3]) -> Result<&'static str> {
    let domain = domain(&config.runtime, sim);
    let (node, _) = bus::node::<Ipc>("goal", &domain)?;
    let status = subscriber::<_, Status>(&node, topic::STATUS)?;
    wait_for(&status, &domain, |_| true)?;
    let goals = publisher::<_, Goal>(&node, topic::GOAL)?;
    let seq = unique_seq();
    // Sent until the firmware follows it (a planner busy planning reads
    // it late; the publisher must live until then).
    let deadline = Instant::now() + ANSWER_WITHIN * 5;
    loop {
        crate::runtime::run::publish_goal(&goals, seq, g)?;
        std::thread::sleep(Duration::from_millis(200));
        if let Some(s) = latest_status(&status)?
            && s.goal_seq == seq
        {
            return Ok(Mode::from_code(s.mode).map_or("?", Mode::name));
        }
        if Instant::now() > deadline {
            bail!(
                "the firmware runs but has not followed the goal within {} s: {}",
                (ANSWER_WITHIN * 5).as_secs(),
                latest_status(&status)?
                    .map(|s| s.plan_error().to_string())
                    .filter(|e| !e.is_empty())
                    .unwrap_or_else(|| "no plan yet (is there a cost map and a pose?)".into())
            );
        }
    }
}

/// `ridgeline stop`: the firmware's mode once it stops.
pub fn stop(config: &Config, sim: bool) -> Result<&'static str> {
    let domain = domain(&config.runtime, sim);
    let (node, _) = bus::node::<Ipc>("stop", &domain)?;
    let status = subscriber::<_, Status>(&node, topic::STATUS)?;
    wait_for(&status, &domain, |_| true)?;
    let requests = publisher::<_, Request>(&node, topic::REQUEST)?;
    publish_in_place(&requests, |m: &mut Request| {
        *m = Request {
            _pad: Default::default(),
            seq: unique_seq(),
            kind: REQUEST_STOP,
        };
        Ok::<_, std::convert::Infallible>(())
    })?;
    let s = wait_for(&status, &domain, |s| {
        matches!(
            Mode::from_code(s.mode),
            Some(Mode::SafeStop | Mode::Standby | Mode::Fault)
        )
    })?;
    Ok(Mode::from_code(s.mode).map_or("?", Mode::name))
}

/// What `ridgeline status` prints.
#[derive(Debug, Serialize)]
pub struct StatusReport {
    pub mode: &'static str,
    /// The flight recorder, if one runs or ran on this bus.
    pub recorder: Option<RecorderReport>,
    pub reason: Option<&'static str>,
    pub pose: [f64; 3],
    pub command: [f64; 2],
    /// The chassis's measured speed and turn rate (none before its first 0x221).
    pub measured: Option<[f64; 2]>,
    pub battery_v: Option<f32>,
    /// Ages (ms) of the newest pose, LiDAR frame, cost map and path.
    pub pose_age_ms: Option<f32>,
    pub lidar_age_ms: Option<f32>,
    pub costmap_age_ms: Option<f32>,
    pub path_age_ms: Option<f32>,
    /// Rates over the last second (Hz).
    pub lidar_hz: f64,
    pub pose_hz: f64,
    pub costmap_hz: f64,
    pub control_hz: f64,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub tick_us_p99: f32,
    pub tick_us_max: f32,
    pub wake_late_us_p99: f32,
    pub wake_late_us_max: f32,
    pub can_write_errors: u64,
    pub plans: u64,
    pub plan_error: Option<String>,
    pub goal_seq: u64,
    pub reached_goal_seq: u64,
    /// A demonstration is being recorded (its poses so far); complete
    /// demonstrations in the set; why the last recording request failed.
    pub recording: bool,
    pub recorded_poses: u64,
    pub demos: u64,
    pub record_error: Option<String>,
}

fn finite(v: f32) -> Option<f32> {
    v.is_finite().then_some(v)
}

/// The flight recorder as `ridgeline status` reports it.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderReport {
    pub recording: bool,
    pub file: String,
    pub received: u64,
    pub dropped: u64,
    /// Bytes of messages in the current file (before compression).
    pub bytes: u64,
    pub error: Option<String>,
}

/// `ridgeline status`: two statuses a second apart, for rates.
pub fn status(config: &Config, sim: bool) -> Result<StatusReport> {
    let domain = domain(&config.runtime, sim);
    let (node, _) = bus::node::<Ipc>("status", &domain)?;
    let sub = subscriber::<_, Status>(&node, topic::STATUS)?;
    let recorder = subscriber::<_, RecorderStatus>(&node, topic::RECORDER)?;
    let first = wait_for(&sub, &domain, |_| true)?;
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(1));
    let last = wait_for(&sub, &domain, |_| true)?;
    let dt = t0.elapsed().as_secs_f64().max(1e-3);
    let rate = |a: u64, b: u64| b.saturating_sub(a) as f64 / dt;
    // The recorder says its state once a second: heard in the second waited.
    let recorder = latest_status(&recorder)?.map(|r| RecorderReport {
        recording: r.recording == 1,
        file: r.file().to_string(),
        received: r.received,
        dropped: r.dropped,
        bytes: r.bytes,
        error: Some(r.error().to_string()).filter(|e| !e.is_empty()),
    });
    let report = StatusReport {
        mode: Mode::from_code(last.mode).map_or("unknown", Mode::name),
        recorder,
        reason: Reason::from_code(last.reason).map(Reason::name),
        pose: last.pose,
        command: last.command,
        measured: last
            .measured
            .iter()
            .all(|v| v.is_finite())
            .then_some(last.measured),
        battery_v: finite(last.battery_v),
        pose_age_ms: finite(last.pose_age_ms),
        lidar_age_ms: finite(last.lidar_age_ms),
        costmap_age_ms: finite(last.costmap_age_ms),
        path_age_ms: finite(last.path_age_ms),
        lidar_hz: rate(first.lidar_frames, last.lidar_frames),
        pose_hz: rate(first.poses, last.poses),
        costmap_hz: rate(first.costmaps, last.costmaps),
        control_hz: rate(first.ticks, last.ticks),
        ticks: last.ticks,
        deadline_misses: last.deadline_misses,
        tick_us_p99: last.tick_us_p99,
        tick_us_max: last.tick_us_max,
        wake_late_us_p99: last.wake_late_us_p99,
        wake_late_us_max: last.wake_late_us_max,
        can_write_errors: last.can_write_errors,
        plans: last.plans,
        plan_error: Some(last.plan_error().to_string()).filter(|e| !e.is_empty()),
        goal_seq: last.goal_seq,
        reached_goal_seq: last.reached_goal_seq,
        recording: last.recording == 1,
        recorded_poses: last.recorded_poses,
        demos: last.demos,
        record_error: Some(last.record_error().to_string()).filter(|e| !e.is_empty()),
    };
    Ok(report)
}
