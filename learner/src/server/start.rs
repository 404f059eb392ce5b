//! Start-up: the learner (fresh, resumed, or from a policy), the hub and the
//! transports that feed it, the local actors, and the run's log files.

use super::intake::Intake;
use super::records::Progress;
use super::validation::Validation;
use super::{Clock, FIRST_ASSIGNED_ID, Server};
use crate::config::ServeConfig;
use crate::supervisor::Supervisor;
use anyhow::{Context, Result, bail};
use policy::rollout::{Decode, rollouts_per_instance};
use proto::v1;
use runlog::RunLog;
use runlog::live::LiveTopics;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};
use training::Learner;
use transport::intake::Assembler;
use transport::live::{self, LiveOptions, LiveServer};
use transport::wire::model_to_wire;
use transport::{Hub, Inbound, grpc, ipc, unique_id, weights_message};

use super::files::{forget_steps_after, log_name, newest_log};

impl<'a> Server<'a> {
    /// Everything a run needs before its first step, in the order a reader
    /// would check it: the model, the transports, the actors, the log.
    pub(super) fn start(cfg: &'a ServeConfig, stop: Arc<AtomicBool>) -> Result<Self> {
        let log_dir = cfg.log_dir();
        let ckpt = log_dir.join("checkpoint");
        std::fs::create_dir_all(&log_dir).with_context(|| format!("log dir {}", log_dir.display()))?;
        let resume = cfg.resume || (cfg.resume_if_present && ckpt.join("state.json").exists());
        let learner = open_learner(cfg, &ckpt, resume)?;
        std::fs::write(log_dir.join("run.toml"), toml::to_string(cfg)?)?;
        let validation = cfg.validate.as_deref().map(Validation::read).transpose()?;
        let n = cfg.problem.n_pairs;
        let per_instance = rollouts_per_instance(n, Decode::Sample(n));
        let session = unique_id();
        let (hub, inbox) = open_hub(cfg, &learner, session, per_instance)?;
        let transports = Transports::start(cfg, &hub)?;
        crate::config::warn_symmetries(cfg.problem, cfg.optim.symmetries);
        if cfg.inline {
            eprintln!(
                "learner: run `{}` ({}), inline: the learner samples its own rollouts and serves no actors; \
                 logs in {}",
                cfg.run,
                cfg.problem,
                log_dir.display()
            );
        } else {
            eprintln!(
                "learner: run `{}` ({}), gRPC on {}{} (actor --learner http://HOST:PORT --run {0}), \
                 shared memory for local actors (actor --run {0}); logs in {}",
                cfg.run,
                cfg.problem,
                transports.grpc_address,
                transports.admits,
                log_dir.display()
            );
        }
        if let Some(line) = transports.live_line() {
            eprintln!("{line}");
        }
        let supervisor = start_actors(cfg, &log_dir)?;
        let live = transports.live.as_ref().map(|(_, topics)| topics.clone());
        let log = open_log(cfg, &log_dir, &learner, resume, live)?;
        // A resumed run continues the file; a fresh one into the same dir starts it anew.
        let metrics = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(resume)
            .truncate(!resume)
            .open(log_dir.join("metrics.jsonl"))?;
        let intake = Intake {
            n,
            per_instance,
            assembler: Assembler::new(cfg.batch_size, cfg.max_staleness)
                .with_symmetries(cfg.optim.symmetries)
                .with_route(cfg.problem.route),
            actors: BTreeMap::new(),
            p_stay: Vec::new(),
            events: Vec::new(),
        };
        let progress = Progress::new(cfg, learner.step);
        Ok(Server {
            cfg,
            stop,
            clock: Clock::new(learner.step),
            learner,
            validation,
            session,
            hub,
            inbox,
            inbox_closed: false,
            grpc_address: transports.grpc_address.clone(),
            transports: Some(transports),
            supervisor,
            log,
            metrics,
            intake,
            log_dir,
            ckpt,
            progress,
            refusal_log: Default::default(),
            last_val: None,
            evaluated_at: None,
            failed_checkpoint: None,
            last_line: Instant::now(),
        })
    }
}

/// The learner the run trains: its checkpoint when resuming, else the
/// policy of `init_from` with a fresh optimiser, else a new one. Every
/// optimiser setting is the configuration's, also on resume (a run
/// continued with a changed train.toml); the checkpoint keeps Adam's state.
fn open_learner(cfg: &ServeConfig, ckpt: &Path, resume: bool) -> Result<Learner> {
    let device = cfg.backend.device().map_err(anyhow::Error::msg).context("backend")?;
    let mut learner = if resume {
        let l = Learner::load(ckpt, &device).context("--resume")?;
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
    learner.reconfigure(cfg.optim.clone()).context("--resume")?;
    Ok(learner)
}

/// The hub, holding the run's config and the learner's current weights for
/// every actor that joins.
fn open_hub(
    cfg: &ServeConfig,
    learner: &Learner,
    session: u64,
    per_instance: usize,
) -> Result<(Arc<Hub>, std::sync::mpsc::Receiver<Inbound>)> {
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
        make_targets: cfg.optim.actors_make_targets(),
        heuristic_share: cfg.optim.imitation_heuristic,
    };
    let first = weights_message(learner.step, learner.weights()?, session, false);
    // One training batch's worth of actor batches may wait in the inbox:
    // with more in flight, trajectories age past --max-staleness in queues
    // and the actors' work is thrown away.
    let max_queued = cfg.batch_size.div_ceil(cfg.actor_batch).max(2);
    Ok(Hub::new(run_config, first, FIRST_ASSIGNED_ID, max_queued))
}

/// gRPC on a small runtime and shared memory on its own thread, both
/// feeding the hub (neither with `--inline`, which serves no actors).
pub(super) struct Transports {
    rt: tokio::runtime::Runtime,
    actors: Option<ActorTransports>,
    /// Where gRPC listens ("" with `--inline`).
    pub(super) grpc_address: String,
    /// How gRPC admits actors, for the start-up line: "", " over TLS", ...
    admits: String,
    /// `--live`: the Foxglove WebSocket server and the topics it serves.
    live: Option<(LiveServer, Arc<LiveTopics>)>,
}

/// What serves the actors: gRPC's task and shared memory's thread.
struct ActorTransports {
    /// gRPC's serving task; its error as text.
    server: tokio::task::JoinHandle<Result<(), String>>,
    shutdown: tokio::sync::oneshot::Sender<()>,
    ipc_thread: std::thread::JoinHandle<()>,
}

impl Transports {
    fn start(cfg: &ServeConfig, hub: &Arc<Hub>) -> Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let security = cfg.grpc_options()?;
        let live = match cfg.live {
            None => None,
            Some(port) => {
                let topics = Arc::new(LiveTopics::new()?);
                let options = LiveOptions {
                    bind: cfg.live_bind.clone(),
                    port,
                    token: security.token.clone(),
                };
                let server = rt.block_on(live::serve(topics.context(), Some(topics.listener()), options))?;
                Some((server, topics))
            }
        };
        if cfg.inline {
            return Ok(Transports {
                rt,
                actors: None,
                grpc_address: String::new(),
                admits: String::new(),
                live,
            });
        }
        let addr = format!("{}:{}", cfg.bind, cfg.port);
        let listener = rt
            .block_on(tokio::net::TcpListener::bind(&addr))
            .with_context(|| format!("gRPC: cannot listen on {addr} (port in use? try --port 0 for any free port)"))?;
        let grpc_address = listener.local_addr()?.to_string();
        let (shutdown, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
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
        let serving = grpc::serve(hub.clone(), listener, security, async {
            let _ = shutdown_rx.await;
        });
        let server = rt.spawn(async move { serving.await.map_err(|e| e.to_string()) });
        let ipc_thread = ipc::serve_learner(hub.clone(), Arc::new(AtomicBool::new(false)))?;
        Ok(Transports {
            rt,
            actors: Some(ActorTransports {
                server,
                shutdown,
                ipc_thread,
            }),
            grpc_address,
            admits,
            live,
        })
    }

    /// The start-up line of the live view, when there is one.
    fn live_line(&self) -> Option<String> {
        let (server, _) = self.live.as_ref()?;
        let token = if server.needs_token() {
            "/?token=TOKEN (the gRPC auth token)"
        } else {
            ""
        };
        Some(format!(
            "learner: live view for Foxglove on ws://{}{token} (Open connection > Foxglove WebSocket; docs/live.md)",
            server.address()
        ))
    }

    /// Stops serving, once the hub has told the actors the run is over:
    /// shared memory first, then the local actors (returns their restarts),
    /// then gRPC.
    pub(super) fn stop(self, supervisor: Option<&mut Supervisor>) -> u64 {
        let actors = self.actors.map(|a| {
            let _ = a.ipc_thread.join();
            (a.shutdown, a.server)
        });
        let restarts = supervisor.map_or(0, |s| s.stop());
        let server = actors.map(|(shutdown, server)| {
            let _ = shutdown.send(());
            server
        });
        let live = self.live;
        self.rt.block_on(async {
            if let Some(server) = server {
                let _ = tokio::time::timeout(Duration::from_secs(2), server).await;
            }
            if let Some((live, _)) = live {
                let _ = tokio::time::timeout(Duration::from_secs(2), live.stop()).await;
            }
        });
        self.rt.shutdown_timeout(Duration::from_millis(200));
        restarts
    }
}

/// The local actors of `--actors N`, supervised.
fn start_actors(cfg: &ServeConfig, log_dir: &Path) -> Result<Option<Supervisor>> {
    if cfg.actors == 0 {
        return Ok(None);
    }
    eprintln!(
        "learner: {} local actors, {} workers and {} compute threads each, at niceness {} \
         (--workers-per-actor, --actor-threads, --actor-nice)",
        cfg.actors,
        cfg.workers_per_actor,
        crate::supervisor::actor_threads(cfg),
        cfg.actor_nice
    );
    Ok(Some(Supervisor::start(cfg, log_dir)?))
}

/// The run's MCAP log (sent live too, with `--live`), opening with the
/// config and, for a resumed run or one from a policy, where it continues from.
fn open_log(
    cfg: &ServeConfig,
    log_dir: &Path,
    learner: &Learner,
    resume: bool,
    live: Option<Arc<LiveTopics>>,
) -> Result<RunLog> {
    let previous_log = newest_log(log_dir);
    let log_name = log_name(log_dir, learner.step);
    let mut log = RunLog::create(&log_dir.join(&log_name))?;
    if let Some(live) = live {
        log.tee(live);
    }
    let event = |kind: &str, text: String| v1::RunEvent {
        step: learner.step,
        kind: kind.into(),
        text,
        ..Default::default()
    };
    log.event(&event("config", toml::to_string(cfg)?))?;
    if resume {
        let logged = forget_steps_after(&log_dir.join("metrics.jsonl"), learner.step)?;
        let lost = logged.saturating_sub(learner.step);
        let continues = previous_log.map_or("no earlier log".into(), |p| p.display().to_string());
        let text = format!(
            "continues {continues} from its checkpoint at step {}; {lost} later steps of it were lost and are redone",
            learner.step
        );
        eprintln!("learner: {log_name} {text}");
        log.event(&event("resumed", text))?;
    }
    if !resume && let Some(from) = &cfg.init_from {
        let text = format!(
            "starts from the policy in {} at step {}, with a fresh optimiser",
            from.display(),
            learner.step
        );
        log.event(&event("initialised", text))?;
    }
    log.end_step()?;
    Ok(log)
}
