//! The baselines beside POMO's own: Sym-NCO's symmetric one (a group's
//! copies share their mean) and the leader weight on each instance's best.

mod support;

use policy::rollout::{Decode, rollout};
use policy::{Mixture, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance};
use support::{device, instances, small};
use training::{Learner, OptimConfig, Trajectories};

#[test]
fn the_symmetric_baseline_is_the_mean_over_a_groups_copies() {
    let g = 4;
    let insts = problem::symmetry::symmetric_copies(instances(6, Distribution::Uniform, 21, 2), g);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    // chunk_elements 1: chunks as small as they go, so whole groups only.
    let optim = |symmetries| OptimConfig {
        chunk_elements: 1,
        symmetries,
        ..OptimConfig::pomo()
    };
    let pomo = Learner::new(&cfg, optim(1), 3, &device());
    let sym = Learner::new(&cfg, optim(g), 3, &device());
    let batch = rollout(
        &sym.inference_model(),
        &refs,
        &[0; 8],
        Decode::Sample(6),
        &mut Pcg64::seed(5),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let value = |l: &Learner, t: &Trajectories| -> f64 {
        let (loss, _) = l.loss(t);
        loss.into_data().try_into_vec::<f32>().unwrap()[0] as f64
    };
    let shifted = |rows: std::ops::Range<usize>| {
        let mut t = traj.clone();
        for c in &mut t.costs[rows] {
            *c += 0.5;
        }
        t
    };
    let p = traj.per_instance;
    let (l_pomo, l_sym) = (value(&pomo, &traj), value(&sym, &traj));
    // POMO's baseline absorbs a shift of one instance's costs; the symmetric
    // one only a shift of the whole group's.
    let one = shifted(0..p);
    let group = shifted(0..g * p);
    assert!((value(&pomo, &one) - l_pomo).abs() < 1e-5);
    assert!(
        (value(&sym, &one) - l_sym).abs() > 1e-3,
        "the copies' baseline ignored instance 0"
    );
    assert!((value(&sym, &group) - l_sym).abs() < 1e-5);
    // Chunked gradients (chunks of whole groups) give the whole batch's loss,
    // and a single-process step trains on groups too.
    assert!((sym.gradients(&traj).loss - l_sym).abs() < 1e-5);
    let mut learner = Learner::new(&cfg, optim(g), 3, &device());
    let (stats, _) = learner.sample_and_step(&refs, &mut Pcg64::seed(6));
    assert!(stats.loss.is_finite() && learner.step == 1);
}

#[test]
fn the_leader_weight_scales_only_each_instances_best_advantage() {
    let insts = instances(6, Distribution::Cluster, 23, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |leader_weight| OptimConfig {
        leader_weight,
        ..OptimConfig::pomo()
    };
    let (plain, leader) = (
        Learner::new(&cfg, optim(1.0), 4, &device()),
        Learner::new(&cfg, optim(3.0), 4, &device()),
    );
    let batch = rollout(
        &plain.inference_model(),
        &refs,
        &[0; 3],
        Decode::Sample(6),
        &mut Pcg64::seed(8),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let log_pi: Vec<f32> = plain
        .trajectory_log_probs(&traj)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    // The loss by hand: on-policy (w = 1), POMO's baseline per instance, the
    // shortest rollout's advantage times the weight.
    let by_hand = |weight: f64| -> f64 {
        let p = traj.per_instance;
        let mut sum = 0.0;
        for (k, costs) in traj.costs.chunks(p).enumerate() {
            let mean = costs.iter().sum::<f64>() / p as f64;
            let best = (0..p).fold(0, |b, i| if costs[i] < costs[b] { i } else { b });
            for (i, c) in costs.iter().enumerate() {
                let factor = if i == best { weight } else { 1.0 };
                sum += factor * (mean - c) * log_pi[k * p + i] as f64;
            }
        }
        -sum / traj.costs.len() as f64
    };
    let value = |l: &Learner| l.loss(&traj).0.into_data().try_into_vec::<f32>().unwrap()[0] as f64;
    // f32 sums against f64 ones: agreement relative to the loss's size.
    let close = |a: f64, b: f64| (a - b).abs() < 1e-5 * b.abs().max(1.0);
    let (l_plain, l_leader) = (value(&plain), value(&leader));
    assert!(close(l_plain, by_hand(1.0)), "{l_plain} vs {}", by_hand(1.0));
    assert!(close(l_leader, by_hand(3.0)), "{l_leader} vs {}", by_hand(3.0));
    assert!(!close(l_leader, l_plain), "the weight changed nothing");
    // The chunked gradients see the same loss.
    assert!(close(leader.gradients(&traj).loss, l_leader));
}
