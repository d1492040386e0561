//! Learning the reward from demonstrations: maximum causal entropy inverse
//! reinforcement learning over the k² feature states (docs/method.md, eq. 11–14).
//!
//! * [`trajectory`]: a demonstration's poses → the grid cells it crosses →
//!   its (feature state, action) pairs.
//! * [`mdp`]: the feature-state MDP, its transitions counted on the training DEM.
//! * [`mce`]: soft value iteration, the policy, state visitation, the
//!   gradient, and the optimiser that learns θ.

pub mod mce;
pub mod mdp;
pub mod trajectory;
