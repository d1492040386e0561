//! The simulated hardware of `ridgeline run --sim`: the simulated robot on
//! a scenario's true surface behind the chassis twin (CAN), the SBG twin
//! (sbgECom bytes) and the Ouster twin (UDP packets) reporting where it
//! is — the hardware issue's twins, speaking the devices' bytes to the
//! firmware's real drivers.
//!
//! Two forms: [`LockstepWorld`] steps on the simulated clock in the
//! caller's thread, its bytes in in-memory queues; [`RealtimeWorld`] runs
//! the twins in threads of their own in real time, over a pseudo-terminal
//! and loopback UDP. On a real CAN interface the chassis twin may also be
//! a process of its own ([`ChassisTwinProcess`], `ridgeline chassis-twin`):
//! it publishes the robot's true base over the bus, and the lock-step
//! world's sensors report what it publishes ([`ChassisProcess`]).

use std::collections::VecDeque;
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use ridgeline_hal::agilex_twin::{ChassisTwin, TwinParams};
use ridgeline_hal::can::{CanBus, CanErrorKind, MemoryBus};
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::Metadata;
use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};
use ridgeline_hal::sbg_twin::{SbgTwin, TwinPose};
use ridgeline_hal::stream::{ByteStream, StreamError, StreamErrorKind};
use ridgeline_hal::udp::DatagramSource;

use crate::config::Config;
use crate::domain::ScenarioName;
use crate::plan::Pose;
use crate::runtime::bus::{self, Domain, publish_in_place, topic};
use crate::runtime::clock::monotonic_ns;
use crate::runtime::messages::{SimBase, SimClock, put_text};
use crate::runtime::pipeline::Ipc;
use crate::sim::chassis::RobotDrive;
use crate::sim::lidar::height_field;
use crate::sim::robot::{Failure, SimRobot};
use crate::terrain::Grid;

/// Where the simulated INS's world frame is (a field near Munich).
pub const SIM_DATUM: [f64; 3] = [48.137, 11.575, 520.0];

/// One sample of the robot's base as the simulation knows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseSample {
    pub t_ns: u64,
    pub position_m: [f64; 3],
    pub rpy_rad: [f64; 3],
    pub v: f64,
    pub omega: f64,
}

impl BaseSample {
    fn of(robot: &SimRobot<'_>, t_ns: u64) -> Self {
        let s = robot.state();
        Self {
            t_ns,
            position_m: [s.pose.x, s.pose.y, s.z],
            rpy_rad: [s.roll_rad, s.pitch_rad, s.pose.yaw],
            v: s.v,
            omega: s.omega,
        }
    }

    fn transform(&self) -> Transform {
        Transform::from_rpy(self.position_m, self.rpy_rad)
    }

    /// The base a chassis twin process published, `epoch_ns` (monotonic)
    /// its time 0; `None` if any of it is not finite.
    fn from_message(m: &SimBase, epoch_ns: u64) -> Option<Self> {
        let s = Self {
            t_ns: m.stamp_ns.saturating_sub(epoch_ns),
            position_m: m.position_m,
            rpy_rad: m.rpy_rad,
            v: m.v_m_s,
            omega: m.omega_rad_s,
        };
        let finite = s
            .position_m
            .iter()
            .chain(&s.rpy_rad)
            .chain([&s.v, &s.omega])
            .all(|x| x.is_finite());
        finite.then_some(s)
    }
}

/// The robot's recent base poses (a few seconds), for the twins.
#[derive(Debug, Default)]
pub struct Trace {
    samples: VecDeque<BaseSample>,
}

impl Trace {
    const KEEP: usize = 2048;

    /// Add the newest sample (one older than the newest is dropped).
    pub fn push(&mut self, s: BaseSample) {
        if self.latest().is_some_and(|l| s.t_ns < l.t_ns) {
            return;
        }
        if self.samples.len() == Self::KEEP {
            self.samples.pop_front();
        }
        self.samples.push_back(s);
    }

    pub fn latest(&self) -> Option<&BaseSample> {
        self.samples.back()
    }

    /// The base at `t_ns`: interpolated between samples, held before the
    /// first, and after the last extrapolated by its speed and turn rate
    /// (the real-time LiDAR twin casts a sweep ahead of the robot's
    /// simulation).
    pub fn at(&self, t_ns: u64) -> Option<BaseSample> {
        let last = *self.samples.back()?;
        if t_ns >= last.t_ns {
            let dt = (t_ns - last.t_ns) as f64 * 1e-9;
            let yaw = last.rpy_rad[2];
            let mut s = last;
            s.t_ns = t_ns;
            s.position_m[0] += last.v * yaw.cos() * dt;
            s.position_m[1] += last.v * yaw.sin() * dt;
            s.rpy_rad[2] += last.omega * dt;
            return Some(s);
        }
        let k = self.samples.partition_point(|s| s.t_ns <= t_ns);
        if k == 0 {
            return self.samples.front().copied();
        }
        let (a, b) = (self.samples[k - 1], self.samples[k]);
        let f = (t_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns).max(1) as f64;
        let lerp = |x: f64, y: f64| x + f * (y - x);
        let dyaw = crate::plan::wrap_angle(b.rpy_rad[2] - a.rpy_rad[2]);
        Some(BaseSample {
            t_ns,
            position_m: std::array::from_fn(|i| lerp(a.position_m[i], b.position_m[i])),
            rpy_rad: [
                lerp(a.rpy_rad[0], b.rpy_rad[0]),
                lerp(a.rpy_rad[1], b.rpy_rad[1]),
                a.rpy_rad[2] + f * dyaw,
            ],
            v: lerp(a.v, b.v),
            omega: lerp(a.omega, b.omega),
        })
    }
}

/// Bytes written by one side and read by the other (the lock-step
/// simulation's serial line): reads time out at once when it is empty.
#[derive(Debug, Clone, Default)]
pub struct ByteQueue(Arc<Mutex<VecDeque<u8>>>);

impl Write for ByteQueue {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .lock()
            .map_err(|_| std::io::Error::other("the byte queue's writer panicked"))?
            .extend(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl ByteStream for ByteQueue {
    fn read(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<usize, StreamError> {
        let mut q = self
            .0
            .lock()
            .map_err(|_| StreamError::new(StreamErrorKind::Closed, "the writer panicked"))?;
        if q.is_empty() {
            return Err(StreamError::new(StreamErrorKind::Timeout, "no bytes"));
        }
        let n = buf.len().min(q.len());
        for (d, s) in buf.iter_mut().zip(q.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }
}

/// Datagrams queued by one side and read by the other (the lock-step
/// simulation's network).
#[derive(Debug, Clone, Default)]
pub struct PacketQueue(Arc<Mutex<VecDeque<Vec<u8>>>>);

impl PacketQueue {
    pub fn push(&self, packet: &[u8]) {
        if let Ok(mut q) = self.0.lock() {
            q.push_back(packet.to_vec());
        }
    }
}

impl DatagramSource for PacketQueue {
    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<usize, StreamError> {
        let mut q = self
            .0
            .lock()
            .map_err(|_| StreamError::new(StreamErrorKind::Closed, "the sender panicked"))?;
        let Some(p) = q.pop_front() else {
            return Err(StreamError::new(StreamErrorKind::Timeout, "no datagram"));
        };
        let n = p.len().min(buf.len());
        buf[..n].copy_from_slice(&p[..n]);
        Ok(n)
    }
}

/// The chassis twin's parameters for the simulated robot.
fn chassis_params(config: &Config) -> TwinParams {
    TwinParams {
        track_m: config.sim_robot.track_m,
        ..TwinParams::default()
    }
}

/// Faults a test puts into the simulated hardware.
#[derive(Debug, Default)]
pub struct Faults {
    /// The INS stops writing.
    pub ins_silent: AtomicBool,
    /// The LiDAR stops sending.
    pub lidar_silent: AtomicBool,
    /// The chassis reports its E-stop (a chassis twin of this process).
    pub e_stop: AtomicBool,
}

/// What moves the lock-step world's robot (one per world: its size does
/// not matter).
#[allow(clippy::large_enum_variant)]
enum Body<'a, B: CanBus> {
    /// The chassis twin in this process, on the simulated clock.
    Here(ChassisTwin<B, RobotDrive<'a>>),
    /// The chassis twin process, following the simulated clock.
    Process(ChassisProcess),
}

/// The simulated hardware on the simulated clock.
pub struct LockstepWorld<'a, B: CanBus = MemoryBus> {
    body: Body<'a, B>,
    sbg: SbgTwin,
    ins_out: ByteQueue,
    lidar: OusterTwin,
    field: HeightField,
    packets: PacketQueue,
    mounting: Transform,
    trace: Trace,
    next_sweep_ns: u64,
    /// The next packet of the sweep to cast and send.
    next_packet: u64,
    frame_id: u16,
    /// Every base sample, one per step (the driven trajectory).
    pub driven: Vec<BaseSample>,
    pub faults: Arc<Faults>,
}

/// The firmware's ends of the lock-step world's links.
pub struct LockstepLinks<B = MemoryBus> {
    pub can: B,
    pub lidar: PacketQueue,
    pub ins: ByteQueue,
}

impl<'a> LockstepWorld<'a> {
    /// The robot at `start` on `truth`, its noise from `seed`, the chassis
    /// on an in-memory CAN bus.
    pub fn new(
        truth: &'a Grid<f64>,
        config: &Config,
        meta: Metadata,
        start: Pose,
        seed: u64,
    ) -> Result<(Self, LockstepLinks)> {
        let bus = MemoryBus::new();
        let twin_end = bus.endpoint();
        Self::on_bus(truth, config, meta, start, seed, (twin_end, bus))
    }
}

impl<'a, B: CanBus> LockstepWorld<'a, B> {
    /// [`new`](LockstepWorld::new) with the chassis twin on the first bus
    /// and the firmware's end the second (two sockets of a real interface).
    pub fn on_bus(
        truth: &'a Grid<f64>,
        config: &Config,
        meta: Metadata,
        start: Pose,
        seed: u64,
        (twin_bus, bus): (B, B),
    ) -> Result<(Self, LockstepLinks<B>)> {
        let robot = SimRobot::new(truth, config, start, seed)
            .map_err(|e| anyhow!("the simulated robot cannot start at {start:?}: {e}"))?;
        let chassis =
            ChassisTwin::with_drive(twin_bus, RobotDrive::new(robot), chassis_params(config));
        Self::assemble(truth, config, meta, seed, Body::Here(chassis), bus)
    }

    /// The lock-step world whose robot the chassis twin process `chassis`
    /// moves, stepping to the simulated clock (whose 0 the caller gives
    /// [`start_clock`](Self::start_clock)) at every step, the firmware's end
    /// on `bus`.
    pub fn with_chassis_process(
        truth: &'a Grid<f64>,
        config: &Config,
        meta: Metadata,
        seed: u64,
        chassis: ChassisProcess,
        bus: B,
    ) -> Result<(Self, LockstepLinks<B>)> {
        Self::assemble(truth, config, meta, seed, Body::Process(chassis), bus)
    }

    fn assemble(
        truth: &'a Grid<f64>,
        config: &Config,
        meta: Metadata,
        seed: u64,
        body: Body<'a, B>,
        bus: B,
    ) -> Result<(Self, LockstepLinks<B>)> {
        let (lidar, ins) = (PacketQueue::default(), ByteQueue::default());
        let twin = OusterTwin::new(
            meta,
            TwinConfig {
                seed,
                range_noise_m: 0.01,
                ..TwinConfig::default()
            },
        );
        let m = &config.mapping;
        let first = match &body {
            Body::Here(c) => BaseSample::of(c.drive().robot(), 0),
            Body::Process(p) => p.first,
        };
        let mut world = Self {
            body,
            sbg: SbgTwin::new(SIM_DATUM, 10),
            ins_out: ins.clone(),
            lidar: twin,
            field: height_field(truth)?,
            packets: lidar.clone(),
            mounting: Transform::from_rpy(m.sensor_position_m, m.sensor_rpy_rad),
            trace: Trace::default(),
            next_sweep_ns: 0,
            next_packet: 0,
            frame_id: 0,
            driven: Vec::new(),
            faults: Arc::default(),
        };
        world.trace.push(first);
        Ok((
            world,
            LockstepLinks {
                can: bus,
                lidar,
                ins,
            },
        ))
    }

    /// The robot's base at the last step.
    pub fn base(&self) -> Option<&BaseSample> {
        self.driven.last()
    }

    /// Why the simulated robot stopped (tip-over, strike…), if it did.
    pub fn failure(&self) -> Option<String> {
        match &self.body {
            Body::Here(c) => c.drive().failure().map(|f| f.to_string()),
            Body::Process(p) => p.failure.clone(),
        }
    }

    /// Put the simulated clock's time 0 at `epoch_ns` on the monotonic
    /// clock, where the caller's steps start to keep to the wall clock
    /// (only a chassis twin process needs it: the clock it follows is on
    /// the monotonic clock's scale, and its bases are re-stamped back onto
    /// the simulated clock).
    pub fn start_clock(&mut self, epoch_ns: u64) {
        if let Body::Process(p) = &mut self.body {
            p.epoch_ns = epoch_ns;
        }
    }

    /// The time (monotonic ns) of the chassis twin process's newest base:
    /// the simulated clock's time it stepped to while it follows it.
    pub fn twin_stamp_ns(&self) -> Option<u64> {
        match &self.body {
            Body::Here(_) => None,
            Body::Process(p) => Some(p.heard.stamp_ns),
        }
    }

    /// Whether a chassis twin process moves the robot (this process cannot
    /// press its E-stop).
    pub fn chassis_process(&self) -> bool {
        matches!(self.body, Body::Process(_))
    }

    /// Advance to `now_ns`: the chassis takes the commands written since
    /// the last step and moves the robot (or the chassis twin process's
    /// base is heard); the INS reports the pose; a LiDAR sweep that ended
    /// is cast and its packets sent.
    pub fn step(&mut self, now_ns: u64) -> Result<()> {
        let f = &self.faults;
        let base = match &mut self.body {
            Body::Here(chassis) => {
                chassis.set_e_stop(f.e_stop.load(Ordering::Relaxed));
                // A bus fault (bus-off) fails the twin's frames too: the
                // chassis carries on, as the real one does, and says so.
                if let Err(e) = chassis.step(now_ns as f64 * 1e-9, Duration::ZERO) {
                    log::debug!("the chassis twin: {e}");
                }
                let base = BaseSample::of(chassis.drive().robot(), now_ns);
                self.trace.push(base);
                base
            }
            Body::Process(p) => {
                p.follow(now_ns, &mut self.trace)?;
                self.trace.at(now_ns).unwrap_or(p.first)
            }
        };
        self.driven.push(base);
        if !f.ins_silent.load(Ordering::Relaxed) {
            let pose = TwinPose {
                t_s: now_ns as f64 * 1e-9,
                position_m: base.position_m,
                rpy_rad: base.rpy_rad,
            };
            self.sbg
                .write_pose(&pose, &mut self.ins_out)
                .context("the INS twin")?;
        }
        // As the sensor measures: each packet's columns are cast, and the
        // packet sent, at the step that reaches its last column's time
        // (the work spread over the sweep, as the real sensor's is).
        let period = self.lidar.frame_period_ns();
        let meta = self.lidar.metadata();
        let (cols, per) = (meta.columns_per_frame, meta.columns_per_packet.max(1));
        let n = (cols / per) as u64;
        loop {
            let p = self.next_packet;
            let last_column = (p + 1) * per as u64 - 1;
            let due = self.next_sweep_ns + period * last_column / cols as u64;
            if due > now_ns {
                break;
            }
            if p == 0 {
                self.frame_id = self.frame_id.wrapping_add(1);
                self.lidar.begin_frame(self.frame_id);
            }
            if !f.lidar_silent.load(Ordering::Relaxed) {
                let (trace, mounting) = (&self.trace, self.mounting);
                let columns = p as usize * per..(p as usize + 1) * per;
                self.lidar
                    .cast_columns(&self.field, self.next_sweep_ns, columns, &mut |t| {
                        trace
                            .at(t)
                            .map_or(Transform::IDENTITY, |b| b.transform())
                            .compose(&mounting)
                    });
                self.packets
                    .push(self.lidar.packet(self.frame_id, p as usize));
            }
            self.next_packet += 1;
            if self.next_packet == n {
                self.next_packet = 0;
                self.next_sweep_ns += period;
            }
        }
        Ok(())
    }
}

/// The simulated hardware in real time, each twin in a thread of its own:
/// the chassis on an in-memory CAN bus (or a real interface), the INS on a
/// pseudo-terminal, the LiDAR on loopback UDP.
pub struct RealtimeWorld {
    pub trace: Arc<Mutex<Trace>>,
    pub driven: Arc<Mutex<Vec<BaseSample>>>,
    pub failure: Arc<Mutex<Option<Failure>>>,
    pub faults: Arc<Faults>,
    pub stop: Arc<AtomicBool>,
    /// The pseudo-terminal the INS driver opens.
    pub ins_path: String,
    /// Where the LiDAR driver listens.
    pub lidar_addr: SocketAddr,
    pty: Mutex<Option<ridgeline_hal::stream::PtyPair>>,
    lidar_socket: UdpSocket,
}

impl RealtimeWorld {
    /// The links: a pty for the INS and a UDP port for the LiDAR (bound by
    /// the caller's driver at `lidar_addr`, taken from a socket bound here
    /// to find a free port).
    pub fn new(lidar_listen: &UdpSocket) -> Result<Self> {
        let pty = ridgeline_hal::stream::PtyPair::new()?;
        Ok(Self {
            trace: Arc::default(),
            driven: Arc::default(),
            failure: Arc::default(),
            faults: Arc::default(),
            stop: Arc::default(),
            ins_path: pty.path().to_string(),
            lidar_addr: lidar_listen.local_addr()?,
            pty: Mutex::new(Some(pty)),
            lidar_socket: UdpSocket::bind("127.0.0.1:0")
                .context("a UDP socket for the LiDAR twin")?,
        })
    }

    /// Run the twins in `scope` until [`stop`](Self::stop) is set: the
    /// chassis on `bus` (stepped every 5 ms), the INS at 100 Hz, the LiDAR
    /// at its rate, all on the monotonic clock as the firmware is.
    #[allow(clippy::too_many_arguments)]
    pub fn spawn<'scope, 'env, B: CanBus + Send + 'env>(
        &'env self,
        scope: &'scope std::thread::Scope<'scope, 'env>,
        truth: &'env Grid<f64>,
        config: &'env Config,
        meta: Metadata,
        start: Pose,
        seed: u64,
        bus: B,
    ) -> Result<()> {
        let robot = SimRobot::new(truth, config, start, seed)
            .map_err(|e| anyhow!("the simulated robot cannot start at {start:?}: {e}"))?;
        let now = crate::runtime::clock::monotonic_ns;
        self.trace
            .lock()
            .expect("fresh")
            .push(BaseSample::of(&robot, now()));
        let mut chassis =
            ChassisTwin::with_drive(bus, RobotDrive::new(robot), chassis_params(config));
        let field = height_field(truth)?;
        let mounting = Transform::from_rpy(
            config.mapping.sensor_position_m,
            config.mapping.sensor_rpy_rad,
        );
        let mut device = self
            .pty
            .lock()
            .expect("fresh")
            .as_ref()
            .map(|p| p.device.try_clone_native())
            .context("the twins were spawned before")?
            .context("cannot clone the pseudo-terminal")?;
        std::thread::Builder::new()
            .name("sim-chassis".into())
            .spawn_scoped(scope, move || {
                let report = |base: BaseSample, chassis: &RealtimeChassis<'_, B>| {
                    if let Ok(mut tr) = self.trace.lock() {
                        tr.push(base);
                    }
                    if let Ok(mut d) = self.driven.lock() {
                        d.push(base);
                    }
                    if let Some(f) = chassis.drive().failure()
                        && let Ok(mut slot) = self.failure.lock()
                    {
                        *slot = Some(f);
                    }
                    Ok(())
                };
                let e_stop = &self.faults.e_stop;
                if let Err(e) =
                    chassis_rounds(&mut chassis, &self.stop, e_stop, &mut real_time, report)
                {
                    log::error!("the chassis twin stopped: {e:#}");
                }
            })?;
        std::thread::Builder::new()
            .name("sim-ins".into())
            .spawn_scoped(scope, move || {
                let mut twin = SbgTwin::new(SIM_DATUM, 10);
                let period = Duration::from_millis(10);
                let mut due = Instant::now();
                while !self.stop.load(Ordering::Relaxed) {
                    due += period;
                    let wait = due.saturating_duration_since(Instant::now());
                    std::thread::sleep(wait);
                    if self.faults.ins_silent.load(Ordering::Relaxed) {
                        continue;
                    }
                    // The pose now, on the INS's own clock, as the device
                    // reports it (the chassis's last sample, moved on by its
                    // speed to the time of writing).
                    let t_ns = now();
                    let Some(b) = self.trace.lock().ok().and_then(|t| t.at(t_ns)) else {
                        continue;
                    };
                    let pose = TwinPose {
                        t_s: b.t_ns as f64 * 1e-9,
                        position_m: b.position_m,
                        rpy_rad: b.rpy_rad,
                    };
                    if let Err(e) = twin
                        .write_pose(&pose, &mut device)
                        .and_then(|()| device.flush())
                    {
                        log::warn!("the INS twin: {e}");
                        return;
                    }
                }
            })?;
        let dest = self.lidar_addr;
        let (meta_cols, meta_per) = (meta.columns_per_frame, meta.columns_per_packet);
        std::thread::Builder::new()
            .name("sim-lidar".into())
            .spawn_scoped(scope, move || {
                let mut twin = OusterTwin::new(
                    meta,
                    TwinConfig {
                        seed,
                        range_noise_m: 0.01,
                        ..TwinConfig::default()
                    },
                );
                let trace = &self.trace;
                let mut sensor_at = |t: u64| {
                    trace
                        .lock()
                        .ok()
                        .and_then(|tr| tr.at(t))
                        .map_or(Transform::IDENTITY, |b| b.transform())
                        .compose(&mounting)
                };
                // As the sensor measures: each packet's columns are cast
                // just before it leaves, from the robot's pose then, and it
                // leaves when its last column is measured. A LiDAR fault
                // silences it.
                let (cols, per) = (meta_cols, meta_per);
                let n = (cols / per.max(1)) as u64;
                let period_ns = twin.frame_period_ns();
                let t0 = now();
                let mut k = 0u64;
                while !self.stop.load(Ordering::Relaxed) {
                    let id = k as u16;
                    let frame_t0 = t0 + k * period_ns;
                    twin.begin_frame(id);
                    for p in 0..n {
                        crate::runtime::clock::sleep_until_ns(frame_t0 + (p + 1) * period_ns / n);
                        let columns = p as usize * per..(p as usize + 1) * per;
                        twin.cast_columns(&field, frame_t0, columns, &mut sensor_at);
                        if self.faults.lidar_silent.load(Ordering::Relaxed) {
                            continue;
                        }
                        if let Err(e) = self.lidar_socket.send_to(twin.packet(id, p as usize), dest)
                        {
                            log::warn!("the LiDAR twin: {e}");
                            return;
                        }
                    }
                    k += 1;
                }
            })?;
        Ok(())
    }
}

/// The chassis twin driving the simulated robot.
type RealtimeChassis<'a, B> = ChassisTwin<B, RobotDrive<'a>>;

/// One round of the chassis twin in real time: at least every 5 ms, and at
/// once when a frame comes.
const CHASSIS_ROUND: Duration = Duration::from_millis(5);

/// When the chassis twin's next round is: at a time (ns, monotonic), with
/// how long it may wait there for a frame; or not yet.
type NextRound<'n> = &'n mut dyn FnMut() -> Result<Option<(u64, Duration)>>;

/// The real-time rounds of the chassis twin (the real-time world's
/// thread and the chassis twin process): each round takes the frames that
/// came, moves the robot to the round's time (`next`'s), answers, and gives
/// `report` the base stamped with that time. A failing bus is said once a
/// second (the chassis carries on, as the real one does); an interface that
/// is gone ends it.
fn chassis_rounds<B: CanBus>(
    chassis: &mut RealtimeChassis<'_, B>,
    stop: &AtomicBool,
    e_stop: &AtomicBool,
    next: NextRound<'_>,
    mut report: impl FnMut(BaseSample, &RealtimeChassis<'_, B>) -> Result<()>,
) -> Result<()> {
    let (mut failing, mut said_ns) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        chassis.set_e_stop(e_stop.load(Ordering::Relaxed));
        // None: nothing to do yet (`next` waited for it).
        let Some((now, wait)) = next()? else {
            continue;
        };
        match chassis.step(now as f64 * 1e-9, wait) {
            Ok(()) => failing = 0,
            Err(e) if e.kind() == CanErrorKind::NoDevice => {
                bail!("the chassis twin's CAN interface is gone: {e}")
            }
            Err(e) => {
                failing += 1;
                let wall = monotonic_ns();
                if wall.saturating_sub(said_ns) >= 1_000_000_000 {
                    log::warn!("the chassis twin: {e} ({failing} rounds in a row)");
                    said_ns = wall;
                }
                // No spinning on a bus that fails at once.
                std::thread::sleep(CHASSIS_ROUND);
            }
        }
        report(BaseSample::of(chassis.drive().robot(), now), chassis)?;
    }
    Ok(())
}

/// Rounds on the wall clock.
fn real_time() -> Result<Option<(u64, Duration)>> {
    Ok(Some((monotonic_ns(), CHASSIS_ROUND)))
}

/// How long a chassis twin process that follows the firmware's clock
/// waits for its next time, and the firmware for the twin's base of that
/// time, before they look again (each wakes at once on the other's event).
const FOLLOW_WAIT: Duration = Duration::from_millis(20);

/// Silence of the firmware's clock after which the chassis twin process
/// runs on the wall clock again (catching up in rounds from the last time
/// it followed): a little longer than the protocol's 500 ms command
/// timeout, so a firmware that ended or stalled that long finds the chassis
/// stopped by its timeout 500 ms after its last command, as the real one
/// would be.
const FOLLOW_SILENCE_NS: u64 = 600_000_000;

/// The time of the chassis twin process's rounds: the lock-step firmware's
/// clock while it publishes one ([`SimClock`]), one round per time it steps
/// to; the wall clock before and after. Never backwards.
struct FollowClock {
    subscriber: Subscriber<Ipc, SimClock, ()>,
    /// Wakes when the firmware publishes its clock.
    listener: Listener<Ipc>,
    /// The newest clock heard: its run and sequence number, its time, and
    /// when it came (wall, ns); and whether a round has stepped to it.
    run: u64,
    seq: u64,
    t_ns: u64,
    heard_ns: u64,
    taken: bool,
    /// The last round's time.
    last_ns: u64,
}

impl FollowClock {
    /// A round on the wall clock; one that fell behind it (after a
    /// firmware's clock fell silent) catches up in rounds of
    /// [`CHASSIS_ROUND`], taking the frames queued at the first, so the
    /// chassis's command timeout stops the robot 500 ms after the last
    /// command, as it would have on the wall clock.
    fn wall_round(&self) -> (u64, Duration) {
        let now = monotonic_ns();
        let round = CHASSIS_ROUND.as_nanos() as u64;
        if self.last_ns == 0 || now <= self.last_ns + round {
            (now, CHASSIS_ROUND)
        } else {
            (self.last_ns + round, Duration::ZERO)
        }
    }

    /// The next round's time: waits up to [`FOLLOW_WAIT`] for the
    /// firmware's next time while following it.
    fn next(&mut self) -> Result<Option<(u64, Duration)>> {
        let round = self.take()?;
        if round.is_some() || !bus::wait(&self.listener, FOLLOW_WAIT)? {
            return Ok(round);
        }
        self.take()
    }

    fn take(&mut self) -> Result<Option<(u64, Duration)>> {
        while let Some(m) = self
            .subscriber
            .receive()
            .map_err(|e| anyhow!("cannot receive the firmware's clock: {e:?}"))?
        {
            if m.run != self.run || m.seq > self.seq {
                (self.run, self.seq, self.t_ns, self.taken) = (m.run, m.seq, m.now_ns, false);
                self.heard_ns = monotonic_ns();
            }
        }
        let following =
            self.seq > 0 && monotonic_ns().saturating_sub(self.heard_ns) < FOLLOW_SILENCE_NS;
        let round = if !following {
            Some(self.wall_round())
        } else if self.taken {
            None
        } else {
            self.taken = true;
            // Frames sent before the clock was published are queued
            // already: none to wait for.
            Some((self.t_ns, Duration::ZERO))
        };
        Ok(round.map(|(t, wait)| {
            self.last_ns = self.last_ns.max(t);
            (self.last_ns, wait)
        }))
    }
}

/// The letter of a scenario, as [`SimBase::scenario`] carries it.
fn scenario_letter(s: ScenarioName) -> u8 {
    match s {
        ScenarioName::A => b'A',
        ScenarioName::B => b'B',
        ScenarioName::C => b'C',
    }
}

/// The node name of the chassis twin process (one per bus domain).
pub const CHASSIS_NODE: &str = "sim-chassis";

/// `ridgeline chassis-twin`: the chassis twin as a process of its own on a
/// CAN interface. It takes the firmware's commands, drives the simulated
/// robot over a scenario's true surface (following the lock-step
/// firmware's clock while one publishes it, else in real time), answers with the
/// chassis's frames, and publishes the robot's base on
/// `ridgeline/sim/base` for the firmware's simulated INS and LiDAR.
pub struct ChassisTwinProcess<'a, B: CanBus> {
    chassis: ChassisTwin<B, RobotDrive<'a>>,
    publisher: Publisher<Ipc, SimBase, ()>,
    /// Wakes a firmware waiting for the base.
    published: Notifier<Ipc>,
    clock: FollowClock,
    _node: Node<Ipc>,
    scenario: u8,
    seed: u64,
    seq: u64,
}

/// What a chassis twin process did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChassisTwinSummary {
    /// Motion commands taken.
    pub commands: u64,
    /// Distance driven (m).
    pub driven_m: f64,
    /// Times the protocol's 500 ms command timeout stopped the chassis.
    pub timeouts: u64,
    /// Why the robot stopped, if it did.
    pub failure: Option<String>,
}

impl<'a, B: CanBus> ChassisTwinProcess<'a, B> {
    /// The robot of `scenario` (seed `seed`) at `start` on `truth`, its
    /// chassis on `bus`, publishing in `domain` (a second one there is
    /// refused: two robots' bases would mix).
    pub fn new(
        truth: &'a Grid<f64>,
        config: &Config,
        (scenario, seed): (ScenarioName, u64),
        start: Pose,
        bus: B,
        domain: &Domain,
    ) -> Result<Self> {
        let others = domain.live_nodes(CHASSIS_NODE)?;
        if others > 0 {
            bail!(
                "a chassis twin is already running on the bus {:?}: end it first, or give this one \
                 another [runtime] bus_prefix",
                domain.prefix
            );
        }
        let robot = SimRobot::new(truth, config, start, seed)
            .map_err(|e| anyhow!("the simulated robot cannot start at {start:?}: {e}"))?;
        let chassis = ChassisTwin::with_drive(bus, RobotDrive::new(robot), chassis_params(config));
        let (node, _) = bus::node::<Ipc>(CHASSIS_NODE, domain)?;
        let publisher = bus::publisher::<_, SimBase>(&node, topic::SIM_BASE)?;
        let published = bus::notifier(&node, topic::SIM_BASE)?;
        let clock = FollowClock {
            subscriber: bus::subscriber::<_, SimClock>(&node, topic::SIM_CLOCK)?,
            listener: bus::listener(&node, topic::SIM_CLOCK)?,
            run: 0,
            seq: 0,
            t_ns: 0,
            heard_ns: 0,
            taken: true,
            last_ns: 0,
        };
        Ok(Self {
            chassis,
            publisher,
            published,
            clock,
            _node: node,
            scenario: scenario_letter(scenario),
            seed,
            seq: 0,
        })
    }

    /// Run until `stop` is set (rounds as [`chassis_rounds`]'s, on the
    /// lock-step firmware's clock while it publishes one, else on the wall
    /// clock), publishing the base of every round.
    pub fn serve(&mut self, stop: &AtomicBool) -> Result<ChassisTwinSummary> {
        let mut driven_m = 0.0;
        let mut last = self.chassis.drive().robot().state().pose;
        let (publisher, seq, published) = (&self.publisher, &mut self.seq, &self.published);
        let (scenario, seed) = (self.scenario, self.seed);
        let no_e_stop = AtomicBool::new(false);
        let clock = &mut self.clock;
        let mut next = || clock.next();
        chassis_rounds(
            &mut self.chassis,
            stop,
            &no_e_stop,
            &mut next,
            |base, chassis| {
                let pose = chassis.drive().robot().state().pose;
                driven_m += (pose.x - last.x).hypot(pose.y - last.y);
                last = pose;
                *seq += 1;
                let commands = chassis.counters().commands;
                let failure = chassis.drive().failure().map(|f| f.to_string());
                publish_in_place(publisher, |m: &mut SimBase| {
                    *m = SimBase {
                        seq: *seq,
                        stamp_ns: base.t_ns,
                        position_m: base.position_m,
                        rpy_rad: base.rpy_rad,
                        v_m_s: base.v,
                        omega_rad_s: base.omega,
                        scenario,
                        seed,
                        commands,
                        ..SimBase::default()
                    };
                    put_text(&mut m.failure, failure.as_deref().unwrap_or(""));
                    Ok::<_, std::convert::Infallible>(())
                })?;
                published
                    .notify()
                    .map(drop)
                    .map_err(|e| anyhow!("cannot notify the base: {e:?}"))
            },
        )?;
        Ok(ChassisTwinSummary {
            commands: self.chassis.counters().commands,
            driven_m,
            timeouts: self.chassis.counters().timeouts,
            failure: self.chassis.drive().failure().map(|f| f.to_string()),
        })
    }
}

/// The chassis twin process as the lock-step world hears it: the bases it
/// publishes, re-stamped onto the simulated clock, whose time 0 is
/// `epoch_ns` on the monotonic clock.
pub struct ChassisProcess {
    subscriber: Subscriber<Ipc, SimBase, ()>,
    /// The simulated clock, which the twin follows, and its event.
    clock: Publisher<Ipc, SimClock, ()>,
    ticked: Notifier<Ipc>,
    clock_seq: u64,
    /// Wakes when the twin publishes a base.
    based: Listener<Ipc>,
    _node: Node<Ipc>,
    epoch_ns: u64,
    first: BaseSample,
    /// When the newest base came (ns, monotonic: the wall clock).
    last_heard_ns: u64,
    /// The newest base heard.
    heard: SimBase,
    failure: Option<String>,
}

impl ChassisProcess {
    /// Silence after which the chassis twin process counts as gone (it
    /// publishes every 5 ms, or at every step it follows; user-mode Linux's
    /// one CPU holds a process
    /// back for up to half a second).
    pub const SILENCE_NS: u64 = 1_500_000_000;

    /// Wait up to `wait` to hear the chassis twin process of `domain`, and
    /// check that it simulates `scenario` with `seed` (the world's truth).
    pub fn connect(
        domain: &Domain,
        (scenario, seed): (ScenarioName, u64),
        wait: Duration,
    ) -> Result<Self> {
        let (node, _) = bus::node::<Ipc>("sim-chassis-link", domain)?;
        let subscriber = bus::subscriber::<_, SimBase>(&node, topic::SIM_BASE)?;
        let until = Instant::now() + wait;
        let heard = loop {
            let sample = subscriber
                .receive()
                .map_err(|e| anyhow!("cannot receive the chassis twin's base: {e:?}"))?;
            if let Some(m) = sample {
                break *m.payload();
            }
            if Instant::now() >= until {
                bail!(
                    "no chassis twin process was heard on the bus {:?} within {:.0} s: start \
                     `ridgeline chassis-twin --can IFACE --scenario {scenario:?} --seed {seed}` \
                     (with the same --config) first",
                    domain.prefix,
                    wait.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        if heard.commands > 0 || !heard.failure().is_empty() {
            bail!(
                "the chassis twin process has driven already ({} commands taken{}): restart it, \
                 so that the robot starts where scenario {scenario:?} starts",
                heard.commands,
                if heard.failure().is_empty() {
                    String::new()
                } else {
                    format!("; the robot stopped: {}", heard.failure())
                }
            );
        }
        if heard.scenario != scenario_letter(scenario) || heard.seed != seed {
            bail!(
                "the chassis twin process simulates scenario {} with seed {}, this run scenario \
                 {scenario:?} with seed {seed}: restart it with --scenario {scenario:?} --seed {seed}",
                char::from(heard.scenario),
                heard.seed
            );
        }
        let now = monotonic_ns();
        let first = BaseSample::from_message(&heard, now).with_context(|| {
            format!("the chassis twin process published a base that is not finite: {heard:?}")
        })?;
        let clock = bus::publisher::<_, SimClock>(&node, topic::SIM_CLOCK)?;
        let ticked = bus::notifier(&node, topic::SIM_CLOCK)?;
        let based = bus::listener(&node, topic::SIM_BASE)?;
        Ok(Self {
            subscriber,
            clock,
            ticked,
            clock_seq: 0,
            based,
            _node: node,
            epoch_ns: now,
            first,
            last_heard_ns: now,
            heard,
            failure: None,
        })
    }

    /// Step the chassis twin process to `now_ns` on the simulated clock:
    /// publish the time, then wait for its base of that time (the robot
    /// then moved by the simulated clock, however late either process ran;
    /// a twin that has stopped following, after a silence, answers with a
    /// later one).
    fn follow(&mut self, now_ns: u64, trace: &mut Trace) -> Result<()> {
        let t = self.epoch_ns + now_ns;
        self.clock_seq += 1;
        let seq = self.clock_seq;
        publish_in_place(&self.clock, |m: &mut SimClock| {
            *m = SimClock {
                run: self.epoch_ns,
                seq,
                now_ns: t,
            };
            Ok::<_, std::convert::Infallible>(())
        })?;
        self.ticked
            .notify()
            .map_err(|e| anyhow!("cannot notify the clock: {e:?}"))?;
        loop {
            self.hear(trace)?;
            if self.heard.stamp_ns >= t || self.failure.is_some() {
                return Ok(());
            }
            bus::wait(&self.based, FOLLOW_WAIT)?;
        }
    }

    /// Every base published since the last call, into `trace`.
    fn hear(&mut self, trace: &mut Trace) -> Result<()> {
        while let Some(m) = self
            .subscriber
            .receive()
            .map_err(|e| anyhow!("cannot receive the chassis twin's base: {e:?}"))?
        {
            let (new, old) = (*m.payload(), self.heard);
            if new.seq <= old.seq || (new.scenario, new.seed) != (old.scenario, old.seed) {
                bail!(
                    "the chassis twin process restarted mid-run (its base {} after {}): the \
                     robot's truth jumped; restart both",
                    new.seq,
                    old.seq
                );
            }
            self.heard = new;
            self.last_heard_ns = monotonic_ns();
            let Some(base) = BaseSample::from_message(&m, self.epoch_ns) else {
                bail!(
                    "the chassis twin process published a base that is not finite: {:?}",
                    *m.payload()
                );
            };
            trace.push(base);
            if !m.failure().is_empty() {
                self.failure = Some(m.failure().to_string());
            }
        }
        let silent = monotonic_ns().saturating_sub(self.last_heard_ns);
        if silent > Self::SILENCE_NS {
            bail!(
                "the chassis twin process has not been heard for {:.1} s: it ended or stalled \
                 (the robot's truth is gone; restart both)",
                silent as f64 * 1e-9
            );
        }
        Ok(())
    }
}
