//! The cost-map updater's work per LiDAR frame: recentre the window on the
//! robot, fuse the frame's points, then recompute features, feature states
//! and cost over
//! the rows that changed plus the feature window's margin, with the very
//! functions of `ridgeline costmap` (so the result is bit-identical to a
//! whole recomputation). Every buffer is allocated at creation.

use std::ops::Range;

use ridgeline_hal::geometry::Transform;
use ridgeline_hal::ouster::Frame;

use crate::config::Config;
use crate::costmap::{CostModel, inverse_preference};
use crate::mapping::fusion::{ElevationMap, Fused, FusionParams};
use crate::mapping::points::{Deskew, PointStats, WorldPoint, frame_points};
use crate::mapping::pose::PoseTrack;
use crate::terrain::features::{BAND_ROWS, FeatureMaps, FeatureWorkspace};
use crate::terrain::{Grid, GridGeometry};

/// What one update did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    pub points: PointStats,
    /// Measurements fused, replacing, ignored and doubted (see [`Fused`]).
    pub fused: u64,
    pub replaced: u64,
    pub ignored: u64,
    pub doubted: u64,
    /// Points outside the window.
    pub outside: u64,
    /// The window moved before fusing.
    pub moved: bool,
    /// Rows whose features and cost were recomputed.
    pub rows: Option<Range<usize>>,
}

/// The elevation map with its features and cost map.
pub struct MapUpdater {
    config: Config,
    mounting: Transform,
    map: ElevationMap,
    dem: Grid<f64>,
    features: FeatureMaps,
    /// Feature state per cell (−1 unknown).
    states: Grid<i32>,
    cost: Grid<f64>,
    workspace: FeatureWorkspace,
    factors: Option<Vec<f64>>,
    points: Vec<WorldPoint>,
    /// How columns are posed (per column by default).
    pub deskew: Deskew,
    recenter_m: Option<f64>,
}

impl MapUpdater {
    /// A rolling map of `[mapping]`'s size centred on `centre_m`, its cost
    /// from a learned reward's θ (geometric without one; the caller checks
    /// that the reward's feature settings are the configuration's), its buffers sized for frames
    /// of `points_per_frame` pixels. A centre that makes no geometry (not
    /// finite) is refused.
    pub fn new(
        config: &Config,
        theta: Option<&[f64]>,
        centre_m: [f64; 2],
        points_per_frame: usize,
    ) -> Result<Self, crate::terrain::GridError> {
        let m = &config.mapping;
        let n = m.cells;
        let half = n as f64 * m.resolution_m / 2.0;
        // Whole cells from the world origin.
        let snap = |v: f64| ((v - half) / m.resolution_m).floor() * m.resolution_m;
        let geometry =
            GridGeometry::new(n, n, m.resolution_m, [snap(centre_m[0]), snap(centre_m[1])])?;
        Ok(Self::fixed(config, theta, geometry, points_per_frame).rolling(m.recenter_distance_m))
    }

    /// A map over `geometry` that stays where it is (a recorded drive's
    /// whole extent, or a scenario's).
    pub fn fixed(
        config: &Config,
        theta: Option<&[f64]>,
        geometry: GridGeometry,
        points_per_frame: usize,
    ) -> Self {
        let m = &config.mapping;
        let map = ElevationMap::new(
            geometry.rows(),
            geometry.cols(),
            geometry.resolution_m(),
            geometry.origin_m(),
            FusionParams::from_config(m),
        );
        Self {
            config: config.clone(),
            mounting: Transform::from_rpy(m.sensor_position_m, m.sensor_rpy_rad),
            map,
            dem: Grid::filled(geometry, f64::NAN),
            features: FeatureMaps::unknown(geometry),
            states: Grid::filled(geometry, -1),
            cost: Grid::filled(geometry, config.costmap.unknown_cost),
            workspace: FeatureWorkspace::new(geometry.cols()),
            factors: theta.map(|t| inverse_preference(t, config.costmap.max_inverse_preference)),
            points: Vec::with_capacity(points_per_frame),
            deskew: Deskew::PerColumn,
            recenter_m: None,
        }
    }

    /// Recentre on the robot when it is `distance_m` from the centre.
    fn rolling(mut self, distance_m: f64) -> Self {
        self.recenter_m = Some(distance_m);
        self
    }

    /// The LiDAR's mounting, base ← sensor.
    pub fn mounting(&self) -> &Transform {
        &self.mounting
    }

    pub fn map(&self) -> &ElevationMap {
        &self.map
    }

    /// The fused heights as a DEM of the window (NaN unobserved).
    pub fn dem(&self) -> &Grid<f64> {
        &self.dem
    }

    pub fn features(&self) -> &FeatureMaps {
        &self.features
    }

    pub fn cost(&self) -> &Grid<f64> {
        &self.cost
    }

    /// The feature state of every cell (−1 unknown).
    pub fn states(&self) -> &Grid<i32> {
        &self.states
    }

    /// The points of the last frame.
    pub fn points(&self) -> &[WorldPoint] {
        &self.points
    }

    /// Take one frame: recentre on the latest pose, fuse, recompute what
    /// changed.
    pub fn update(&mut self, frame: &Frame, poses: &PoseTrack) -> UpdateStats {
        let mut stats = UpdateStats::default();
        // The frame's time: its last valid column's.
        let t = frame
            .column_ts_ns
            .iter()
            .zip(&frame.column_valid)
            .filter(|(_, valid)| **valid)
            .map(|(t, _)| *t)
            .max();
        let here = t.and_then(|t| poses.at(t));
        if let (Some((base, _)), Some(d)) = (here, self.recenter_m) {
            stats.moved = self.map.recenter(base.position_m[0], base.position_m[1], d);
        }
        if stats.moved {
            // The window's geometry moved: the linear copies follow.
            let g = self.map.geometry();
            for grid in [
                &mut self.dem,
                &mut self.features.slope_rad,
                &mut self.features.roughness,
                &mut self.features.step_m,
                &mut self.cost,
            ] {
                grid.move_to(g).expect("the window keeps its size");
            }
            self.states.move_to(g).expect("the window keeps its size");
        }
        stats.points = frame_points(
            frame,
            &self.mounting,
            poses,
            self.deskew,
            &self.config.mapping,
            &mut self.points,
        );
        self.map.begin_frame();
        let t = t.unwrap_or(0);
        for p in &self.points {
            match self.map.fuse(p.x, p.y, p.z, p.variance_m2, t) {
                Fused::First | Fused::Fused => stats.fused += 1,
                Fused::Replaced => stats.replaced += 1,
                Fused::Ignored => stats.ignored += 1,
                Fused::Doubted => stats.doubted += 1,
                Fused::Outside => stats.outside += 1,
            }
        }
        if let Some([r0, r1, _, _]) = self.map.take_changed() {
            stats.rows = Some(self.recompute(r0..r1 + 1));
        }
        stats
    }

    /// Copy DEM rows `changed` from the map, then recompute features and
    /// cost of every row whose window reaches them; returns those rows.
    fn recompute(&mut self, changed: Range<usize>) -> Range<usize> {
        let rows = self.dem.rows();
        self.map.copy_rows_into(changed.clone(), &mut self.dem);
        // A cell's features read heights up to half a window away, and its
        // step height one cell away.
        let margin = self.config.features.window_cells / 2 + 1;
        // Whole bands: a band's result depends on all the rows it reads (its
        // reference height among them), so a band cut short, or one left out
        // whose window reaches the change, would differ from a whole run.
        let start = changed.start.saturating_sub(margin) / BAND_ROWS * BAND_ROWS;
        let end = ((changed.end + margin).div_ceil(BAND_ROWS) * BAND_ROWS).min(rows);
        let params = self.config.feature_params();
        self.workspace
            .compute_rows(&self.dem, &params, self.features.rows_mut(start..end));
        let model = CostModel::from_config(
            &self.config,
            self.dem.geometry().resolution_m(),
            self.factors.as_deref(),
        );
        model.cost_rows_into(&self.features, start..end, &mut self.cost);
        model
            .bins
            .state_rows_into(&self.features, start..end, &mut self.states);
        start..end
    }
}
