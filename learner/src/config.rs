//! The training server's configuration: a TOML file (`--config run.toml`)
//! whose every field a flag of the same name overrides.

use anyhow::{Context, Result, bail};
use policy::{Backend, PolicyConfig};
use problem::ProblemClass;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use training::OptimConfig;
use transport::{DEFAULT_RUN, check_run_name};

/// Everything a training run is, as written to `LOG_DIR/run.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// Names the run: its shared-memory services and its default log dir.
    pub run: String,
    pub problem: ProblemClass,
    /// Instances per learner step (each with n POMO rollouts).
    pub batch_size: usize,
    /// Instances per actor batch (what a worker sends at once).
    pub actor_batch: usize,
    /// Stop after this many learner steps (counted across resumes).
    pub max_steps: Option<u64>,
    /// Stop after this many seconds of this invocation.
    pub max_time: Option<f64>,
    /// Stop after this many epochs of `epoch_size` trained instances (counted across resumes).
    pub max_epochs: Option<f64>,
    /// Instances per epoch (POMO's: 100 000).
    pub epoch_size: usize,
    /// Train on trajectories at most this many versions old (0: synchronous).
    pub max_staleness: u64,
    /// Seeds the weights and every actor's instance and sampling streams.
    pub seed: u64,
    pub model: PolicyConfig,
    pub optim: OptimConfig,
    /// Where metrics, checkpoints, actor logs and the summary go (default runs/RUN).
    pub log_dir: Option<PathBuf>,
    /// gRPC port (0: any free port, printed at start).
    pub port: u16,
    /// Address to serve gRPC on.
    pub bind: String,
    /// Local actor processes to start and supervise (over shared memory).
    pub actors: usize,
    /// The learner samples its own rollouts inside its step (one encoder
    /// pass for both), as `learner train` does, and serves no actors: on a
    /// single host the fastest way to train, since an actor there would
    /// roll out on the same cores what the step computes anyway.
    pub inline: bool,
    /// Worker threads of each local actor.
    pub workers_per_actor: usize,
    /// Compute threads of each local actor (its RAYON_NUM_THREADS); 0: the
    /// host's cores split between the local actors, at least 1 each.
    pub actor_threads: usize,
    /// Scheduling niceness of the local actors (0 to 19): above the
    /// learner's 0 they run on what the learner leaves idle, so the learner
    /// keeps its cores and the actors, held to what it will train by credit,
    /// fill its waits. 0: the learner's priority.
    pub actor_nice: i32,
    /// The actor executable (default: `actor` beside this executable).
    pub actor_bin: Option<PathBuf>,
    /// The burn backend the learner trains on (flex; ndarray or wgpu in
    /// builds with those features).
    pub backend: Backend,
    /// The burn backend of the local actors' rollouts (independent of the
    /// learner's: a GPU learner may keep its actors on the CPU).
    pub actor_backend: Backend,
    pub checkpoint_every: u64,
    /// Validation set (JSON Lines), decoded greedily (multi-start).
    pub validate: Option<PathBuf>,
    /// Validate every this many steps (0: only at the end).
    pub eval_every: u64,
    /// Continue from LOG_DIR/checkpoint.
    pub resume: bool,
    /// Continue from LOG_DIR/checkpoint when there is one, else start fresh
    /// (what a restarted container wants).
    pub resume_if_present: bool,
    /// Start from this policy (a `learner export` directory such as
    /// checkpoints/pdp20-cluster, or a run's checkpoint/): its weights and
    /// step, a fresh optimiser. A checkpoint to resume from takes precedence.
    pub init_from: Option<PathBuf>,
    /// Share of learner steps whose trained trajectories go to the MCAP log
    /// (1: all, which `learner replay --retrain` needs; 0: none).
    pub episode_sampling: f64,
    /// A file holding the token gRPC actors must present (default:
    /// $CAADRL_AUTH_TOKEN when set; otherwise gRPC is open to anyone who can reach it).
    pub auth_token_file: Option<PathBuf>,
    /// TLS on the gRPC port: the learner's certificate chain (PEM); with `tls_key`.
    pub tls_cert: Option<PathBuf>,
    /// TLS: the learner's private key (PEM).
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: admit only actors whose certificate this CA (PEM) signed.
    pub tls_client_ca: Option<PathBuf>,
    /// gRPC actors served at once; more are told to retry (they back off and wait for a slot).
    pub max_actors: usize,
    /// The largest gRPC message either way, in MiB (weights of the default model: 7.6 MB).
    pub max_message_mib: usize,
    /// Serve the run live to Foxglove (its WebSocket protocol) on this port
    /// (0: any free port); off when absent.
    pub live: Option<u16>,
    /// Address the live view binds (loopback unless set: it has no TLS).
    pub live_bind: String,
    /// What changed when, for a policy trained over several invocations
    /// (`[[history]]` in checkpoints/CLASS/train.toml): a record, not a
    /// setting. The learner acts on none of it and keeps it in LOG_DIR/run.toml.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub history: Vec<HistoryEntry>,
}

/// One change in a shipped policy's training, from the step it applied.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HistoryEntry {
    /// The first learner step trained under the change.
    pub from_step: u64,
    /// What changed (settings, a fresh optimiser, a fork kept).
    pub change: String,
    /// What the curve showed that called for it.
    pub why: String,
    /// The invocation that made it, where it was not `checkpoints/train.sh CLASS`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
    /// The day it ran (YYYY-MM-DD).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub date: Option<String>,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            run: DEFAULT_RUN.into(),
            problem: "pdp20-cluster".parse().expect("a class"),
            batch_size: 512,
            actor_batch: 32,
            max_steps: None,
            max_time: None,
            max_epochs: None,
            epoch_size: 100_000,
            max_staleness: 0,
            seed: 1,
            model: PolicyConfig::default(),
            optim: OptimConfig::default(),
            log_dir: None,
            port: 50051,
            bind: "0.0.0.0".into(),
            actors: 0,
            inline: false,
            workers_per_actor: 1,
            actor_threads: 0,
            actor_nice: 19,
            actor_bin: None,
            backend: Backend::Flex,
            actor_backend: Backend::Flex,
            checkpoint_every: 50,
            validate: None,
            eval_every: 0,
            resume: false,
            resume_if_present: false,
            init_from: None,
            episode_sampling: 1.0,
            auth_token_file: None,
            live: None,
            live_bind: "127.0.0.1".into(),
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            max_actors: 256,
            max_message_mib: 256,
            history: Vec::new(),
        }
    }
}

/// The flags of the training server; each overrides the config file's field.
/// Their `--help` defaults come from [`ServeConfig::default`] ([`crate::help::with_defaults`]),
/// not from these comments, so the two cannot disagree.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ServeArgs {
    /// TOML file with any of the fields below (names with `_`), plus [model] and [optim] tables.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// gRPC port actors on other hosts connect to (0: any free port).
    #[arg(long)]
    pub port: Option<u16>,
    /// Address the gRPC server binds.
    #[arg(long, value_name = "ADDR")]
    pub bind: Option<String>,
    /// Problem class and distribution, e.g. pdp20-cluster; a trailing -open
    /// (pdp30-uniform-open) trains routes that end at their last delivery.
    #[arg(long, value_name = "CLASS")]
    pub problem: Option<ProblemClass>,
    /// Instances per learner step, each with n POMO rollouts.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Instances per actor batch.
    #[arg(long)]
    pub actor_batch: Option<usize>,
    /// Stop after this many learner steps, counted across resumes.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub max_time: Option<f64>,
    /// Stop after this many epochs of --epoch-size trained instances, counted across resumes.
    #[arg(long)]
    pub max_epochs: Option<f64>,
    /// Instances per epoch.
    #[arg(long)]
    pub epoch_size: Option<usize>,
    /// Drop trajectories more than this many weight versions old; 0 trains
    /// strictly on-policy (the actors roll out a step's batch for the
    /// weights it trains at). On one host 0 learns more per minute: the
    /// local actors run while the learner waits anyway. With actors on
    /// other hosts, 1 or 2 lets them roll out while the learner trains
    /// (deploy/run.toml sets 2).
    #[arg(long)]
    pub max_staleness: Option<u64>,
    /// Run name: keeps runs on one host apart; actors join with --run.
    #[arg(long, value_name = "NAME")]
    pub run: Option<String>,
    /// Directory for metrics.jsonl, checkpoint/, actor logs and summary.json.
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Start and supervise N local actor processes (shared memory; restarted if they die).
    #[arg(long, value_name = "N")]
    pub actors: Option<usize>,
    /// Sample the rollouts in the learner's own step instead of taking them
    /// from actors (none are started or served). On one host this trains
    /// fastest: a local actor rolls out on the learner's cores what the step
    /// computes anyway (the encoder pass), and the learner then waits for it.
    /// Actors pay on other hosts. Validation, checkpoints, the MCAP log and
    /// --live are the same as with actors.
    #[arg(long)]
    pub inline: bool,
    /// Worker threads of each local actor.
    #[arg(long)]
    pub workers_per_actor: Option<usize>,
    /// Compute threads of each local actor; 0: the host's cores split
    /// between the local actors, at least 1 each.
    #[arg(long, value_name = "N")]
    pub actor_threads: Option<usize>,
    /// Niceness of the local actors, 0 to 19. Above 0 they run on the cores
    /// the learner leaves idle, so the learner keeps its speed; 0 shares the
    /// cores evenly, which on a small host slows the learner more than it
    /// speeds the actors.
    #[arg(long, value_name = "N")]
    pub actor_nice: Option<i32>,
    /// The actor executable for --actors.
    #[arg(long, value_name = "FILE")]
    pub actor_bin: Option<PathBuf>,
    /// The burn backend the learner trains on: flex (the CPU), or ndarray /
    /// wgpu (a GPU through Vulkan, Metal or DX12) in builds with those
    /// cargo features (`--features wgpu`).
    #[arg(long, value_name = "NAME")]
    pub backend: Option<Backend>,
    /// The burn backend of the local actors (--actors); the actor
    /// executable must be built with it.
    #[arg(long, value_name = "NAME")]
    pub actor_backend: Option<Backend>,
    /// Continue from LOG_DIR/checkpoint (weights, optimiser, step, seed).
    #[arg(long)]
    pub resume: bool,
    /// Continue from LOG_DIR/checkpoint when there is one, else start fresh:
    /// the same command then serves a first start and every restart.
    #[arg(long)]
    pub resume_if_present: bool,
    /// Start from the policy in DIR, e.g. a shipped checkpoints/pdp20-cluster
    /// or another run's checkpoint/: its weights and step count, with a fresh
    /// Adam (the optimiser's moments start from zero). [model] must match the
    /// policy's. Ignored when --resume or --resume-if-present finds a checkpoint
    /// in LOG_DIR, so the same command also continues the run it started.
    #[arg(long, value_name = "DIR")]
    pub init_from: Option<PathBuf>,
    /// Seed of the weights and of every actor's streams.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Policy configuration as JSON, e.g. '{"n_layers": 3}' (fields of the [model] table).
    #[arg(long, value_name = "JSON")]
    pub model: Option<String>,
    /// Steps between checkpoints.
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Validation set (JSON Lines), decoded greedily; evaluated at the end and every --eval-every steps.
    #[arg(long, value_name = "FILE")]
    pub validate: Option<PathBuf>,
    /// Steps between validations (0: only at the end).
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Share of steps whose trained trajectories go to the MCAP log, 0 to 1
    /// (1 keeps all, which `learner replay --retrain` needs).
    #[arg(long, value_name = "RATE")]
    pub episode_sampling: Option<f64>,
    /// Check the configuration (file and flags), print it as TOML, and exit.
    #[arg(long)]
    pub print_config: bool,
    /// A file holding the token gRPC actors must present as `authorization:
    /// Bearer TOKEN` (16-512 visible ASCII characters). Default:
    /// $CAADRL_AUTH_TOKEN when set, else no authentication.
    #[arg(long, value_name = "FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// Serve gRPC over TLS with this certificate chain (PEM); needs --tls-key.
    /// Actors then use https:// and --tls-ca.
    #[arg(long, value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// Mutual TLS: admit only actors presenting a certificate this CA (PEM) signed.
    #[arg(long, value_name = "FILE")]
    pub tls_client_ca: Option<PathBuf>,
    /// gRPC actors served at once; more are told to retry.
    #[arg(long)]
    pub max_actors: Option<usize>,
    /// The largest gRPC message either way, in MiB.
    #[arg(long, value_name = "MIB")]
    pub max_message_mib: Option<usize>,
    /// Serve the run live to Foxglove on this port (0: any free one): open
    /// Foxglove, "Open connection", Foxglove WebSocket, ws://HOST:PORT
    /// (add /?token=TOKEN when gRPC has an auth token). See docs/live.md.
    #[arg(long, value_name = "PORT")]
    pub live: Option<u16>,
    /// Address the live view binds: this host only unless set (it has no
    /// TLS; from elsewhere, prefer an SSH tunnel).
    #[arg(long, value_name = "ADDR")]
    pub live_bind: Option<String>,
    #[command(flatten)]
    pub optim: crate::optim_args::OptimArgs,
}

impl ServeArgs {
    /// The config file (if any) with the flags applied, checked.
    pub fn resolve(&self) -> Result<ServeConfig> {
        let mut c = match &self.config {
            Some(path) => read_config(path)?,
            None => ServeConfig::default(),
        };
        macro_rules! take {
            ($($f:ident => $g:ident),*) => { $( if let Some(v) = &self.$f { c.$g = v.clone(); } )* };
        }
        take!(port => port, bind => bind, problem => problem, batch_size => batch_size,
              actor_batch => actor_batch, max_staleness => max_staleness, run => run,
              actors => actors, workers_per_actor => workers_per_actor, seed => seed,
              actor_threads => actor_threads, actor_nice => actor_nice,
              backend => backend, actor_backend => actor_backend,
              checkpoint_every => checkpoint_every, eval_every => eval_every,
              max_actors => max_actors, max_message_mib => max_message_mib, live_bind => live_bind);
        if self.live.is_some() {
            c.live = self.live;
        }
        if self.max_steps.is_some() {
            c.max_steps = self.max_steps;
        }
        if self.max_time.is_some() {
            c.max_time = self.max_time;
        }
        if self.max_epochs.is_some() {
            c.max_epochs = self.max_epochs;
        }
        if let Some(e) = self.epoch_size {
            c.epoch_size = e;
        }
        if self.log_dir.is_some() {
            c.log_dir = self.log_dir.clone();
        }
        for (flag, field) in [
            (&self.auth_token_file, &mut c.auth_token_file),
            (&self.tls_cert, &mut c.tls_cert),
            (&self.tls_key, &mut c.tls_key),
            (&self.tls_client_ca, &mut c.tls_client_ca),
        ] {
            if flag.is_some() {
                *field = flag.clone();
            }
        }
        if self.actor_bin.is_some() {
            c.actor_bin = self.actor_bin.clone();
        }
        if self.validate.is_some() {
            c.validate = self.validate.clone();
        }
        if self.init_from.is_some() {
            c.init_from = self.init_from.clone();
        }
        if let Some(r) = self.episode_sampling {
            c.episode_sampling = r;
        }
        c.optim = self.optim.apply(c.optim.clone());
        if let Some(json) = &self.model {
            c.model = model_flag(json)?;
        }
        c.inline |= self.inline;
        c.resume |= self.resume;
        c.resume_if_present |= self.resume_if_present;
        c.check()?;
        Ok(c)
    }
}

/// The policy configuration a `--model JSON` flag gives (PolicyConfig's
/// fields, missing ones at their defaults); the caller validates it.
pub fn model_flag(json: &str) -> Result<PolicyConfig> {
    serde_json::from_str(json).context("--model: not a policy configuration")
}

/// Warns (on stderr) when `symmetries` trains `problem` on copies its
/// generator never draws (see [`problem::Distribution::symmetries_kept`]).
pub fn warn_symmetries(problem: ProblemClass, symmetries: usize) {
    let kept = problem.distribution.symmetries_kept();
    if symmetries > kept {
        eprintln!(
            "learner: warning: {symmetries} symmetries train {problem} on copies its generator never draws: \
             only its first {kept} map the distribution onto itself (try {kept})"
        );
    }
}

fn read_config(path: &Path) -> Result<ServeConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--config {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("--config {}", path.display()))
}

impl ServeConfig {
    /// Refuses settings that cannot train, naming the field.
    pub fn check(&self) -> Result<()> {
        check_run_name(&self.run).map_err(anyhow::Error::msg).context("run")?;
        self.model.validate().map_err(anyhow::Error::msg).context("model")?;
        for (name, v) in [
            ("batch_size", self.batch_size),
            ("actor_batch", self.actor_batch),
            ("workers_per_actor", self.workers_per_actor),
            ("epoch_size", self.epoch_size),
        ] {
            if v == 0 {
                bail!("{name} must be at least 1");
            }
        }
        // The learner's backend must be in this build; the actors' is the actor executable's to check.
        self.backend.device().map_err(anyhow::Error::msg).context("backend")?;
        if !(0..=19).contains(&self.actor_nice) {
            bail!(
                "actor_nice ({}) must be 0 to 19: actors run at the learner's priority or below",
                self.actor_nice
            );
        }
        if self.inline && self.actors > 0 {
            bail!(
                "inline: the learner samples its own rollouts and starts no actors, but actors is {}; \
                 drop one of the two (--inline or --actors)",
                self.actors
            );
        }
        if self.actors > transport::ipc::MAX_LOCAL_ACTORS {
            bail!(
                "actors: at most {} local actors per run (more can join over gRPC from other hosts)",
                transport::ipc::MAX_LOCAL_ACTORS
            );
        }
        self.optim.check().map_err(anyhow::Error::msg)?;
        self.optim
            .check_pairs(self.problem.n_pairs)
            .map_err(|e| anyhow::anyhow!("{e} (problem = {})", self.problem))?;
        let g = self.optim.symmetries;
        for (name, v) in [("batch_size", self.batch_size), ("actor_batch", self.actor_batch)] {
            if !v.is_multiple_of(g) {
                bail!(
                    "{name} ({v}) must be a multiple of optim.symmetries ({g}): instances train in groups of their symmetric copies"
                );
            }
        }
        if self.max_time.is_some_and(|t| t <= 0.0 || t.is_nan()) {
            bail!("max_time must be a positive number of seconds");
        }
        if !(0.0..=1.0).contains(&self.episode_sampling) {
            bail!(
                "episode_sampling must be between 0 and 1, not {}",
                self.episode_sampling
            );
        }
        if self.max_epochs.is_some_and(|t| t <= 0.0 || t.is_nan()) {
            bail!("max_epochs must be a positive number");
        }
        if let Some(d) = &self.init_from
            && !d.join("state.json").is_file()
        {
            bail!(
                "init_from: {} holds no state.json (give a checkpoint directory: `learner export`'s output or a run's checkpoint/)",
                d.display()
            );
        }
        if let Some(v) = &self.validate
            && !v.is_file()
        {
            bail!("validate: {} is not a file", v.display());
        }
        if self.max_actors == 0 {
            bail!("max_actors must be at least 1");
        }
        if !(1..=2047).contains(&self.max_message_mib) {
            bail!(
                "max_message_mib must be between 1 and 2047, not {}",
                self.max_message_mib
            );
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            bail!("tls_cert and tls_key go together (the certificate and its private key)");
        }
        if self.tls_client_ca.is_some() && self.tls_cert.is_none() {
            bail!("tls_client_ca (mutual TLS) needs tls_cert and tls_key");
        }
        if let Some(live) = self.live
            && live != 0
            && live == self.port
        {
            bail!("live: port {live} is the gRPC port; give the live view another (or 0 for any free one)");
        }
        if self.live_bind.trim().is_empty() {
            bail!("live_bind must name an address, e.g. 127.0.0.1");
        }
        Ok(())
    }

    /// Whom gRPC admits, and how much: the token and TLS files read.
    pub fn grpc_options(&self) -> Result<transport::grpc::ServeOptions> {
        use transport::{grpc::ServerTls, read_pem, read_token};
        let pem = |what: &str, p: &Path| read_pem(what, p).map_err(anyhow::Error::msg);
        let tls = match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => Some(ServerTls {
                cert_pem: pem("tls_cert", c)?,
                key_pem: pem("tls_key", k)?,
                client_ca_pem: self
                    .tls_client_ca
                    .as_deref()
                    .map(|p| pem("tls_client_ca", p))
                    .transpose()?,
            }),
            _ => None,
        };
        Ok(transport::grpc::ServeOptions {
            token: read_token(self.auth_token_file.as_deref()).map_err(anyhow::Error::msg)?,
            tls,
            max_actors: self.max_actors,
            max_message_bytes: self.max_message_mib << 20,
        })
    }

    pub fn log_dir(&self) -> PathBuf {
        self.log_dir
            .clone()
            .unwrap_or_else(|| Path::new("runs").join(&self.run))
    }
}

#[cfg(test)]
mod tests;
