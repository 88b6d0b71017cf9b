//! `rims-bridge`: the operator's view of a running `rims-daemon`.
//!
//! ```text
//! rims-bridge run [--config /etc/rims/rims.toml]
//! rims-bridge init-token [--config /etc/rims/rims.toml] [--group rims]
//! ```
//!
//! ```text
//!  rims-daemon ── control socket: watch ──▶ rims-bridge ─┬─ [bridge] listen: operator page (/) + /ws
//!       ▲                                                 └─ [bridge] foxglove_listen: Foxglove WebSocket
//!       └──── mark / run / note (token checked here) ◀── page control frames
//! ```
//!
//! The bridge reads the daemon's push stream (one `watch` connection, re-opened when the
//! daemon restarts) and serves it twice: the recorded messages, byte for byte, on the
//! Foxglove WebSocket protocol (the official `foxglove` crate), and the JSON lines to the
//! operator page. Viewing needs nothing; every control frame must carry the token of
//! `[bridge] token_file`, compared in constant time, before the bridge forwards it to the
//! daemon. Exit codes: 0 stopped by a signal, 2 bad configuration or an address that cannot
//! be bound.

mod daemon;
mod foxglove_out;
mod page;
mod token;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use rims_daemon::config::{Config, DEFAULT_CONFIG_PATH};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "rims-bridge",
    version,
    about = "RIMS operator bridge: live data for the operator page and Foxglove, controls with a token"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve until SIGTERM/SIGINT.
    Run {
        /// The daemon's configuration file (`[bridge]`, `[control] socket`).
        #[arg(long, short, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
    },
    /// Create the token file when missing (mode 0640; run as root before `run`).
    InitToken {
        /// The daemon's configuration file.
        #[arg(long, short, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
        /// Group that may read the token (name or id).
        #[arg(long)]
        group: Option<String>,
    },
    /// Write man pages and shell completions into a folder (packaging only).
    #[cfg(feature = "gen-docs")]
    #[command(hide = true)]
    GenerateDocs {
        /// Output folder (`man/`, `completions/` inside).
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RIMS_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        #[cfg(feature = "gen-docs")]
        Command::GenerateDocs { out } => {
            rims_daemon::gen_docs::generate(<Cli as clap::CommandFactory>::command(), &out)
                .with_context(|| out.display().to_string())
        }
        Command::InitToken { config, group } => Config::load(&config)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .and_then(|cfg| {
                let created = token::ensure(&cfg.bridge.token_file, group.as_deref())?;
                println!(
                    "{}: {}",
                    cfg.bridge.token_file.display(),
                    if created { "created" } else { "exists" }
                );
                Ok(())
            }),
        Command::Run { config } => Config::load(&config)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .and_then(run),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cfg: Config) -> anyhow::Result<()> {
    token::ensure(&cfg.bridge.token_file, None)?;
    let token = token::load(&cfg.bridge.token_file)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .thread_name("rims-bridge")
        .build()
        .context("start the runtime")?;
    runtime.block_on(async move {
        let fox = foxglove_out::Foxglove::start(&cfg.bridge.foxglove_listen)
            .await
            .with_context(|| format!("bridge.foxglove_listen {}", cfg.bridge.foxglove_listen))?;
        let hub = Arc::new(page::Hub::new());
        let listener = tokio::net::TcpListener::bind(&cfg.bridge.listen)
            .await
            .with_context(|| format!("bridge.listen {}: cannot listen", cfg.bridge.listen))?;
        let page_addr = listener.local_addr()?;
        tracing::info!(
            "operator page at http://{page_addr}/, Foxglove WebSocket at ws://{}",
            fox.addr()
        );
        let socket = cfg.control.socket.clone();
        let link_hub = Arc::clone(&hub);
        let link_fox = fox.clone();
        std::thread::Builder::new()
            .name("rims-bridge-link".into())
            .spawn(move || daemon::watch_forever(&socket, &link_hub, &link_fox))
            .context("start the daemon link")?;
        let server = page::serve(
            listener,
            hub,
            Arc::new(page::Control {
                token,
                socket: cfg.control.socket.clone(),
            }),
            cfg.bridge.max_clients,
        );
        tokio::select! {
            r = server => r,
            _ = tokio::signal::ctrl_c() => Ok(()),
            _ = sigterm() => Ok(()),
        }
    })
}

async fn sigterm() {
    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(mut s) => {
            s.recv().await;
        }
        Err(_) => std::future::pending().await,
    }
}
