//! `ridgeline map`: the DEM of a drive by elevation mapping.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};
use log::warn;
use serde::Serialize;

use super::{Context, Report, create_dir, fmt_wrote};
use crate::config::Config;
use crate::domain::ScenarioName;
use crate::files::dem::save_grid_npy;
use crate::files::outputs::FileUse;
use crate::render::scenario_png;
use crate::sim::scenario::generate;
use crate::terrain::Grid;

/// The files `ridgeline map` writes into its folder.
pub const FILES: [&str; 5] = [
    "dem.npy",
    "dem.json",
    "variance.npy",
    "variance.json",
    "map.png",
];

/// Build the DEM of a drive from LiDAR frames and poses by elevation
/// mapping: a recording (pcap + poses CSV), or the Ouster twin over a
/// scenario (--sim), with its error against the truth.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The LiDAR's metadata JSON (as /api/v1/sensor/metadata serves it); with
    /// --sim, a real OS0-128's (1024 × 10, RNG19) when left out.
    #[arg(long, value_name = "FILE")]
    pub metadata: Option<PathBuf>,
    /// A pcap capture of the drive's LiDAR packets.
    #[arg(long, value_name = "FILE", conflicts_with = "sim", requires = "poses")]
    pub pcap: Option<PathBuf>,
    /// The drive's poses: CSV `t,x,y,yaw` or `t,x,y,z,roll,pitch,yaw` (s on the
    /// LiDAR's clock, m, rad).
    #[arg(long, value_name = "FILE", conflicts_with = "sim")]
    pub poses: Option<PathBuf>,
    /// Build the map from the Ouster twin's packets over a scenario instead.
    #[arg(long, required_unless_present = "pcap")]
    pub sim: bool,
    #[arg(long, value_enum, default_value = "A", conflicts_with = "pcap")]
    pub scenario: ScenarioName,
    /// The simulated drive: a demonstration CSV (`t,x,y,yaw`) or a run from
    /// `track` (`t,x,y,yaw,v,omega`); the scenario's first simulated
    /// demonstration when left out.
    #[arg(long, value_name = "FILE", conflicts_with = "pcap")]
    pub trajectory: Option<PathBuf>,
    #[arg(long, default_value_t = 1, conflicts_with = "pcap")]
    pub seed: u64,
    /// Standard deviation of the twin's range noise (m).
    #[arg(long, default_value_t = 0.02, conflicts_with = "pcap")]
    pub range_noise_m: f64,
    /// Ground mapped around a recorded drive's poses (m).
    #[arg(long, default_value_t = 10.0)]
    pub margin_m: f64,
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
}

/// What `ridgeline map` did.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub points_kept: u64,
    pub cells_observed: usize,
    pub cells: usize,
    /// Update time per frame (ms): median and max.
    pub update_ms: [f64; 2],
    /// Against the scenario's truth (--sim): RMS height error over cells seen
    /// at least 5 times, and how many cells that is.
    pub reconstruction: Option<(f64, usize)>,
    pub files: Vec<PathBuf>,
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &Config) -> Result<FileUse> {
        Ok(f.input_opt("--metadata", self.metadata.as_deref())
            .input_opt("--pcap", self.pcap.as_deref())
            .input_opt("--poses", self.poses.as_deref())
            .input_opt("--trajectory", self.trajectory.as_deref())
            .outputs_in("--out-dir", &self.out_dir, FILES))
    }

    /// Build the DEM of a drive (recorded, or simulated over a scenario)
    /// into `--out-dir`.
    fn run(self, ctx: &Context) -> Result<Summary> {
        crate::runtime::stop::install()?;
        let (request, config) = (&self, &ctx.config);
        use crate::mapping::updater::MapUpdater;
        use crate::sim::lidar::{SimLidar, drive};
        use ridgeline_hal::ouster::{Metadata, sample};

        let meta_text = match &request.metadata {
            Some(path) => std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read the LiDAR metadata", path.display()))?,
            None if request.sim => sample::OS0_128_1024X10_RNG19.to_string(),
            None => {
                bail!("--metadata is needed with --pcap: the sensor's /api/v1/sensor/metadata JSON")
            }
        };
        let meta = Metadata::parse(&meta_text).with_context(|| {
            format!(
                "{}: not usable sensor metadata",
                request.metadata.as_ref().map_or_else(
                    || "the built-in metadata".into(),
                    |p| p.display().to_string()
                )
            )
        })?;
        if !(request.range_noise_m >= 0.0 && request.range_noise_m < 1.0) {
            bail!(
                "--range-noise-m = {}: give 0 ≤ σ < 1 m",
                request.range_noise_m
            );
        }
        if !(request.margin_m >= 0.0 && request.margin_m <= 1000.0) {
            bail!(
                "--margin-m = {}: give 0 ≤ margin ≤ 1000 m",
                request.margin_m
            );
        }
        create_dir(&request.out_dir)?;
        let pixels = meta.pixels_per_column * meta.columns_per_frame;
        let (updater, report, truth, trajectory) = if request.sim {
            let scenario = generate(request.scenario, request.seed, config);
            let trajectory = match &request.trajectory {
                Some(path) => crate::files::demo::read_trajectory_csv(path)?,
                None => {
                    crate::sim::learn::scenario_demonstrations(&scenario, config, 1, request.seed)
                        .context("the scenario's simulated demonstration")?
                        .remove(0)
                }
            };
            let twin = ridgeline_hal::ouster_twin::TwinConfig {
                range_noise_m: request.range_noise_m,
                seed: request.seed,
                ..Default::default()
            };
            let mut lidar = SimLidar::new(&scenario.truth, meta, twin)?;
            let mut updater = MapUpdater::fixed(config, None, *scenario.truth.geometry(), pixels);
            let report = drive(
                &scenario.truth,
                &trajectory,
                config,
                &mut lidar,
                &mut updater,
                100.0,
                |_, _, _| {},
            )?;
            let line: Vec<[f64; 2]> = trajectory.iter().map(|p| [p.x, p.y]).collect();
            (updater, report, Some(scenario.truth), line)
        } else {
            let (pcap, poses_path) = (
                request
                    .pcap
                    .as_ref()
                    .expect("clap requires --pcap or --sim"),
                request
                    .poses
                    .as_ref()
                    .expect("clap requires --poses with --pcap"),
            );
            map_recording(&meta, pcap, poses_path, request.margin_m, config)?
        };
        let g = *updater.dem().geometry();
        let dem = updater.map().heights();
        // Variances as of each cell's last update (their growth since is for
        // whoever uses the map later to add), and the measurements per cell.
        let (variance, counts) = updater.map().variances_and_counts(0);
        let mut files = Vec::new();
        let dem_path = request.out_dir.join("dem.npy");
        save_grid_npy(&dem_path, &dem, true)?;
        files.extend([dem_path.clone(), dem_path.with_extension("json")]);
        let var_path = request.out_dir.join("variance.npy");
        save_grid_npy(&var_path, &variance, true)?;
        files.push(var_path);
        let png = request.out_dir.join("map.png");
        scenario_png(
            &png,
            &format!("Elevation map, {} frames", report.frames),
            &dem,
            &[trajectory],
            "drive",
            None,
        )?;
        files.push(png);
        let cells_observed = dem.data().iter().filter(|h| h.is_finite()).count();
        let reconstruction = truth.map(|truth| {
            let (mut sum, mut n) = (0.0, 0usize);
            for i in 0..g.len() {
                let h = dem.data()[i];
                if h.is_finite() && counts.data()[i] >= 5 {
                    sum += (h - truth.data()[i]).powi(2);
                    n += 1;
                }
            }
            ((sum / n.max(1) as f64).sqrt(), n)
        });
        let mut ms = report.update_ms.clone();
        ms.sort_by(f64::total_cmp);
        Ok(Summary {
            frames: report.frames,
            points_kept: report.points_kept,
            cells_observed,
            cells: g.len(),
            update_ms: [
                ms.get(ms.len() / 2).copied().unwrap_or(0.0),
                ms.last().copied().unwrap_or(0.0),
            ],
            reconstruction,
            files,
        })
    }
}

/// A drive mapped: the map, how it went, the truth (simulated drives) and
/// the drive's track.
type MappedDrive = (
    crate::mapping::updater::MapUpdater,
    crate::sim::lidar::DriveReport,
    Option<Grid<f64>>,
    Vec<[f64; 2]>,
);

/// A recorded drive: the capture's frames with the poses, into a map
/// covering the poses and `margin_m` around them.
fn map_recording(
    meta: &ridgeline_hal::ouster::Metadata,
    pcap: &Path,
    poses_path: &Path,
    margin_m: f64,
    config: &Config,
) -> Result<MappedDrive> {
    use crate::mapping::pose::PoseTrack;
    use crate::mapping::updater::MapUpdater;
    use ridgeline_hal::ouster::FrameAssembler;
    use ridgeline_hal::pcap::PcapReader;
    use ridgeline_hal::udp::{CaptureSource, DatagramSource};

    let poses = crate::files::poses::read_poses_csv(poses_path)?;
    let mut track = PoseTrack::from_config(poses.len(), &config.mapping);
    for p in &poses {
        track
            .push(*p)
            .with_context(|| format!("{}", poses_path.display()))?;
    }
    let res = config.mapping.resolution_m;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &poses {
        for k in 0..2 {
            lo[k] = lo[k].min(p.position_m[k] - margin_m);
            hi[k] = hi[k].max(p.position_m[k] + margin_m);
        }
    }
    let origin = [(lo[0] / res).floor() * res, (lo[1] / res).floor() * res];
    let cols = ((hi[0] - origin[0]) / res).ceil().max(1.0) as usize;
    let rows = ((hi[1] - origin[1]) / res).ceil().max(1.0) as usize;
    const MAX_CELLS: usize = 25_000_000;
    if rows.checked_mul(cols).is_none_or(|n| n > MAX_CELLS) {
        bail!(
            "the drive and its {margin_m} m margin span {:.0} m × {:.0} m: {rows} × {cols} cells at {res} m, more than {MAX_CELLS}; \
             set a coarser mapping.resolution_m or a smaller --margin-m",
            hi[0] - lo[0],
            hi[1] - lo[1]
        );
    }
    let geometry = crate::terrain::GridGeometry::new(rows, cols, res, origin)?;
    let pixels = meta.pixels_per_column * meta.columns_per_frame;
    let mut updater = MapUpdater::fixed(config, None, geometry, pixels);
    let file = std::fs::File::open(pcap)
        .with_context(|| format!("{}: cannot open the capture", pcap.display()))?;
    let name = pcap.display().to_string();
    let reader = PcapReader::new(&name, std::io::BufReader::new(file), meta.udp_port_lidar)?;
    let mut source = CaptureSource::new(reader);
    let mut assembler = FrameAssembler::new(meta.clone());
    let mut report = crate::sim::lidar::DriveReport::default();
    let mut buf = vec![0u8; 65_536];
    let mut refused = 0u64;
    let take = |frame: &ridgeline_hal::ouster::Frame,
                updater: &mut MapUpdater,
                report: &mut crate::sim::lidar::DriveReport| {
        let clock = Instant::now();
        let stats = updater.update(frame, &track);
        report.update_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        report.points_kept += stats.points.kept;
        report.frames += 1;
        stats.points.no_pose
    };
    let mut no_pose = 0u64;
    loop {
        let len = match source.recv(&mut buf, std::time::Duration::ZERO) {
            Ok(len) => len,
            Err(e) if e.kind == ridgeline_hal::stream::StreamErrorKind::Closed => break,
            Err(e) => return Err(e).with_context(|| format!("{}", pcap.display())),
        };
        match assembler.push(&buf[..len]) {
            Ok(Some(frame)) => no_pose += take(frame, &mut updater, &mut report),
            Ok(None) => {}
            Err(e) => {
                if refused == 0 {
                    warn!("{}: a packet was refused: {e}", pcap.display());
                }
                refused += 1;
            }
        }
    }
    if let Some(frame) = assembler.finish() {
        no_pose += take(frame, &mut updater, &mut report);
    }
    if report.frames == 0 {
        bail!(
            "{}: no lidar frame ({refused} packets refused): is the metadata that of this recording (profile, columns, lidar port {})?",
            pcap.display(),
            meta.udp_port_lidar
        );
    }
    if report.points_kept == 0 && no_pose == 0 {
        bail!(
            "{}: {} frames but no point to map: no returns within mapping.min_range_m..max_range_m outside the robot's body box",
            pcap.display(),
            report.frames
        );
    }
    if report.points_kept == 0 {
        bail!(
            "{}: no frame's time is covered by the poses of {} ({no_pose} returns without a pose): \
             the poses' t must be on the LiDAR's clock (s)",
            pcap.display(),
            poses_path.display()
        );
    }
    let line = poses
        .iter()
        .map(|p| [p.position_m[0], p.position_m[1]])
        .collect();
    Ok((updater, report, None, line))
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "mapped {} frames: {} points kept, {} of {} cells observed ({:.1}%); update {:.2} ms median, {:.2} ms max",
            self.frames,
            self.points_kept,
            self.cells_observed,
            self.cells,
            100.0 * self.cells_observed as f64 / self.cells.max(1) as f64,
            self.update_ms[0],
            self.update_ms[1]
        )?;
        if let Some((rms, cells)) = self.reconstruction {
            writeln!(
                f,
                "against the true DEM: RMS height error {:.1} mm over the {cells} cells seen at least 5 times",
                rms * 1e3
            )?;
        }
        fmt_wrote(f, &self.files)
    }
}

impl Report for Summary {}
