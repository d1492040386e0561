//! A simulated SBG Ellipse: for a trajectory of world poses it writes the
//! sbgECom frames the real INS sends (EKF_NAV, EKF_EULER, STATUS) into any
//! byte sink, a pty in tests, at a configured rate. The inverse of
//! `ins::PoseSource`: world ENU about a datum back to WGS84, world yaw back
//! to NED heading.

use std::io::Write;
use std::time::{Duration, Instant};

use crate::ins::{LocalFrame, ecef};
use crate::sbg::{CLASS_LOG_ECOM_0, LOG_EKF_EULER, LOG_EKF_NAV, LOG_STATUS, encode_frame};

/// One pose of the twin's trajectory (world frame of docs/file-formats.md, conventions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwinPose {
    pub t_s: f64,
    /// East, north, up of the datum (m).
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (rad), world frame.
    pub rpy_rad: [f64; 3],
}

/// The solution status the twin reports: NAV_POSITION with attitude,
/// heading, velocity and position valid.
pub const GOOD_STATUS: u32 = 0x04 | 0xF0;

/// WGS84 latitude, longitude (deg) and height (m) of an ENU point about `frame`'s datum.
pub fn geodetic(frame: &LocalFrame, enu: [f64; 3]) -> [f64; 3] {
    // ENU → ECEF, then iterate latitude (Bowring-free fixed point; converges in a few steps).
    let [lat0, lon0, h0] = frame.datum;
    let (sl, cl) = lat0.to_radians().sin_cos();
    let (so, co) = lon0.to_radians().sin_cos();
    let o = ecef(lat0, lon0, h0);
    let [e, n, u] = enu;
    let x = o[0] - so * e - sl * co * n + cl * co * u;
    let y = o[1] + co * e - sl * so * n + cl * so * u;
    let z = o[2] + cl * n + sl * u;
    const A: f64 = 6_378_137.0;
    const E2: f64 = 6.694_379_990_14e-3;
    let p = x.hypot(y);
    let lon = y.atan2(x);
    let mut lat = z.atan2(p * (1.0 - E2));
    let mut h = 0.0;
    for _ in 0..6 {
        let nn = A / (1.0 - E2 * lat.sin().powi(2)).sqrt();
        h = p / lat.cos() - nn;
        lat = z.atan2(p * (1.0 - E2 * nn / (nn + h)));
    }
    [lat.to_degrees(), lon.to_degrees(), h]
}

/// Writes the frames of a trajectory.
#[derive(Debug)]
pub struct SbgTwin {
    frame: LocalFrame,
    /// Geoid undulation reported (m): altitude above MSL = height − this.
    pub undulation_m: f32,
    scratch: Vec<u8>,
    payload: Vec<u8>,
    status_every: u32,
    count: u32,
}

impl SbgTwin {
    /// A twin whose world frame is about `datum` (deg, deg, ellipsoidal m);
    /// a STATUS frame after every `status_every` poses.
    pub fn new(datum: [f64; 3], status_every: u32) -> Self {
        Self {
            frame: LocalFrame::new(datum[0], datum[1], datum[2]),
            undulation_m: 47.0,
            scratch: Vec::with_capacity(256),
            payload: Vec::with_capacity(128),
            status_every: status_every.max(1),
            count: 0,
        }
    }

    /// The frames of one pose (EKF_EULER then EKF_NAV, and STATUS when
    /// due), into `sink`.
    pub fn write_pose(&mut self, pose: &TwinPose, sink: &mut dyn Write) -> std::io::Result<()> {
        // The INS's µs counter wraps at 2³² (71.6 min), as the device's does.
        let t_us = ((pose.t_s * 1e6) as u64 & u64::from(u32::MAX)) as u32;
        let [roll, pitch, yaw] = pose.rpy_rad;
        // World yaw (CCW from east) to heading (CW from north): the map
        // π/2 − angle is its own inverse. Pitch flips with the y axis.
        let heading = crate::ins::yaw_from_heading(yaw);
        self.scratch.clear();
        let p = &mut self.payload;
        p.clear();
        p.extend_from_slice(&t_us.to_le_bytes());
        for v in [roll, -pitch, heading] {
            p.extend_from_slice(&(v as f32).to_le_bytes());
        }
        for s in [0.002f32, 0.002, 0.005] {
            p.extend_from_slice(&s.to_le_bytes());
        }
        p.extend_from_slice(&GOOD_STATUS.to_le_bytes());
        p.extend_from_slice(&0.0f32.to_le_bytes());
        p.extend_from_slice(&0.0f32.to_le_bytes());
        encode_frame(CLASS_LOG_ECOM_0, LOG_EKF_EULER, p, &mut self.scratch).expect("small payload");
        let [lat, lon, h] = geodetic(&self.frame, pose.position_m);
        p.clear();
        p.extend_from_slice(&t_us.to_le_bytes());
        for v in [0.0f32, 0.0, 0.0, 0.02, 0.02, 0.02] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        p.extend_from_slice(&lat.to_le_bytes());
        p.extend_from_slice(&lon.to_le_bytes());
        p.extend_from_slice(&(h - self.undulation_m as f64).to_le_bytes());
        p.extend_from_slice(&self.undulation_m.to_le_bytes());
        for v in [0.01f32, 0.01, 0.02] {
            p.extend_from_slice(&v.to_le_bytes());
        }
        p.extend_from_slice(&GOOD_STATUS.to_le_bytes());
        encode_frame(CLASS_LOG_ECOM_0, LOG_EKF_NAV, p, &mut self.scratch).expect("small payload");
        self.count += 1;
        if self.count.is_multiple_of(self.status_every) {
            p.clear();
            p.extend_from_slice(&t_us.to_le_bytes());
            p.extend_from_slice(&0x7Fu16.to_le_bytes());
            p.extend_from_slice(&[0; 20]);
            p.push(10);
            encode_frame(CLASS_LOG_ECOM_0, LOG_STATUS, p, &mut self.scratch)
                .expect("small payload");
        }
        sink.write_all(&self.scratch)
    }

    /// Write `count` poses at `rate_hz` in real time: pose `k` is
    /// `pose_at(k / rate)` and leaves at `start + k / rate` (absolute
    /// deadlines: no drift). The sink is flushed after each pose.
    pub fn write_at_rate(
        &mut self,
        rate_hz: f64,
        count: usize,
        mut pose_at: impl FnMut(f64) -> TwinPose,
        sink: &mut dyn Write,
        start: Instant,
    ) -> std::io::Result<()> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("the SBG twin's rate is {rate_hz} Hz: it must be positive"),
            ));
        }
        for k in 0..count {
            let t = k as f64 / rate_hz;
            let due = start + Duration::from_secs_f64(t);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            self.write_pose(&pose_at(t), sink)?;
            sink.flush()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ins::PoseSource;
    use crate::sbg::{Log, SbgReader};
    use crate::stream::MemoryStream;

    #[test]
    fn a_trajectory_round_trips_through_the_bytes_and_the_pose_source() {
        let datum = [48.1, 11.5, 520.0];
        let mut twin = SbgTwin::new(datum, 5);
        let poses: Vec<TwinPose> = (0..50)
            .map(|k| {
                let t = k as f64 * 0.02;
                TwinPose {
                    t_s: t,
                    position_m: [3.0 * t, -1.0 + 2.0 * t, 0.1 * t],
                    rpy_rad: [0.05, -0.1, 2.5 - t],
                }
            })
            .collect();
        let mut bytes = Vec::new();
        for p in &poses {
            twin.write_pose(p, &mut bytes).unwrap();
        }
        let mut reader = SbgReader::new(MemoryStream::new(bytes, 64));
        let mut source = PoseSource::new(Some(datum));
        let mut got = Vec::new();
        let mut statuses = 0;
        while let Ok(log) = reader.next_log(Duration::ZERO) {
            if matches!(log, Log::Status(_)) {
                statuses += 1;
            }
            if let Some(p) = source.take(&log) {
                got.push(p);
            }
        }
        assert_eq!(got.len(), poses.len());
        assert_eq!(statuses, 10);
        for (want, p) in poses.iter().zip(&got) {
            assert!(p.valid);
            for k in 0..3 {
                assert!(
                    (p.position_m[k] - want.position_m[k]).abs() < 1e-3,
                    "{p:?} vs {want:?}"
                );
                assert!(
                    ((p.rpy_rad[k] - want.rpy_rad[k] + 3.0 * std::f64::consts::PI)
                        .rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI)
                        .abs()
                        < 1e-5,
                    "{p:?} vs {want:?}"
                );
            }
        }
    }
}
