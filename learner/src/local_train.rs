//! `learner train`: the single-process trainer behind a command, with
//! checkpoints, resume, a progress bar and a final validation.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use policy::{Backend, PolicyConfig};
use problem::ProblemClass;
use problem::data::read_instances;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;
use training::{Learner, OptimConfig, train_single_process};

#[derive(Clone, Debug, clap::Args)]
pub struct LocalTrain {
    /// Class and distribution, e.g. pdp20-cluster.
    #[arg(long, value_name = "CLASS")]
    pub problem: ProblemClass,
    /// Learner steps to run in this invocation.
    #[arg(long, default_value_t = 100)]
    pub steps: u64,
    /// Instances per step (paper: 512), each with n POMO rollouts.
    #[arg(long, default_value_t = 64)]
    pub batch_size: usize,
    /// Adam learning rate [default: 1e-4; with --resume, the checkpoint's
    /// unless given].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Steps from which the rate is multiplied by --lr-gamma, comma-separated
    /// (POMO's step schedule), e.g. `--lr-milestones 4000,8000`.
    #[arg(long, value_name = "STEPS", value_delimiter = ',')]
    pub lr_milestones: Vec<u64>,
    /// The factor applied at each of --lr-milestones.
    #[arg(long, default_value_t = 0.1)]
    pub lr_gamma: f64,
    /// Train each instance with its images under the first K of the unit
    /// square's 8 symmetries, all sharing one baseline (Sym-NCO; see
    /// docs/training.md, `optim.symmetries`): 8 for `uniform`, 2 for `cluster`.
    /// --batch-size must be a multiple of it [default: 1; with --resume, the
    /// checkpoint's unless given].
    #[arg(long, value_name = "K")]
    pub symmetries: Option<usize>,
    /// Multiply the advantage of each instance's best rollout by W (Leader
    /// Reward; see docs/training.md, `optim.leader_weight`) [default: 1, plain
    /// POMO; with --resume, the checkpoint's unless given].
    #[arg(long, value_name = "W")]
    pub leader_weight: Option<f64>,
    /// Weight of the self-imitation term (see docs/training.md,
    /// `optim.self_imitation`): also learn each instance's best x8 greedy
    /// tour [default: 0, off; with --resume, the checkpoint's unless given].
    #[arg(long, value_name = "W")]
    pub self_imitation: Option<f64>,
    /// Also search the self-imitation targets among K sampled tours in each
    /// of the eight views, not only their greedy ones (see docs/training.md,
    /// `optim.imitation_samples`) [default: 0; with --resume, the
    /// checkpoint's unless given].
    #[arg(long, value_name = "K")]
    pub imitation_samples: Option<usize>,
    /// Improve each self-imitation target with the heuristic solver's local
    /// search before imitating it (see docs/training.md,
    /// `optim.imitation_search`) [default: off; with --resume, the
    /// checkpoint's unless given].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub imitation_search: Option<bool>,
    /// Weight of a second self-imitation term that learns every pickup
    /// start's shortest tour, not only each instance's best (see
    /// docs/training.md, `optim.imitation_starts`) [default: 0, off; with --resume,
    /// the checkpoint's unless given].
    #[arg(long, value_name = "W")]
    pub imitation_starts: Option<f64>,
    /// Policy configuration as JSON (fields of PolicyConfig; missing ones take the paper's defaults).
    #[arg(long, value_name = "JSON")]
    pub model: Option<String>,
    /// Seed of the weights and of the training instances.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Checkpoint directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// Start from the policy in DIR (a shipped checkpoints/CLASS, `learner
    /// export` output or a checkpoint): its weights, configuration and step,
    /// with a fresh Adam at --lr.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["resume", "model"])]
    pub init_from: Option<PathBuf>,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u64,
    /// Validation set evaluated (multi-start greedy) at the end.
    #[arg(long, value_name = "FILE")]
    pub validate: Option<PathBuf>,
}

/// The optimiser settings the flags give, each one not given taken from
/// `base` (the defaults, or with --resume the checkpoint's). A schedule
/// (--lr-milestones with --lr-gamma) given now applies from here on.
fn optim_from_flags(t: &LocalTrain, base: OptimConfig) -> OptimConfig {
    let schedule = !t.lr_milestones.is_empty();
    OptimConfig {
        lr: t.lr.unwrap_or(base.lr),
        lr_milestones: if schedule {
            t.lr_milestones.clone()
        } else {
            base.lr_milestones.clone()
        },
        lr_gamma: if schedule { t.lr_gamma } else { base.lr_gamma },
        symmetries: t.symmetries.unwrap_or(base.symmetries),
        leader_weight: t.leader_weight.unwrap_or(base.leader_weight),
        self_imitation: t.self_imitation.unwrap_or(base.self_imitation),
        imitation_samples: t.imitation_samples.unwrap_or(base.imitation_samples),
        imitation_search: t.imitation_search.unwrap_or(base.imitation_search),
        imitation_starts: t.imitation_starts.unwrap_or(base.imitation_starts),
        ..base
    }
}

pub fn run(t: &LocalTrain) -> Result<()> {
    if t.batch_size == 0 {
        bail!("--batch-size must be at least 1");
    }
    let optim = optim_from_flags(t, OptimConfig::default());
    // Errors name the flags, not the fields they set.
    let check = |o: &OptimConfig| {
        o.check().map_err(|e| {
            anyhow::anyhow!(
                e.replace("optim.lr_", "--lr-")
                    .replace("optim.lr", "--lr")
                    .replace("optim.symmetries", "--symmetries")
                    .replace("optim.leader_weight", "--leader-weight")
                    .replace("optim.self_imitation", "--self-imitation")
                    .replace("optim.imitation_samples", "--imitation-samples")
                    .replace("optim.imitation_search = true", "--imitation-search")
                    .replace("optim.imitation_starts", "--imitation-starts")
            )
        })
    };
    // With --resume the flags only override the checkpoint's settings, so the
    // merged ones are checked below instead.
    if !t.resume {
        check(&optim)?;
    }
    let device = Backend::Flex.device().map_err(anyhow::Error::msg)?;
    let mut learner = if t.resume {
        let mut l = Learner::load(&t.out, &device).with_context(|| "--resume")?;
        eprintln!("resumed {} at step {}", t.out.display(), l.step);
        // The checkpoint keeps each setting that no flag gives.
        l.config = optim_from_flags(t, l.config.clone());
        check(&l.config)?;
        l
    } else if let Some(from) = &t.init_from {
        let l = Learner::warm_start(from, optim, t.seed, &device).with_context(|| "--init-from")?;
        eprintln!(
            "starting from the policy in {} at step {}, with a fresh optimiser",
            from.display(),
            l.step
        );
        l
    } else {
        let cfg = match &t.model {
            Some(json) => crate::config::model_flag(json)?,
            None => PolicyConfig::default(),
        };
        cfg.validate().map_err(anyhow::Error::msg).context("--model")?;
        Learner::new(&cfg, optim, t.seed, &device)
    };
    let g = learner.config.symmetries;
    if !t.batch_size.is_multiple_of(g) {
        bail!(
            "--batch-size ({}) must be a multiple of --symmetries ({g})",
            t.batch_size
        );
    }
    crate::config::warn_symmetries(t.problem, g);
    // On a terminal a live bar; otherwise (logs, CI) one line per checkpoint.
    let tty = std::io::stderr().is_terminal();
    let bar = if tty {
        ProgressBar::new(t.steps)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:30} {pos}/{len} steps {msg}").expect("template"),
    );
    let start = Instant::now();
    let mut done = 0u64;
    while done < t.steps {
        let chunk = t.checkpoint_every.max(1).min(t.steps - done);
        let mut last = String::new();
        train_single_process(&mut learner, t.problem, t.batch_size, chunk, |s| {
            last = format!(
                "step {} loss {:+.4} cost {:.4} best {:.4}",
                s.step, s.loss, s.mean_cost, s.best_cost
            );
            bar.inc(1);
            bar.set_message(last.clone());
        });
        done += chunk;
        learner.save(&t.out)?;
        if !tty {
            eprintln!("[{:.0} s] {last}; checkpoint written", start.elapsed().as_secs_f64());
        }
    }
    bar.finish();
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "trained {} steps in {secs:.1} s ({:.1} instances/s); checkpoint at {} (step {})",
        t.steps,
        (t.steps as f64 * t.batch_size as f64) / secs,
        t.out.display(),
        learner.step
    );
    if let Some(v) = &t.validate {
        let insts = read_instances(v)?.strict()?;
        let m = crate::eval::ModelOptions {
            checkpoint: t.out.clone(),
            decode: policy::rollout::Decode::Greedy,
            augment: false,
            seed: 0,
            chunk: None,
            backend: Backend::Flex,
        };
        let recs = crate::eval::solve_with_model(&insts, &m, &ProgressBar::hidden())?;
        let mean = recs.iter().map(|r| r.cost).sum::<f64>() / recs.len() as f64;
        eprintln!("validation {}: greedy mean cost {mean:.4}", v.display());
    }
    Ok(())
}
