//! Trainer equivalence: a run of the actor-learner system, synchronous with
//! one actor or `--inline`, is the single-process trainer step for step, so
//! what the system adds (transport, credit, targets made by actors) changes
//! no loss.

use policy::{Backend, PolicyConfig};
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;
use training::{ImitationTargets, Learner, OptimConfig, train_single_process};

mod support;
use support::procs::*;

/// These tests run one at a time: each one already keeps both cores busy.
static SERIAL: Mutex<()> = Mutex::new(());

/// A synchronous run to step 5 (batch 16, seed 7) with one actor of one
/// worker, whose batches therefore fill the steps in a fixed order; returns
/// the learner's output.
fn synchronous_run(dir: &Path, run: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "--max-steps",
        "5",
        "--max-staleness",
        "0",
        "--batch-size",
        "16",
        "--actor-batch",
        "16",
        "--seed",
        "7",
    ];
    args.extend(extra);
    let mut l = learner(dir, run, &args);
    l.wait_for("gRPC on", Duration::from_secs(60));
    let mut a = actor(&["--run", run, "--workers", "1", "--id", "0"]);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let _ = a.finish(Duration::from_secs(20));
    text
}

#[test]
fn synchronous_training_matches_the_single_process_trainer() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-sync-{}", std::process::id());
    let steps = 5;
    synchronous_run(dir.path(), &run, &[]);
    // The actor rolls out only on credit, one step's worth per version:
    // without it, it began a batch of every version that the learner dropped.
    let s = summary(dir.path());
    assert_eq!(u(&s, "dropped_stale"), 0, "a batch rolled out for nothing: {s}");
    let system: Vec<f64> = metrics(dir.path())
        .iter()
        .map(|r| r["loss"].as_f64().unwrap())
        .collect();
    check_log(dir.path());
    let optim = OptimConfig {
        lr: 1e-3,
        ..OptimConfig::default()
    };
    assert_same_losses(&system, &single_process_losses(optim, steps));
}

/// The losses of [`synchronous_run`]'s steps in the single-process trainer.
fn single_process_losses(optim: OptimConfig, steps: u64) -> Vec<f64> {
    let cfg: PolicyConfig = serde_json::from_str(MODEL).unwrap();
    let mut reference = Learner::new(&cfg, optim, 7, &Backend::Flex.device().unwrap());
    let mut single = Vec::new();
    train_single_process(&mut reference, "pdp10-cluster".parse().unwrap(), 16, steps, |s| {
        single.push(s.loss)
    });
    single
}

fn assert_same_losses(system: &[f64], single: &[f64]) {
    assert_eq!(system.len(), single.len(), "{system:?} vs {single:?}");
    for (k, (a, b)) in system.iter().zip(single).enumerate() {
        assert!((a - b).abs() < 1e-5, "step {k}: system {a} vs single process {b}");
    }
}

/// `--inline`: the learner samples its own rollouts, so the run is the
/// single-process trainer's step for step, with the actors' kind of targets
/// made in the learner; it waits for nothing, starts and serves no actors,
/// and logs what it trained as an actor run does.
#[test]
fn inline_training_matches_the_single_process_trainer_and_waits_for_nothing() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-inline-{}", std::process::id());
    let mut l = learner(
        dir.path(),
        &run,
        &[
            &[
                "--inline",
                "--max-steps",
                "5",
                "--batch-size",
                "16",
                "--seed",
                "7",
                "--checkpoint-every",
                "5",
            ][..],
            &TARGET_FLAGS,
        ]
        .concat(),
    );
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    assert!(text.contains("inline") && !text.contains("gRPC on"), "{text}");
    // Its progress lines name the mode, not actors it does not have.
    let lines: Vec<&str> = text.lines().filter(|l| l.starts_with("step ")).collect();
    assert!(!lines.is_empty(), "no progress line:\n{text}");
    assert!(
        lines.iter().all(|l| l.ends_with("| inline") && !l.contains("actors")),
        "{lines:?}"
    );
    let s = summary(dir.path());
    let per_instance = 5; // pdp10: one rollout per pickup
    assert_eq!(u(&s, "trained"), 5 * 16 * per_instance, "{s}");
    // Its own rollouts count as received: all trained, none stale.
    assert_eq!(
        (u(&s, "received"), u(&s, "dropped_stale")),
        (u(&s, "trained"), 0),
        "{s}"
    );
    assert_eq!(s["idle_fraction"].as_f64(), Some(0.0), "{s}");
    let m = metrics(dir.path());
    assert!(
        m.iter().all(|r| r["target_share"].as_f64() == Some(1.0)),
        "every instance had its target: {m:?}"
    );
    check_log(dir.path());
    let system: Vec<f64> = m.iter().map(|r| r["loss"].as_f64().unwrap()).collect();
    assert_same_losses(&system, &single_process_losses(target_optim(), 5));
}

/// Self-imitation of the actors' kind of targets, as flags and as the
/// single-process trainer's settings for the same runs.
const TARGET_FLAGS: [&str; 6] = [
    "--self-imitation",
    "0.2",
    "--imitation-targets",
    "actors",
    "--imitation-heuristic",
    "0.25",
];

fn target_optim() -> OptimConfig {
    OptimConfig {
        lr: 1e-3,
        self_imitation: 0.2,
        imitation_targets: ImitationTargets::Actors,
        imitation_heuristic: 0.25,
        ..OptimConfig::pomo()
    }
}

#[test]
fn the_actors_imitation_targets_are_the_single_process_trainers_and_are_reported() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-targets-{}", std::process::id());
    // A checkpoint at the last step prints a progress line.
    let flags = [&TARGET_FLAGS[..], &["--checkpoint-every", "5"]].concat();
    let out = synchronous_run(dir.path(), &run, &flags);
    let m = metrics(dir.path());
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    for r in &m {
        assert_eq!(f(r, "target_share"), 1.0, "every instance came with its target: {r}");
        assert!(f(r, "target_gain") >= 0.0 && f(r, "imitation_loss") > 0.0, "{r}");
    }
    // Else the targets could be the rollouts themselves.
    assert!(
        m.iter().any(|r| f(r, "target_gain") > 0.0),
        "no target beat its best rollout"
    );
    assert!(
        out.contains("targets 100% gain"),
        "the progress line shows them:\n{out}"
    );
    let system: Vec<f64> = m.iter().map(|r| f(r, "loss")).collect();
    assert_same_losses(&system, &single_process_losses(target_optim(), 5));
}

#[test]
fn a_run_started_from_an_exported_policy_continues_its_steps_with_a_fresh_optimiser() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (full, policy, log) = (
        dir.path().join("full"),
        dir.path().join("policy"),
        dir.path().join("run"),
    );
    let cfg: PolicyConfig = serde_json::from_str(MODEL).unwrap();
    let optim = OptimConfig {
        lr: 1e-3,
        ..OptimConfig::default()
    };
    let device = Backend::Flex.device().unwrap();
    let class: problem::ProblemClass = "pdp10-cluster".parse().unwrap();
    let mut trained = Learner::new(&cfg, optim.clone(), 7, &device);
    train_single_process(&mut trained, class, 16, 3, |_| {});
    trained.save(&full).unwrap();
    // f32, so that the only difference from resuming `full` is the optimiser.
    training::export_policy(&full, &policy, false, &device).unwrap();

    let run = format!("t-init-{}", std::process::id());
    let policy_arg = policy.to_str().unwrap();
    let text = synchronous_run(&log, &run, &["--init-from", policy_arg]);
    assert!(text.contains("starting from the policy in"), "{text}");
    let m = metrics(&log);
    let steps: Vec<u64> = m.iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, vec![4, 5], "the step count continues the policy's");
    let system: Vec<f64> = m.iter().map(|r| r["loss"].as_f64().unwrap()).collect();
    let r = runlog::read(&log.join("run-from-step-3.mcap")).unwrap();
    let e = r
        .events
        .iter()
        .find(|e| e.kind == "initialised")
        .expect("an initialised event");
    assert!(e.text.contains(policy_arg), "{}", e.text);

    let losses = |mut learner: Learner| {
        let mut out = Vec::new();
        train_single_process(&mut learner, class, 16, 2, |s| out.push(s.loss));
        out
    };
    let warm = losses(Learner::warm_start(&policy, optim, 7, &device).unwrap());
    for (k, (a, b)) in system.iter().zip(&warm).enumerate() {
        assert!((a - b).abs() < 1e-5, "step {}: system {a} vs warm start {b}", k + 4);
    }
    // Resuming with the trained optimiser takes other steps: the moments were not carried over.
    let resumed = losses(Learner::load(&full, &device).unwrap());
    assert!(
        (system[1] - resumed[1]).abs() > 1e-4,
        "second step {} equals the resumed optimiser's {}",
        system[1],
        resumed[1]
    );

    // A policy of another shape, or a directory that holds none, is refused by name.
    let run_learner = |extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_learner"))
            .args(learner_args(&log, &run, extra))
            .output()
            .unwrap();
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (ok, err) = run_learner(&["--init-from", policy_arg, "--model", r#"{"n_layers":1}"#]);
    assert!(!ok && err.contains("init_from") && err.contains("[model]"), "{err}");
    let (ok, err) = run_learner(&["--init-from", dir.path().to_str().unwrap(), "--print-config"]);
    assert!(
        !ok && err.contains("init_from") && err.contains("no state.json"),
        "{err}"
    );
}
