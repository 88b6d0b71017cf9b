//! `rims-cli filter`: Butterworth design inspection.

/// Arguments of `rims-cli filter`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Run the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    Err(crate::exit::fail(
        crate::exit::Failure::Internal,
        "filter: being built",
    ))
}
