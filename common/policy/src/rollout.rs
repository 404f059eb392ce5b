//! POMO rollouts on the inference backend: encode a batch once, then decode
//! every rollout of every instance in one batched loop.
//!
//! The decoding state (visited nodes, current node, cluster entry node) lives
//! in plain Rust and the feasibility mask follows from it: a node is allowed
//! iff it is unvisited and, for a delivery, its pickup is visited; the depot
//! only closes the tour, which needs no decision. So every tour is feasible by
//! construction, whatever the weights.

use crate::cost_bias::{self, CostBias};
use crate::inference::BatchArrays;
use crate::numerics::scale_and_renormalise;
use crate::{Policy, PomoStart};
use problem::instance::{Instance, role_of};
use problem::rng::Pcg64;
use problem::tour::tour_cost;

/// How each step picks its node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decode {
    /// Multi-start greedy: one rollout per pickup start, argmax at each step.
    Greedy,
    /// `k` sampled rollouts per instance, spread over the starts.
    Sample(usize),
    /// `k` sampled rollouts per instance from the policy's distribution at
    /// a temperature: each step's log-probabilities divided by T, then
    /// renormalised. T > 1 spreads the samples, for instances whose costs
    /// the coordinates the policy reads describe only roughly (travel
    /// times): the best of K tours, priced by the instance's own costs, then
    /// comes from a wider neighbourhood of the policy's mode.
    SampleAt(usize, Temperature),
}

/// A sampling temperature: finite and > 0 (so never NaN, hence `Eq`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Temperature(f32);

impl Eq for Temperature {}

impl Temperature {
    /// `None` unless `t` is finite and > 0.
    pub fn new(t: f32) -> Option<Temperature> {
        (t.is_finite() && t > 0.0).then_some(Temperature(t))
    }

    pub fn get(self) -> f32 {
        self.0
    }
}

impl Decode {
    /// Whether the decoding draws at random (`sample:K`, `sample:K@T`).
    pub fn samples(self) -> bool {
        !matches!(self, Decode::Greedy)
    }

    /// The temperature the decoding samples at (1 for `sample:K`).
    pub fn temperature(self) -> f32 {
        match self {
            Decode::SampleAt(_, t) => t.get(),
            _ => 1.0,
        }
    }
}

impl std::str::FromStr for Decode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "greedy" {
            return Ok(Decode::Greedy);
        }
        let usage = || {
            format!(
                "`{s}` is not a decoding: expected `greedy`, `sample:K` with K >= 1, or `sample:K@T` \
                 (at temperature T > 0, e.g. sample:1280@1.5)"
            )
        };
        let rest = s.strip_prefix("sample:").ok_or_else(usage)?;
        let (k, t) = match rest.split_once('@') {
            Some((k, t)) => (k, Some(t)),
            None => (rest, None),
        };
        let k = k.parse::<usize>().ok().filter(|&k| k > 0).ok_or_else(usage)?;
        match t {
            None => Ok(Decode::Sample(k)),
            Some(t) => {
                let t = t.parse::<f32>().ok().and_then(Temperature::new).ok_or_else(usage)?;
                Ok(Decode::SampleAt(k, t))
            }
        }
    }
}

impl std::fmt::Display for Decode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Decode::Greedy => write!(f, "greedy"),
            Decode::Sample(k) => write!(f, "sample:{k}"),
            Decode::SampleAt(k, t) => write!(f, "sample:{k}@{}", t.get()),
        }
    }
}

/// One decoded tour.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    /// [2n] the tour, depot excluded (interchange convention).
    pub actions: Vec<usize>,
    /// Behaviour log-probability: the sum of log pi over the decided steps
    /// (see [`decided_steps`]).
    pub log_prob: f64,
    pub cost: f64,
}

/// The rollouts of a batch, row-major [B, P].
#[derive(Clone, Debug)]
pub struct RolloutBatch {
    pub per_instance: usize,
    pub rollouts: Vec<Rollout>,
    /// Mean gate output p_stay over all decided steps (dual-decoder variants).
    pub mean_p_stay: Option<f64>,
}

impl RolloutBatch {
    /// Batches of consecutive slices of instances (one decoding), as one.
    pub fn concat(parts: Vec<RolloutBatch>) -> RolloutBatch {
        let per_instance = parts.first().map_or(1, |b| b.per_instance);
        // Every rollout has the same number of decided steps, so the mean
        // p_stay over all steps weighs each part by its rollouts.
        let stay: Option<Vec<(f64, usize)>> = parts
            .iter()
            .map(|b| b.mean_p_stay.map(|m| (m * b.rollouts.len() as f64, b.rollouts.len())))
            .collect();
        let mean_p_stay = stay.map(|s| {
            let (sum, count) = s.iter().fold((0.0, 0), |(a, c), &(x, k)| (a + x, c + k));
            sum / count.max(1) as f64
        });
        RolloutBatch {
            per_instance,
            rollouts: parts.into_iter().flat_map(|b| b.rollouts).collect(),
            mean_p_stay,
        }
    }

    /// The shortest rollout of each group of `group` consecutive rollouts:
    /// per instance with `per_instance`, per original instance of an x8
    /// augmented batch with `8 * per_instance`.
    pub fn best(&self, group: usize) -> impl Iterator<Item = &Rollout> {
        self.rollouts.chunks(group.max(1)).map(|g| {
            g.iter()
                .min_by(|a, b| a.cost.total_cmp(&b.cost))
                .expect("non-empty group")
        })
    }
}

/// The steps whose action the policy decides, `first..2n-1`: the start is
/// forced when it is given (POMO's pickup starts), and the last step has a
/// single feasible node (log-probability exactly 0), so neither is decoded.
pub fn decided_steps(n_pairs: usize, forced_start: bool) -> std::ops::Range<usize> {
    (forced_start as usize)..(2 * n_pairs - 1)
}

/// The start of rollout `p` of `per_instance`: `Some(pickup)` when forced.
pub fn start_of(p: usize, n_pairs: usize, start: PomoStart, decode: Decode) -> Option<usize> {
    match (start, decode) {
        (PomoStart::Depot, d) if d.samples() => None,
        _ => Some(1 + p % n_pairs),
    }
}

/// Rollouts per instance for a decoding.
pub fn rollouts_per_instance(n_pairs: usize, decode: Decode) -> usize {
    match decode {
        Decode::Greedy => n_pairs,
        Decode::Sample(k) | Decode::SampleAt(k, _) => k,
    }
}

/// The running state of one rollout.
#[derive(Clone, Debug)]
pub struct RouteState {
    n: usize,
    visited: Vec<bool>,
    pub last: usize,
    /// The node by which the route entered its current cluster (the depot before any customer).
    pub first: usize,
    pub actions: Vec<usize>,
}

impl RouteState {
    pub fn new(n: usize) -> Self {
        RouteState {
            n,
            visited: vec![false; 2 * n + 1],
            last: 0,
            first: 0,
            actions: Vec::with_capacity(2 * n),
        }
    }

    pub fn feasible(&self, node: usize) -> bool {
        node != 0 && !self.visited[node] && (node <= self.n || self.visited[node - self.n])
    }

    /// Replaces `out` with the feasible nodes, in increasing order.
    #[inline]
    pub fn feasible_nodes(&self, out: &mut Vec<usize>) {
        out.clear();
        for v in 1..=2 * self.n {
            if self.feasible(v) {
                out.push(v);
            }
        }
    }

    /// Appends the mask row ([N], true = infeasible) to `out`.
    pub fn push_mask(&self, out: &mut Vec<bool>) {
        out.extend((0..=2 * self.n).map(|v| !self.feasible(v)));
    }

    pub fn visit(&mut self, node: usize) {
        debug_assert!(self.feasible(node), "node {node} is not feasible");
        let (from, to) = (role_of(self.last, self.n), role_of(node, self.n));
        if self.actions.is_empty() || from != to {
            self.first = node; // entering a (new) customer cluster
        }
        self.visited[node] = true;
        self.last = node;
        self.actions.push(node);
    }

    /// Visits the only feasible node left (the last step).
    pub fn visit_last(&mut self) {
        let v = (1..=2 * self.n).find(|&v| self.feasible(v)).expect("one node left");
        self.visit(v);
    }
}

/// Decodes `per_instance` rollouts for every instance of `parts` (the
/// inference arrays of consecutive slices of the batch, in order), sampling
/// from `rng` when `decode` samples. `instances` are the original instances
/// (their coordinates price the tours).
///
/// Instances decode in parallel, each on its own random stream drawn from
/// `rng` in instance order, so the result does not depend on the threads.
pub fn decode(
    policy: &Policy,
    parts: &[BatchArrays],
    instances: &[&Instance],
    decode: Decode,
    rng: &mut Pcg64,
) -> RolloutBatch {
    let seeds = instance_seeds(instances.len(), decode, rng);
    decode_seeded(policy, parts, instances, decode, &seeds)
}

/// The random streams [`decode`] gives `b` instances: one seed each, drawn
/// from `rng` in instance order, when `decode` samples.
pub fn instance_seeds(b: usize, decode: Decode, rng: &mut Pcg64) -> Vec<Option<u64>> {
    (0..b).map(|_| decode.samples().then(|| rng.next_u64())).collect()
}

/// [`decode`] with each instance's stream given (see [`instance_seeds`]).
pub fn decode_seeded(
    policy: &Policy,
    parts: &[BatchArrays],
    instances: &[&Instance],
    decode: Decode,
    seeds: &[Option<u64>],
) -> RolloutBatch {
    decode_seeded_biased(policy, parts, instances, decode, CostBias::NONE, seeds)
}

fn decode_seeded_biased(
    policy: &Policy,
    parts: &[BatchArrays],
    instances: &[&Instance],
    decode: Decode,
    bias: CostBias,
    seeds: &[Option<u64>],
) -> RolloutBatch {
    use rayon::prelude::*;
    let start = policy.config().pomo_start;
    let p = rollouts_per_instance(instances[0].n_pairs(), decode);
    // (part, index within it) of every instance of the batch.
    let located: Vec<(usize, usize)> = parts
        .iter()
        .enumerate()
        .flat_map(|(k, a)| (0..a.batch()).map(move |b| (k, b)))
        .collect();
    assert_eq!(located.len(), instances.len(), "one instance per encoded row");
    assert_eq!(seeds.len(), instances.len(), "one stream per instance");
    let per_instance: Vec<(Vec<Rollout>, f64, usize)> = seeds
        .par_iter()
        .zip(located)
        .enumerate()
        .map(|(i, (seed, (k, b)))| {
            let mut rng = seed.map(Pcg64::seed);
            decode_instance(&parts[k], b, instances[i], start, decode, bias, rng.as_mut())
        })
        .collect();
    let (mut stay_sum, mut stay_count) = (0.0, 0usize);
    let mut rollouts = Vec::with_capacity(instances.len() * p);
    for (r, sum, count) in per_instance {
        rollouts.extend(r);
        stay_sum += sum;
        stay_count += count;
    }
    RolloutBatch {
        per_instance: p,
        rollouts,
        mean_p_stay: (stay_count > 0).then(|| stay_sum / stay_count as f64),
    }
}

/// `p` rollouts of instance `b`; also the sum and count of p_stay over the
/// decided steps. `rng` is given iff `decode` samples.
///
/// Compiled twice, for the baseline CPU and for AVX2 with FMA, picked at run
/// time, with the decoder's arithmetic inlined here. Measured when added:
/// pdp80 greedy 37.4 -> 38.1 instances/s, little, because the loop is bound by
/// gathers over feasible nodes and short rows more than by vector width.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn decode_instance(
    arrays: &BatchArrays,
    b: usize,
    instance: &Instance,
    start: PomoStart,
    decode: Decode,
    bias: CostBias,
    mut rng: Option<&mut Pcg64>,
) -> (Vec<Rollout>, f64, usize) {
    let policy = &mut arrays.instance(b);
    let n = instance.n_pairs();
    let p = rollouts_per_instance(n, decode);
    let (mut stay_sum, mut stay_count) = (0.0, 0usize);
    let (mut feasible, mut lp) = (Vec::with_capacity(2 * n), Vec::with_capacity(2 * n));
    let mut rollouts = Vec::with_capacity(p);
    let inverse_t = 1.0 / decode.temperature();
    let bias = bias.table(instance);
    let m = 2 * n + 1;
    for r in 0..p {
        let mut s = RouteState::new(n);
        let first = start_of(r, n, start, decode);
        if let Some(node) = first {
            s.visit(node);
        }
        let mut log_prob = 0f64;
        for _step in decided_steps(n, first.is_some()) {
            s.feasible_nodes(&mut feasible);
            if let Some(stay) = policy.log_probs(s.first, s.last, &feasible, &mut lp) {
                stay_sum += stay as f64;
                stay_count += 1;
            }
            if inverse_t != 1.0 {
                scale_and_renormalise(&mut lp, inverse_t);
            }
            if let Some(t) = bias.as_ref().filter(|_| cost_bias::biases_rollout(r, p)) {
                cost_bias::apply(&mut lp, &t[s.last * m..(s.last + 1) * m], &feasible);
            }
            let i = match rng.as_deref_mut() {
                None => argmax(&lp),
                Some(rng) => sample(&lp, rng),
            };
            log_prob += lp[i] as f64;
            s.visit(feasible[i]);
        }
        s.visit_last();
        let cost = tour_cost(instance, &s.actions);
        rollouts.push(Rollout {
            actions: s.actions,
            log_prob,
            cost,
        });
    }
    (rollouts, stay_sum, stay_count)
}

/// The index of the largest value, the last of equal maxima (as `Iterator::max_by`).
#[inline(always)]
fn argmax(x: &[f32]) -> usize {
    let mut best = 0;
    for i in 1..x.len() {
        if x[i] >= x[best] {
            best = i;
        }
    }
    best
}

/// Inverse-CDF sampling: the index of one of `log_probs` (the feasible nodes' log-probabilities).
fn sample(log_probs: &[f32], rng: &mut Pcg64) -> usize {
    let weights: Vec<f64> = log_probs.iter().map(|&x| (x as f64).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut u = rng.next_f64() * total;
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    log_probs.len() - 1
}

/// [`rollout`] with a [`CostBias`] on the later half of each instance's
/// rollouts ([`cost_bias::biases_rollout`]; evaluation only: those
/// rollouts' log-probabilities are the biased distribution's).
pub fn rollout_biased(
    policy: &Policy,
    instances: &[&Instance],
    syms: &[usize],
    how: Decode,
    bias: CostBias,
    rng: &mut Pcg64,
) -> RolloutBatch {
    let parts = encode_for_decoding(policy, instances, syms);
    let seeds = instance_seeds(instances.len(), how, rng);
    decode_seeded_biased(policy, &parts, instances, how, bias, &seeds)
}

/// Encodes and decodes in one call, each instance under symmetry `syms[i]`.
///
/// burn's encoder runs on one thread (see `Learner`'s chunks), so the batch is encoded
/// in one slice per rayon thread, side by side (instances are encoded
/// independently: the slices give what the whole batch would).
pub fn rollout(policy: &Policy, instances: &[&Instance], syms: &[usize], how: Decode, rng: &mut Pcg64) -> RolloutBatch {
    rollout_biased(policy, instances, syms, how, CostBias::NONE, rng)
}

/// The inference arrays [`decode`] takes, each instance under symmetry
/// `syms[i]`: what [`rollout`] encodes, for decoding one encoding more than once.
pub fn encode_for_decoding(policy: &Policy, instances: &[&Instance], syms: &[usize]) -> Vec<BatchArrays> {
    use rayon::prelude::*;
    even_ranges(instances.len(), rayon::current_num_threads())
        .into_par_iter()
        .map(|r| policy.inference_arrays(&policy.encode(&instances[r.clone()], &syms[r])))
        .collect()
}

/// `0..len` cut into `parts` consecutive ranges (fewer when `len` is
/// smaller) whose sizes differ by at most one.
pub fn even_ranges(len: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let count = parts.clamp(1, len.max(1));
    (0..count)
        .map(|k| (k * len / count)..((k + 1) * len / count))
        .filter(|r| !r.is_empty())
        .collect()
}
