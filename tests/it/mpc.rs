//! The MPC against a general QP solver (Clarabel, a dev-dependency only): on
//! random instances the command matches the QP's optimum to 1e-3, and every
//! bound holds exactly on the command sent.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridgeline::config::MpcConfig;
use ridgeline::control::mpc::{Mpc, Problem, RefPoint};
use ridgeline::plan::Pose;

/// The first Δu of the QP's optimum, by Clarabel.
fn clarabel_first_change(p: &Problem) -> [f64; 2] {
    let n = p.horizon;
    let nx = 7 * n;
    let s_at = |k: usize| 5 * (k - 1); // s_k, k = 1..=N
    let u_at = |k: usize| 5 * n + 2 * k; // Δu_k, k = 0..N
    // Objective, upper triangle.
    let (mut pi, mut pj, mut pv) = (Vec::new(), Vec::new(), Vec::new());
    let mut q = vec![0.0; nx];
    for k in 1..=n {
        for r in 0..5 {
            q[s_at(k) + r] = p.ql[k][r];
            for c in r..5 {
                if p.q[k][(r, c)] != 0.0 {
                    pi.push(s_at(k) + r);
                    pj.push(s_at(k) + c);
                    pv.push(p.q[k][(r, c)]);
                }
            }
        }
    }
    for k in 0..n {
        for r in 0..2 {
            for c in r..2 {
                if p.r[(r, c)] != 0.0 {
                    pi.push(u_at(k) + r);
                    pj.push(u_at(k) + c);
                    pv.push(p.r[(r, c)]);
                }
            }
        }
    }
    // Dynamics as equalities, then bounds as inequalities.
    let (mut ai, mut aj, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut row = 0;
    for k in 0..n {
        let known = if k == 0 {
            p.a[0] * p.s0
        } else {
            nalgebra::Vector5::zeros()
        };
        for r in 0..5 {
            ai.push(row);
            aj.push(s_at(k + 1) + r);
            av.push(1.0);
            if k > 0 {
                for c in 0..5 {
                    if p.a[k][(r, c)] != 0.0 {
                        ai.push(row);
                        aj.push(s_at(k) + c);
                        av.push(-p.a[k][(r, c)]);
                    }
                }
            }
            for c in 0..2 {
                if p.b[k][(r, c)] != 0.0 {
                    ai.push(row);
                    aj.push(u_at(k) + c);
                    av.push(-p.b[k][(r, c)]);
                }
            }
            b.push(p.c[k][r] + known[r]);
            row += 1;
        }
    }
    let n_eq = row;
    let mut bound = |col: usize, lo: f64, hi: f64, row: &mut usize| {
        for (sign, limit) in [(1.0, hi), (-1.0, -lo)] {
            if limit.is_finite() {
                ai.push(*row);
                aj.push(col);
                av.push(sign);
                b.push(limit);
                *row += 1;
            }
        }
    };
    for k in 1..=n {
        for r in 0..5 {
            bound(s_at(k) + r, p.s_lo[r], p.s_hi[r], &mut row);
        }
    }
    for k in 0..n {
        for r in 0..2 {
            bound(u_at(k) + r, p.du_lo[r], p.du_hi[r], &mut row);
        }
    }
    let pm = CscMatrix::new_from_triplets(nx, nx, pi, pj, pv);
    let am = CscMatrix::new_from_triplets(row, nx, ai, aj, av);
    let cones = [ZeroConeT(n_eq), NonnegativeConeT(row - n_eq)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(&pm, &q, &am, &b, &cones, settings).unwrap();
    solver.solve();
    assert_eq!(solver.solution.status, SolverStatus::Solved);
    [solver.solution.x[u_at(0)], solver.solution.x[u_at(0) + 1]]
}

/// A reference along an arc of curvature `kappa` at speed `v` (signed).
fn arc_reference(start: Pose, v: f64, kappa: f64, dt: f64, n: usize) -> Vec<RefPoint> {
    (0..=n)
        .map(|k| {
            let t = k as f64 * dt;
            let s = v * t;
            let (x, y, yaw) = if kappa.abs() < 1e-9 {
                (
                    start.x + s * start.yaw.cos(),
                    start.y + s * start.yaw.sin(),
                    start.yaw,
                )
            } else {
                let yaw = start.yaw + kappa * s;
                (
                    start.x + (yaw.sin() - start.yaw.sin()) / kappa,
                    start.y - (yaw.cos() - start.yaw.cos()) / kappa,
                    yaw,
                )
            };
            RefPoint {
                x,
                y,
                yaw,
                v,
                omega: kappa * v,
            }
        })
        .collect()
}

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
#[ignore]
fn rho_scan() {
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
