//! Umbrella package of the RIMS workspace: it owns the criterion benchmarks in `benches/`
//! and the cross-crate, process-level tests in `tests/`, and re-exports the libraries.

pub use rims_core as core;
pub use rims_record as record;
pub use rims_sim as sim;
