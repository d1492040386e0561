//! The MPC against a general QP solver (Clarabel, a dev-dependency only): on
//! random instances the command matches the QP's optimum to 1e-3, and every
//! bound holds exactly on the command sent.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridgeline::config::MpcConfig;
use ridgeline::control::mpc::Mpc;
use ridgeline::plan::Pose;

use crate::common::mpc_reference::{arc_reference, clarabel_first_change};

#[test]
fn the_command_is_the_qps_optimum_and_inside_every_bound() {
    let settings = MpcConfig {
        max_iterations: 5000,
        tolerance: 1e-7,
        ..MpcConfig::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut active = 0;
    for trial in 0..40 {
        let mut mpc = Mpc::new(&settings);
        let v = rng.random_range(-1.8..1.8);
        let kappa = rng.random_range(-1.0..1.0);
        let start = Pose::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-3.0..3.0),
        );
        let refs = arc_reference(start, v, kappa, settings.period_s, settings.horizon);
        let pose = Pose::new(
            start.x + rng.random_range(-0.3..0.3),
            start.y + rng.random_range(-0.3..0.3),
            start.yaw + rng.random_range(-0.4..0.4),
        );
        let u_prev = [rng.random_range(-2.0..2.0), rng.random_range(-1.5..1.5)];
        let out = mpc.solve(pose, u_prev, &refs);
        assert!(out.converged, "trial {trial}: {out:?}");
        let expected = clarabel_first_change(mpc.problem());
        let p = mpc.problem();
        for i in 0..2 {
            let sent_change = out.command[i] - u_prev[i];
            assert!(
                (sent_change - expected[i]).abs() <= 1e-3,
                "trial {trial}, input {i}: MPC Δu {sent_change}, QP {}",
                expected[i]
            );
            // Bounds, exactly, on what is sent.
            assert!(out.command[i].abs() <= p.s_hi[3 + i] && out.command[i] >= p.s_lo[3 + i]);
            assert!(sent_change <= p.du_hi[i] + 1e-15 && sent_change >= p.du_lo[i] - 1e-15);
            if (expected[i] - p.du_hi[i]).abs() < 1e-6 || (expected[i] - p.du_lo[i]).abs() < 1e-6 {
                active += 1;
            }
        }
    }
    assert!(
        active > 5,
        "the instances exercise the rate bounds ({active} active)"
    );
}

#[test]
fn warm_started_solves_with_default_settings_converge_and_match_the_qp() {
    // A closed loop on an arc: the robot follows the MPC's own prediction.
    let settings = MpcConfig::default();
    let mut mpc = Mpc::new(&settings);
    let dt = settings.period_s;
    let (mut pose, mut u) = (Pose::new(0.05, -0.05, 0.05), [0.0, 0.0]);
    let mut converged = 0;
    for tick in 0..150 {
        let t = tick as f64 * dt;
        let start = arc_reference(Pose::new(0.0, 0.0, 0.0), 1.0, 0.5, dt, tick)[tick];
        let refs = arc_reference(
            Pose::new(start.x, start.y, start.yaw),
            1.0,
            0.5,
            dt,
            settings.horizon,
        );
        let out = mpc.solve(pose, u, &refs);
        if out.converged {
            converged += 1;
        }
        // After the cold first solves, warm starts keep the residual small.
        assert!(tick < 5 || out.primal_residual < 1e-2, "t {t}: {out:?}");
        if tick % 25 == 24 {
            let expected = clarabel_first_change(mpc.problem());
            for i in 0..2 {
                let err = (out.command[i] - u[i] - expected[i]).abs();
                assert!(err < 1e-3, "t {t}: input {i} off by {err} ({out:?})");
            }
        }
        u = out.command;
        pose = ridgeline::plan::motion::Piece::arc(
            if u[0].abs() > 1e-9 { u[1] / u[0] } else { 0.0 },
            u[0] * dt,
        )
        .end(pose);
    }
    // Accelerating under the rate bound from rest for the first 0.7 s keeps
    // bounds active, and some of those solves stop at the cap (reported).
    assert!(
        converged >= 110,
        "{converged} of 150 warm-started solves converged"
    );
}

#[test]
fn non_finite_input_brakes_instead_of_solving() {
    let settings = MpcConfig::default();
    let mut mpc = Mpc::new(&settings);
    let refs = arc_reference(
        Pose::new(0.0, 0.0, 0.0),
        1.0,
        0.0,
        settings.period_s,
        settings.horizon,
    );
    let out = mpc.solve(Pose::new(f64::NAN, 0.0, 0.0), [1.0, 0.5], &refs);
    assert!(
        !out.converged && out.primal_residual.is_infinite(),
        "{out:?}"
    );
    let dv = settings.accel_max_m_s2 * settings.period_s;
    assert!(
        (out.command[0] - (1.0 - dv)).abs() < 1e-12 && out.command[1] < 0.5,
        "{out:?}"
    );
    let out = mpc.solve(Pose::new(0.0, 0.0, 0.0), [f64::NAN, 0.0], &refs);
    assert!(out.command.iter().all(|c| c.is_finite()) && !out.converged);
    // And the next finite problem is solved as usual.
    let out = mpc.solve(Pose::new(0.0, 0.0, 0.0), [1.0, 0.0], &refs);
    assert!(out.converged, "{out:?}");
}
