//! POMO rollouts on the inference backend: encode a batch once, then decode
//! every rollout of every instance in one batched loop.
//!
//! The decoding state (visited nodes, current node, cluster entry node) lives
//! in plain Rust and the feasibility mask follows from it: a node is allowed
//! iff it is unvisited and, for a delivery, its pickup is visited; the depot
//! only closes the tour, which needs no decision. So every tour is feasible by
//! construction, whatever the weights.

use crate::instance::{Instance, role_of};
use crate::model::{Encoded, Policy, PomoStart, Queries};
use crate::rng::Pcg64;
use crate::tour::tour_cost;

/// How each step picks its node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decode {
    /// Multi-start greedy: one rollout per pickup start, argmax at each step.
    Greedy,
    /// `k` sampled rollouts per instance, spread over the starts.
    Sample(usize),
}

impl std::str::FromStr for Decode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "greedy" {
            return Ok(Decode::Greedy);
        }
        let k = s
            .strip_prefix("sample:")
            .and_then(|k| k.parse::<usize>().ok())
            .filter(|&k| k > 0);
        k.map(Decode::Sample)
            .ok_or_else(|| format!("`{s}` is not a decoding: expected `greedy` or `sample:K` with K >= 1"))
    }
}

impl std::fmt::Display for Decode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Decode::Greedy => write!(f, "greedy"),
            Decode::Sample(k) => write!(f, "sample:{k}"),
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
        (PomoStart::Depot, Decode::Sample(_)) => None,
        _ => Some(1 + p % n_pairs),
    }
}

/// Rollouts per instance for a decoding.
pub fn rollouts_per_instance(n_pairs: usize, decode: Decode) -> usize {
    match decode {
        Decode::Greedy => n_pairs,
        Decode::Sample(k) => k,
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

/// Decodes `per_instance` rollouts for every instance of `enc` (instances in
/// the same order), sampling from `rng` when `decode` samples. `costs_of`
/// gives the original instances (their coordinates price the tours).
pub fn decode(
    policy: &Policy,
    enc: &Encoded,
    instances: &[&Instance],
    decode: Decode,
    rng: &mut Pcg64,
) -> RolloutBatch {
    let (b, n) = (enc.batch, enc.n_pairs);
    let m = 2 * n + 1;
    let start = policy.config().pomo_start;
    let p = rollouts_per_instance(n, decode);
    let mut states: Vec<RouteState> = (0..b * p).map(|_| RouteState::new(n)).collect();
    let mut log_probs = vec![0f64; b * p];
    let forced = start_of(0, n, start, decode).is_some();
    if forced {
        for (k, s) in states.iter_mut().enumerate() {
            s.visit(start_of(k % p, n, start, decode).expect("forced start"));
        }
    }
    let (mut stay_sum, mut stay_count) = (0.0, 0usize);
    let mut q = Queries {
        per_instance: p,
        ..Queries::default()
    };
    for _step in decided_steps(n, forced) {
        q.first.clear();
        q.last.clear();
        q.infeasible.clear();
        for s in &states {
            q.first.push(s.first);
            q.last.push(s.last);
            s.push_mask(&mut q.infeasible);
        }
        let out = policy.log_probs(enc, &q);
        let lp: Vec<f32> = out.log_probs.into_data().try_into_vec::<f32>().expect("f32 log-probs");
        if let Some(ps) = out.p_stay {
            let v: Vec<f32> = ps.into_data().try_into_vec::<f32>().expect("f32 p_stay");
            stay_sum += v.iter().map(|&x| x as f64).sum::<f64>();
            stay_count += v.len();
        }
        for (k, s) in states.iter_mut().enumerate() {
            let row = &lp[k * m..(k + 1) * m];
            let choice = match decode {
                Decode::Greedy => (0..m)
                    .filter(|&v| s.feasible(v))
                    .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                    .expect("a feasible node"),
                Decode::Sample(_) => sample(row, s, rng),
            };
            log_probs[k] += row[choice] as f64;
            s.visit(choice);
        }
    }
    let rollouts = states
        .into_iter()
        .zip(log_probs)
        .enumerate()
        .map(|(k, (mut s, log_prob))| {
            s.visit_last();
            let cost = tour_cost(instances[k / p], &s.actions);
            Rollout {
                actions: s.actions,
                log_prob,
                cost,
            }
        })
        .collect();
    RolloutBatch {
        per_instance: p,
        rollouts,
        mean_p_stay: (stay_count > 0).then(|| stay_sum / stay_count as f64),
    }
}

/// Inverse-CDF sampling over the feasible nodes of one row of log-probabilities.
fn sample(row: &[f32], s: &RouteState, rng: &mut Pcg64) -> usize {
    let feasible: Vec<usize> = (0..row.len()).filter(|&v| s.feasible(v)).collect();
    let weights: Vec<f64> = feasible.iter().map(|&v| (row[v] as f64).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut u = rng.next_f64() * total;
    for (&v, w) in feasible.iter().zip(&weights) {
        if u < *w {
            return v;
        }
        u -= w;
    }
    *feasible.last().expect("a feasible node")
}

/// Encodes and decodes in one call, each instance under symmetry `syms[i]`.
pub fn rollout(policy: &Policy, instances: &[&Instance], syms: &[usize], how: Decode, rng: &mut Pcg64) -> RolloutBatch {
    let enc = policy.encode(instances, syms);
    decode(policy, &enc, instances, how, rng)
}
