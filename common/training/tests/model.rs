//! The CAADRL policy and its learner step: feasibility by construction,
//! teacher forcing equals the rollouts' own log-probabilities, gradients
//! reach every parameter, and a short training run learns (checkpoints:
//! `checkpoint.rs`).

mod support;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use policy::rollout::{Decode, rollout};
use policy::{Mixture, PolicyConfig, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, ProblemClass, check_tour, tour_cost};
use training::{Learner, OptimConfig, Trajectories};

const VARIANTS: [Variant; 5] = [
    Variant::Caadrl,
    Variant::NoEncoder,
    Variant::NoDecoder,
    Variant::Pomo,
    Variant::Heter,
];

use support::{device, instances, small};

#[test]
fn every_tour_is_feasible_for_random_weights_and_sizes_1_to_40() {
    let mut rng = Pcg64::seed(5);
    let mut tours = 0;
    for n in 1..=40 {
        let variant = VARIANTS[n % VARIANTS.len()];
        let mixture = if n % 2 == 0 {
            Mixture::Restricted
        } else {
            Mixture::Plain
        };
        let start = if n % 3 == 0 {
            PomoStart::Depot
        } else {
            PomoStart::Pickups
        };
        let cfg = small(variant, mixture, start);
        let policy = policy::Policy::init(&cfg, &device(), n as u64);
        let dist = if n % 2 == 0 {
            Distribution::Cluster
        } else {
            Distribution::Uniform
        };
        let insts = instances(n, dist, 100 + n as u64, 4);
        let refs: Vec<&Instance> = insts.iter().collect();
        for how in [Decode::Greedy, Decode::Sample(8)] {
            let batch = rollout(&policy, &refs, &[0, 1, 5, 7], how, &mut rng);
            for (k, r) in batch.rollouts.iter().enumerate() {
                let inst = refs[k / batch.per_instance];
                check_tour(inst, &r.actions).unwrap_or_else(|e| panic!("n={n} {variant:?} {how}: {e}"));
                assert!((tour_cost(inst, &r.actions) - r.cost).abs() < 1e-12);
                assert!(r.log_prob.is_finite() && r.log_prob <= 1e-6, "log-prob {}", r.log_prob);
                tours += 1;
            }
        }
    }
    assert!(tours > 4000, "{tours} tours");
}

#[test]
fn teacher_forced_log_probs_equal_the_rollouts() {
    let insts = instances(7, Distribution::Cluster, 3, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    for variant in VARIANTS {
        for mixture in [Mixture::Restricted, Mixture::Plain] {
            for start in [PomoStart::Pickups, PomoStart::Depot] {
                let cfg = small(variant, mixture, start);
                let learner = Learner::new(&cfg, OptimConfig::pomo(), 11, &device());
                let mut rng = Pcg64::seed(1);
                let batch = rollout(&learner.inference_model(), &refs, &[0; 3], Decode::Sample(7), &mut rng);
                let traj = Trajectories::from_rollouts(refs.clone(), &batch);
                let tf: Vec<f32> = learner
                    .trajectory_log_probs(&traj)
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap();
                for (r, t) in batch.rollouts.iter().zip(&tf) {
                    assert!(
                        (r.log_prob - *t as f64).abs() < 1e-4,
                        "{variant:?} {mixture:?} {start:?}: rollout {} teacher-forced {t}",
                        r.log_prob
                    );
                }
            }
        }
    }
}

#[test]
fn the_inference_decoder_gives_the_tensor_paths_policy_at_every_step() {
    use policy::rollout::RouteState;
    use policy::{Policy, Queries};
    let n = 6;
    let insts = instances(n, Distribution::Cluster, 9, 2);
    let refs: Vec<&Instance> = insts.iter().collect();
    let (m, per_instance) = (2 * n + 1, 2 * n - 1);
    for variant in VARIANTS {
        for mixture in [Mixture::Restricted, Mixture::Plain] {
            let cfg = small(variant, mixture, PomoStart::Depot);
            let policy = Policy::init(&cfg, &device(), 3);
            let enc = policy.encode(&refs, &[0, 3]);
            // Partial routes of every length 0..2n-2, from random feasible walks.
            let mut rng = Pcg64::seed(2);
            let mut states = Vec::new();
            let mut q = Queries {
                per_instance,
                ..Queries::default()
            };
            for _ in 0..refs.len() {
                for len in 0..per_instance {
                    let mut s = RouteState::new(n);
                    let mut feasible = Vec::new();
                    for _ in 0..len {
                        s.feasible_nodes(&mut feasible);
                        s.visit(feasible[rng.next_u64() as usize % feasible.len()]);
                    }
                    q.first.push(s.first);
                    q.last.push(s.last);
                    s.push_mask(&mut q.infeasible);
                    states.push(s);
                }
            }
            let out = policy.log_probs(&enc, &q);
            let want: Vec<f32> = out.log_probs.into_data().try_into_vec::<f32>().unwrap();
            let want_stay: Option<Vec<f32>> = out.p_stay.map(|p| p.into_data().try_into_vec::<f32>().unwrap());
            let arrays = policy.inference_arrays(&enc);
            let mut lp = Vec::new();
            for (b, chunk) in states.chunks(per_instance).enumerate() {
                let mut decoder = arrays.instance(b);
                for (i, s) in chunk.iter().enumerate() {
                    let k = b * per_instance + i;
                    let mut feasible = Vec::new();
                    s.feasible_nodes(&mut feasible);
                    let stay = decoder.log_probs(s.first, s.last, &feasible, &mut lp);
                    for (&j, got) in feasible.iter().zip(&lp) {
                        let w = want[k * m + j];
                        assert!(
                            (got - w).abs() < 1e-4,
                            "{variant:?} {mixture:?} query {k} node {j}: {got} vs {w}"
                        );
                    }
                    match (&want_stay, stay) {
                        (Some(w), Some(got)) => assert!((got - w[k]).abs() < 1e-5, "p_stay {got} vs {}", w[k]),
                        (None, None) => {}
                        other => panic!("{variant:?}: p_stay on one path only: {other:?}"),
                    }
                }
            }
        }
    }
}

/// Checks each float parameter's gradient: present, finite, not all zero.
struct GradCheck<'a> {
    grads: &'a GradientsParams,
    checked: usize,
    failures: Vec<String>,
}

impl ModuleVisitor for GradCheck<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.checked += 1;
        let shape = param.val().dims();
        match self.grads.get::<D>(param.id) {
            None => self.failures.push(format!("{shape:?}: no gradient")),
            Some(g) => {
                let v: Vec<f32> = g.into_data().try_into_vec::<f32>().unwrap();
                if v.iter().any(|x| !x.is_finite()) {
                    self.failures.push(format!("{shape:?}: non-finite gradient"));
                } else if v.iter().all(|&x| x == 0.0) {
                    self.failures.push(format!("{shape:?}: zero gradient"));
                }
            }
        }
    }
}

#[test]
fn gradients_are_finite_and_nonzero_for_every_parameter() {
    let insts = instances(6, Distribution::Uniform, 9, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    for variant in VARIANTS {
        let learner = Learner::new(
            &small(variant, Mixture::Restricted, PomoStart::Pickups),
            OptimConfig::pomo(),
            2,
            &device(),
        );
        let batch = rollout(
            &learner.inference_model(),
            &refs,
            &[0; 4],
            Decode::Sample(6),
            &mut Pcg64::seed(4),
        );
        let (loss, _) = learner.loss(&Trajectories::from_rollouts(refs.clone(), &batch));
        let grads = GradientsParams::from_grads(loss.backward(), &learner.model);
        let mut check = GradCheck {
            grads: &grads,
            checked: 0,
            failures: Vec::new(),
        };
        learner.model.visit(&mut check);
        assert!(check.checked > 20, "{variant:?}: only {} parameters", check.checked);
        assert!(check.failures.is_empty(), "{variant:?}: {:?}", check.failures);
    }
}

/// Compares every parameter's gradient in `grads` with `reference`'s.
struct GradCompare<'a> {
    grads: &'a GradientsParams,
    reference: &'a GradientsParams,
    checked: usize,
    worst: f32,
}

impl ModuleVisitor for GradCompare<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let read = |g: &GradientsParams| -> Vec<f32> {
            let t = g.get::<D>(param.id).expect("a gradient for every parameter");
            t.into_data().try_into_vec::<f32>().unwrap()
        };
        let (a, r) = (read(self.grads), read(self.reference));
        // The floor: biases ahead of an instance norm have gradients that
        // are zero but for rounding (up to 3e-7 here), which no relative test can hold.
        let scale = r.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (x, y) in a.iter().zip(&r) {
            self.worst = self.worst.max((x - y).abs() / scale);
        }
        self.checked += 1;
    }
}

#[test]
fn chunks_run_in_parallel_give_the_gradients_of_the_whole_batch() {
    let insts = instances(6, Distribution::Uniform, 13, 5);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let per_instance_chunks = OptimConfig {
        chunk_elements: 1,
        ..OptimConfig::pomo()
    };
    let learner = Learner::new(&cfg, per_instance_chunks, 8, &device());
    let batch = rollout(
        &learner.inference_model(),
        &refs,
        &[0; 5],
        Decode::Sample(6),
        &mut Pcg64::seed(9),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let chunked = learner.gradients(&traj);
    let (loss, _) = learner.loss(&traj);
    let whole_loss: f32 = loss.clone().into_data().try_into_vec::<f32>().unwrap()[0];
    let whole = GradientsParams::from_grads(loss.backward(), &learner.model);
    assert!(
        (chunked.loss - whole_loss as f64).abs() < 1e-5,
        "{} vs {whole_loss}",
        chunked.loss
    );
    let mut cmp = GradCompare {
        grads: &chunked.grads,
        reference: &whole,
        checked: 0,
        worst: 0.0,
    };
    learner.model.visit(&mut cmp);
    assert!(cmp.checked > 20, "only {} parameters", cmp.checked);
    assert!(
        cmp.worst < 1e-3,
        "largest gradient difference {} of the parameter's scale",
        cmp.worst
    );
}

#[test]
fn sampling_inside_the_learner_step_gives_the_rollouts_and_step_of_an_actor_and_a_learner() {
    let insts = instances(5, Distribution::Cluster, 21, 6);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    // Three chunks of two instances: the shared encoding is sliced as the learner slices it.
    let optim = OptimConfig {
        chunk_elements: 2 * 5 * 10 * 11,
        ..OptimConfig::pomo()
    };
    let mut apart = Learner::new(&cfg, optim.clone(), 4, &device());
    let mut together = Learner::new(&cfg, optim, 4, &device());
    for step in 0..2 {
        let batch = rollout(
            &apart.inference_model(),
            &refs,
            &[0; 6],
            Decode::Sample(5),
            &mut Pcg64::seed(step),
        );
        let want = apart.train_step(&Trajectories::from_rollouts(refs.clone(), &batch));
        let (got, sampled) = together.sample_and_step(&refs, &mut Pcg64::seed(step));
        let tours =
            |b: &policy::rollout::RolloutBatch| b.rollouts.iter().map(|r| r.actions.clone()).collect::<Vec<_>>();
        assert_eq!(tours(&sampled), tours(&batch), "step {step}: the same tours");
        // Rounding apart: the behaviour log-probabilities come from encodings of different slices.
        assert!(
            (got.loss - want.loss).abs() < 1e-5,
            "step {step}: loss {} vs {}",
            got.loss,
            want.loss
        );
        assert_eq!(
            (got.step, got.mean_cost, got.best_cost),
            (want.step, want.mean_cost, want.best_cost)
        );
        let (a, b) = (sampled.mean_p_stay.unwrap(), batch.mean_p_stay.unwrap());
        assert!((a - b).abs() < 1e-6, "mean p_stay {a} vs {b}");
    }
    let greedy = |l: &Learner| {
        rollout(
            &l.inference_model(),
            &refs,
            &[0; 6],
            Decode::Greedy,
            &mut Pcg64::seed(0),
        )
    };
    let (a, b) = (greedy(&apart), greedy(&together));
    for (x, y) in a.rollouts.iter().zip(&b.rollouts) {
        assert_eq!(x.actions, y.actions);
        assert!((x.log_prob - y.log_prob).abs() < 1e-5, "weights after two steps differ");
    }
}

fn mean_greedy_cost(policy: &policy::Policy, insts: &[Instance]) -> f64 {
    let refs: Vec<&Instance> = insts.iter().collect();
    let batch = rollout(policy, &refs, &vec![0; refs.len()], Decode::Greedy, &mut Pcg64::seed(0));
    batch.best(batch.per_instance).map(|r| r.cost).sum::<f64>() / refs.len() as f64
}

#[test]
fn short_training_on_pdp10_cluster_lowers_the_greedy_cost() {
    let (val, refs) = support::shared_set("pdp10-cluster");
    let optimum = refs.iter().map(|r| r.cost).sum::<f64>() / refs.len() as f64;
    // A reduced network and a larger learning rate keep this test to seconds.
    let cfg = PolicyConfig {
        d_model: 64,
        n_layers: 2,
        n_heads: 4,
        d_ff: 128,
        ..PolicyConfig::default()
    };
    let optim = OptimConfig {
        lr: 1e-3,
        ..OptimConfig::pomo()
    };
    let mut learner = Learner::new(&cfg, optim, 7, &device());
    let before = mean_greedy_cost(&learner.inference_model(), &val);
    training::train_single_process(
        &mut learner,
        ProblemClass::new(5, Distribution::Cluster),
        64,
        60,
        |_| {},
    );
    let after = mean_greedy_cost(&learner.inference_model(), &val);
    eprintln!("greedy mean cost: untrained {before:.4}, trained {after:.4}, optimum {optimum}");
    assert!(after < before - 0.05, "untrained {before:.4}, trained {after:.4}");
    assert!(
        after - optimum < 0.5 * (before - optimum),
        "gap not halved: untrained {before:.4}, trained {after:.4}"
    );
}

#[test]
fn chunked_teacher_forcing_gives_the_same_step_and_weights_travel_as_bytes() {
    let insts = instances(6, Distribution::Cluster, 21, 5);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let whole = OptimConfig::pomo();
    let chunked = OptimConfig {
        chunk_elements: 1, // one instance per chunk
        ..OptimConfig::pomo()
    };
    let mut a = Learner::new(&cfg, whole, 5, &device());
    let mut b = Learner::new(&cfg, chunked, 5, &device());
    let batch = rollout(
        &a.inference_model(),
        &refs,
        &[0; 5],
        Decode::Sample(6),
        &mut Pcg64::seed(2),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let (sa, sb) = (a.train_step(&traj), b.train_step(&traj));
    assert!((sa.loss - sb.loss).abs() < 1e-5, "{} vs {}", sa.loss, sb.loss);
    let la: Vec<f32> = a.trajectory_log_probs(&traj).into_data().try_into_vec::<f32>().unwrap();
    let lb: Vec<f32> = b.trajectory_log_probs(&traj).into_data().try_into_vec::<f32>().unwrap();
    for (x, y) in la.iter().zip(&lb) {
        assert!((x - y).abs() < 1e-4, "after the step: {x} vs {y}");
    }
    // Weights to bytes and back, as broadcast to actors.
    let bytes = a.weights().unwrap();
    let copy = policy::weights::policy_from_bytes(&cfg, bytes, &device()).unwrap();
    let r1 = rollout(
        &a.inference_model(),
        &refs,
        &[0; 5],
        Decode::Greedy,
        &mut Pcg64::seed(0),
    );
    let r2 = rollout(&copy, &refs, &[0; 5], Decode::Greedy, &mut Pcg64::seed(0));
    assert_eq!(r1.rollouts, r2.rollouts);
    assert!(policy::weights::policy_from_bytes(&cfg, vec![1, 2, 3], &device()).is_err());
    // Fresh weights depend on the seed alone (compared by their outputs: the
    // serialised record also holds per-parameter ids, which are not weights).
    let out = |seed| {
        let policy = policy::Policy::init(&cfg, &device(), seed);
        rollout(&policy, &refs, &[0; 5], Decode::Greedy, &mut Pcg64::seed(0)).rollouts
    };
    assert_eq!(out(9), out(9));
    assert_ne!(out(9), out(10));
}

#[test]
fn a_single_pair_class_trains_without_decisions() {
    // With one pair every tour is pickup 1 then delivery 2: each step's
    // log-probability is 0 whatever the weights, so a step must count, cost
    // nothing and leave the policy as it was (no NaN from an empty loss).
    let probe = instances(4, Distribution::Uniform, 3, 2);
    let probe: Vec<&Instance> = probe.iter().collect();
    let log_probs = |p: &policy::Policy| -> Vec<f64> {
        let batch = rollout(p, &probe, &[0; 2], Decode::Sample(4), &mut Pcg64::seed(8));
        batch.rollouts.iter().map(|r| r.log_prob).collect()
    };
    for start in [PomoStart::Pickups, PomoStart::Depot] {
        let cfg = small(Variant::Caadrl, Mixture::Restricted, start);
        let mut learner = Learner::new(&cfg, OptimConfig::pomo(), 1, &device());
        let before = log_probs(&learner.inference_model());
        let mut losses = Vec::new();
        training::train_single_process(&mut learner, ProblemClass::new(1, Distribution::Uniform), 4, 2, |s| {
            losses.push(s.loss)
        });
        assert_eq!(learner.step, 2);
        assert_eq!(losses, [0.0, 0.0], "{start:?}: nothing decided, nothing to lose");
        assert_eq!(
            log_probs(&learner.inference_model()),
            before,
            "{start:?}: the weights moved"
        );
    }
}

#[test]
fn rollouts_do_not_depend_on_the_thread_count() {
    // `rollout` encodes one slice of the batch per thread and draws one
    // random stream per instance: 1 and 3 threads must give the same tours.
    let insts = instances(7, Distribution::Uniform, 17, 7);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let policy = Learner::new(&cfg, OptimConfig::pomo(), 4, &device()).inference_model();
    let syms = [0, 1, 2, 3, 4, 5, 6];
    let run = |threads: usize, how: Decode| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| rollout(&policy, &refs, &syms, how, &mut Pcg64::seed(12)))
    };
    for how in [Decode::Greedy, Decode::Sample(5)] {
        let (one, three) = (run(1, how), run(3, how));
        assert_eq!(one.rollouts.len(), 7 * one.per_instance);
        for (a, b) in one.rollouts.iter().zip(&three.rollouts) {
            assert_eq!(a.actions, b.actions, "{how:?}");
            assert!(
                (a.log_prob - b.log_prob).abs() < 1e-4,
                "{how:?}: {} vs {}",
                a.log_prob,
                b.log_prob
            );
        }
    }
}

/// The step schedule sets the rate of each update from the learner's step:
/// over three steps, lr 1e-3 with milestones [0, 2] and gamma 0.1 takes the
/// steps of a constant 1e-4, then 1e-5, and differs from a constant 1e-3.
#[test]
fn the_learning_rate_schedule_sets_each_steps_rate() {
    let insts = instances(4, Distribution::Uniform, 31, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = |lr: f64, lr_milestones: Vec<u64>| OptimConfig {
        lr,
        lr_milestones,
        lr_gamma: 0.1,
        ..OptimConfig::pomo()
    };
    let scheduled = optim(1e-3, vec![0, 2]);
    for (step, want) in [(0, 1e-4), (1, 1e-4), (2, 1e-5), (9, 1e-5)] {
        let got = scheduled.lr_at(step);
        assert!((got - want).abs() < 1e-9 * want, "step {step}: lr {got}, not {want}");
    }
    // Learners that take the same trajectories and differ only in how they get their rates.
    let mut learners = [
        Learner::new(&cfg, scheduled, 3, &device()),
        Learner::new(&cfg, optim(1e-3, vec![]), 3, &device()),
        Learner::new(&cfg, optim(1e-4, vec![]), 3, &device()),
    ];
    let batch = rollout(
        &learners[0].inference_model(),
        &refs,
        &[0; 3],
        Decode::Sample(4),
        &mut Pcg64::seed(4),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let log_probs = |l: &Learner| -> Vec<f32> { l.trajectory_log_probs(&traj).into_data().try_into_vec().unwrap() };
    let gap = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    for step in 0..3 {
        if step == 2 {
            // From the second milestone on, the constant-1e-4 learner takes 1e-5 too.
            learners[2].config.lr = 1e-5;
        }
        for l in &mut learners {
            l.train_step(&traj);
        }
        let [s, big, small] = &learners;
        let (s, big, small) = (log_probs(s), log_probs(big), log_probs(small));
        assert!(
            gap(&s, &small) < 1e-6,
            "step {step}: scheduled and the rate it names differ by {}",
            gap(&s, &small)
        );
        assert!(gap(&s, &big) > 1e-4, "step {step}: the schedule made no difference");
    }
    // A schedule that cannot train is refused by name.
    assert!(
        optim(1e-4, vec![5, 5])
            .check()
            .unwrap_err()
            .contains("optim.lr_milestones")
    );
    let zero = OptimConfig {
        lr_gamma: 0.0,
        ..OptimConfig::pomo()
    };
    assert!(zero.check().unwrap_err().contains("optim.lr_gamma"));
}

/// `sample:K@T` divides each step's log-probabilities by T: at T = 1 it is
/// `sample:K` draw for draw; far below 1 every sample is the greedy
/// rollout of its start; and the distribution it draws from (whose
/// log-probabilities it records) spreads as T rises.
#[test]
fn sampling_at_a_temperature_sharpens_or_spreads_the_tours() {
    use policy::rollout::Temperature;
    let n = 6;
    let insts = instances(n, Distribution::Uniform, 41, 2);
    let refs: Vec<&Instance> = insts.iter().collect();
    let policy = policy::Policy::init(
        &small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups),
        &device(),
        3,
    );
    let at = |t: f32, k: usize| {
        let how = Decode::SampleAt(k, Temperature::new(t).unwrap());
        rollout(&policy, &refs, &[0; 2], how, &mut Pcg64::seed(4))
    };
    let tours = |b: &policy::rollout::RolloutBatch| -> Vec<Vec<usize>> {
        b.rollouts.iter().map(|r| r.actions.clone()).collect()
    };
    let plain = rollout(&policy, &refs, &[0; 2], Decode::Sample(64), &mut Pcg64::seed(4));
    assert_eq!(tours(&at(1.0, 64)), tours(&plain));
    let greedy = rollout(&policy, &refs, &[0; 2], Decode::Greedy, &mut Pcg64::seed(4));
    assert_eq!(tours(&at(1e-4, n)), tours(&greedy), "a cold sample is the argmax");
    // The recorded log-probabilities are those of the tempered distribution,
    // so their mean is minus its entropy: lower (more spread) as T rises.
    let entropy = |t: f32| {
        let b = at(t, 256);
        assert!(b.rollouts.iter().all(|r| r.log_prob.is_finite() && r.log_prob < 0.0));
        -b.rollouts.iter().map(|r| r.log_prob).sum::<f64>() / b.rollouts.len() as f64
    };
    let (cold, warm, hot) = (entropy(0.3), entropy(1.0), entropy(4.0));
    assert!(
        cold < warm && warm < hot,
        "entropy of the tours at T = 0.3, 1, 4: {cold}, {warm}, {hot}"
    );
}

#[test]
fn decodings_parse_and_print_with_their_temperature() {
    for s in ["greedy", "sample:16", "sample:1280@1.5", "sample:8@0.25"] {
        assert_eq!(s.parse::<Decode>().unwrap().to_string(), s);
    }
    assert_eq!("sample:16@2".parse::<Decode>().unwrap().temperature(), 2.0);
    for bad in [
        "sample:16@0",
        "sample:16@-1",
        "sample:16@x",
        "sample:16@inf",
        "sample:0@2",
        "sample:@2",
        "beam:4",
    ] {
        let err = bad.parse::<Decode>().unwrap_err();
        assert!(err.contains("sample:K@T"), "{bad}: {err}");
    }
}
