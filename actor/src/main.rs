//! `actor`: generates POMO trajectories for a learner.

/// mimalloc rather than glibc's malloc: the tensors of tens to hundreds of
/// MB that every step allocates went to mmap and back to the OS, so every
/// step paid page faults, page zeroing and TLB shootdowns (measured: pdp80
/// training 14.0 -> 15.0 instances/s, pdp80 rollouts 58 -> 63); `main` also
/// turns mimalloc's purging off (see `policy::allocator`).
#[global_allocator]
static GLOBAL: policy::allocator::MiMalloc = policy::allocator::MiMalloc;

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
    policy::allocator::keep_freed_memory();
    policy::default_device_on_cpu();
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
