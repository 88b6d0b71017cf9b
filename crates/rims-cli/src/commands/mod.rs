//! One module per subcommand; each has `Args` (clap) and `run(args) -> anyhow::Result<()>`.

pub mod allan;
pub mod analyze;
pub mod apply;
pub mod calibrate;
pub mod demo;
pub mod export;
pub mod filter;
pub mod guided;
pub mod info;
pub mod mark;
pub mod run;
pub mod simulate;
pub mod status;
