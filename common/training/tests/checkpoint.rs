//! Checkpoints: a learner round-trips through one exactly, an f16 export
//! halves the weights and loads for inference, a checkpoint that cannot be
//! written leaves the previous one whole, and one written before a setting
//! existed resumes as it trained.

mod support;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;
use policy::rollout::{Decode, rollout};
use policy::weights::load_policy;
use policy::{Mixture, PolicyConfig, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, ProblemClass};
use support::{device, instances, small};
use training::{ImitationTargets, Learner, OptimConfig};

#[test]
fn checkpoint_round_trip_gives_identical_outputs_and_state() {
    let insts = instances(5, Distribution::Cluster, 8, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let mut learner = Learner::new(&cfg, OptimConfig::pomo(), 3, &device());
    // Two steps so the optimiser has moments to save.
    training::train_single_process(&mut learner, ProblemClass::new(5, Distribution::Cluster), 8, 2, |_| {});
    let dir = tempfile::tempdir().unwrap();
    learner.save(dir.path()).unwrap();
    let restored = Learner::load(dir.path(), &device()).unwrap();
    assert_eq!(restored.step, 2);
    assert_eq!(restored.seed, learner.seed);
    let a = rollout(
        &learner.inference_model(),
        &refs,
        &[0; 4],
        Decode::Greedy,
        &mut Pcg64::seed(0),
    );
    let b = rollout(
        &restored.inference_model(),
        &refs,
        &[0; 4],
        Decode::Greedy,
        &mut Pcg64::seed(0),
    );
    let c = rollout(
        &load_policy(dir.path(), &device()).unwrap(),
        &refs,
        &[0; 4],
        Decode::Greedy,
        &mut Pcg64::seed(0),
    );
    assert_eq!(a.rollouts, b.rollouts);
    assert_eq!(a.rollouts, c.rollouts);
    // The optimiser state came back too: one more step from each is identical.
    let mut l1 = learner;
    let mut l2 = restored;
    let mut s1 = Vec::new();
    let mut s2 = Vec::new();
    let class = ProblemClass::new(5, Distribution::Cluster);
    training::train_single_process(&mut l1, class, 8, 1, |s| s1.push(s.loss));
    training::train_single_process(&mut l2, class, 8, 1, |s| s2.push(s.loss));
    assert_eq!(s1, s2);
    let e = Learner::load(&dir.path().join("missing"), &device())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("is ") && e.contains("a checkpoint directory"), "{e}");
}

#[test]
fn an_f16_export_halves_the_weights_and_loads_for_inference() {
    // The default size: in a small network the tensor names (the same in
    // both files) would weigh enough to hide whether the values halved.
    let cfg = PolicyConfig::default();
    let learner = Learner::new(&cfg, OptimConfig::pomo(), 5, &device());
    let dir = tempfile::tempdir().unwrap();
    let (full, half) = (dir.path().join("full"), dir.path().join("half"));
    learner.save(&full).unwrap();
    training::export_policy(&full, &half, true, &device()).unwrap();
    let size = |d: &std::path::Path| std::fs::metadata(d.join("model.bpk")).unwrap().len() as f64;
    let ratio = size(&half) / size(&full);
    assert!(ratio > 0.49 && ratio < 0.52, "f16 / f32 size {ratio}");
    assert!(!half.join("optim.bpk").exists());
    // Every parameter is the f32 one rounded to f16 (relative error <= 2^-11).
    struct Flat(Vec<f32>);
    impl ModuleVisitor for Flat {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .extend(param.val().into_data().convert::<f32>().try_into_vec::<f32>().unwrap());
        }
    }
    let (mut a, mut b) = (Flat(vec![]), Flat(vec![]));
    load_policy(&full, &device()).unwrap().visit(&mut a);
    load_policy(&half, &device()).unwrap().visit(&mut b);
    assert_eq!(a.0.len(), b.0.len());
    let worst =
        a.0.iter()
            .zip(&b.0)
            .map(|(x, y)| (x - y).abs() / x.abs().max(1e-4))
            .fold(0.0f32, f32::max);
    assert!(
        worst > 0.0 && worst <= 1.0 / 2048.0 + 1e-6,
        "largest relative change {worst}"
    );
}

#[test]
fn a_checkpoint_that_cannot_be_written_leaves_the_previous_one_whole() {
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let mut learner = Learner::new(&cfg, OptimConfig::pomo(), 2, &device());
    let class = ProblemClass::new(4, Distribution::Cluster);
    training::train_single_process(&mut learner, class, 4, 1, |_| {});
    let dir = tempfile::tempdir().unwrap();
    learner.save(dir.path()).unwrap();
    let read = |n: &str| std::fs::read(dir.path().join(n)).unwrap();
    let before = (read("model.bpk"), read("optim.bpk"), read("state.json"));
    training::train_single_process(&mut learner, class, 4, 1, |_| {});
    // The disk fills up while the second file is written.
    std::os::unix::fs::symlink("/dev/full", dir.path().join(".optim.bpk.tmp")).unwrap();
    let e = learner.save(dir.path()).unwrap_err().to_string();
    assert!(e.contains(".optim.bpk.tmp"), "{e}");
    assert_eq!((read("model.bpk"), read("optim.bpk"), read("state.json")), before);
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
    assert_eq!(Learner::load(dir.path(), &device()).unwrap().step, 1);
}

#[test]
fn a_checkpoint_from_before_the_imitation_settings_resumes_as_it_trained() {
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let dir = tempfile::tempdir().unwrap();
    Learner::new(&cfg, OptimConfig::default(), 3, &device())
        .save(dir.path())
        .unwrap();
    let path = dir.path().join("state.json");
    let mut state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let optim = state["optim"].as_object_mut().unwrap();
    assert_eq!(optim["imitation_targets"], "actors", "the default saved: {optim:?}");
    // An older run: self-imitation on at 0.1, written before `imitation_targets` existed.
    optim.remove("imitation_targets");
    optim.insert("self_imitation".into(), serde_json::json!(0.1));
    std::fs::write(&path, state.to_string()).unwrap();
    let old = Learner::load(dir.path(), &device()).unwrap();
    assert_eq!(old.config.imitation_targets, ImitationTargets::Learner);
    assert_eq!(old.config.self_imitation, 0.1);
    // Older still: no self-imitation field at all, so it was off.
    state["optim"].as_object_mut().unwrap().remove("self_imitation");
    std::fs::write(&path, state.to_string()).unwrap();
    assert_eq!(Learner::load(dir.path(), &device()).unwrap().config.self_imitation, 0.0);
}
