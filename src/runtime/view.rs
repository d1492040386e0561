//! `ridgeline view`: the firmware's bus, or a recording, served to
//! Foxglove over its WebSocket protocol (the `foxglove` SDK's server).
//!
//! Live, it is a process of its own that only subscribes: it publishes
//! nothing on the firmware's bus and takes no commands from a client (no
//! client publishing, no services), so a slow, stopped or killed viewer
//! costs the firmware nothing but the samples its subscribers hold (latest
//! wins). From a recording, a client's play, pause, seek and speed drive
//! the playback (Foxglove's playback controls); nothing else is taken.
//!
//! The channels are the flight recorder's Foxglove views of the messages
//! (`/pose`, `/tf`, `/costmap`, `/plan`, `/lidar`: one format, made in one
//! place, `flight::bus_records`; a recording holds them as served), and JSON
//! channels for what Foxglove plots or shows as state ([`JSON_VIEWS`]:
//! `/status`, `/command`, `/plan_event`, `/demos`, `/recorder`).
//!
//! Each client's queue holds `[view] client_queue` messages: a slow client
//! loses its oldest. The server's time goes to every client each
//! [`TIME_EVERY_MS`] on its control queue, of the same length: a client
//! that reads nothing for `client_queue` of those is disconnected.

use std::collections::BTreeMap;
use std::path::Path as FilePath;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use foxglove::websocket::{
    Capability, PlaybackCommand, PlaybackControlRequest, PlaybackState, PlaybackStatus,
    ServerListener,
};
use foxglove::{Context, RawChannel, WebSocketServer, WebSocketServerHandle};
use iceoryx2::port::subscriber::Subscriber;
use serde::Serialize;

use crate::config::{Config, ViewConfig};
use crate::files::flight_log::{self, ChannelSpec, POD_ENCODING};
use crate::plan::replan::Trigger;
use crate::runtime::bus::{self, topic};
use crate::runtime::flight::{self, CLOUD_CHANNEL, Recorded};
use crate::runtime::messages::{
    self, CostMap, DemoStatus, LidarFrame, Path, PlanEvent, Pose, RecorderStatus, Status,
    WheelCommand, text_of,
};
use crate::runtime::pipeline::Ipc;
use crate::runtime::replay::message;
use crate::runtime::supervisor::{Mode, Reason};

/// How often the server's time goes to the clients (ms): Foxglove's clock
/// of the data, and the pace at which a client that reads nothing fills
/// its control queue and is disconnected.
pub const TIME_EVERY_MS: u64 = 100;

/// One served channel: where its messages come from (a bus topic, or a
/// recording's channel) and how many were served.
#[derive(Debug, Clone, Serialize)]
pub struct ServedChannel {
    pub from: String,
    /// Drawn by the viewer from `from` (not a message of its own).
    pub drawn: bool,
    pub messages: u64,
}

/// The channels a viewer serves, each advertised when made, with the
/// messages served on each.
pub struct Served {
    ctx: Arc<Context>,
    channels: BTreeMap<String, Arc<RawChannel>>,
    counts: BTreeMap<String, ServedChannel>,
}

impl Served {
    fn new(ctx: Arc<Context>) -> Self {
        Self {
            ctx,
            channels: BTreeMap::new(),
            counts: BTreeMap::new(),
        }
    }

    /// The channel `spec`, made (and advertised to the clients) if it is
    /// not yet.
    fn channel(&mut self, spec: &ChannelSpec) -> Result<&Arc<RawChannel>> {
        if !self.channels.contains_key(&spec.topic) {
            let c = foxglove::ChannelBuilder::new(&spec.topic)
                .message_encoding(&spec.message_encoding)
                .schema(foxglove::Schema::new(
                    &spec.schema_name,
                    &spec.schema_encoding,
                    spec.schema_data.clone(),
                ))
                .context(&self.ctx)
                .build_raw()
                .map_err(|e| anyhow!("cannot make the channel {}: {e}", spec.topic))?;
            self.channels.insert(spec.topic.clone(), c);
        }
        Ok(&self.channels[&spec.topic])
    }

    /// One message from `from` on the channel `spec`, at `log_ns` (the
    /// firmware's clock, as the recordings' log times).
    pub fn log(&mut self, spec: &ChannelSpec, from: &str, log_ns: u64, data: &[u8]) -> Result<()> {
        self.served(spec, (from, false), log_ns, data)
    }

    /// Whether a client subscribes to the channel `spec` (made if not yet).
    fn wanted(&mut self, spec: &ChannelSpec) -> Result<bool> {
        Ok(self.channel(spec)?.has_sinks())
    }

    /// One message the viewer drew from `from`'s.
    fn drawn(&mut self, spec: &ChannelSpec, from: &str, log_ns: u64, data: &[u8]) -> Result<()> {
        self.served(spec, (from, true), log_ns, data)
    }

    fn served(
        &mut self,
        spec: &ChannelSpec,
        (from, drawn): (&str, bool),
        log_ns: u64,
        data: &[u8],
    ) -> Result<()> {
        let channel = self.channel(spec)?;
        channel.log_with_meta(data, foxglove::PartialMetadata::with_log_time(log_ns));
        self.counts
            .entry(spec.topic.clone())
            .or_insert_with(|| ServedChannel {
                from: from.into(),
                drawn,
                messages: 0,
            })
            .messages += 1;
        Ok(())
    }

    /// A bus message, live: its JSON view and its Foxglove views (the
    /// recorder's), as it has them; not its bytes, which Foxglove cannot
    /// read.
    fn bus<T: Recorded>(&mut self, topic: &'static str, m: &T) -> Result<()> {
        // An unstamped message (the recorder of demonstrations' state) at
        // the time it came.
        let at = match m.stamp_ns() {
            0 => crate::runtime::clock::monotonic_ns(),
            t => t,
        };
        if let Some(j) = json_view(topic) {
            self.json(j, topic, at, m.used())?;
        }
        for (spec, data) in flight::bus_records(topic, m)?.into_iter().skip(1) {
            self.log(&spec, topic, at, &data)?;
        }
        Ok(())
    }

    /// A message of `j`'s type (its bytes) as JSON on `j`'s channel.
    fn json(&mut self, j: &JsonView, from: &str, log_ns: u64, bytes: &[u8]) -> Result<()> {
        let value = (j.of)(bytes).ok_or_else(|| {
            anyhow!(
                "a {} message of {} bytes is larger than its type",
                j.topic,
                bytes.len()
            )
        })?;
        let data = serde_json::to_vec(&value).map_err(|e| anyhow!("{} as JSON: {e}", j.channel))?;
        self.log(&json_spec(j), from, log_ns, &data)
    }

    /// Messages served so far, per channel.
    pub fn counts(&self) -> &BTreeMap<String, ServedChannel> {
        &self.counts
    }
}

/// Points the driven track keeps (its oldest go first), and how far apart.
const TRACK_POINTS: usize = 2000;
const TRACK_STEP_M: f64 = 0.2;

/// How often (ns of the data's time) the outline and the track are sent.
const DRAW_EVERY_NS: u64 = 1_000_000_000;

/// What the viewer draws itself, live and from a recording alike: the
/// robot's outline in `base` and the driven track, from the poses; the
/// LiDAR's mounting (base → lidar), with each cloud; the terrain's
/// features, from the maps' elevation, on request.
struct Decor {
    robot: crate::config::RobotConfig,
    mapping: crate::config::MappingConfig,
    features: crate::terrain::features::FeatureParams,
    specs: DecorSpecs,
    track: std::collections::VecDeque<[f64; 3]>,
    drawn_ns: Option<u64>,
    terrain_ns: Option<u64>,
    /// The wall's time of the last terrain: a fast playback draws it no
    /// more often than live.
    terrain_wall: Option<Instant>,
}

/// The channels [`Decor`] draws on.
struct DecorSpecs {
    footprint: ChannelSpec,
    track: ChannelSpec,
    mount: ChannelSpec,
    terrain: ChannelSpec,
}

impl DecorSpecs {
    fn new() -> Result<Self> {
        use foxglove::messages as fx;
        Ok(Self {
            footprint: ChannelSpec::foxglove::<fx::SceneUpdate>(flight::FOOTPRINT_CHANNEL)?,
            track: ChannelSpec::foxglove::<fx::PosesInFrame>(flight::TRACK_CHANNEL)?,
            mount: ChannelSpec::foxglove::<fx::FrameTransform>(flight::MOUNT_CHANNEL)?,
            terrain: ChannelSpec::foxglove::<fx::Grid>(flight::TERRAIN_CHANNEL)?,
        })
    }

    fn all(&self) -> [&ChannelSpec; 4] {
        [&self.footprint, &self.track, &self.mount, &self.terrain]
    }
}

/// Whether a drawing last made at `last` (ns of the data's time) is due
/// again at `at`: [`DRAW_EVERY_NS`] later, or at once after a jump back.
fn due(last: Option<u64>, at: u64) -> bool {
    last.is_none_or(|t| at < t || at - t >= DRAW_EVERY_NS)
}

impl Decor {
    /// Drawn as `config`'s robot; its channels advertised on `out`.
    fn new(config: &Config, out: &mut Served) -> Result<Self> {
        let specs = DecorSpecs::new()?;
        for spec in specs.all() {
            out.channel(spec)?;
        }
        Ok(Self {
            robot: config.robot.clone(),
            mapping: config.mapping.clone(),
            features: config.feature_params(),
            specs,
            track: std::collections::VecDeque::with_capacity(TRACK_POINTS),
            drawn_ns: None,
            terrain_ns: None,
            terrain_wall: None,
        })
    }

    /// Whether the terrain's features are to be drawn of a map at `at`:
    /// only on request (a client subscribes to `/terrain`), each
    /// [`DRAW_EVERY_NS`] of the data's time and of the wall's at most.
    fn terrain_due(&mut self, at: u64, out: &mut Served) -> Result<bool> {
        let wall_due = self
            .terrain_wall
            .is_none_or(|t| t.elapsed() >= Duration::from_nanos(DRAW_EVERY_NS));
        Ok(wall_due && due(self.terrain_ns, at) && out.wanted(&self.specs.terrain)?)
    }

    /// The terrain's features (the method's slope, roughness and step:
    /// eq. 3–4, the configuration's `[features]`) of a map's elevation,
    /// from `from` at `at`, if due ([`Self::terrain_due`]).
    fn terrain(&mut self, m: &CostMap, (from, at): (&str, u64), out: &mut Served) -> Result<()> {
        if !self.terrain_due(at, out)? {
            return Ok(());
        }
        self.terrain_ns = Some(at);
        self.terrain_wall = Some(Instant::now());
        let g = crate::terrain::GridGeometry::new(
            m.rows as usize,
            m.cols as usize,
            m.resolution_m,
            m.origin_m,
        )
        .map_err(|e| anyhow!("a cost map of {from} has no grid: {e}"))?;
        let heights: Vec<f64> = m
            .used_cells()
            .iter()
            .map(|c| f64::from(c.elevation_m))
            .collect();
        let dem = crate::terrain::Grid::from_vec(g, heights)
            .map_err(|e| anyhow!("a cost map of {from} does not fill its grid: {e}"))?;
        let f = crate::terrain::features::compute_features(&dem, &self.features);
        out.drawn(
            &self.specs.terrain,
            from,
            at,
            &flight::terrain_message(&f, at)?,
        )
    }

    /// A pose (from `from`, at `at`: its stamp live, its log time
    /// recorded): a point of the track if it moved, and the outline and
    /// track drawn each [`DRAW_EVERY_NS`].
    fn pose(&mut self, p: &Pose, (from, at): (&str, u64), out: &mut Served) -> Result<()> {
        let ([x, y, _], yaw) = (p.position_m, p.rpy_rad[2]);
        if p.valid != 1 || !(x.is_finite() && y.is_finite() && yaw.is_finite()) {
            return Ok(());
        }
        if self
            .track
            .back()
            .is_none_or(|l| (l[0] - x).hypot(l[1] - y) >= TRACK_STEP_M)
        {
            if self.track.len() == TRACK_POINTS {
                self.track.pop_front();
            }
            self.track.push_back([x, y, yaw]);
        }
        if !due(self.drawn_ns, at) {
            return Ok(());
        }
        self.drawn_ns = Some(at);
        let outline = flight::footprint_message(&self.robot, at)?;
        out.drawn(&self.specs.footprint, from, at, &outline)?;
        let track = flight::track_message(self.track.make_contiguous(), at)?;
        out.drawn(&self.specs.track, from, at, &track)
    }

    /// A cloud came at `at_ns` (from `from`): the mounting with it.
    fn cloud(&mut self, at_ns: u64, from: &str, out: &mut Served) -> Result<()> {
        let mount = flight::lidar_mount_tf(&self.mapping, at_ns)?;
        out.drawn(&self.specs.mount, from, at_ns, &mount)
    }

    /// A seek: the track starts again.
    fn reset(&mut self) {
        self.track.clear();
        self.drawn_ns = None;
        self.terrain_ns = None;
    }
}

/// A JSON channel (Foxglove shows its fields and plots its numbers).
fn json_spec(j: &JsonView) -> ChannelSpec {
    ChannelSpec {
        topic: j.channel.into(),
        schema_name: j.schema.into(),
        schema_encoding: "jsonschema".into(),
        schema_data: br#"{"type":"object"}"#.to_vec(),
        message_encoding: "json".into(),
    }
}

/// A bus topic the viewer serves as JSON (Foxglove cannot read the bus's
/// bytes): its channel, its schema's name, the topic, the type its
/// messages must be (a recording's schema name), and how one message (its
/// recorded bytes, a prefix of the type) reads.
pub struct JsonView {
    pub channel: &'static str,
    schema: &'static str,
    pub topic: &'static str,
    type_name: fn() -> &'static str,
    of: fn(&[u8]) -> Option<serde_json::Value>,
}

/// The viewer's JSON channels.
pub const STATUS_CHANNEL: &str = "/status";
pub const COMMAND_CHANNEL: &str = "/command";
pub const PLAN_EVENT_CHANNEL: &str = "/plan_event";
pub const DEMOS_CHANNEL: &str = "/demos";
pub const RECORDER_CHANNEL: &str = "/recorder";
pub const JSON_VIEWS: [JsonView; 5] = [
    JsonView {
        channel: STATUS_CHANNEL,
        schema: "ridgeline.Status",
        topic: topic::STATUS,
        type_name: messages::type_name::<Status>,
        of: |b| message::<Status>(b).map(|s| status_json(&s)),
    },
    JsonView {
        channel: COMMAND_CHANNEL,
        schema: "ridgeline.WheelCommand",
        topic: topic::COMMAND,
        type_name: messages::type_name::<WheelCommand>,
        of: |b| {
            message::<WheelCommand>(b).map(|c| {
                serde_json::json!({"tick": c.tick, "v_m_s": c.v_m_s, "omega_rad_s": c.omega_rad_s})
            })
        },
    },
    JsonView {
        channel: PLAN_EVENT_CHANNEL,
        schema: "ridgeline.PlanEvent",
        topic: topic::PLAN_EVENT,
        type_name: messages::type_name::<PlanEvent>,
        of: |b| message::<PlanEvent>(b).map(|e| plan_event_json(&e)),
    },
    JsonView {
        channel: DEMOS_CHANNEL,
        schema: "ridgeline.DemoStatus",
        topic: topic::DEMOS,
        type_name: messages::type_name::<DemoStatus>,
        of: |b| {
            message::<DemoStatus>(b).map(|d| {
                serde_json::json!({
                    "recording": d.recording == 1,
                    "recorded_poses": d.recorded_poses,
                    "demos": d.demos,
                    "error": Some(text_of(&d.error)).filter(|t| !t.is_empty()),
                })
            })
        },
    },
    JsonView {
        channel: RECORDER_CHANNEL,
        schema: "ridgeline.RecorderStatus",
        topic: topic::RECORDER,
        type_name: messages::type_name::<RecorderStatus>,
        of: |b| {
            message::<RecorderStatus>(b).map(|r| {
                serde_json::json!({
                    "recording": r.recording == 1,
                    "file": r.file(),
                    "received": r.received,
                    "dropped": r.dropped,
                    "bytes": r.bytes,
                    "error": Some(r.error()).filter(|t| !t.is_empty()),
                })
            })
        },
    },
];

/// The JSON view of a bus topic's messages, if it has one.
fn json_view(topic: &str) -> Option<&'static JsonView> {
    JSON_VIEWS.iter().find(|j| j.topic == topic)
}

/// A NaN (an age never measured) as null.
fn finite(v: f32) -> Option<f32> {
    v.is_finite().then_some(v)
}

/// The status as Foxglove shows it: the mode and its reason by name, the
/// watchdogs' ages, the counters, the loop's figures.
fn status_json(s: &Status) -> serde_json::Value {
    serde_json::json!({
        "mode": Mode::from_code(s.mode).map_or("unknown", Mode::name),
        "reason": Reason::from_code(s.reason).map(Reason::name),
        "ticks": s.ticks,
        "deadline_misses": s.deadline_misses,
        "ages_ms": {
            "pose": finite(s.pose_age_ms),
            "lidar": finite(s.lidar_age_ms),
            "costmap": finite(s.costmap_age_ms),
            "path": finite(s.path_age_ms),
        },
        "counts": {
            "lidar_frames": s.lidar_frames,
            "poses": s.poses,
            "costmaps": s.costmaps,
            "plans": s.plans,
            "can_write_errors": s.can_write_errors,
        },
        "tick_us": {"p99": s.tick_us_p99, "max": s.tick_us_max},
        "wake_late_us": {"p99": s.wake_late_us_p99, "max": s.wake_late_us_max},
        "battery_v": finite(s.battery_v),
        "pose": s.pose,
        "command": {"v_m_s": s.command[0], "omega_rad_s": s.command[1]},
        "measured": {
            "v_m_s": s.measured[0].is_finite().then_some(s.measured[0]),
            "omega_rad_s": s.measured[1].is_finite().then_some(s.measured[1]),
        },
        "goal_seq": s.goal_seq,
        "reached_goal_seq": s.reached_goal_seq,
        "plan_error": Some(s.plan_error()).filter(|e| !e.is_empty()),
        "recording": s.recording == 1,
        "recorded_poses": s.recorded_poses,
        "demos": s.demos,
        "record_error": Some(s.record_error()).filter(|e| !e.is_empty()),
    })
}

fn plan_event_json(e: &PlanEvent) -> serde_json::Value {
    serde_json::json!({
        "seq": e.seq,
        "trigger": Trigger::from_code(e.trigger).map(Trigger::name),
        "adopted": e.adopted == 1,
        "reaches_goal": e.reaches_goal == 1,
        "goal_refused": e.goal_refused == 1,
        "time_limited": e.time_limited == 1,
        "goal_seq": e.goal_seq,
        "plan_id": e.plan_id,
        "target": e.target,
        "plan_ms": e.plan_us * 1e-3,
        "error": Some(text_of(&e.error)).filter(|t| !t.is_empty()),
    })
}

/// The viewer's node on the bus (one viewer per bus).
const VIEW_NODE: &str = "view";

/// Playback speeds a client may ask for (× real time); others are clamped.
const SPEEDS: std::ops::RangeInclusive<f32> = 0.01..=100.0;

/// Where a recording's playback is, shared by the server's listener (a
/// client's requests) and the playing loop.
#[derive(Debug, Clone)]
struct Playing {
    playing: bool,
    speed: f32,
    /// The playback's time (ns, the recording's log times).
    at_ns: u64,
    ended: bool,
    /// A seek asked for and not yet made.
    seek: Option<u64>,
    /// Set by each request; the loop takes it.
    changed: bool,
}

impl Playing {
    fn state(&self, did_seek: bool) -> PlaybackState {
        PlaybackState {
            status: if self.ended {
                PlaybackStatus::Ended
            } else if self.playing {
                PlaybackStatus::Playing
            } else {
                PlaybackStatus::Paused
            },
            current_time: self.at_ns,
            playback_speed: self.speed,
            did_seek,
            request_id: None,
        }
    }
}

/// The server's listener: clients counted as they come and go, and a
/// recording's playback requests.
struct Listener {
    connected: AtomicU64,
    disconnected: AtomicU64,
    /// With a recording: its time range and where its playback is.
    playback: Option<((u64, u64), Mutex<Playing>)>,
}

impl Listener {
    fn new(range: Option<(u64, u64)>) -> Self {
        Self {
            connected: AtomicU64::new(0),
            disconnected: AtomicU64::new(0),
            playback: range.map(|r| {
                let p = Playing {
                    playing: false,
                    speed: 1.0,
                    at_ns: r.0,
                    ended: false,
                    seek: None,
                    changed: false,
                };
                (r, Mutex::new(p))
            }),
        }
    }

    fn clients(&self) -> Clients {
        Clients {
            connected: self.connected.load(Ordering::Relaxed),
            disconnected: self.disconnected.load(Ordering::Relaxed),
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl ServerListener for Listener {
    fn on_client_connect(&self) {
        let n = self.connected.fetch_add(1, Ordering::Relaxed) + 1;
        log::info!("a client connected ({n} so far)");
    }

    fn on_client_disconnect(&self) {
        let n = self.disconnected.fetch_add(1, Ordering::Relaxed) + 1;
        log::info!("a client disconnected ({n} so far)");
    }

    fn on_playback_control_request(&self, r: PlaybackControlRequest) -> Option<PlaybackState> {
        let ((start, end), playing) = self.playback.as_ref()?;
        let mut p = lock(playing);
        if r.playback_speed.is_finite() && r.playback_speed > 0.0 {
            p.speed = r.playback_speed.clamp(*SPEEDS.start(), *SPEEDS.end());
        }
        let play = r.playback_command == PlaybackCommand::Play;
        // Play at the end starts again from the start.
        let seek = r
            .seek_time
            .or_else(|| (play && p.ended).then_some(*start))
            .map(|t| t.clamp(*start, *end));
        if let Some(t) = seek {
            p.seek = Some(t);
            p.at_ns = t;
            p.ended = false;
        }
        p.playing = play && !p.ended;
        p.changed = true;
        Some(p.state(seek.is_some()))
    }
}

/// Clients that came, and that went (the SDK disconnects a client whose
/// control queue is full: one that reads nothing).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Clients {
    pub connected: u64,
    pub disconnected: u64,
}

/// What a viewer served, when it ends.
#[derive(Debug, Clone, Serialize)]
pub struct ViewSummary {
    pub address: String,
    /// The recording served (None: the live bus).
    pub file: Option<std::path::PathBuf>,
    /// Messages served per channel, with where they came from.
    pub served: BTreeMap<String, ServedChannel>,
    pub clients: Clients,
}

/// A viewer's server, listening.
struct Server {
    handle: WebSocketServerHandle,
    listener: Arc<Listener>,
    address: String,
    /// Kept for the server's network thread.
    _runtime: tokio::runtime::Runtime,
}

impl Server {
    /// The WebSocket server on `v.bind`:`v.port` (port 0: any free one),
    /// its clients' queues bounded by `v.client_queue`, on one network
    /// thread behind the firmware's (a niceness of 10); with playback
    /// controls over `range` for a recording.
    fn start(ctx: &Arc<Context>, v: &ViewConfig, range: Option<(u64, u64)>) -> Result<Self> {
        // SAFETY: nice(2) on this process.
        if unsafe { libc::nice(10) } == -1 {
            log::warn!("the viewer runs at the firmware's niceness: nice(10) was refused");
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("view-ws")
            .enable_all()
            .build()
            .map_err(|e| anyhow!("cannot start the viewer's network thread: {e}"))?;
        let listener = Arc::new(Listener::new(range));
        let mut server = WebSocketServer::new()
            .name("ridgeline")
            .bind(v.bind.clone(), v.port)
            .context(ctx)
            .capabilities([Capability::Time])
            .listener(listener.clone())
            .message_backlog_size(v.client_queue)
            .tokio_runtime(runtime.handle());
        if let Some((start, end)) = range {
            server = server.playback_time_range(start, end);
        }
        let handle = server.start_blocking().map_err(|e| {
            anyhow!(
                "cannot serve on {}:{}: {e} (another viewer or program has the port? give --port)",
                v.bind,
                v.port
            )
        })?;
        let host = match v.bind.parse::<std::net::IpAddr>() {
            Ok(std::net::IpAddr::V6(ip)) => format!("[{ip}]"),
            _ => v.bind.clone(),
        };
        let address = format!("ws://{host}:{}", handle.port());
        Ok(Self {
            handle,
            listener,
            address,
            _runtime: runtime,
        })
    }

    fn summary(self, file: Option<&FilePath>, served: &Served) -> ViewSummary {
        let clients = self.listener.clients();
        drop(self.handle.stop());
        ViewSummary {
            address: self.address,
            file: file.map(FilePath::to_path_buf),
            served: served.counts().clone(),
            clients,
        }
    }
}

/// The server's time sent at most each [`TIME_EVERY_MS`].
struct Ticker {
    last: Option<Instant>,
}

impl Ticker {
    fn tick(&mut self, handle: &WebSocketServerHandle, now_ns: u64) {
        if self
            .last
            .is_none_or(|t| t.elapsed() >= Duration::from_millis(TIME_EVERY_MS))
        {
            handle.broadcast_time(now_ns);
            self.last = Some(Instant::now());
        }
    }
}

/// The subscribers of the live view.
struct Live {
    poses: Subscriber<Ipc, Pose, ()>,
    maps: Subscriber<Ipc, CostMap, ()>,
    paths: Subscriber<Ipc, Path, ()>,
    events: Subscriber<Ipc, PlanEvent, ()>,
    statuses: Subscriber<Ipc, Status, ()>,
    commands: Subscriber<Ipc, WheelCommand, ()>,
    demos: Subscriber<Ipc, DemoStatus, ()>,
    recorder: Subscriber<Ipc, RecorderStatus, ()>,
    /// None: clouds off, or the LiDAR's topic admits no more subscribers.
    frames: Option<Subscriber<Ipc, LidarFrame, ()>>,
}

/// `ridgeline view [--sim]`: the firmware's bus of `config` (the
/// real-time simulation's with `sim`) served until `stop` says so;
/// `started` is told the address once the server listens.
pub fn serve_live(
    config: &Config,
    sim: bool,
    started: impl FnOnce(&str),
    stop: impl Fn() -> bool,
) -> Result<ViewSummary> {
    let v = &config.view;
    let domain = crate::runtime::run::domain(&config.runtime, sim);
    // One viewer per bus: each holds a subscriber of every topic, and the
    // LiDAR frames' topic admits four (the updater, the flight recorder,
    // a viewer, one tool). Foxglove connects any number of clients to it.
    let viewers = domain.live_nodes(VIEW_NODE)?;
    if viewers > 0 {
        bail!(
            "a viewer already serves the bus {:?}: connect Foxglove to it (one viewer serves \
             any number of clients), or end it first",
            domain.prefix
        );
    }
    let ctx = Context::new();
    let server = Server::start(&ctx, v, None)?;
    let (node, _) = bus::node::<Ipc>(VIEW_NODE, &domain)?;
    let frames = if v.lidar_cloud_hz > 0.0 {
        match bus::subscriber(&node, topic::LIDAR) {
            Ok(s) => Some(s),
            Err(e) => {
                log::warn!("no LiDAR clouds: {e:#} (the frames' topic admits three subscribers)");
                None
            }
        }
    } else {
        None
    };
    let live = Live {
        poses: bus::subscriber(&node, topic::POSE)?,
        maps: bus::subscriber(&node, topic::COSTMAP)?,
        paths: bus::subscriber(&node, topic::PATH)?,
        events: bus::subscriber(&node, topic::PLAN_EVENT)?,
        statuses: bus::subscriber(&node, topic::STATUS)?,
        commands: bus::subscriber(&node, topic::COMMAND)?,
        demos: bus::subscriber(&node, topic::DEMOS)?,
        recorder: bus::subscriber(&node, topic::RECORDER)?,
        frames,
    };
    // Every channel advertised before any message comes: a client
    // subscribes to all at once, and sees the run from its start.
    let mut served = Served::new(ctx);
    for spec in flight::view_specs()? {
        served.channel(&spec)?;
    }
    for j in &JSON_VIEWS {
        served.channel(&json_spec(j))?;
    }
    let mut decor = Decor::new(config, &mut served)?;
    started(&server.address);
    let cloud_every_ns = if v.lidar_cloud_hz > 0.0 {
        (1e9 / v.lidar_cloud_hz) as u64
    } else {
        u64::MAX
    };
    let mut last_cloud: Option<u64> = None;
    let mut ticker = Ticker { last: None };
    while !stop() {
        let any = take(
            &live,
            &mut served,
            (v, &mut decor),
            cloud_every_ns,
            &mut last_cloud,
        )?;
        ticker.tick(&server.handle, crate::runtime::clock::monotonic_ns());
        if !any {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let summary = server.summary(None, &served);
    // The firmware may be gone: what its bus left is removed once no
    // process uses it (the firmware's own end left it to the viewer).
    drop(live);
    drop(node);
    domain.remove_leftovers_if_idle();
    Ok(summary)
}

/// Every message of `sub` since the last look, served. Whether any came.
fn drain<T: Recorded>(
    sub: &Subscriber<Ipc, T, ()>,
    topic: &'static str,
    out: &mut Served,
) -> Result<bool> {
    let mut any = false;
    while let Some(s) = sub
        .receive()
        .map_err(|e| anyhow!("the viewer cannot receive {topic}: {e:?}"))?
    {
        out.bus(topic, s.payload())?;
        any = true;
    }
    Ok(any)
}

/// Everything that came since the last look, served. Whether anything
/// came.
fn take(
    live: &Live,
    out: &mut Served,
    (v, decor): (&ViewConfig, &mut Decor),
    cloud_every_ns: u64,
    last_cloud: &mut Option<u64>,
) -> Result<bool> {
    let mut any = false;
    while let Some(s) = live
        .poses
        .receive()
        .map_err(|e| anyhow!("the viewer cannot receive poses: {e:?}"))?
    {
        out.bus(topic::POSE, s.payload())?;
        decor.pose(s.payload(), (topic::POSE, s.payload().stamp_ns), out)?;
        any = true;
    }
    while let Some(s) = live
        .maps
        .receive()
        .map_err(|e| anyhow!("the viewer cannot receive cost maps: {e:?}"))?
    {
        out.bus(topic::COSTMAP, s.payload())?;
        let at = s.payload().published_ns;
        decor.terrain(s.payload(), (topic::COSTMAP, at), out)?;
        any = true;
    }
    any |= drain(&live.paths, topic::PATH, out)?;
    any |= drain(&live.events, topic::PLAN_EVENT, out)?;
    any |= drain(&live.statuses, topic::STATUS, out)?;
    any |= drain(&live.commands, topic::COMMAND, out)?;
    any |= drain(&live.demos, topic::DEMOS, out)?;
    any |= drain(&live.recorder, topic::RECORDER, out)?;
    if let Some(frames) = &live.frames {
        while let Some(s) = frames
            .receive()
            .map_err(|e| anyhow!("the viewer cannot receive LiDAR frames: {e:?}"))?
        {
            any = true;
            let f = s.payload();
            if last_cloud.is_some_and(|t| f.received_ns.saturating_sub(t) < cloud_every_ns) {
                continue;
            }
            *last_cloud = Some(f.received_ns);
            let points = flight::cloud(f, v.lidar_cloud_stride);
            let spec = ChannelSpec::foxglove::<foxglove::messages::PointCloud>(CLOUD_CHANNEL)?;
            let cloud = flight::cloud_message(f.received_ns, &points)?;
            out.log(&spec, topic::LIDAR, f.received_ns, &cloud)?;
            decor.cloud(f.received_ns, topic::LIDAR, out)?;
        }
    }
    Ok(any)
}

/// How a recording's channel is served.
enum FromFile {
    /// As it is (Foxglove's schemas, JSON).
    Verbatim(ChannelSpec),
    /// A bus message's bytes, as its JSON view.
    Json(&'static JsonView),
    /// The poses' bytes, which the viewer draws from ([`Decor`]).
    Poses,
    /// The cost maps' bytes, whose elevation the terrain's features are
    /// drawn from, on request.
    Maps,
}

/// What a recording holds to serve: its time range and channels.
pub struct Recording {
    pub start_ns: u64,
    pub end_ns: u64,
    pub channels: usize,
}

/// The longest pause between two served messages of a playback (ms): the
/// loop looks at the client's requests at least this often.
const PLAY_STEP_MS: u64 = 20;

/// `ridgeline view FILE.mcap`: the recording's channels served as the live
/// view serves them, paused at its start until a client plays, seeks or
/// changes the speed (Foxglove's playback controls), until `stop` says so;
/// `started` is told the address and what the recording holds.
pub fn serve_file(
    config: &Config,
    file: &FilePath,
    started: impl FnOnce(&str, &Recording),
    stop: impl Fn() -> bool,
) -> Result<ViewSummary> {
    let map = flight_log::map(file)?;
    if map.len() < 8 || &map[..8] != mcap::MAGIC {
        bail!(
            "{} is not an MCAP recording (it does not begin with MCAP's magic bytes)",
            file.display()
        );
    }
    let recover = format!(
        "`ridgeline log recover {} --out WHOLE.mcap` writes what it holds into a whole \
         recording: view that",
        file.display()
    );
    let summary = match mcap::Summary::read(&map) {
        Ok(Some(s)) => s,
        Ok(None) => bail!(
            "{} has no index (its recorder did not finish): {recover}",
            file.display()
        ),
        Err(e) => bail!(
            "{}: its index cannot be read ({e}): {recover}",
            file.display()
        ),
    };
    let ctx = Context::new();
    let mut served = Served::new(ctx.clone());
    let mut sources: BTreeMap<u16, FromFile> = BTreeMap::new();
    for (id, c) in &summary.channels {
        let Some(schema) = &c.schema else { continue };
        let source = match c.message_encoding.as_str() {
            "protobuf" | "json" => FromFile::Verbatim(ChannelSpec {
                topic: c.topic.clone(),
                schema_name: schema.name.clone(),
                schema_encoding: schema.encoding.clone(),
                schema_data: schema.data.to_vec(),
                message_encoding: c.message_encoding.clone(),
            }),
            POD_ENCODING if c.topic == flight::bus_channel(topic::POSE) => {
                if schema.name != messages::type_name::<Pose>() {
                    log::warn!(
                        "{}: its poses are of the type {}, not this version's: no track drawn",
                        file.display(),
                        schema.name
                    );
                    continue;
                }
                FromFile::Poses
            }
            POD_ENCODING if c.topic == flight::bus_channel(topic::COSTMAP) => {
                if schema.name != messages::type_name::<CostMap>() {
                    log::warn!(
                        "{}: its cost maps are of the type {}, not this version's: no terrain \
                         drawn",
                        file.display(),
                        schema.name
                    );
                    continue;
                }
                FromFile::Maps
            }
            POD_ENCODING => {
                let Some(j) = JSON_VIEWS
                    .iter()
                    .find(|j| flight::bus_channel(j.topic) == c.topic)
                else {
                    continue;
                };
                if schema.name != (j.type_name)() {
                    log::warn!(
                        "{}: its {} is of the type {}, not this version's {}: not served",
                        file.display(),
                        c.topic,
                        schema.name,
                        (j.type_name)()
                    );
                    continue;
                }
                FromFile::Json(j)
            }
            _ => continue,
        };
        match &source {
            FromFile::Verbatim(spec) => {
                served.channel(spec)?;
            }
            FromFile::Json(j) => {
                served.channel(&json_spec(j))?;
            }
            FromFile::Poses | FromFile::Maps => {}
        }
        sources.insert(*id, source);
    }
    // Drawn as the recorded run's robot was.
    let recorded = crate::runtime::replay::recorded_config(file).unwrap_or_else(|e| {
        log::warn!("{e:#}: the outline and the LiDAR's mounting are this configuration's");
        config.clone()
    });
    let mut decor = Decor::new(&recorded, &mut served)?;
    let range =
        playable_range(&summary).map_err(|e| anyhow!("{}: {e}: {recover}", file.display()))?;
    let server = Server::start(&ctx, &config.view, Some(range))?;
    started(
        &server.address,
        &Recording {
            start_ns: range.0,
            end_ns: range.1,
            channels: served.channels.len(),
        },
    );
    let topics: std::collections::BTreeSet<String> = sources
        .keys()
        .filter_map(|id| summary.channels.get(id).map(|c| c.topic.clone()))
        .collect();
    let reader_at = |t: u64| {
        let mut options = mcap::sans_io::indexed_reader::IndexedReaderOptions::new()
            .starting_at(t)
            .include_topics(topics.clone());
        options.record_length_limit = Some(flight_log::MAX_CHUNK_BYTES as usize);
        mcap::sans_io::indexed_reader::IndexedReader::new_with_options(&summary, options)
            .map_err(|e| anyhow!("{}: cannot read it from {t} ns: {e}", file.display()))
    };
    let Some((_, playing)) = &server.listener.playback else {
        bail!("the viewer's server has no playback");
    };
    let mut reader = reader_at(range.0)?;
    // The next message, read ahead: (channel, log time, bytes).
    let mut next: Option<(u16, u64, Vec<u8>)> = None;
    // The playback's clock: `from_ns` of the recording at `since` of the
    // wall's, at `speed`.
    let (mut from_ns, mut since, mut speed, mut play) = (range.0, Instant::now(), 1.0f64, false);
    let mut ticker = Ticker { last: None };
    let mut skipped = 0u64;
    while !stop() {
        let now_ns = |from_ns: u64, since: Instant, speed: f64, play: bool| -> u64 {
            if play {
                from_ns.saturating_add((since.elapsed().as_secs_f64() * speed * 1e9) as u64)
            } else {
                from_ns
            }
        };
        // A client's request: a seek, a speed, play or pause.
        let asked = {
            let mut p = lock(playing);
            let asked = p.changed.then(|| (p.seek.take(), p.speed, p.playing));
            p.changed = false;
            asked
        };
        if let Some((seek, s, on)) = asked {
            from_ns = now_ns(from_ns, since, speed, play);
            if let Some(t) = seek {
                reader = reader_at(t)?;
                next = None;
                decor.reset();
                from_ns = t;
                ticker.last = None;
            }
            (since, speed, play) = (Instant::now(), f64::from(s), on);
        }
        let at = now_ns(from_ns, since, speed, play);
        ticker.tick(&server.handle, at.min(range.1));
        lock(playing).at_ns = at.min(range.1);
        if !play {
            std::thread::sleep(Duration::from_millis(PLAY_STEP_MS));
            continue;
        }
        if next.is_none() {
            next = match read_next(&mut reader, &map) {
                Ok(n) => n,
                // What is left cannot be read: the playback ends there.
                Err(e) => {
                    log::error!(
                        "{}: {e:#}; the playback ends here: {recover}",
                        file.display()
                    );
                    None
                }
            };
        }
        // The end (a message logged past the index's end is past it too).
        let Some((channel, log_ns, data)) = next.as_ref().filter(|n| n.1 <= range.1) else {
            // Said to every client, under the lock, so no request slips
            // between; unless a client asked for something since this
            // turn began (its request stands).
            let mut p = lock(playing);
            if p.changed {
                continue;
            }
            (p.playing, p.ended, p.at_ns) = (false, true, range.1);
            server.handle.broadcast_time(range.1);
            server.handle.broadcast_playback_state(p.state(false));
            drop(p);
            (from_ns, play) = (range.1, false);
            continue;
        };
        if *log_ns > at {
            let wait_ns = ((*log_ns - at) as f64 / speed) as u64;
            std::thread::sleep(
                Duration::from_nanos(wait_ns).min(Duration::from_millis(PLAY_STEP_MS)),
            );
            continue;
        }
        let from = summary
            .channels
            .get(channel)
            .map_or("", |c| c.topic.as_str());
        let log_ns = *log_ns;
        let shown = match sources.get(channel) {
            Some(FromFile::Verbatim(spec)) => served.log(spec, from, log_ns, data).and_then(|()| {
                if spec.topic == CLOUD_CHANNEL {
                    decor.cloud(log_ns, from, &mut served)
                } else {
                    Ok(())
                }
            }),
            Some(FromFile::Json(j)) => served.json(j, from, log_ns, data),
            Some(FromFile::Poses) => match message::<Pose>(data) {
                Some(p) => decor.pose(&p, (from, log_ns), &mut served),
                None => Err(anyhow!(
                    "a pose of {} bytes, larger than its type",
                    data.len()
                )),
            },
            Some(FromFile::Maps) => match decor.terrain_due(log_ns, &mut served) {
                Ok(true) => match message::<CostMap>(data) {
                    Some(m) => decor.terrain(&m, (from, log_ns), &mut served),
                    None => Err(anyhow!(
                        "a cost map of {} bytes, larger than its type",
                        data.len()
                    )),
                },
                other => other.map(drop),
            },
            None => Ok(()),
        };
        // A message that cannot be shown is left out, said (the first few).
        if let Err(e) = shown {
            skipped += 1;
            if skipped <= 5 {
                log::warn!(
                    "{}: a message on {from} at {log_ns} ns left out: {e:#}",
                    file.display()
                );
            }
        }
        next = None;
    }
    if skipped > 0 {
        log::warn!("{}: {skipped} messages left out in all", file.display());
    }
    Ok(server.summary(Some(file), &served))
}

/// Most bytes of chunks a playback may hold at once: the indexed reader
/// holds every chunk whose time range covers the time it reads.
const PLAYBACK_MAX_BYTES: u64 = 1 << 30;

/// The time range of a recording's messages, by its index (ns): refused
/// if the index holds no chunk, a chunk whose range ends before it starts
/// or that claims more than [`flight_log::MAX_CHUNK_BYTES`], or chunks
/// overlapping so much in time that playing them would hold more
/// than [`PLAYBACK_MAX_BYTES`] at once (the recorder's follow each other).
fn playable_range(summary: &mcap::Summary) -> Result<(u64, u64)> {
    let mut events = Vec::with_capacity(2 * summary.chunk_indexes.len());
    for c in &summary.chunk_indexes {
        let (a, b) = (c.message_start_time, c.message_end_time);
        if a > b {
            bail!("its index names a chunk that ends ({b} ns) before it starts ({a} ns)");
        }
        let size = c.uncompressed_size;
        if size > flight_log::MAX_CHUNK_BYTES {
            bail!(
                "its index names a chunk of {size} bytes, more than any the recorder writes ({} \
                 MiB)",
                flight_log::MAX_CHUNK_BYTES >> 20
            );
        }
        events.push((a, false, size));
        events.push((b, true, size));
    }
    // Starts before ends at one time: chunks that touch count as overlapping.
    events.sort_unstable();
    let mut held = 0u64;
    for &(_, end, size) in &events {
        if end {
            held = held.saturating_sub(size);
        } else {
            held = held.saturating_add(size);
            if held > PLAYBACK_MAX_BYTES {
                bail!(
                    "its chunks overlap in time so that playing them would hold more than \
                     {} MiB at once",
                    PLAYBACK_MAX_BYTES >> 20
                );
            }
        }
    }
    let start = events.iter().map(|e| e.0).min();
    let end = events.iter().map(|e| e.0).max();
    start
        .zip(end)
        .ok_or_else(|| anyhow!("it holds no messages"))
}

/// The next message of a recording's indexed reader, its chunks read from
/// the mapped `file`: (channel, log time, bytes), or None at the end.
fn read_next(
    reader: &mut mcap::sans_io::indexed_reader::IndexedReader,
    file: &[u8],
) -> Result<Option<(u16, u64, Vec<u8>)>> {
    use mcap::sans_io::indexed_reader::IndexedReadEvent;
    loop {
        let Some(event) = reader.next_event() else {
            return Ok(None);
        };
        match event.map_err(|e| anyhow!("a chunk cannot be read: {e}"))? {
            IndexedReadEvent::ReadChunkRequest { offset, length } => {
                let chunk = usize::try_from(offset)
                    .ok()
                    .and_then(|o| file.get(o..o.checked_add(length)?))
                    .ok_or_else(|| anyhow!("its index names a chunk at {offset} past its end"))?;
                reader
                    .insert_chunk_record_data(offset, chunk)
                    .map_err(|e| anyhow!("the chunk at {offset} cannot be read: {e}"))?;
            }
            IndexedReadEvent::Message { header, data } => {
                return Ok(Some((header.channel_id, header.log_time, data.to_vec())));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(start: u64, end: u64, mib: u64) -> mcap::records::ChunkIndex {
        mcap::records::ChunkIndex {
            message_start_time: start,
            message_end_time: end,
            chunk_start_offset: 0,
            chunk_length: 0,
            message_index_offsets: BTreeMap::new(),
            message_index_length: 0,
            compression: "zstd".into(),
            compressed_size: 0,
            uncompressed_size: mib << 20,
        }
    }

    fn summary(chunks: Vec<mcap::records::ChunkIndex>) -> mcap::Summary {
        mcap::Summary {
            chunk_indexes: chunks,
            ..Default::default()
        }
    }

    fn request(play: bool, speed: f32, seek: Option<u64>) -> PlaybackControlRequest {
        PlaybackControlRequest {
            playback_command: if play {
                PlaybackCommand::Play
            } else {
                PlaybackCommand::Pause
            },
            playback_speed: speed,
            seek_time: seek,
            request_id: "r".into(),
        }
    }

    #[test]
    fn a_recordings_range_is_its_chunks_and_a_hostile_index_is_refused() {
        // The recorder's: one after another, touching.
        let s = summary(vec![chunk(10, 20, 4), chunk(20, 35, 4), chunk(36, 50, 4)]);
        assert_eq!(playable_range(&s).unwrap(), (10, 50));
        let e = playable_range(&summary(vec![])).unwrap_err().to_string();
        assert!(e.contains("no messages"), "{e}");
        let e = playable_range(&summary(vec![chunk(9, 3, 1)]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("ends (3 ns) before it starts (9 ns)"), "{e}");
        // Five of 256 MiB over the same time: more than a GiB at once.
        let many = summary((0..5).map(|i| chunk(i, 100, 256)).collect());
        let e = playable_range(&many).unwrap_err().to_string();
        assert!(e.contains("overlap"), "{e}");
        // A chunk that claims more than any the recorder writes.
        let e = playable_range(&summary(vec![chunk(0, 1, 1 << 20)]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("more than any the recorder writes"), "{e}");
    }

    #[test]
    fn drawings_are_due_each_second_of_data_or_after_a_jump_back() {
        assert!(due(None, 5));
        assert!(!due(Some(1_000), 1_000 + DRAW_EVERY_NS - 1));
        assert!(due(Some(1_000), 1_000 + DRAW_EVERY_NS));
        assert!(due(Some(1_000), 999));
    }

    #[test]
    fn playback_requests_play_pause_seek_and_clamp() {
        let l = Listener::new(Some((100, 1_000)));
        let (_, playing) = l.playback.as_ref().unwrap();
        // Play at 2x: playing, no seek.
        let s = l
            .on_playback_control_request(request(true, 2.0, None))
            .unwrap();
        assert_eq!(
            (s.status, s.playback_speed, s.did_seek),
            (PlaybackStatus::Playing, 2.0, false)
        );
        // A seek past the end is clamped to it; a NaN speed keeps the last.
        let s = l
            .on_playback_control_request(request(false, f32::NAN, Some(5_000)))
            .unwrap();
        assert_eq!(
            (s.status, s.current_time, s.did_seek),
            (PlaybackStatus::Paused, 1_000, true)
        );
        assert_eq!(s.playback_speed, 2.0);
        assert_eq!(lock(playing).seek, Some(1_000));
        // A huge speed is clamped.
        let s = l
            .on_playback_control_request(request(true, 1e9, None))
            .unwrap();
        assert_eq!(s.playback_speed, *SPEEDS.end());
        // Play at the end starts again from the start: a seek, said so.
        lock(playing).ended = true;
        let s = l
            .on_playback_control_request(request(true, 1.0, None))
            .unwrap();
        assert_eq!(
            (s.status, s.current_time, s.did_seek),
            (PlaybackStatus::Playing, 100, true)
        );
        assert!(lock(playing).changed);
        // Live, there is no playback to control.
        assert!(
            Listener::new(None)
                .on_playback_control_request(request(true, 1.0, None))
                .is_none()
        );
    }
}
