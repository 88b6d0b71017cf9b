//! Cross-crate and process-level tests of the workspace, in one test binary (one link, one
//! build of the shared helpers). Each module is one area; `common` and `daemon_support` are
//! the shared helpers.

pub mod common;
mod daemon_support;

mod accuracy_matrix;
mod allan_adis_real;
mod calib_honest;
mod cli_allan;
mod cli_analyze;
mod cli_analyze_batch;
mod cli_calibrate;
mod cli_demo;
mod cli_filter;
mod cli_info_export;
mod cli_panic;
mod cli_progress;
mod cli_recover;
mod cli_simulate;
mod daemon_bridge;
mod daemon_control;
mod daemon_e2e;
mod daemon_faults;
mod daemon_guided_calibration;
mod daemon_live;
mod independent_sim;
mod interop_python;
mod interop_rosbag2;
mod nav_hash;
mod nav_retuning;
mod nav_targets;
mod record_chunks;
mod report_html;
