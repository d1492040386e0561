//! Elevation mapping from the Ouster twin's packets: reconstruction of a
//! scenario, the incremental update against a whole recomputation, a box
//! that appears, an overhang that does not, and deskewing a turning robot.

use ridgeline::config::Config;
use ridgeline::costmap::CostModel;
use ridgeline::domain::DemoPose;
use ridgeline::domain::ScenarioName;
use ridgeline::mapping::points::Deskew;
use ridgeline::mapping::pose::{PoseTrack, StampedPose};
use ridgeline::mapping::updater::MapUpdater;
use ridgeline::sim::learn::scenario_demonstrations;
use ridgeline::sim::lidar::{SimLidar, drive};
use ridgeline::sim::scenario::generate;
use ridgeline::terrain::features::compute_features;
use ridgeline::terrain::{Cell, Grid, GridGeometry};
use ridgeline_hal::ouster::{Metadata, sample};
use ridgeline_hal::ouster_twin::TwinConfig;

/// Cells whose values differ in their bits (NaN equal to NaN of the same bits).
fn differing<T: PartialEq + Copy>(a: &Grid<T>, b: &Grid<T>, bits: impl Fn(T) -> u64) -> usize {
    a.data()
        .iter()
        .zip(b.data())
        .filter(|(x, y)| bits(**x) != bits(**y))
        .count()
}

fn meta() -> Metadata {
    Metadata::parse(sample::OS0_128_1024X10_RNG19).unwrap()
}

fn noisy() -> TwinConfig {
    TwinConfig {
        range_noise_m: 0.02,
        seed: 11,
        ..TwinConfig::default()
    }
}

/// RMS height error against `truth` over cells with at least `min_points`
/// measurements, and how many such cells.
fn rms_error(updater: &MapUpdater, truth: &Grid<f64>, min_points: u32) -> (f64, usize) {
    let g = *updater.dem().geometry();
    let (mut sum, mut n) = (0.0, 0usize);
    for i in 0..g.len() {
        let [x, y] = g.cell_center(g.cell_at(i));
        let (Some(h), Some(count)) = (updater.map().height_at(x, y), updater.map().points_at(x, y))
        else {
            continue;
        };
        let Some(cell) = truth.geometry().cell_of(x, y) else {
            continue;
        };
        if count >= min_points && h.is_finite() {
            sum += (h - truth.get(cell).unwrap()).powi(2);
            n += 1;
        }
    }
    ((sum / n.max(1) as f64).sqrt(), n)
}

#[test]
fn a_drive_over_scenario_a_reconstructs_it_within_3_cm() {
    let config = Config::default();
    let scenario = generate(ScenarioName::A, 1, &config);
    let demo = &scenario_demonstrations(&scenario, &config, 1, 1).unwrap()[0];
    let mut lidar = SimLidar::new(&scenario.truth, meta(), noisy()).unwrap();
    let mut updater = MapUpdater::fixed(&config, None, *scenario.truth.geometry(), 128 * 1024);
    let report = drive(
        &scenario.truth,
        demo,
        &config,
        &mut lidar,
        &mut updater,
        100.0,
        |_, _, _| {},
    )
    .unwrap();
    assert!(report.frames > 50, "{} frames", report.frames);
    let (rms, cells) = rms_error(&updater, &scenario.truth, 5);
    println!(
        "scenario A: {} frames, RMS {rms:.4} m over {cells} cells seen ≥ 5 times",
        report.frames
    );
    assert!(rms <= 0.03, "RMS height error {rms} m");
    // Most of the 20 m × 20 m scenario is seen from one drive across it.
    assert!(cells > 20_000, "{cells} cells");
}

#[test]
fn the_incremental_update_equals_a_whole_recomputation_to_the_bit() {
    let config = Config::default();
    let scenario = generate(ScenarioName::B, 2, &config);
    let demo = &scenario_demonstrations(&scenario, &config, 1, 2).unwrap()[0];
    let start = demo[0];
    let mut lidar = SimLidar::new(&scenario.truth, meta(), noisy()).unwrap();
    // A rolling map smaller than the scenario, so that it moves on the way.
    let mut small = config.clone();
    small.mapping.cells = 120;
    let mut updater = MapUpdater::new(&small, None, [start.x, start.y], 128 * 1024).unwrap();
    let (mut moved, mut partial, mut checked) = (0, 0, 0);
    let model = CostModel::from_config(&small, small.mapping.resolution_m, None);
    let d = |a: &Grid<f64>, b: &Grid<f64>| differing(a, b, f64::to_bits);
    // After every update, against a whole recomputation of its DEM.
    drive(
        &scenario.truth,
        demo,
        &small,
        &mut lidar,
        &mut updater,
        100.0,
        |k, stats, u| {
            moved += usize::from(stats.moved);
            if stats.rows.as_ref().is_some_and(|rows| rows.len() < 120) {
                partial += 1;
            }
            let full = compute_features(u.dem(), &small.feature_params());
            assert_eq!(
                d(&full.slope_rad, &u.features().slope_rad),
                0,
                "slope, frame {k}"
            );
            assert_eq!(
                d(&full.roughness, &u.features().roughness),
                0,
                "roughness, frame {k}"
            );
            assert_eq!(d(&full.step_m, &u.features().step_m), 0, "step, frame {k}");
            assert_eq!(d(&model.cost_map(&full), u.cost()), 0, "cost, frame {k}");
            let states = small.feature_bins().state_map(&full);
            assert_eq!(
                differing(&states, u.states(), |s| s as u64),
                0,
                "states, frame {k}"
            );
            checked += 1;
        },
    )
    .unwrap();
    assert!(moved >= 1, "the map never moved");
    assert!(partial >= 10, "only {partial} partial updates");
    println!("{checked} updates checked: {moved} moves, {partial} partial");
}

/// A change in one row near a band's edge: only whole bands around it are
/// recomputed, and they equal a whole recomputation.
#[test]
fn a_change_in_one_row_recomputes_bands_equal_to_a_whole_run() {
    let config = Config::default();
    let mut still = Still::new(&flat(), config.clone());
    still.frame();
    for row in [40usize, 63, 64, 95, 150] {
        let g = *still.updater.dem().geometry();
        let [x, y] = g.cell_center(Cell::new(row, 20));
        // One return, 0.5 m above the ground there: in the sensor's frame
        // (at (5.2, 10, 0.6), level) it is this point.
        let p = [x - 5.2, y - 10.0, 0.5 - 0.6];
        let mut frame = still
            .lidar
            .frame(still.t_ns, &mut |_| {
                ridgeline_hal::geometry::Transform::from_rpy([5.2, 10.0, 0.6], [0.0; 3])
            })
            .clone();
        frame.range_mm.fill(0);
        frame.range_mm[0] = ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() * 1e3) as u32;
        frame.xyz[0] = p.map(|v| v as f32);
        let stats = still.updater.update(&frame, &still.poses);
        let rows = stats.rows.clone().expect("a change");
        assert!(
            rows.contains(&row) && rows.len() <= 64,
            "row {row}: recomputed {rows:?}"
        );
        let full = compute_features(still.updater.dem(), &config.feature_params());
        for (name, a, b) in [
            (
                "slope",
                &full.slope_rad,
                &still.updater.features().slope_rad,
            ),
            (
                "roughness",
                &full.roughness,
                &still.updater.features().roughness,
            ),
            ("step", &full.step_m, &still.updater.features().step_m),
        ] {
            let n = differing(a, b, f64::to_bits);
            assert_eq!(n, 0, "{name}: {n} cells differ after a change in row {row}");
        }
    }
}

/// A robot standing at (5, 10) on flat ground, frames every 100 ms.
struct Still {
    config: Config,
    lidar: SimLidar,
    updater: MapUpdater,
    poses: PoseTrack,
    t_ns: u64,
}

impl Still {
    fn new(world: &Grid<f64>, config: Config) -> Self {
        let lidar = SimLidar::new(world, meta(), TwinConfig::default()).unwrap();
        let updater = MapUpdater::fixed(&config, None, *world.geometry(), 128 * 1024);
        let mut poses = PoseTrack::new(256, 50_000_000, 500_000_000);
        for k in 0..200 {
            poses
                .push(StampedPose {
                    t_ns: k * 10_000_000,
                    position_m: [5.0, 10.0, 0.0],
                    rpy_rad: [0.0; 3],
                    position_std_m: 0.0,
                })
                .unwrap();
        }
        Self {
            config,
            lidar,
            updater,
            poses,
            t_ns: 0,
        }
    }

    fn frame(&mut self) {
        let sensor = ridgeline_hal::geometry::Transform::from_rpy([5.0, 10.0, 0.0], [0.0; 3])
            .compose(self.updater.mounting());
        let frame = self.lidar.frame(self.t_ns, &mut |_| sensor);
        let stats = self.updater.update(frame, &self.poses);
        assert_eq!(stats.points.no_pose, 0);
        self.t_ns += 100_000_000;
        let _ = &self.config;
    }
}

fn flat() -> Grid<f64> {
    Grid::filled(GridGeometry::new(200, 200, 0.1, [0.0, 0.0]).unwrap(), 0.0)
}

#[test]
fn a_box_put_down_after_the_robot_looked_appears_within_two_frames() {
    let mut world = flat();
    let mut still = Still::new(&world, Config::default());
    for _ in 0..3 {
        still.frame();
    }
    assert!(still.updater.map().height_at(8.0, 10.0).unwrap().abs() < 0.02);
    assert!(still.updater.cost().data().iter().all(|c| c.is_finite()));
    // A 0.4 m box, 1 m × 1 m, 3 m ahead.
    for r in 95..105 {
        for c in 75..85 {
            *world.get_mut(Cell::new(r, c)).unwrap() = 0.4;
        }
    }
    still.lidar.set_world(&world).unwrap();
    still.frame();
    still.frame();
    // Seen from one place, the top shows in the rings the beams draw on
    // it; the ground the box now hides is not seen again (see docs/method.md, elevation mapping).
    let box_cells: Vec<usize> = (95..105)
        .flat_map(|r| (75..85).map(move |c| r * 200 + c))
        .collect();
    let dem = still.updater.dem().data();
    let on_top = box_cells
        .iter()
        .filter(|&&i| (dem[i] - 0.4).abs() < 0.03)
        .count();
    assert!(on_top >= 25, "{on_top} of the box's 100 cells read its top");
    // Its cost follows: a 0.4 m step is lethal for a 0.135 m clearance.
    let cost = still.updater.cost().data();
    let lethal = |cells: &[usize]| cells.iter().filter(|&&i| cost[i].is_infinite()).count();
    assert!(
        lethal(&box_cells) >= 20,
        "{} lethal cells",
        lethal(&box_cells)
    );
    assert_eq!(
        lethal(
            &(0..200 * 200)
                .filter(|i| !box_cells.contains(i) && {
                    let (r, c) = (i / 200, i % 200);
                    !(93..107).contains(&r) || !(73..87).contains(&c)
                })
                .collect::<Vec<_>>()
        ),
        0,
        "lethal cells away from the box"
    );
}

#[test]
fn an_overhang_above_the_robots_height_is_not_ground() {
    // Branches 2 m up over the ground 2–4 m ahead: the sensor's upper beams
    // see their undersides as points 2 m high.
    let run = |max_height: f64| {
        let mut config = Config::default();
        config.mapping.max_height_above_base_m = max_height;
        let mut still = Still::new(&flat(), config);
        let sensor = ridgeline_hal::geometry::Transform::from_rpy([5.0, 10.0, 0.0], [0.0; 3])
            .compose(still.updater.mounting());
        let mut frame = still.lidar.frame(0, &mut |_| sensor).clone();
        let inverse = |w: [f64; 3]| {
            // World to sensor: the sensor only translates here.
            [
                w[0] - sensor.position_m[0],
                w[1] - sensor.position_m[1],
                w[2] - sensor.position_m[2],
            ]
        };
        let mut added = 0;
        for (i, p) in frame.xyz.iter_mut().enumerate() {
            if !p[0].is_nan() {
                continue;
            }
            // Upward pixels: put a branch point 2 m up along the column's bearing.
            let (u, v) = (i / frame.cols, i % frame.cols);
            let bearing = std::f64::consts::TAU * (v as f64 / frame.cols as f64);
            let (x, y) = (5.0 + 3.0 * bearing.cos(), 10.0 - 3.0 * bearing.sin());
            if u % 4 != 0 || !(7.0..9.0).contains(&x) {
                continue;
            }
            let s = inverse([x, y, 2.0]);
            *p = s.map(|c| c as f32);
            frame.range_mm[i] = ((s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt() * 1e3) as u32;
            added += 1;
        }
        assert!(added > 50, "{added} branch points");
        still.updater.update(&frame, &still.poses);
        let high = (0..200 * 200)
            .filter(|&i| still.updater.dem().data()[i] > 1.0)
            .count();
        (high, still.updater.map().height_at(8.0, 10.0).unwrap())
    };
    let (high, ground) = run(1.0);
    assert_eq!(high, 0, "cells at branch height");
    assert!(ground.abs() < 0.05, "{ground}");
    // Without the rule the branches would be the map.
    let (high, _) = run(5.0);
    assert!(high > 10, "{high}");
}

#[test]
fn deskewing_a_robot_turning_in_place_at_1_rad_s_removes_the_smear() {
    let config = Config::default();
    // Scenario C's curbs and blocks: edges that smear visibly.
    let scenario = generate(ScenarioName::C, 3, &config);
    let g = *scenario.truth.geometry();
    let centre = g.cell_center(Cell::new(100, 100));
    let turning: Vec<DemoPose> = (0..=30)
        .map(|k| DemoPose {
            t: k as f64 * 0.1,
            x: centre[0],
            y: centre[1],
            yaw: k as f64 * 0.1,
        })
        .collect();
    // The smear shows at the edges: the 99th percentile of the error.
    let error = |deskew: Deskew| {
        let mut lidar = SimLidar::new(&scenario.truth, meta(), TwinConfig::default()).unwrap();
        let mut updater = MapUpdater::fixed(&config, None, g, 128 * 1024);
        updater.deskew = deskew;
        drive(
            &scenario.truth,
            &turning,
            &config,
            &mut lidar,
            &mut updater,
            100.0,
            |_, _, _| {},
        )
        .unwrap();
        let mut errors: Vec<f64> = (0..g.len())
            .filter_map(|i| {
                let h = updater.dem().data()[i];
                h.is_finite().then(|| (h - scenario.truth.data()[i]).abs())
            })
            .collect();
        errors.sort_by(f64::total_cmp);
        let (rms, _) = rms_error(&updater, &scenario.truth, 1);
        (errors[errors.len() * 99 / 100], rms, errors.len())
    };
    let (with, rms_with, n) = error(Deskew::PerColumn);
    let (without, rms_without, _) = error(Deskew::Off);
    println!(
        "turning at 1 rad/s over {n} cells: p99 error {with:.4} m deskewed, {without:.4} m not (RMS {rms_with:.4}, {rms_without:.4})"
    );
    assert!(
        with < 0.05 && rms_with < 0.02,
        "deskewed p99 {with}, RMS {rms_with}"
    );
    assert!(
        without > 3.0 * with,
        "not deskewed p99 {without}, deskewed {with}"
    );
}
