//! Maximum causal entropy IRL over the feature-state MDP (docs/method.md, eq. 11–14).
//!
//! The reward of a state is R_θ(s) = θ·φ(s) = θ_s (eq. 1, 10); the unknown
//! state has no feature and reward 0. Each iteration runs soft value
//! iteration (eq. 14), takes the stochastic policy (eq. 13), propagates the
//! state visitation from every demonstration's start state over that
//! demonstration's length (eq. 12), and steps θ along the gradient (eq. 11),
//! the empirical minus the expected feature counts, averaged over
//! demonstrations, minus an L2 penalty.
//!
//! The optimiser is Adam on the gradient divided by the mean demonstration
//! length (so its entries are visit fractions, whatever the horizon): Adam's
//! per-state step sizes suit a reward whose states are visited thousands of
//! times or never. It stops when the largest |Δθ| of a step falls below the
//! paper's 1e-4, or at the iteration cap, and says which.

use serde::{Deserialize, Serialize};

use super::mdp::{FeatureMdp, N_ACTIONS};
use super::trajectory::StateActions;
use crate::config::IrlConfig;

/// Settings of the learner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MceSettings {
    /// Discount λ of eq. 14, in (0, 1).
    pub discount: f64,
    /// Soft value iteration stops when the largest change of log Z(s) is below this.
    pub value_tolerance: f64,
    /// Cap on soft value iterations per gradient step.
    pub max_value_iterations: usize,
    /// L2 penalty on θ (per unit of normalised gradient).
    pub l2: f64,
    /// Adam step size.
    pub learning_rate: f64,
    /// Stop when max |Δθ| of a step is below this (the paper: 1e-4).
    pub convergence: f64,
    /// Cap on gradient steps.
    pub max_iterations: usize,
}

impl MceSettings {
    /// The settings of the configuration's `[irl]` section.
    pub fn from_config(irl: &IrlConfig) -> Self {
        Self {
            discount: irl.discount,
            value_tolerance: irl.value_tolerance,
            max_value_iterations: irl.max_value_iterations,
            l2: irl.l2,
            learning_rate: irl.learning_rate,
            convergence: irl.convergence,
            max_iterations: irl.max_iterations,
        }
    }
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// max |Δθ| fell below the convergence threshold.
    Converged,
    /// The iteration cap was reached first.
    IterationCap,
}

/// R_θ(s) for every state: θ_s for feature states, 0 for the unknown state.
pub fn state_reward(theta: &[f64], mdp: &FeatureMdp) -> Vec<f64> {
    (0..mdp.n_states)
        .map(|s| theta.get(s).copied().unwrap_or(0.0))
        .collect()
}

/// Soft value iteration, eq. 14:
/// log Z(s,a) = R(s) + λ Σ_{s'} P(s'|s,a) log Z(s'),  log Z(s) = log Σ_a exp log Z(s,a),
/// iterated from the `log_z` given (a warm start) until the largest change
/// is below `tolerance` or `max_iterations`. Writes log Z(s,a) into `log_z_sa`
/// (index s·8 + a) and returns the number of sweeps (equal to
/// `max_iterations` when the cap stopped it). Sweeps update in place
/// (Gauss–Seidel), which reaches the same fixed point in fewer sweeps.
pub fn soft_value_iteration(
    mdp: &FeatureMdp,
    reward: &[f64],
    discount: f64,
    tolerance: f64,
    max_iterations: usize,
    log_z: &mut [f64],
    log_z_sa: &mut [f64],
) -> usize {
    for sweep in 1..=max_iterations {
        let mut change = 0.0f64;
        for s in 0..mdp.n_states {
            for a in 0..N_ACTIONS {
                let next: f64 = mdp
                    .successors(s, a)
                    .iter()
                    .map(|&(s2, p)| p * log_z[s2])
                    .sum();
                log_z_sa[s * N_ACTIONS + a] = reward[s] + discount * next;
            }
            let v = log_sum_exp(&log_z_sa[s * N_ACTIONS..(s + 1) * N_ACTIONS]);
            change = change.max((v - log_z[s]).abs());
            log_z[s] = v;
        }
        if change < tolerance {
            return sweep;
        }
    }
    max_iterations
}

/// log Σ exp(x), without overflow.
pub fn log_sum_exp(x: &[f64]) -> f64 {
    let max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return max;
    }
    max + x.iter().map(|v| (v - max).exp()).sum::<f64>().ln()
}

/// The stochastic policy of eq. 13, π(a|s) = exp(log Z(s,a) − log Z(s)), index s·8 + a.
pub fn soft_policy(log_z: &[f64], log_z_sa: &[f64]) -> Vec<f64> {
    log_z_sa
        .iter()
        .enumerate()
        .map(|(i, q)| (q - log_z[i / N_ACTIONS]).exp())
        .collect()
}

/// Expected state visits of eq. 12, averaged over demonstrations: for each
/// (start state, length T) of `episodes`, D₁ = the start state,
/// D_{t+1}(s') = Σ_s Σ_a D_t(s) π(a|s) P(s'|s,a), summed over t = 1..T.
pub fn expected_visits(mdp: &FeatureMdp, policy: &[f64], episodes: &[(usize, usize)]) -> Vec<f64> {
    // The state-to-state matrix of the policy, sparse: M(s, s') = Σ_a π(a|s) P(s'|s,a).
    let mut dense_row = vec![0.0; mdp.n_states];
    let step: Vec<Vec<(usize, f64)>> = (0..mdp.n_states)
        .map(|s| {
            for a in 0..N_ACTIONS {
                let pi = policy[s * N_ACTIONS + a];
                for &(s2, p) in mdp.successors(s, a) {
                    dense_row[s2] += pi * p;
                }
            }
            let row = dense_row
                .iter()
                .enumerate()
                .filter(|&(_, &m)| m > 0.0)
                .map(|(s2, &m)| (s2, m))
                .collect();
            dense_row.fill(0.0);
            row
        })
        .collect();
    let mut total = vec![0.0; mdp.n_states];
    if episodes.is_empty() {
        return total;
    }
    // Episodes from the same start share their propagation; each adds the
    // running sum at its own length.
    let mut by_start: Vec<(usize, usize)> = episodes.to_vec();
    by_start.sort_unstable();
    let (mut d, mut next, mut running) = (
        vec![0.0; mdp.n_states],
        vec![0.0; mdp.n_states],
        vec![0.0; mdp.n_states],
    );
    let mut i = 0;
    while i < by_start.len() {
        let start = by_start[i].0;
        d.fill(0.0);
        running.fill(0.0);
        d[start] = 1.0;
        let mut t = 1;
        while i < by_start.len() && by_start[i].0 == start {
            let length = by_start[i].1;
            while t <= length {
                for (r, &x) in running.iter_mut().zip(&d) {
                    *r += x;
                }
                next.fill(0.0);
                for (s, row) in step.iter().enumerate() {
                    if d[s] != 0.0 {
                        for &(s2, m) in row {
                            next[s2] += d[s] * m;
                        }
                    }
                }
                std::mem::swap(&mut d, &mut next);
                t += 1;
            }
            for (tot, &r) in total.iter_mut().zip(&running) {
                *tot += r;
            }
            i += 1;
        }
    }
    let n = episodes.len() as f64;
    total.iter_mut().for_each(|v| *v /= n);
    total
}

/// Empirical state visits, averaged over demonstrations: E_demo[φ(ζ)] of eq. 11.
pub fn empirical_visits(demos: &[StateActions], n_states: usize) -> Vec<f64> {
    let mut counts = vec![0.0; n_states];
    for d in demos {
        for &s in &d.states {
            counts[s] += 1.0;
        }
    }
    let n = demos.len().max(1) as f64;
    counts.iter_mut().for_each(|c| *c /= n);
    counts
}

/// Eq. 11 with the L2 penalty, per feature state: empirical − expected visits − l2·θ.
pub fn gradient(empirical: &[f64], expected: &[f64], theta: &[f64], l2: f64) -> Vec<f64> {
    theta
        .iter()
        .enumerate()
        .map(|(s, t)| empirical[s] - expected[s] - l2 * t)
        .collect()
}

/// The result of training.
#[derive(Debug, Clone, PartialEq)]
pub struct Training {
    pub theta: Vec<f64>,
    pub iterations: usize,
    pub stop: StopReason,
    /// log10 of max |Δθ| at every iteration (the paper's Fig. 7).
    pub trace_log10_max_step: Vec<f64>,
    /// Final gradient (eq. 11 with L2, normalised by the mean demonstration length).
    pub gradient: Vec<f64>,
    pub empirical_visits: Vec<f64>,
    pub expected_visits: Vec<f64>,
    pub value_sweeps: usize,
    /// Soft value iterations that stopped at their cap instead of the tolerance.
    pub value_caps: usize,
}

/// Learn θ from demonstrations.
pub fn train(mdp: &FeatureMdp, demos: &[StateActions], settings: &MceSettings) -> Training {
    train_with_progress(mdp, demos, settings, |_, _| {})
}

/// Feature states with no cell on the training DEM were never shown to
/// anyone: they get the lowest θ learned for a state that was, not the
/// neutral 0 the L2 penalty leaves them at (which would rank them above
/// avoided ground). Returns those states.
pub fn assign_unseen_states(theta: &mut [f64], mdp: &FeatureMdp) -> Vec<usize> {
    let n = mdp.n_features;
    let seen_min = (0..n)
        .filter(|&s| mdp.cells_of_state[s] > 0)
        .map(|s| theta[s])
        .fold(f64::INFINITY, f64::min);
    let unseen: Vec<usize> = (0..n).filter(|&s| mdp.cells_of_state[s] == 0).collect();
    if seen_min.is_finite() {
        for &s in &unseen {
            theta[s] = seen_min;
        }
    }
    unseen
}

/// The mean length (states) of the demonstrations: the gradient's normaliser.
pub fn mean_demo_length(demos: &[StateActions]) -> f64 {
    demos.iter().map(|d| d.states.len() as f64).sum::<f64>() / demos.len().max(1) as f64
}

/// [`train`], calling `progress(iteration, max |Δθ|)` after every step.
pub fn train_with_progress(
    mdp: &FeatureMdp,
    demos: &[StateActions],
    settings: &MceSettings,
    mut progress: impl FnMut(usize, f64),
) -> Training {
    let n = mdp.n_features;
    let episodes: Vec<(usize, usize)> = demos
        .iter()
        .map(|d| (d.states[0], d.states.len()))
        .collect();
    let mean_length =
        episodes.iter().map(|e| e.1 as f64).sum::<f64>() / episodes.len().max(1) as f64;
    let empirical = empirical_visits(demos, mdp.n_states);
    let (mut theta, mut m, mut v) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let (beta1, beta2, eps) = (0.9f64, 0.999f64, 1e-8);
    let mut log_z = vec![0.0; mdp.n_states];
    let mut log_z_sa = vec![0.0; mdp.n_states * N_ACTIONS];
    let mut trace = Vec::new();
    let mut value_sweeps = 0;
    let mut value_caps = 0;
    let mut solve = |reward: &[f64], tolerance: f64, log_z: &mut [f64], log_z_sa: &mut [f64]| {
        let sweeps = soft_value_iteration(
            mdp,
            reward,
            settings.discount,
            tolerance,
            settings.max_value_iterations,
            log_z,
            log_z_sa,
        );
        value_sweeps += sweeps;
        value_caps += usize::from(sweeps >= settings.max_value_iterations);
    };
    let mut stop = StopReason::IterationCap;
    let mut iterations = 0;
    let (mut grad, mut expected);
    let mut last_step = f64::INFINITY;
    for k in 1..=settings.max_iterations {
        iterations = k;
        let reward = state_reward(&theta, mdp);
        // Far from the optimum the gradient needs no tight values: solve to a
        // tolerance that follows the step size, never looser than 1e-3 nor
        // tighter than the configured one.
        let tolerance = (0.1 * last_step).min(1e-3).max(settings.value_tolerance);
        solve(&reward, tolerance, &mut log_z, &mut log_z_sa);
        let policy = soft_policy(&log_z, &log_z_sa);
        expected = expected_visits(mdp, &policy, &episodes);
        grad = gradient(&empirical, &expected, &theta, settings.l2 * mean_length);
        grad.iter_mut().for_each(|g| *g /= mean_length);
        let mut max_step = 0.0f64;
        for s in 0..n {
            m[s] = beta1 * m[s] + (1.0 - beta1) * grad[s];
            v[s] = beta2 * v[s] + (1.0 - beta2) * grad[s] * grad[s];
            let m_hat = m[s] / (1.0 - beta1.powi(k as i32));
            let v_hat = v[s] / (1.0 - beta2.powi(k as i32));
            let step = settings.learning_rate * m_hat / (v_hat.sqrt() + eps);
            theta[s] += step;
            max_step = max_step.max(step.abs());
        }
        last_step = max_step;
        trace.push(max_step.max(1e-300).log10());
        progress(k, max_step);
        if max_step < settings.convergence {
            stop = StopReason::Converged;
            break;
        }
    }
    // The reported expectations and gradient belong to the final θ, with values
    // solved to the configured tolerance.
    let reward = state_reward(&theta, mdp);
    solve(&reward, settings.value_tolerance, &mut log_z, &mut log_z_sa);
    expected = expected_visits(mdp, &soft_policy(&log_z, &log_z_sa), &episodes);
    grad = gradient(&empirical, &expected, &theta, settings.l2 * mean_length);
    grad.iter_mut().for_each(|g| *g /= mean_length);
    Training {
        theta,
        iterations,
        stop,
        trace_log10_max_step: trace,
        gradient: grad,
        empirical_visits: empirical,
        expected_visits: expected,
        value_sweeps,
        value_caps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3-state chain 0 — 1 — 2 with deterministic moves: action 0 goes
    /// right, action 4 left, the others stay (indices as in MOVES: E, W).
    fn chain() -> FeatureMdp {
        let mut transitions = Vec::new();
        for s in 0..3usize {
            for a in 0..N_ACTIONS {
                let s2 = match a {
                    0 => (s + 1).min(2),
                    4 => s.saturating_sub(1),
                    _ => s,
                };
                transitions.push(vec![(s2, 1.0)]);
            }
        }
        FeatureMdp {
            n_states: 3,
            n_features: 3,
            transitions,
            cells_of_state: vec![1, 1, 1],
        }
    }

    fn settings() -> MceSettings {
        MceSettings {
            discount: 0.9,
            value_tolerance: 1e-12,
            max_value_iterations: 10_000,
            l2: 0.01,
            learning_rate: 0.05,
            convergence: 1e-4,
            max_iterations: 5000,
        }
    }

    #[test]
    fn soft_bellman_fixed_point_and_policy_normalisation() {
        let mdp = chain();
        let reward = [0.3, -1.0, 0.5];
        let (mut log_z, mut log_z_sa) = (vec![0.0; 3], vec![0.0; 24]);
        let sweeps =
            soft_value_iteration(&mdp, &reward, 0.9, 1e-12, 10_000, &mut log_z, &mut log_z_sa);
        assert!(sweeps < 10_000);
        for s in 0..3 {
            for a in 0..N_ACTIONS {
                let s2 = mdp.successors(s, a)[0].0;
                let q = reward[s] + 0.9 * log_z[s2];
                assert!((q - log_z_sa[s * 8 + a]).abs() < 1e-10, "eq. 14 holds");
            }
            assert!((log_z[s] - log_sum_exp(&log_z_sa[s * 8..s * 8 + 8])).abs() < 1e-12);
        }
        let pi = soft_policy(&log_z, &log_z_sa);
        for s in 0..3 {
            let sum: f64 = pi[s * 8..s * 8 + 8].iter().sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
        // Visitation mass equals the horizon.
        let d = expected_visits(&mdp, &pi, &[(0, 7), (2, 3), (0, 1)]);
        assert!((d.iter().sum::<f64>() - (7.0 + 3.0 + 1.0) / 3.0).abs() < 1e-12);
    }

    /// Expected visits by brute force: enumerate every action sequence of the
    /// horizon, weight it by the product of its policy probabilities.
    fn brute_force_visits(mdp: &FeatureMdp, pi: &[f64], start: usize, length: usize) -> Vec<f64> {
        let mut visits = vec![0.0; mdp.n_states];
        let mut stack = vec![(start, 1usize, 1.0f64)];
        while let Some((s, t, w)) = stack.pop() {
            visits[s] += w;
            if t == length {
                continue;
            }
            for a in 0..N_ACTIONS {
                for &(s2, p) in mdp.successors(s, a) {
                    stack.push((s2, t + 1, w * pi[s * 8 + a] * p));
                }
            }
        }
        visits
    }

    #[test]
    fn learned_theta_matches_the_demonstrations_on_a_hand_built_mdp() {
        let mdp = chain();
        // Demonstrations go from 0 to 2 and stay there.
        let demos = vec![
            StateActions {
                states: vec![0, 1, 2, 2],
                actions: vec![0, 0, 1],
            },
            StateActions {
                states: vec![0, 1, 2, 2],
                actions: vec![0, 0, 2],
            },
        ];
        let t = train(&mdp, &demos, &settings());
        assert_eq!(t.stop, StopReason::Converged, "{} iterations", t.iterations);
        assert!(
            t.theta[2] > t.theta[1] && t.theta[2] > t.theta[0],
            "{:?}",
            t.theta
        );
        // At the optimum the gradient (with L2) vanishes: the expected visits,
        // recomputed here by brute-force enumeration, match the empirical ones
        // up to the penalty term.
        let reward = state_reward(&t.theta, &mdp);
        let (mut log_z, mut log_z_sa) = (vec![0.0; 3], vec![0.0; 24]);
        soft_value_iteration(
            &mdp,
            &reward,
            0.9,
            1e-13,
            100_000,
            &mut log_z,
            &mut log_z_sa,
        );
        let pi = soft_policy(&log_z, &log_z_sa);
        let brute = brute_force_visits(&mdp, &pi, 0, 4);
        let fast = expected_visits(&mdp, &pi, &[(0, 4), (0, 4)]);
        let empirical = empirical_visits(&demos, 3);
        let l2 = settings().l2 * 4.0;
        for s in 0..3 {
            assert!(
                (brute[s] - fast[s]).abs() < 1e-12,
                "eq. 12 against enumeration"
            );
            let g = empirical[s] - brute[s] - l2 * t.theta[s];
            assert!(g.abs() < 5e-3, "state {s}: gradient {g} at the optimum");
        }
    }
}
