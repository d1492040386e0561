//! The chassis twin's drive in the firmware's simulation: the simulated
//! robot on the DEM (the tracking issue's plant) answers the wheel
//! commands that arrive as CAN frames, so the firmware's MPC, its CAN
//! driver and the twin's bytes are all in the loop.

use ridgeline_hal::agilex_twin::Drive;

use crate::sim::robot::{Failure, SimRobot};

/// The simulated robot as the chassis twin's [`Drive`]. A failure (a
/// strike, a tip-over, the map's edge) stops it where it happened: it is
/// kept for the caller, and the wheels report zero from then on.
pub struct RobotDrive<'a> {
    robot: SimRobot<'a>,
    failure: Option<Failure>,
}

impl<'a> RobotDrive<'a> {
    pub fn new(robot: SimRobot<'a>) -> Self {
        Self {
            robot,
            failure: None,
        }
    }

    pub fn robot(&self) -> &SimRobot<'a> {
        &self.robot
    }

    /// What ended the drive, if something did.
    pub fn failure(&self) -> Option<Failure> {
        self.failure
    }
}

impl Drive for RobotDrive<'_> {
    fn advance(&mut self, target: [f64; 2], dt_s: f64) -> [f64; 2] {
        if self.failure.is_some() {
            return [0.0; 2];
        }
        match self.robot.step(target, dt_s) {
            Ok(()) => {
                let s = self.robot.state();
                [s.v, s.omega]
            }
            Err(failure) => {
                log::warn!("the simulated robot stopped: {failure}");
                self.failure = Some(failure);
                [0.0; 2]
            }
        }
    }
}
