//! Self-imitation of targets made by the actors (`optim.imitation_targets =
//! "actors"`): each instance's shortest rollout improved by the solvers,
//! sent beside the rollouts; the loss adds W x -mean log pi(target) over the
//! instances that came with one.

mod support;

use policy::rollout::{Decode, rollout};
use policy::{Mixture, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, ProblemClass, check_tour, tour_cost};
use support::{device, instances, small};
use training::{ImitationTargets, Learner, OptimConfig, Trajectories, train_single_process};

fn from_actors(self_imitation: f64) -> OptimConfig {
    OptimConfig {
        self_imitation,
        imitation_targets: ImitationTargets::Actors,
        ..OptimConfig::pomo()
    }
}

fn loss(l: &Learner, traj: &Trajectories) -> f64 {
    l.loss(traj).0.into_data().try_into_vec::<f32>().unwrap()[0] as f64
}

/// -log pi of each of `t`'s rows (one per instance) under `l`'s policy.
fn row_nll(l: &Learner, t: &Trajectories) -> Vec<f64> {
    let lp = l.trajectory_log_probs(t).into_data().try_into_vec::<f32>().unwrap();
    lp.into_iter().map(|v| -(v as f64)).collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-5 * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn the_term_is_the_mean_log_likelihood_of_the_targets_over_the_instances_that_have_one() {
    let insts = instances(6, Distribution::Uniform, 41, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let plain = Learner::new(&cfg, OptimConfig::pomo(), 4, &device());
    let imitating = Learner::new(&cfg, from_actors(0.5), 4, &device());
    let batch = rollout(
        &plain.inference_model(),
        &refs,
        &[0; 4],
        Decode::Sample(6),
        &mut Pcg64::seed(3),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch).with_targets(0.0, 0);
    let mut improved = 0;
    for (k, inst) in refs.iter().enumerate() {
        let t = traj.targets[k].as_ref().expect("every instance gets a target");
        check_tour(inst, &t.tour).unwrap();
        assert!((tour_cost(inst, &t.tour) - t.cost).abs() < 1e-9);
        let best = traj.costs[k * 6..(k + 1) * 6]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        assert!(
            t.cost <= best + 1e-9,
            "instance {k}: target {} > best rollout {best}",
            t.cost
        );
        improved += usize::from(t.cost < best - 1e-9);
    }
    // Else the test could not tell a searched target from the best rollout.
    assert!(
        improved > 0,
        "local search improved none of an untrained policy's tours"
    );

    let (targets, have) = traj.actor_targets();
    assert_eq!(have, [true; 4]);
    let per_row = row_nll(&plain, &targets);
    let mean = per_row.iter().sum::<f64>() / 4.0;
    let (got, want) = (loss(&imitating, &traj), loss(&plain, &traj) + 0.5 * mean);
    assert!(close(got, want), "{got} vs {want}");
    let g = imitating.gradients(&traj);
    assert!(close(g.loss, got), "chunked {} vs {got}", g.loss);
    assert!(close(g.imitation.expect("the term is reported"), mean));

    // An instance without a target is left out of the mean, not imitated.
    let mut partial = traj.clone();
    partial.targets[1] = None;
    let mean3 = (per_row[0] + per_row[2] + per_row[3]) / 3.0;
    let (got, want) = (loss(&imitating, &partial), loss(&plain, &partial) + 0.5 * mean3);
    assert!(close(got, want), "{got} vs {want}");
    // Reported as the mean over the three, whichever chunks they fell in.
    let reported = imitating.gradients(&partial).imitation.unwrap();
    assert!(close(reported, mean3), "{reported} vs {mean3}");
    assert_eq!(partial.target_stats().map(|s| s.0), Some(0.75));

    // No targets at all (an actor that sent none): plain POMO.
    let mut none = traj;
    none.targets.clear();
    assert!(close(loss(&imitating, &none), loss(&plain, &none)));
    assert_eq!(none.target_stats(), None);
    assert_eq!(imitating.gradients(&none).imitation, None);
}

#[test]
fn training_on_the_actors_targets_makes_them_likelier_than_plain_pomo_does() {
    let insts = instances(6, Distribution::Cluster, 43, 8);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |o: OptimConfig| OptimConfig { lr: 1e-3, ..o };
    let mut plain = Learner::new(&cfg, optim(OptimConfig::pomo()), 5, &device());
    let mut imitating = Learner::new(&cfg, optim(from_actors(1.0)), 5, &device());
    let batch = rollout(
        &plain.inference_model(),
        &refs,
        &[0; 8],
        Decode::Sample(6),
        &mut Pcg64::seed(9),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch).with_targets(0.5, 0);
    let (targets, _) = traj.actor_targets();
    let mean = |l: &Learner| row_nll(l, &targets).iter().sum::<f64>() / 8.0;
    let start = mean(&plain);
    for _ in 0..10 {
        plain.train_step(&traj);
        let s = imitating.train_step(&traj);
        assert_eq!(s.target_share, Some(1.0));
        assert!(s.target_gain.unwrap() >= 0.0, "{s:?}");
    }
    let (p, i) = (mean(&plain), mean(&imitating));
    assert!(
        i < start && i < p,
        "-log pi(targets): start {start}, plain {p}, imitating {i}"
    );
}

#[test]
fn the_single_process_trainer_makes_and_reports_its_own_targets() {
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let class = ProblemClass::new(5, Distribution::Uniform);
    let mut stats = Vec::new();
    let mut l = Learner::new(&cfg, from_actors(0.2), 7, &device());
    train_single_process(&mut l, class, 6, 2, |s| stats.push(s.clone()));
    for s in &stats {
        assert_eq!(s.target_share, Some(1.0), "{s:?}");
        assert!(
            s.target_gain.unwrap() >= 0.0 && s.imitation_loss.unwrap() > 0.0,
            "{s:?}"
        );
    }
    let mut plain = Learner::new(&cfg, OptimConfig::pomo(), 7, &device());
    train_single_process(&mut plain, class, 6, 1, |s| {
        assert_eq!(
            (s.target_share, s.target_gain, s.imitation_loss),
            (None, None, None),
            "{s:?}"
        );
    });
}
