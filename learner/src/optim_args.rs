//! The optimiser's flags, one group shared by the training server
//! (`learner`) and the single-process trainer (`learner train`): each sets
//! the `[optim]` field of the same name, and one not given keeps the value
//! underneath (the config file's, the checkpoint's with `--resume`, or the
//! default). `--help` shows each default from [`OptimConfig::default`].

use training::OptimConfig;

#[derive(Clone, Debug, Default, clap::Args)]
#[command(
    next_help_heading = "Optimiser (a flag not given keeps the [optim] setting of the config file or, with --resume, of the checkpoint)"
)]
pub struct OptimArgs {
    /// Adam learning rate (the paper's 1e-4), before any milestone.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Steps from which the rate is multiplied by --lr-gamma, comma-separated
    /// (POMO's step schedule), e.g. `--lr-milestones 4000,8000`.
    #[arg(long, value_name = "STEPS", value_delimiter = ',')]
    pub lr_milestones: Vec<u64>,
    /// The factor applied at each of the milestones.
    #[arg(long)]
    pub lr_gamma: Option<f64>,
    /// Train each instance with its images under the first K of the unit
    /// square's 8 symmetries, all sharing one baseline (Sym-NCO; see
    /// docs/training.md, `optim.symmetries`): 8 for `uniform`, 2 for `cluster`.
    /// The batch size must be a multiple of it.
    #[arg(long, value_name = "K")]
    pub symmetries: Option<usize>,
    /// Multiply the advantage of each instance's best rollout by W (Leader
    /// Reward; see docs/training.md, `optim.leader_weight`); 1 is plain POMO.
    #[arg(long, value_name = "W")]
    pub leader_weight: Option<f64>,
    /// Weight of the self-imitation term (see docs/training.md,
    /// `optim.self_imitation`): also learn an improved tour of each instance,
    /// made as --imitation-targets says; 0 is off (plain POMO).
    #[arg(long, value_name = "W")]
    pub self_imitation: Option<f64>,
    /// Also search the self-imitation targets among K sampled tours in each
    /// of the eight views, not only their greedy ones (see docs/training.md,
    /// `optim.imitation_samples`).
    #[arg(long, value_name = "K")]
    pub imitation_samples: Option<usize>,
    /// Improve each self-imitation target with the heuristic solver's local
    /// search before imitating it (see docs/training.md, `optim.imitation_search`).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub imitation_search: Option<bool>,
    /// With --imitation-search, also give each target R rounds of the
    /// heuristic solver's ruin and recreate after its local search (see
    /// docs/training.md, `optim.imitation_search_rounds`); 0 is local search
    /// only. About a millisecond per round and target at pdp80.
    #[arg(long, value_name = "R")]
    pub imitation_search_rounds: Option<usize>,
    /// Take every self-imitation target from the exact DP (each pickup
    /// start's optimal tour, and the instance's optimum) instead of decoding
    /// and searching it (see docs/training.md, `optim.imitation_exact`); for
    /// classes the DP solves, up to 15 pairs, and fast to about 10 (pdp20).
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "true")]
    pub imitation_exact: Option<bool>,
    /// Weight of a second self-imitation term that learns every pickup
    /// start's shortest tour, not only each instance's best (see
    /// docs/training.md, `optim.imitation_starts`); 0 is off.
    #[arg(long, value_name = "W")]
    pub imitation_starts: Option<f64>,
    /// Who makes the self-imitation targets: `actors` (each improves its own
    /// best rollout of every instance by local search and sends it with the
    /// rollouts, so target making scales with the actor hosts) or `learner`
    /// (it decodes each instance in the eight views itself, as the three
    /// imitation options above shape). See docs/training.md,
    /// `optim.imitation_targets`.
    #[arg(long, value_name = "WHO")]
    pub imitation_targets: Option<training::ImitationTargets>,
    /// With `--imitation-targets actors`: the share (0 to 1) of instances
    /// whose target the heuristic solver also tries, the shorter kept
    /// (`optim.imitation_heuristic`); costs the actors far more than the search.
    #[arg(long, value_name = "SHARE")]
    pub imitation_heuristic: Option<f64>,
}

impl OptimArgs {
    /// `base` with the flags given applied. A schedule given now
    /// (--lr-milestones) applies from here on, with --lr-gamma or the
    /// default factor.
    pub fn apply(&self, base: OptimConfig) -> OptimConfig {
        let schedule = !self.lr_milestones.is_empty();
        let default_gamma = OptimConfig::default().lr_gamma;
        OptimConfig {
            lr: self.lr.unwrap_or(base.lr),
            lr_milestones: if schedule {
                self.lr_milestones.clone()
            } else {
                base.lr_milestones.clone()
            },
            lr_gamma: match (schedule, self.lr_gamma) {
                (_, Some(g)) => g,
                (true, None) => default_gamma,
                (false, None) => base.lr_gamma,
            },
            symmetries: self.symmetries.unwrap_or(base.symmetries),
            leader_weight: self.leader_weight.unwrap_or(base.leader_weight),
            self_imitation: self.self_imitation.unwrap_or(base.self_imitation),
            imitation_samples: self.imitation_samples.unwrap_or(base.imitation_samples),
            imitation_search: self.imitation_search.unwrap_or(base.imitation_search),
            imitation_search_rounds: self.imitation_search_rounds.unwrap_or(base.imitation_search_rounds),
            imitation_exact: self.imitation_exact.unwrap_or(base.imitation_exact),
            imitation_starts: self.imitation_starts.unwrap_or(base.imitation_starts),
            imitation_targets: self.imitation_targets.unwrap_or(base.imitation_targets),
            imitation_heuristic: self.imitation_heuristic.unwrap_or(base.imitation_heuristic),
            ..base
        }
    }
}

/// An [`OptimConfig::check`] error with the fields named as the flags that
/// set them, for commands without a config file.
pub fn as_flags(e: &str) -> String {
    e.replace("optim.lr_", "--lr-")
        .replace("optim.lr", "--lr")
        .replace("optim.symmetries", "--symmetries")
        .replace("optim.leader_weight", "--leader-weight")
        .replace("optim.self_imitation", "--self-imitation")
        .replace("optim.imitation_samples", "--imitation-samples")
        .replace("optim.imitation_search_rounds", "--imitation-search-rounds")
        .replace("optim.imitation_exact = true", "--imitation-exact")
        .replace("optim.imitation_search = true", "--imitation-search")
        .replace("optim.imitation_starts", "--imitation-starts")
        .replace("optim.imitation_targets = \"actors\"", "--imitation-targets actors")
        .replace("optim.imitation_targets = \"learner\"", "--imitation-targets learner")
        .replace("optim.imitation_heuristic", "--imitation-heuristic")
        .replace("optim.imitation_search", "--imitation-search")
        .replace("optim.imitation_samples", "--imitation-samples")
}
