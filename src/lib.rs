//! Ridgeline: onboard firmware for a wheeled robot on uneven terrain.
//!
//! LiDAR points → elevation map → per-cell slope and roughness → feature
//! states → reward learned from demonstrations (MCE IRL) → risk cost map →
//! Hybrid A* → MPC → wheel commands. See docs/method.md for the method's equations;
//! every equation lives in one function whose doc comment cites it.
//!
//! # Layers
//!
//! A module uses only modules (and exported macros) of lower layers, so no
//! import goes in a circle; unit tests may use any. `cargo test --test it
//! layers::` reads this table and checks every `crate::` path in src/ against it.
//!
//! | layer | modules | what they hold |
//! |---|---|---|
//! | 8 | `cli` | the command line: one file per command |
//! | 7 | `inspect` | the device tools: decode what a device sends |
//! | 6 | `eval`, `runtime` | the evaluation, the firmware |
//! | 5 | `sim`, `render` | the simulated world: scenarios, robot, demonstrator, trials; pictures |
//! | 4 | `files`, `reward` | file formats |
//! | 3 | `control`, `mapping`, `metrics`, `baselines` | algorithms built on layer 2 |
//! | 2 | `costmap`, `plan`, `irl` | algorithms on grids |
//! | 1 | `config` | the settings, their ranges and limits |
//! | 0 | `domain`, `terrain` | plain types; grids and their features |

pub mod baselines;
pub mod cli;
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
