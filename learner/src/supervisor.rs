//! `--actors N`: local actor processes over shared memory, restarted with
//! backoff when one dies, stopped with the run. Each writes its output to
//! LOG_DIR/actor-K.log.

use crate::config::ServeConfig;
use anyhow::{Result, bail};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub struct Supervisor {
    stop: Arc<AtomicBool>,
    restarts: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

/// The actor executable: `--actor-bin`, else `actor` beside this one.
fn actor_bin(cfg: &ServeConfig) -> Result<PathBuf> {
    let path = match &cfg.actor_bin {
        Some(p) => p.clone(),
        None => std::env::current_exe()?.with_file_name("actor"),
    };
    if !path.is_file() {
        bail!(
            "--actors: no actor executable at {} (build it with `cargo build --release -p actor`, or pass --actor-bin)",
            path.display()
        );
    }
    Ok(path)
}

/// Compute threads per local actor: `actor_threads`, else the host's cores
/// split between the actors (the learner keeps its own pool; the actors'
/// niceness leaves it its cores).
pub fn actor_threads(cfg: &ServeConfig) -> usize {
    if cfg.actor_threads > 0 {
        return cfg.actor_threads;
    }
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    (cores / cfg.actors.max(1)).max(1)
}

struct Slot {
    child: Option<Child>,
    started: Instant,
    due: Instant,
    backoff: Duration,
}

impl Supervisor {
    pub fn start(cfg: &ServeConfig, log_dir: &Path) -> Result<Self> {
        let bin = actor_bin(cfg)?;
        let stop = Arc::new(AtomicBool::new(false));
        let restarts = Arc::new(AtomicU64::new(0));
        let (s, r) = (stop.clone(), restarts.clone());
        let (run, workers, n, dir, nice) = (
            cfg.run.clone(),
            cfg.workers_per_actor,
            cfg.actors,
            log_dir.to_path_buf(),
            cfg.actor_nice,
        );
        let backend = cfg.actor_backend.to_string();
        let threads = actor_threads(cfg);
        let spawn = move |k: usize| -> std::io::Result<Child> {
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(dir.join(format!("actor-{k}.log")))?;
            let mut command = Command::new(&bin);
            command
                .args(["--run", &run, "--id", &k.to_string(), "--workers", &workers.to_string()])
                .args(["--backend", &backend])
                .arg("--exit-with-parent")
                .env("RAYON_NUM_THREADS", threads.to_string())
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log);
            if nice > 0 {
                // SAFETY: between fork and exec only the async-signal-safe
                // setpriority runs; it touches no memory of the parent's.
                unsafe {
                    command.pre_exec(move || {
                        if libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                            return Err(std::io::Error::last_os_error());
                        }
                        Ok(())
                    });
                }
            }
            command.spawn()
        };
        let thread = std::thread::spawn(move || supervise(n, spawn, &s, &r));
        Ok(Supervisor {
            stop,
            restarts,
            thread: Some(thread),
        })
    }

    /// Stops the actors (SIGTERM, then SIGKILL after 5 s); returns the restarts.
    pub fn stop(&mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.restarts.load(Ordering::Relaxed)
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.stop();
    }
}

fn supervise(n: usize, spawn: impl Fn(usize) -> std::io::Result<Child>, stop: &AtomicBool, restarts: &AtomicU64) {
    let now = Instant::now();
    let mut slots: Vec<Slot> = (0..n)
        .map(|_| Slot {
            child: None,
            started: now,
            due: now,
            backoff: Duration::from_secs(1),
        })
        .collect();
    while !stop.load(Ordering::Relaxed) {
        for (k, slot) in slots.iter_mut().enumerate() {
            if let Some(child) = &mut slot.child
                && let Ok(Some(status)) = child.try_wait()
            {
                slot.child = None;
                if status.success() {
                    // The run finished (the actor saw it first): nothing to restart.
                    continue;
                }
                if slot.started.elapsed() > Duration::from_secs(60) {
                    slot.backoff = Duration::from_secs(1);
                }
                eprintln!(
                    "learner: actor {k} exited ({status}); restarting in {:.0} s (its log: actor-{k}.log)",
                    slot.backoff.as_secs_f64()
                );
                slot.due = Instant::now() + slot.backoff;
                slot.backoff = (slot.backoff * 2).min(Duration::from_secs(30));
                restarts.fetch_add(1, Ordering::Relaxed);
            }
            if slot.child.is_none() && slot.due <= Instant::now() {
                match spawn(k) {
                    Ok(c) => {
                        eprintln!("learner: started actor {k} (pid {})", c.id());
                        slot.child = Some(c);
                        slot.started = Instant::now();
                        // Not due again until it exits.
                        slot.due = Instant::now() + Duration::from_secs(3600 * 24 * 365);
                    }
                    Err(e) => {
                        eprintln!("learner: cannot start actor {k}: {e}");
                        slot.due = Instant::now() + slot.backoff;
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Actors exit by themselves on the run's final message; stragglers get
    // SIGTERM, then SIGKILL.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut termed = false;
    loop {
        let mut alive: Vec<&mut Child> = Vec::new();
        for c in slots.iter_mut().filter_map(|s| s.child.as_mut()) {
            if matches!(c.try_wait(), Ok(None)) {
                alive.push(c);
            }
        }
        if alive.is_empty() {
            break;
        }
        if Instant::now() > deadline {
            for c in alive {
                let _ = c.kill();
                let _ = c.wait();
            }
            break;
        }
        if !termed && Instant::now() + Duration::from_secs(3) > deadline {
            for c in alive {
                // SAFETY: kill(2) on a child's pid; no memory is touched.
                unsafe {
                    libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
                }
            }
            termed = true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_actors_split_the_cores_unless_told_their_threads() {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let mut cfg = ServeConfig {
            actors: 2,
            ..Default::default()
        };
        assert_eq!(actor_threads(&cfg), (cores / 2).max(1));
        cfg.actors = cores * 4;
        assert_eq!(actor_threads(&cfg), 1, "never fewer than one thread");
        cfg.actor_threads = 3;
        assert_eq!(actor_threads(&cfg), 3);
    }
}
