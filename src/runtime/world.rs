//! The simulated hardware of `ridgeline run --sim`: the simulated robot on
//! a scenario's true surface behind the chassis twin (CAN), the SBG twin
//! (sbgECom bytes) and the Ouster twin (UDP packets) reporting where it
//! is — the hardware issue's twins, speaking the devices' bytes to the
//! firmware's real drivers.
//!
//! Two forms: [`LockstepWorld`] steps on the simulated clock in the
//! caller's thread, its bytes in in-memory queues; [`RealtimeWorld`] runs
//! the twins in threads of their own in real time, over a pseudo-terminal
//! and loopback UDP.

use std::collections::VecDeque;
use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use ridgeline_hal::agilex_twin::{ChassisTwin, TwinParams};
use ridgeline_hal::can::{CanBus, MemoryBus};
use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::Metadata;
use ridgeline_hal::ouster_twin::{HeightField, OusterTwin, TwinConfig};
use ridgeline_hal::sbg_twin::{SbgTwin, TwinPose};
use ridgeline_hal::stream::{ByteStream, StreamError, StreamErrorKind};
use ridgeline_hal::udp::DatagramSource;

use crate::config::Config;
use crate::mapping::sim::height_field;
use crate::plan::Pose;
use crate::sim::chassis::RobotDrive;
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
}

/// The robot's recent base poses (a few seconds), for the twins.
#[derive(Debug, Default)]
pub struct Trace {
    samples: VecDeque<BaseSample>,
}

impl Trace {
    const KEEP: usize = 2048;

    pub fn push(&mut self, s: BaseSample) {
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
    /// The chassis reports its E-stop.
    pub e_stop: AtomicBool,
}

/// The simulated hardware on the simulated clock.
pub struct LockstepWorld<'a, B: CanBus = MemoryBus> {
    chassis: ChassisTwin<B, RobotDrive<'a>>,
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
        let mut world = Self {
            chassis,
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
        let first = BaseSample::of(world.chassis.drive().robot(), 0);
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

    pub fn robot(&self) -> &SimRobot<'a> {
        self.chassis.drive().robot()
    }

    pub fn failure(&self) -> Option<Failure> {
        self.chassis.drive().failure()
    }

    pub fn chassis(&self) -> &ChassisTwin<B, RobotDrive<'a>> {
        &self.chassis
    }

    /// Advance to `now_ns`: the chassis takes the commands written since
    /// the last step and moves the robot; the INS reports the pose; a
    /// LiDAR sweep that ended is cast and its packets sent.
    pub fn step(&mut self, now_ns: u64) -> Result<()> {
        let f = &self.faults;
        self.chassis.set_e_stop(f.e_stop.load(Ordering::Relaxed));
        // A bus fault (bus-off) fails the twin's frames too: the chassis
        // carries on, as the real one does, and says so.
        if let Err(e) = self.chassis.step(now_ns as f64 * 1e-9, Duration::ZERO) {
            log::debug!("the chassis twin: {e}");
        }
        let base = BaseSample::of(self.chassis.drive().robot(), now_ns);
        self.trace.push(base);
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
                while !self.stop.load(Ordering::Relaxed) {
                    chassis.set_e_stop(self.faults.e_stop.load(Ordering::Relaxed));
                    let t = now();
                    if let Err(e) = chassis.step(t as f64 * 1e-9, Duration::from_millis(5)) {
                        log::warn!("the chassis twin: {e}");
                    }
                    let base = BaseSample::of(chassis.drive().robot(), now());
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
