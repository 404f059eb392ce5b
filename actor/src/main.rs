//! `actor`: generates POMO trajectories for a learner.

/// mimalloc rather than glibc's malloc, as in the learner: buffers freed
/// each batch are reused instead of going back to the OS (`learner bench
/// --what rollout`, the decoder this actor runs: pdp80 58 -> 63 rollouts/s).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use anyhow::Result;
use clap::Parser;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// A CAADRL rollout actor for the pickup and delivery problem.
///
/// Fetches the run's configuration from the learner, keeps its newest
/// weights, and lets each worker thread generate fresh instances (seeded by
/// run seed, actor id, worker, weights version and batch) and sample one POMO
/// rollout from each pickup, streaming the batches to the learner. New
/// weights are picked up between batches. When the learner goes away the
/// actor waits and reconnects; when the run finishes it exits. SIGINT or
/// SIGTERM stop it cleanly.
///
/// On the learner's host: `actor --workers 2` (shared memory, run `default`).
/// From another host: `actor --workers 2 --learner http://HOST:50051`.
#[derive(Parser)]
#[command(version, about, long_about)]
struct Cli {
    #[command(flatten)]
    options: actor::ActorOptions,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    let r = actor::run(&cli.options, stop)?;
    eprintln!(
        "actor: {} ({} batches, {} rollouts sent)",
        if r.finished { "the run is finished" } else { "stopped" },
        r.batches,
        r.rollouts
    );
    Ok(())
}
