//! The work of the firmware's threads (docs/runtime.md) as stages: the LiDAR
//! and INS drivers, the cost-map updater, the planner and the control
//! loop. Each stage owns its iceoryx2 node and ports and does one round of
//! work per call, on the time a [`Now`] gives. The threaded runtime calls
//! each from its own thread; the lock-step simulation calls them in a fixed
//! order on a simulated clock — the same code either way.
//!
//! Time: every stamp on the bus is the firmware's clock (ns). The LiDAR's
//! column times are re-based onto it by the offset between the frame's
//! arrival and its last column (the least seen, so a late packet does not
//! move it; it may creep up 1 ms per frame for drift); INS poses are
//! stamped on arrival (the SBG's output latency, about a millisecond, is
//! ignored).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use ridgeline_hal::can::CanBus;
use ridgeline_hal::ins::PoseSource;
use ridgeline_hal::ouster::{Frame, FrameAssembler, Metadata};
use ridgeline_hal::sbg::SbgReader;
use ridgeline_hal::stream::{ByteStream, StreamErrorKind};
use ridgeline_hal::tap::{Tap, TapKind};
use ridgeline_hal::udp::DatagramSource;

use crate::config::Config;
use crate::files::recording::Recording;
use crate::mapping::drive::DriveDem;
use crate::mapping::pose::{PoseTrack, StampedPose};
use crate::mapping::updater::MapUpdater;
use crate::plan::cost::CostWeights;
use crate::plan::hybrid_astar::{PlanError, Planner};
use crate::plan::replan::{self, Cut, NoTarget, Pricing, Route, Trigger};
use crate::plan::{self, Pose};
use crate::runtime::bus::{self, Domain, publish_in_place, publisher, subscriber, topic};
use crate::runtime::clock::Histogram;
use crate::runtime::control::ControlLoop;
use crate::runtime::messages::{
    self, ControlTick, CostMap, DemoStatus, Goal, Heartbeat, LidarFrame, PATH_MAX_POSES, Path,
    REQUEST_RESUME, REQUEST_STOP, RecordRequest, Request, Status, Teleop, WheelCommand,
};
use crate::runtime::supervisor::{Decision, Inputs, Mode};
use crate::terrain::{Grid, GridGeometry};

/// The bus between processes.
pub type Ipc = ipc::Service;

pub use ridgeline_hal::clock::{Monotonic, Now, SimClock};

/// The control loop's newest status, which the status stage publishes
/// (iceoryx2 0.10 allocates a small shared state per loaned sample, so the
/// control loop publishes nothing itself): owned by the control stage,
/// read by the status stage. Everything else the stages tell each other
/// goes over the bus.
pub type StatusSlot = Arc<Mutex<Status>>;

/// The map of the drive a demonstration records (`None`: none under
/// way): owned by the recorder of demonstrations, which makes and takes
/// it; the cost-map updater fills it with every map it makes.
pub type DriveSlot = Arc<Mutex<Option<DriveDem>>>;

/// Age (ms) of a stamp at `now_ns`, `None` if it never happened (0).
pub fn age_ms(stamp_ns: u64, now_ns: u64) -> Option<f64> {
    (stamp_ns != 0).then(|| now_ns.saturating_sub(stamp_ns) as f64 * 1e-6)
}

/// How far the LiDAR's and the INS's clock offsets may creep up per
/// message (ns): the least offset seen is the transport's least delay, and
/// real clocks drift by ~10 µs a frame.
const OFFSET_CREEP_NS: i128 = 20_000;

/// Ticks between refreshes of the control stage's p99s in the status (25:
/// twice a second at 50 Hz): each walks its histogram's counts, some µs,
/// which every tick need not pay.
const QUANTILES_EVERY: u64 = 25;

/// The least-delay offset between a device's clock and the firmware's,
/// creeping up by [`OFFSET_CREEP_NS`] per message; restarted on a jump of
/// a second (a restarted sensor or clock).
fn track_offset(offset: &mut Option<i128>, measured: i128) -> i128 {
    let o = match *offset {
        Some(o) if (measured - o).abs() < 1_000_000_000 => measured.min(o + OFFSET_CREEP_NS),
        _ => measured,
    };
    *offset = Some(o);
    o
}

fn timed_out(kind: StreamErrorKind) -> bool {
    kind == StreamErrorKind::Timeout
}

// ---------------------------------------------------------------------------
// LiDAR driver

/// The LiDAR driver's thread: datagrams → frames → the bus.
pub struct LidarDriver<D: DatagramSource> {
    publisher: Publisher<Ipc, LidarFrame, ()>,
    _node: Node<Ipc>,
    source: D,
    assembler: FrameAssembler,
    packet: Vec<u8>,
    seq: u64,
    /// Firmware clock − LiDAR clock (ns).
    offset_ns: Option<i128>,
    heartbeat: Publisher<Ipc, Heartbeat, ()>,
}

impl<D: DatagramSource> LidarDriver<D> {
    pub fn new(domain: &Domain, meta: Metadata, source: D) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("lidar", domain)?;
        Ok(Self {
            publisher: publisher(&node, topic::LIDAR)?,
            heartbeat: publisher(&node, topic::LIDAR_HEARTBEAT)?,
            _node: node,
            source,
            packet: vec![0; meta.packet_size().max(1) + 64],
            assembler: FrameAssembler::new(meta),
            seq: 0,
            offset_ns: None,
        })
    }

    /// Frames published so far.
    pub fn frames(&self) -> u64 {
        self.seq
    }

    pub fn counters(&self) -> ridgeline_hal::ouster::LidarCounters {
        self.assembler.counters()
    }

    pub fn kernel_drops(&self) -> Option<u64> {
        self.source.kernel_drops()
    }

    /// The datagrams' source (a replay gives it the recorded ones).
    pub fn source_mut(&mut self) -> &mut D {
        &mut self.source
    }

    /// Take the datagrams that come within `wait` (and then those already
    /// there), publishing each frame as soon as its last packet is in.
    /// Returns the frames published. A bad packet is counted and skipped;
    /// a source that closed is an error.
    pub fn poll(&mut self, clock: &dyn Now, wait: Duration) -> Result<usize> {
        let mut frames = 0;
        let mut timeout = wait;
        loop {
            let n = match self.source.recv(&mut self.packet, timeout) {
                Ok(n) => n,
                Err(e) if timed_out(e.kind) => return Ok(frames),
                Err(e) => bail!("the LiDAR's datagrams stopped: {e}"),
            };
            timeout = Duration::ZERO;
            // The datagram's receive time: its tap's stamp, which a replay
            // of the recording repeats.
            let received_ns = self.source.received_ns().unwrap_or_else(|| clock.now_ns());
            // A packet of the next frame hands over one that missed packets.
            let mut out = Emitter {
                publisher: &self.publisher,
                seq: &mut self.seq,
                offset_ns: &mut self.offset_ns,
                heartbeat: &self.heartbeat,
                received_ns,
            };
            if let Ok(Some(frame)) = self.assembler.push(&self.packet[..n]) {
                out.emit(frame)?;
                frames += 1;
            }
            if self.assembler.frame_complete()
                && let Some(frame) = self.assembler.finish()
            {
                out.emit(frame)?;
                frames += 1;
            }
        }
    }
}

/// Where the LiDAR driver's frames go: numbered, onto the bus, each with
/// its heartbeat.
struct Emitter<'a> {
    publisher: &'a Publisher<Ipc, LidarFrame, ()>,
    seq: &'a mut u64,
    offset_ns: &'a mut Option<i128>,
    heartbeat: &'a Publisher<Ipc, Heartbeat, ()>,
    /// When the datagram that completed the frame was received.
    received_ns: u64,
}

impl Emitter<'_> {
    fn emit(&mut self, frame: &Frame) -> Result<()> {
        *self.seq += 1;
        let now = self.received_ns;
        publish_frame(self.publisher, frame, *self.seq, self.offset_ns, now)?;
        beat(self.heartbeat, now, *self.seq)
    }
}

/// The newest cost map's stamp and seq, its cells not read (None: none
/// came).
fn newest_map(sub: &Subscriber<Ipc, CostMap, ()>) -> Result<Option<(u64, u64)>> {
    let mut newest = None;
    while let Some(m) = sub
        .receive()
        .map_err(|e| anyhow!("cannot receive cost maps: {e:?}"))?
    {
        newest = Some((m.published_ns, m.seq));
    }
    Ok(newest)
}

/// A heartbeat at `now` (ns) after `count` works.
fn beat(publisher: &Publisher<Ipc, Heartbeat, ()>, now: u64, count: u64) -> Result<()> {
    publish_in_place(publisher, |m: &mut Heartbeat| {
        *m = Heartbeat {
            stamp_ns: now.max(1),
            count,
        };
        Ok::<_, std::convert::Infallible>(())
    })?;
    Ok(())
}

/// One frame, handed over at `now` (ns), onto the bus, its column times
/// re-based onto the firmware's clock.
fn publish_frame(
    publisher: &Publisher<Ipc, LidarFrame, ()>,
    frame: &Frame,
    seq: u64,
    offset_ns: &mut Option<i128>,
    now: u64,
) -> Result<()> {
    if let Some(last) = frame
        .column_valid
        .iter()
        .rposition(|&v| v)
        .map(|c| frame.column_ts_ns[c])
    {
        track_offset(offset_ns, now as i128 - last as i128);
    }
    let offset = offset_ns.unwrap_or(0);
    publish_in_place(publisher, |m: &mut LidarFrame| {
        m.fill(frame, seq, now)?;
        for t in &mut m.column_ts_ns[..frame.cols] {
            *t = (*t as i128 + offset).clamp(0, u64::MAX as i128) as u64;
        }
        Ok::<_, messages::MessageError>(())
    })?;
    Ok(())
}

// ---------------------------------------------------------------------------
// INS driver

/// The INS driver's thread: sbgECom bytes → poses → the bus.
pub struct InsDriver<S: ByteStream> {
    publisher: Publisher<Ipc, messages::Pose, ()>,
    _node: Node<Ipc>,
    reader: SbgReader<S>,
    source: PoseSource,
    seq: u64,
    /// The INS's clock unwrapped (its µs counter wraps at 2³²) and its
    /// offset to the firmware's: poses are stamped by the INS's time, so a
    /// burst read late keeps its spacing.
    last_time_us: Option<u32>,
    ins_time_us: u64,
    offset_ns: Option<i128>,
}

impl<S: ByteStream> InsDriver<S> {
    /// The driver on `stream`; the ENU frame about `datum` (lat°, lon°,
    /// h m) or the first valid fix.
    pub fn new(domain: &Domain, stream: S, datum: Option<[f64; 3]>) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("ins", domain)?;
        Ok(Self {
            publisher: publisher(&node, topic::POSE)?,
            _node: node,
            reader: SbgReader::new(stream),
            source: PoseSource::new(datum),
            seq: 0,
            last_time_us: None,
            ins_time_us: 0,
            offset_ns: None,
        })
    }

    /// Poses published so far.
    pub fn poses(&self) -> u64 {
        self.seq
    }

    pub fn counters(&self) -> ridgeline_hal::sbg::StreamCounters {
        self.reader.counters()
    }

    /// The byte stream (a replay gives it the recorded reads).
    pub fn stream_mut(&mut self) -> &mut S {
        self.reader.stream_mut()
    }

    /// Read the logs that come within `wait` (then those already there);
    /// each completed pose goes on the bus, valid or not (the INS's status
    /// says). Returns the poses published.
    pub fn poll(&mut self, clock: &dyn Now, wait: Duration) -> Result<usize> {
        let mut poses = 0;
        let mut timeout = wait;
        loop {
            let log = match self.reader.next_log(timeout) {
                Ok(log) => log,
                Err(e) if timed_out(e.kind) => return Ok(poses),
                Err(e) => bail!("the INS's serial stream stopped: {e}"),
            };
            timeout = Duration::ZERO;
            let Some(p) = self.source.take(&log) else {
                continue;
            };
            self.seq += 1;
            let seq = self.seq;
            let step = self
                .last_time_us
                .map_or(0, |last| p.time_us.wrapping_sub(last));
            self.last_time_us = Some(p.time_us);
            self.ins_time_us += u64::from(step);
            let ins_ns = self.ins_time_us as i128 * 1000;
            // The bytes' receive time: their tap's stamp, which a replay of
            // the recording repeats.
            let received_ns = self
                .reader
                .stream()
                .received_ns()
                .unwrap_or_else(|| clock.now_ns());
            let offset = track_offset(&mut self.offset_ns, received_ns as i128 - ins_ns);
            let now = (ins_ns + offset).clamp(0, u64::MAX as i128) as u64;
            publish_in_place(&self.publisher, |m: &mut messages::Pose| {
                let [sx, sy, sz] = p.position_std_m;
                *m = messages::Pose {
                    _pad: Default::default(),
                    seq,
                    stamp_ns: now,
                    position_m: p.position_m,
                    rpy_rad: p.rpy_rad,
                    variance: [sx * sx, sy * sy, sz * sz, 0.0, 0.0, p.yaw_std_rad.powi(2)],
                    valid: u8::from(p.valid),
                };
                Ok::<_, std::convert::Infallible>(())
            })?;
            poses += 1;
        }
    }
}

// ---------------------------------------------------------------------------
// Cost-map updater

/// The cost-map updater's thread: each LiDAR frame with the poses around
/// it through the elevation mapping (the mapping issue's library) into the
/// learned cost map, published. Its memory is allocated at creation and at
/// the first pose (the map is centred there).
pub struct CostmapUpdater {
    frames: Subscriber<Ipc, LidarFrame, ()>,
    poses: Subscriber<Ipc, messages::Pose, ()>,
    publisher: Publisher<Ipc, CostMap, ()>,
    _node: Node<Ipc>,
    config: Config,
    theta: Option<Vec<f64>>,
    track: PoseTrack,
    updater: Option<MapUpdater>,
    frame: Frame,
    seq: u64,
    /// The newest pose taken (its `seq`).
    pose_seq: u64,
    /// LiDAR frame received → cost map published (µs, the firmware's clock).
    latency: Histogram,
    /// Frame taken → cost map published (µs, wall clock): the updater's own work.
    work: Histogram,
    /// The recorder's map of the drive, filled with every map made.
    drive: DriveSlot,
    /// Frames that came before any pose (not mapped).
    pub frames_without_pose: u64,
}

impl CostmapUpdater {
    pub fn new(
        domain: &Domain,
        config: &Config,
        theta: Option<Vec<f64>>,
        meta: &Metadata,
        drive: DriveSlot,
    ) -> Result<Self> {
        // A configuration built in code skips its file's validation.
        config
            .mapping
            .validate("the configuration")
            .context("the cost-map updater")?;
        let states = config.feature_bins().state_count();
        if let Some(theta) = &theta
            && theta.len() != states
        {
            bail!(
                "the cost-map updater: the reward holds {} weights; [features] bins = {} and step_bins = {} need S·k² = {states}: give a reward learned on these features",
                theta.len(),
                config.features.bins,
                config.features.step_bins
            );
        }
        let (node, _) = bus::node::<Ipc>("costmap", domain)?;
        Ok(Self {
            frames: subscriber(&node, topic::LIDAR)?,
            poses: subscriber(&node, topic::POSE)?,
            publisher: publisher(&node, topic::COSTMAP)?,
            _node: node,
            config: config.clone(),
            theta,
            track: PoseTrack::from_config(1024, &config.mapping),
            updater: None,
            frame: Frame::new(meta.pixels_per_column, meta.columns_per_frame),
            seq: 0,
            pose_seq: 0,
            latency: Histogram::default(),
            work: Histogram::default(),
            drive,
            frames_without_pose: 0,
        })
    }

    /// Cost maps published so far.
    pub fn maps(&self) -> u64 {
        self.seq
    }

    /// The rolling map (after the first pose).
    pub fn updater(&self) -> Option<&MapUpdater> {
        self.updater.as_ref()
    }

    /// LiDAR frame received → cost map published (µs).
    pub fn latency(&self) -> &Histogram {
        &self.latency
    }

    /// Frame taken off the bus → cost map published (µs of wall time).
    pub fn work(&self) -> &Histogram {
        &self.work
    }

    /// Take the poses that came, then the newest frame if one came (older
    /// ones are skipped: latest wins), and publish its cost map. Returns
    /// whether a map was published.
    pub fn poll(&mut self, clock: &dyn Now) -> Result<bool> {
        while let Some(p) = self
            .poses
            .receive()
            .map_err(|e| anyhow!("cannot receive poses: {e:?}"))?
        {
            self.pose_seq = p.seq;
            if p.valid == 1 {
                // An out-of-order or non-finite pose is refused by the track.
                let _ = self.track.push(StampedPose {
                    t_ns: p.stamp_ns,
                    position_m: p.position_m,
                    rpy_rad: p.rpy_rad,
                    position_std_m: p.variance[0].max(p.variance[1]).sqrt(),
                });
            }
        }
        let mut newest = None;
        while let Some(s) = self
            .frames
            .receive()
            .map_err(|e| anyhow!("cannot receive LiDAR frames: {e:?}"))?
        {
            newest = Some(s);
        }
        let Some(sample) = newest else {
            return Ok(false);
        };
        let taken = std::time::Instant::now();
        if self.updater.is_none() {
            let Some(p) = self.track.latest() else {
                self.frames_without_pose += 1;
                return Ok(false);
            };
            let centre = [p.position_m[0], p.position_m[1]];
            let points = self.frame.rows * self.frame.cols;
            self.updater = Some(
                MapUpdater::new(&self.config, self.theta.as_deref(), centre, points)
                    .context("cannot make the rolling map")?,
            );
        }
        let updater = self.updater.as_mut().expect("made above");
        let (frame_seq, received_ns) = (sample.seq, sample.received_ns);
        if let Err(e) = sample.to_frame(&mut self.frame) {
            log::warn!("LiDAR frame {frame_seq} skipped: {e}");
            return Ok(false);
        }
        drop(sample);
        updater.update(&self.frame, &self.track);
        // A recording keeps what the map saw (never waited for).
        if let Ok(mut drive) = self.drive.try_lock()
            && let Some(d) = drive.as_mut()
        {
            d.absorb(updater.dem());
        }
        self.seq += 1;
        let (seq, pose_seq) = (self.seq, self.pose_seq);
        let c_max = self.config.costmap.c_max;
        let now = clock.now_ns();
        publish_in_place(&self.publisher, |m: &mut CostMap| {
            m.seq = seq;
            m.frame_seq = frame_seq;
            m.frame_received_ns = received_ns;
            m.pose_seq = pose_seq;
            m.published_ns = now;
            m.fill(updater.cost(), updater.dem(), c_max)
        })?;
        self.latency
            .record(now.saturating_sub(received_ns) as f64 * 1e-3);
        self.work.record(taken.elapsed().as_secs_f64() * 1e6);
        Ok(true)
    }
}

// ---------------------------------------------------------------------------
// Planner

/// One plan the planner made.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PlanEvent {
    pub at_ns: u64,
    pub trigger: Trigger,
    pub plan_ms: f64,
    /// The new route was taken (false: the hysteresis kept the current one,
    /// or the plan failed).
    pub adopted: bool,
    pub error: Option<String>,
    /// Where it planned to: the goal, or the intermediate goal.
    pub target: [f64; 3],
    pub reaches_goal: bool,
    /// The goal itself was refused ([`PlannerStage::goal_refused`]).
    pub goal_refused: bool,
}

/// The planner's thread: plans on a new goal, on a cost map that makes the
/// route lethal or much costlier, when the robot strays from it, and
/// onward from an intermediate goal; with hysteresis (a new route must be
/// clearly cheaper than the current one on the same map) and at most one
/// plan per `replan.min_interval_s` unless the route turned lethal. A goal
/// beyond the rolling map is approached through an intermediate goal
/// `replan.edge_margin_m` inside the map's edge on the line toward it.
/// Every cost map re-publishes the route (with a new stamp: the control
/// loop's path watchdog); a lethal route that cannot be replaced is
/// withdrawn (an empty path).
pub struct PlannerStage {
    costmaps: Subscriber<Ipc, CostMap, ()>,
    poses: Subscriber<Ipc, messages::Pose, ()>,
    goals: Subscriber<Ipc, Goal, ()>,
    publisher: Publisher<Ipc, Path, ()>,
    event_publisher: Publisher<Ipc, messages::PlanEvent, ()>,
    _node: Node<Ipc>,
    config: Config,
    weights: CostWeights,
    planner: Option<Planner>,
    cost: Option<Grid<f64>>,
    pose: Option<Pose>,
    /// The `seq` of the cost map in `cost` and of the pose in `pose`.
    costmap_seq: u64,
    pose_seq: u64,
    plans_made: u64,
    goal: Option<Goal>,
    /// A new goal not planned for yet (it came before a map or a pose).
    goal_pending: bool,
    route: Option<Route>,
    candidate: Vec<plan::PathPose>,
    plan_id: u64,
    last_plan_ns: Option<u64>,
    plan_us: Histogram,
    /// A goal refused outright (its seq, and why): its own pose is in a
    /// lethal cell, its footprint collides, or it is not finite. Planning
    /// again cannot help until another goal comes.
    goal_refused: Option<(u64, String)>,
    /// Keep every plan and route (a simulation's record; off on the robot,
    /// where they would grow without bound).
    pub record: bool,
    /// Every plan made.
    pub events: Vec<PlanEvent>,
    /// Every route adopted (for the run's picture).
    pub routes: Vec<Vec<plan::PathPose>>,
}

impl PlannerStage {
    pub fn new(domain: &Domain, config: &Config) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("planner", domain)?;
        Ok(Self {
            costmaps: subscriber(&node, topic::COSTMAP)?,
            poses: subscriber(&node, topic::POSE)?,
            goals: subscriber(&node, topic::GOAL)?,
            publisher: publisher(&node, topic::PATH)?,
            event_publisher: publisher(&node, topic::PLAN_EVENT)?,
            _node: node,
            config: config.clone(),
            weights: CostWeights::from_config(&config.planner),
            planner: None,
            cost: None,
            pose: None,
            costmap_seq: 0,
            pose_seq: 0,
            plans_made: 0,
            goal: None,
            goal_pending: false,
            route: None,
            candidate: Vec::with_capacity(PATH_MAX_POSES),
            plan_id: 0,
            last_plan_ns: None,
            plan_us: Histogram::default(),
            goal_refused: None,
            record: false,
            events: Vec::new(),
            routes: Vec::new(),
        })
    }

    /// The goal refused outright, if one was (its seq, and why).
    pub fn goal_refused(&self) -> Option<(u64, &str)> {
        self.goal_refused.as_ref().map(|(s, w)| (*s, w.as_str()))
    }

    /// Planning times (µs).
    pub fn plan_times(&self) -> &Histogram {
        &self.plan_us
    }

    /// The last cost map received.
    pub fn cost(&self) -> Option<&Grid<f64>> {
        self.cost.as_ref()
    }

    /// Take goals, poses and the newest cost map; plan if a trigger fired;
    /// publish the route. Returns the plan made, if one was.
    pub fn poll(&mut self, clock: &dyn Now) -> Result<Option<PlanEvent>> {
        while let Some(g) = self
            .goals
            .receive()
            .map_err(|e| anyhow!("cannot receive goals: {e:?}"))?
        {
            if [g.x, g.y, g.yaw].iter().all(|v| v.is_finite())
                && self.goal.is_none_or(|old| old.seq != g.seq)
            {
                self.goal = Some(*g);
                self.goal_pending = true;
            } else if ![g.x, g.y, g.yaw].iter().all(|v| v.is_finite()) {
                log::warn!(
                    "goal {} refused: ({}, {}, {}) is not finite",
                    g.seq,
                    g.x,
                    g.y,
                    g.yaw
                );
            }
        }
        while let Some(p) = self
            .poses
            .receive()
            .map_err(|e| anyhow!("cannot receive poses: {e:?}"))?
        {
            if p.valid == 1 {
                self.pose = Some(Pose::new(p.position_m[0], p.position_m[1], p.rpy_rad[2]));
                self.pose_seq = p.seq;
            }
        }
        let mut newest = None;
        while let Some(s) = self
            .costmaps
            .receive()
            .map_err(|e| anyhow!("cannot receive cost maps: {e:?}"))?
        {
            newest = Some(s);
        }
        let mut map_came = false;
        if let Some(m) = newest {
            // A map that does not fit is skipped (and said), not fatal.
            match self.take_map(&m) {
                Ok(()) => {
                    map_came = true;
                    self.costmap_seq = m.seq;
                }
                Err(e) => log::warn!("cost map {} skipped: {e:#}", m.seq),
            }
        }
        if map_came && let (Some(p), Some(c)) = (self.planner.as_mut(), self.cost.as_ref()) {
            p.set_map(c)?;
        }
        let (Some(goal), Some(pose), Some(_)) = (self.goal, self.pose, self.cost.as_ref()) else {
            return Ok(None);
        };
        let now = clock.now_ns();
        let trigger = if std::mem::take(&mut self.goal_pending) {
            Some(Trigger::Goal)
        } else {
            let moment = replan::Moment {
                pose,
                new_map: if map_came { self.pricing() } else { None },
                now_ns: now,
                last_plan_ns: self.last_plan_ns,
            };
            replan::trigger(&self.config.replan, self.route.as_ref(), &moment)
        };
        let mut event = None;
        if let Some(trigger) = trigger {
            event = Some(self.plan(trigger, (pose, goal), now, clock)?);
        }
        if map_came || event.as_ref().is_some_and(|e| e.adopted) {
            self.publish(now)?;
        }
        Ok(event)
    }

    fn take_map(&mut self, m: &CostMap) -> Result<()> {
        let (rows, cols) = (m.rows as usize, m.cols as usize);
        if rows * cols > messages::COSTMAP_MAX_CELLS {
            bail!("a cost map of {rows} × {cols} cells is larger than its message");
        }
        let geometry = GridGeometry::new(rows, cols, m.resolution_m, m.origin_m)
            .map_err(|e| anyhow!("the cost map's geometry: {e}"))?;
        let same_shape = self.cost.as_ref().is_some_and(|c| {
            let g = c.geometry();
            g.rows() == rows && g.cols() == cols && g.resolution_m() == m.resolution_m
        });
        if !same_shape {
            self.cost = Some(Grid::filled(geometry, 0.0));
            self.planner =
                Some(Planner::new(geometry, &self.config).context("cannot make the planner")?);
        }
        let cost = self.cost.as_mut().expect("made above");
        cost.move_to(geometry).expect("same shape");
        for (d, c) in cost.data_mut().iter_mut().zip(&m.cells[..rows * cols]) {
            *d = f64::from(c.cost);
        }
        self.planner
            .as_mut()
            .expect("made with the map")
            .move_to(geometry)?;
        Ok(())
    }

    /// The last map received, priced as the replanning policy prices routes.
    fn pricing(&self) -> Option<Pricing<'_>> {
        self.cost.as_ref().map(|cost| Pricing {
            cost,
            weights: self.weights,
            c_max: self.config.costmap.c_max,
        })
    }

    /// Where to plan to ([`replan::target`]), judged on the map about to be
    /// planned on.
    fn target(&mut self, pose: Pose, goal: Goal) -> Result<(Pose, bool), NoTarget> {
        let (Some(planner), Some(cost)) = (self.planner.as_mut(), self.cost.as_ref()) else {
            return Err("no cost map yet".into());
        };
        planner.set_map(cost).map_err(|e| e.to_string())?;
        let geometry = *planner.geometry();
        let goal = Pose::new(goal.x, goal.y, goal.yaw);
        replan::target(&self.config.replan, &geometry, pose, goal, |which, p| {
            planner.pose_error(which, p)
        })
    }

    /// Plan from `pose` toward `goal` at the step's time `now`. The
    /// search's time limit is on `clock`, the runner's: the monotonic
    /// clock on the robot, frozen during a step in lock-step and replay
    /// (then only the node limit ends a search, and runs repeat exactly).
    fn plan(
        &mut self,
        trigger: Trigger,
        (pose, goal): (Pose, Goal),
        now: u64,
        clock: &dyn Now,
    ) -> Result<PlanEvent> {
        self.last_plan_ns = Some(now);
        let started = std::time::Instant::now();
        let target = self.target(pose, goal);
        let mut event = PlanEvent {
            at_ns: now,
            trigger,
            plan_ms: 0.0,
            adopted: false,
            error: None,
            target: target
                .as_ref()
                .map_or([goal.x, goal.y, goal.yaw], |(p, _)| [p.x, p.y, p.yaw]),
            reaches_goal: target.as_ref().is_ok_and(|t| t.1),
            goal_refused: false,
        };
        let mut time_limited = false;
        let result = match target {
            Err(e) => {
                // A new goal whose own pose is refused.
                event.goal_refused = trigger == Trigger::Goal && e.goal_refused;
                Err(anyhow!("{}", e.why))
            }
            Ok((to, _)) => {
                let planner = self.planner.as_mut().expect("a map");
                let cost = self.cost.as_ref().expect("a map");
                planner
                    .plan(cost, pose, to, clock, &mut self.candidate)
                    .map_err(|e: PlanError| {
                        time_limited = matches!(e, PlanError::TimeLimit { .. });
                        anyhow!("{e}")
                    })
            }
        };
        let result = result.and_then(|r| {
            if self.candidate.len() > PATH_MAX_POSES {
                Err(anyhow!(
                    "the path has {} poses, more than a path message holds ({PATH_MAX_POSES})",
                    self.candidate.len()
                ))
            } else {
                Ok(r)
            }
        });
        let elapsed_us = started.elapsed().as_secs_f64() * 1e6;
        self.plan_us.record(elapsed_us);
        event.plan_ms = elapsed_us * 1e-3;
        let mut error_text = [0u8; 96];
        match result {
            Ok(_) => {
                let pricing = self.pricing().expect("planned on a map");
                let keep = trigger == Trigger::Costlier
                    && self.route.as_ref().is_some_and(|r| {
                        replan::keep_current(
                            &self.config.replan,
                            r,
                            pose,
                            &self.candidate,
                            &pricing,
                        )
                    });
                if keep {
                    // The new route is not clearly better: keep the current
                    // one, its cost on this map the new baseline.
                    let rest = self.route.as_ref().map(|r| pricing.rests(&r.poses));
                    if let (Some(r), Some(rest)) = (self.route.as_mut(), rest) {
                        r.rest_cost = rest;
                    }
                } else {
                    self.adopt(goal.seq, event.reaches_goal);
                    event.adopted = true;
                }
            }
            Err(e) => {
                let text = e.to_string();
                messages::put_text(&mut error_text, &text);
                if event.goal_refused {
                    self.goal_refused = Some((goal.seq, text.clone()));
                }
                event.error = Some(text);
                // A lethal route is cut short before the lethal ground (the
                // robot stops there while the planner tries again), or
                // withdrawn if too little is left; a new goal's failure
                // withdraws the old goal's route.
                if trigger == Trigger::Goal {
                    self.route = None;
                    self.plan_id += 1;
                    event.adopted = true;
                } else if trigger == Trigger::Lethal {
                    self.cut_short(pose);
                    event.adopted = true;
                }
            }
        }
        self.plans_made += 1;
        let (seq, plan_id) = (self.plans_made, self.current_plan_id());
        let (costmap_seq, pose_seq) = (self.costmap_seq, self.pose_seq);
        publish_in_place(&self.event_publisher, |m: &mut messages::PlanEvent| {
            *m = messages::PlanEvent {
                seq,
                at_ns: now,
                costmap_seq,
                pose_seq,
                goal_seq: goal.seq,
                plan_id,
                target: event.target,
                plan_us: elapsed_us,
                trigger: trigger.code(),
                adopted: u8::from(event.adopted),
                reaches_goal: u8::from(event.reaches_goal),
                goal_refused: u8::from(event.goal_refused),
                time_limited: u8::from(time_limited),
                _pad: [0; 3],
                error: error_text,
            };
            Ok::<_, std::convert::Infallible>(())
        })?;
        if self.record {
            self.events.push(event.clone());
        }
        Ok(event)
    }

    /// Cut a route that turned lethal short ([`replan::cut_short`]) half a
    /// robot length and 0.5 m before the lethal ground; withdraw it if
    /// nothing is left.
    fn cut_short(&mut self, pose: Pose) {
        self.plan_id += 1;
        let Some(mut route) = self.route.take() else {
            return;
        };
        let back_m = 0.5 * self.config.robot.length_m + 0.5;
        let pricing = self.pricing().expect("planned on a map");
        match replan::cut_short(&mut route, pose, &pricing, back_m) {
            Cut::Clear => self.route = Some(route),
            Cut::Withdrawn => {}
            Cut::Cut => {
                route.plan_id = self.plan_id;
                if self.record {
                    self.routes.push(route.poses.clone());
                }
                self.route = Some(route);
            }
        }
    }

    fn adopt(&mut self, goal_seq: u64, reaches_goal: bool) {
        self.plan_id += 1;
        let poses = self.candidate.clone();
        let rest_cost = self.pricing().expect("planned on a map").rests(&poses);
        if self.record {
            self.routes.push(poses.clone());
        }
        self.route = Some(Route {
            plan_id: self.plan_id,
            goal_seq,
            reaches_goal,
            truncated: false,
            poses,
            rest_cost,
        });
    }

    /// The id of the route followed, or of its withdrawal.
    fn current_plan_id(&self) -> u64 {
        self.route.as_ref().map_or(self.plan_id, |r| r.plan_id)
    }

    fn publish(&self, now: u64) -> Result<()> {
        let cost = self.cost.as_ref();
        let c_max = self.config.costmap.c_max;
        let (plan_id, route) = (self.current_plan_id(), self.route.as_ref());
        publish_in_place(&self.publisher, |m: &mut Path| {
            m.plan_id = plan_id;
            m.stamp_ns = now;
            m.costmap_seq = self.costmap_seq;
            m.pose_seq = self.pose_seq;
            m.goal_seq = self.goal.map_or(0, |g| g.seq);
            m.len = 0;
            let Some(r) = route else {
                return Ok(());
            };
            if r.poses.len() > PATH_MAX_POSES {
                return Err(messages::MessageError::PathTooLong(r.poses.len()));
            }
            m.goal_seq = r.goal_seq;
            m.reaches_goal = u8::from(r.reaches_goal);
            for (d, p) in m.poses.iter_mut().zip(&r.poses) {
                let c = cost
                    .and_then(|c| c.at_world(p.x, p.y).copied())
                    .unwrap_or(c_max);
                *d = messages::PathPose {
                    _pad: Default::default(),
                    x: p.x,
                    y: p.y,
                    yaw: p.yaw,
                    cost: c as f32,
                    direction: p.dir,
                };
            }
            m.len = r.poses.len() as u32;
            Ok(())
        })?;
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// Control

/// What one control tick did.
#[derive(Debug, Clone, Copy)]
pub struct TickReport {
    pub decision: Decision,
    pub pose: Pose,
    /// The goal of the path followed was reached this tick.
    pub arrived: bool,
}

/// The control loop's thread: each tick the newest pose and path from the
/// bus, the watchdogs' ages, the supervisor, the MPC, one 0x111 frame; the
/// status (with the command) left for the [`StatusPublisher`]. Nothing is
/// allocated after creation.
pub struct ControlStage<B: CanBus> {
    poses: Subscriber<Ipc, messages::Pose, ()>,
    paths: Subscriber<Ipc, Path, ()>,
    requests: Subscriber<Ipc, Request, ()>,
    teleops: Subscriber<Ipc, Teleop, ()>,
    /// The LiDAR driver's heartbeats and the cost maps (only their
    /// stamps are read), and the newest stamp of each (0: none yet): the
    /// sensor watchdogs' inputs.
    lidar_beats: Subscriber<Ipc, Heartbeat, ()>,
    costmaps: Subscriber<Ipc, CostMap, ()>,
    lidar_ns: u64,
    costmap_ns: u64,
    /// The newest teleop command, with when it came (ns, this clock).
    teleop: Option<(u64, Teleop)>,
    teleop_timeout_ns: u64,
    _node: Node<Ipc>,
    control: ControlLoop<B>,
    /// Each tick's status, for the status stage to publish.
    status: StatusSlot,
    path: Vec<plan::PathPose>,
    path_cost: Vec<f64>,
    pose: Option<(u64, Pose)>,
    path_stamp_ns: Option<u64>,
    plan_id: u64,
    /// The goal of the path followed; the goal autonomy last started for;
    /// the last goal reached.
    goal_seq: u64,
    started_goal_seq: u64,
    reached_goal_seq: u64,
    reaches_goal: bool,
    wake_late: Histogram,
    deadline_misses: u64,
    can_write_errors: u64,
    /// The process is stopping: every tick is a stop request.
    winding_down: bool,
    /// What the ticks took, for their record: the newest pose's seq, the
    /// requests and teleop commands so far.
    pose_seq: u64,
    requests_taken: u64,
    teleops_taken: u64,
    /// Where each tick's record goes (the flight recorder's), if recorded.
    tick_tap: Option<Tap>,
}

impl<B: CanBus> ControlStage<B> {
    /// From now on every tick asks for a stop (the process ends): tick on
    /// until [`TickReport`]'s command is zero, so that the wheels are told
    /// to stop rather than left with the last command.
    pub fn wind_down(&mut self) {
        self.winding_down = true;
    }

    /// The control loop on `domain`'s bus, its status left in `status`.
    pub fn new(domain: &Domain, control: ControlLoop<B>, status: StatusSlot) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("control", domain)?;
        Ok(Self {
            poses: subscriber(&node, topic::POSE)?,
            paths: subscriber(&node, topic::PATH)?,
            requests: subscriber(&node, topic::REQUEST)?,
            teleops: subscriber(&node, topic::TELEOP)?,
            lidar_beats: subscriber(&node, topic::LIDAR_HEARTBEAT)?,
            costmaps: subscriber(&node, topic::COSTMAP)?,
            lidar_ns: 0,
            costmap_ns: 0,
            teleop: None,
            teleop_timeout_ns: (control.config().supervisor.teleop_timeout_ms * 1e6) as u64,
            _node: node,
            control,
            status,
            path: Vec::with_capacity(PATH_MAX_POSES),
            path_cost: Vec::with_capacity(PATH_MAX_POSES),
            pose: None,
            path_stamp_ns: None,
            plan_id: 0,
            goal_seq: 0,
            started_goal_seq: 0,
            reached_goal_seq: 0,
            reaches_goal: false,
            wake_late: Histogram::default(),
            deadline_misses: 0,
            can_write_errors: 0,
            winding_down: false,
            pose_seq: 0,
            requests_taken: 0,
            teleops_taken: 0,
            tick_tap: None,
        })
    }

    /// Write each tick's [`ControlTick`] record into `tap` (the flight
    /// recorder's: a ring allocated once, never waited for).
    pub fn record_ticks(&mut self, tap: Option<Tap>) {
        self.tick_tap = tap;
    }

    pub fn control(&self) -> &ControlLoop<B> {
        &self.control
    }

    /// Connect to every publisher on the bus now (iceoryx2 maps a
    /// publisher's data segment at a subscriber's next receive): before
    /// the first deadline, not inside a tick.
    pub fn connect(&self) -> Result<()> {
        let failed = |what: &str, e| anyhow!("cannot connect to the {what} publishers: {e:?}");
        self.poses.has_samples().map_err(|e| failed("pose", e))?;
        self.paths.has_samples().map_err(|e| failed("path", e))?;
        self.requests
            .has_samples()
            .map_err(|e| failed("request", e))?;
        self.teleops
            .has_samples()
            .map_err(|e| failed("teleop", e))?;
        self.lidar_beats
            .has_samples()
            .map_err(|e| failed("LiDAR heartbeat", e))?;
        self.costmaps
            .has_samples()
            .map_err(|e| failed("cost-map", e))?;
        Ok(())
    }

    /// The wake-up of this tick was `late_us` after its deadline, with
    /// `missed` deadlines skipped before it (the ticker's figures).
    pub fn record_wake(&mut self, late_us: f64, missed: u64) {
        self.wake_late.record(late_us);
        self.deadline_misses += missed;
    }

    pub fn wake_lateness(&self) -> &Histogram {
        &self.wake_late
    }

    pub fn deadline_misses(&self) -> u64 {
        self.deadline_misses
    }

    /// The last goal reached (its seq; 0 none).
    pub fn reached_goal(&self) -> u64 {
        self.reached_goal_seq
    }

    /// One tick at the clock's now.
    pub fn tick(&mut self, clock: &dyn Now) -> Result<TickReport> {
        let now = clock.now_ns();
        while let Some(p) = self
            .poses
            .receive()
            .map_err(|e| anyhow!("cannot receive poses: {e:?}"))?
        {
            self.pose_seq = p.seq;
            if p.valid == 1 {
                self.pose = Some((
                    p.stamp_ns,
                    Pose::new(p.position_m[0], p.position_m[1], p.rpy_rad[2]),
                ));
            }
        }
        let (mut stop, mut resume) = (self.winding_down, false);
        while let Some(r) = self
            .requests
            .receive()
            .map_err(|e| anyhow!("cannot receive requests: {e:?}"))?
        {
            self.requests_taken += 1;
            stop |= r.kind == REQUEST_STOP;
            resume |= r.kind == REQUEST_RESUME;
        }
        while let Some(t) = self
            .teleops
            .receive()
            .map_err(|e| anyhow!("cannot receive teleop commands: {e:?}"))?
        {
            self.teleops_taken += 1;
            self.teleop = Some((now, *t));
        }
        // Fresh, finite, the dead-man held: the operator drives.
        let operator = self.teleop.filter(|(at, t)| {
            now.saturating_sub(*at) <= self.teleop_timeout_ns
                && t.deadman == 1
                && t.v_m_s.is_finite()
                && t.omega_rad_s.is_finite()
        });
        let speed = self
            .control
            .chassis()
            .state()
            .motion
            .map_or(0.0, |m| m.v_m_s);
        let mut new_goal = false;
        let mut newest = None;
        let mut path_taken = (0, 0);
        while let Some(s) = self
            .paths
            .receive()
            .map_err(|e| anyhow!("cannot receive paths: {e:?}"))?
        {
            newest = Some(s);
        }
        if let Some(p) = newest {
            path_taken = (p.plan_id, p.stamp_ns);
            if p.plan_id != self.plan_id {
                self.plan_id = p.plan_id;
                self.path.clear();
                self.path_cost.clear();
                for q in p.poses() {
                    self.path.push(plan::PathPose {
                        x: q.x,
                        y: q.y,
                        yaw: q.yaw,
                        dir: q.direction,
                    });
                    self.path_cost.push(f64::from(q.cost));
                }
                let costs = &self.path_cost;
                let at = self.pose.map_or(Pose::new(0.0, 0.0, 0.0), |p| p.1);
                if self.path.len() >= 2
                    && self
                        .control
                        .follow(&self.path, |i| costs[i], speed, at)
                        .is_ok()
                {
                    self.goal_seq = p.goal_seq;
                    self.reaches_goal = p.reaches_goal == 1;
                    // A new goal's first path: the supervisor offers it
                    // (a later replan never starts the robot by itself).
                    if self.goal_seq != self.started_goal_seq {
                        self.started_goal_seq = self.goal_seq;
                        new_goal = true;
                    }
                } else {
                    self.control.stop_following();
                }
            }
            self.path_stamp_ns = (self.control.following()).then_some(p.stamp_ns);
        }
        let pose = self.pose.map_or(Pose::new(0.0, 0.0, 0.0), |p| p.1);
        let arrived = self.reaches_goal && self.control.reached(pose, speed);
        if let Some(b) = bus::newest(&self.lidar_beats, "the LiDAR's heartbeats")? {
            self.lidar_ns = b.stamp_ns;
        }
        if let Some((stamp_ns, _)) = newest_map(&self.costmaps)? {
            self.costmap_ns = stamp_ns;
        }
        let (lidar_ns, costmap_ns) = (self.lidar_ns, self.costmap_ns);
        let inputs = Inputs {
            pose_age_ms: self.pose.and_then(|p| age_ms(p.0, now)),
            lidar_age_ms: age_ms(lidar_ns, now),
            costmap_age_ms: age_ms(costmap_ns, now),
            path_age_ms: self.path_stamp_ns.and_then(|t| age_ms(t.max(1), now)),
            new_goal,
            resume,
            stop,
            arrived,
            teleop: operator.is_some(),
            ..Inputs::default()
        };
        let command = operator.map_or([0.0; 2], |(_, t)| [t.v_m_s, t.omega_rad_s]);
        let decision = self.control.tick(now, &inputs, pose, command);
        if arrived && decision.mode == Mode::Standby {
            self.reached_goal_seq = self.goal_seq;
            self.control.stop_following();
        }
        if self.control.last_write_error().is_some() {
            self.can_write_errors += 1;
        }
        self.publish(now, &inputs, &decision, pose)?;
        if let Some(tap) = &mut self.tick_tap {
            let record = ControlTick {
                tick: self.control.ticks(),
                now_ns: now,
                pose_seq: self.pose_seq,
                path_plan_id: path_taken.0,
                path_stamp_ns: path_taken.1,
                requests: self.requests_taken,
                teleops: self.teleops_taken,
                can_rx: self.control.chassis().counters().frames,
                lidar_ns,
                costmap_ns,
                command: decision.command,
                reason: decision.reason.map_or(0, |r| r.code()),
                mode: decision.mode.code(),
                winding_down: u8::from(self.winding_down),
                write_failed: u8::from(self.control.last_write_error().is_some()),
                arrived: u8::from(arrived),
            };
            // A full ring drops the record and counts it.
            tap.put(TapKind::Step, now, bytemuck::bytes_of(&record));
        }
        Ok(TickReport {
            decision,
            pose,
            arrived,
        })
    }

    /// The tick's status into its slot, which the status stage publishes
    /// (with what the other stages' messages say).
    fn publish(&self, now: u64, inputs: &Inputs, d: &Decision, pose: Pose) -> Result<()> {
        let tick = self.control.ticks();
        let t = self.control.tick_durations();
        let age = |a: Option<f64>| a.map_or(f32::NAN, |v| v as f32);
        let battery = self
            .control
            .chassis()
            .state()
            .system
            .map_or(f32::NAN, |s| s.battery_v as f32);
        // Contended by the status thread's copy at worst: this tick's
        // status is then skipped, never waited for.
        let Ok(mut m) = self.status.try_lock() else {
            return Ok(());
        };
        m.stamp_ns = now;
        m.mode = d.mode.code();
        m.reason = d.reason.map_or(0, |r| r.code());
        m.ticks = tick;
        m.deadline_misses = self.deadline_misses;
        m.battery_v = battery;
        m.pose_age_ms = age(inputs.pose_age_ms);
        m.lidar_age_ms = age(inputs.lidar_age_ms);
        m.costmap_age_ms = age(inputs.costmap_age_ms);
        m.path_age_ms = age(inputs.path_age_ms);
        if tick % QUANTILES_EVERY == 1 {
            m.tick_us_p99 = t.quantile_us(0.99) as f32;
            m.wake_late_us_p99 = self.wake_late.quantile_us(0.99) as f32;
        }
        m.tick_us_max = t.max_us() as f32;
        m.wake_late_us_max = self.wake_late.max_us() as f32;
        m.can_write_errors = self.can_write_errors;
        m.pose = [pose.x, pose.y, pose.yaw];
        m.command = d.command;
        m.measured = self
            .control
            .chassis()
            .state()
            .motion
            .map_or([f64::NAN; 2], |m| [m.v_m_s, m.omega_rad_s]);
        m.goal_seq = self.goal_seq;
        m.reached_goal_seq = self.reached_goal_seq;
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// Recorder

/// The recorder thread: demonstrations driven by hand, into a set
/// ([`crate::files::recording`]). A start request opens the set's next
/// `demo-NNN.csv` for the INS poses and a map of the drive the cost-map
/// updater fills (its [`DriveSlot`]); a stop request commits both. A
/// request it cannot follow says why in the status (`record_error`).
pub struct RecorderStage {
    poses: Subscriber<Ipc, messages::Pose, ()>,
    requests: Subscriber<Ipc, RecordRequest, ()>,
    _node: Node<Ipc>,
    config: Config,
    datum: Option<[f64; 3]>,
    /// The map of the drive under way (the updater fills it).
    drive: DriveSlot,
    /// Its state on the bus, published on each change.
    state: DemoStatus,
    state_publisher: Publisher<Ipc, DemoStatus, ()>,
    state_changed: bool,
    active: Option<Recording>,
    pose: Option<[f64; 2]>,
}

impl RecorderStage {
    /// Recordings in the world frame of `datum` (a recording needs one
    /// fixed: refused without).
    pub fn new(
        domain: &Domain,
        config: &Config,
        datum: Option<[f64; 3]>,
        drive: DriveSlot,
    ) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("recorder", domain)?;
        let r = &config.recording;
        let meta = std::path::Path::new(&r.folder)
            .join(&r.set)
            .join("meta.json");
        let mut state = DemoStatus::default();
        if let Ok(m) = crate::files::demo::SetMeta::load(&meta) {
            state.demos = m.demos.len() as u64;
        }
        Ok(Self {
            poses: subscriber(&node, topic::POSE)?,
            requests: subscriber(&node, topic::RECORD)?,
            state_publisher: publisher(&node, topic::DEMOS)?,
            _node: node,
            config: config.clone(),
            datum,
            drive,
            state,
            state_changed: true,
            active: None,
            pose: None,
        })
    }

    /// Its state, as on the bus.
    pub fn state(&self) -> &DemoStatus {
        &self.state
    }

    /// The state onto the bus if it changed.
    fn publish_state(&mut self) -> Result<()> {
        if !std::mem::take(&mut self.state_changed) {
            return Ok(());
        }
        let state = self.state;
        publish_in_place(&self.state_publisher, |m: &mut DemoStatus| {
            *m = state;
            Ok::<_, std::convert::Infallible>(())
        })?;
        Ok(())
    }

    fn set_recording(&mut self, on: bool) {
        self.state.recording = u8::from(on);
        self.state_changed = true;
    }

    fn take_drive(&self) -> Result<Option<DriveDem>> {
        Ok(self
            .drive
            .lock()
            .map_err(|_| anyhow!("the drive DEM's lock is poisoned (the updater panicked)"))?
            .take())
    }

    pub fn recording(&self) -> bool {
        self.active.is_some()
    }

    /// Take the requests and poses that came. Returns whether any came.
    pub fn poll(&mut self) -> Result<bool> {
        let mut any = false;
        while let Some(r) = self
            .requests
            .receive()
            .map_err(|e| anyhow!("cannot receive recording requests: {e:?}"))?
        {
            any = true;
            let result = match (r.start == 1, self.active.is_some()) {
                (true, false) => self.start(r.set()),
                (false, true) => self.stop(),
                // Already so: nothing to do.
                _ => Ok(()),
            };
            self.said(result.err());
        }
        while let Some(p) = self
            .poses
            .receive()
            .map_err(|e| anyhow!("cannot receive poses: {e:?}"))?
        {
            any = true;
            if p.valid != 1 {
                continue;
            }
            let [x, y, _] = p.position_m;
            self.pose = Some([x, y]);
            if let Some(rec) = self.active.as_mut() {
                let written = rec.pose(p.stamp_ns, x, y, p.rpy_rad[2]);
                let poses = rec.poses() as u64;
                self.state_changed |= poses != self.state.recorded_poses;
                self.state.recorded_poses = poses;
                if let Err(e) = written {
                    // The disk failed: what was written is kept (incomplete).
                    self.active = None;
                    self.set_recording(false);
                    let _ = self.take_drive();
                    self.said(Some(anyhow!("the recording stopped: {e}")));
                }
            }
        }
        self.publish_state()?;
        Ok(any)
    }

    fn said(&mut self, error: Option<anyhow::Error>) {
        let text = error.map(|e| format!("{e:#}")).unwrap_or_default();
        if !text.is_empty() {
            log::warn!("recording: {text}");
        }
        messages::put_text(&mut self.state.error[..], &text);
        self.state_changed = true;
    }

    fn start(&mut self, set: &str) -> Result<()> {
        let r = &self.config.recording;
        let set = if set.is_empty() { r.set.as_str() } else { set };
        crate::files::recording::check_set_name(set)?;
        let Some(datum) = self.datum else {
            bail!(
                "recordings need a fixed world frame: set [runtime] ins_datum (the INS's first fix \
                 differs from drive to drive)"
            );
        };
        let Some(at) = self.pose else {
            bail!("no pose from the INS yet: a recording starts where the robot is");
        };
        let dir = std::path::Path::new(&r.folder).join(set);
        // The map first: a recording is begun only once it has one.
        let drive = DriveDem::around(at, r.extent_m, self.config.mapping.resolution_m)?;
        let rec = Recording::begin(&dir, Some(datum), &self.config.robot, r.min_interval_s)?;
        log::info!(
            "recording {} into {} (its map allocated: {} cells)",
            rec.name(),
            dir.display(),
            (r.extent_m / self.config.mapping.resolution_m)
                .ceil()
                .powi(2)
        );
        *self
            .drive
            .lock()
            .map_err(|_| anyhow!("the drive DEM's lock is poisoned (the updater panicked)"))? =
            Some(drive);
        let meta = dir.join("meta.json");
        if let Ok(m) = crate::files::demo::SetMeta::load(&meta) {
            self.state.demos = m.demos.len() as u64;
        }
        self.active = Some(rec);
        self.state.recorded_poses = 0;
        self.set_recording(true);
        Ok(())
    }

    /// Finish the recording under way, if any (also when the firmware
    /// stops: a stop is no crash).
    pub fn stop(&mut self) -> Result<()> {
        let Some(rec) = self.active.take() else {
            return Ok(());
        };
        self.set_recording(false);
        let drive = self.take_drive()?;
        let snapshot = drive.as_ref().and_then(DriveDem::snapshot);
        let name = rec.name().to_string();
        let demos = rec.finish(snapshot.as_ref())?;
        log::info!("recorded {name}: {demos} demonstrations in the set");
        self.state.demos = demos as u64;
        self.publish_state()
    }
}

/// The status thread: the control loop's newest status and command onto
/// the bus (for `ridgeline status`, the supervisor thread and loggers),
/// with what the other stages' messages say: frames, poses, maps and plans
/// so far, the last plan's failure, the recorder of demonstrations' state.
pub struct StatusPublisher {
    status: Publisher<Ipc, Status, ()>,
    commands: Publisher<Ipc, WheelCommand, ()>,
    lidar_beats: Subscriber<Ipc, Heartbeat, ()>,
    costmaps: Subscriber<Ipc, CostMap, ()>,
    poses: Subscriber<Ipc, messages::Pose, ()>,
    plans: Subscriber<Ipc, messages::PlanEvent, ()>,
    demos: Subscriber<Ipc, DemoStatus, ()>,
    _node: Node<Ipc>,
    slot: StatusSlot,
    /// What the other stages said last: counts, the plan error, the
    /// recorder's state.
    others: Status,
    last_tick: Option<u64>,
}

impl StatusPublisher {
    /// The status of the control loop whose slot is `slot`.
    pub fn new(domain: &Domain, slot: StatusSlot) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("status", domain)?;
        Ok(Self {
            status: publisher(&node, topic::STATUS)?,
            commands: publisher(&node, topic::COMMAND)?,
            lidar_beats: subscriber(&node, topic::LIDAR_HEARTBEAT)?,
            costmaps: subscriber(&node, topic::COSTMAP)?,
            poses: subscriber(&node, topic::POSE)?,
            plans: subscriber(&node, topic::PLAN_EVENT)?,
            demos: subscriber(&node, topic::DEMOS)?,
            _node: node,
            slot,
            others: Status::default(),
            last_tick: None,
        })
    }

    /// Take what the other stages said.
    fn listen(&mut self) -> Result<()> {
        let o = &mut self.others;
        if let Some(b) = bus::newest(&self.lidar_beats, "the LiDAR's heartbeats")? {
            o.lidar_frames = b.count;
        }
        if let Some((_, seq)) = newest_map(&self.costmaps)? {
            o.costmaps = seq;
        }
        if let Some(p) = bus::newest(&self.poses, "poses")? {
            o.poses = p.seq;
        }
        if let Some(e) = bus::newest(&self.plans, "plan events")? {
            o.plans = e.seq;
            o.plan_error = e.error;
        }
        if let Some(d) = bus::newest(&self.demos, "the recorder's state")? {
            o.recording = d.recording;
            o.recorded_poses = d.recorded_poses;
            o.demos = d.demos;
            o.record_error = d.error;
        }
        Ok(())
    }

    /// Publish the status if the control loop ticked since the last call.
    /// Returns whether it did.
    pub fn poll(&mut self) -> Result<bool> {
        self.listen()?;
        let mut status = *self
            .slot
            .lock()
            .map_err(|_| anyhow!("the control loop panicked holding its status"))?;
        if self.last_tick == Some(status.ticks) || status.stamp_ns == 0 {
            return Ok(false);
        }
        self.last_tick = Some(status.ticks);
        let o = &self.others;
        status.lidar_frames = o.lidar_frames;
        status.costmaps = o.costmaps;
        status.poses = o.poses;
        status.plans = o.plans;
        status.plan_error = o.plan_error;
        status.recording = o.recording;
        status.recorded_poses = o.recorded_poses;
        status.demos = o.demos;
        status.record_error = o.record_error;
        publish_in_place(&self.commands, |m: &mut WheelCommand| {
            *m = WheelCommand {
                tick: status.ticks,
                stamp_ns: status.stamp_ns,
                v_m_s: status.command[0],
                omega_rad_s: status.command[1],
            };
            Ok::<_, std::convert::Infallible>(())
        })?;
        publish_in_place(&self.status, |m: &mut Status| {
            *m = status;
            Ok::<_, std::convert::Infallible>(())
        })?;
        Ok(true)
    }
}
