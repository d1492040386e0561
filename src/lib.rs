//! Ridgeline: onboard firmware for a wheeled robot on uneven terrain.
//!
//! LiDAR points → elevation map → per-cell slope and roughness → feature
//! states → reward learned from demonstrations (MCE IRL) → risk cost map →
//! Hybrid A* → MPC → wheel commands. See docs/method.md for the method's equations;
//! every equation lives in one function whose doc comment cites it.
//!
//! # Layers
//!
//! A module uses only modules of lower layers, so no import goes in a
//! circle; unit tests may use any. `cargo test --test it layers::` reads
//! this table and checks every `crate::` path in src/ against it.
//!
//! | layer | modules | what they hold |
//! |---|---|---|
//! | 7 | `commands` | the offline commands of the CLI |
//! | 6 | `eval`, `runtime`, `inspect` | the evaluation, the firmware, the device tools |
//! | 5 | `sim` | the simulated world: scenarios, robot, demonstrator, trials |
//! | 4 | `files`, `reward` | file formats |
//! | 3 | `control`, `mapping`, `metrics`, `baselines` | algorithms built on layer 2 |
//! | 2 | `costmap`, `plan`, `irl`, `render` | algorithms on grids |
//! | 1 | `config` | the settings, their ranges and limits |
//! | 0 | `domain`, `terrain` | plain types; grids and their features |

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
