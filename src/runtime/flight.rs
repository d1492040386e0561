//! The flight recorder (docs/runtime.md): every message on the firmware's
//! bus, with its receive time, into an MCAP file ([`flight_log`]) — each
//! bus message as its bytes for replay, and what Foxglove draws in
//! Foxglove's schemas (the cost map as a `foxglove.Grid`, the pose as
//! `foxglove.PoseInFrame` and a `world` → `base` `FrameTransform`, the plan
//! as `foxglove.PosesInFrame`, a decimated LiDAR cloud as
//! `foxglove.PointCloud`).
//!
//! Never in the firmware's way: it is one more subscriber on the bus (a
//! publisher never waits for a subscriber); its taking thread copies what
//! came into a queue bounded in bytes, and what does not fit is dropped and
//! counted; a second thread encodes, compresses and writes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use bytemuck::Pod;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

use crate::config::{Config, RecorderConfig};
use crate::files::flight_log::{self, ChannelSpec, FlightLogWriter, POD_ENCODING, RecorderStats};
use crate::runtime::bus::{self, Domain, publish_in_place, topic};
use crate::runtime::clock::monotonic_ns;
use crate::runtime::messages::{
    self, ControlTick, CostMap, Goal, LidarFrame, Path as PathMessage, Pose, RecordRequest,
    RecorderStatus, Request, SimBase, Status, Teleop, WheelCommand,
};
use crate::runtime::pipeline::Ipc;
use ridgeline_hal::clock::{Now, SimClock};
use ridgeline_hal::tap::{Tap, TapKind, TapReader, tap};

/// Where the recorder writes.
#[derive(Debug, Clone)]
pub enum Target {
    /// One file (`run --record FILE`): it must not exist, unless
    /// `replace` (`--force`).
    File { path: PathBuf, replace: bool },
    /// The service's folder: rotated and capped per the [recorder] section.
    Folder,
}

/// What the firmware was given besides its configuration, which a replay
/// of its drivers and cost-map updater needs: recorded as the metadata
/// record [`RUN_METADATA`], so a recording is whole without the files the
/// run read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunInputs {
    /// The learned reward's θ (None: the geometric cost).
    pub theta: Option<Vec<f64>>,
    /// The INS's ENU datum (lat°, lon°, h m); None: its first valid fix.
    pub ins_datum: Option<[f64; 3]>,
    /// The LiDAR's metadata, its JSON as the sensor gives it (empty: not
    /// recorded).
    pub lidar_metadata: String,
}

/// The metadata record of [`RunInputs`]: `theta` and `ins_datum` as JSON
/// (`null` for none), `lidar_metadata` as the sensor's JSON.
pub const RUN_METADATA: &str = "ridgeline.run";

impl RunInputs {
    fn entries(&self) -> Result<BTreeMap<String, String>> {
        Ok(BTreeMap::from([
            ("theta".into(), serde_json::to_string(&self.theta)?),
            ("ins_datum".into(), serde_json::to_string(&self.ins_datum)?),
            ("lidar_metadata".into(), self.lidar_metadata.clone()),
        ]))
    }

    /// The inputs a mapped recording holds (None: recorded before this
    /// version, or not by ridgeline).
    pub fn read(file: &[u8]) -> Result<Option<Self>> {
        let Some(m) = flight_log::read_metadata(file, RUN_METADATA)? else {
            return Ok(None);
        };
        let get = |key: &str| {
            m.get(key)
                .with_context(|| format!("its {RUN_METADATA} record has no `{key}` entry"))
        };
        let json = |key: &str| -> Result<serde_json::Value> {
            serde_json::from_str(get(key)?)
                .with_context(|| format!("its {RUN_METADATA} record's `{key}` is not JSON"))
        };
        let theta: Option<Vec<f64>> =
            serde_json::from_value(json("theta")?).with_context(|| {
                format!("its {RUN_METADATA} record's `theta` is not a list of numbers")
            })?;
        let ins_datum: Option<[f64; 3]> = serde_json::from_value(json("ins_datum")?)
            .with_context(|| format!("its {RUN_METADATA} record's `ins_datum` is not 3 numbers"))?;
        Ok(Some(Self {
            theta,
            ins_datum,
            lidar_metadata: get("lidar_metadata")?.clone(),
        }))
    }
}

/// The records a replay starts from: the configuration a run used
/// ([`flight_log::CONFIG_METADATA`]) and what it was given besides
/// ([`RUN_METADATA`]).
pub(crate) fn write_run_records(
    log: &mut FlightLogWriter,
    config: &Config,
    inputs: Option<&RunInputs>,
) -> Result<()> {
    let toml = toml::to_string(config).context("the configuration as TOML")?;
    log.metadata(
        flight_log::CONFIG_METADATA,
        BTreeMap::from([("toml".to_string(), toml)]),
    )?;
    if let Some(inputs) = inputs {
        log.metadata(RUN_METADATA, inputs.entries()?)?;
    }
    Ok(())
}

/// How often the chunk under way is closed (what a killed firmware loses
/// at most) and the counters written.
const FLUSH_EVERY_NS: u64 = 1_000_000_000;

/// How often the recorder publishes its state (`ridgeline status` listens
/// for a second).
const STATUS_EVERY_NS: u64 = 250_000_000;

/// The drop counters of the taps, in [`FlightRecorder::start`]'s order.
const TAP_TOPICS: [&str; 4] = [
    "/device/ouster/udp",
    "/device/sbg/serial",
    "/device/can",
    CONTROL_TICK_CHANNEL,
];

/// How often the taking thread looks at the bus: every subscriber keeps
/// two samples or more, and nothing but poses (64 kept) comes faster than
/// 50 Hz.
const TAKE_EVERY: Duration = Duration::from_millis(5);

/// The device taps the recorder drains: what the firmware's drivers wrap
/// their devices in ([`Tapped`](ridgeline_hal::tap::Tapped)); all None
/// when nothing records.
#[derive(Debug, Default)]
pub struct DeviceTaps {
    /// Every Ouster UDP datagram.
    pub lidar: Option<Tap>,
    /// Every read of the INS's serial port.
    pub ins: Option<Tap>,
    /// Every chassis CAN frame received and sent.
    pub can: Option<Tap>,
    /// The control loop's record of every tick ([`ControlTick`]).
    pub control: Option<Tap>,
    /// A lock-step run's simulated clock, which the recorder logs by
    /// (None: the monotonic clock): what the run must tick.
    pub clock: Option<SimClock>,
}

/// The taps' rings (allocated once at start): two seconds of an OS0-128's
/// datagrams (16 MB/s), and far more than the INS (11 kB/s), the
/// chassis's frames (9 kB/s) and the control loop's tick records (6 kB/s)
/// send in that time.
const LIDAR_TAP_BYTES: usize = 32 << 20;
const SMALL_TAP_BYTES: usize = 1 << 20;

/// A raw device channel: the bytes as the device gave them.
fn device_spec(topic: &str, what: &str) -> ChannelSpec {
    ChannelSpec {
        topic: topic.into(),
        schema_name: format!("ridgeline.raw.{what}"),
        schema_encoding: POD_ENCODING.into(),
        schema_data: Vec::new(),
        message_encoding: POD_ENCODING.into(),
    }
}

/// The recording's channel of a device's records.
pub(crate) fn device_topic(kind: TapKind) -> &'static str {
    device_channel(kind).0
}

/// The channel of a device record.
pub(crate) fn device_channel(kind: TapKind) -> (&'static str, fn() -> ChannelSpec) {
    match kind {
        TapKind::Datagram => ("/device/ouster/udp", || {
            device_spec("/device/ouster/udp", "OusterDatagram")
        }),
        TapKind::Bytes => ("/device/sbg/serial", || {
            device_spec("/device/sbg/serial", "SerialBytes")
        }),
        TapKind::CanRx => ("/device/can/rx", || {
            device_spec("/device/can/rx", "CanFrame")
        }),
        TapKind::CanTx => ("/device/can/tx", || {
            device_spec("/device/can/tx", "CanFrame")
        }),
        TapKind::Step => (CONTROL_TICK_CHANNEL, || {
            ChannelSpec::pod(
                CONTROL_TICK_CHANNEL,
                messages::type_name::<ControlTick>(),
                std::mem::size_of::<ControlTick>(),
            )
        }),
    }
}

/// The recording's channel of the control loop's tick records.
pub(crate) const CONTROL_TICK_CHANNEL: &str = "/stage/control/tick";

/// What a recording held when it ended.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderSummary {
    pub files: Vec<PathBuf>,
    pub stats: RecorderStats,
}

impl std::fmt::Display for RecorderSummary {
    /// `recorded 6191 messages (0 dropped) into FILE`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let files: Vec<String> = self.files.iter().map(|p| p.display().to_string()).collect();
        write!(
            f,
            "recorded {} messages ({} dropped) into {}",
            self.stats.received - self.stats.dropped,
            self.stats.dropped,
            files.join(", ")
        )
    }
}

/// What the writer tells the taking thread, which publishes it.
#[derive(Debug, Default)]
struct WriterState {
    file: PathBuf,
    bytes: u64,
    error: Option<String>,
}

/// The running recorder: [`stop`](Self::stop) it to finish its file.
pub struct FlightRecorder {
    taps: Option<DeviceTaps>,
    stop: Arc<AtomicBool>,
    taker: Option<JoinHandle<Result<()>>>,
    writer: Option<JoinHandle<Result<Vec<PathBuf>>>>,
    stats: Arc<Mutex<RecorderStats>>,
}

/// A view the writer draws from a bus message, for Foxglove.
#[derive(Debug, Clone, Copy)]
enum View {
    None,
    Pose,
    Grid,
    Plan,
    /// Where a plan goes: the goal or an intermediate goal.
    Target,
    Cloud,
}

/// Foxglove's channels of the views.
const POSE_VIEW: &str = "/pose";
const TF_VIEW: &str = "/tf";
const GRID_VIEW: &str = "/costmap";
const PLAN_VIEW: &str = "/plan";
const TARGET_VIEW: &str = "/target";

/// The view drawn of a bus topic's messages.
fn view_of(topic: &str) -> View {
    match topic {
        topic::POSE => View::Pose,
        topic::COSTMAP => View::Grid,
        topic::PATH => View::Plan,
        topic::PLAN_EVENT => View::Target,
        _ => View::None,
    }
}

/// The recording's channels a bus topic's messages are written on: their
/// bytes, and their views.
pub(crate) fn channels_of(topic: &str) -> Vec<String> {
    let views: &[&str] = match view_of(topic) {
        View::None => &[],
        View::Pose => &[POSE_VIEW, TF_VIEW],
        View::Grid => &[GRID_VIEW],
        View::Plan => &[PLAN_VIEW],
        View::Target => &[TARGET_VIEW],
        View::Cloud => &[CLOUD_CHANNEL],
    };
    std::iter::once(bus_channel(topic))
        .chain(views.iter().map(|v| v.to_string()))
        .collect()
}

/// What the recorder writes of a message `m` published on `topic` (its
/// bytes, then its views), each with its channel: what a replay's new
/// recording holds of the replayed stage's outputs.
pub(crate) fn bus_records<T: Recorded>(
    topic: &'static str,
    m: &T,
) -> Result<Vec<(ChannelSpec, Vec<u8>)>> {
    let item = Item {
        topic,
        spec: ChannelSpec::stats,
        view: view_of(topic),
        log_ns: m.stamp_ns(),
        publish_ns: m.stamp_ns(),
        bytes: m.used().to_vec(),
    };
    let mut out = vec![(pod_spec::<T>(topic)(), item.bytes.clone())];
    for (_, spec, data) in views(&item)? {
        out.push((spec(), data));
    }
    Ok(out)
}

/// One message on its way to the writer.
struct Item {
    /// The bus topic (or `lidar/cloud`).
    topic: &'static str,
    spec: fn() -> ChannelSpec,
    view: View,
    log_ns: u64,
    publish_ns: u64,
    bytes: Vec<u8>,
}

/// The taking side of the queue.
struct Queue {
    tx: SyncSender<Item>,
    queued_bytes: Arc<AtomicUsize>,
    max_bytes: usize,
    stats: Arc<Mutex<RecorderStats>>,
}

impl Queue {
    /// `n` records lost before they reached the queue (a device's tap).
    fn dropped(&self, topic: &str, n: u64) {
        let mut s = self.stats.lock().unwrap_or_else(|p| p.into_inner());
        s.received += n;
        s.dropped += n;
        *s.dropped_by_topic.entry(topic.to_string()).or_default() += n;
    }

    fn put(&self, item: Item) {
        let len = item.bytes.len();
        let topic = item.topic;
        let fits = self.queued_bytes.load(Ordering::Relaxed) + len <= self.max_bytes;
        let sent = fits
            && match self.tx.try_send(item) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            };
        let mut s = self.stats.lock().unwrap_or_else(|p| p.into_inner());
        s.received += 1;
        if sent {
            self.queued_bytes.fetch_add(len, Ordering::Relaxed);
        } else {
            s.dropped += 1;
            *s.dropped_by_topic.entry(topic.to_string()).or_default() += 1;
        }
    }
}

/// A bus message the recorder takes: its stamp and the bytes it records
/// (a fixed-size array's unused tail left out).
pub(crate) trait Recorded: Pod + ZeroCopySend + std::fmt::Debug {
    fn stamp_ns(&self) -> u64;
    fn used(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }
}

/// The bytes of `m` up to `field` and then `n` elements of `T` from it.
fn prefix_of<M: Pod>(m: &M, field: usize, n: usize, size: usize) -> &[u8] {
    let all = bytemuck::bytes_of(m);
    &all[..(field + n * size).min(all.len())]
}

impl Recorded for Pose {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for CostMap {
    fn stamp_ns(&self) -> u64 {
        self.published_ns
    }
    fn used(&self) -> &[u8] {
        let n = self.used_cells().len();
        let size = std::mem::size_of::<messages::MapCell>();
        prefix_of(self, std::mem::offset_of!(CostMap, cells), n, size)
    }
}
impl Recorded for PathMessage {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    fn used(&self) -> &[u8] {
        let n = self.poses().len();
        let size = std::mem::size_of::<messages::PathPose>();
        prefix_of(self, std::mem::offset_of!(PathMessage, poses), n, size)
    }
}
impl Recorded for messages::PlanEvent {
    fn stamp_ns(&self) -> u64 {
        self.at_ns
    }
}
impl Recorded for WheelCommand {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for Status {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for SimBase {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for Teleop {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for messages::RecorderStatus {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl Recorded for messages::Heartbeat {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
/// Operator requests carry no stamp (0): their receive time stands.
macro_rules! unstamped {
    ($($t:ty),*) => {$(
        impl Recorded for $t {
            fn stamp_ns(&self) -> u64 {
                0
            }
        }
    )*};
}
unstamped!(Goal, Request, RecordRequest, messages::DemoStatus);

/// One subscriber of the taking thread.
type BusTap = Box<dyn FnMut(&Queue) -> Result<()>>;

/// The recording's channel of a bus topic's messages, as their bytes.
pub fn bus_channel(topic: &str) -> String {
    format!("/bus/{topic}")
}

/// The channel of topic `T` on `topic` as its bytes.
fn pod_spec<T: ZeroCopySend>(topic: &'static str) -> impl Fn() -> ChannelSpec {
    move || {
        ChannelSpec::pod(
            &bus_channel(topic),
            messages::type_name::<T>(),
            std::mem::size_of::<T>(),
        )
    }
}

macro_rules! tap {
    ($node:expr, $now:expr, $t:ty, $topic:expr) => {{
        let subscriber: Subscriber<Ipc, $t, ()> = bus::subscriber($node, $topic)?;
        let now = $now.clone();
        let tap: BusTap = Box::new(move |q: &Queue| {
            while let Some(s) = subscriber
                .receive()
                .map_err(|e| anyhow!("the flight recorder cannot receive {}: {e:?}", $topic))?
            {
                let m: &$t = s.payload();
                let log_ns = now();
                q.put(Item {
                    topic: $topic,
                    spec: || pod_spec::<$t>($topic)(),
                    view: view_of($topic),
                    log_ns,
                    // Unstamped (operator requests): when it was taken.
                    publish_ns: Some(m.stamp_ns()).filter(|&t| t > 0).unwrap_or(log_ns),
                    bytes: m.used().to_vec(),
                });
            }
            Ok(())
        });
        tap
    }};
}

/// The decimated cloud of a LiDAR frame: x, y, z (f32, the sensor's frame)
/// of every `stride`-th point with a return.
pub(crate) fn cloud(frame: &LidarFrame, stride: usize) -> Vec<u8> {
    let n = (frame.rows as usize * frame.cols as usize).min(frame.xyz.len());
    let mut out = Vec::with_capacity(n / stride.max(1) * 12);
    for p in frame.xyz[..n].iter().step_by(stride.max(1)) {
        if p.iter().all(|v| v.is_finite()) {
            out.extend_from_slice(bytemuck::bytes_of(p));
        }
    }
    out
}

/// A LiDAR cloud (points of [`cloud`]) of a frame received at
/// `received_ns`, as the recording's `/lidar` channel holds it.
pub(crate) fn cloud_message(received_ns: u64, points: &[u8]) -> Result<Vec<u8>> {
    use foxglove::Encode;
    let cloud = foxglove::messages::PointCloud {
        timestamp: Some(timestamp(received_ns)),
        frame_id: "lidar".into(),
        pose: Some(fox_pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
        point_stride: 12,
        fields: ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(i, n)| foxglove::messages::PackedElementField {
                name: (*n).into(),
                offset: 4 * i as u32,
                r#type: foxglove::messages::packed_element_field::NumericType::Float32 as i32,
            })
            .collect(),
        data: points.to_vec().into(),
    };
    let mut out = Vec::new();
    cloud
        .encode(&mut out)
        .map_err(|e| anyhow!("cannot encode a LiDAR cloud: {e}"))?;
    Ok(out)
}

/// The LiDAR's mounting on the base (`[mapping] sensor_position_m`,
/// `sensor_rpy_rad`) at `stamp_ns`, as a `/tf` message: the frame tree's
/// base → lidar, which the clouds' frame needs.
pub(crate) fn lidar_mount_tf(m: &crate::config::MappingConfig, stamp_ns: u64) -> Result<Vec<u8>> {
    use foxglove::Encode;
    let [x, y, z] = m.sensor_position_m;
    let [r, p, yaw] = m.sensor_rpy_rad;
    let pose = fox_pose(x, y, z, r, p, yaw);
    let tf = foxglove::messages::FrameTransform {
        timestamp: Some(timestamp(stamp_ns)),
        parent_frame_id: "base".into(),
        child_frame_id: "lidar".into(),
        translation: pose.position,
        rotation: pose.orientation,
    };
    let mut out = Vec::new();
    tf.encode(&mut out)
        .map_err(|e| anyhow!("cannot encode the LiDAR's mounting: {e}"))?;
    Ok(out)
}

/// The LiDAR's mounting's channel (`/tf_static`, as in ROS: a transform
/// that does not move; sent again with each cloud, for a client that came
/// late).
pub(crate) const MOUNT_CHANNEL: &str = "/tf_static";

/// The robot's outline's channel: a scene in the frame `base`.
pub(crate) const FOOTPRINT_CHANNEL: &str = "/footprint";

/// The driven track's channel: the poses it went through, in `world`.
pub(crate) const TRACK_CHANNEL: &str = "/track";

/// The robot's footprint (`[robot] length_m` × `width_m`, a flat box
/// 5 cm high on the ground) in the frame `base`, at `stamp_ns`, as a
/// Foxglove scene.
pub(crate) fn footprint_message(r: &crate::config::RobotConfig, stamp_ns: u64) -> Result<Vec<u8>> {
    use foxglove::Encode;
    use foxglove::messages as fx;
    let scene = fx::SceneUpdate {
        deletions: Vec::new(),
        entities: vec![fx::SceneEntity {
            timestamp: Some(timestamp(stamp_ns)),
            frame_id: "base".into(),
            id: "footprint".into(),
            frame_locked: true,
            cubes: vec![fx::CubePrimitive {
                pose: Some(fox_pose(0.0, 0.0, 0.025, 0.0, 0.0, 0.0)),
                size: Some(fx::Vector3 {
                    x: r.length_m,
                    y: r.width_m,
                    z: 0.05,
                }),
                color: Some(fx::Color {
                    r: 0.1,
                    g: 0.6,
                    b: 1.0,
                    a: 0.5,
                }),
            }],
            ..Default::default()
        }],
    };
    let mut out = Vec::new();
    scene
        .encode(&mut out)
        .map_err(|e| anyhow!("cannot encode the footprint: {e}"))?;
    Ok(out)
}

/// The terrain's channel: the features of the rolling map's elevation.
pub(crate) const TERRAIN_CHANNEL: &str = "/terrain";

/// The features of the rolling map (slope γ in rad, roughness ω, the
/// largest step to a neighbour in m; NaN unknown) at `stamp_ns`, as a
/// Foxglove grid in `world`.
pub(crate) fn terrain_message(
    f: &crate::terrain::features::FeatureMaps,
    stamp_ns: u64,
) -> Result<Vec<u8>> {
    use foxglove::Encode;
    use foxglove::messages as fx;
    let g = f.slope_rad.geometry();
    let layers = [
        ("slope_rad", &f.slope_rad),
        ("roughness", &f.roughness),
        ("step_m", &f.step_m),
    ];
    let cell = 4 * layers.len();
    let mut data = Vec::with_capacity(g.len() * cell);
    for i in 0..g.len() {
        for (_, layer) in &layers {
            data.extend_from_slice(&(layer.data()[i] as f32).to_le_bytes());
        }
    }
    let [ox, oy] = g.origin_m();
    let res = g.resolution_m();
    let grid = fx::Grid {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: "world".into(),
        pose: Some(fox_pose(ox, oy, 0.0, 0.0, 0.0, 0.0)),
        column_count: g.cols() as u32,
        cell_size: Some(fx::Vector2 { x: res, y: res }),
        row_stride: (g.cols() * cell) as u32,
        cell_stride: cell as u32,
        fields: layers
            .iter()
            .enumerate()
            .map(|(i, (name, _))| fx::PackedElementField {
                name: (*name).into(),
                offset: 4 * i as u32,
                r#type: fx::packed_element_field::NumericType::Float32 as i32,
            })
            .collect(),
        data: data.into(),
    };
    let mut out = Vec::new();
    grid.encode(&mut out)
        .map_err(|e| anyhow!("cannot encode the terrain's features: {e}"))?;
    Ok(out)
}

/// The driven track (x, y, yaw of the poses it went through) at
/// `stamp_ns`, as Foxglove poses in `world`.
pub(crate) fn track_message(track: &[[f64; 3]], stamp_ns: u64) -> Result<Vec<u8>> {
    use foxglove::Encode;
    let poses = fox_poses(track.iter().map(|&[x, y, yaw]| (x, y, yaw)), stamp_ns);
    let mut out = Vec::new();
    poses
        .encode(&mut out)
        .map_err(|e| anyhow!("cannot encode the track: {e}"))?;
    Ok(out)
}

/// Planar poses (x, y, yaw) as Foxglove's poses in `world`.
fn fox_poses(
    poses: impl Iterator<Item = (f64, f64, f64)>,
    stamp_ns: u64,
) -> foxglove::messages::PosesInFrame {
    foxglove::messages::PosesInFrame {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: "world".into(),
        poses: poses
            .map(|(x, y, yaw)| fox_pose(x, y, 0.0, 0.0, 0.0, yaw))
            .collect(),
    }
}

/// The recording's channel of a LiDAR cloud.
pub(crate) const CLOUD_CHANNEL: &str = "/lidar";

impl FlightRecorder {
    /// Start recording the bus of `domain` into `target`.
    /// `inputs`: what the firmware is given besides `config`, recorded for
    /// its replay.
    /// `simulated`: a lock-step run, whose messages and device records are
    /// logged on its simulated clock ([`DeviceTaps::clock`]), so that the
    /// file has one timeline.
    pub fn start(
        domain: &Domain,
        config: &Config,
        inputs: &RunInputs,
        target: Target,
        simulated: bool,
    ) -> Result<Self> {
        let log_clock = simulated.then(SimClock::default);
        let rc = config.recorder.clone();
        let first = match &target {
            Target::File { path, replace } => {
                if *replace && path.exists() {
                    std::fs::remove_file(path).with_context(|| {
                        format!("--force: cannot replace the recording {}", path.display())
                    })?;
                }
                path.clone()
            }
            Target::Folder => {
                let folder = Path::new(&rc.folder);
                std::fs::create_dir_all(folder).with_context(|| {
                    format!(
                        "cannot make the recorder's folder {} ([recorder] folder)",
                        rc.folder
                    )
                })?;
                // What an earlier run that never finished (killed) left.
                prune(folder, rc.max_total_mb, Path::new(""));
                next_file(folder)
            }
        };
        // The file is made here, so a name that exists is said at once.
        let mut log = FlightLogWriter::create(&first)?;
        write_run_records(&mut log, config, Some(inputs))?;
        let stats = Arc::new(Mutex::new(RecorderStats::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let queued_bytes = Arc::new(AtomicUsize::new(0));
        let (tx, rx) = std::sync::mpsc::sync_channel::<Item>(16_384);
        let queue = Queue {
            tx,
            queued_bytes: queued_bytes.clone(),
            max_bytes: rc.queue_mb << 20,
            stats: stats.clone(),
        };
        // A writer that fails (a full disk) ends, says so, and the taking
        // thread stops taking: nothing lost that way is counted as dropped.
        let failed = Arc::new(AtomicBool::new(false));
        let state = Arc::new(Mutex::new(WriterState {
            file: first.clone(),
            ..WriterState::default()
        }));
        // The writer first: a taking thread that cannot start drops the
        // queue, and the writer finishes the file.
        let writer = {
            let (stats, failed, rc, state, clock) = (
                stats.clone(),
                failed.clone(),
                rc.clone(),
                state.clone(),
                log_clock.clone(),
            );
            std::thread::Builder::new()
                .name("flight-write".into())
                .spawn(move || {
                    let written =
                        write(log, rx, &queued_bytes, &stats, &state, &rc, (target, clock));
                    if let Err(e) = &written {
                        log::error!("flight recorder: {e:#}; recording stopped");
                        lock(&state).error = Some(format!("{e:#}"));
                        failed.store(true, Ordering::Relaxed);
                    }
                    written
                })
                .context("cannot start the flight recorder's writer")?
        };
        let (lidar, lidar_reader) = tap(LIDAR_TAP_BYTES);
        let (ins, ins_reader) = tap(SMALL_TAP_BYTES);
        let (can, can_reader) = tap(SMALL_TAP_BYTES);
        let (control, control_reader) = tap(SMALL_TAP_BYTES);
        let readers = vec![lidar_reader, ins_reader, can_reader, control_reader];
        // The subscribers are made before the firmware publishes: its first
        // messages are in the recording.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<()>>();
        let taker = {
            let (domain, stop, clock) = (domain.clone(), stop.clone(), log_clock.clone());
            std::thread::Builder::new()
                .name("flight-take".into())
                .spawn(move || {
                    let ends = Ends {
                        stop: &stop,
                        failed: &failed,
                        state: &state,
                    };
                    take(&domain, &rc, &queue, readers, ends, ready_tx, clock)
                })
                .context("cannot start the flight recorder's thread")?
        };
        let mut recorder = Self {
            taps: Some(DeviceTaps {
                lidar: Some(lidar),
                ins: Some(ins),
                can: Some(can),
                control: Some(control),
                clock: log_clock,
            }),
            stop,
            taker: Some(taker),
            writer: Some(writer),
            stats,
        };
        let not_started = match ready_rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(e),
            Err(_) => {
                // A thread stuck on the bus is left to end on its own, and
                // the writer, which waits for it, with it: neither is
                // joined (the file may stay, empty).
                recorder.stop.store(true, Ordering::Relaxed);
                recorder.taker = None;
                recorder.writer = None;
                return Err(anyhow!(
                    "the flight recorder did not subscribe to the bus within 10 s"
                ));
            }
        };
        if let Some(e) = not_started {
            // The file this made holds nothing: it goes.
            let _ = recorder.stop();
            let _ = std::fs::remove_file(&first);
            return Err(e);
        }
        log::info!("flight recorder: recording into {}", first.display());
        Ok(recorder)
    }

    /// The taps for the firmware's devices (once: later calls give none).
    pub fn device_taps(&mut self) -> DeviceTaps {
        self.taps.take().unwrap_or_default()
    }

    /// The counters so far.
    pub fn stats(&self) -> RecorderStats {
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Stop taking, write what is queued, finish the file.
    pub fn stop(mut self) -> Result<RecorderSummary> {
        self.stop.store(true, Ordering::Relaxed);
        let taken = self.taker.take().map(|t| t.join());
        let written = self.writer.take().map(|w| w.join());
        let files = match written {
            Some(Ok(r)) => r?,
            Some(Err(_)) => anyhow::bail!("the flight recorder's writer panicked"),
            None => Vec::new(),
        };
        match taken {
            Some(Ok(r)) => r?,
            Some(Err(_)) => anyhow::bail!("the flight recorder's thread panicked"),
            None => {}
        }
        let stats = self.stats();
        if stats.dropped > 0 {
            log::warn!(
                "flight recorder: {} of {} messages dropped (the writer fell behind): {:?}",
                stats.dropped,
                stats.received,
                stats.dropped_by_topic
            );
        }
        Ok(RecorderSummary { files, stats })
    }
}

impl Drop for FlightRecorder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.taker.take() {
            let _ = t.join();
        }
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// What ends the taking thread, and what it says on the bus meanwhile.
struct Ends<'a> {
    stop: &'a AtomicBool,
    failed: &'a AtomicBool,
    state: &'a Mutex<WriterState>,
}

/// Publish the recorder's state (`ridgeline status`).
fn say(
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, RecorderStatus, ()>,
    queue: &Queue,
    state: &Mutex<WriterState>,
    recording: bool,
) -> Result<()> {
    let s = lock(&queue.stats).clone();
    let w = lock(state);
    publish_in_place(publisher, |m: &mut RecorderStatus| {
        m.stamp_ns = monotonic_ns();
        m.received = s.received;
        m.dropped = s.dropped;
        m.bytes = w.bytes;
        m.recording = u8::from(recording && w.error.is_none());
        messages::put_text(&mut m.file, &w.file.display().to_string());
        messages::put_text(&mut m.error, w.error.as_deref().unwrap_or(""));
        Ok::<_, std::convert::Infallible>(())
    })?;
    Ok(())
}

/// The taking thread: every topic's new messages into the queue.
fn take(
    domain: &Domain,
    rc: &RecorderConfig,
    queue: &Queue,
    mut readers: Vec<TapReader>,
    ends: Ends<'_>,
    ready: std::sync::mpsc::Sender<Result<()>>,
    clock: Option<SimClock>,
) -> Result<()> {
    let log_now = move || clock.as_ref().map_or_else(monotonic_ns, |c| c.now_ns());
    let Ends {
        stop,
        failed,
        state,
    } = ends;
    let made = (|| -> Result<_> {
        let (node, _) = bus::node::<Ipc>("flight-recorder", domain)?;
        let taps: Vec<BusTap> = vec![
            tap!(&node, log_now, Pose, topic::POSE),
            tap!(&node, log_now, CostMap, topic::COSTMAP),
            tap!(&node, log_now, PathMessage, topic::PATH),
            tap!(&node, log_now, messages::PlanEvent, topic::PLAN_EVENT),
            tap!(&node, log_now, Goal, topic::GOAL),
            tap!(&node, log_now, WheelCommand, topic::COMMAND),
            tap!(&node, log_now, Status, topic::STATUS),
            tap!(&node, log_now, Request, topic::REQUEST),
            tap!(&node, log_now, Teleop, topic::TELEOP),
            tap!(&node, log_now, RecordRequest, topic::RECORD),
            tap!(&node, log_now, SimBase, topic::SIM_BASE),
            tap!(&node, log_now, messages::Heartbeat, topic::LIDAR_HEARTBEAT),
            tap!(&node, log_now, messages::DemoStatus, topic::DEMOS),
        ];
        let frames: Option<Subscriber<Ipc, LidarFrame, ()>> = if rc.lidar_cloud_hz > 0.0 {
            Some(bus::subscriber(&node, topic::LIDAR)?)
        } else {
            None
        };
        let status = bus::publisher::<Ipc, RecorderStatus>(&node, topic::RECORDER)?;
        Ok((node, taps, frames, status))
    })();
    let (_node, mut taps, frames, status) = match made {
        Ok(m) => {
            let _ = ready.send(Ok(()));
            m
        }
        Err(e) => {
            let _ = ready.send(Err(anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let cloud_every_ns = if rc.lidar_cloud_hz > 0.0 {
        (1e9 / rc.lidar_cloud_hz) as u64
    } else {
        u64::MAX
    };
    let mut last_cloud_ns: Option<u64> = None;
    let mut tap_drops = vec![0u64; readers.len()];
    let mut record = Vec::new();
    // One look at everything: every whole record of every device's ring,
    // every topic's new messages, a LiDAR cloud when one is due.
    let mut round = |readers: &mut Vec<TapReader>| -> Result<()> {
        for ((reader, seen), device) in readers.iter_mut().zip(&mut tap_drops).zip(TAP_TOPICS) {
            while let Some((kind, t_ns)) = reader.next(&mut record) {
                let (topic, spec) = device_channel(kind);
                queue.put(Item {
                    topic,
                    spec,
                    view: View::None,
                    log_ns: t_ns,
                    publish_ns: t_ns,
                    bytes: record.clone(),
                });
            }
            let dropped = reader.dropped();
            if dropped > *seen {
                queue.dropped(device, dropped - *seen);
                *seen = dropped;
            }
        }
        for tap in &mut taps {
            tap(queue)?;
        }
        if let Some(frames) = &frames {
            while let Some(s) = frames
                .receive()
                .map_err(|e| anyhow!("the flight recorder cannot receive LiDAR frames: {e:?}"))?
            {
                let now = log_now();
                if last_cloud_ns.is_some_and(|t| now.saturating_sub(t) < cloud_every_ns) {
                    continue;
                }
                last_cloud_ns = Some(now);
                let f: &LidarFrame = s.payload();
                queue.put(Item {
                    topic: "lidar/cloud",
                    spec: || {
                        ChannelSpec::foxglove::<foxglove::messages::PointCloud>(CLOUD_CHANNEL)
                            .expect("Foxglove's schema")
                    },
                    view: View::Cloud,
                    log_ns: now,
                    publish_ns: f.received_ns,
                    bytes: cloud(f, rc.lidar_cloud_stride),
                });
            }
        }
        Ok(())
    };
    // A failure (the bus, or the writer) ends the recording, said in the
    // log and in the status, which goes on being published until the
    // firmware stops: the firmware runs on unrecorded.
    let fail = |e: anyhow::Error| {
        log::error!("flight recorder: {e:#}; recording stopped");
        lock(state).error.get_or_insert_with(|| format!("{e:#}"));
        failed.store(true, Ordering::Relaxed);
    };
    let mut said_ns = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        if now.saturating_sub(said_ns) >= STATUS_EVERY_NS {
            let recording = !failed.load(Ordering::Relaxed);
            if let Err(e) = say(&status, queue, state, recording) {
                log::warn!("flight recorder: cannot publish its status: {e:#}");
            }
            said_ns = now;
        }
        if !failed.load(Ordering::Relaxed)
            && let Err(e) = round(&mut readers)
        {
            fail(e);
        }
        std::thread::sleep(TAKE_EVERY);
    }
    // What came since the last look (nothing to take once failed: the
    // writer is gone, and what is left is not the recorder's to count).
    if !failed.load(Ordering::Relaxed)
        && let Err(e) = round(&mut readers)
    {
        fail(e);
    }
    let _ = say(&status, queue, state, false);
    Ok(())
}

/// A file name for the next recording in `folder`: `flight-<UTC>.mcap`
/// (a suffix if that exists already).
fn next_file(folder: &Path) -> PathBuf {
    let stamp = utc_stamp(std::time::SystemTime::now());
    let mut path = folder.join(format!("flight-{stamp}.mcap"));
    let mut n = 1;
    while path.exists() {
        path = folder.join(format!("flight-{stamp}-{n}.mcap"));
        n += 1;
    }
    path
}

/// `YYYYMMDDTHHMMSSZ` of a time (UTC; the proleptic Gregorian calendar).
fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    // Days to a civil date (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

/// The recorder's own files in `folder`, oldest first (by when they were
/// last written, then by name: a robot whose clock booted wrong names
/// files out of order), with their sizes.
fn own_files(folder: &Path) -> Vec<(PathBuf, u64)> {
    let mut files: Vec<(std::time::SystemTime, PathBuf, u64)> = std::fs::read_dir(folder)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with("flight-") && name.ends_with(".mcap")
        })
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            Some((m.modified().ok()?, e.path(), m.len()))
        })
        .collect();
    files.sort();
    files.into_iter().map(|(_, p, n)| (p, n)).collect()
}

/// Keep the folder's recordings under `max_total_mb`: the oldest of the
/// recorder's own files go first, never `current`.
fn prune(folder: &Path, max_total_mb: u64, current: &Path) {
    let files = own_files(folder);
    let mut total: u64 = files.iter().map(|f| f.1).sum();
    for (path, size) in files {
        if total <= max_total_mb << 20 {
            break;
        }
        if path == current {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                total -= size;
                log::info!(
                    "flight recorder: removed {} ({} MiB) to keep the folder under \
                     [recorder] max_total_mb = {max_total_mb}",
                    path.display(),
                    size >> 20
                );
            }
            Err(e) => log::warn!("flight recorder: cannot remove {}: {e}", path.display()),
        }
    }
}

fn timestamp(ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn fox_pose(x: f64, y: f64, z: f64, roll: f64, pitch: f64, yaw: f64) -> foxglove::messages::Pose {
    let (sr, cr) = (0.5 * roll).sin_cos();
    let (sp, cp) = (0.5 * pitch).sin_cos();
    let (sy, cy) = (0.5 * yaw).sin_cos();
    foxglove::messages::Pose {
        position: Some(foxglove::messages::Vector3 { x, y, z }),
        orientation: Some(foxglove::messages::Quaternion {
            w: cr * cp * cy + sr * sp * sy,
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
        }),
    }
}

/// Every channel of the Foxglove views drawn of the bus's messages and of
/// the LiDAR's clouds (what a viewer advertises before any message comes).
pub(crate) fn view_specs() -> Result<Vec<ChannelSpec>> {
    use foxglove::messages as fx;
    Ok(vec![
        ChannelSpec::foxglove::<fx::PoseInFrame>(POSE_VIEW)?,
        ChannelSpec::foxglove::<fx::FrameTransform>(TF_VIEW)?,
        ChannelSpec::foxglove::<fx::Grid>(GRID_VIEW)?,
        ChannelSpec::foxglove::<fx::PosesInFrame>(PLAN_VIEW)?,
        ChannelSpec::foxglove::<fx::PoseInFrame>(TARGET_VIEW)?,
        ChannelSpec::foxglove::<fx::PointCloud>(CLOUD_CHANNEL)?,
    ])
}

/// Foxglove's views of one bus message: (topic, channel, encoded message).
/// A Foxglove view of a message: its topic, its channel, its bytes.
type Drawn = (&'static str, fn() -> ChannelSpec, Vec<u8>);

fn views(item: &Item) -> Result<Vec<Drawn>> {
    use foxglove::Encode;
    use foxglove::messages as fx;
    let encode = |m: &dyn Fn(&mut Vec<u8>) -> Result<()>| -> Result<Vec<u8>> {
        let mut out = Vec::new();
        m(&mut out)?;
        Ok(out)
    };
    Ok(match item.view {
        View::None => Vec::new(),
        View::Pose => {
            let p: Pose = bytemuck::pod_read_unaligned(&item.bytes);
            if p.valid != 1 {
                return Ok(Vec::new());
            }
            let [x, y, z] = p.position_m;
            let [r, pi, ya] = p.rpy_rad;
            let pose = fox_pose(x, y, z, r, pi, ya);
            let in_frame = fx::PoseInFrame {
                timestamp: Some(timestamp(item.publish_ns)),
                frame_id: "world".into(),
                pose: Some(pose),
            };
            let tf = fx::FrameTransform {
                timestamp: Some(timestamp(item.publish_ns)),
                parent_frame_id: "world".into(),
                child_frame_id: "base".into(),
                translation: pose.position,
                rotation: pose.orientation,
            };
            vec![
                (
                    POSE_VIEW,
                    (|| ChannelSpec::foxglove::<fx::PoseInFrame>(POSE_VIEW).expect("schema"))
                        as fn() -> ChannelSpec,
                    encode(&|o| in_frame.encode(o).map_err(|e| anyhow!("{e}")))?,
                ),
                (
                    TF_VIEW,
                    || ChannelSpec::foxglove::<fx::FrameTransform>(TF_VIEW).expect("schema"),
                    encode(&|o| tf.encode(o).map_err(|e| anyhow!("{e}")))?,
                ),
            ]
        }
        View::Grid => {
            let cells_at = std::mem::offset_of!(CostMap, cells);
            let head: &[u8] = &item.bytes[..cells_at.min(item.bytes.len())];
            let u32_at = |o: usize| u32::from_le_bytes(head[o..o + 4].try_into().expect("4"));
            let f64_at = |o: usize| f64::from_le_bytes(head[o..o + 8].try_into().expect("8"));
            let cols = u32_at(std::mem::offset_of!(CostMap, cols));
            let res = f64_at(std::mem::offset_of!(CostMap, resolution_m));
            let c_max = f64_at(std::mem::offset_of!(CostMap, c_max));
            let origin = std::mem::offset_of!(CostMap, origin_m);
            let (ox, oy) = (f64_at(origin), f64_at(origin + 8));
            // Each cell: its cost and elevation (the bus's), then the cost's
            // colour (`render::cost_colour`: lethal red; grey where the
            // ground was never seen, NaN elevation: the map does not say
            // which seen cells had too few heights for their features),
            // which Foxglove shows as it is (fields red, green, blue, alpha).
            const CELL: usize = std::mem::size_of::<messages::MapCell>();
            let cells = &item.bytes[cells_at.min(item.bytes.len())..];
            let mut data = Vec::with_capacity(cells.len() / CELL * (CELL + 4));
            for c in cells.chunks_exact(CELL) {
                let cell: messages::MapCell = bytemuck::pod_read_unaligned(c);
                let unknown = cell.elevation_m.is_nan();
                let [r, g, b] = crate::render::cost_colour(f64::from(cell.cost), unknown, c_max);
                data.extend_from_slice(c);
                data.extend_from_slice(&[r, g, b, if unknown { 90 } else { 255 }]);
            }
            let field = |name: &str, offset: usize, t: fx::packed_element_field::NumericType| {
                fx::PackedElementField {
                    name: name.into(),
                    offset: offset as u32,
                    r#type: t as i32,
                }
            };
            use fx::packed_element_field::NumericType::{Float32, Uint8};
            let grid = fx::Grid {
                timestamp: Some(timestamp(item.publish_ns)),
                frame_id: "world".into(),
                pose: Some(fox_pose(ox, oy, 0.0, 0.0, 0.0, 0.0)),
                column_count: cols,
                cell_size: Some(fx::Vector2 { x: res, y: res }),
                row_stride: cols * (CELL + 4) as u32,
                cell_stride: (CELL + 4) as u32,
                fields: vec![
                    field(
                        "cost",
                        std::mem::offset_of!(messages::MapCell, cost),
                        Float32,
                    ),
                    field(
                        "elevation",
                        std::mem::offset_of!(messages::MapCell, elevation_m),
                        Float32,
                    ),
                    field("red", CELL, Uint8),
                    field("green", CELL + 1, Uint8),
                    field("blue", CELL + 2, Uint8),
                    field("alpha", CELL + 3, Uint8),
                ],
                data: data.into(),
            };
            vec![(
                GRID_VIEW,
                || ChannelSpec::foxglove::<fx::Grid>(GRID_VIEW).expect("schema"),
                encode(&|o| grid.encode(o).map_err(|e| anyhow!("{e}")))?,
            )]
        }
        View::Plan => {
            let at = std::mem::offset_of!(PathMessage, poses);
            let size = std::mem::size_of::<messages::PathPose>();
            let poses = item.bytes[at.min(item.bytes.len())..]
                .chunks_exact(size)
                .map(|b| {
                    let p: messages::PathPose = bytemuck::pod_read_unaligned(b);
                    (p.x, p.y, p.yaw)
                });
            let plan = fox_poses(poses, item.publish_ns);
            vec![(
                PLAN_VIEW,
                || ChannelSpec::foxglove::<fx::PosesInFrame>(PLAN_VIEW).expect("schema"),
                encode(&|o| plan.encode(o).map_err(|e| anyhow!("{e}")))?,
            )]
        }
        View::Target => {
            let Some(e) = bytemuck::try_pod_read_unaligned::<messages::PlanEvent>(&item.bytes).ok()
            else {
                return Ok(Vec::new());
            };
            let [x, y, yaw] = e.target;
            if !(x.is_finite() && y.is_finite() && yaw.is_finite()) {
                return Ok(Vec::new());
            }
            let target = fx::PoseInFrame {
                timestamp: Some(timestamp(item.publish_ns)),
                frame_id: "world".into(),
                pose: Some(fox_pose(x, y, 0.0, 0.0, 0.0, yaw)),
            };
            vec![(
                TARGET_VIEW,
                || ChannelSpec::foxglove::<fx::PoseInFrame>(TARGET_VIEW).expect("schema"),
                encode(&|o| target.encode(o).map_err(|e| anyhow!("{e}")))?,
            )]
        }
        View::Cloud => Vec::new(),
    })
}

/// The writing thread: the queue into the file, a chunk closed every
/// second, rotation in the service's folder.
fn write(
    mut log: FlightLogWriter,
    rx: Receiver<Item>,
    queued_bytes: &AtomicUsize,
    stats: &Mutex<RecorderStats>,
    state: &Mutex<WriterState>,
    rc: &RecorderConfig,
    (target, clock): (Target, Option<SimClock>),
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut opened_ns = monotonic_ns();
    let mut flushed_ns = opened_ns;
    let mut last_log_ns = 0u64;
    let stats_spec = ChannelSpec::stats();
    let mut bytes_in_file: u64 = 0;
    let mut closing = false;
    loop {
        let item = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(item) => Some(item),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            // The taking thread ended (stopped) and all it took is written.
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                closing = true;
                None
            }
        };
        let got = item.is_some();
        if let Some(item) = item {
            queued_bytes.fetch_sub(item.bytes.len(), Ordering::Relaxed);
            let mut put = |topic: &str,
                           spec: fn() -> ChannelSpec,
                           data: &[u8],
                           log: &mut FlightLogWriter|
             -> Result<()> {
                let id = match channels.get(topic) {
                    Some(&id) => id,
                    None => {
                        let id = log.channel(&spec())?;
                        channels.insert(topic.to_string(), id);
                        id
                    }
                };
                bytes_in_file += data.len() as u64;
                log.write(id, item.log_ns, item.publish_ns, data)
            };
            if let View::Cloud = item.view {
                let out = cloud_message(item.publish_ns, &item.bytes)?;
                put(CLOUD_CHANNEL, item.spec, &out, &mut log)?;
            } else {
                put(item.topic, item.spec, &item.bytes, &mut log)?;
                for (topic, spec, data) in views(&item)? {
                    put(topic, spec, &data, &mut log)?;
                }
            }
        }
        let now = monotonic_ns();
        let done = closing && !got;
        if now.saturating_sub(flushed_ns) >= FLUSH_EVERY_NS || done {
            let s = stats.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let id = match channels.get(&stats_spec.topic) {
                Some(&id) => id,
                None => {
                    let id = log.channel(&stats_spec)?;
                    channels.insert(stats_spec.topic.clone(), id);
                    id
                }
            };
            let at = clock.as_ref().map_or(now, |c| c.now_ns());
            log.write(id, at, at, &serde_json::to_vec(&s)?)?;
            log.flush()?;
            lock(state).bytes = bytes_in_file;
            flushed_ns = now;
            if s.dropped > 0 && now.saturating_sub(last_log_ns) >= 10 * FLUSH_EVERY_NS {
                log::warn!(
                    "flight recorder: {} messages dropped so far (the writer is behind)",
                    s.dropped
                );
                last_log_ns = now;
            }
        }
        if done {
            break;
        }
        let rotate = matches!(target, Target::Folder)
            && (bytes_in_file >= rc.max_file_mb << 20
                || now.saturating_sub(opened_ns) as f64 * 1e-9 >= rc.max_file_s);
        if rotate {
            let folder = PathBuf::from(&rc.folder);
            let next = log.create_next(&next_file(&folder))?;
            let done = std::mem::replace(&mut log, next).finish()?;
            log::info!(
                "flight recorder: {} done; now {}",
                done.display(),
                log.path().display()
            );
            files.push(done);
            *lock(state) = WriterState {
                file: log.path().to_path_buf(),
                ..WriterState::default()
            };
            channels.clear();
            (opened_ns, bytes_in_file) = (now, 0);
            prune(&folder, rc.max_total_mb, log.path());
        }
    }
    let path = log.finish()?;
    if let Target::Folder = target {
        prune(Path::new(&rc.folder), rc.max_total_mb, &path);
    }
    files.push(path);
    Ok(files)
}

/// What `ridgeline log export` writes as CSV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Export {
    /// `/bus/chassis/command`: the wheel commands.
    Commands,
    /// `/bus/ins/pose`: the INS's poses.
    Poses,
    /// `/bus/status`: the control loop's timings and the watchdogs' ages.
    Status,
    /// `/bus/planner/event`: every plan made, why, how long it took and
    /// what came of it.
    Plans,
}

impl Export {
    pub const ALL: [Self; 4] = [Self::Commands, Self::Poses, Self::Status, Self::Plans];

    pub fn name(self) -> &'static str {
        match self {
            Self::Commands => "commands",
            Self::Poses => "poses",
            Self::Status => "status",
            Self::Plans => "plans",
        }
    }

    /// The recording's channel.
    pub fn topic(self) -> &'static str {
        match self {
            Self::Commands => "/bus/chassis/command",
            Self::Poses => "/bus/ins/pose",
            Self::Status => "/bus/status",
            Self::Plans => "/bus/planner/event",
        }
    }

    /// The CSV's header: the receive time and stamp (ns), then the
    /// message's fields.
    pub fn header(self) -> &'static str {
        match self {
            Self::Commands => "log_ns,stamp_ns,tick,v_m_s,omega_rad_s",
            Self::Poses => "log_ns,stamp_ns,seq,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad,valid",
            Self::Status => {
                "log_ns,stamp_ns,mode,reason,ticks,deadline_misses,tick_us_p99,tick_us_max,\
                 wake_late_us_p99,wake_late_us_max,pose_age_ms,lidar_age_ms,costmap_age_ms,\
                 path_age_ms,can_write_errors"
            }
            Self::Plans => {
                "log_ns,stamp_ns,seq,trigger,adopted,reaches_goal,goal_refused,time_limited,\
                 plan_ms,costmap_seq,pose_seq,goal_seq,plan_id,target_x_m,target_y_m,\
                 target_yaw_rad,error"
            }
        }
    }

    /// One row of a message's bytes; None: not this message's size.
    fn row(self, log_ns: u64, data: &[u8]) -> Option<String> {
        Some(match self {
            Self::Commands => {
                let m: WheelCommand = bytemuck::try_pod_read_unaligned(data).ok()?;
                format!(
                    "{log_ns},{},{},{},{}",
                    m.stamp_ns, m.tick, m.v_m_s, m.omega_rad_s
                )
            }
            Self::Poses => {
                let m: Pose = bytemuck::try_pod_read_unaligned(data).ok()?;
                let ([x, y, z], [r, p, w]) = (m.position_m, m.rpy_rad);
                format!(
                    "{log_ns},{},{},{x},{y},{z},{r},{p},{w},{}",
                    m.stamp_ns, m.seq, m.valid
                )
            }
            Self::Status => {
                let m: Status = bytemuck::try_pod_read_unaligned(data).ok()?;
                format!(
                    "{log_ns},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    m.stamp_ns,
                    m.mode,
                    m.reason,
                    m.ticks,
                    m.deadline_misses,
                    m.tick_us_p99,
                    m.tick_us_max,
                    m.wake_late_us_p99,
                    m.wake_late_us_max,
                    m.pose_age_ms,
                    m.lidar_age_ms,
                    m.costmap_age_ms,
                    m.path_age_ms,
                    m.can_write_errors
                )
            }
            Self::Plans => {
                let m: messages::PlanEvent = bytemuck::try_pod_read_unaligned(data).ok()?;
                let trigger =
                    crate::plan::replan::Trigger::from_code(m.trigger).map_or("?", |t| t.name());
                let [x, y, yaw] = m.target;
                // The error in quotes, its own quotes doubled (RFC 4180).
                let error = messages::text_of(&m.error).replace('"', "\"\"");
                format!(
                    "{log_ns},{},{},{trigger},{},{},{},{},{},{},{},{},{},{x},{y},{yaw},\"{error}\"",
                    m.at_ns,
                    m.seq,
                    m.adopted,
                    m.reaches_goal,
                    m.goal_refused,
                    m.time_limited,
                    m.plan_us * 1e-3,
                    m.costmap_seq,
                    m.pose_seq,
                    m.goal_seq,
                    m.plan_id
                )
            }
        })
    }
}

/// What an export wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Exported {
    pub rows: u64,
    /// Messages of the channel that were not its message's size (another
    /// version's, or damaged), skipped.
    pub skipped: u64,
    /// Where reading stopped early (a recording cut short), if it did.
    pub cut_short: Option<String>,
}

/// Write `what` of the recording `file` to `out` as CSV (whole or not at
/// all: a temporary renamed over it).
pub fn export(file: &Path, what: Export, out: &Path) -> Result<Exported> {
    let map = crate::files::flight_log::map(file)?;
    let (mut rows, mut skipped, mut cut_short) = (0u64, 0u64, None);
    let mut failed = None;
    crate::files::write_with(out, |w| {
        writeln!(w, "{}", what.header())?;
        cut_short = crate::files::flight_log::read_messages(&map, |c, header, data| {
            if failed.is_some() || c.topic != what.topic() {
                return;
            }
            match what.row(header.log_time, data) {
                Some(row) => match writeln!(w, "{row}") {
                    Ok(()) => rows += 1,
                    Err(e) => failed = Some(e),
                },
                None => skipped += 1,
            }
        });
        failed.take().map_or(Ok(()), Err)
    })
    .with_context(|| format!("cannot write {}", out.display()))?;
    if rows == 0 && skipped == 0 {
        log::warn!(
            "{} holds no {} ({}): the CSV has its header only",
            file.display(),
            what.name(),
            what.topic()
        );
    }
    Ok(Exported {
        rows,
        skipped,
        cut_short,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recordings_run_inputs_read_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let inputs = RunInputs {
            theta: Some(vec![0.1, -2.5e-17, 3.0]),
            ins_datum: Some([48.1, 11.5, 520.25]),
            lidar_metadata: "{\"a\": 1}".into(),
        };
        let mut w = FlightLogWriter::create(&path).unwrap();
        w.metadata(RUN_METADATA, inputs.entries().unwrap()).unwrap();
        w.finish().unwrap();
        let file = std::fs::read(&path).unwrap();
        assert_eq!(RunInputs::read(&file).unwrap(), Some(inputs));
        // None for the geometric cost and a first-fix datum.
        let none = RunInputs::default();
        let mut w = FlightLogWriter::create(&dir.path().join("n.mcap")).unwrap();
        w.metadata(RUN_METADATA, none.entries().unwrap()).unwrap();
        w.finish().unwrap();
        let file = std::fs::read(dir.path().join("n.mcap")).unwrap();
        assert_eq!(RunInputs::read(&file).unwrap(), Some(none));
        // A wrong entry is named.
        let mut w = FlightLogWriter::create(&dir.path().join("w.mcap")).unwrap();
        let mut bad = RunInputs::default().entries().unwrap();
        bad.insert("theta".into(), "[1, \"x\"]".into());
        w.metadata(RUN_METADATA, bad).unwrap();
        w.finish().unwrap();
        let file = std::fs::read(dir.path().join("w.mcap")).unwrap();
        let e = format!("{:#}", RunInputs::read(&file).unwrap_err());
        assert!(e.contains("`theta`"), "{e}");
    }

    #[test]
    fn utc_stamps_are_civil_dates() {
        let at = |s: u64| utc_stamp(std::time::UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "19700101T000000Z");
        assert_eq!(at(951_782_400), "20000229T000000Z");
        assert_eq!(at(1_798_761_599), "20261231T235959Z");
    }

    #[test]
    fn pruning_removes_only_the_recorders_oldest_files() {
        let dir = tempfile::tempdir().unwrap();
        let put = |name: &str, mb: usize| {
            std::fs::write(dir.path().join(name), vec![0u8; mb << 20]).unwrap()
        };
        put("flight-20260101T000000Z.mcap", 2);
        put("flight-20260102T000000Z.mcap", 2);
        put("flight-20260103T000000Z.mcap", 2);
        put("mine.mcap", 5);
        let current = dir.path().join("flight-20260103T000000Z.mcap");
        prune(dir.path(), 3, &current);
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(left.contains(&"mine.mcap".to_string()), "{left:?}");
        assert!(
            left.contains(&"flight-20260103T000000Z.mcap".to_string()),
            "{left:?}"
        );
        assert!(
            !left.contains(&"flight-20260101T000000Z.mcap".to_string()),
            "{left:?}"
        );
        assert!(
            !left.contains(&"flight-20260102T000000Z.mcap".to_string()),
            "{left:?}"
        );
    }
}
