//! A run resumed under a changed configuration: the learner takes the new
//! settings and keeps Adam's moments.

mod support;

use policy::rollout::{Decode, rollout};
use policy::{Mixture, PomoStart, Variant};
use problem::rng::Pcg64;
use problem::{Distribution, Instance, ProblemClass};
use support::{device, instances, small};
use training::{Learner, OptimConfig, train_single_process};

/// Log-probabilities of `l`'s greedy tours on fixed instances: a fingerprint of its weights.
fn fingerprint(l: &Learner) -> Vec<f64> {
    let insts = instances(5, Distribution::Cluster, 41, 4);
    let refs: Vec<&Instance> = insts.iter().collect();
    let r = rollout(
        &l.inference_model(),
        &refs,
        &[0; 4],
        Decode::Greedy,
        &mut Pcg64::seed(0),
    );
    r.rollouts.iter().map(|r| r.log_prob).collect()
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn reconfigure_takes_the_new_settings_and_keeps_adams_moments() {
    let cfg = small(Variant::Caadrl, Mixture::Restricted, PomoStart::Pickups);
    let class = ProblemClass::new(5, Distribution::Cluster);
    let mut trained = Learner::new(&cfg, OptimConfig::pomo(), 3, &device());
    train_single_process(&mut trained, class, 8, 3, |_| {});
    let dir = tempfile::tempdir().unwrap();
    trained.save(dir.path()).unwrap();

    // A new rate and a clipping (which burn builds into the optimiser) that never binds.
    let changed = OptimConfig {
        lr: 3e-4,
        grad_clip_norm: Some(1e9),
        ..trained.config.clone()
    };
    let mut reconfigured = Learner::load(dir.path(), &device()).unwrap();
    reconfigured.reconfigure(changed.clone()).unwrap();
    assert_eq!(reconfigured.config, changed);
    // The same rate on the optimiser as loaded: what keeping the moments must match.
    let mut kept = Learner::load(dir.path(), &device()).unwrap();
    kept.config.lr = 3e-4;
    // And what losing them gives.
    let mut fresh = Learner::warm_start(dir.path(), changed, trained.seed, &device()).unwrap();
    for l in [&mut reconfigured, &mut kept, &mut fresh] {
        train_single_process(l, class, 8, 1, |_| {});
    }
    let (r, k, f) = (fingerprint(&reconfigured), fingerprint(&kept), fingerprint(&fresh));
    assert!(max_diff(&r, &k) < 1e-5, "moments lost: {r:?} vs {k:?}");
    assert!(
        max_diff(&f, &k) > 1e-4,
        "a fresh optimiser stepped alike, so the check above shows nothing: {f:?} vs {k:?}"
    );
}
