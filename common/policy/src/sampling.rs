//! An actor worker's unit of work: a batch of fresh instances and their POMO
//! sampling rollouts under the weights it holds, and the [`ActorBatch`] that
//! carries them to the learner.
//!
//! Every random draw comes from streams named by (run seed, actor, worker,
//! weights version, batch k under that version), so a batch is reproducible
//! anywhere, and the single-process trainer
//! (`training::train_single_process`) is exactly "actor 0, worker 0,
//! version = step, k = 0": the actor-learner system in synchronous mode with
//! one worker must match it step for step, even though its worker goes on
//! sampling (k = 1, 2, ..., dropped as stale) while the learner trains.

use crate::Policy;
use crate::rollout::{Decode, RolloutBatch, rollout};
use problem::Instance;
use problem::generator::{Generator, ProblemClass};
use problem::rng::Pcg64;
use problem::solver::{Solution, batch_targets};
use problem::symmetry::symmetric_copies;

/// A batch of POMO trajectories from one actor worker.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorBatch {
    pub actor_id: u32,
    pub worker_id: u32,
    /// The weights version the rollouts were generated with.
    pub weights_version: u64,
    pub per_instance: usize,
    pub instances: Vec<Instance>,
    /// [B * P] tours, row-major.
    pub actions: Vec<Vec<usize>>,
    /// [B * P] behaviour log-probabilities.
    pub behaviour_log_prob: Vec<f64>,
    /// [B * P] costs as the actor computed them.
    pub costs: Vec<f64>,
    /// [B] each instance's imitation target, a tour the solvers made from
    /// its rollouts ([`ActorBatch::make_targets`]), or empty: none made.
    pub targets: Vec<Option<Solution>>,
}

impl ActorBatch {
    /// Worker `id`'s rollouts `batch` of `instances` under weights
    /// `version`, without targets.
    pub fn from_rollouts(id: WorkerId, version: u64, instances: Vec<Instance>, batch: &RolloutBatch) -> Self {
        ActorBatch {
            actor_id: id.actor,
            worker_id: id.worker,
            weights_version: version,
            per_instance: batch.per_instance,
            actions: batch.rollouts.iter().map(|r| r.actions.clone()).collect(),
            behaviour_log_prob: batch.rollouts.iter().map(|r| r.log_prob).collect(),
            costs: batch.rollouts.iter().map(|r| r.cost).collect(),
            instances,
            targets: Vec::new(),
        }
    }

    pub fn trajectories(&self) -> usize {
        self.actions.len()
    }

    /// Gives every instance its imitation target
    /// ([`problem::solver::make_target`]): its shortest rollout improved by
    /// local search and, for `heuristic_share` of the instances, the
    /// heuristic solver's tour where that is shorter.
    pub fn make_targets(&mut self, heuristic_share: f64) {
        self.targets = batch_targets(
            &self.instances,
            &self.actions,
            &self.costs,
            self.per_instance,
            heuristic_share,
            0,
        );
    }
}

/// Which worker of which actor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct WorkerId {
    pub actor: u32,
    pub worker: u32,
}

/// The stream `purpose` of batch `k` under weights `version` of a worker.
/// Ids are offset by one because NumPy's SeedSequence pads with zeros:
/// (s, 0, 0) would be the same stream as (s).
fn stream(seed: u64, id: WorkerId, version: u64, k: u64, purpose: u64) -> Pcg64 {
    Pcg64::seed_entropy(&[
        seed,
        id.actor as u64 + 1,
        id.worker as u64 + 1,
        version + 1,
        k + 1,
        purpose,
    ])
}

/// The instances of batch `k` of worker `id` under weights `version`.
pub fn batch_instances(
    class: ProblemClass,
    instances: usize,
    seed: u64,
    id: WorkerId,
    version: u64,
    k: u64,
) -> Vec<Instance> {
    let name = format!("{class}-a{}w{}v{version}k{k}", id.actor, id.worker);
    Generator::with_rng(class, stream(seed, id, version, k, 1), name)
        .take(instances)
        .collect()
}

/// The random stream the rollouts of that batch sample from.
pub fn batch_rollout_rng(seed: u64, id: WorkerId, version: u64, k: u64) -> Pcg64 {
    stream(seed, id, version, k, 2)
}

/// Generates batch `k` of worker `id` under weights `version`: `instances`
/// instances of `class` and `n` sampled POMO rollouts of each (one per
/// pickup start), labelled with the version. With `symmetries` > 1 they are
/// `instances / symmetries` fresh ones, each followed by its symmetric copies
/// ([`symmetric_copies`]). Returns the batch and the mean gate output.
#[allow(clippy::too_many_arguments)]
pub fn generate_batch(
    policy: &Policy,
    version: u64,
    class: ProblemClass,
    instances: usize,
    symmetries: usize,
    seed: u64,
    id: WorkerId,
    k: u64,
) -> (ActorBatch, Option<f64>) {
    let fresh = batch_instances(class, instances / symmetries.max(1), seed, id, version, k);
    let insts = symmetric_copies(fresh, symmetries);
    let refs: Vec<_> = insts.iter().collect();
    let batch = rollout(
        policy,
        &refs,
        &vec![0; refs.len()],
        Decode::Sample(class.n_pairs),
        &mut batch_rollout_rng(seed, id, version, k),
    );
    (ActorBatch::from_rollouts(id, version, insts, &batch), batch.mean_p_stay)
}
