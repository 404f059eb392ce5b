//! The learner step: POMO's shared-baseline REINFORCE on teacher-forced
//! log-probabilities, with Adam, and checkpoints that resume exactly
//! (written and read in [`checkpoint`]).

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer, grad_clipping::GradientClippingConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};
use policy::rollout::{RouteState, decided_steps};
use policy::{Encoded, Policy, PolicyConfig, PomoStart, Queries};
use problem::instance::Instance;
use serde::{Deserialize, Serialize};

mod adam;
mod checkpoint;
mod local;
mod optim_config;
mod trajectories;

pub use adam::FusedAdam;
pub use checkpoint::export_policy;
pub use local::{SingleProcessStep, single_process_step, train_single_process};
pub use optim_config::{ImitationTargets, OptimConfig};
pub use trajectories::Trajectories;

/// What one learner step measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    pub step: u64,
    pub loss: f64,
    pub mean_cost: f64,
    /// Mean over instances of the best rollout's cost.
    pub best_cost: f64,
    /// Mean importance weight applied (1 when on-policy).
    pub mean_weight: f64,
    /// Self-imitation's term before its weight: -mean log pi(target).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imitation_loss: Option<f64>,
    /// Of the batch's instances, the share that came with an actor's target
    /// (1 with the learner's own one-per-instance targets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_share: Option<f64>,
    /// The targets' mean gain over their instance's shortest rollout,
    /// (best - target) / best: the actors' targets, or the learner's own
    /// (negative where they are longer than the batch's best samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_gain: Option<f64>,
}

/// What [`Learner::gradients`] returns.
pub struct BatchGradients {
    pub grads: GradientsParams,
    /// The batch's loss.
    pub loss: f64,
    /// The sum of the importance weights over the batch's trajectories.
    pub weight_sum: f64,
    /// The self-imitation term's value before its weight (-mean log pi of
    /// the targets), when the loss has one.
    pub imitation: Option<f64>,
    /// The learner's own targets' mean gain over their instance's shortest
    /// rollout, when it made them (the actors' come with the trajectories).
    pub target_gain: Option<f64>,
}

/// One chunk's self-imitation term: its value before the weight over
/// `count` targets, and the mean gain of the targets the learner made.
#[derive(Clone, Copy, Debug)]
struct ImitationPart {
    value: f64,
    count: usize,
    gain: Option<f64>,
}

/// The chunks' [`ImitationPart`]s pooled over the batch: the term's value
/// and the learner-made targets' gain, each a mean weighted by the chunks'
/// target counts.
#[derive(Clone, Copy, Debug, Default)]
struct Imitation {
    value: Option<f64>,
    gain: Option<f64>,
}

impl Imitation {
    fn pooled(parts: impl IntoIterator<Item = Option<ImitationPart>>) -> Self {
        let parts: Vec<ImitationPart> = parts.into_iter().flatten().collect();
        Imitation {
            value: pooled_mean(parts.iter().map(|p| Some((p.value, p.count)))),
            gain: pooled_mean(parts.iter().map(|p| p.gain.map(|g| (g, p.count)))),
        }
    }
}

/// The teacher-forcing contexts of every decided step of every trajectory,
/// [B, P * T] queries (T decided steps per tour), and the chosen node of each.
/// The decoder has no recurrent state (its queries depend only on h_first,
/// h_last and cluster means, its masks on the action prefix), so all steps of
/// all rollouts go through the network in one batched pass.
pub fn teacher_forcing(
    n_pairs: usize,
    forced_start: bool,
    per_instance: usize,
    actions: &[Vec<usize>],
) -> (Queries, Vec<usize>) {
    let steps = decided_steps(n_pairs, forced_start);
    let t = steps.len();
    let mut q = Queries {
        per_instance: per_instance * t,
        ..Queries::default()
    };
    let mut chosen = Vec::with_capacity(actions.len() * t);
    for tour in actions {
        let mut s = RouteState::new(n_pairs);
        for (i, &a) in tour.iter().enumerate().take(steps.end) {
            if i >= steps.start {
                q.first.push(s.first);
                q.last.push(s.last);
                s.push_mask(&mut q.infeasible);
                chosen.push(a);
            }
            s.visit(a);
        }
    }
    (q, chosen)
}

/// The learner: the policy on an autodiff device, Adam, the step counter and
/// the run seed. Every random stream of a run derives from (seed, actor,
/// worker, batch counter), so seed and step are the whole RNG state a
/// checkpoint needs.
pub struct Learner {
    pub model: Policy,
    optim: ModuleOptimizer,
    pub config: OptimConfig,
    pub step: u64,
    pub seed: u64,
    device: Device,
}

impl Learner {
    /// A fresh learner; `device` is the inner device (autodiff is added here).
    /// Weights are initialised from `seed`.
    pub fn new(policy: &PolicyConfig, config: OptimConfig, seed: u64, device: &Device) -> Self {
        let device = device.clone().autodiff();
        Learner {
            model: Policy::init(policy, &device, seed),
            optim: optimizer(&config),
            config,
            step: 0,
            seed,
            device,
        }
    }

    /// A copy of the current weights on the inner (inference) device.
    pub fn inference_model(&self) -> Policy {
        self.model.valid()
    }

    /// Teacher-forced log pi of each trajectory, [B, P] (autodiff graph attached).
    pub fn trajectory_log_probs(&self, traj: &Trajectories) -> Tensor<2> {
        let enc = encode_as_given(&self.model, &traj.instances);
        self.log_probs_of(&self.model, &enc, traj)
    }

    /// [`Learner::trajectory_log_probs`] under `model` (the learner's policy
    /// or a fork of it: the same weights on leaves of their own), from the
    /// trajectories' instances encoded by it, `enc`.
    fn log_probs_of(&self, model: &Policy, enc: &Encoded, traj: &Trajectories) -> Tensor<2> {
        let n = traj.instances[0].n_pairs();
        let (b, p) = (traj.instances.len(), traj.per_instance);
        let forced = model.config().pomo_start == PomoStart::Pickups;
        let (queries, chosen) = teacher_forcing(n, forced, p, &traj.actions);
        let t = queries.per_instance / p;
        if t == 0 {
            // One pair with a forced start: nothing was decided, log pi = 0.
            return Tensor::zeros([b, p], &self.device);
        }
        let out = model.log_probs(enc, &queries);
        let idx: Vec<i64> = chosen.iter().map(|&c| c as i64).collect();
        let idx = Tensor::<3, Int>::from_data(TensorData::new(idx, [b, p * t, 1]), &self.device);
        out.log_probs
            .gather(2, idx)
            .reshape([b, p, t])
            .sum_dim(2)
            .reshape([b, p])
    }

    /// POMO's REINFORCE loss with the shared baseline, top to bottom:
    /// reward = -cost; advantage = reward - mean over the instance's rollouts
    /// (over its group's, with [`OptimConfig::symmetries`] > 1);
    /// the leader's advantage (the group's best rollout) times
    /// [`OptimConfig::leader_weight`];
    /// w = min(1, pi/mu), detached, for trajectories from older weights;
    /// loss = -mean(w * advantage * log pi)
    ///        - self_imitation * mean over instances of log pi(x8 best tour)
    ///        (the best of greedy and, with `imitation_samples`, sampling;
    ///        with `imitation_search`, improved by local search)
    ///        - imitation_starts * mean over instances and pickup starts of
    ///        log pi(the start's best tour), chosen and searched likewise
    ///        (with `imitation_exact`, both terms' tours are the exact DP's:
    ///        the instance's optimum and each start's).
    /// Returns (loss, w).
    pub fn loss(&self, traj: &Trajectories) -> (Tensor<1>, Tensor<2>) {
        let enc = encode_as_given(&self.model, &traj.instances);
        self.loss_of(&self.model, &enc, traj)
    }

    /// [`Learner::loss`] under `model` from its encoding `enc` of the instances
    /// (see [`Learner::log_probs_of`]).
    fn loss_of(&self, model: &Policy, enc: &Encoded, traj: &Trajectories) -> (Tensor<1>, Tensor<2>) {
        let (loss, weight, _) = self.loss_parts(model, enc, traj);
        (loss, weight)
    }

    /// [`Learner::loss_of`] and the self-imitation term's own value
    /// (-mean log pi of its targets, before its weight) with the number of
    /// targets it averages, when it has one.
    fn loss_parts(
        &self,
        model: &Policy,
        enc: &Encoded,
        traj: &Trajectories,
    ) -> (Tensor<1>, Tensor<2>, Option<ImitationPart>) {
        let (b, p) = (traj.instances.len(), traj.per_instance);
        let log_pi = self.log_probs_of(model, enc, traj);
        let tensor = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [b, p]), &self.device);
        let cost = tensor(traj.costs.iter().map(|&c| c as f32).collect());
        let reward = cost.neg();
        let g = self.config.symmetries.max(1);
        assert_eq!(b % g, 0, "instances come in groups of {g} symmetric copies");
        let grouped = reward.clone().reshape([b / g, g * p]);
        let baseline = grouped.mean_dim(1).repeat_dim(1, g * p).reshape([b, p]);
        let advantage = (reward - baseline) * tensor(leader_factors(&traj.costs, g * p, self.config.leader_weight));
        let weight = if self.config.importance_weight {
            let mu = tensor(traj.behaviour_log_prob.iter().map(|&l| l as f32).collect());
            (log_pi.clone().detach() - mu).exp().clamp_max(1.0)
        } else {
            tensor(vec![1.0; b * p])
        };
        let loss = (weight.clone() * advantage * log_pi).mean().neg();
        let (w_best, w_starts) = (self.config.self_imitation, self.config.imitation_starts);
        if w_best == 0.0 && w_starts == 0.0 {
            return (loss, weight, None);
        }
        if self.config.actors_make_targets() {
            // -mean log pi over the instances whose actor sent a target.
            let (targets, have) = traj.actor_targets();
            let count = have.iter().filter(|&&h| h).count();
            if count == 0 {
                return (loss, weight, None);
            }
            let mask: Vec<f32> = have.iter().map(|&h| f32::from(u8::from(h))).collect();
            let mask = Tensor::<2>::from_data(TensorData::new(mask, [b, 1]), &self.device);
            let nll = (self.log_probs_of(model, enc, &targets) * mask)
                .sum()
                .div_scalar(count as f32)
                .neg();
            let part = ImitationPart {
                value: scalar(&nll),
                count,
                gain: None,
            };
            return (loss + nll.mul_scalar(w_best), weight, Some(part));
        }
        let per_start = if self.config.imitation_exact {
            Trajectories::exact_targets(&traj.instances)
                .expect("OptimConfig::check_pairs admits only what the DP solves")
        } else {
            Trajectories::imitation_targets(&model.valid(), &traj.instances, self.config.imitation_samples)
        };
        let (search, rounds) = (self.config.imitation_search, self.config.imitation_search_rounds);
        let nll = |t: &Trajectories| self.log_probs_of(model, enc, t).mean().neg();
        let (mut loss, mut value) = (loss, None);
        if w_best > 0.0 {
            let mut best = per_start.shortest_per_instance();
            if search {
                best = best.improved_by_search(rounds);
            }
            let term = nll(&best);
            value = Some(ImitationPart {
                value: scalar(&term),
                count: b,
                gain: Some(gain_over_best_rollout(traj, &best.costs)),
            });
            loss = loss + term.mul_scalar(w_best);
        }
        if w_starts > 0.0 {
            let mut starts = per_start;
            if search {
                starts = starts.improved_by_search(rounds);
            }
            loss = loss + nll(&starts).mul_scalar(w_starts);
        }
        (loss, weight, value)
    }

    /// The gradients of [`Learner::loss`] over the batch, computed in chunks
    /// of instances (each chunk's mean loss weighted by its share of the
    /// batch, so the chunks' sum is the batch's loss), with the loss and the
    /// sum of importance weights.
    pub fn gradients(&self, traj: &Trajectories) -> BatchGradients {
        let n = traj.instances[0].n_pairs();
        let b = traj.instances.len();
        let (mut g, parts) = self.chunked_gradients(b, traj.per_instance, n, |model, range| {
            let part = traj.slice(range);
            let enc = encode_as_given(model, &part.instances);
            let (loss, weight, imitation) = self.loss_parts(model, &enc, &part);
            ((loss, weight), imitation)
        });
        let imitation = Imitation::pooled(parts);
        (g.imitation, g.target_gain) = (imitation.value, imitation.gain);
        g
    }

    /// Gradients over a batch of `b` instances (`p` rollouts of `n_pairs`
    /// pairs each) from `chunk_loss(model, instances)`: a chunk's mean loss
    /// and importance weights under `model`, plus anything else the chunk
    /// produced (returned in chunk order).
    fn chunked_gradients<T: Send>(
        &self,
        b: usize,
        p: usize,
        n_pairs: usize,
        chunk_loss: impl Fn(&Policy, std::ops::Range<usize>) -> ((Tensor<1>, Tensor<2>), T) + Sync,
    ) -> (BatchGradients, Vec<T>) {
        // Self-imitation's targets go through the teacher-forced pass beside the rollouts.
        // (The actors' targets, one per instance, count as the first.)
        let targets = usize::from(self.config.self_imitation > 0.0)
            + if self.config.imitation_starts > 0.0 { n_pairs } else { 0 };
        let per_instance = (p + targets) * (2 * n_pairs) * (2 * n_pairs + 1);
        let threads = rayon::current_num_threads().max(1);
        let g = self.config.symmetries.max(1);
        let chunks = chunk_ranges(b, per_instance, self.config.chunk_elements, threads, g);
        let mut accumulator = GradientsAccumulator::<Policy>::new();
        let (mut loss, mut weight_sum, mut extras) = (0.0, 0.0, Vec::with_capacity(chunks.len()));
        // burn's CPU kernels run on one thread here (burn-flex without its
        // `rayon` feature: with it and `simd`, pdp20 train and greedy measured
        // no faster), and so do the fused products, so the chunks
        // (independent forward and backward passes) run side by side, one per
        // thread; their gradients are summed in chunk order, so the result
        // does not depend on which thread finished first.
        for wave in chunks.chunks(threads) {
            use rayon::prelude::*;
            let parts: Vec<(f64, f64, GradientsParams, T)> = wave
                .par_iter()
                .map(|range| {
                    // Fresh leaves with the same parameter ids: chunks sharing
                    // one leaf would share one autodiff graph and its lock.
                    let model = self.model.clone().fork(&self.device);
                    let share = range.len() as f64 / b as f64;
                    let ((loss, weight), extra) = chunk_loss(&model, range.clone());
                    let loss = loss.mul_scalar(share);
                    let (l, w) = (scalar(&loss), scalar(&weight.sum()));
                    (l, w, GradientsParams::from_grads(loss.backward(), &model), extra)
                })
                .collect();
            for (l, w, grads, extra) in parts {
                loss += l;
                weight_sum += w;
                accumulator.accumulate(&self.model, grads);
                extras.push(extra);
            }
        }
        let g = BatchGradients {
            grads: accumulator.grads(),
            loss,
            weight_sum,
            imitation: None,
            target_gain: None,
        };
        (g, extras)
    }

    /// One learner step: [`Learner::gradients`], then Adam.
    pub fn train_step(&mut self, traj: &Trajectories) -> StepStats {
        let (b, p) = (traj.instances.len(), traj.per_instance);
        let forced = self.model.config().pomo_start == PomoStart::Pickups;
        // A class whose every step is forced (one pair, pickup start) has
        // nothing to learn: the step is counted and the weights kept.
        let (loss_value, weight_sum, imitation) = if decided_steps(traj.instances[0].n_pairs(), forced).is_empty() {
            (0.0, (b * p) as f64, Imitation::default())
        } else {
            let g = self.gradients(traj);
            self.apply(g)
        };
        self.step += 1;
        self.stats(traj, loss_value, weight_sum, imitation)
    }

    /// Adam on the batch's gradients; returns its loss, weight sum and
    /// imitation term.
    fn apply(&mut self, g: BatchGradients) -> (f64, f64, Imitation) {
        self.model = self
            .optim
            .step(self.config.lr_at(self.step), self.model.clone(), g.grads);
        let imitation = Imitation {
            value: g.imitation,
            gain: g.target_gain,
        };
        (g.loss, g.weight_sum, imitation)
    }

    /// A finished step's statistics.
    fn stats(&self, traj: &Trajectories, loss: f64, weight_sum: f64, imitation: Imitation) -> StepStats {
        let (b, p) = (traj.instances.len(), traj.per_instance);
        let best: f64 = traj
            .costs
            .chunks(p)
            .map(|c| c.iter().cloned().fold(f64::INFINITY, f64::min))
            .sum();
        // The learner's own targets: one for every instance.
        let targets = traj.target_stats().or(imitation.gain.map(|g| (1.0, g)));
        StepStats {
            step: self.step,
            loss,
            mean_cost: traj.costs.iter().sum::<f64>() / (b * p) as f64,
            best_cost: best / b as f64,
            mean_weight: weight_sum / (b * p) as f64,
            imitation_loss: imitation.value,
            target_share: targets.map(|t| t.0),
            target_gain: targets.map(|t| t.1),
        }
    }
}

/// At most this many instances per chunk of the teacher-forced pass, memory
/// allowing: larger chunks fall out of the caches (pdp20, batch 256: chunks
/// of 26 instances trained 129.6 instances/s, of 43 110.6, of 128 105.7).
const MAX_CHUNK_INSTANCES: usize = 32;

/// The instance ranges of a batch of `b` instances for the teacher-forced
/// pass: at least `threads` of them (so every thread gets one), and each
/// small enough that `per_instance` elements per instance stay under
/// `chunk_elements` and at most [`MAX_CHUNK_INSTANCES`] instances. Ranges
/// hold whole groups of `group` instances (a baseline's symmetric copies,
/// which one chunk's loss must see together); `b` is a multiple of it.
fn chunk_ranges(
    b: usize,
    per_instance: usize,
    chunk_elements: usize,
    threads: usize,
    group: usize,
) -> Vec<std::ops::Range<usize>> {
    let g = group.max(1);
    let groups = b / g;
    let by_memory =
        (chunk_elements / (per_instance * g).max(1)).clamp(1, (MAX_CHUNK_INSTANCES / g).max(1).min(groups.max(1)));
    // A multiple of the threads, with sizes that differ by at most one
    // group, so no thread idles in a wave: measured at pdp20 batch 256,
    // five chunks on two threads trained 97.5 instances/s, twelve 127.7.
    let threads = threads.max(1);
    let parts = groups.div_ceil(by_memory).div_ceil(threads) * threads;
    policy::rollout::even_ranges(groups, parts)
        .into_iter()
        .map(|r| r.start * g..r.end * g)
        .collect()
}

/// The mean over chunks' (mean, count) values, each weighted by its count;
/// `None` if no chunk had one.
fn pooled_mean(parts: impl IntoIterator<Item = Option<(f64, usize)>>) -> Option<f64> {
    let (sum, count) = parts
        .into_iter()
        .flatten()
        .fold((0.0, 0), |(s, n), (mean, c)| (s + mean * c as f64, n + c));
    (count > 0).then(|| sum / count as f64)
}

/// The mean over instances of (shortest rollout - target) / shortest
/// rollout, for one target cost per instance.
fn gain_over_best_rollout(traj: &Trajectories, targets: &[f64]) -> f64 {
    let gains: f64 = targets
        .iter()
        .enumerate()
        .map(|(k, &t)| traj.gain_over_best(k, t))
        .sum();
    gains / targets.len().max(1) as f64
}

/// [B * P] advantage factors: `leader` for the first shortest rollout of each
/// group of `group` consecutive ones, 1 for the others.
fn leader_factors(costs: &[f64], group: usize, leader: f64) -> Vec<f32> {
    let mut f = vec![1.0; costs.len()];
    if leader != 1.0 {
        for (k, c) in costs.chunks(group).enumerate() {
            let best = (0..c.len()).fold(0, |b, i| if c[i] < c[b] { i } else { b });
            f[k * group + best] = leader as f32;
        }
    }
    f
}

/// Adam (fused on flex: see [`FusedAdam`]), with the configured gradient clipping.
fn optimizer(cfg: &OptimConfig) -> ModuleOptimizer {
    // epsilon 1e-8 as PyTorch's Adam, which the authors trained with.
    let optim = ModuleOptimizer::from(FusedAdam::new(1e-8));
    match cfg.grad_clip_norm {
        Some(norm) => optim.with_grad_clipping(GradientClippingConfig::Norm(norm).init()),
        None => optim,
    }
}

/// `instances` encoded by `model` as given (no symmetry): what the learner trains on.
fn encode_as_given(model: &Policy, instances: &[&Instance]) -> Encoded {
    model.encode(instances, &vec![0; instances.len()])
}

fn scalar<const D: usize>(t: &Tensor<D>) -> f64 {
    policy::decoder::to_vec(t.clone())[0] as f64
}

#[cfg(test)]
mod tests {
    use super::chunk_ranges;

    #[test]
    fn chunk_ranges_cover_the_batch_within_the_memory_bound_and_feed_every_thread() {
        for (b, per, limit, threads) in [
            (64, 4200, 1_000_000, 2),
            (256, 4200, 250_000, 2),
            (512, 550, 1_000_000, 2),
            (64, 259_200, 1_000_000, 2),
            (5, 10, 1, 4),
            (1, 10, 1000, 8),
        ] {
            let r = chunk_ranges(b, per, limit, threads, 1);
            let covered: Vec<usize> = r.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(covered, (0..b).collect::<Vec<_>>(), "{b} {per} {limit} {threads}");
            assert!(r.len() >= threads.min(b), "{r:?}");
            assert!(
                r.len().is_multiple_of(threads) || r.len() == b,
                "{r:?}: a multiple of {threads} threads"
            );
            let biggest = r.iter().map(|r| r.len()).max().unwrap();
            assert!(biggest == 1 || biggest * per <= limit, "{r:?}");
            assert!(biggest <= super::MAX_CHUNK_INSTANCES, "{r:?}");
            assert!(biggest - r.iter().map(|r| r.len()).min().unwrap() <= 1, "{r:?}");
        }
    }

    #[test]
    fn chunk_ranges_keep_symmetric_groups_whole() {
        for (b, per, limit, threads, g) in [
            (64, 2100, 8_000_000, 2, 8),
            (512, 2100, 8_000_000, 2, 8),
            (24, 4200, 10_000, 2, 8),
            (16, 10, 1000, 4, 4),
            (8, 10, 1000, 2, 8),
        ] {
            let r = chunk_ranges(b, per, limit, threads, g);
            let covered: Vec<usize> = r.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(covered, (0..b).collect::<Vec<_>>(), "{b} {per} {limit} {threads} {g}");
            assert!(
                r.iter().all(|r| r.start % g == 0 && r.len() % g == 0),
                "{r:?}: groups of {g}"
            );
            let biggest = r.iter().map(|r| r.len()).max().unwrap();
            assert!(biggest == g || biggest * per <= limit, "{r:?}");
            assert!(biggest <= super::MAX_CHUNK_INSTANCES.max(g), "{r:?}");
        }
    }
}
