//! `learner train`: the single-process trainer behind a command, with
//! checkpoints, resume, a progress bar and a final validation.

use crate::optim_args::{OptimArgs, as_flags};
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
    #[command(flatten)]
    pub optim: OptimArgs,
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
    /// The burn backend: flex (the CPU), or ndarray / wgpu in builds with
    /// those cargo features (`--features wgpu`).
    #[arg(long, value_name = "NAME", default_value_t = Backend::Flex)]
    pub backend: Backend,
}

pub fn run(t: &LocalTrain) -> Result<()> {
    if t.batch_size == 0 {
        bail!("--batch-size must be at least 1");
    }
    let optim = t.optim.apply(OptimConfig::default());
    // Errors name the flags, not the fields they set.
    let check = |o: &OptimConfig| {
        o.check()
            .and_then(|()| o.check_pairs(t.problem.n_pairs))
            .map_err(|e| anyhow::anyhow!(as_flags(&e)))
    };
    // With --resume the flags only override the checkpoint's settings, so the
    // merged ones are checked below instead.
    if !t.resume {
        check(&optim)?;
    }
    let device = t.backend.device().map_err(anyhow::Error::msg).context("--backend")?;
    let mut learner = if t.resume {
        let mut l = Learner::load(&t.out, &device).with_context(|| "--resume")?;
        eprintln!("resumed {} at step {}", t.out.display(), l.step);
        // The checkpoint keeps each setting that no flag gives.
        l.config = t.optim.apply(l.config.clone());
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
            backend: t.backend,
            coords: Default::default(),
            cost_bias: policy::cost_bias::CostBias::NONE,
        };
        let recs = crate::eval::solve_with_model(&insts, &m, &ProgressBar::hidden())?;
        let mean = recs.iter().map(|r| r.cost).sum::<f64>() / recs.len() as f64;
        eprintln!("validation {}: greedy mean cost {mean:.4}", v.display());
    }
    Ok(())
}
