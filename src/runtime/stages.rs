//! The firmware's stages of one process, made in one place from the
//! configuration, the devices and what the run is given, and stepped in
//! the firmware's fixed order on a simulated clock: what lock-step
//! (`run --sim --lockstep`) runs and what the whole graph's replay runs,
//! so a lock-step recording replays through the very same wiring.
//! (The threads' runner makes each stage in its own thread:
//! `run::spawn_firmware`.)

use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use ridgeline_hal::ManualClock;
use ridgeline_hal::agilex::Chassis;
use ridgeline_hal::can::CanBus;
use ridgeline_hal::ouster::Metadata;
use ridgeline_hal::stream::ByteStream;
use ridgeline_hal::tap::Tap;
use ridgeline_hal::udp::DatagramSource;

use crate::config::Config;
use crate::runtime::bus::Domain;
use crate::runtime::control::ControlLoop;
use crate::runtime::pipeline::{
    ControlStage, CostmapUpdater, Health, InsDriver, LidarDriver, PlannerStage, SimClock,
    TickReport,
};

/// The devices the drivers and the control loop read and write.
pub struct Devices<L, I, B> {
    pub lidar: L,
    pub ins: I,
    pub can: B,
}

/// What a run is given besides its configuration and devices.
pub struct Given<'a> {
    /// The reward's θ (None: the geometric cost).
    pub theta: Option<Vec<f64>>,
    pub lidar: &'a Metadata,
    /// The INS's datum (None: its first valid fix).
    pub ins_datum: Option<[f64; 3]>,
}

/// The stages, in the firmware's order.
pub struct Stages<L: DatagramSource, I: ByteStream, B: CanBus> {
    pub lidar: LidarDriver<L>,
    pub ins: InsDriver<I>,
    pub updater: CostmapUpdater,
    pub planner: PlannerStage,
    pub control: ControlStage<B>,
    pub health: Arc<Health>,
}

impl<L: DatagramSource, I: ByteStream, B: CanBus> Stages<L, I, B> {
    /// The stages on `domain`'s bus. The planner has no time limit (a
    /// search ends at its node limit, so its result does not depend on the
    /// machine's speed) and publishes every plan's event; the control loop
    /// records its ticks into `ticks` (the flight recorder's tap, if any).
    pub fn new(
        domain: &Domain,
        config: &Config,
        devices: Devices<L, I, B>,
        given: Given<'_>,
        ticks: Option<Tap>,
    ) -> Result<Self> {
        let health = Arc::new(Health::default());
        let lidar = LidarDriver::new(domain, given.lidar.clone(), devices.lidar, health.clone())
            .context("the LiDAR driver")?;
        let ins = InsDriver::new(domain, devices.ins, given.ins_datum, health.clone())
            .context("the INS driver")?;
        let updater =
            CostmapUpdater::new(domain, config, given.theta, given.lidar, health.clone())?;
        let mut planner = PlannerStage::new(
            domain,
            config,
            Box::new(ManualClock::new(Duration::ZERO)),
            health.clone(),
        )
        .context("the planner")?;
        planner.record = true;
        let chassis = Chassis::new(
            devices.can,
            [config.mpc.v_max_m_s, config.mpc.omega_max_rad_s],
        );
        let control_loop =
            ControlLoop::new(config, chassis).map_err(|e| anyhow!("the chassis: {e}"))?;
        let mut control =
            ControlStage::new(domain, control_loop, health.clone()).context("the control loop")?;
        control.record_ticks(ticks);
        Ok(Self {
            lidar,
            ins,
            updater,
            planner,
            control,
            health,
        })
    }

    /// The drivers take what their devices have.
    pub fn poll_drivers(&mut self, clock: &SimClock) -> Result<()> {
        self.lidar.poll(clock, Duration::ZERO)?;
        self.ins.poll(clock, Duration::ZERO)?;
        Ok(())
    }

    /// The stages after the drivers, in order: the updater, the planner,
    /// the control loop's tick.
    pub fn step_after_drivers(&mut self, clock: &SimClock) -> Result<TickReport> {
        self.updater.poll(clock)?;
        self.planner.poll(clock)?;
        self.control.tick(clock)
    }

    /// One round at `clock`'s time: the drivers, then the rest.
    pub fn step(&mut self, clock: &SimClock) -> Result<TickReport> {
        self.poll_drivers(clock)?;
        self.step_after_drivers(clock)
    }
}
