//! The training server: actors deliver trajectories (shared memory or gRPC),
//! the learner checks them, assembles batches, steps, and broadcasts weights.
//!
//! One loop on one thread owns the model, so every decision (accept, drop
//! stale, reject, train) happens in order and is counted in one
//! [`transport::intake::Accounting`]; the transports only move bytes.
//! [`Server::run`] is that loop, the algorithm of the run; start-up
//! (`start.rs`) and shutdown (`finish.rs`) are beside it.

use crate::config::ServeConfig;
use crate::supervisor::Supervisor;
use anyhow::Result;
use policy::sampling::ActorBatch;
use proto::v1;
use runlog::RunLog;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use training::{Learner, StepStats, Trajectories};
use transport::wire::batch_to_wire;
use transport::{Hub, Inbound, weights_message};

mod files;
mod finish;
mod intake;
mod records;
mod refusals;
mod start;
mod validation;
use intake::{Intake, by_reason, take_mean};
use records::Progress;
pub use records::{ActorRecord, StepRecord, Summary};
use refusals::{RefusalLog, all_refused};
use start::Transports;
use validation::Validation;

/// Actors that do not choose an id (`actor --id`) get one from here up, so
/// they never collide with chosen ones (supervised actors are 0..N).
pub const FIRST_ASSIGNED_ID: u32 = 1000;

/// Trains until the budget is spent or `stop` is set (then checkpoints).
pub fn serve(cfg: &ServeConfig, stop: Arc<AtomicBool>) -> Result<Summary> {
    let mut server = Server::start(cfg, stop)?;
    server.run()?;
    server.finish()
}

/// A running training server: the learner, the hub its transports feed, the
/// local actors, the log, and the run's counters.
struct Server<'a> {
    cfg: &'a ServeConfig,
    stop: Arc<AtomicBool>,
    learner: Learner,
    validation: Option<Validation>,
    /// This learner process's id, in every weights message.
    session: u64,
    hub: Arc<Hub>,
    inbox: std::sync::mpsc::Receiver<Inbound>,
    /// Every sender of the inbox is gone (the transports stopped).
    inbox_closed: bool,
    /// Taken at shutdown.
    transports: Option<Transports>,
    grpc_address: String,
    supervisor: Option<Supervisor>,
    log: RunLog,
    /// `metrics.jsonl`
    metrics: std::fs::File,
    intake: Intake,
    log_dir: std::path::PathBuf,
    ckpt: std::path::PathBuf,
    clock: Clock,
    progress: Progress,
    refusal_log: RefusalLog,
    last_val: Option<f64>,
    evaluated_at: Option<u64>,
    /// When the last checkpoint failed, if the one after it has not succeeded.
    failed_checkpoint: Option<Instant>,
    /// When the last progress line went out (off a terminal).
    last_line: Instant,
}

/// The run's time: since start, since the last step, and waiting for trajectories.
struct Clock {
    start: Instant,
    start_step: u64,
    step_started: Instant,
    /// Waited since the last step.
    waited: Duration,
    /// Waited before the last step.
    waited_total: Duration,
}

impl Clock {
    fn new(start_step: u64) -> Self {
        Clock {
            start: Instant::now(),
            start_step,
            step_started: Instant::now(),
            waited: Duration::ZERO,
            waited_total: Duration::ZERO,
        }
    }
}

impl Server<'_> {
    /// The run: take a batch, train on it, publish the weights, log the
    /// step, checkpoint and evaluate when due; until the budget is spent or
    /// the run is stopped.
    fn run(&mut self) -> Result<()> {
        while self.budget_left() && !self.stop.load(Ordering::Relaxed) && !self.inbox_closed {
            let (stats, batches, staleness) = if self.cfg.inline {
                let (stats, batches) = self.inline_step();
                (stats, batches, 0.0)
            } else {
                self.write_off_expired_credit();
                let Some(batches) = self.take_batch() else {
                    self.progress.idle(&self.intake.assembler, self.hub.connected_actors());
                    continue;
                };
                let staleness = self.staleness(&batches);
                let stats = self.learner.train_step(&Trajectories::from_actor_batches(&batches));
                (stats, batches, staleness)
            };
            self.log_episodes(&batches)?;
            let sha256 = self.publish_weights()?;
            let record = self.record(stats, staleness);
            self.log_step(&record)?;
            let checkpointed = self.checkpoint_if_due()?;
            self.log_weights(sha256, checkpointed)?;
            self.evaluate_if_due()?;
            self.log.end_step()?;
            self.report(&record, checkpointed);
        }
        Ok(())
    }

    fn budget_left(&self) -> bool {
        let (cfg, step) = (self.cfg, self.learner.step);
        cfg.max_steps.is_none_or(|m| step < m)
            && cfg
                .max_time
                .is_none_or(|t| self.clock.start.elapsed().as_secs_f64() < t)
            && cfg
                .max_epochs
                .is_none_or(|e| ((step * cfg.batch_size as u64) as f64) < e * cfg.epoch_size as f64)
    }

    /// Credit an actor held without delivering goes to the others; say so.
    fn write_off_expired_credit(&mut self) {
        self.hub.tick();
        for (actor, instances) in self.hub.expired_credit() {
            let text = format!(
                "actor {actor} held credit for {instances} instances without delivering; granted to the others"
            );
            eprintln!("learner: {text}");
            self.intake.events.push(v1::RunEvent {
                step: self.learner.step,
                kind: "credit_expired".into(),
                text,
                actor_id: actor,
                ..Default::default()
            });
        }
    }

    /// Receives what arrived (waiting up to 0.1 s for something) and takes a
    /// training batch if one is complete.
    fn take_batch(&mut self) -> Option<Vec<ActorBatch>> {
        let wait_started = Instant::now();
        let arrived = self.inbox.recv_timeout(Duration::from_millis(100));
        self.clock.waited += wait_started.elapsed();
        match arrived {
            Ok(inb) => self.intake.receive(&self.hub, inb, self.learner.step),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            // Every sender gone: nothing more can come, so the run ends.
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => self.inbox_closed = true,
        }
        // Only up to a step's worth: what stays in the (bounded) inbox holds
        // the actors back instead of piling up in the assembler.
        while self.intake.assembler.pending_instances() < self.cfg.batch_size {
            let Ok(inb) = self.inbox.try_recv() else { break };
            self.intake.receive(&self.hub, inb, self.learner.step);
        }
        let taken = self.intake.assembler.take(self.learner.step);
        if taken.is_some() {
            // Credit from now on is for the batch trained at the weights this step makes.
            self.hub.begin_step(self.learner.step + 1);
        }
        // What was taken or went stale in the assembler no longer holds the window.
        self.hub.set_pending(self.intake.assembler.pending_instances());
        taken
    }

    /// `--inline`: the learner samples the step's rollouts itself, from the
    /// instance stream `learner train` draws (actor 0, worker 0), so nothing
    /// is waited for and nothing goes stale. Returns the step's statistics
    /// and what it trained on, as an actor batch for the episode log.
    fn inline_step(&mut self) -> (StepStats, Vec<ActorBatch>) {
        let s = training::single_process_step(&mut self.learner, self.cfg.problem, self.cfg.batch_size);
        if let Some(p) = s.batch.mean_p_stay {
            self.intake.p_stay.push((s.instances.len(), p));
        }
        // Its own rollouts count as received, so the run's accounting
        // (received = trained + stale + rejected + dropped) holds as with actors.
        let acc = &mut self.intake.assembler.accounting;
        acc.received += s.batch.rollouts.len() as u64;
        acc.trained += s.batch.rollouts.len() as u64;
        let mut batch = ActorBatch::from_rollouts(s.id, s.version, s.instances, &s.batch);
        batch.targets = s.targets;
        (s.stats, vec![batch])
    }

    /// Mean versions behind the learner of the batch's instances.
    fn staleness(&self, batches: &[ActorBatch]) -> f64 {
        let version = self.learner.step;
        batches
            .iter()
            .map(|b| (version - b.weights_version.min(version)) as f64 * b.instances.len() as f64)
            .sum::<f64>()
            / self.cfg.batch_size as f64
    }

    /// The trajectories just trained on, at `--episode-sampling`'s rate.
    fn log_episodes(&mut self, batches: &[ActorBatch]) -> Result<()> {
        if sampled(self.learner.step, self.cfg.episode_sampling) {
            for b in batches {
                self.log.episodes(&v1::TrainedBatch {
                    step: self.learner.step,
                    batch: Some(batch_to_wire(b, &self.cfg.run, 0, f64::NAN)),
                })?;
            }
        }
        Ok(())
    }

    /// Broadcasts the new weights; returns their SHA-256.
    fn publish_weights(&mut self) -> Result<Vec<u8>> {
        let weights = weights_message(self.learner.step, self.learner.weights()?, self.session, false);
        let sha256 = weights.sha256.clone();
        self.hub.publish(weights);
        Ok(sha256)
    }

    /// The step's line of `metrics.jsonl` (and `/train/metrics`).
    fn record(&mut self, stats: StepStats, staleness: f64) -> StepRecord {
        let secs = self.clock.step_started.elapsed().as_secs_f64();
        self.clock.step_started = Instant::now();
        let acc = &self.intake.assembler.accounting;
        let record = StepRecord {
            stats,
            version: self.learner.step,
            instances_per_s: self.cfg.batch_size as f64 / secs.max(1e-9),
            staleness,
            mean_p_stay: take_mean(&mut self.intake.p_stay),
            rejected: acc.rejected_total(),
            rejected_by_reason: by_reason(acc).filter(|r| r.1 > 0).collect(),
            refused_messages: all_refused(&self.hub).into_iter().filter(|r| r.1 > 0).collect(),
            dropped_stale: acc.dropped_stale,
            actors: self.hub.connected_actors(),
            seconds: self.clock.start.elapsed().as_secs_f64(),
            waited_s: self.clock.waited.as_secs_f64(),
        };
        self.clock.waited_total += std::mem::take(&mut self.clock.waited);
        record
    }

    /// The MCAP log first, flushed: a kill between the two writes then
    /// leaves metrics.jsonl (which resuming trims to the checkpoint) a step
    /// behind the log, never ahead of it.
    fn log_step(&mut self, record: &StepRecord) -> Result<()> {
        self.log.metrics(&record.to_wire())?;
        self.log.end_step()?;
        writeln!(self.metrics, "{}", serde_json::to_string(record)?)?;
        Ok(())
    }

    /// Every `--checkpoint-every` steps. A failed checkpoint (disk full,
    /// directory gone) is retried at later steps, at most every 10 s;
    /// training goes on meanwhile. Returns whether one was written.
    fn checkpoint_if_due(&mut self) -> Result<bool> {
        let step = self.learner.step;
        let due = step.is_multiple_of(self.cfg.checkpoint_every.max(1))
            || self
                .failed_checkpoint
                .is_some_and(|t| t.elapsed() > Duration::from_secs(10));
        if !due {
            return Ok(false);
        }
        let (written, kind, text) = match self.learner.save(&self.ckpt) {
            Ok(()) => {
                self.failed_checkpoint = None;
                (true, "checkpoint", self.ckpt.display().to_string())
            }
            Err(e) => {
                eprintln!(
                    "learner: checkpoint at step {step} failed: {e}; training goes on and it is retried \
                     (the last good checkpoint is intact)"
                );
                self.failed_checkpoint = Some(Instant::now());
                (false, "checkpoint_failed", e.to_string())
            }
        };
        self.log.event(&v1::RunEvent {
            step,
            kind: kind.into(),
            text,
            ..Default::default()
        })?;
        Ok(written)
    }

    /// The new weights' version and hash (with the checkpoint that holds
    /// them, if any), then the step's joins, rejections and refusals.
    fn log_weights(&mut self, sha256: Vec<u8>, checkpointed: bool) -> Result<()> {
        self.log.weights(&v1::WeightsInfo {
            version: self.learner.step,
            sha256,
            checkpoint: if checkpointed {
                self.ckpt.display().to_string()
            } else {
                String::new()
            },
        })?;
        self.log_events()
    }

    /// What the intake and the hub noted since the last step, to `/events`.
    fn log_events(&mut self) -> Result<()> {
        let refusals = self.refusal_log.new_events(&self.hub, self.learner.step);
        let step = self.learner.step;
        let shared: Vec<v1::RunEvent> = self
            .hub
            .take_shared_ids()
            .into_iter()
            .map(|(actor, open)| {
                let text = format!(
                    "actor id {actor}: {open} gRPC connections open at once. Either a restarted actor whose \
                 old connection has not closed yet (it will), or actors started with the same --id, which \
                 then share one credit account: give each its own --id, or leave --id out"
                );
                eprintln!("learner: {text}");
                v1::RunEvent {
                    step,
                    kind: "id_shared".into(),
                    actor_id: actor,
                    text,
                    ..Default::default()
                }
            })
            .collect();
        for e in self.intake.events.drain(..).chain(refusals).chain(shared) {
            self.log.event(&e)?;
        }
        Ok(())
    }

    /// Every `--eval-every` steps, on the validation set.
    fn evaluate_if_due(&mut self) -> Result<()> {
        let step = self.learner.step;
        if self.cfg.eval_every > 0
            && step.is_multiple_of(self.cfg.eval_every)
            && let Some(v) = &self.validation
        {
            let r = v.run(&self.learner);
            self.last_val = Some(r.mean_cost);
            self.evaluated_at = Some(step);
            self.log.eval(&r)?;
        }
        Ok(())
    }

    /// The bar on a terminal; otherwise a line per checkpoint or 30 s.
    fn report(&mut self, record: &StepRecord, checkpointed: bool) {
        self.progress.step(record, self.last_val);
        if !self.progress.tty && (checkpointed || self.last_line.elapsed() > Duration::from_secs(30)) {
            eprintln!("{}", self.progress.line(record, self.last_val));
            self.last_line = Instant::now();
        }
    }
}

/// Whether step `step`'s episodes are logged at sampling rate `rate`
/// (deterministic: rate 0.25 logs every fourth step).
fn sampled(step: u64, rate: f64) -> bool {
    (step as f64 * rate).floor() > ((step - 1) as f64 * rate).floor()
}
