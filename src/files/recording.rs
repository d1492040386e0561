//! Recording a demonstration into a set (docs/file-formats.md) so that a crash or
//! a power loss never leaves a file `train` would read as valid:
//!
//! 1. **begin**: `meta.json` (written atomically) lists the recording as
//!    incomplete before any pose is written; the poses go to
//!    `demo-NNN.csv.part`, flushed every second (fsynced at the end).
//! 2. **finish**: the `.part` file is fsynced and linked as `demo-NNN.csv`
//!    (never over another file), the `.part` removed;
//!    the set's DEM and this drive's are merged into a new `dem-NNN.npy`
//!    (fsynced); then `meta.json` is replaced atomically, listing the
//!    recording complete and naming the new DEM — the one step that
//!    commits. The old DEM is removed after.
//!
//! Killed anywhere, the set reads as before or as after, and an
//! interrupted recording stays listed in `incomplete` with its poses (in
//! `.part`, or in `demo-NNN.csv` if it was killed after the link; `train`
//! reads only what the meta lists complete).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::dem::{DemError, GeometryOverride, load_dem, save_grid_npy, sidecar_path};
use super::demo::{DemoFileError, SetMeta, demo_file_name, read_demo_csv};
use super::{sync_dir, sync_file};
use crate::config::RobotConfig;
use crate::domain::Region;
use crate::mapping::drive::{DriveDemError, merge};
use crate::terrain::Grid;

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("{path}: {cause} (set [recording] folder to a folder this user may write)")]
    Io { path: String, cause: std::io::Error },
    #[error(
        "{0}: its meta.json is not a demonstration set's ({1}): move it away or record into another set"
    )]
    BadSet(String, String),
    #[error(
        "{set}: its world frame is at datum {theirs:?}, this robot's at {ours:?}: record into another set"
    )]
    OtherDatum {
        set: String,
        theirs: Option<[f64; 3]>,
        ours: Option<[f64; 3]>,
    },
    #[error("{0:?} is not a set name: letters, digits, '-' and '_' only")]
    BadName(String),
    #[error("the recording has {0} pose(s); a demonstration needs at least 2 (it was dropped)")]
    TooShort(usize),
    #[error(
        "no elevation map was seen during the recording: it stays incomplete (is the LiDAR running?)"
    )]
    NoDem,
    #[error(transparent)]
    Dem(#[from] DemError),
    #[error(transparent)]
    Demo(#[from] DemoFileError),
    #[error("the set's DEM and the drive's: {0}")]
    Merge(#[from] DriveDemError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |cause| RecordError::Io {
        path: path.display().to_string(),
        cause,
    }
}

/// Check a set's name: a plain folder name ([`crate::config::valid_set_name`]).
pub fn check_set_name(name: &str) -> Result<(), RecordError> {
    crate::config::valid_set_name(name)
        .then_some(())
        .ok_or_else(|| RecordError::BadName(name.into()))
}

/// The set at `dir`: its meta, or a new one's.
fn open_set(
    dir: &Path,
    datum: Option<[f64; 3]>,
    robot: &RobotConfig,
) -> Result<SetMeta, RecordError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let meta_path = dir.join("meta.json");
    if !meta_path.exists() {
        let nowhere = Region {
            center_m: [0.0, 0.0],
            radius_m: 0.0,
        };
        return Ok(SetMeta {
            scenario: None,
            seed: None,
            dem: String::new(),
            demos: Vec::new(),
            robot: robot.clone(),
            start_region: nowhere,
            goal_region: nowhere,
            incomplete: Vec::new(),
            datum,
        });
    }
    let meta = SetMeta::load(&meta_path)
        .map_err(|e| RecordError::BadSet(dir.display().to_string(), e.to_string()))?;
    let same = match (meta.datum, datum) {
        (Some(a), Some(b)) => a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9),
        (a, b) => a.is_none() && b.is_none(),
    };
    if !same {
        return Err(RecordError::OtherDatum {
            set: dir.display().to_string(),
            theirs: meta.datum,
            ours: datum,
        });
    }
    Ok(meta)
}

/// The index after every demonstration the set has or had (complete,
/// incomplete, or only a file).
fn next_index(dir: &Path, meta: &SetMeta) -> usize {
    let index = |name: &str| -> Option<usize> {
        name.strip_prefix("demo-")?.split('.').next()?.parse().ok()
    };
    let files = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned());
    meta.demos
        .iter()
        .chain(&meta.incomplete)
        .cloned()
        .chain(files)
        .filter_map(|n| index(&n))
        .max()
        .map_or(Some(0), |i| i.checked_add(1))
        .unwrap_or(usize::MAX)
}

/// A disc around `points` (their mean, reaching the farthest plus 0.5 m).
fn region_of(points: &[[f64; 2]]) -> Region {
    let n = points.len().max(1) as f64;
    let c = [
        points.iter().map(|p| p[0]).sum::<f64>() / n,
        points.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let r = points
        .iter()
        .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
        .fold(0.0, f64::max);
    Region {
        center_m: c,
        radius_m: r + 0.5,
    }
}

/// A recording under way.
pub struct Recording {
    dir: PathBuf,
    index: usize,
    name: String,
    part: PathBuf,
    out: BufWriter<std::fs::File>,
    min_interval_ns: u64,
    t0_ns: Option<u64>,
    last_ns: Option<u64>,
    flushed_ns: u64,
    first: Option<[f64; 2]>,
    last: Option<[f64; 2]>,
    poses: usize,
}

impl Recording {
    /// Begin a recording into the set at `dir` (made if new; an existing
    /// one must be in the same world frame, `datum`): the set's meta lists
    /// it incomplete before any pose is written. Poses closer than
    /// `min_interval_s` to the last written are skipped.
    pub fn begin(
        dir: &Path,
        datum: Option<[f64; 3]>,
        robot: &RobotConfig,
        min_interval_s: f64,
    ) -> Result<Self, RecordError> {
        let mut meta = open_set(dir, datum, robot)?;
        let index = next_index(dir, &meta);
        if index > 999_999 {
            return Err(RecordError::BadSet(
                dir.display().to_string(),
                "its demonstrations are numbered beyond 999999".into(),
            ));
        }
        let name = demo_file_name(index);
        meta.incomplete.push(name.clone());
        meta.save(&dir.join("meta.json"))?;
        let part = dir.join(format!("{name}.part"));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&part)
            .map_err(io(&part))?;
        let mut out = BufWriter::new(file);
        out.write_all(b"t,x,y,yaw\n").map_err(io(&part))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            index,
            name,
            part,
            out,
            min_interval_ns: (min_interval_s.max(0.0) * 1e9) as u64,
            t0_ns: None,
            last_ns: None,
            flushed_ns: 0,
            first: None,
            last: None,
            poses: 0,
        })
    }

    /// The demonstration's file name (`demo-NNN.csv`).
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn poses(&self) -> usize {
        self.poses
    }

    /// The robot at (x, y, yaw) at `t_ns` (ns, any clock that only goes
    /// forward). Non-finite poses and poses not after the last are skipped.
    pub fn pose(&mut self, t_ns: u64, x: f64, y: f64, yaw: f64) -> Result<(), RecordError> {
        if !(x.is_finite() && y.is_finite() && yaw.is_finite()) {
            return Ok(());
        }
        if self
            .last_ns
            .is_some_and(|l| t_ns <= l || t_ns - l < self.min_interval_ns)
        {
            return Ok(());
        }
        let t0 = *self.t0_ns.get_or_insert(t_ns);
        let t = (t_ns - t0) as f64 * 1e-9;
        writeln!(self.out, "{t},{x},{y},{yaw}").map_err(io(&self.part))?;
        self.last_ns = Some(t_ns);
        self.first.get_or_insert([x, y]);
        self.last = Some([x, y]);
        self.poses += 1;
        // At most a second of poses is lost to a crash.
        if t_ns.saturating_sub(self.flushed_ns) >= 1_000_000_000 {
            self.flushed_ns = t_ns;
            self.out.flush().map_err(io(&self.part))?;
        }
        Ok(())
    }

    /// Finish: the demonstration complete under its name, the set's DEM
    /// merged with this drive's `dem`, the meta committing both. Returns
    /// the set's number of complete demonstrations.
    pub fn finish(mut self, dem: Option<&Grid<f64>>) -> Result<usize, RecordError> {
        let meta_path = self.dir.join("meta.json");
        let mut meta = SetMeta::load(&meta_path)?;
        if self.poses < 2 {
            drop(self.out);
            let _ = std::fs::remove_file(&self.part);
            meta.incomplete.retain(|n| n != &self.name);
            meta.save(&meta_path)?;
            return Err(RecordError::TooShort(self.poses));
        }
        self.out.flush().map_err(io(&self.part))?;
        let file = self
            .out
            .into_inner()
            .map_err(|e| io(&self.part)(e.into_error()))?;
        file.sync_all().map_err(io(&self.part))?;
        drop(file);
        let old_dem = (!meta.dem.is_empty()).then(|| self.dir.join(&meta.dem));
        let merged = match (dem, &old_dem) {
            (None, None) => return Err(RecordError::NoDem),
            (None, Some(p)) => load_dem(p, GeometryOverride::default())?,
            (Some(d), None) => d.clone(),
            (Some(d), Some(p)) => merge(&load_dem(p, GeometryOverride::default())?, d)?,
        };
        // Never over a file of that name: a link fails if one is there.
        let csv = self.dir.join(&self.name);
        std::fs::hard_link(&self.part, &csv).map_err(io(&csv))?;
        std::fs::remove_file(&self.part).map_err(io(&self.part))?;
        let dem_name = format!("dem-{:03}.npy", self.index);
        let dem_path = self.dir.join(&dem_name);
        save_grid_npy(&dem_path, &merged, true)?;
        sync_file(&dem_path).map_err(io(&dem_path))?;
        sync_file(&sidecar_path(&dem_path)).map_err(io(&dem_path))?;
        sync_dir(&self.dir).map_err(io(&self.dir))?;
        // The regions from every complete demonstration's ends.
        let (mut starts, mut goals) = (Vec::new(), Vec::new());
        for d in &meta.demos {
            let poses = read_demo_csv(&self.dir.join(d))?;
            if let (Some(a), Some(b)) = (poses.first(), poses.last()) {
                starts.push([a.x, a.y]);
                goals.push([b.x, b.y]);
            }
        }
        starts.extend(self.first);
        goals.extend(self.last);
        meta.incomplete.retain(|n| n != &self.name);
        meta.demos.push(self.name.clone());
        meta.dem = dem_name;
        meta.start_region = region_of(&starts);
        meta.goal_region = region_of(&goals);
        meta.save(&meta_path)?;
        // Only a DEM this writer named (dem-NNN.npy in the set) is removed.
        let ours = |name: &str| {
            name.strip_prefix("dem-")
                .and_then(|n| n.strip_suffix(".npy"))
                .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
        };
        if let Some(p) = old_dem
            && p.file_name().is_some_and(|n| ours(&n.to_string_lossy()))
            && p.parent() == Some(self.dir.as_path())
        {
            let _ = std::fs::remove_file(sidecar_path(&p));
            let _ = std::fs::remove_file(p);
        }
        Ok(meta.demos.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeometry;

    fn dem(origin: [f64; 2], h: f64) -> Grid<f64> {
        Grid::filled(GridGeometry::new(50, 50, 0.1, origin).unwrap(), h)
    }

    fn drive(r: &mut Recording, from: [f64; 2]) {
        for k in 0..100u64 {
            let x = from[0] + 0.01 * k as f64;
            r.pose(k * 10_000_000, x, from[1], 0.0).unwrap();
        }
    }

    #[test]
    fn recordings_make_a_set_sharing_one_dem_and_an_interrupted_one_is_marked() {
        let dir = tempfile::tempdir().unwrap();
        let set = dir.path().join("field");
        let robot = RobotConfig::default();
        let datum = Some([48.1, 11.5, 520.0]);
        let mut r = Recording::begin(&set, datum, &robot, 0.05).unwrap();
        assert_eq!(r.name(), "demo-000.csv");
        let meta = SetMeta::load(&set.join("meta.json")).unwrap();
        assert_eq!(meta.incomplete, ["demo-000.csv"], "listed before any pose");
        drive(&mut r, [1.0, 1.0]);
        assert_eq!(r.poses(), 20, "100 poses at 100 Hz kept at 20 Hz");
        assert_eq!(r.finish(Some(&dem([0.0, 0.0], 1.0))).unwrap(), 1);
        let poses = read_demo_csv(&set.join("demo-000.csv")).unwrap();
        assert_eq!(poses.len(), 20);
        assert!((poses[19].t - 0.95).abs() < 1e-9);
        // A second one extends the one DEM.
        let mut r = Recording::begin(&set, datum, &robot, 0.05).unwrap();
        drive(&mut r, [5.0, 1.0]);
        assert_eq!(r.finish(Some(&dem([4.0, 0.0], 2.0))).unwrap(), 2);
        let meta = SetMeta::load(&set.join("meta.json")).unwrap();
        assert_eq!(meta.demos, ["demo-000.csv", "demo-001.csv"]);
        assert!(meta.incomplete.is_empty());
        let d = load_dem(&set.join(&meta.dem), GeometryOverride::default()).unwrap();
        assert_eq!((d.rows(), d.cols()), (50, 90));
        assert_eq!(*d.at_world(0.5, 0.5).unwrap(), 1.0);
        assert_eq!(*d.at_world(8.5, 0.5).unwrap(), 2.0);
        assert!(!set.join("dem-000.npy").exists(), "the old DEM removed");
        assert!(meta.start_region.contains(1.0, 1.0) && meta.start_region.contains(5.0, 1.0));
        // A third, never finished (the firmware killed): the set reads as
        // before, the recording listed incomplete with its poses.
        let mut r = Recording::begin(&set, datum, &robot, 0.05).unwrap();
        drive(&mut r, [2.0, 2.0]);
        std::mem::forget(r);
        let after = SetMeta::load(&set.join("meta.json")).unwrap();
        assert_eq!(after.demos, meta.demos);
        assert_eq!(after.incomplete, ["demo-002.csv"]);
        assert!(set.join("demo-002.csv.part").exists());
        assert!(!set.join("demo-002.csv").exists());
        // The next recording takes the next number.
        let r = Recording::begin(&set, datum, &robot, 0.05).unwrap();
        assert_eq!(r.name(), "demo-003.csv");
    }

    #[test]
    fn bad_sets_names_and_short_recordings_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let robot = RobotConfig::default();
        assert!(check_set_name("field_2").is_ok());
        assert!(matches!(
            check_set_name("../x"),
            Err(RecordError::BadName(_))
        ));
        // Another world frame.
        let set = dir.path().join("a");
        let mut r = Recording::begin(&set, Some([1.0, 2.0, 3.0]), &robot, 0.0).unwrap();
        drive(&mut r, [0.5, 0.5]);
        r.finish(Some(&dem([0.0, 0.0], 0.0))).unwrap();
        let e = Recording::begin(&set, Some([1.0, 2.0, 4.0]), &robot, 0.0)
            .err()
            .unwrap();
        assert!(matches!(e, RecordError::OtherDatum { .. }), "{e}");
        // Too short: dropped, the set as it was.
        let r = Recording::begin(&set, Some([1.0, 2.0, 3.0]), &robot, 0.0).unwrap();
        assert!(matches!(r.finish(None), Err(RecordError::TooShort(0))));
        let meta = SetMeta::load(&set.join("meta.json")).unwrap();
        assert_eq!((meta.demos.len(), meta.incomplete.len()), (1, 0));
        // A corrupt meta is never written over.
        let bad = dir.path().join("b");
        std::fs::create_dir_all(&bad).unwrap();
        std::fs::write(bad.join("meta.json"), "{not json").unwrap();
        let e = Recording::begin(&bad, None, &robot, 0.0).err().unwrap();
        assert!(matches!(e, RecordError::BadSet(..)), "{e}");
        assert_eq!(
            std::fs::read_to_string(bad.join("meta.json")).unwrap(),
            "{not json"
        );
    }
}
