//! `rims-daemon run`: open every port (or fail before any motor is enabled), start the
//! readers, the writer and the platform controller, wait for SIGTERM/SIGINT or a recording
//! failure, then ramp down, disable the motors, and close the file.

use crate::acquisition::{open_port, McuLink, Reader, QUEUE_CAPACITY};
use crate::config::Config;
use crate::platform::{Controller, Measured};
use crate::status::{Health, PortId};
use crate::systemd;
use crate::writer::{Current, Writer, WriterSummary};
use anyhow::Context;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How a run ended.
#[derive(Debug)]
pub enum Outcome {
    /// Stopped by a signal; everything closed cleanly.
    Stopped(WriterSummary),
    /// The recording failed (e.g. disk full); motors were stopped.
    RecordingFailed(anyhow::Error),
}

/// A start-up failure: nothing was enabled.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct StartError(pub String);

/// A serial port could not be opened at start (missing device, no permission): nothing was
/// enabled. `rims-daemon` exits with its own code for it, so systemd may retry (the device
/// may appear) while a bad configuration stops for good.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DeviceError(pub String);

/// Run the daemon until a signal or a recording failure.
pub fn run(cfg: Config) -> anyhow::Result<Outcome> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("install signal handler")?;
    }
    // A file-size limit (RLIMIT_FSIZE, systemd's `LimitFSIZE=`) must end the recording like a
    // full disk — a write error (EFBIG), a clear message, motors stopped — not kill the
    // daemon with SIGXFSZ's default action. With a handler installed the kernel fails the
    // write instead.
    signal_hook::flag::register(
        signal_hook::consts::SIGXFSZ,
        Arc::new(AtomicBool::new(false)),
    )
    .context("install SIGXFSZ handler")?;

    // The clock is judged once, now, and never waited for.
    let clock = crate::hostclock::ClockState::at_start();
    if clock.dates_trusted() {
        tracing::info!("{}", clock.describe());
    } else {
        tracing::warn!("{}", clock.describe());
    }

    // Open all ports first: a missing port stops us before any command is sent.
    let mut ports = Vec::new();
    for (id, pc) in [
        (PortId::Imu1, &cfg.ports.imu1),
        (PortId::Imu2, &cfg.ports.imu2),
        (PortId::Mcu, &cfg.ports.mcu),
    ] {
        let p = open_port(pc).map_err(|e| {
            DeviceError(format!(
                "cannot open {} port {} (ports.{}.path): {e}; motors not enabled",
                id.name(),
                pc.path.display(),
                id.name()
            ))
        })?;
        tracing::info!(
            "{} open: {} at {} Bd ({})",
            id.name(),
            pc.path.display(),
            pc.baud,
            pc.protocol.name()
        );
        ports.push((id, pc.clone(), p));
    }

    let setup_toml = cfg.setup.to_toml_string();
    let health = Arc::new(Health::default());
    let measured = Arc::new(Measured::default());
    let link = Arc::new(McuLink::new(cfg.setup.platforms.steps_per_revolution));
    let recording_info = Arc::new(crate::control::RecordingInfo::default());
    let (marks_tx, marks_rx) = crate::control::mark_queue();
    let (run_tx, run_rx) = crate::control::run_queue();
    let push = Arc::new(crate::push::Push::default());
    let calibration = Arc::new(crate::calibration::CalibrationShared::default());
    let (live_hub, live_thread) = crate::live::start(
        &cfg.live,
        &setup_toml,
        Arc::clone(&health),
        Arc::clone(&recording_info),
        marks_rx,
        Arc::clone(&push),
    );
    let control = crate::control::start_logged(
        &cfg,
        Arc::clone(&health),
        marks_tx,
        Arc::clone(&recording_info),
        live_hub.shared(),
        Arc::clone(&push),
        run_tx,
        Arc::clone(&calibration),
    );
    let (tx, rx) = crossbeam_channel::bounded(QUEUE_CAPACITY);
    let readers_stop = Arc::new(AtomicBool::new(false));
    let writer_finish = Arc::new(AtomicBool::new(false));
    let controller_stop = Arc::new(AtomicBool::new(false));
    let started = Arc::new(AtomicBool::new(false));

    // With `recording.autostart`, the file exists before anything moves.
    let current = if cfg.recording.autostart {
        Some(
            Current::start(&cfg, &setup_toml)
                .map_err(|e| StartError(format!("cannot record: {e}; motors not enabled")))?,
        )
    } else {
        tracing::info!("not recording until a run is started (recording.autostart = false)");
        None
    };
    // What the controller reads for `rotation.stop_with_recording`, set before it starts.
    let recording_active = Arc::clone(&recording_info.active);
    if let Some(c) = &current {
        c.publish_state(&recording_info);
    }
    let writer = Writer {
        cfg: cfg.clone(),
        setup_toml,
        rx,
        health: Arc::clone(&health),
        measured: Arc::clone(&measured),
        finish: Arc::clone(&writer_finish),
        live: live_hub,
        run_rx,
        push,
        recording: recording_info,
        calibration: Arc::clone(&calibration),
    };
    let writer_thread = std::thread::Builder::new()
        .name("rims-writer".into())
        .spawn(move || writer.run(current))
        .context("spawn writer")?;

    let mut reader_threads = Vec::new();
    for (id, pc, port) in ports {
        let reader = Reader {
            id,
            cfg: pc,
            tx: tx.clone(),
            health: Arc::clone(&health),
            stop: Arc::clone(&readers_stop),
            mcu_link: (id == PortId::Mcu).then(|| Arc::clone(&link)),
        };
        reader_threads.push(
            std::thread::Builder::new()
                .name(format!("rims-{}", id.name()))
                .spawn(move || reader.run(port))
                .context("spawn reader")?,
        );
    }
    drop(tx);

    let controller = Controller {
        link: Arc::clone(&link),
        health: Arc::clone(&health),
        measured: Arc::clone(&measured),
        stop: Arc::clone(&controller_stop),
        started: Arc::clone(&started),
        recording: Arc::clone(&recording_active),
        calibration,
    };
    let ccfg = cfg.clone();
    let controller_thread = std::thread::Builder::new()
        .name("rims-platforms".into())
        .spawn(move || controller.run(&ccfg))
        .context("spawn controller")?;

    // Wait for start-up, a signal or a recording failure.
    let mut ready_sent = false;
    let mut writer_failed = false;
    while !stop.load(Ordering::Relaxed) {
        if writer_thread.is_finished() {
            writer_failed = true;
            break;
        }
        if !ready_sent && started.load(Ordering::Relaxed) {
            health.started.store(true, Ordering::Relaxed);
            ready_sent = true;
            let state = health.state();
            tracing::info!("ready ({})", state.name());
            systemd::ready(&format!("recording ({})", state.name()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    // Stop: platforms first, then the file, then the ports.
    health.stopping.store(true, Ordering::Relaxed);
    systemd::stopping("ramping down");
    if writer_failed {
        tracing::error!("recording failed: stopping the platforms");
    } else {
        tracing::info!("stop requested: ramping down");
    }
    controller_stop.store(true, Ordering::Relaxed);
    let _ = controller_thread.join();
    // Record the platforms at standstill for a moment before closing the file.
    std::thread::sleep(Duration::from_millis(150));
    writer_finish.store(true, Ordering::Relaxed);
    let result = writer_thread.join();
    drop(control);
    if let Some(t) = live_thread {
        let _ = t.join();
    }
    readers_stop.store(true, Ordering::Relaxed);
    for t in reader_threads {
        let _ = t.join();
    }
    for p in PortId::ALL {
        let s = health.port(p);
        tracing::info!(
            "{}: {} frames, {} checksum errors, {} resyncs, {} sequence gaps ({} samples lost), {} queue drops, {} reconnects, p99 latency {:.3} ms",
            p.name(),
            s.frames.load(Ordering::Relaxed),
            s.checksum_errors.load(Ordering::Relaxed),
            s.resyncs.load(Ordering::Relaxed),
            s.sequence_gaps.load(Ordering::Relaxed),
            s.samples_lost.load(Ordering::Relaxed),
            s.queue_drops.load(Ordering::Relaxed),
            s.reconnects.load(Ordering::Relaxed),
            s.latency_quantile_ms(0.99),
        );
    }
    match result {
        Ok(Ok(summary)) => Ok(Outcome::Stopped(summary)),
        Ok(Err(e)) => Ok(Outcome::RecordingFailed(e.into())),
        Err(_) => Ok(Outcome::RecordingFailed(anyhow::anyhow!(
            "writer thread panicked"
        ))),
    }
}
