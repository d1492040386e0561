//! The messages between the firmware's threads and processes (docs/runtime.md,
//! threads and stages): fixed-size, `#[repr(C)]`, no pointers, with explicit type names so
//! that any process built from this crate version shares them. Large ones
//! are filled in place in shared memory ([`crate::runtime::bus::publish_in_place`]),
//! never built on the stack.

use iceoryx2::prelude::{PlacementDefault, ZeroCopySend};

use crate::config::MAPPING_MAX_CELLS;

/// Rows and columns a LiDAR frame message holds at most (an OS0-128 in 2048 × 10).
pub const LIDAR_MAX_ROWS: usize = 128;
pub const LIDAR_MAX_COLS: usize = 2048;
/// Cells a cost-map message holds at most: the largest rolling map
/// (`mapping.cells` ≤ [`MAPPING_MAX_CELLS`], 400 × 400: a 40 m window at 0.1 m).
pub const COSTMAP_MAX_CELLS: usize = MAPPING_MAX_CELLS * MAPPING_MAX_CELLS;
/// Poses a path message holds at most (400 m at 0.1 m).
pub const PATH_MAX_POSES: usize = 4096;

/// The name a message type declares, with its layout version
/// (`ridgeline::Pose.v1`): what a recording's channel schema says.
pub fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: only reads the name the type declares; the layout promise is
    // the message's own (`#[repr(C)]`, `Pod`).
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// What a message field was given that does not fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    #[error(
        "a {rows} × {cols} LiDAR frame exceeds the message's {LIDAR_MAX_ROWS} × {LIDAR_MAX_COLS}"
    )]
    FrameTooLarge { rows: usize, cols: usize },
    #[error("a {rows} × {cols} cost map exceeds the message's {COSTMAP_MAX_CELLS} cells")]
    MapTooLarge { rows: usize, cols: usize },
    #[error("a path of {0} poses exceeds the message's {PATH_MAX_POSES}")]
    PathTooLong(usize),
    #[error("the elevation map is not on the cost map's grid")]
    ElevationElsewhere,
}

/// One LiDAR frame: XYZ in the sensor frame (m, NaN for no return),
/// row-major by (row, column) over `rows × cols`, with per-column time
/// stamps (ns, the LiDAR's clock) and validity.
#[derive(Debug, ZeroCopySend, PlacementDefault)]
#[repr(C)]
#[type_name("ridgeline::LidarFrame.v1")]
pub struct LidarFrame {
    pub seq: u64,
    pub frame_id: u32,
    pub rows: u32,
    pub cols: u32,
    pub valid_columns: u32,
    /// When the driver handed the frame over (ns, monotonic).
    pub received_ns: u64,
    pub column_ts_ns: [u64; LIDAR_MAX_COLS],
    pub column_valid: [u8; LIDAR_MAX_COLS],
    pub range_mm: [u32; LIDAR_MAX_ROWS * LIDAR_MAX_COLS],
    pub xyz: [[f32; 3]; LIDAR_MAX_ROWS * LIDAR_MAX_COLS],
}

impl LidarFrame {
    /// Copy a decoded frame in.
    pub fn fill(
        &mut self,
        frame: &ridgeline_hal::ouster::Frame,
        seq: u64,
        received_ns: u64,
    ) -> Result<(), MessageError> {
        let (rows, cols) = (frame.rows, frame.cols);
        if rows > LIDAR_MAX_ROWS || cols > LIDAR_MAX_COLS {
            return Err(MessageError::FrameTooLarge { rows, cols });
        }
        self.seq = seq;
        self.frame_id = frame.frame_id;
        self.rows = rows as u32;
        self.cols = cols as u32;
        self.received_ns = received_ns;
        self.valid_columns = frame.column_valid.iter().filter(|&&v| v).count() as u32;
        self.column_ts_ns[..cols].copy_from_slice(&frame.column_ts_ns);
        for (d, &v) in self.column_valid[..cols]
            .iter_mut()
            .zip(&frame.column_valid)
        {
            *d = u8::from(v);
        }
        self.range_mm[..rows * cols].copy_from_slice(&frame.range_mm);
        self.xyz[..rows * cols].copy_from_slice(&frame.xyz);
        Ok(())
    }

    /// The frame back as the mapping library takes it (into `out`, whose
    /// buffers are reused). A message whose size exceeds its arrays is
    /// refused.
    pub fn to_frame(&self, out: &mut ridgeline_hal::ouster::Frame) -> Result<(), MessageError> {
        let (rows, cols) = (self.rows as usize, self.cols as usize);
        if rows > LIDAR_MAX_ROWS || cols > LIDAR_MAX_COLS {
            return Err(MessageError::FrameTooLarge { rows, cols });
        }
        out.frame_id = self.frame_id;
        out.rows = rows;
        out.cols = cols;
        out.range_mm.clear();
        out.range_mm
            .extend_from_slice(&self.range_mm[..rows * cols]);
        out.xyz.clear();
        out.xyz.extend_from_slice(&self.xyz[..rows * cols]);
        out.column_ts_ns.clear();
        out.column_ts_ns
            .extend_from_slice(&self.column_ts_ns[..cols]);
        out.column_valid.clear();
        out.column_valid
            .extend(self.column_valid[..cols].iter().map(|&v| v != 0));
        Ok(())
    }
}

/// The base's pose in the world (docs/file-formats.md, conventions).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Pose.v1")]
pub struct Pose {
    pub seq: u64,
    /// The INS's time of the solution (ns, the LiDAR's clock).
    pub stamp_ns: u64,
    pub position_m: [f64; 3],
    pub rpy_rad: [f64; 3],
    /// Variances of x, y, z (m²) and roll, pitch, yaw (rad²).
    pub variance: [f64; 6],
    /// 1 when the INS says position and attitude are valid.
    pub valid: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
}

/// One cell of the rolling map: the learned cost (+∞ lethal; a cell of
/// unknown features costs `[costmap] unknown_cost`) and the elevation
/// map's height (m, NaN unobserved), which the viewer and the recordings
/// show and the features are made of.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::MapCell.v1")]
pub struct MapCell {
    pub cost: f32,
    pub elevation_m: f32,
}

/// The learned cost map of the rolling window, with its elevation:
/// row-major, row `r` at y = origin_y + (r + ½)·res.
#[derive(Debug, Clone, Copy, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("ridgeline::CostMap.v3")]
pub struct CostMap {
    pub seq: u64,
    /// The LiDAR frame it was made from (its `seq`) and when that frame
    /// was received (ns, monotonic): the latency of the map.
    pub frame_seq: u64,
    pub frame_received_ns: u64,
    /// The newest pose the updater had taken when it mapped the frame (its
    /// `seq`, 0 none): with `frame_seq`, what a replay gives it.
    pub pose_seq: u64,
    pub published_ns: u64,
    pub rows: u32,
    pub cols: u32,
    pub resolution_m: f64,
    pub origin_m: [f64; 2],
    /// The cost scale's top, `[costmap] c_max` (a cost above it is lethal):
    /// what a picture of the map colours to.
    pub c_max: f64,
    pub cells: [MapCell; COSTMAP_MAX_CELLS],
}

impl CostMap {
    /// Copy a cost grid and the elevation map it was made from in (f32:
    /// the planner's precision is far coarser).
    pub fn fill(
        &mut self,
        cost: &crate::terrain::Grid<f64>,
        dem: &crate::terrain::Grid<f64>,
        c_max: f64,
    ) -> Result<(), MessageError> {
        let g = cost.geometry();
        let (rows, cols) = (g.rows(), g.cols());
        if rows * cols > COSTMAP_MAX_CELLS {
            return Err(MessageError::MapTooLarge { rows, cols });
        }
        if dem.geometry() != g {
            return Err(MessageError::ElevationElsewhere);
        }
        self.rows = rows as u32;
        self.cols = cols as u32;
        self.resolution_m = g.resolution_m();
        self.origin_m = g.origin_m();
        self.c_max = c_max;
        let cells = cost.data().iter().zip(dem.data());
        for (d, (&c, &z)) in self.cells[..rows * cols].iter_mut().zip(cells) {
            *d = MapCell {
                cost: c as f32,
                elevation_m: z as f32,
            };
        }
        Ok(())
    }

    /// The cells in use.
    pub fn used_cells(&self) -> &[MapCell] {
        let n = (self.rows as usize * self.cols as usize).min(COSTMAP_MAX_CELLS);
        &self.cells[..n]
    }
}

/// One pose of a path.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::PathPose.v1")]
pub struct PathPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// The cost map's cell cost under the pose when it was planned (the
    /// tracker's speed profile slows on costly ground).
    pub cost: f32,
    /// +1 forward, −1 reverse.
    pub direction: i8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 3],
}

/// A planned path.
#[derive(Debug, Clone, Copy, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("ridgeline::Path.v2")]
pub struct Path {
    pub plan_id: u64,
    /// The goal it leads to (its `seq`).
    pub goal_seq: u64,
    pub stamp_ns: u64,
    /// The inputs the planner had when it published this: the newest cost
    /// map and valid pose it had taken (their `seq`; 0 none), so that a
    /// replay feeds it the same ones.
    pub costmap_seq: u64,
    pub pose_seq: u64,
    /// 1 when it ends at the goal itself, 0 when at an intermediate goal
    /// on the rolling map's edge toward it.
    pub reaches_goal: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 3],
    pub len: u32,
    pub poses: [PathPose; PATH_MAX_POSES],
}

/// One plan the planner made, adopted or not (the planner's decisions,
/// each with the inputs it was made on: what a replay of the planner
/// repeats, and what an engineer reads to see why the robot replanned).
#[derive(Debug, Clone, Copy, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
#[type_name("ridgeline::PlanEvent.v1")]
pub struct PlanEvent {
    /// Plans made so far, this one included.
    pub seq: u64,
    /// The planner's time when it planned (ns, monotonic).
    pub at_ns: u64,
    /// Its inputs, as in [`Path`].
    pub costmap_seq: u64,
    pub pose_seq: u64,
    pub goal_seq: u64,
    /// The route's `plan_id` after this plan.
    pub plan_id: u64,
    /// Where it planned to (m, m, rad): the goal or an intermediate goal.
    pub target: [f64; 3],
    /// How long the search took (µs of wall time: a measurement, which a
    /// replay does not repeat).
    pub plan_us: f64,
    /// [`crate::plan::replan::Trigger::code`].
    pub trigger: u8,
    pub adopted: u8,
    pub reaches_goal: u8,
    pub goal_refused: u8,
    /// 1 when the search ended at its time limit (`planner.time_limit_ms`):
    /// a plan the machine's speed decided, which a replay cannot repeat.
    pub time_limited: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 3],
    /// Why it failed (UTF-8, NUL-padded; empty: it found a path).
    pub error: [u8; 96],
}

impl PlanEvent {
    /// The message a replay compares: all but the measured search time.
    pub fn replayable(&self) -> Self {
        Self {
            plan_us: 0.0,
            ..*self
        }
    }
}

impl Path {
    pub fn fill(&mut self, poses: &[PathPose]) -> Result<(), MessageError> {
        if poses.len() > PATH_MAX_POSES {
            return Err(MessageError::PathTooLong(poses.len()));
        }
        self.len = poses.len() as u32;
        self.poses[..poses.len()].copy_from_slice(poses);
        Ok(())
    }

    pub fn poses(&self) -> &[PathPose] {
        &self.poses[..(self.len as usize).min(PATH_MAX_POSES)]
    }
}

/// Where to go (world frame).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Goal.v1")]
pub struct Goal {
    pub seq: u64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// One wheel command as written to the chassis.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::WheelCommand.v1")]
pub struct WheelCommand {
    pub tick: u64,
    pub stamp_ns: u64,
    pub v_m_s: f64,
    pub omega_rad_s: f64,
}

/// The control loop's record of one tick: what it took (the newest pose,
/// the path that came, how many requests, teleop commands and chassis
/// frames so far, the watchdogs' stamps) and what it decided. Not a bus
/// message: written through an allocation-free tap (the control loop
/// publishes nothing itself) for the flight recorder, so that a replay
/// gives each tick exactly its inputs.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::ControlTick.v1")]
pub struct ControlTick {
    /// Ticks so far, this one counted; its time (ns, the firmware's clock).
    pub tick: u64,
    pub now_ns: u64,
    /// The newest pose taken, valid or not (its `seq`; 0 none).
    pub pose_seq: u64,
    /// The path that came this tick (its plan id and stamp; 0 none).
    pub path_plan_id: u64,
    pub path_stamp_ns: u64,
    /// Operator requests, teleop commands and chassis frames taken so far.
    pub requests: u64,
    pub teleops: u64,
    pub can_rx: u64,
    /// The watchdogs' stamps it read: the newest LiDAR frame and cost map
    /// (ns; 0 none).
    pub lidar_ns: u64,
    pub costmap_ns: u64,
    /// What it decided: the command written (m/s, rad/s), the reason code
    /// ([`crate::runtime::supervisor::Reason::code`], 0 none), the mode.
    pub command: [f64; 2],
    pub reason: u32,
    pub mode: u8,
    /// 1: the process was stopping (every tick a stop).
    pub winding_down: u8,
    /// 1: the command's write failed.
    pub write_failed: u8,
    /// 1: the goal followed was reached.
    pub arrived: u8,
}

/// The firmware's state, published by the control loop every tick.
/// Ages are ms since the newest message of each kind, NaN for none yet.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Status.v2")]
pub struct Status {
    pub stamp_ns: u64,
    /// 0 standby, 1 autonomous, 2 teleop, 3 safe-stop, 4 fault.
    pub mode: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad0: [u8; 3],
    /// Why it is in safe-stop or fault: [`crate::runtime::supervisor::Reason::code`], 0 none.
    pub reason: u32,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub battery_v: f32,
    pub pose_age_ms: f32,
    pub lidar_age_ms: f32,
    pub costmap_age_ms: f32,
    pub path_age_ms: f32,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad1: [u8; 4],
    /// Messages so far: LiDAR frames, poses, cost maps, plans.
    pub lidar_frames: u64,
    pub poses: u64,
    pub costmaps: u64,
    pub plans: u64,
    /// The control loop's figures so far (µs): tick p99 and max, wake-up lateness p99 and max.
    pub tick_us_p99: f32,
    pub tick_us_max: f32,
    pub wake_late_us_p99: f32,
    pub wake_late_us_max: f32,
    pub can_write_errors: u64,
    /// The robot's pose (x, y m, yaw rad), the command written and the
    /// chassis's measured motion (m/s, rad/s; NaN before its first 0x221).
    pub pose: [f64; 3],
    pub command: [f64; 2],
    pub measured: [f64; 2],
    /// The goal followed (its seq, 0 none) and the last goal reached.
    pub goal_seq: u64,
    pub reached_goal_seq: u64,
    /// Why the last plan failed: a short text, NUL-padded (empty: none).
    pub plan_error: [u8; 96],
    /// 1 while a demonstration is recorded; poses written in it; complete
    /// demonstrations in the set.
    pub recording: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad2: [u8; 7],
    pub recorded_poses: u64,
    pub demos: u64,
    /// Why the last recording request failed, NUL-padded (empty: none).
    pub record_error: [u8; 192],
}

impl Status {
    /// The plan error as text.
    pub fn plan_error(&self) -> &str {
        text_of(&self.plan_error)
    }

    /// The recording error as text.
    pub fn record_error(&self) -> &str {
        text_of(&self.record_error)
    }
}

/// The simulated robot's base as the chassis twin process
/// (`ridgeline chassis-twin`) drives it: the truth the simulation's INS and
/// LiDAR twins in the firmware's process report. Only the simulation
/// publishes it.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::SimBase.v1")]
pub struct SimBase {
    pub seq: u64,
    /// When the base was here (ns, monotonic: one clock for every process
    /// of the machine).
    pub stamp_ns: u64,
    pub position_m: [f64; 3],
    pub rpy_rad: [f64; 3],
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    /// The scenario simulated (its letter) and its seed.
    pub scenario: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
    pub seed: u64,
    /// Motion commands (0x111) taken so far.
    pub commands: u64,
    /// Why the simulated robot stopped (tip-over, strike…): a short text,
    /// NUL-padded (empty: it has not).
    pub failure: [u8; 160],
}

impl SimBase {
    /// The failure as text (empty: none).
    pub fn failure(&self) -> &str {
        text_of(&self.failure)
    }
}

/// The lock-step firmware's clock, for the chassis twin process to follow
/// (`run --sim --lockstep --chassis-process`): before each step the
/// firmware publishes the time it steps to, and waits for the twin's base
/// of that time, so the robot moves by the simulated clock however late
/// either process runs. Only the simulation publishes it.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::SimClock.v1")]
pub struct SimClock {
    /// The run that publishes it (its clock's epoch): a new run's
    /// sequence starts again.
    pub run: u64,
    pub seq: u64,
    /// The time to step to (ns, on the monotonic clock's scale: the
    /// simulated clock's 0 is where the firmware's run began).
    pub now_ns: u64,
}

/// The flight recorder's state, four times a second (`ridgeline status`).
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::RecorderStatus.v1")]
pub struct RecorderStatus {
    pub stamp_ns: u64,
    /// Messages taken and, of those, dropped.
    pub received: u64,
    pub dropped: u64,
    /// Bytes of messages written into the current file (before compression).
    pub bytes: u64,
    /// 1 while recording; 0 once it stopped (ended, or failed: `error`).
    pub recording: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
    pub file: [u8; 160],
    pub error: [u8; 160],
}

impl RecorderStatus {
    pub fn file(&self) -> &str {
        text_of(&self.file)
    }

    pub fn error(&self) -> &str {
        text_of(&self.error)
    }
}

/// A stage's heartbeat: when it last did its work and how often. The
/// LiDAR driver beats once per frame (stamped with the frame's receive
/// time); the control loop's LiDAR watchdog and the status read it (a
/// subscriber of the frames themselves would hold 4.7 MB samples).
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Heartbeat.v1")]
pub struct Heartbeat {
    /// When (ns, the firmware's clock; 0: never).
    pub stamp_ns: u64,
    /// Its work so far: frames, maps.
    pub count: u64,
}

/// The recorder of demonstrations' state, on each change (`ridgeline
/// status` shows it): a demonstration under way, its poses, the set's
/// complete demonstrations and the last request's failure.
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::DemoStatus.v1")]
pub struct DemoStatus {
    pub recorded_poses: u64,
    pub demos: u64,
    /// 1 while a demonstration is recorded.
    pub recording: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
    /// Why the last recording request failed, NUL-padded (empty: none).
    pub error: [u8; 192],
}

/// `Default` as all-zero bytes, for messages too large for derived
/// `Default` (arrays beyond 32).
macro_rules! zeroed_default {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // SAFETY: every field is an integer, a float or an array
                // of them, for which all-zero bytes are a valid value.
                unsafe { std::mem::zeroed() }
            }
        }
    )*};
}

zeroed_default!(Status, SimBase, RecordRequest, RecorderStatus, DemoStatus);

/// The operator's teleop command (`ridgeline teleop`, 50 Hz). The
/// firmware drives by it while it comes fresh with its dead-man held.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Teleop.v1")]
pub struct Teleop {
    pub seq: u64,
    /// When it was sent (ns, monotonic).
    pub stamp_ns: u64,
    pub v_m_s: f64,
    pub omega_rad_s: f64,
    /// 1: the dead-man is held (the keyboard's UI holds it while it runs).
    pub deadman: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
}

/// Start or stop recording a demonstration (`r` in `ridgeline teleop`).
#[derive(
    Debug, Clone, Copy, PartialEq, ZeroCopySend, PlacementDefault, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::RecordRequest.v1")]
pub struct RecordRequest {
    pub seq: u64,
    /// 1 start, 0 stop.
    pub start: u8,
    /// The set to record into, NUL-padded (empty: `recording.set`).
    pub set: [u8; 64],
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
}

impl RecordRequest {
    pub fn set(&self) -> &str {
        text_of(&self.set)
    }
}

/// An operator's request to the firmware.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    ZeroCopySend,
    PlacementDefault,
    bytemuck::Pod,
    bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("ridgeline::Request.v1")]
pub struct Request {
    pub seq: u64,
    /// [`REQUEST_STOP`] or [`REQUEST_RESUME`].
    pub kind: u8,
    /// Explicit padding (zero): the message has no undefined bytes.
    pub _pad: [u8; 7],
}

/// Stop: a safe stop, then standby.
pub const REQUEST_STOP: u8 = 1;
/// Resume autonomy toward the last goal.
pub const REQUEST_RESUME: u8 = 2;

/// The text of a fixed NUL-padded field ("?" if it is not UTF-8).
/// The text of a NUL-padded field ([`put_text`]'s).
pub fn text_of(field: &[u8]) -> &str {
    let n = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    std::str::from_utf8(&field[..n]).unwrap_or("?")
}

/// `text` into a fixed NUL-padded field, cut at a character boundary.
pub fn put_text(field: &mut [u8], text: &str) {
    field.fill(0);
    let mut n = text.len().min(field.len());
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&text.as_bytes()[..n]);
}
