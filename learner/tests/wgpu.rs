//! The policy and its learner step on burn's wgpu backend: rollouts are
//! feasible, teacher forcing gives the rollouts' own log-probabilities, and
//! one learner step's loss and gradients equal flex's for the same weights
//! and trajectories. wgpu takes burn's composed operations where flex takes
//! the fused kernels, so this also holds the two paths to each other on a
//! real second backend. Then the binaries: a learner on wgpu trains with an
//! actor on flex, and `learner bench --backend wgpu` prints its line.
//!
//! Needs a Vulkan (or Metal, DX12) device; without a GPU, Mesa's lavapipe
//! (`apt-get install mesa-vulkan-drivers libvulkan1`), as `.ci/run` does
//! (`--workspace` keeps the feature set of the other tests' build):
//!
//!     cargo test --workspace --features learner/wgpu --test wgpu
//!
//! Without an adapter the tests say they skipped, unless `CAADRL_REQUIRE_WGPU` is set.
#![cfg(feature = "wgpu")]

mod support;
/// The training crate's test helpers: small networks and generated instances.
#[path = "../../common/training/tests/support/mod.rs"]
mod training_support;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use policy::rollout::{Decode, rollout};
use policy::weights::{policy_from_bytes, policy_to_bytes};
use policy::{Backend, Mixture, Policy, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, check_tour, tour_cost};
use std::time::Duration;
use support::cli::{learner, p, text};
use support::procs;
use training::{Learner, OptimConfig, Trajectories};
use training_support::{device as flex, instances, small};

/// The wgpu device, or None (the test then says it skipped) where no
/// Vulkan, Metal or DX12 adapter is found and `CAADRL_REQUIRE_WGPU` is not
/// set; `.ci/run` sets it after installing lavapipe, so there it must run.
fn wgpu() -> Option<Device> {
    let device = Backend::Wgpu
        .device()
        .expect("this test is built with the wgpu feature");
    let probe = device.clone();
    // burn's wgpu device panics on first use when it finds no adapter.
    let works = std::panic::catch_unwind(move || Tensor::<1>::zeros([1], &probe).into_data()).is_ok();
    if works {
        return Some(device);
    }
    assert!(
        std::env::var_os("CAADRL_REQUIRE_WGPU").is_none(),
        "CAADRL_REQUIRE_WGPU is set but wgpu finds no adapter: install the GPU's driver or Mesa's lavapipe (mesa-vulkan-drivers, libvulkan1)"
    );
    eprintln!("SKIPPED: wgpu finds no adapter (install mesa-vulkan-drivers and libvulkan1 for lavapipe)");
    None
}

#[test]
fn rollouts_on_wgpu_are_feasible_and_teacher_forcing_gives_their_log_probs() {
    let insts = instances(6, Distribution::Cluster, 3, 3);
    let refs: Vec<&Instance> = insts.iter().collect();
    let Some(wgpu) = wgpu() else { return };
    for variant in [Variant::Caadrl, Variant::Heter] {
        let cfg = small(variant, Mixture::Restricted, PomoStart::Pickups);
        let learner = Learner::new(&cfg, OptimConfig::pomo(), 11, &wgpu);
        let policy = learner.inference_model();
        for how in [Decode::Greedy, Decode::Sample(5)] {
            let batch = rollout(&policy, &refs, &[0; 3], how, &mut Pcg64::seed(1));
            assert_eq!(batch.rollouts.len(), 3 * batch.per_instance);
            for (k, r) in batch.rollouts.iter().enumerate() {
                let inst = refs[k / batch.per_instance];
                check_tour(inst, &r.actions).unwrap_or_else(|e| panic!("{variant:?} {how}: {e}"));
                assert!((tour_cost(inst, &r.actions) - r.cost).abs() < 1e-12);
                assert!(r.log_prob.is_finite() && r.log_prob <= 1e-6, "log-prob {}", r.log_prob);
            }
            if let Decode::Sample(_) = how {
                let traj = Trajectories::from_rollouts(refs.clone(), &batch);
                let tf: Vec<f32> = learner
                    .trajectory_log_probs(&traj)
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap();
                assert_eq!(tf.len(), batch.rollouts.len());
                for (r, t) in batch.rollouts.iter().zip(&tf) {
                    assert!(
                        (r.log_prob - *t as f64).abs() < 1e-4,
                        "{variant:?}: rollout {} teacher-forced {t}",
                        r.log_prob
                    );
                }
            }
        }
    }
}

/// Each parameter's gradient in `grads`, in the module's visiting order
/// (the same order for the same structure on any device).
struct Collect<'a> {
    grads: &'a GradientsParams,
    out: Vec<Vec<f32>>,
}

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = self.grads.get::<D>(param.id).expect("a gradient for every parameter");
        self.out.push(g.into_data().try_into_vec_as::<f32>().unwrap());
    }
}

fn gradients_of(model: &Policy, grads: &GradientsParams) -> Vec<Vec<f32>> {
    let mut c = Collect { grads, out: Vec::new() };
    model.visit(&mut c);
    c.out
}

/// The tolerance the two backends are held to: f32 sums in different orders
/// (and libm's `exp`/`tanh` against the shaders') over a few thousand terms.
const LOSS_TOLERANCE: f64 = 1e-4;
/// Largest gradient difference, relative to the parameter's largest gradient.
const GRADIENT_TOLERANCE: f32 = 1e-3;

#[test]
fn a_learner_step_on_wgpu_gives_flex_loss_and_gradients() {
    let insts = instances(6, Distribution::Uniform, 9, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let optim = OptimConfig {
        self_imitation: 0.1,
        ..OptimConfig::pomo()
    };
    let flex = Learner::new(&cfg, optim.clone(), 2, &flex());
    let Some(wgpu) = wgpu() else { return };
    let mut gpu = Learner::new(&cfg, optim, 2, &wgpu);
    // The same weights on both: flex's, carried as bytes.
    gpu.model = policy_from_bytes(&cfg, policy_to_bytes(&flex.model).unwrap(), &wgpu.autodiff()).unwrap();
    let batch = rollout(
        &flex.inference_model(),
        &refs,
        &[0; 4],
        Decode::Sample(6),
        &mut Pcg64::seed(4),
    );
    let traj = Trajectories::from_rollouts(refs.clone(), &batch);
    let (want, got) = (flex.gradients(&traj), gpu.gradients(&traj));
    assert!(want.loss.is_finite() && want.loss != 0.0, "flex loss {}", want.loss);
    assert!(
        (got.loss - want.loss).abs() <= LOSS_TOLERANCE * (1.0 + want.loss.abs()),
        "loss: wgpu {} flex {}",
        got.loss,
        want.loss
    );
    // The importance weights: exp of each trajectory's log-probability difference, summed.
    assert!(
        (got.weight_sum - want.weight_sum).abs() <= LOSS_TOLERANCE * want.weight_sum,
        "weight sum: wgpu {} flex {}",
        got.weight_sum,
        want.weight_sum
    );
    let (a, b) = (
        gradients_of(&gpu.model, &got.grads),
        gradients_of(&flex.model, &want.grads),
    );
    assert_eq!(a.len(), b.len());
    assert!(a.len() > 20, "only {} parameters", a.len());
    let mut worst = 0f32;
    for (g, w) in a.iter().zip(&b) {
        assert_eq!(g.len(), w.len());
        // The floor: biases ahead of an instance norm have gradients that are zero but for rounding.
        let scale = w.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (x, y) in g.iter().zip(w) {
            assert!(x.is_finite(), "a gradient on wgpu is {x}");
            worst = worst.max((x - y).abs() / scale);
        }
    }
    assert!(
        worst < GRADIENT_TOLERANCE,
        "largest gradient difference {worst} of the parameter's scale"
    );
    // And Adam applies them there: the step runs and moves the weights.
    let before = policy_to_bytes(&gpu.model).unwrap();
    let stats = gpu.train_step(&traj);
    assert_eq!(stats.step, 1);
    assert!(stats.loss.is_finite());
    assert_ne!(policy_to_bytes(&gpu.model).unwrap(), before, "the weights move");
}

#[test]
fn a_learner_on_wgpu_trains_with_an_actor_on_flex() {
    if wgpu().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = format!("wgpu-{}", std::process::id());
    let actor = procs::actor_bin();
    // The learner on wgpu with one local actor (on flex), and `extra`, to the end of its run.
    let train = |extra: &[&str]| {
        let base = ["--backend", "wgpu", "--actors", "1", "--actor-bin", p(&actor)];
        let mut l = procs::learner(dir.path(), &run, &[&base[..], extra].concat());
        let (ok, out) = l.finish(Duration::from_secs(300));
        assert!(ok, "{out}");
    };
    train(&["--max-steps", "3"]);
    let s = procs::summary(dir.path());
    assert_eq!(procs::u(&s, "steps"), 3, "{s}");
    assert_eq!(procs::u(&s, "trained"), 3 * 32 * 5, "{s}");
    let cfg = std::fs::read_to_string(dir.path().join("run.toml")).unwrap();
    assert!(cfg.contains("backend = \"wgpu\""), "{cfg}");
    assert!(cfg.contains("actor_backend = \"flex\""), "{cfg}");
    // Resumed, the optimiser's state is read back and moved onto the GPU.
    train(&["--resume", "--max-steps", "4"]);
    assert_eq!(procs::u(&procs::summary(dir.path()), "steps"), 4);
}

#[test]
fn learner_bench_prints_its_line_on_wgpu() {
    if wgpu().is_none() {
        return;
    }
    let args = [
        "bench",
        "--backend",
        "wgpu",
        "--what",
        "train",
        "--problem",
        "pdp10",
        "--batch",
        "4",
    ];
    let o = learner(&[&args[..], &["--layers", "1", "--seconds", "0", "--min-runs", "1"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let line: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(line["backend"], "wgpu", "{line}");
    assert_eq!(line["what"], "train", "{line}");
    assert!(line["instances_per_s"].as_f64().unwrap() > 0.0, "{line}");
}

/// Hides every Vulkan driver and EGL vendor from wgpu: a host without a GPU.
fn without_adapter(c: &mut std::process::Command) -> &mut std::process::Command {
    c.env("VK_DRIVER_FILES", "/nonexistent.json")
        .env("VK_ICD_FILENAMES", "/nonexistent.json")
        .env("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent.json")
}

#[test]
fn on_a_host_without_a_gpu_wgpu_is_refused_clearly_and_flex_resumes() {
    let run = |args: &[&str]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_learner"));
        without_adapter(&mut c).args(args).output().unwrap()
    };
    let o = run(&["bench", "--backend", "wgpu", "--seconds", "0", "--min-runs", "1"]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("wgpu finds no adapter"), "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    // burn loads the optimiser's state onto its default device, which in a
    // wgpu build is the GPU unless the binaries pin it to the CPU.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ckpt");
    let train = [
        "train",
        "--problem",
        "pdp10-cluster",
        "--batch-size",
        "4",
        "--model",
        procs::MODEL,
    ];
    let o = run(&[&train[..], &["--steps", "2", "--out", p(&out)]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let o = run(&[&train[..], &["--steps", "1", "--out", p(&out), "--resume"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("resumed"), "{}", text(&o));
}
