//! The training server: actors deliver trajectories (shared memory or gRPC),
//! the learner checks them, assembles batches, steps, and broadcasts weights.
//!
//! One loop on one thread owns the model, so every decision (accept, drop
//! stale, reject, train) happens in order and is counted in one
//! [`Accounting`]; the transports only move bytes.

use crate::config::ServeConfig;
use crate::supervisor::Supervisor;
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use policy::Backend;
use policy::rollout::{Decode, rollouts_per_instance};
use proto::v1;
use runlog::RunLog;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use training::{Learner, StepStats, Trajectories};
use transport::intake::{Accounting, Assembler, Offer, RejectReason};
use transport::wire::{batch_from_wire, batch_to_wire, model_to_wire};
use transport::{Hub, Inbound, grpc, ipc, unique_id, weights_message};

mod files;
mod refusals;
mod validation;
use files::{final_checkpoint, forget_steps_after, log_name, newest_log};
use refusals::{RefusalLog, all_refused};
use validation::Validation;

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

/// Actors that do not choose an id (`actor --id`) get one from here up, so
/// they never collide with chosen ones (supervised actors are 0..N).
pub const FIRST_ASSIGNED_ID: u32 = 1000;

/// Trains until the budget is spent or `stop` is set (then checkpoints).
pub fn serve(cfg: &ServeConfig, stop: Arc<AtomicBool>) -> Result<Summary> {
    let log_dir = cfg.log_dir();
    let ckpt = log_dir.join("checkpoint");
    std::fs::create_dir_all(&log_dir).with_context(|| format!("log dir {}", log_dir.display()))?;
    let device = Backend::Flex.device().map_err(anyhow::Error::msg)?;
    let resume = cfg.resume || (cfg.resume_if_present && ckpt.join("state.json").exists());
    let mut learner = if resume {
        let l = Learner::load(&ckpt, &device).context("--resume")?;
        eprintln!("learner: resumed {} at step {}", ckpt.display(), l.step);
        l
    } else if let Some(from) = &cfg.init_from {
        let l = Learner::warm_start(from, cfg.optim.clone(), cfg.seed, &device).context("init_from")?;
        if l.model.config() != &cfg.model {
            bail!(
                "init_from: the policy in {} is {}, but the run's [model] is {}; make them agree",
                from.display(),
                serde_json::to_string(l.model.config())?,
                serde_json::to_string(&cfg.model)?
            );
        }
        eprintln!(
            "learner: starting from the policy in {} at step {}, with a fresh optimiser",
            from.display(),
            l.step
        );
        l
    } else {
        Learner::new(&cfg.model, cfg.optim.clone(), cfg.seed, &device)
    };
    // Every optimiser setting is the configuration's, also on resume (a
    // run continued with a changed train.toml); the checkpoint keeps Adam's state.
    learner.reconfigure(cfg.optim.clone()).context("--resume")?;
    std::fs::write(log_dir.join("run.toml"), toml::to_string(cfg)?)?;
    let validation = match &cfg.validate {
        Some(v) => Some(Validation::read(v)?),
        None => None,
    };

    let n = cfg.problem.n_pairs;
    let per_instance = rollouts_per_instance(n, Decode::Sample(n));
    let session = unique_id();
    let run_config = v1::RunConfig {
        protocol_version: proto::PROTOCOL_VERSION,
        run: cfg.run.clone(),
        problem: cfg.problem.to_string(),
        model: Some(model_to_wire(learner.model.config())),
        rollouts_per_instance: per_instance as u32,
        instances_per_batch: cfg.actor_batch as u32,
        seed: learner.seed,
        max_staleness: cfg.max_staleness as u32,
        actor_id: 0,
        session,
        nonce: 0,
        symmetries: cfg.optim.symmetries as u32,
        instances_per_step: cfg.batch_size as u32,
    };
    let first = weights_message(learner.step, learner.weights()?, session, false);
    // One training batch's worth of actor batches may wait in the inbox:
    // with more in flight, trajectories age past --max-staleness in queues
    // and the actors' work is thrown away.
    let max_queued = cfg.batch_size.div_ceil(cfg.actor_batch).max(2);
    let (hub, inbox) = Hub::new(run_config, first, FIRST_ASSIGNED_ID, max_queued);

    // Transports: gRPC on a small runtime, shared memory on its own thread.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let addr = format!("{}:{}", cfg.bind, cfg.port);
    let listener = rt
        .block_on(tokio::net::TcpListener::bind(&addr))
        .with_context(|| format!("gRPC: cannot listen on {addr} (port in use? try --port 0 for any free port)"))?;
    let grpc_address = listener.local_addr()?.to_string();
    let (shutdown_tx, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
    let security = cfg.grpc_options()?;
    let tls = match &security.tls {
        None => "",
        Some(t) if t.client_ca_pem.is_some() => " over mutual TLS",
        Some(_) => " over TLS",
    };
    let token = if security.token.is_some() {
        " with an auth token"
    } else {
        ""
    };
    let admits = format!("{tls}{token}");
    let server = rt.spawn(grpc::serve(hub.clone(), listener, security, async {
        let _ = shutdown_rx.await;
    }));
    let ipc_stop = Arc::new(AtomicBool::new(false));
    let ipc_thread = ipc::serve_learner(hub.clone(), ipc_stop.clone())?;
    crate::config::warn_symmetries(cfg.problem, cfg.optim.symmetries);
    eprintln!(
        "learner: run `{}` ({}), gRPC on {grpc_address}{} (actor --learner http://HOST:PORT --run {0}), \
         shared memory for local actors (actor --run {0}); logs in {}",
        cfg.run,
        cfg.problem,
        admits,
        log_dir.display()
    );
    let mut supervisor = if cfg.actors > 0 {
        eprintln!(
            "learner: {} local actors, {} workers and {} compute threads each, at niceness {} \
             (--workers-per-actor, --actor-threads, --actor-nice)",
            cfg.actors,
            cfg.workers_per_actor,
            crate::supervisor::actor_threads(cfg),
            cfg.actor_nice
        );
        Some(Supervisor::start(cfg, &log_dir)?)
    } else {
        None
    };

    let previous_log = newest_log(&log_dir);
    let log_name = log_name(&log_dir, learner.step);
    let mut log = RunLog::create(&log_dir.join(&log_name))?;
    log.event(&v1::RunEvent {
        step: learner.step,
        kind: "config".into(),
        text: toml::to_string(cfg)?,
        ..Default::default()
    })?;
    if resume {
        let logged = forget_steps_after(&log_dir.join("metrics.jsonl"), learner.step)?;
        let lost = logged.saturating_sub(learner.step);
        let continues = previous_log.map_or("no earlier log".into(), |p| p.display().to_string());
        let text = format!(
            "continues {continues} from its checkpoint at step {}; {lost} later steps of it were lost and are redone",
            learner.step
        );
        eprintln!("learner: {log_name} {text}");
        log.event(&v1::RunEvent {
            step: learner.step,
            kind: "resumed".into(),
            text,
            ..Default::default()
        })?;
    }
    if !resume && let Some(from) = &cfg.init_from {
        log.event(&v1::RunEvent {
            step: learner.step,
            kind: "initialised".into(),
            text: format!(
                "starts from the policy in {} at step {}, with a fresh optimiser",
                from.display(),
                learner.step
            ),
            ..Default::default()
        })?;
    }
    log.end_step()?;
    // A resumed run continues the file; a fresh one into the same dir starts it anew.
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(resume)
        .truncate(!resume)
        .open(log_dir.join("metrics.jsonl"))?;
    let mut intake = Intake {
        n,
        per_instance,
        assembler: Assembler::new(cfg.batch_size, cfg.max_staleness).with_symmetries(cfg.optim.symmetries),
        actors: BTreeMap::new(),
        p_stay: Vec::new(),
        events: Vec::new(),
    };
    let start = Instant::now();
    let start_step = learner.step;
    let mut last_val: Option<f64> = None;
    let mut refusal_log = RefusalLog::default();
    let mut evaluated_at: Option<u64> = None;
    let mut failed_checkpoint: Option<Instant> = None;
    let progress = Progress::new(cfg, start_step);
    let mut last_line = Instant::now();

    let budget_left = |learner: &Learner| {
        cfg.max_steps.is_none_or(|m| learner.step < m)
            && cfg.max_time.is_none_or(|t| start.elapsed().as_secs_f64() < t)
            && cfg
                .max_epochs
                .is_none_or(|e| ((learner.step * cfg.batch_size as u64) as f64) < e * cfg.epoch_size as f64)
    };
    let mut step_started = Instant::now();
    let (mut waited, mut waited_total) = (Duration::ZERO, Duration::ZERO);
    while budget_left(&learner) && !stop.load(Ordering::Relaxed) {
        hub.tick();
        for (actor, instances) in hub.expired_credit() {
            let text = format!(
                "actor {actor} held credit for {instances} instances without delivering; granted to the others"
            );
            eprintln!("learner: {text}");
            intake.events.push(v1::RunEvent {
                step: learner.step,
                kind: "credit_expired".into(),
                text,
                actor_id: actor,
                ..Default::default()
            });
        }
        let wait_started = Instant::now();
        let arrived = inbox.recv_timeout(Duration::from_millis(100));
        waited += wait_started.elapsed();
        match arrived {
            Ok(inb) => intake.receive(&hub, inb, learner.step),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
        // Only up to a step's worth: what stays in the (bounded) inbox holds
        // the actors back instead of piling up in the assembler.
        while intake.assembler.pending_instances() < cfg.batch_size {
            let Ok(inb) = inbox.try_recv() else { break };
            intake.receive(&hub, inb, learner.step);
        }
        let taken = intake.assembler.take(learner.step);
        if taken.is_some() {
            // Credit from now on is for the batch trained at the weights this step makes.
            hub.begin_step(learner.step + 1);
        }
        // What was taken or went stale in the assembler no longer holds the window.
        hub.set_pending(intake.assembler.pending_instances());
        if let Some(batches) = taken {
            let version = learner.step;
            let staleness = batches
                .iter()
                .map(|b| (version - b.weights_version.min(version)) as f64 * b.instances.len() as f64)
                .sum::<f64>()
                / cfg.batch_size as f64;
            let stats = learner.train_step(&Trajectories::from_actor_batches(&batches));
            if sampled(learner.step, cfg.episode_sampling) {
                for b in &batches {
                    log.episodes(&v1::TrainedBatch {
                        step: learner.step,
                        batch: Some(batch_to_wire(b, &cfg.run, 0, f64::NAN)),
                    })?;
                }
            }
            let weights = weights_message(learner.step, learner.weights()?, session, false);
            let sha256 = weights.sha256.clone();
            hub.publish(weights);
            let secs = step_started.elapsed().as_secs_f64();
            step_started = Instant::now();
            let acc = &intake.assembler.accounting;
            let record = StepRecord {
                stats,
                version: learner.step,
                instances_per_s: cfg.batch_size as f64 / secs.max(1e-9),
                staleness,
                mean_p_stay: take_mean(&mut intake.p_stay),
                rejected: acc.rejected_total(),
                rejected_by_reason: by_reason(acc).filter(|r| r.1 > 0).collect(),
                refused_messages: all_refused(&hub).into_iter().filter(|r| r.1 > 0).collect(),
                dropped_stale: acc.dropped_stale,
                actors: hub.connected_actors(),
                seconds: start.elapsed().as_secs_f64(),
                waited_s: waited.as_secs_f64(),
            };
            waited_total += std::mem::take(&mut waited);
            // The MCAP log first, flushed: a kill between the two writes then
            // leaves metrics.jsonl (which resuming trims to the checkpoint) a
            // step behind the log, never ahead of it.
            log.metrics(&record.to_wire())?;
            log.end_step()?;
            writeln!(metrics, "{}", serde_json::to_string(&record)?)?;
            // A failed checkpoint (disk full, directory gone) is retried at
            // later steps, at most every 10 s; training goes on meanwhile.
            let due = learner.step % cfg.checkpoint_every.max(1) == 0
                || failed_checkpoint.is_some_and(|t: Instant| t.elapsed() > Duration::from_secs(10));
            let mut checkpoint = false;
            if due {
                let event = match learner.save(&ckpt) {
                    Ok(()) => {
                        checkpoint = true;
                        failed_checkpoint = None;
                        v1::RunEvent {
                            step: learner.step,
                            kind: "checkpoint".into(),
                            text: ckpt.display().to_string(),
                            ..Default::default()
                        }
                    }
                    Err(e) => {
                        eprintln!(
                            "learner: checkpoint at step {} failed: {e}; training goes on and it is retried \
                             (the last good checkpoint is intact)",
                            learner.step
                        );
                        failed_checkpoint = Some(Instant::now());
                        v1::RunEvent {
                            step: learner.step,
                            kind: "checkpoint_failed".into(),
                            text: e.to_string(),
                            ..Default::default()
                        }
                    }
                };
                log.event(&event)?;
            }
            log.weights(&v1::WeightsInfo {
                version: learner.step,
                sha256,
                checkpoint: if checkpoint {
                    ckpt.display().to_string()
                } else {
                    String::new()
                },
            })?;
            for e in intake
                .events
                .drain(..)
                .chain(refusal_log.new_events(&hub, learner.step))
            {
                log.event(&e)?;
            }
            if cfg.eval_every > 0
                && learner.step % cfg.eval_every == 0
                && let Some(v) = &validation
            {
                let r = v.run(&learner);
                last_val = Some(r.mean_cost);
                evaluated_at = Some(learner.step);
                log.eval(&r)?;
            }
            log.end_step()?;
            progress.step(&record, last_val);
            if !progress.tty && (checkpoint || last_line.elapsed() > Duration::from_secs(30)) {
                eprintln!("{}", progress.line(&record, last_val));
                last_line = Instant::now();
            }
        } else {
            progress.idle(&intake.assembler, hub.connected_actors());
        }
    }
    let interrupted = stop.load(Ordering::Relaxed);
    progress.bar.finish_and_clear();

    // Whatever arrived but was not trained on is counted, never silently lost:
    // once the intake is closed nothing more enters the inbox (later arrivals
    // are counted by the hub, added below), so this drain sees all of it.
    hub.close_intake();
    while let Ok(inb) = inbox.try_recv() {
        intake.receive(&hub, inb, learner.step);
    }
    intake.assembler.shutdown();
    let ckpt = final_checkpoint(&learner, &ckpt, &cfg.run)?;
    let steps_this_run = learner.step - start_step;
    let seconds = start.elapsed().as_secs_f64();
    eprintln!(
        "learner: {} at step {} ({steps_this_run} steps in {seconds:.1} s); checkpoint in {}",
        if interrupted { "interrupted" } else { "finished" },
        learner.step,
        ckpt.display()
    );
    // The weights at the end were validated already when the last step was
    // an --eval-every one, or when this run trained nothing (a resume at its budget).
    let validated = evaluated_at == Some(learner.step) || steps_this_run == 0;
    if !interrupted
        && !validated
        && let Some(v) = &validation
    {
        let r = v.run(&learner);
        last_val = Some(r.mean_cost);
        log.eval(&r)?;
    }
    // Tell actors the run is over, give them a moment, then stop serving;
    // then the count of what arrived after the intake closed is final.
    hub.finish();
    let _ = ipc_thread.join();
    let restarts = supervisor.as_mut().map_or(0, |s| s.stop());
    let _ = shutdown_tx.send(());
    rt.block_on(async {
        let _ = tokio::time::timeout(Duration::from_secs(2), server).await;
    });
    rt.shutdown_timeout(Duration::from_millis(200));
    intake.assembler.count_dropped_at_shutdown(hub.late_trajectories());

    for e in intake
        .events
        .drain(..)
        .chain(refusal_log.new_events(&hub, learner.step))
    {
        log.event(&e)?;
    }
    let acc = &intake.assembler.accounting;
    log.event(&v1::RunEvent {
        step: learner.step,
        kind: "finished".into(),
        text: if interrupted { "interrupted" } else { "budget reached" }.into(),
        accounting: Some(v1::Accounting {
            received: acc.received,
            trained: acc.trained,
            dropped_stale: acc.dropped_stale,
            rejected: by_reason(acc).collect(),
            dropped_at_shutdown: acc.dropped_at_shutdown,
            refused_messages: all_refused(&hub).into_iter().collect(),
        }),
        ..Default::default()
    })?;
    log.finish()?;
    if let (Some(c), Some(v)) = (last_val, &cfg.validate) {
        eprintln!("learner: validation {}: greedy mean cost {c:.4}", v.display());
    }

    let acc: Accounting = intake.assembler.accounting.clone();
    let summary = Summary {
        run: cfg.run.clone(),
        steps: learner.step,
        steps_this_run,
        seconds,
        instances_per_s: (steps_this_run * cfg.batch_size as u64) as f64 / seconds.max(1e-9),
        steps_per_s: steps_this_run as f64 / seconds.max(1e-9),
        idle_fraction: (waited_total + waited).as_secs_f64() / seconds.max(1e-9),
        rollouts_received_per_s: acc.received as f64 / seconds.max(1e-9),
        received: acc.received,
        trained: acc.trained,
        dropped_stale: acc.dropped_stale,
        rejected: by_reason(&acc).collect(),
        dropped_at_shutdown: acc.dropped_at_shutdown,
        refused_messages: all_refused(&hub),
        actor_restarts: restarts,
        validation: last_val,
        interrupted,
        actors: intake.actors,
        grpc_address,
    };
    std::fs::write(log_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    Ok(summary)
}

/// Everything that arrived: the assembler with its counts, per-actor records
/// and the gate means of the batches queued for the next step.
struct Intake {
    n: usize,
    per_instance: usize,
    assembler: Assembler,
    actors: BTreeMap<u32, ActorRecord>,
    p_stay: Vec<(usize, f64)>,
    /// For the log's /events: joins and rejections since the last step.
    events: Vec<v1::RunEvent>,
}

impl Intake {
    /// Decodes, checks and queues one arrival, keeping every count and
    /// noting joins and rejections for the log.
    fn receive(&mut self, hub: &Hub, inb: Inbound, version: u64) {
        let m = &inb.batch;
        let (actor, worker, p) = (m.actor_id, m.worker_id, m.mean_p_stay);
        if !self.actors.contains_key(&actor) {
            self.events.push(v1::RunEvent {
                step: version,
                kind: "actor_joined".into(),
                actor_id: actor,
                ..Default::default()
            });
        }
        let rec = self.actors.entry(actor).or_default();
        rec.batches += 1;
        rec.trajectories += m.rollouts.len() as u64;
        if rec.first_batch_version.is_none() {
            rec.first_batch_version = Some(m.weights_version);
            rec.version_at_first_batch = Some(version);
        }
        let offer = match batch_from_wire(m) {
            Err(r) => {
                self.assembler.count_rejected(m.rollouts.len() as u64, r.reason);
                Offer::Rejected(r)
            }
            Ok(b) => {
                let instances = b.instances.len();
                let o = self.assembler.offer(b, version, self.n, self.per_instance);
                if o == Offer::Queued && p.is_finite() {
                    self.p_stay.push((instances, p));
                }
                o
            }
        };
        hub.took(m.instances.len(), self.assembler.pending_instances());
        if let Some(t) = inb.tally {
            let counter = match offer {
                Offer::Queued => &t.accepted,
                Offer::DroppedStale { .. } => &t.dropped_stale,
                Offer::Rejected(_) => &t.rejected,
            };
            counter.fetch_add(1, Ordering::Relaxed);
            t.processed.fetch_add(1, Ordering::Relaxed);
        }
        if let Offer::Rejected(r) = offer {
            rec.rejected_batches += 1;
            eprintln!("learner: rejected a batch of actor {actor} worker {worker}: {r}");
            self.events.push(v1::RunEvent {
                step: version,
                kind: "rejected".into(),
                text: r.detail,
                actor_id: actor,
                reason: r.reason.name().into(),
                ..Default::default()
            });
        }
    }
}

/// Rejected trajectories by reason name, for summary.json and the MCAP log.
fn by_reason(acc: &Accounting) -> impl Iterator<Item = (String, u64)> + '_ {
    RejectReason::ALL
        .iter()
        .zip(acc.rejected)
        .map(|(r, c)| (r.name().to_string(), c))
}

fn take_mean(v: &mut Vec<(usize, f64)>) -> Option<f64> {
    let w: usize = v.iter().map(|x| x.0).sum();
    let mean = (w > 0).then(|| v.iter().map(|x| x.0 as f64 * x.1).sum::<f64>() / w as f64);
    v.clear();
    mean
}

/// Whether step `step`'s episodes are logged at sampling rate `rate`
/// (deterministic: rate 0.25 logs every fourth step).
fn sampled(step: u64, rate: f64) -> bool {
    (step as f64 * rate).floor() > ((step - 1) as f64 * rate).floor()
}

impl StepRecord {
    fn to_wire(&self) -> v1::TrainMetrics {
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
        }
    }
}

/// The live bar on a terminal; lines every checkpoint (or 30 s) otherwise.
struct Progress {
    bar: ProgressBar,
    tty: bool,
}

impl Progress {
    fn new(cfg: &ServeConfig, start_step: u64) -> Self {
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
        Progress { bar, tty }
    }

    fn line(&self, r: &StepRecord, val: Option<f64>) -> String {
        format!(
            "step {} | {:.1} inst/s | cost {:.4} best {:.4} | val {} | actors {} | staleness {:.2} | rejected {} | stale {}",
            r.stats.step,
            r.instances_per_s,
            r.stats.mean_cost,
            r.stats.best_cost,
            val.map_or("-".into(), |v| format!("{v:.4}")),
            r.actors,
            r.staleness,
            r.rejected,
            r.dropped_stale
        )
    }

    fn step(&self, r: &StepRecord, val: Option<f64>) {
        self.bar.set_position(r.stats.step);
        self.bar.set_message(self.line(r, val));
    }

    fn idle(&self, a: &Assembler, actors: usize) {
        if self.tty && self.bar.position() == 0 {
            self.bar.set_message(format!(
                "waiting for trajectories: {} of {} instances, {actors} actors connected",
                a.pending_instances(),
                a.batch_size
            ));
        }
    }
}
