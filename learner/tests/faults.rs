//! Faults the learner must survive, as real processes, bounded in time: the
//! fault-injection suite (one run through every fault in turn), and a
//! client flooding the learner with batches, alone, so the backpressure
//! bound can be asserted exactly.

mod support;
use proto::v1;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use support::attack;
use support::procs::*;
use transport::intake::RejectReason;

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
    // 6 steps of 32 instances = 24 batches of 8, plus the inbox (4) and the
    // one the push handler may read as the intake closes (counted as dropped
    // at shutdown): far from the 400 sent. The loop reads only up to a step's
    // worth from the inbox, so nothing piles up beyond it (when it drained
    // the whole inbox, a loaded CI run read 33), and the intake closes before
    // the final drain, so that drain frees no room for more (before it did,
    // a CI run read 30).
    let batches_read = a.received / 40;
    assert!(a.trained == 6 * 32 * 5, "{a:?}");
    assert!(
        batches_read <= 24 + 4 + 1,
        "the learner read {batches_read} batches of the flood: {a:?}"
    );
}

/// Trained batches from `actor` in the log at `log` (read while the learner
/// writes it: every finished step is readable).
fn trained_from(log: &Path, actor: u32) -> usize {
    runlog::read(log).map_or(0, |r| {
        r.episodes
            .iter()
            .filter(|e| e.batch.as_ref().is_some_and(|b| b.actor_id == actor))
            .count()
    })
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let end = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < end, "{what} did not happen within {timeout:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A port free now, so a restarted learner can take the same one.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The fault-injection suite: one asynchronous run, started and restarted
/// with the same command, lives through every fault in turn.
///
/// 1. A supervised local actor SIGKILLed twice: restarted each time.
/// 2. A remote (gRPC) actor stalled with SIGSTOP: the learner trains on
///    with the others and writes off the credit the stalled actor holds
///    (a `credit_expired` event); resumed with SIGCONT, it contributes again.
/// 3. The learner SIGKILLed: the same command resumes from the last
///    checkpoint, at most one checkpoint interval is lost and said so, the
///    weights version continues from the checkpoint's, the remote actor
///    reconnects by itself and the new log names the one it continues.
/// 4. A malicious client sends every kind of bad input, each refused with
///    its reason; a flood of stale batches meanwhile; the honest actors go
///    on being trained on.
/// 5. SIGTERM: exit 0, and the log alone accounts for every trajectory and
///    counts every refusal per reason, in /train/metrics and /events alike.
#[test]
fn the_fault_suite_one_run_survives_every_fault_and_accounts_for_everything() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let run = format!("t-suite-{}", std::process::id());
    let port = free_port().to_string();
    let url = format!("http://127.0.0.1:{port}");
    let _ = actor_bin();
    let command = [
        "--actors",
        "2",
        "--port",
        &port,
        "--max-steps",
        "100000",
        "--max-staleness",
        "4",
        "--checkpoint-every",
        "5",
        "--max-message-mib",
        "1",
        "--resume-if-present",
    ];
    let first_log = dir.path().join("run.mcap");

    // 1. An actor killed twice.
    let mut l = learner(dir.path(), &run, &command);
    let mut pid = pid_in(&l.wait_for("started actor 0", Duration::from_secs(60)));
    let mut remote = actor(&["--learner", &url, "--run", &run, "--workers", "1", "--id", "5"]);
    for round in 1..=2 {
        wait_steps(dir.path(), 3 * round);
        signal(pid, "-KILL");
        l.wait_for("restarting", Duration::from_secs(30));
        let next = pid_in(&l.wait_for("started actor 0", Duration::from_secs(30)));
        assert_ne!(next, pid);
        pid = next;
    }

    // 2. The remote actor stalls; training does not.
    wait_until("a trained batch of the remote actor", Duration::from_secs(60), || {
        trained_from(&first_log, 5) > 0
    });
    signal(remote.child.id(), "-STOP");
    // What was on its way when it stopped is trained on within a few steps;
    // from then on its count must stand still while training goes on.
    wait_until("a stopped actor to stop delivering", Duration::from_secs(60), || {
        let (steps_then, frozen) = (metrics(dir.path()).len(), trained_from(&first_log, 5));
        wait_steps(dir.path(), steps_then + 8);
        trained_from(&first_log, 5) == frozen
    });
    // Its stream is still open, so it is granted credit it never uses: written off.
    wait_until(
        "the stopped actor's credit written off",
        Duration::from_secs(60),
        || {
            runlog::read(&first_log)
                .is_ok_and(|l| l.events.iter().any(|e| e.kind == "credit_expired" && e.actor_id == 5))
        },
    );
    signal(remote.child.id(), "-CONT");
    let resumed_with = trained_from(&first_log, 5);
    wait_until(
        "the remote actor delivering after SIGCONT",
        Duration::from_secs(60),
        || trained_from(&first_log, 5) > resumed_with,
    );

    // 3. The learner killed, then restarted with the same command.
    let mut before = metrics(dir.path()).len() as u64;
    wait_until("a checkpoint", Duration::from_secs(60), || {
        before = metrics(dir.path()).len() as u64;
        before >= 5 && dir.path().join("checkpoint/state.json").exists()
    });
    signal(l.child.id(), "-KILL");
    let _ = l.finish(Duration::from_secs(10));
    let (checkpointed, logged) = (checkpoint_step(dir.path()), metrics(dir.path()).len() as u64);
    let lost = logged - checkpointed;
    assert!(lost <= 5, "{lost} steps after the checkpoint: more than one interval");
    // The same command binds the same port again: wait until the kernel has let it go.
    wait_until("the killed learner's port freed", Duration::from_secs(30), || {
        std::net::TcpListener::bind(("127.0.0.1", port.parse::<u16>().unwrap())).is_ok()
    });
    let mut l = learner(dir.path(), &run, &command);
    l.wait_for("resumed", Duration::from_secs(60));
    let second_log = dir.path().join(format!("run-from-step-{checkpointed}.mcap"));
    wait_until("the remote actor reconnecting", Duration::from_secs(90), || {
        trained_from(&second_log, 5) > 0
    });

    // 4. Bad input of every kind, and a flood of stale batches.
    let bad = attack::bad_batches(&run);
    let (_, good) = batch(&run, 2);
    let sent: Vec<v1::TrajectoryBatch> = bad.iter().map(|b| b.1.clone()).chain([good.clone()]).collect();
    let mut other_version = good.clone();
    other_version.protocol_version += 1;
    let mut other_run = good.clone();
    other_run.run = "someone-else".into();
    let mut oversized = good.clone();
    oversized.instances[0].name = "x".repeat(2 << 20);
    let mut flood = good.clone();
    flood.actor_id = 78;
    let rt = tokio::runtime::Runtime::new().unwrap();
    let flooding = rt.spawn(attack::push(&url, vec![flood; 300]));
    let (summary_of_bad, statuses) = rt.block_on(async {
        let summary = attack::push(&url, sent).await.unwrap();
        let statuses = [
            attack::push_raw(&url, vec![0xff; 64]).await.unwrap_err(),
            attack::push(&url, vec![other_version]).await.unwrap_err(),
            attack::push(&url, vec![other_run]).await.unwrap_err(),
            attack::push(&url, vec![oversized]).await.unwrap_err(),
        ];
        (summary, statuses)
    });
    // The honest-looking batch was made for weights version 0: stale by now.
    let v1::PushSummary {
        batches_accepted,
        batches_rejected,
        batches_dropped_stale,
    } = summary_of_bad;
    assert_eq!(
        (batches_rejected, batches_accepted, batches_dropped_stale),
        (bad.len() as u64, 0, 1)
    );
    let versions = format!(
        "{} is not this learner's {}",
        proto::PROTOCOL_VERSION + 1,
        proto::PROTOCOL_VERSION
    );
    let expect = [
        (tonic::Code::Internal, "failed to decode Protobuf message".to_string()),
        (tonic::Code::FailedPrecondition, versions),
        (tonic::Code::FailedPrecondition, "run `someone-else`".to_string()),
        (tonic::Code::OutOfRange, "message length too large".to_string()),
    ];
    for (got, (code, text)) in statuses.iter().zip(&expect) {
        assert!(got.code() == *code && got.message().contains(text.as_str()), "{got:?}");
    }
    // The honest actors are still trained on, flood or not.
    let honest = |log: &Path| [0, 1, 5].iter().map(|&a| trained_from(log, a)).sum::<usize>();
    let honest_then = honest(&second_log);
    wait_until(
        "honest batches trained after the attack",
        Duration::from_secs(60),
        || honest(&second_log) > honest_then + 3,
    );

    // 5. SIGTERM, and what the logs say.
    signal(l.child.id(), "-TERM");
    let (ok, text) = l.finish(Duration::from_secs(60));
    assert!(ok, "learner failed after SIGTERM:\n{text}");
    flooding.abort();
    let _ = remote.finish(Duration::from_secs(20));
    let s = summary(dir.path());
    assert_eq!(s["interrupted"].as_bool(), Some(true), "{s}");

    // Steps 1..=last once each, versions continuing from the checkpoint's.
    let m = metrics(dir.path());
    let steps: Vec<u64> = m.iter().map(|r| u(r, "step")).collect();
    assert_eq!(steps, (1..=u(&s, "steps")).collect::<Vec<_>>());
    assert!(m.iter().all(|r| u(r, "version") == u(r, "step")));
    let resumed = runlog::read(&second_log).unwrap();
    assert_eq!(resumed.metrics[0].version, checkpointed + 1);
    let e = resumed
        .events
        .iter()
        .find(|e| e.kind == "resumed")
        .expect("a resumed event");
    assert!(
        e.text.contains("run.mcap") && e.text.contains(&format!("{lost} later steps")),
        "{}",
        e.text
    );
    let killed = runlog::read(&first_log).unwrap();
    assert!(killed.metrics.len() as u64 >= logged, "the killed run's log lost steps");

    // Every trajectory received is accounted for, per reason, from the log alone.
    let a = accounting_holds_in(&second_log);
    let mut rejected: BTreeMap<&str, u64> = BTreeMap::new();
    for (reason, b) in &bad {
        *rejected.entry(reason.name()).or_default() += b.rollouts.len() as u64;
    }
    for reason in RejectReason::ALL {
        let want = rejected.get(reason.name()).copied().unwrap_or(0);
        assert_eq!(a.rejected[reason.name()], want, "{reason:?}: {a:?}");
    }
    for reason in ["malformed", "wrong_version", "unknown_run", "oversized"] {
        assert_eq!(a.refused_messages[reason], 1, "{reason}: {a:?}");
        assert!(
            resumed.events.iter().any(|e| e.kind == "refused" && e.reason == reason),
            "no `refused` event for {reason}"
        );
    }
    // ... and /train/metrics carried the same counts as they grew.
    let last = resumed.metrics.last().unwrap();
    let nonzero: BTreeMap<&str, u64> = rejected.iter().map(|(k, v)| (*k, *v)).collect();
    let logged_rejected: BTreeMap<&str, u64> = last.rejected_by_reason.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    assert_eq!(logged_rejected, nonzero);
    assert_eq!(last.refused_messages.len(), 4, "{:?}", last.refused_messages);
    assert!(a.dropped_stale > 0, "the stale flood was not dropped: {a:?}");
}
