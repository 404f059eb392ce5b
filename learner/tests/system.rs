//! The actor-learner system as users run it: a learner process and actor
//! processes, over shared memory and over gRPC on 127.0.0.1, bounded in time.

use problem::Instance;
use proto::v1;
use std::path::Path;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use transport::intake::RejectReason;

mod support;
use support::procs::*;

/// The system tests run one at a time: each one already keeps both cores busy.
static SERIAL: Mutex<()> = Mutex::new(());

/// A learner and two actor processes, 20 steps: one actor chooses its id,
/// the other gets the first assigned one (1000).
fn two_actors(transport: &str) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-{transport}-{}", std::process::id());
    let val = support::data_dir().join("pdp10-cluster-v.jsonl");
    let val = val.to_str().unwrap();
    let mut l = learner(
        dir.path(),
        &run,
        &[
            "--max-steps",
            "20",
            "--max-staleness",
            "4",
            "--validate",
            val,
            "--eval-every",
            "10",
        ],
    );
    let url = grpc_url(&mut l);
    let mut base = vec!["--run", &run, "--workers", "1"];
    if transport == "grpc" {
        base.extend(["--learner", &url]);
    }
    let mut a0 = actor(&[&base[..], &["--id", "0"]].concat());
    let mut a1 = actor(&base);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    for a in [&mut a0, &mut a1] {
        let (ok, text) = a.finish(Duration::from_secs(20));
        assert!(
            ok && text.contains("the run is finished"),
            "actor did not exit cleanly:\n{text}"
        );
    }
    check_honest_run(dir.path(), 20, &["0", "1000"]);
    check_log(dir.path());
    check_routes_and_plots(dir.path());
}

/// Every evaluation (steps 10 and 20; the end is not validated twice) logged its route
/// of the first validation instance and a Foxglove scene of it, and
/// `learner replay --plot` draws the curves and each route.
fn check_routes_and_plots(dir: &Path) {
    let r = runlog::read(&dir.join("run.mcap")).unwrap();
    let steps: Vec<u64> = r.evals.iter().map(|e| e.step).collect();
    assert_eq!(steps, vec![10, 20]);
    assert_eq!(r.scenes.len(), r.evals.len());
    for (e, scene) in r.evals.iter().zip(&r.scenes) {
        let route = e.route.as_ref().expect("a route");
        let xy: Vec<[f32; 2]> = route.coords.chunks(2).map(|c| [c[0] as f32, c[1] as f32]).collect();
        let n = xy.len() / 2;
        let inst = Instance::new(route.instance.clone(), xy[0], &xy[1..=n], &xy[n + 1..]).unwrap();
        let tour: Vec<usize> = route.tour.iter().map(|&v| v as usize).collect();
        let cost = problem::tour::checked_cost(&inst, &tour).expect("a feasible route");
        assert!((cost - route.cost).abs() < 1e-4, "{cost} vs {}", route.cost);
        assert!(route.reference > 0.0 && route.cost >= route.reference - 1e-6);
        let entity = &scene.entities[0];
        assert_eq!(entity.id, route.instance);
        assert_eq!(entity.lines[1].points.len(), tour.len() + 1, "the tour from the depot");
    }
    let out = dir.join("plots");
    let o = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "replay",
            dir.join("run.mcap").to_str().unwrap(),
            "--plot",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "cost.svg",
        "loss.svg",
        "gap.svg",
        "route-step-000010.svg",
        "route-step-000020.svg",
    ] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{f}");
    }
}

#[test]
fn learner_and_two_actor_processes_train_over_shared_memory() {
    two_actors("ipc");
}

#[test]
fn learner_and_two_actor_processes_train_over_grpc() {
    two_actors("grpc");
}

#[test]
fn a_dishonest_actor_is_rejected_per_reason_and_training_goes_on() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-bad-{}", std::process::id());
    let mut l = learner(dir.path(), &run, &["--max-steps", "8", "--max-staleness", "100"]);
    let url = grpc_url(&mut l);
    let (_, good) = batch(&run, 2);
    let mut bad = Vec::new();
    let mut m = good.clone();
    m.rollouts[3].actions.swap(0, 5); // delivery 6 before pickup 1
    bad.push((RejectReason::InfeasibleTour, m));
    let mut m = good.clone();
    m.rollouts[7].cost += 0.5;
    bad.push((RejectReason::WrongCost, m));
    let mut m = good.clone();
    m.instances[1].coords[4] = f32::NAN;
    bad.push((RejectReason::NonFinite, m));
    let mut m = good.clone();
    m.rollouts.pop();
    bad.push((RejectReason::WrongSize, m));
    let sent: Vec<v1::TrajectoryBatch> = bad.iter().map(|b| b.1.clone()).chain([good.clone()]).collect();
    let (push, health) = tokio::runtime::Runtime::new().unwrap().block_on(async move {
        let mut c = v1::learner_client::LearnerClient::connect(url.clone()).await.unwrap();
        let push = c.push_trajectories(tokio_stream(sent)).await.unwrap().into_inner();
        // The standard health service answers for the learner service.
        let channel = tonic::transport::Endpoint::from_shared(url)
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut h = tonic_health::pb::health_client::HealthClient::new(channel);
        let request = tonic_health::pb::HealthCheckRequest {
            service: "caadrl.v1.Learner".into(),
        };
        (push, h.check(request).await.unwrap().into_inner().status)
    });
    assert_eq!(
        health,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    assert_eq!((push.batches_rejected, push.batches_accepted), (4, 1), "{push:?}");
    // The honest actor joins after the dishonest one was refused.
    let url = grpc_url_again(&l);
    let mut a = actor(&["--learner", &url, "--run", &run, "--workers", "1"]);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    assert!(text.contains("rejected a batch of actor 77"), "{text}");
    let _ = a.finish(Duration::from_secs(20));
    let s = summary(dir.path());
    assert_eq!(u(&s, "steps"), 8, "{s}");
    for (reason, m) in &bad {
        assert_eq!(
            s["rejected"][reason.name()].as_u64(),
            Some(m.rollouts.len() as u64),
            "{reason:?}: {s}"
        );
    }
    assert_eq!(s["actors"]["77"]["rejected_batches"].as_u64(), Some(4), "{s}");
    // The MCAP log alone accounts for every trajectory, per reason.
    let a = accounting_holds(dir.path());
    assert_eq!(a.received, u(&s, "received"), "{s}");
    for (reason, m) in &bad {
        assert_eq!(a.rejected[reason.name()], m.rollouts.len() as u64, "{reason:?}");
    }
    assert_eq!(s["actors"]["1000"]["rejected_batches"].as_u64(), Some(0), "{s}");
}

fn grpc_url_again(l: &Proc) -> String {
    url_in(l.seen.iter().find(|x| x.contains("gRPC on ")).unwrap())
}

#[test]
fn a_late_joining_actor_gets_the_current_weights_before_its_first_batch() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-late-{}", std::process::id());
    // No step budget, as in the max-actors test: the first actor alone could
    // end a short run before the second one's first batch arrived.
    let mut l = learner(dir.path(), &run, &["--max-steps", "100000", "--max-staleness", "100"]);
    l.wait_for("gRPC on", Duration::from_secs(60));
    let _a0 = actor(&["--run", &run, "--workers", "1", "--id", "0"]);
    wait_steps(dir.path(), 5);
    let joined_at = metrics(dir.path()).len() as u64;
    let mut a1 = actor(&["--run", &run, "--workers", "1", "--id", "1"]);
    let line = a1.wait_for("weights version", Duration::from_secs(60));
    wait_more_steps(dir.path(), 9);
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let s = summary(dir.path());
    let first = s["actors"]["1"]["first_batch_version"].as_u64();
    assert!(
        first.is_some_and(|v| v >= joined_at),
        "joined at version {joined_at}, first batch {first:?} ({line}): {s}"
    );
}

#[test]
fn supervised_actors_restart_sigterm_checkpoints_and_resume_continues() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-sup-{}", std::process::id());
    let _ = actor_bin();
    let mut l = learner(dir.path(), &run, &["--actors", "1", "--max-steps", "100000"]);
    let first = pid_in(&l.wait_for("started actor 0", Duration::from_secs(60)));
    wait_steps(dir.path(), 3);
    signal(first, "-KILL");
    l.wait_for("restarting", Duration::from_secs(30));
    let second = pid_in(&l.wait_for("started actor 0", Duration::from_secs(30)));
    assert_ne!(first, second);
    wait_more_steps(dir.path(), 3);
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(60));
    assert!(ok, "learner failed after SIGTERM:\n{text}");
    let s = summary(dir.path());
    assert_eq!(s["interrupted"].as_bool(), Some(true), "{s}");
    assert!(u(&s, "actor_restarts") >= 1, "{s}");
    let steps = u(&s, "steps");
    assert_eq!(checkpoint_step(dir.path()), steps, "the checkpoint is the last step");
    // The supervised actor went with the learner (it may take a moment to exit).
    let gone_by = Instant::now() + Duration::from_secs(10);
    while Path::new(&format!("/proc/{second}")).exists() {
        assert!(Instant::now() < gone_by, "actor {second} outlived the learner by 10 s");
        std::thread::sleep(Duration::from_millis(50));
    }

    let target = (steps + 3).to_string();
    let mut l = learner(dir.path(), &run, &["--actors", "1", "--resume", "--max-steps", &target]);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "resumed learner failed:\n{text}");
    assert!(text.contains("resumed"), "{text}");
    let m = metrics(dir.path());
    let resumed: Vec<u64> = m
        .iter()
        .map(|r| r["step"].as_u64().unwrap())
        .filter(|&x| x > steps)
        .collect();
    assert_eq!(
        resumed,
        vec![steps + 1, steps + 2, steps + 3],
        "steps continue from the checkpoint"
    );
    assert_eq!(u(&summary(dir.path()), "steps"), steps + 3);

    // The two logs replay as one run; the resumed log alone lacks the start.
    let logs = [
        dir.path().join("run.mcap"),
        dir.path().join(format!("run-from-step-{steps}.mcap")),
    ];
    let csv = dir.path().join("csv");
    let o = Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("replay")
        .args(&logs)
        .args(["--summary", "--csv"])
        .arg(&csv)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains(&format!("steps      1 to {}", steps + 3)), "{text}");
    let logged: Vec<u64> = std::fs::read_to_string(csv.join("metrics.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(logged, (1..=steps + 3).collect::<Vec<_>>());
    let o = Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("replay")
        .args([&logs[1], &logs[0]])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("give the logs in order"), "{err}");
}

#[test]
fn an_actor_waits_for_a_restarted_learner_and_joins_it() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-again-{}", std::process::id());
    let mut l = learner(dir.path(), &run, &["--max-steps", "100000", "--checkpoint-every", "2"]);
    l.wait_for("gRPC on", Duration::from_secs(60));
    let mut a = actor(&["--run", &run, "--workers", "1", "--id", "0"]);
    wait_steps(dir.path(), 4);
    signal(l.child.id(), "-KILL");
    let _ = l.finish(Duration::from_secs(10));
    let resumed_at = checkpoint_step(dir.path());
    let logged = metrics(dir.path()).len() as u64;
    let target = (resumed_at + 4).to_string();
    let mut l = learner(dir.path(), &run, &["--resume-if-present", "--max-steps", &target]);
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "the second learner failed:\n{text}");
    // The work lost is what came after the checkpoint, reported; the new
    // log names the one it continues; metrics.jsonl has each step once.
    let lost = logged - resumed_at;
    assert!(lost <= 2, "more than one checkpoint interval lost: {lost}");
    let r = runlog::read(&dir.path().join(format!("run-from-step-{resumed_at}.mcap"))).unwrap();
    let e = r.events.iter().find(|e| e.kind == "resumed").expect("a resumed event");
    assert!(
        e.text.contains("run.mcap") && e.text.contains(&format!("{lost} later steps")),
        "{}",
        e.text
    );
    let steps: Vec<u64> = metrics(dir.path()).iter().map(|m| u(m, "step")).collect();
    assert_eq!(steps, (1..=resumed_at + 4).collect::<Vec<_>>());
    let killed = runlog::read(&dir.path().join("run.mcap")).unwrap();
    assert!(killed.truncated.is_some() && killed.metrics.len() as u64 >= logged);
    let (ok, text) = a.finish(Duration::from_secs(20));
    assert!(
        ok && text.contains("the run is finished"),
        "the actor did not follow:\n{text}"
    );
    let s = summary(dir.path());
    assert!(s["actors"]["0"]["batches"].as_u64().unwrap_or(0) > 0, "{s}");
}

/// --max-actors 1: a second gRPC actor is told to retry and waits, the
/// first trains the run alone.
#[test]
fn a_grpc_actor_beyond_max_actors_waits_for_a_slot() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-cap-{}", std::process::id());
    // No step budget: with one of a few steps the first actor could finish
    // the run before the second had started (it did, once, on an idle
    // machine); the learner is stopped once the second has been turned away.
    let mut l = learner(dir.path(), &run, &["--max-steps", "100000", "--max-actors", "1"]);
    let url = grpc_url(&mut l);
    let mut first = actor(&["--learner", &url, "--run", &run, "--workers", "1", "--id", "1"]);
    first.wait_for("weights version", Duration::from_secs(60));
    let mut second = actor(&["--learner", &url, "--run", &run, "--workers", "1", "--id", "2"]);
    second.wait_for("at most 1 gRPC actors", Duration::from_secs(60));
    // The first goes on training while the second waits.
    wait_more_steps(dir.path(), 2);
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let (ok, text) = first.finish(Duration::from_secs(30));
    assert!(ok, "{text}");
    let _ = second.finish(Duration::from_secs(15));
    let s = summary(dir.path());
    let actors: Vec<&String> = s["actors"].as_object().unwrap().keys().collect();
    assert_eq!(actors, vec!["1"], "{s}");
}

/// Two gRPC actors started with the same `--id` would share one credit
/// account unnoticed: the learner says so, on stderr and as an `id_shared`
/// event, and training goes on.
#[test]
fn two_grpc_actors_with_one_id_are_named_and_training_goes_on() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-dup-{}", std::process::id());
    let mut l = learner(dir.path(), &run, &["--max-steps", "100000"]);
    let url = grpc_url(&mut l);
    let args = ["--learner", &url, "--run", &run, "--workers", "1", "--id", "4"];
    let mut first = actor(&args);
    first.wait_for("weights version", Duration::from_secs(60));
    let mut second = actor(&args);
    let line = l.wait_for("gRPC connections open at once", Duration::from_secs(60));
    assert!(line.contains("actor id 4") && line.contains("--id"), "{line}");
    wait_more_steps(dir.path(), 2);
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let _ = first.finish(Duration::from_secs(30));
    let _ = second.finish(Duration::from_secs(30));
    let log = runlog::read(&dir.path().join("run.mcap")).unwrap();
    let shared: Vec<_> = log.events.iter().filter(|e| e.kind == "id_shared").collect();
    assert_eq!(shared.len(), 1, "{shared:?}");
    assert_eq!(shared[0].actor_id, 4);
}

/// An unwritable checkpoint directory (here a file stands where it should
/// be): every checkpoint fails with a clear line and an MCAP event, training
/// goes on, and the final one lands in a rescue directory.
#[test]
fn an_unwritable_checkpoint_dir_does_not_stop_training() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("checkpoint"), "in the way").unwrap();
    let run = format!("t-ckfail-{}", std::process::id());
    let mut l = learner(
        dir.path(),
        &run,
        &["--actors", "1", "--max-steps", "4", "--checkpoint-every", "2"],
    );
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    assert!(text.contains("checkpoint at step 2 failed"), "{text}");
    let rescue = std::env::temp_dir().join(format!("caadrl-rescue-{run}-step-4"));
    let state = std::fs::read_to_string(rescue.join("state.json"));
    let _ = std::fs::remove_dir_all(&rescue);
    assert!(state.unwrap().contains("\"step\": 4"), "{text}");
    assert!(text.contains("the final checkpoint went to"), "{text}");
    assert_eq!(u(&summary(dir.path()), "steps"), 4);
    let r = runlog::read(&dir.path().join("run.mcap")).unwrap();
    let failed = r.events.iter().filter(|e| e.kind == "checkpoint_failed").count();
    assert!(failed >= 2, "{:?}", r.events);
}

/// Two runs on one host over shared memory: each learner hears only its own
/// run's actor (the iceoryx2 services carry the run name).
#[test]
fn two_runs_on_one_host_never_exchange_data() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (da, db) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ra, rb) = (
        format!("t-a-{}", std::process::id()),
        format!("t-b-{}", std::process::id()),
    );
    let mut la = learner(da.path(), &ra, &["--max-steps", "5"]);
    let mut lb = learner(db.path(), &rb, &["--max-steps", "5"]);
    la.wait_for("gRPC on", Duration::from_secs(60));
    lb.wait_for("gRPC on", Duration::from_secs(60));
    let mut aa = actor(&["--run", &ra, "--workers", "1", "--id", "1"]);
    let mut ab = actor(&["--run", &rb, "--workers", "1", "--id", "2"]);
    for (l, a) in [(&mut la, &mut aa), (&mut lb, &mut ab)] {
        let (ok, text) = l.finish(Duration::from_secs(240));
        assert!(ok, "learner failed:\n{text}");
        let _ = a.finish(Duration::from_secs(20));
    }
    for (dir, id) in [(da.path(), "1"), (db.path(), "2")] {
        let s = summary(dir);
        let actors: Vec<&String> = s["actors"].as_object().unwrap().keys().collect();
        assert_eq!(actors, vec![id], "{s}");
        assert_eq!(u(&s, "steps"), 5, "{s}");
    }
}

/// A second learner of a run already served on this host is refused at
/// start, naming the problem; the first goes on and stops cleanly.
#[test]
fn a_second_learner_of_the_same_run_is_refused() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (da, db) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let run = format!("t-twice-{}", std::process::id());
    let mut first = learner(da.path(), &run, &["--max-steps", "100000"]);
    first.wait_for("gRPC on", Duration::from_secs(60));
    let mut second = learner(db.path(), &run, &["--max-steps", "100000"]);
    let (ok, text) = second.finish(Duration::from_secs(60));
    assert!(!ok && text.contains("another learner of this run is alive"), "{text}");
    signal(first.child.id(), "-TERM");
    let (ok, text) = first.finish(Duration::from_secs(60));
    assert!(ok, "the first learner failed:\n{text}");
}
