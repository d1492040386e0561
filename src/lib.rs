//! Ridgeline: onboard firmware for a wheeled robot on uneven terrain.
//!
//! LiDAR points → elevation map → per-cell slope and roughness → feature
//! states → reward learned from demonstrations (MCE IRL) → risk cost map →
//! Hybrid A* → MPC → wheel commands. See docs/method.md for the method's equations;
//! every equation lives in one function whose doc comment cites it.

pub mod baselines;
pub mod commands;
pub mod config;
pub mod control;
pub mod costmap;
pub mod domain;
pub mod eval;
pub mod files;
pub mod inspect;
pub mod irl;
pub mod mapping;
pub mod metrics;
pub mod plan;
pub mod render;
pub mod reward;
pub mod runtime;
pub mod sim;
pub mod terrain;
