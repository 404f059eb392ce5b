//! `learner bench`: one speed measurement with the default model, printed as
//! the same JSON line as `shared/reference/pomo_reference.py`, so the two run
//! side by side:
//!
//! * `train`: sampling rollouts (one per pickup) on the inference backend, then
//!   the teacher-forced learner step (forward with autodiff, backward, Adam);
//! * `learn`: the learner process's step alone (forward with autodiff,
//!   backward, Adam) on POMO sampling rollouts drawn beforehand, untimed, as
//!   actors deliver them; `train` minus the rollouts' decoding (the PyTorch
//!   script's `train` samples and learns in one pass, so it has no counterpart);
//! * `rollout`: the sampling decode alone;
//! * `greedy`: multi-start greedy decode;
//! * `sample`: `--samples K` sampled tours per instance, as `learner eval
//!   --decode sample:K` (no counterpart in the PyTorch script).
//!
//! Instances are uniform, as the reference's; the loss is POMO's alone
//! ([`OptimConfig::pomo`], the reference's algorithm), without the
//! self-imitation term that training adds by default. The figure is the
//! median over repeated runs after one warm-up.

use anyhow::{Context, Result, bail};
use policy::rollout::{Decode, rollout};
use policy::{Backend, PolicyConfig, Variant};
use problem::rng::Pcg64;
use problem::{Generator, Instance, ProblemClass};
use std::time::Instant;
use training::{Learner, OptimConfig, Trajectories};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    /// Sampling rollouts and the learner step on them, in one process (as the PyTorch script's train).
    Train,
    /// The learner step alone, on rollouts drawn beforehand (what the learner process does per step).
    Learn,
    /// The actors' sampling decode, one rollout per pickup.
    Rollout,
    /// Multi-start greedy decode.
    Greedy,
    /// `--samples K` sampled tours per instance.
    Sample,
}

#[derive(Clone, Debug, clap::Args)]
pub struct BenchOptions {
    /// pdpM, M = number of customer nodes (2n); instances are uniform.
    #[arg(long, default_value = "pdp20")]
    pub problem: String,
    #[arg(long, value_enum, default_value_t = What::Train)]
    pub what: What,
    /// Instances per measured run.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Measure for about this long after a warm-up run.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// `sample`: tours per instance.
    #[arg(long, default_value_t = 1280)]
    pub samples: usize,
    /// Measured runs at least (after the warm-up), however long they take:
    /// `--seconds 0 --min-runs 1` for a peak-memory figure of one step.
    #[arg(long, default_value_t = 3)]
    pub min_runs: usize,
    /// Encoder layers (the default model has 6; overrides --model's n_layers).
    #[arg(long)]
    pub layers: Option<usize>,
    /// Policy configuration as JSON, as `learner train --model` takes it (fields
    /// of PolicyConfig; missing ones take the defaults). `{"variant": "pomo"}`
    /// runs the plain POMO network (one global-attention branch per layer, one
    /// decoder), the architecture of the PyTorch reference script.
    #[arg(long, value_name = "JSON")]
    pub model: Option<String>,
    /// `train`: the learner's teacher-forced pass runs over chunks of
    /// instances of at most about this many [query, node] elements (the
    /// training config's `optim.chunk_elements`); it bounds the learner's memory.
    #[arg(long, default_value_t = OptimConfig::default().chunk_elements)]
    pub chunk_elements: usize,
    /// The burn backend: flex (the CPU), or ndarray / wgpu in builds with
    /// those cargo features (`--features wgpu`).
    #[arg(long, value_name = "NAME", default_value_t = Backend::Flex)]
    pub backend: Backend,
}

#[derive(Debug, serde::Serialize)]
pub struct BenchResult {
    pub what: &'static str,
    pub backend: Backend,
    pub problem: String,
    pub batch: usize,
    pub layers: usize,
    /// The network (`PolicyConfig::variant`): caadrl unless --model said otherwise.
    pub variant: Variant,
    /// Tours per instance, for `sample`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<usize>,
    pub runs: usize,
    pub instances_per_s: f64,
    pub seconds_per_instance: f64,
    pub peak_rss_mb: f64,
    pub threads: usize,
}

pub fn run(o: &BenchOptions) -> Result<BenchResult> {
    // Instances are uniform like the reference's; a distribution given is ignored.
    let base = o.problem.split('-').next().unwrap_or_default();
    let class: ProblemClass = format!("{base}-uniform")
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--problem: {e}"))?;
    let (m, n) = (class.customers(), class.n_pairs);
    if o.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let device = o.backend.device().map_err(anyhow::Error::msg).context("--backend")?;
    let mut cfg = match &o.model {
        Some(json) => crate::config::model_flag(json)?,
        None => PolicyConfig::default(),
    };
    if let Some(layers) = o.layers {
        cfg.n_layers = layers;
    }
    cfg.validate().map_err(anyhow::Error::msg).context("--model/--layers")?;
    if o.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if o.chunk_elements == 0 {
        bail!("--chunk-elements must be at least 1");
    }
    let optim = OptimConfig {
        chunk_elements: o.chunk_elements,
        ..OptimConfig::pomo()
    };
    let mut learner = Learner::new(&cfg, optim, 0, &device);
    let mut generator = Generator::new(class, 0);
    let mut rng = Pcg64::seed(0);
    // One measured run: whatever it needs prepared (untimed), then the timed part.
    let mut once = |learner: &mut Learner| -> f64 {
        let insts: Vec<Instance> = (&mut generator).take(o.batch).collect();
        let refs: Vec<&Instance> = insts.iter().collect();
        let zeros = vec![0; refs.len()];
        let t = Instant::now();
        match o.what {
            What::Train => {
                // As `learner train` does: sampling and learning share one encoder pass.
                learner.sample_and_step(&refs, &mut rng);
            }
            What::Learn => {
                let batch = rollout(&learner.inference_model(), &refs, &zeros, Decode::Sample(n), &mut rng);
                let traj = Trajectories::from_rollouts(refs.clone(), &batch);
                let t = Instant::now();
                learner.train_step(&traj);
                return t.elapsed().as_secs_f64();
            }
            What::Rollout => {
                rollout(&learner.inference_model(), &refs, &zeros, Decode::Sample(n), &mut rng);
            }
            What::Greedy => {
                rollout(&learner.inference_model(), &refs, &zeros, Decode::Greedy, &mut rng);
            }
            What::Sample => {
                rollout(
                    &learner.inference_model(),
                    &refs,
                    &zeros,
                    Decode::Sample(o.samples),
                    &mut rng,
                );
            }
        }
        t.elapsed().as_secs_f64()
    };
    once(&mut learner); // warm-up
    let mut times = Vec::new();
    let end = Instant::now() + std::time::Duration::from_secs_f64(o.seconds);
    while Instant::now() < end || times.len() < o.min_runs.max(1) {
        times.push(once(&mut learner));
    }
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    Ok(BenchResult {
        what: match o.what {
            What::Train => "train",
            What::Learn => "learn",
            What::Rollout => "rollout",
            What::Greedy => "greedy",
            What::Sample => "sample",
        },
        backend: o.backend,
        problem: format!("pdp{m}"),
        batch: o.batch,
        layers: cfg.n_layers,
        variant: cfg.variant,
        samples: (o.what == What::Sample).then_some(o.samples),
        runs: times.len(),
        instances_per_s: o.batch as f64 / med,
        seconds_per_instance: med / o.batch as f64,
        peak_rss_mb: peak_rss_mb(),
        threads: rayon::current_num_threads(),
    })
}

/// Peak resident memory of this process (VmHWM), in MiB.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        })
        .map_or(0.0, |kb| kb / 1024.0)
}
