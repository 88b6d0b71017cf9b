//! Man pages and shell completions from a program's clap definition, for the Debian package
//! (`packaging/build-deb` runs the hidden `generate-docs` subcommand of `rims-daemon` and
//! `rims-bridge`, feature `gen-docs`).

use std::path::Path;

/// Write the man pages (one per command and subcommand) and the bash, zsh and fish
/// completions of `cmd` into `out/man` and `out/completions`.
pub fn generate(mut cmd: clap::Command, out: &Path) -> std::io::Result<()> {
    let name = cmd.get_name().to_string();
    let man = out.join("man");
    let completions = out.join("completions");
    std::fs::create_dir_all(&man)?;
    std::fs::create_dir_all(&completions)?;
    clap_mangen::generate_to(cmd.clone(), &man)?;
    for shell in [
        clap_complete::Shell::Bash,
        clap_complete::Shell::Zsh,
        clap_complete::Shell::Fish,
    ] {
        clap_complete::generate_to(shell, &mut cmd, &name, &completions)?;
    }
    Ok(())
}
