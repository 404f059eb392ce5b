//! The run's files across restarts: which MCAP log a resumed run writes and
//! which one it continues, the metrics of redone steps, and a final
//! checkpoint that survives an unwritable log dir.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use training::Learner;

/// The newest MCAP log in `dir`, if any.
pub(super) fn newest_log(dir: &std::path::Path) -> Option<PathBuf> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".mcap"))
        .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
        .max()
        .map(|(_, p)| p)
}

/// `run.mcap` for a fresh run, `run-from-step-N.mcap` for a resumed one; a
/// second resume from the same checkpoint gets `-2`, `-3`, ... rather than
/// overwriting the log of the run that died.
pub(super) fn log_name(dir: &std::path::Path, step: u64) -> String {
    if step == 0 {
        return "run.mcap".into();
    }
    let base = format!("run-from-step-{step}");
    (1..)
        .map(|k| {
            if k == 1 {
                format!("{base}.mcap")
            } else {
                format!("{base}-{k}.mcap")
            }
        })
        .find(|n| !dir.join(n).exists())
        .expect("a free name")
}

/// Drops the lines of `metrics.jsonl` past the checkpoint a run resumes
/// from (those steps are redone); returns the last step it had logged.
pub(super) fn forget_steps_after(path: &std::path::Path, step: u64) -> Result<u64> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(step);
    };
    let step_of = |l: &str| serde_json::from_str::<serde_json::Value>(l).ok()?["step"].as_u64();
    let last = text.lines().filter_map(step_of).max().unwrap_or(step);
    if last > step {
        let kept: String = text
            .lines()
            .filter(|l| step_of(l).is_none_or(|s| s <= step))
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(path, kept).with_context(|| format!("rewriting {}", path.display()))?;
    }
    Ok(last)
}

/// The last checkpoint: a few tries where it belongs, then a rescue
/// directory under the system's temporary dir, so the trained state outlives
/// an unwritable log dir. Returns where it went.
pub(super) fn final_checkpoint(learner: &Learner, ckpt: &std::path::Path, run: &str) -> Result<PathBuf> {
    let mut last = None;
    for attempt in 0..3 {
        match learner.save(ckpt) {
            Ok(()) => return Ok(ckpt.to_path_buf()),
            Err(e) => {
                eprintln!("learner: final checkpoint, try {}: {e}", attempt + 1);
                last = Some(e);
                std::thread::sleep(Duration::from_secs(1));
            }
        }
    }
    let rescue = std::env::temp_dir().join(format!("caadrl-rescue-{run}-step-{}", learner.step));
    learner.save(&rescue).with_context(|| {
        format!(
            "the final checkpoint could not be written to {} ({}) nor to {}",
            ckpt.display(),
            last.map(|e| e.to_string()).unwrap_or_default(),
            rescue.display()
        )
    })?;
    eprintln!(
        "learner: {} is not writable; the final checkpoint went to {} (resume from it by copying it there)",
        ckpt.display(),
        rescue.display()
    );
    Ok(rescue)
}
