//! One module per subcommand; each has `Args` (clap) and `run(args) -> anyhow::Result<()>`.

pub mod filter;
pub mod info;
pub mod export;
pub mod analyze;
pub mod demo;
pub mod simulate;
pub mod calibrate;
pub mod allan;
pub mod status;
pub mod mark;
