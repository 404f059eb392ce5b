//! An actor worker's unit of work: a batch of fresh instances and their POMO
//! sampling rollouts under the weights it holds.
//!
//! Every random draw comes from streams named by (run seed, actor, worker,
//! weights version, batch k under that version), so a batch is reproducible
//! anywhere, and the single-process trainer
//! ([`crate::train::train_single_process`]) is exactly "actor 0, worker 0,
//! version = step, k = 0": the actor-learner system in synchronous mode with
//! one worker must match it step for step, even though its worker goes on
//! sampling (k = 1, 2, ..., dropped as stale) while the learner trains.

use crate::actor_batch::ActorBatch;
use crate::generator::{Generator, ProblemClass};
use crate::model::Policy;
use crate::model::features::symmetry;
use crate::rng::Pcg64;
use crate::rollout::{Decode, rollout};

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
) -> Vec<crate::Instance> {
    let name = format!("{class}-a{}w{}v{version}k{k}", id.actor, id.worker);
    Generator::with_rng(class, stream(seed, id, version, k, 1), name)
        .take(instances)
        .collect()
}

/// Each instance followed by its images under the first `symmetries` of the
/// unit square's eight symmetries (the first is the identity): the groups of
/// a run that trains with a symmetric baseline (see
/// [`crate::train::OptimConfig::symmetries`]). Named `NAME~s` for s > 0.
pub fn symmetric_copies(instances: Vec<crate::Instance>, symmetries: usize) -> Vec<crate::Instance> {
    if symmetries <= 1 {
        return instances;
    }
    let mut out = Vec::with_capacity(instances.len() * symmetries);
    for inst in instances {
        let copies: Vec<_> = (1..symmetries)
            .map(|s| {
                let map = |v: &[[f32; 2]]| -> Vec<[f32; 2]> { v.iter().map(|&p| symmetry(s, p)).collect() };
                crate::Instance::new(
                    format!("{}~{s}", inst.name),
                    symmetry(s, inst.depot()),
                    &map(inst.pickups()),
                    &map(inst.deliveries()),
                )
                .expect("a symmetry maps finite coordinates to finite ones")
            })
            .collect();
        out.push(inst);
        out.extend(copies);
    }
    out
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
    let out = ActorBatch {
        actor_id: id.actor,
        worker_id: id.worker,
        weights_version: version,
        per_instance: batch.per_instance,
        actions: batch.rollouts.iter().map(|r| r.actions.clone()).collect(),
        behaviour_log_prob: batch.rollouts.iter().map(|r| r.log_prob).collect(),
        costs: batch.rollouts.iter().map(|r| r.cost).collect(),
        instances: insts,
    };
    (out, batch.mean_p_stay)
}
