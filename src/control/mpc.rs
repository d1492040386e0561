//! Linear time-varying MPC for a unicycle (v, ω) base, solved by ADMM with a
//! Riccati step cached per solve, in the manner of TinyMPC.
//!
//! The state of the QP is s = [δx, δy, δθ, v_prev, ω_prev]: the error from
//! the reference pose and the command applied last; the decision is the
//! command's change Δu per step, so rate limits are bounds on Δu and speed
//! limits bounds on the state's command part. Linearised about the
//! reference (x_r, y_r, θ_r, v_r, ω_r) at each horizon step (Euler, one
//! control period):
//!
//! ```text
//! δx_{k+1} = A_k δx_k + B_k (u_k − u_r,k) + c_k,   u_k = u_{k−1} + Δu_k
//! A_k = I + Δt [[0, 0, −v_r sin θ_r], [0, 0, v_r cos θ_r], [0, 0, 0]]
//! B_k = Δt [[cos θ_r, 0], [sin θ_r, 0], [0, 1]]
//! c_k = x_r,k + Δt f(x_r,k, u_r,k) − x_r,k+1   (the reference's own inconsistency)
//! ```
//!
//! Cost per step: along-track, cross-track and heading error (the position
//! weights rotated into the reference's frame), the command's distance from
//! the reference command, and the command's change. ADMM splits the bounds
//! off: each iteration is one backward pass for the linear terms and one
//! forward rollout with the gains of the Riccati recursion (computed once per
//! solve, as the linearisation changes every solve), then a projection and a
//! dual update. Warm-started from the previous solve, shifted by a step.
//! Every buffer is allocated by [`Mpc::new`]; a solve allocates nothing.

use nalgebra::{Matrix2, Matrix2x5, Matrix5, Matrix5x2, Vector2, Vector3, Vector5};

use crate::config::MpcConfig;
use crate::plan::{Pose, wrap_angle};

/// One point of the reference: pose and command at a horizon step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RefPoint {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Signed speed (m/s; negative in reverse).
    pub v: f64,
    /// Turn rate (rad/s).
    pub omega: f64,
}

/// The QP of one solve, as the solver sees it (public so that a test can
/// hand the same problem to a general QP solver).
#[derive(Debug, Clone)]
pub struct Problem {
    pub horizon: usize,
    /// s_{k+1} = a[k]·s_k + b[k]·Δu_k + c[k], k = 0..N.
    pub a: Vec<Matrix5<f64>>,
    pub b: Vec<Matrix5x2<f64>>,
    pub c: Vec<Vector5<f64>>,
    /// Stage cost ½ sᵀ q[k] s + ql[k]ᵀ s on s_k, k = 1..=N (index 0 unused).
    pub q: Vec<Matrix5<f64>>,
    pub ql: Vec<Vector5<f64>>,
    /// ½ Δuᵀ r Δu on every Δu_k.
    pub r: Matrix2<f64>,
    pub s0: Vector5<f64>,
    /// Bounds on s_k (k = 1..=N) and on Δu_k.
    pub s_lo: Vector5<f64>,
    pub s_hi: Vector5<f64>,
    pub du_lo: Vector2<f64>,
    pub du_hi: Vector2<f64>,
}

/// What one solve returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcOutput {
    /// The command to send now, (v, ω): inside the speed bounds, and inside
    /// the rate bounds around the last command (around the last command
    /// clamped into the speed bounds, if it was outside them).
    pub command: [f64; 2],
    pub iterations: usize,
    /// Largest violation of a bound by the primal iterate (∞-norm).
    pub primal_residual: f64,
    /// ρ times the largest change of the split variables in the last iteration.
    pub dual_residual: f64,
    pub converged: bool,
}

/// The controller and all its memory.
pub struct Mpc {
    settings: MpcConfig,
    problem: Problem,
    /// ADMM penalty per variable: ρ on the bounded ones, zero on the
    /// unbounded error components.
    rho_s: Vector5<f64>,
    rho_du: Vector2<f64>,
    // Riccati cache of the current solve: gains, and the products of the
    // backward pass that do not change between ADMM iterations.
    k_gain: Vec<Matrix2x5<f64>>,
    h_inv: Vec<Matrix2<f64>>,
    /// H⁻¹ B̃ᵀ.
    h_inv_bt: Vec<Matrix2x5<f64>>,
    acl_t: Vec<Matrix5<f64>>,
    /// P_{k+1} c̃_k and P_{k+1} B̃_k.
    p_c: Vec<Vector5<f64>>,
    p_b: Vec<Matrix5x2<f64>>,
    /// Kᵀ R̄.
    kt_r: Vec<Matrix5x2<f64>>,
    p: Vec<Matrix5<f64>>,
    // ADMM iterates.
    s: Vec<Vector5<f64>>,
    du: Vec<Vector2<f64>>,
    v: Vec<Vector5<f64>>,
    g: Vec<Vector5<f64>>,
    z: Vec<Vector2<f64>>,
    y: Vec<Vector2<f64>>,
    d: Vec<Vector2<f64>>,
    plin: Vec<Vector5<f64>>,
}

/// Which state components carry bounds (the command part).
fn bounded() -> Vector5<f64> {
    Vector5::new(0.0, 0.0, 0.0, 1.0, 1.0)
}

impl Mpc {
    pub fn new(settings: &MpcConfig) -> Self {
        let n = settings.horizon;
        let v_max = settings.v_max_m_s;
        let w_max = settings.omega_max_rad_s;
        let dv = settings.accel_max_m_s2 * settings.period_s;
        let dw = settings.angular_accel_max_rad_s2 * settings.period_s;
        let inf = f64::INFINITY;
        let problem = Problem {
            horizon: n,
            a: vec![Matrix5::identity(); n],
            b: vec![Matrix5x2::zeros(); n],
            c: vec![Vector5::zeros(); n],
            q: vec![Matrix5::zeros(); n + 1],
            ql: vec![Vector5::zeros(); n + 1],
            r: Matrix2::new(settings.r_dv, 0.0, 0.0, settings.r_domega),
            s0: Vector5::zeros(),
            s_lo: Vector5::new(-inf, -inf, -inf, -v_max, -w_max),
            s_hi: Vector5::new(inf, inf, inf, v_max, w_max),
            du_lo: Vector2::new(-dv, -dw),
            du_hi: Vector2::new(dv, dw),
        };
        let rho_du = Vector2::repeat(settings.rho);
        let rho_s = bounded() * settings.rho;
        Self {
            settings: settings.clone(),
            problem,
            rho_s,
            rho_du,
            k_gain: vec![Matrix2x5::zeros(); n],
            h_inv: vec![Matrix2::zeros(); n],
            h_inv_bt: vec![Matrix2x5::zeros(); n],
            acl_t: vec![Matrix5::zeros(); n],
            p_c: vec![Vector5::zeros(); n],
            p_b: vec![Matrix5x2::zeros(); n],
            kt_r: vec![Matrix5x2::zeros(); n],
            p: vec![Matrix5::zeros(); n + 1],
            s: vec![Vector5::zeros(); n + 1],
            du: vec![Vector2::zeros(); n],
            v: vec![Vector5::zeros(); n + 1],
            g: vec![Vector5::zeros(); n + 1],
            z: vec![Vector2::zeros(); n],
            y: vec![Vector2::zeros(); n],
            d: vec![Vector2::zeros(); n],
            plin: vec![Vector5::zeros(); n + 1],
        }
    }

    pub fn horizon(&self) -> usize {
        self.problem.horizon
    }

    /// The QP of the last solve.
    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// Forget the warm start (after a stop or a new path).
    pub fn reset(&mut self) {
        for k in 0..self.problem.horizon {
            self.z[k] = Vector2::zeros();
            self.y[k] = Vector2::zeros();
        }
        for k in 0..=self.problem.horizon {
            self.v[k] = Vector5::zeros();
            self.g[k] = Vector5::zeros();
        }
    }

    /// Solve for the command at `pose`, the last command `u_prev` (v, ω)
    /// and the reference `refs` (N + 1 points, one control period apart).
    ///
    /// A non-finite pose, last command or reference point is not solved:
    /// the output brakes (each command toward zero at its rate bound) and
    /// reports `converged: false` with infinite residuals.
    pub fn solve(&mut self, pose: Pose, u_prev: [f64; 2], refs: &[RefPoint]) -> MpcOutput {
        assert_eq!(
            refs.len(),
            self.problem.horizon + 1,
            "one reference point per horizon step and one more"
        );
        let finite = [pose.x, pose.y, pose.yaw, u_prev[0], u_prev[1]]
            .iter()
            .all(|v| v.is_finite())
            && refs.iter().all(|r| {
                [r.x, r.y, r.yaw, r.v, r.omega]
                    .iter()
                    .all(|v| v.is_finite())
            });
        if !finite {
            self.reset();
            return self.brake(u_prev);
        }
        self.linearise(pose, u_prev, refs);
        self.factor();
        self.shift_warm_start();
        let n = self.problem.horizon;
        let mask = bounded();
        let (rho_s, rho_du) = (self.rho_s, self.rho_du);
        let (mut primal, mut dual) = (f64::INFINITY, f64::INFINITY);
        let mut iterations = 0;
        let mut converged = false;
        while iterations < self.settings.max_iterations {
            iterations += 1;
            self.backward();
            self.forward();
            // Projection of the split variables, dual update, residuals.
            (primal, dual) = (0.0, 0.0);
            let pb = &self.problem;
            // Over-relaxed (α) split: the relaxed primal iterate is
            // projected, which speeds ADMM up with the same fixed point.
            let alpha = self.settings.relaxation;
            for k in 0..n {
                let relaxed = self.du[k] * alpha + self.z[k] * (1.0 - alpha);
                let new_z = (relaxed + self.y[k])
                    .zip_zip_map(&pb.du_lo, &pb.du_hi, |x, lo, hi| x.clamp(lo, hi));
                dual = dual.max((new_z - self.z[k]).component_mul(&rho_du).amax());
                self.z[k] = new_z;
                self.y[k] += relaxed - self.z[k];
                primal = primal.max((self.du[k] - self.z[k]).amax());
            }
            for k in 1..=n {
                let relaxed = self.s[k] * alpha + self.v[k] * (1.0 - alpha);
                let new_v = (relaxed + self.g[k])
                    .zip_zip_map(&pb.s_lo, &pb.s_hi, |x, lo, hi| x.clamp(lo, hi));
                let change = (new_v - self.v[k]).component_mul(&rho_s);
                dual = dual.max(change.amax());
                self.v[k] = new_v;
                self.g[k] += (relaxed - self.v[k]).component_mul(&mask);
                primal = primal.max((self.s[k] - self.v[k]).component_mul(&mask).amax());
            }
            if primal <= self.settings.tolerance && dual <= self.settings.tolerance {
                converged = true;
                break;
            }
        }
        // The command sent: the split variable (inside the rate bounds),
        // then inside the speed bounds and the rate bounds around the last
        // command at once (non-empty while the last command was in bounds).
        let pb = &self.problem;
        let mut command = [0.0; 2];
        for i in 0..2 {
            let prev = u_prev[i].clamp(pb.s_lo[3 + i], pb.s_hi[3 + i]);
            let lo = pb.s_lo[3 + i].max(prev + pb.du_lo[i]);
            let hi = pb.s_hi[3 + i].min(prev + pb.du_hi[i]);
            command[i] = (prev + self.z[0][i]).clamp(lo, hi);
        }
        MpcOutput {
            command,
            iterations,
            primal_residual: primal,
            dual_residual: dual,
            converged,
        }
    }

    /// Each command one rate step toward zero, inside the speed bounds (a
    /// non-finite last command is taken as zero).
    fn brake(&self, u_prev: [f64; 2]) -> MpcOutput {
        let pb = &self.problem;
        let mut command = [0.0; 2];
        for i in 0..2 {
            let prev = if u_prev[i].is_finite() {
                u_prev[i]
            } else {
                0.0
            };
            let prev = prev.clamp(pb.s_lo[3 + i], pb.s_hi[3 + i]);
            command[i] = 0.0f64.clamp(prev + pb.du_lo[i], prev + pb.du_hi[i]);
        }
        MpcOutput {
            command,
            iterations: 0,
            primal_residual: f64::INFINITY,
            dual_residual: f64::INFINITY,
            converged: false,
        }
    }

    /// The first Δu of the primal iterate (for tests: what the QP solution says).
    pub fn first_change(&self) -> [f64; 2] {
        [self.du[0][0], self.du[0][1]]
    }

    /// Fill the QP from the pose, the last command and the reference.
    fn linearise(&mut self, pose: Pose, u_prev: [f64; 2], refs: &[RefPoint]) {
        let st = &self.settings;
        let dt = st.period_s;
        let pb = &mut self.problem;
        let n = pb.horizon;
        let r0 = refs[0];
        pb.s0 = Vector5::new(
            pose.x - r0.x,
            pose.y - r0.y,
            wrap_angle(pose.yaw - r0.yaw),
            u_prev[0],
            u_prev[1],
        );
        for k in 0..n {
            let (r, next) = (refs[k], refs[k + 1]);
            let (sn, cs) = r.yaw.sin_cos();
            let mut a = Matrix5::identity();
            a[(0, 2)] = -dt * r.v * sn;
            a[(1, 2)] = dt * r.v * cs;
            let mut bx = nalgebra::Matrix3x2::zeros();
            bx[(0, 0)] = dt * cs;
            bx[(1, 0)] = dt * sn;
            bx[(2, 1)] = dt;
            a.fixed_view_mut::<3, 2>(0, 3).copy_from(&bx);
            let mut b = Matrix5x2::zeros();
            b.fixed_view_mut::<3, 2>(0, 0).copy_from(&bx);
            b[(3, 0)] = 1.0;
            b[(4, 1)] = 1.0;
            // Reference inconsistency, minus B·u_r (u enters absolute).
            let drift = Vector3::new(
                r.x + dt * r.v * cs - next.x,
                r.y + dt * r.v * sn - next.y,
                wrap_angle(r.yaw + dt * r.omega - next.yaw),
            ) - bx * Vector2::new(r.v, r.omega);
            pb.a[k] = a;
            pb.b[k] = b;
            pb.c[k] = Vector5::new(drift[0], drift[1], drift[2], 0.0, 0.0);
            // Stage k + 1: error at refs[k + 1], command against u_r,k.
            let (sn1, cs1) = next.yaw.sin_cos();
            let terminal = if k + 1 == n { st.terminal_weight } else { 1.0 };
            let m = Matrix2::new(cs1, sn1, -sn1, cs1);
            let w = Matrix2::new(st.q_along, 0.0, 0.0, st.q_cross);
            let qpos = m.transpose() * w * m * terminal;
            let mut q = Matrix5::zeros();
            q.fixed_view_mut::<2, 2>(0, 0).copy_from(&qpos);
            q[(2, 2)] = st.q_heading * terminal;
            q[(3, 3)] = st.r_v;
            q[(4, 4)] = st.r_omega;
            pb.q[k + 1] = q;
            pb.ql[k + 1] = Vector5::new(0.0, 0.0, 0.0, -st.r_v * r.v, -st.r_omega * r.omega);
        }
    }

    /// The Riccati recursion with ρ on the bounded components: gains cached
    /// for every ADMM iteration of this solve.
    fn factor(&mut self) {
        let pb = &self.problem;
        let n = pb.horizon;
        let rho_s = Matrix5::from_diagonal(&self.rho_s);
        let r_bar = pb.r + Matrix2::from_diagonal(&self.rho_du);
        self.p[n] = pb.q[n] + rho_s;
        for k in (0..n).rev() {
            let (a, b, p) = (&pb.a[k], &pb.b[k], self.p[k + 1]);
            let h = r_bar + b.transpose() * p * b;
            let h_inv = h.try_inverse().unwrap_or_else(Matrix2::zeros);
            let k_gain = h_inv * (b.transpose() * p * a);
            let acl = a - b * k_gain;
            let q_bar = if k == 0 {
                Matrix5::zeros()
            } else {
                pb.q[k] + rho_s
            };
            self.p[k] = q_bar + k_gain.transpose() * r_bar * k_gain + acl.transpose() * p * acl;
            self.k_gain[k] = k_gain;
            self.h_inv[k] = h_inv;
            self.h_inv_bt[k] = h_inv * b.transpose();
            self.acl_t[k] = acl.transpose();
            self.p_c[k] = p * pb.c[k];
            self.p_b[k] = p * b;
            self.kt_r[k] = k_gain.transpose() * r_bar;
        }
    }

    /// Warm start: the split variables and duals of the last solve, a step on.
    fn shift_warm_start(&mut self) {
        let n = self.problem.horizon;
        for k in 0..n.saturating_sub(1) {
            self.z[k] = self.z[k + 1];
            self.y[k] = self.y[k + 1];
        }
        for k in 1..n {
            self.v[k] = self.v[k + 1];
            self.g[k] = self.g[k + 1];
        }
    }

    /// Backward pass for the linear terms of this iteration.
    fn backward(&mut self) {
        let pb = &self.problem;
        let n = pb.horizon;
        self.plin[n] = pb.ql[n] - (self.v[n] - self.g[n]).component_mul(&self.rho_s);
        for k in (0..n).rev() {
            let r_lin = -(self.z[k] - self.y[k]).component_mul(&self.rho_du);
            let w = self.p_c[k] + self.plin[k + 1];
            let d = self.h_inv_bt[k] * w + self.h_inv[k] * r_lin;
            self.d[k] = d;
            if k > 0 {
                let q_lin = pb.ql[k] - (self.v[k] - self.g[k]).component_mul(&self.rho_s);
                // Kᵀ(R̄ d − r) with Kᵀ R̄ cached: one 5×2 product less.
                let kt_r_d = self.kt_r[k] * d - self.k_gain[k].tr_mul(&r_lin);
                self.plin[k] = q_lin + kt_r_d + self.acl_t[k] * (w - self.p_b[k] * d);
            }
        }
    }

    /// Forward rollout with the cached gains. Ã and B̃ are mostly identity
    /// and zeros: the step is written out (the dense matrices stay in the
    /// problem for anyone who checks it).
    fn forward(&mut self) {
        let pb = &self.problem;
        self.s[0] = pb.s0;
        for k in 0..pb.horizon {
            let s = self.s[k];
            let du = -(self.k_gain[k] * s) - self.d[k];
            self.du[k] = du;
            let (a, b, c) = (&pb.a[k], &pb.b[k], &pb.c[k]);
            let (u0, u1) = (s[3] + du[0], s[4] + du[1]);
            self.s[k + 1] = Vector5::new(
                s[0] + a[(0, 2)] * s[2] + b[(0, 0)] * u0 + c[0],
                s[1] + a[(1, 2)] * s[2] + b[(1, 0)] * u0 + c[1],
                s[2] + b[(2, 1)] * u1 + c[2],
                u0,
                u1,
            );
        }
    }
}
