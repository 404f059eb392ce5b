//! Faults the learner must survive, as real processes, bounded in time: a
//! client flooding it with batches, an actor killed twice.

mod support;
use std::sync::Mutex;
use std::time::Duration;
use support::procs::*;

/// One test at a time: each keeps both cores busy.
static SERIAL: Mutex<()> = Mutex::new(());

/// A client streams 400 valid batches as fast as it can: the learner reads
/// only what it has room for (backpressure, not a growing queue), trains its
/// 6 steps, and the rest never leaves the client.
#[test]
fn a_flooding_client_meets_backpressure_and_the_run_goes_on() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-flood-{}", std::process::id());
    let mut l = learner(dir.path(), &run, &["--max-steps", "6", "--max-staleness", "1000"]);
    let url = grpc_url(&mut l);
    let (_, one) = batch(&run, 8);
    let flood: Vec<proto::v1::TrajectoryBatch> = vec![one; 400];
    let rt = tokio::runtime::Runtime::new().unwrap();
    let push = rt.spawn(async move {
        let mut c = proto::v1::learner_client::LearnerClient::connect(url).await.unwrap();
        c.push_trajectories(tokio_stream(flood)).await
    });
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    push.abort();
    let a = accounting_holds(dir.path());
    // 6 steps of 32 instances = 24 batches of 8, plus the inbox (4 batches)
    // and a few in the transport's hands: far from the 400 sent.
    let batches_read = a.received / 40;
    assert!(a.trained == 6 * 32 * 5, "{a:?}");
    assert!(
        batches_read <= 24 + 4 + 4,
        "the learner read {batches_read} batches of the flood: {a:?}"
    );
}

/// A supervised local actor SIGKILLed twice is restarted twice; the run
/// reaches its budget and the log's accounting holds.
#[test]
fn an_actor_killed_twice_is_restarted_and_the_run_finishes() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-kill2-{}", std::process::id());
    let _ = actor_bin();
    let mut l = learner(dir.path(), &run, &["--actors", "1", "--max-steps", "30"]);
    let mut pid = pid_in(&l.wait_for("started actor 0", Duration::from_secs(60)));
    for round in 1..=2 {
        wait_steps(dir.path(), 3 * round);
        signal(pid, "-KILL");
        l.wait_for("restarting", Duration::from_secs(30));
        let next = pid_in(&l.wait_for("started actor 0", Duration::from_secs(30)));
        assert_ne!(next, pid);
        pid = next;
    }
    let (ok, text) = l.finish(Duration::from_secs(240));
    assert!(ok, "learner failed:\n{text}");
    let s = summary(dir.path());
    assert_eq!(u(&s, "steps"), 30, "{s}");
    assert!(u(&s, "actor_restarts") >= 2, "{s}");
    accounting_holds(dir.path());
}
