//! The MPC's references for the tests and the rho scan: the first change
//! of command by a general QP solver (Clarabel, a dev-dependency only) on
//! the MPC's own problem, and a reference along an arc.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use ridgeline::control::mpc::{Problem, RefPoint};
use ridgeline::plan::Pose;

/// The first Δu of the QP's optimum, by Clarabel.
pub fn clarabel_first_change(p: &Problem) -> [f64; 2] {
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
pub fn arc_reference(start: Pose, v: f64, kappa: f64, dt: f64, n: usize) -> Vec<RefPoint> {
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
