//! The INS as a pose source: EKF_NAV positions (WGS84 latitude,
//! longitude, height) into a local east-north-up frame about a datum, and
//! EKF_EULER attitude from the INS's NED convention into the world frame
//! of docs/file-formats.md, conventions (x east, y north, z up, yaw counter-clockwise from
//! east; body x forward, y left, z up).

use crate::sbg::{EkfEuler, EkfNav, Log};

/// WGS84 semi-major axis (m) and first eccentricity squared.
const WGS84_A: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// A local ENU frame: the tangent plane at a datum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    /// Datum latitude, longitude (deg) and ellipsoidal height (m).
    pub datum: [f64; 3],
    ecef0: [f64; 3],
    /// sin/cos of the datum's latitude and longitude.
    trig: [f64; 4],
}

/// Earth-centred, earth-fixed coordinates of a WGS84 point (deg, deg, m).
pub fn ecef(lat_deg: f64, lon_deg: f64, height_m: f64) -> [f64; 3] {
    let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
    let n = WGS84_A / (1.0 - WGS84_E2 * lat.sin().powi(2)).sqrt();
    [
        (n + height_m) * lat.cos() * lon.cos(),
        (n + height_m) * lat.cos() * lon.sin(),
        (n * (1.0 - WGS84_E2) + height_m) * lat.sin(),
    ]
}

impl LocalFrame {
    pub fn new(lat_deg: f64, lon_deg: f64, height_m: f64) -> Self {
        let (lat, lon) = (lat_deg.to_radians(), lon_deg.to_radians());
        Self {
            datum: [lat_deg, lon_deg, height_m],
            ecef0: ecef(lat_deg, lon_deg, height_m),
            trig: [lat.sin(), lat.cos(), lon.sin(), lon.cos()],
        }
    }

    /// East, north, up (m) of a WGS84 point relative to the datum (exact:
    /// through ECEF, no flat-earth approximation).
    pub fn to_enu(&self, lat_deg: f64, lon_deg: f64, height_m: f64) -> [f64; 3] {
        let p = ecef(lat_deg, lon_deg, height_m);
        let d = [
            p[0] - self.ecef0[0],
            p[1] - self.ecef0[1],
            p[2] - self.ecef0[2],
        ];
        let [sl, cl, so, co] = self.trig;
        [
            -so * d[0] + co * d[1],
            -sl * co * d[0] - sl * so * d[1] + cl * d[2],
            cl * co * d[0] + cl * so * d[1] + sl * d[2],
        ]
    }
}

/// World yaw (counter-clockwise from east) of an NED heading (clockwise
/// from north), both rad, wrapped into (−π, π].
pub fn yaw_from_heading(heading_rad: f64) -> f64 {
    let y = std::f64::consts::FRAC_PI_2 - heading_rad;
    let w = y.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// A pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InsPose {
    /// The INS's time stamp (µs since its power-up).
    pub time_us: u32,
    /// East, north, up of the datum (m).
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw in the world frame (rad): roll about x forward
    /// (right side down positive), pitch about y left (nose down positive), yaw CCW.
    pub rpy_rad: [f64; 3],
    /// 1σ of east, north, up (m) and of yaw (rad).
    pub position_std_m: [f64; 3],
    pub yaw_std_rad: f64,
    /// Position and heading both valid per the solution status.
    pub valid: bool,
}

/// Builds poses from the INS's logs.
#[derive(Debug, Clone, Default)]
pub struct PoseSource {
    frame: Option<LocalFrame>,
    nav: Option<EkfNav>,
    euler: Option<EkfEuler>,
}

impl PoseSource {
    /// A source whose ENU frame is about `datum` (deg, deg, ellipsoidal
    /// height m), or about the first valid fix if `None`.
    pub fn new(datum: Option<[f64; 3]>) -> Self {
        Self {
            frame: datum.map(|[a, b, h]| LocalFrame::new(a, b, h)),
            nav: None,
            euler: None,
        }
    }

    pub fn frame(&self) -> Option<&LocalFrame> {
        self.frame.as_ref()
    }

    /// Take a log; returns the pose when it completes one (an EKF_NAV,
    /// with the latest EKF_EULER).
    pub fn take(&mut self, log: &Log) -> Option<InsPose> {
        match log {
            Log::EkfEuler(e) => {
                self.euler = Some(*e);
                None
            }
            Log::EkfNav(n) => {
                self.nav = Some(*n);
                self.pose()
            }
            _ => None,
        }
    }

    /// The pose from the latest position and attitude; `None` before both
    /// came, or before a datum exists (the first valid fix makes it).
    pub fn pose(&mut self) -> Option<InsPose> {
        let (n, e) = (self.nav?, self.euler?);
        let height = n.altitude_m + n.undulation_m as f64;
        let position_ok = n.status.position_valid()
            && n.lat_deg.is_finite()
            && n.lon_deg.is_finite()
            && height.is_finite();
        if self.frame.is_none() && position_ok {
            self.frame = Some(LocalFrame::new(n.lat_deg, n.lon_deg, height));
        }
        let frame = self.frame?;
        let position_m = frame.to_enu(n.lat_deg, n.lon_deg, height);
        let [roll, pitch, heading] = e.rpy_rad.map(f64::from);
        let std = n.position_std_m.map(f64::from);
        Some(InsPose {
            time_us: n.time_us,
            position_m,
            // NED body axes (forward, right, down) to (forward, left, up):
            // roll keeps its sign, pitch and yaw rate flip.
            rpy_rad: [roll, -pitch, yaw_from_heading(heading)],
            position_std_m: [std[1], std[0], std[2]],
            yaw_std_rad: e.rpy_std_rad[2] as f64,
            valid: position_ok
                && e.status.heading_valid()
                && e.status.attitude_valid()
                && position_m.iter().all(|v| v.is_finite()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sbg::SolutionStatus;

    #[test]
    fn enu_of_known_offsets() {
        let f = LocalFrame::new(48.0, 11.0, 500.0);
        let [e, n, u] = f.to_enu(48.0, 11.0, 500.0);
        assert!(e.abs() < 1e-6 && n.abs() < 1e-6 && u.abs() < 1e-6);
        // 0.001° of latitude ≈ 111.2 m north at 48°; of longitude ≈ 74.6 m east.
        let [e, n, _] = f.to_enu(48.001, 11.0, 500.0);
        assert!(e.abs() < 1e-3 && (n - 111.2).abs() < 0.2, "{e} {n}");
        let [e, n, u] = f.to_enu(48.0, 11.001, 500.0);
        assert!((e - 74.6).abs() < 0.2 && n.abs() < 0.01, "{e} {n}");
        assert!(
            u.abs() < 0.001,
            "curvature over 75 m is below a millimetre: {u}"
        );
        let [_, _, u] = f.to_enu(48.0, 11.0, 510.0);
        assert!((u - 10.0).abs() < 1e-6);
    }

    #[test]
    fn headings_become_counter_clockwise_yaw_from_east() {
        use std::f64::consts::{FRAC_PI_2, PI};
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(yaw_from_heading(0.0), FRAC_PI_2), "north");
        assert!(close(yaw_from_heading(FRAC_PI_2), 0.0), "east");
        assert!(close(yaw_from_heading(PI), -FRAC_PI_2), "south");
        assert!(close(yaw_from_heading(-FRAC_PI_2).abs(), PI), "west");
    }

    #[test]
    fn the_first_valid_fix_is_the_datum_and_validity_follows_the_status() {
        let nav = |lat: f64, status: u32| EkfNav {
            time_us: 1,
            velocity_ned_m_s: [0.0; 3],
            velocity_std_m_s: [0.1; 3],
            lat_deg: lat,
            lon_deg: 11.0,
            altitude_m: 500.0,
            undulation_m: 47.0,
            position_std_m: [0.02, 0.03, 0.05],
            status: SolutionStatus(status),
        };
        let euler = EkfEuler {
            time_us: 1,
            rpy_rad: [0.1, 0.2, std::f32::consts::FRAC_PI_2],
            rpy_std_rad: [0.01, 0.01, 0.02],
            status: SolutionStatus(0xF4),
            mag_decl_incl_rad: None,
        };
        let mut s = PoseSource::new(None);
        assert_eq!(
            s.take(&Log::EkfNav(nav(48.0, 0xF4))),
            None,
            "no attitude yet"
        );
        s.take(&Log::EkfEuler(euler));
        // An invalid fix makes no datum.
        let mut early = PoseSource::new(None);
        early.take(&Log::EkfEuler(euler));
        assert_eq!(early.take(&Log::EkfNav(nav(48.0, 0x04))), None);
        let p = s.take(&Log::EkfNav(nav(48.0, 0xF4))).unwrap();
        assert!(p.valid && p.position_m.iter().all(|v| v.abs() < 1e-6));
        assert!((p.rpy_rad[2]).abs() < 1e-6, "heading east is yaw 0");
        assert!(
            (p.rpy_rad[1] + 0.2).abs() < 1e-6,
            "nose up in NED is negative pitch about y left"
        );
        assert_eq!(s.frame().unwrap().datum, [48.0, 11.0, 547.0]);
        let p = s.take(&Log::EkfNav(nav(48.001, 0x74))).unwrap();
        assert!((p.position_m[1] - 111.2).abs() < 0.2);
        assert!(!p.valid, "position not valid (bit 7 clear)");
    }
}
