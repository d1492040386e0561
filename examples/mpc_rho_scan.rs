//! The MPC's ADMM settings scanned: for a few (rho, tolerance, relaxation)
//! the median and largest iteration counts over 40 random warm starts, and
//! the largest error of the first command against a general QP solver's
//! optimum (Clarabel). How `[mpc]` rho and relaxation were chosen:
//! `cargo run --release --example mpc_rho_scan`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridgeline::config::MpcConfig;
use ridgeline::control::mpc::Mpc;
use ridgeline::plan::Pose;

#[path = "../tests/common/mpc_reference.rs"]
mod mpc_reference;
use mpc_reference::{arc_reference, clarabel_first_change};

fn main() {
    for (rho, tol, relaxation) in [
        (3.0, 1e-3, 1.0),
        (1.0, 1e-3, 1.6),
        (3.0, 1e-3, 1.6),
        (10.0, 1e-3, 1.6),
        (3.0, 1e-3, 1.8),
    ] {
        let settings = MpcConfig {
            rho,
            relaxation,
            tolerance: tol,
            max_iterations: 2000,
            ..MpcConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut its = Vec::new();
        let mut err: f64 = 0.0;
        for _ in 0..40 {
            let mut mpc = Mpc::new(&settings);
            let v = rng.random_range(-1.8..1.8);
            let kappa = rng.random_range(-1.0..1.0);
            let start = Pose::new(0.0, 0.0, rng.random_range(-3.0..3.0));
            let refs = arc_reference(start, v, kappa, settings.period_s, settings.horizon);
            let pose = Pose::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                start.yaw + rng.random_range(-0.2..0.2),
            );
            let u_prev = [
                v + rng.random_range(-0.2..0.2),
                kappa * v + rng.random_range(-0.2..0.2),
            ];
            let out = mpc.solve(pose, u_prev, &refs);
            its.push(out.iterations);
            let e = clarabel_first_change(mpc.problem());
            err = err.max((out.command[0] - u_prev[0].clamp(-2.0, 2.0) - e[0]).abs());
        }
        its.sort();
        println!(
            "rho {rho} tol {tol}: median {} max {} iterations, max error {err:.2e}",
            its[20], its[39]
        );
    }
}
