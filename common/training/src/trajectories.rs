//! What the learner learns from: the trajectories of a batch (from actors
//! or from a rollout), and the self-imitation targets made from them (the
//! policy's best x8 tours, greedy or sampled, improved by local search).

use policy::Policy;
use problem::Instance;
use problem::solver::Solution;

/// Trajectories to learn from: `per_instance` rollouts of each instance,
/// row-major [B, P].
#[derive(Clone, Debug)]
pub struct Trajectories<'a> {
    pub instances: Vec<&'a Instance>,
    pub per_instance: usize,
    /// [B * P] tours (2n nodes each).
    pub actions: Vec<Vec<usize>>,
    /// [B * P] behaviour log-probabilities (as the actor computed them).
    pub behaviour_log_prob: Vec<f64>,
    /// [B * P] tour costs.
    pub costs: Vec<f64>,
    /// [B] each instance's imitation target made by its actor
    /// ([`policy::sampling::ActorBatch::targets`]), or empty: none came.
    pub targets: Vec<Option<Solution>>,
}

impl<'a> Trajectories<'a> {
    /// The trajectories of several actor batches (as assembled by the learner).
    pub fn from_actor_batches(batches: &'a [policy::sampling::ActorBatch]) -> Self {
        let per_instance = batches.first().map_or(1, |b| b.per_instance);
        Trajectories {
            instances: batches.iter().flat_map(|b| b.instances.iter()).collect(),
            per_instance,
            actions: batches.iter().flat_map(|b| b.actions.iter().cloned()).collect(),
            behaviour_log_prob: batches
                .iter()
                .flat_map(|b| b.behaviour_log_prob.iter().copied())
                .collect(),
            costs: batches.iter().flat_map(|b| b.costs.iter().copied()).collect(),
            targets: if batches.iter().all(|b| b.targets.is_empty()) {
                Vec::new()
            } else {
                batches
                    .iter()
                    .flat_map(|b| {
                        if b.targets.is_empty() {
                            vec![None; b.instances.len()]
                        } else {
                            b.targets.clone()
                        }
                    })
                    .collect()
            },
        }
    }

    /// The trajectories of instances `range`.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Trajectories<'a> {
        let p = self.per_instance;
        let rows = range.start * p..range.end * p;
        Trajectories {
            instances: self.instances[range.clone()].to_vec(),
            per_instance: p,
            actions: self.actions[rows.clone()].to_vec(),
            behaviour_log_prob: self.behaviour_log_prob[rows.clone()].to_vec(),
            costs: self.costs[rows].to_vec(),
            targets: self.targets.get(range).map_or_else(Vec::new, <[_]>::to_vec),
        }
    }

    /// The self-imitation targets, one row per pickup start (row s - 1 of an
    /// instance begins at pickup s, as POMO's rollouts do): the shortest tour
    /// that begins there among multi-start greedy and, unless `samples` is 0
    /// ([`OptimConfig::imitation_samples`]), that many sampled tours, in each
    /// of the eight views, encoded once for both. Sampling draws from a fixed
    /// seed, so a step's targets do not depend on what ran before it.
    pub fn imitation_targets(policy: &Policy, instances: &[&'a Instance], samples: usize) -> Self {
        use policy::rollout::{Decode, decode, encode_for_decoding};
        let (copies, syms) = eight_views(instances);
        let parts = encode_for_decoding(policy, &copies, &syms);
        let decoded = |how| decode(policy, &parts, &copies, how, &mut problem::rng::Pcg64::seed(0));
        let greedy = decoded(Decode::Greedy);
        let sampled = (samples > 0).then(|| decoded(Decode::Sample(samples)));
        let n = instances.first().map_or(0, |i| i.n_pairs());
        let mut targets = Trajectories {
            instances: instances.to_vec(),
            per_instance: n,
            actions: Vec::with_capacity(instances.len() * n),
            behaviour_log_prob: Vec::with_capacity(instances.len() * n),
            costs: Vec::with_capacity(instances.len() * n),
            targets: Vec::new(),
        };
        /// Instance `i`'s rollouts in all eight views.
        fn views(b: &policy::rollout::RolloutBatch, i: usize) -> std::slice::Iter<'_, policy::rollout::Rollout> {
            let g = 8 * b.per_instance;
            b.rollouts[i * g..(i + 1) * g].iter()
        }
        for i in 0..instances.len() {
            // Greedy first: a sampled tour replaces it only when shorter.
            let pool: Vec<&policy::rollout::Rollout> = views(&greedy, i)
                .chain(sampled.iter().flat_map(|s| views(s, i)))
                .collect();
            for start in 1..=n {
                let best = pool
                    .iter()
                    .filter(|r| r.actions[0] == start)
                    .min_by(|a, b| a.cost.total_cmp(&b.cost))
                    .expect("multi-start greedy decodes every start");
                targets.actions.push(best.actions.clone());
                targets.behaviour_log_prob.push(best.log_prob);
                targets.costs.push(best.cost);
            }
        }
        targets
    }

    /// The exact targets, in [`Trajectories::imitation_targets`]' layout:
    /// row s - 1 of an instance is the shortest tour that begins at pickup s
    /// ([`problem::solver::ExactSolver::solve_each_start`]), solved on
    /// rayon's threads. No policy decoded them, so their behaviour
    /// log-probabilities are NaN. Fails as the solver does, for an instance
    /// past its memory limit ([`crate::OptimConfig::check_pairs`] refuses such
    /// a class before training starts).
    pub fn exact_targets(instances: &[&'a Instance]) -> Result<Self, problem::solver::ExactError> {
        use rayon::prelude::*;
        let solver = problem::solver::ExactSolver::default();
        let rows: Vec<Vec<Solution>> = instances
            .par_iter()
            .map(|inst| solver.solve_each_start(inst))
            .collect::<Result<_, _>>()?;
        let n = instances.first().map_or(0, |i| i.n_pairs());
        let rows = rows.into_iter().flatten();
        let (actions, costs): (Vec<_>, Vec<_>) = rows.map(|r| (r.tour, r.cost)).unzip();
        Ok(Trajectories {
            instances: instances.to_vec(),
            per_instance: n,
            behaviour_log_prob: vec![f64::NAN; actions.len()],
            actions,
            costs,
            targets: Vec::new(),
        })
    }

    /// Each instance's shortest row (the first of equals): the one target per
    /// instance that [`OptimConfig::self_imitation`] teaches.
    pub fn shortest_per_instance(&self) -> Self {
        let p = self.per_instance.max(1);
        let rows: Vec<usize> = self
            .costs
            .chunks(p)
            .enumerate()
            .map(|(i, c)| i * p + (0..c.len()).fold(0, |b, k| if c[k] < c[b] { k } else { b }))
            .collect();
        Trajectories {
            instances: self.instances.clone(),
            per_instance: 1,
            actions: rows.iter().map(|&k| self.actions[k].clone()).collect(),
            behaviour_log_prob: rows.iter().map(|&k| self.behaviour_log_prob[k]).collect(),
            costs: rows.iter().map(|&k| self.costs[k]).collect(),
            targets: Vec::new(),
        }
    }

    /// Every tour improved by the heuristic solver's local search (never
    /// longer), then by `rounds` of its ruin and recreate (0: none;
    /// [`problem::solver::HeuristicSolver::improve`], seeded by the row, so a
    /// step's targets do not depend on what ran before it). The behaviour
    /// log-probabilities of the tours it changed become NaN: the policy did
    /// not decode those, so no importance weight may use them.
    /// With one row per start ([`Trajectories::imitation_targets`]' layout,
    /// `per_instance` = n), each row keeps its start: a search that moved the
    /// first pickup competes for that pickup's row instead.
    pub fn improved_by_search(mut self, rounds: usize) -> Self {
        use rayon::prelude::*;
        let p = self.per_instance;
        let n = self.instances.first().map_or(0, |i| i.n_pairs());
        assert!(p == 1 || p == n, "one tour per instance or one per start, not {p}");
        let searched: Vec<(usize, Vec<usize>, f64)> = (0..self.actions.len())
            .into_par_iter()
            .map(|k| {
                let inst = self.instances[k / p];
                let better = problem::solver::HeuristicSolver::improve(inst, &self.actions[k], rounds, k as u64);
                let row = if p == 1 { k } else { k / p * p + better.tour[0] - 1 };
                (row, better.tour, better.cost)
            })
            .collect();
        for (row, tour, cost) in searched {
            self.keep_if_shorter(row, tour, cost, f64::NAN);
        }
        self
    }

    /// Row `k` becomes (`tour`, `cost`, `log_prob`) if `cost` is lower.
    fn keep_if_shorter(&mut self, k: usize, tour: Vec<usize>, cost: f64, log_prob: f64) {
        if cost < self.costs[k] {
            self.actions[k] = tour;
            self.costs[k] = cost;
            self.behaviour_log_prob[k] = log_prob;
        }
    }

    pub fn from_rollouts(instances: Vec<&'a Instance>, batch: &policy::rollout::RolloutBatch) -> Self {
        Trajectories {
            instances,
            per_instance: batch.per_instance,
            actions: batch.rollouts.iter().map(|r| r.actions.clone()).collect(),
            behaviour_log_prob: batch.rollouts.iter().map(|r| r.log_prob).collect(),
            costs: batch.rollouts.iter().map(|r| r.cost).collect(),
            targets: Vec::new(),
        }
    }

    /// Each instance's target made from its own rollouts by the solvers, as
    /// an actor makes them ([`policy::sampling::ActorBatch::make_targets`]):
    /// for the single-process trainer, which is its own actor. These
    /// instances are a batch's from number `first` on (the heuristic's turns
    /// count from the batch's first instance).
    pub fn with_targets(mut self, heuristic_share: f64, first: usize) -> Self {
        self.targets = problem::solver::batch_targets(
            self.instances.iter().copied(),
            &self.actions,
            &self.costs,
            self.per_instance,
            heuristic_share,
            first,
        );
        self
    }

    /// The actors' targets as trajectories, one row per instance (an
    /// instance without one takes its first rollout), and which rows hold a
    /// real target: the rows to teacher-force and the mask of the term.
    pub fn actor_targets(&self) -> (Trajectories<'a>, Vec<bool>) {
        let p = self.per_instance;
        let have: Vec<bool> = (0..self.instances.len())
            .map(|k| self.targets.get(k).is_some_and(Option::is_some))
            .collect();
        let (actions, costs) = (0..self.instances.len())
            .map(|k| match self.targets.get(k).and_then(Option::as_ref) {
                Some(t) => (t.tour.clone(), t.cost),
                None => (self.actions[k * p].clone(), self.costs[k * p]),
            })
            .unzip();
        let t = Trajectories {
            instances: self.instances.clone(),
            per_instance: 1,
            actions,
            behaviour_log_prob: vec![f64::NAN; self.instances.len()],
            costs,
            targets: Vec::new(),
        };
        (t, have)
    }

    /// A target's gain over instance `k`'s shortest rollout, (best - cost) / best.
    pub(crate) fn gain_over_best(&self, k: usize, cost: f64) -> f64 {
        let p = self.per_instance.max(1);
        let best = self.costs[k * p..(k + 1) * p]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        (best - cost) / best
    }

    /// Of the instances, the share with a target, and the targets' mean gain
    /// over their instance's shortest rollout, (best - target) / best; `None`
    /// without targets.
    pub fn target_stats(&self) -> Option<(f64, f64)> {
        let gains: Vec<f64> = self
            .targets
            .iter()
            .enumerate()
            .filter_map(|(k, t)| Some(self.gain_over_best(k, t.as_ref()?.cost)))
            .collect();
        (!gains.is_empty()).then(|| {
            (
                gains.len() as f64 / self.instances.len() as f64,
                gains.iter().sum::<f64>() / gains.len() as f64,
            )
        })
    }
}

/// Every instance eight times, under each symmetry of the unit square:
/// (copies, their symmetries).
fn eight_views<'a>(instances: &[&'a Instance]) -> (Vec<&'a Instance>, Vec<usize>) {
    let copies: Vec<&Instance> = instances.iter().flat_map(|&i| std::iter::repeat_n(i, 8)).collect();
    let syms = (0..copies.len()).map(|k| k % 8).collect();
    (copies, syms)
}
