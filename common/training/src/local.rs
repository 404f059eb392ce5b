//! Single-process training: the learner samples its own rollouts, and one
//! encoder pass serves both them and the teacher-forced pass.

use super::{Imitation, Learner, StepStats, Trajectories, encode_as_given};
use policy::PomoStart;
use policy::rollout::{
    Decode, RolloutBatch, decided_steps, decode_seeded, instance_seeds, rollout, rollouts_per_instance,
};
use policy::sampling::{WorkerId, batch_instances, batch_rollout_rng};
use problem::instance::Instance;
use problem::rng::Pcg64;
use problem::solver::Solution;
use problem::symmetry::symmetric_copies;

impl Learner {
    /// One step on `instances` with POMO sampling rollouts (one per pickup
    /// start) that the learner draws itself from `rng` with its current
    /// weights: the rollouts [`rollout`] would draw, then [`Learner::train_step`]
    /// on them.
    ///
    /// Why not just those two calls: an actor-learner step encodes every
    /// instance twice (the actor to sample, the learner again with autodiff
    /// to learn). Here each chunk is encoded once, with autodiff, and that
    /// encoding gives both the decoder's arrays for sampling and the
    /// teacher-forced pass. Same tours, same gradients, one encoder pass fewer.
    pub fn sample_and_step(&mut self, instances: &[&Instance], rng: &mut Pcg64) -> (StepStats, RolloutBatch) {
        let (stats, batch, _) = self.sample_and_step_with_targets(instances, rng);
        (stats, batch)
    }

    /// [`Learner::sample_and_step`], also returning each instance's
    /// imitation target where this process made one (the actors' kind of
    /// targets; empty when it made none), for the episode log.
    pub fn sample_and_step_with_targets(
        &mut self,
        instances: &[&Instance],
        rng: &mut Pcg64,
    ) -> (StepStats, RolloutBatch, Vec<Option<Solution>>) {
        let n = instances[0].n_pairs();
        let decode = Decode::Sample(n);
        let forced = self.model.config().pomo_start == PomoStart::Pickups;
        if decided_steps(n, forced).is_empty() {
            let batch = rollout(
                &self.inference_model(),
                instances,
                &vec![0; instances.len()],
                decode,
                rng,
            );
            let stats = self.train_step(&Trajectories::from_rollouts(instances.to_vec(), &batch));
            return (stats, batch, Vec::new());
        }
        let seeds = instance_seeds(instances.len(), decode, rng);
        let p = rollouts_per_instance(n, decode);
        let b = instances.len();
        let actor_targets = self.config.actors_make_targets();
        let (g, parts) = self.chunked_gradients(b, p, n, |model, range| {
            let first = range.start;
            let part = &instances[range.clone()];
            let enc = encode_as_given(model, part);
            let arrays = model.inference_arrays(&enc);
            let batch = decode_seeded(model, &[arrays], part, decode, &seeds[range]);
            let mut traj = Trajectories::from_rollouts(part.to_vec(), &batch);
            if actor_targets {
                // This process is its own actor: the targets an actor would send.
                traj = traj.with_targets(self.config.imitation_heuristic, first);
            }
            let (loss, weight, imitation) = self.loss_parts(model, &enc, &traj);
            ((loss, weight), (batch, traj.targets, imitation))
        });
        let (mut batches, mut targets, mut imitation) = (Vec::new(), Vec::new(), Vec::new());
        for (batch, t, i) in parts {
            batches.push(batch);
            targets.extend(t);
            imitation.push(i);
        }
        let batch = RolloutBatch::concat(batches);
        let (loss, weight_sum, _) = self.apply(g);
        self.step += 1;
        let mut traj = Trajectories::from_rollouts(instances.to_vec(), &batch);
        traj.targets = targets;
        let stats = self.stats(&traj, loss, weight_sum, Imitation::pooled(imitation));
        let targets = std::mem::take(&mut traj.targets);
        (stats, batch, targets)
    }
}

/// Trains in one process, rollouts and learner steps in turn: the reference
/// the actor-learner system must match step for step (synchronous mode, one
/// worker), and the loop tests and benchmarks use. Step s trains on batch 0
/// of actor 0, worker 0 under weights version s (the instances and random
/// stream of [`policy::sampling::generate_batch`]): `batch_size` fresh instances
/// of `class` with POMO sampling rollouts from the current weights (with
/// [`super::OptimConfig::symmetries`] > 1, `batch_size / symmetries` fresh
/// ones and their symmetric copies).
pub fn train_single_process(
    learner: &mut Learner,
    class: problem::ProblemClass,
    batch_size: usize,
    steps: u64,
    mut on_step: impl FnMut(&StepStats),
) {
    for _ in 0..steps {
        on_step(&single_process_step(learner, class, batch_size).stats);
    }
}

/// What [`single_process_step`] trained on and measured.
pub struct SingleProcessStep {
    pub stats: StepStats,
    /// The stream the instances and rollouts came from (actor 0, worker 0).
    pub id: WorkerId,
    /// The weights version the rollouts were drawn with (the step before).
    pub version: u64,
    pub instances: Vec<Instance>,
    pub batch: RolloutBatch,
    /// [B] each instance's imitation target where one was made, or empty: none made.
    pub targets: Vec<Option<Solution>>,
}

/// One step of [`train_single_process`]: `batch_size` instances of `class`
/// from the stream of actor 0, worker 0 at the learner's current version,
/// sampled and trained on by [`Learner::sample_and_step`]. The training
/// server's `--inline` mode takes the same steps.
pub fn single_process_step(
    learner: &mut Learner,
    class: problem::ProblemClass,
    batch_size: usize,
) -> SingleProcessStep {
    let id = WorkerId { actor: 0, worker: 0 };
    let (version, seed) = (learner.step, learner.seed);
    let g = learner.config.symmetries.max(1);
    let instances = symmetric_copies(batch_instances(class, batch_size / g, seed, id, version, 0), g);
    let refs: Vec<&Instance> = instances.iter().collect();
    let (stats, batch, targets) =
        learner.sample_and_step_with_targets(&refs, &mut batch_rollout_rng(seed, id, version, 0));
    SingleProcessStep {
        stats,
        id,
        version,
        instances,
        batch,
        targets,
    }
}
