//! What the integration-test binaries (`tests/it`, `tests/realtime`)
//! share: running the binary, the counting allocator, cyclictest, and
//! user-mode Linux for the CAN tests.

pub mod cli;
pub mod cyclictest;
pub mod mpc_reference;
#[path = "../../hal/tests/common/uml.rs"]
pub mod uml;
