//! Integration tests of `rims-core`, in one test binary: references (scipy, allantools),
//! real captures, allocation counts (`allocation_counter` counts per thread, so parallel tests
//! do not interfere), property tests.

mod allan_support;
mod nav_synth;

mod allan_reference;
mod calib_ferraris;
mod calib_synthetic;
mod filter_alloc;
mod filter_block_kernels;
mod filter_retune;
mod filter_scipy_reference;
mod nav_alloc;
mod nav_pipeline;
mod no_software_fma;
mod protocol_alloc;
mod protocol_clock;
mod protocol_docs;
mod protocol_golden;
mod protocol_proptest;
mod protocol_witmotion_real;
mod source_rules;
