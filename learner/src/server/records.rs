//! What a run reports: a line of `metrics.jsonl` per step, per-actor
//! records, `summary.json`, and the progress shown while it runs.

use crate::config::ServeConfig;
use indicatif::{ProgressBar, ProgressStyle};
use proto::v1;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::IsTerminal;
use training::StepStats;
use transport::intake::Assembler;

/// One line of `metrics.jsonl`: a learner step.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    #[serde(flatten)]
    pub stats: StepStats,
    /// The weights version after the step.
    pub version: u64,
    pub instances_per_s: f64,
    /// Mean versions behind of the instances trained on.
    pub staleness: f64,
    pub mean_p_stay: Option<f64>,
    pub rejected: u64,
    /// Rejected trajectories so far per reason (zero ones left out).
    pub rejected_by_reason: BTreeMap<String, u64>,
    /// Messages refused before any check so far, per reason (zero ones left out).
    pub refused_messages: BTreeMap<String, u64>,
    pub dropped_stale: u64,
    pub actors: usize,
    pub seconds: f64,
    /// Of the time since the previous step, how long the learner waited for trajectories.
    pub waited_s: f64,
}

/// What one actor delivered.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ActorRecord {
    pub batches: u64,
    pub trajectories: u64,
    pub rejected_batches: u64,
    /// Weights version of its first batch, and the learner's version when it arrived.
    pub first_batch_version: Option<u64>,
    pub version_at_first_batch: Option<u64>,
}

/// `summary.json`: how the run went.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub run: String,
    pub steps: u64,
    pub steps_this_run: u64,
    pub seconds: f64,
    /// Instances trained on per second.
    pub instances_per_s: f64,
    pub steps_per_s: f64,
    /// Share of the run's time the learner waited for trajectories (idle).
    pub idle_fraction: f64,
    /// Rollouts (trajectories) that reached the learner per second, whatever became of them.
    pub rollouts_received_per_s: f64,
    pub received: u64,
    pub trained: u64,
    pub dropped_stale: u64,
    pub rejected: BTreeMap<String, u64>,
    pub dropped_at_shutdown: u64,
    /// Messages and gRPC calls refused outright, per reason (malformed,
    /// wrong_version, unknown_run, oversized, unauthenticated); not
    /// trajectories, so outside the identity above.
    pub refused_messages: BTreeMap<String, u64>,
    pub actor_restarts: u64,
    pub validation: Option<f64>,
    pub interrupted: bool,
    pub actors: BTreeMap<u32, ActorRecord>,
    pub grpc_address: String,
}

impl StepRecord {
    pub(super) fn to_wire(&self) -> v1::TrainMetrics {
        v1::TrainMetrics {
            step: self.stats.step,
            version: self.version,
            loss: self.stats.loss,
            mean_cost: self.stats.mean_cost,
            best_cost: self.stats.best_cost,
            instances_per_s: self.instances_per_s,
            staleness: self.staleness,
            rejected: self.rejected,
            dropped_stale: self.dropped_stale,
            mean_p_stay: self.mean_p_stay.unwrap_or(f64::NAN),
            mean_importance_weight: self.stats.mean_weight,
            seconds: self.seconds,
            waited_seconds: self.waited_s,
            rejected_by_reason: self.rejected_by_reason.clone().into_iter().collect(),
            refused_messages: self.refused_messages.clone().into_iter().collect(),
            imitation_loss: self.stats.imitation_loss.unwrap_or(f64::NAN),
            target_share: self.stats.target_share.unwrap_or(f64::NAN),
            target_gain: self.stats.target_gain.unwrap_or(f64::NAN),
        }
    }
}

/// The live bar on a terminal; lines every checkpoint (or 30 s) otherwise.
pub(super) struct Progress {
    pub(super) bar: ProgressBar,
    pub(super) tty: bool,
    /// `--inline`: there are no actors, so the line names the mode instead of
    /// counts of actors, staleness and refusals that are always zero.
    inline: bool,
}

impl Progress {
    pub(super) fn new(cfg: &ServeConfig, start_step: u64) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = match (tty, cfg.max_steps) {
            (false, _) => ProgressBar::hidden(),
            (true, Some(m)) => ProgressBar::new(m),
            (true, None) => ProgressBar::new_spinner(),
        };
        bar.set_style(
            ProgressStyle::with_template("[{elapsed_precise}] {bar:25} {pos}/{len} {msg}").expect("template"),
        );
        bar.set_position(start_step);
        Progress {
            bar,
            tty,
            inline: cfg.inline,
        }
    }

    pub(super) fn line(&self, r: &StepRecord, val: Option<f64>) -> String {
        let targets = match (r.stats.target_share, r.stats.target_gain) {
            (Some(share), Some(gain)) => format!(" | targets {:.0}% gain {:.2}%", 100.0 * share, 100.0 * gain),
            _ => String::new(),
        };
        let val = val.map_or("-".into(), |v| format!("{v:.4}"));
        let head = format!(
            "step {} | {:.1} inst/s | cost {:.4} best {:.4}{targets} | val {val}",
            r.stats.step, r.instances_per_s, r.stats.mean_cost, r.stats.best_cost,
        );
        if self.inline {
            return format!("{head} | inline");
        }
        format!(
            "{head} | actors {} | staleness {:.2} | rejected {} | stale {}",
            r.actors, r.staleness, r.rejected, r.dropped_stale
        )
    }

    pub(super) fn step(&self, r: &StepRecord, val: Option<f64>) {
        self.bar.set_position(r.stats.step);
        self.bar.set_message(self.line(r, val));
    }

    pub(super) fn idle(&self, a: &Assembler, actors: usize) {
        if self.tty && self.bar.position() == 0 {
            self.bar.set_message(format!(
                "waiting for trajectories: {} of {} instances, {actors} actors connected",
                a.pending_instances(),
                a.batch_size
            ));
        }
    }
}
