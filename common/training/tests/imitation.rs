//! Self-imitation: the loss adds W x the negative log-likelihood of targets
//! chosen among the policy's own x8 tours (greedy, sampled), optionally
//! improved by local search, or solved exactly, one per instance or one per
//! pickup start.

mod support;

use policy::rollout::{Decode, rollout};
use policy::{Mixture, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, check_tour, tour_cost};
use support::{device, instances, small};
use training::{Learner, OptimConfig, Trajectories};

/// The mean negative log-likelihood of `t` under `l`'s policy.
fn nll(l: &Learner, t: &Trajectories) -> f64 {
    -l.trajectory_log_probs(t)
        .mean()
        .into_data()
        .try_into_vec::<f32>()
        .unwrap()[0] as f64
}

/// The oracle for `Trajectories::imitation_targets` with samples: each
/// instance's shortest tour decoded `how` by `policy` in the eight symmetries
/// of the unit square (each instance eight times, symmetry k % 8), from a
/// fixed seed, one per instance.
fn best_x8<'a>(policy: &policy::Policy, instances: &[&'a Instance], how: Decode) -> Trajectories<'a> {
    let copies: Vec<&Instance> = instances.iter().flat_map(|&i| std::iter::repeat_n(i, 8)).collect();
    let syms: Vec<usize> = (0..copies.len()).map(|k| k % 8).collect();
    let batch = rollout(policy, &copies, &syms, how, &mut Pcg64::seed(0));
    let best: Vec<&policy::rollout::Rollout> = batch.best(8 * batch.per_instance).collect();
    Trajectories {
        instances: instances.to_vec(),
        per_instance: 1,
        actions: best.iter().map(|r| r.actions.clone()).collect(),
        behaviour_log_prob: best.iter().map(|r| r.log_prob).collect(),
        costs: best.iter().map(|r| r.cost).collect(),
        targets: Vec::new(),
    }
}

/// `l`'s loss on `traj`.
fn loss(l: &Learner, traj: &Trajectories) -> f64 {
    l.loss(traj).0.into_data().try_into_vec::<f32>().unwrap()[0] as f64
}

#[test]
fn self_imitation_adds_the_log_likelihood_of_the_best_x8_greedy_tour() {
    let insts = instances(6, Distribution::Uniform, 29, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |self_imitation| OptimConfig {
        self_imitation,
        ..OptimConfig::pomo()
    };
    let (plain, imitating) = (
        Learner::new(&cfg, optim(0.0), 4, &device()),
        Learner::new(&cfg, optim(0.5), 4, &device()),
    );
    let policy = plain.inference_model();
    // The targets: per instance, the shortest of the eight views' greedy tours.
    let best = Trajectories::imitation_targets(&policy, &refs, 0).shortest_per_instance();
    for (i, inst) in refs.iter().enumerate() {
        let view = |s: usize| {
            let b = rollout(&policy, &[*inst], &[s], Decode::Greedy, &mut Pcg64::seed(0));
            b.best(b.per_instance).next().unwrap().cost
        };
        let shortest = (0..8).map(view).fold(f64::INFINITY, f64::min);
        assert!(
            (best.costs[i] - shortest).abs() < 1e-9,
            "{} vs {shortest}",
            best.costs[i]
        );
        assert!((tour_cost(inst, &best.actions[i]) - shortest).abs() < 1e-9);
    }
    let batch = rollout(&policy, &refs, &[0; 3], Decode::Sample(6), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let nll = nll(&plain, &best);
    assert!(nll > 0.0, "an untrained policy is unsure of any tour");
    let expected = loss(&plain, &traj) + 0.5 * nll;
    let got = loss(&imitating, &traj);
    assert!(
        (got - expected).abs() < 1e-5 * expected.abs().max(1.0),
        "{got} vs {expected}"
    );
    assert!((imitating.gradients(&traj).loss - got).abs() < 1e-5 * got.abs().max(1.0));
}

#[test]
fn imitation_samples_add_the_eight_views_sampled_tours_to_the_targets() {
    let insts = instances(6, Distribution::Uniform, 31, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let policy = Learner::new(&cfg, OptimConfig::pomo(), 4, &device()).inference_model();
    let greedy = Trajectories::imitation_targets(&policy, &refs, 0).shortest_per_instance();
    let sampled = best_x8(&policy, &refs, Decode::Sample(16));
    let both = Trajectories::imitation_targets(&policy, &refs, 16).shortest_per_instance();
    let mut improved = 0;
    for (i, inst) in refs.iter().enumerate() {
        let shortest = greedy.costs[i].min(sampled.costs[i]);
        assert!(
            (both.costs[i] - shortest).abs() < 1e-9,
            "{} vs {shortest}",
            both.costs[i]
        );
        assert!((tour_cost(inst, &both.actions[i]) - both.costs[i]).abs() < 1e-9);
        check_tour(inst, &both.actions[i]).unwrap();
        improved += usize::from(both.costs[i] < greedy.costs[i] - 1e-9);
    }
    // Else the test could not tell sampled targets from greedy ones.
    assert!(improved > 0, "16 samples per view beat greedy on none of the instances");
}

#[test]
fn imitation_search_teaches_the_targets_improved_by_local_search() {
    let insts = instances(6, Distribution::Uniform, 37, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |imitation_search| OptimConfig {
        self_imitation: 0.5,
        imitation_search,
        ..OptimConfig::pomo()
    };
    let (plain, searching) = (
        Learner::new(&cfg, optim(false), 4, &device()),
        Learner::new(&cfg, optim(true), 4, &device()),
    );
    let policy = plain.inference_model();
    let targets = Trajectories::imitation_targets(&policy, &refs, 0).shortest_per_instance();
    let improved = targets.clone().improved_by_search(0);
    let mut shorter = 0;
    for (i, inst) in refs.iter().enumerate() {
        check_tour(inst, &improved.actions[i]).unwrap();
        let searched = problem::solver::local_search(inst, &targets.actions[i]);
        assert_eq!(
            improved.actions[i], searched,
            "instance {i}: not the local search's tour"
        );
        assert!((tour_cost(inst, &improved.actions[i]) - improved.costs[i]).abs() < 1e-9);
        assert!(improved.costs[i] <= targets.costs[i] + 1e-12);
        shorter += usize::from(improved.costs[i] < targets.costs[i] - 1e-9);
    }
    // Else the test could not tell searched targets from the policy's own.
    assert!(shorter > 0, "local search improved none of an untrained policy's tours");
    let batch = rollout(&policy, &refs, &[0; 4], Decode::Sample(6), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    // Both losses share POMO's term; they differ by W x the change in NLL.
    let expected = loss(&plain, &traj) + 0.5 * (nll(&plain, &improved) - nll(&plain, &targets));
    let got = loss(&searching, &traj);
    assert!(
        (got - expected).abs() < 1e-5 * expected.abs().max(1.0),
        "{got} vs {expected}"
    );
    assert!(
        (got - loss(&plain, &traj)).abs() > 1e-6,
        "the search changed nothing in the loss"
    );
}

#[test]
fn a_step_reports_the_learners_targets_and_their_gain_over_the_best_rollout() {
    let insts = instances(6, Distribution::Uniform, 41, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |self_imitation| OptimConfig {
        self_imitation,
        imitation_search: self_imitation > 0.0,
        ..OptimConfig::pomo()
    };
    let (mut plain, mut searching) = (
        Learner::new(&cfg, optim(0.0), 4, &device()),
        Learner::new(&cfg, optim(0.5), 4, &device()),
    );
    let policy = plain.inference_model();
    let batch = rollout(&policy, &refs, &[0; 4], Decode::Sample(6), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    // The oracle: each instance's searched x8 target against its shortest sampled rollout.
    let targets = Trajectories::imitation_targets(&policy, &refs, 0)
        .shortest_per_instance()
        .improved_by_search(0);
    let p = traj.per_instance;
    let gains: Vec<f64> = (0..refs.len())
        .map(|i| {
            let best = traj.costs[i * p..(i + 1) * p]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
            (best - targets.costs[i]) / best
        })
        .collect();
    let expected = gains.iter().sum::<f64>() / gains.len() as f64;
    // Else the test could not tell a gain from a default of zero.
    assert!(gains.iter().all(|g| g.abs() > 1e-9), "{gains:?}");
    let stats = searching.train_step(&traj);
    assert_eq!(stats.target_share, Some(1.0), "every instance has the learner's target");
    let gain = stats.target_gain.expect("the learner's targets report their gain");
    assert!((gain - expected).abs() < 1e-9, "{gain} vs {expected}");
    let stats = plain.train_step(&traj);
    assert_eq!(
        (stats.target_share, stats.target_gain),
        (None, None),
        "no term, no targets"
    );
}

#[test]
fn imitation_search_rounds_teach_the_targets_ruin_and_recreate_improved() {
    let insts = instances(12, Distribution::Uniform, 41, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |imitation_search_rounds| OptimConfig {
        self_imitation: 0.5,
        imitation_search: true,
        imitation_search_rounds,
        ..OptimConfig::pomo()
    };
    let (local, rounds) = (
        Learner::new(&cfg, optim(0), 4, &device()),
        Learner::new(&cfg, optim(40), 4, &device()),
    );
    let policy = local.inference_model();
    let targets = Trajectories::imitation_targets(&policy, &refs, 0).shortest_per_instance();
    let searched = targets.clone().improved_by_search(0);
    let rebuilt = targets.clone().improved_by_search(40);
    let mut shorter = 0;
    for (i, inst) in refs.iter().enumerate() {
        check_tour(inst, &rebuilt.actions[i]).unwrap();
        let oracle = problem::solver::HeuristicSolver::improve(inst, &targets.actions[i], 40, i as u64);
        if oracle.cost < targets.costs[i] {
            assert_eq!(
                rebuilt.actions[i], oracle.tour,
                "instance {i}: not the ruin and recreate's tour"
            );
        } else {
            assert_eq!(
                rebuilt.actions[i], targets.actions[i],
                "instance {i}: changed without a shorter tour"
            );
        }
        assert!((tour_cost(inst, &rebuilt.actions[i]) - rebuilt.costs[i]).abs() < 1e-9);
        assert!(
            rebuilt.costs[i] <= searched.costs[i] + 1e-12,
            "instance {i}: longer than local search"
        );
        shorter += usize::from(rebuilt.costs[i] < searched.costs[i] - 1e-9);
    }
    // Else the test could not tell the rounds from local search alone.
    assert!(shorter > 0, "40 rounds improved none of the local search's tours");
    let batch = rollout(&policy, &refs, &[0; 4], Decode::Sample(6), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    // Both losses share POMO's term; they differ by W x the change in NLL.
    let expected = loss(&local, &traj) + 0.5 * (nll(&local, &rebuilt) - nll(&local, &searched));
    let got = loss(&rounds, &traj);
    assert!(
        (got - expected).abs() < 1e-5 * expected.abs().max(1.0),
        "{got} vs {expected}"
    );
}

#[test]
fn imitation_starts_teaches_every_starts_shortest_tour() {
    let n = 6;
    let insts = instances(n, Distribution::Uniform, 41, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |self_imitation, imitation_starts| OptimConfig {
        self_imitation,
        imitation_search: true,
        imitation_starts,
        ..OptimConfig::pomo()
    };
    let plain = Learner::new(&cfg, OptimConfig::pomo(), 4, &device());
    let (one, every, both) = (
        Learner::new(&cfg, optim(0.5, 0.0), 4, &device()),
        Learner::new(&cfg, optim(0.0, 0.25), 4, &device()),
        Learner::new(&cfg, optim(0.5, 0.25), 4, &device()),
    );
    let policy = plain.inference_model();
    let targets = Trajectories::imitation_targets(&policy, &refs, 0);
    assert_eq!(targets.per_instance, n);
    for (i, inst) in refs.iter().enumerate() {
        let views: Vec<_> = (0..8)
            .map(|s| rollout(&policy, &[*inst], &[s], Decode::Greedy, &mut Pcg64::seed(0)))
            .collect();
        for start in 1..=n {
            let k = i * n + start - 1;
            assert_eq!(targets.actions[k][0], start, "instance {i}, row {k}");
            // Greedy rollout p of a view starts at pickup p + 1.
            let shortest = views
                .iter()
                .map(|b| b.rollouts[start - 1].cost)
                .fold(f64::INFINITY, f64::min);
            assert!(
                (targets.costs[k] - shortest).abs() < 1e-9,
                "{} vs {shortest}",
                targets.costs[k]
            );
            assert!((tour_cost(inst, &targets.actions[k]) - shortest).abs() < 1e-9);
        }
    }
    let searched = targets.clone().improved_by_search(0);
    let mut shorter = 0;
    for k in 0..searched.actions.len() {
        let inst = refs[k / n];
        check_tour(inst, &searched.actions[k]).unwrap();
        assert_eq!(searched.actions[k][0], k % n + 1, "row {k} left its start");
        assert!((tour_cost(inst, &searched.actions[k]) - searched.costs[k]).abs() < 1e-9);
        assert!(searched.costs[k] <= targets.costs[k] + 1e-12);
        shorter += usize::from(searched.costs[k] < targets.costs[k] - 1e-9);
    }
    assert!(shorter > 0, "local search improved none of an untrained policy's tours");
    let batch = rollout(&policy, &refs, &[0; 3], Decode::Sample(n), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let pomo = loss(&plain, &traj);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-5 * b.abs().max(1.0);
    // One target per instance: the shortest start's row, searched.
    let best = targets.shortest_per_instance().improved_by_search(0);
    let (nll_best, nll_starts) = (nll(&plain, &best), nll(&plain, &searched));
    let (got_one, got_every, got_both) = (loss(&one, &traj), loss(&every, &traj), loss(&both, &traj));
    assert!(close(got_one, pomo + 0.5 * nll_best), "{got_one}");
    // One per start: the mean over all n rows.
    let expected = pomo + 0.25 * nll_starts;
    assert!(close(got_every, expected), "{got_every} vs {expected}");
    assert!(!close(nll_starts, nll_best), "per-start targets are the best ones");
    let expected = pomo + 0.5 * nll_best + 0.25 * nll_starts;
    assert!(close(got_both, expected), "{got_both} vs {expected}");
    assert!(close(both.gradients(&traj).loss, got_both));
}

#[test]
fn imitation_exact_teaches_every_start_its_optimal_tour() {
    let n = 6;
    let insts = instances(n, Distribution::Uniform, 47, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let plain = Learner::new(&cfg, OptimConfig::pomo(), 4, &device());
    let exact = Learner::new(
        &cfg,
        OptimConfig {
            self_imitation: 0.5,
            imitation_starts: 0.25,
            imitation_exact: true,
            ..OptimConfig::pomo()
        },
        4,
        &device(),
    );
    let policy = plain.inference_model();
    let targets = Trajectories::exact_targets(&refs).unwrap();
    assert_eq!((targets.per_instance, targets.actions.len()), (n, 3 * n));
    // Optimal per start: never longer than the policy's own searched tours
    // from that start, and strictly shorter somewhere (an untrained policy).
    let decoded = Trajectories::imitation_targets(&policy, &refs, 0).improved_by_search(0);
    let mut shorter = 0;
    for k in 0..targets.actions.len() {
        let inst = refs[k / n];
        check_tour(inst, &targets.actions[k]).unwrap();
        assert_eq!(targets.actions[k][0], k % n + 1, "row {k} starts elsewhere");
        assert!((tour_cost(inst, &targets.actions[k]) - targets.costs[k]).abs() < 1e-9);
        assert!(targets.behaviour_log_prob[k].is_nan(), "row {k}: no policy decoded it");
        assert!(
            targets.costs[k] <= decoded.costs[k] + 1e-9,
            "row {k}: longer than a decoded tour"
        );
        shorter += usize::from(targets.costs[k] < decoded.costs[k] - 1e-9);
    }
    assert!(shorter > 0, "the DP beat none of an untrained policy's tours");
    let best = targets.shortest_per_instance();
    for (i, inst) in refs.iter().enumerate() {
        let optimum = problem::solver::ExactSolver::default().solve(inst).unwrap().cost;
        assert!(
            (best.costs[i] - optimum).abs() < 1e-9,
            "instance {i}: {} vs {optimum}",
            best.costs[i]
        );
    }
    let batch = rollout(&policy, &refs, &[0; 3], Decode::Sample(n), &mut Pcg64::seed(8));
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let expected = loss(&plain, &traj) + 0.5 * nll(&plain, &best) + 0.25 * nll(&plain, &targets);
    let got = loss(&exact, &traj);
    assert!(
        (got - expected).abs() < 1e-5 * expected.abs().max(1.0),
        "{got} vs {expected}"
    );
    // The chunked pass that trains computes the same loss.
    let chunked = exact.gradients(&traj).loss;
    assert!((chunked - got).abs() < 1e-5 * got.abs().max(1.0), "{chunked} vs {got}");
}

#[test]
fn per_start_targets_with_samples_keep_their_starts_and_never_lose_to_greedy() {
    let n = 5;
    let insts = instances(n, Distribution::Cluster, 43, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let policy = Learner::new(&cfg, OptimConfig::pomo(), 4, &device()).inference_model();
    let greedy = Trajectories::imitation_targets(&policy, &refs, 0);
    let both = Trajectories::imitation_targets(&policy, &refs, 12);
    let mut improved = 0;
    for k in 0..both.actions.len() {
        assert_eq!(both.actions[k][0], k % n + 1, "row {k}");
        check_tour(refs[k / n], &both.actions[k]).unwrap();
        assert!(both.costs[k] <= greedy.costs[k] + 1e-12, "row {k}");
        improved += usize::from(both.costs[k] < greedy.costs[k] - 1e-9);
    }
    assert!(improved > 0, "12 samples per view beat greedy from no start");
}
