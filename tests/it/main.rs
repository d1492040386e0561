//! The integration tests that may run side by side: the method's numeric
//! checks, the commands as a user runs them, the firmware's stages in
//! lock-step, the allocation checks (a counting allocator per thread, the
//! binary's global allocator). One binary, so that the suite links the
//! crate once rather than once per file; `cargo test --test it MODULE::`
//! runs one file's tests. The real-time ones are in `tests/realtime`.

#[allow(dead_code)] // each binary uses part of it
#[path = "../common/mod.rs"]
mod common;
#[path = "../common/counting_alloc.rs"]
mod counting_alloc;

mod bus;
mod chassis_process;
mod chassis_twin;
mod cli;
mod control_loop;
mod eval;
mod features_brute_force;
mod flight;
mod irl;
mod layers;
mod mapping;
mod mapping_alloc;
mod mpc;
mod mpc_alloc;
mod plan;
mod plan_alloc;
mod reeds_shepp;
mod run_sim;
mod runtime_alloc;
mod systemd_notify;
mod systemd_units;
mod teleop;
mod track;
