//! The O(cells) sliding-moment features against a brute-force least-squares
//! plane fit per window (normal equations about the window's centroid, solved
//! with nalgebra), on random DEMs with random NaN holes.

use nalgebra::{Matrix2, Vector2};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridgeline::terrain::features::{FeatureParams, RoughnessKind, compute_features};
use ridgeline::terrain::{Cell, Grid, GridGeometry};

/// Slope, std roughness and plane-residual roughness of one window, by the book.
fn brute_force(dem: &Grid<f64>, cell: Cell, n: usize, d: f64) -> Option<(f64, f64, f64)> {
    let h = (n / 2) as isize;
    let g = dem.geometry();
    let mut pts = Vec::new();
    for dr in -h..=h {
        for dc in -h..=h {
            let (r, c) = (cell.row as isize + dr, cell.col as isize + dc);
            if r < 0 || c < 0 {
                continue;
            }
            let nb = Cell::new(r as usize, c as usize);
            if let Some(&z) = dem.get(nb)
                && !z.is_nan()
            {
                let [x, y] = g.cell_center(nb);
                pts.push((r, c, x, y, z));
            }
        }
    }
    if pts.len() < 3 {
        return None;
    }
    // Collinear iff every cross product of offsets from the first point is zero.
    let (r0, c0) = (pts[0].0, pts[0].1);
    let (r1, c1) = (pts[1].0 - r0, pts[1].1 - c0);
    let collinear = pts.iter().all(|p| (p.0 - r0) * c1 - (p.1 - c0) * r1 == 0);
    if collinear {
        return None;
    }
    // Least squares by the normal equations about the window's centroid, in
    // world coordinates, summed directly over the window: a different route
    // from the sliding moments under test.
    let n = pts.len() as f64;
    let mean = |f: fn(&(isize, isize, f64, f64, f64)) -> f64| pts.iter().map(f).sum::<f64>() / n;
    let (mx, my, mz) = (mean(|p| p.2), mean(|p| p.3), mean(|p| p.4));
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz, mut szz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in &pts {
        let (dx, dy, dz) = (p.2 - mx, p.3 - my, p.4 - mz);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
        sxz += dx * dz;
        syz += dy * dz;
        szz += dz * dz;
    }
    let ab = Matrix2::new(sxx, sxy, sxy, syy)
        .lu()
        .solve(&Vector2::new(sxz, syz))
        .expect("not collinear");
    let (a, b) = (ab[0], ab[1]);
    let slope = (a * a + b * b).sqrt().atan();
    let std = (szz / n).sqrt();
    let residual: f64 = pts
        .iter()
        .map(|p| (p.4 - mz - a * (p.2 - mx) - b * (p.3 - my)).powi(2))
        .sum();
    Some((slope, std / d, (residual / n).sqrt() / d))
}

fn random_dem(seed: u64, rows: usize, cols: usize, holes: f64, offset: f64) -> Grid<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = GridGeometry::new(
        rows,
        cols,
        rng.random_range(0.05..0.5),
        [rng.random_range(-50.0..50.0), 3.0],
    )
    .unwrap();
    let (ax, ay) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    let data = (0..rows * cols)
        .map(|i| {
            let c = g.cell_at(i);
            if rng.random_bool(holes) {
                f64::NAN
            } else {
                offset
                    + ax * c.col as f64 * 0.1
                    + ay * c.row as f64 * 0.1
                    + rng.random_range(-0.3..0.3)
            }
        })
        .collect();
    Grid::from_vec(g, data).unwrap()
}

/// Every cell of one random DEM against the brute force; the first disagreement as an error.
fn check(
    seed: u64,
    rows: usize,
    cols: usize,
    half: usize,
    holes: f64,
    offset: f64,
) -> Result<(), String> {
    let n = 2 * half + 1;
    let dem = random_dem(seed, rows, cols, holes, offset);
    let d = 0.33;
    let std_params = FeatureParams {
        window_cells: n,
        wheel_diameter_m: d,
        roughness: RoughnessKind::Std,
    };
    let fast_std = compute_features(&dem, &std_params);
    let fast_res = compute_features(
        &dem,
        &FeatureParams {
            roughness: RoughnessKind::PlaneResidual,
            ..std_params
        },
    );
    for i in 0..rows * cols {
        let cell = dem.geometry().cell_at(i);
        let got = (
            fast_std.slope_rad.data()[i],
            fast_std.roughness.data()[i],
            fast_res.roughness.data()[i],
        );
        match brute_force(&dem, cell, n, d) {
            None if got.0.is_nan() && got.1.is_nan() && got.2.is_nan() => {}
            None => return Err(format!("{cell:?}: {got:?} should be unknown")),
            Some((slope, std, resid)) => {
                for (what, ours, theirs) in [
                    ("slope", got.0, slope),
                    ("std", got.1, std),
                    ("residual", got.2, resid),
                ] {
                    if (ours - theirs).abs() >= 1e-9 {
                        return Err(format!("{cell:?} {what} {ours} vs {theirs}"));
                    }
                }
                if fast_res.slope_rad.data()[i] != got.0 {
                    return Err(format!("{cell:?}: slope depends on the roughness form"));
                }
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Maps up to 70 cells a side cross the 32-row bands, the 8-row blocks
    /// and the 32-column chunks of the implementation.
    #[test]
    fn sliding_moments_match_brute_force(
        seed in any::<u64>(),
        rows in 1usize..70,
        cols in 1usize..70,
        half in prop_oneof![1usize..5, Just(25)],
        holes in prop_oneof![Just(0.0), 0.0f64..0.6],
        offset in prop_oneof![Just(0.0), -400.0f64..400.0],
    ) {
        check(seed, rows, cols, half, holes, offset).map_err(TestCaseError::fail)?;
    }
}

/// Cases the property test once found: windows of three or four cells whose
/// plane fits almost exactly, where the sliding sums lose the residual.
#[test]
fn near_exact_fits_found_by_the_property_test() {
    check(3560353798116862130, 28, 52, 1, 0.5865309016745968, 0.0).unwrap();
    check(16689980981837858460, 6, 24, 1, 0.5016855260813834, 0.0).unwrap();
}

/// Eq. 3 as the paper writes it, π/2 − asin(1/√(A²+B²+1)), equals the atan form.
#[test]
fn eq3_forms_agree() {
    for (a, b) in [(0.3, -0.4), (1.0, 2.0), (-0.05, 0.02), (5.0, 0.0)] {
        let paper = std::f64::consts::FRAC_PI_2 - (1.0 / (a * a + b * b + 1.0f64).sqrt()).asin();
        let ours = ridgeline::terrain::features::slope_from_gradient_sq(a * a + b * b);
        assert!((paper - ours).abs() < 1e-12, "{paper} vs {ours}");
    }
}
